// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_TURBULENCE_H_
#define MLID_AIRCRAFT_TURBULENCE_H_

#include <Eigen/Core>
#include <cstdint>
#include <string>

namespace mlid::aircraft {

/// Dryden turbulence (MIL-F-8785C, §3.7.2.2): three independent shaping filters driven by
/// white noise, in body axes (the frozen-field approximation at the airspeed V):
///
///   H_u(s) = σ_u √(2 L_u/(π V)) / (1 + (L_u/V) s),
///   H_v(s) = σ_v √(L_v/(π V)) (1 + √3 (L_v/V) s) / (1 + (L_v/V) s)²,   H_w likewise,
///
/// driven by white noise of spectral density π so that each gust has variance σ². The
/// filters are discretised exactly over each sample interval (kalman.h,
/// DiscretizeLinearSystem), so the gust is a proper sample of the continuous process.
struct DrydenOptions {
  /// Airspeed the field is frozen at [m/s]; > 0.
  double airspeed_mps = 100.0;
  /// Intensities σ_u, σ_v, σ_w [m/s]; ≥ 0.
  double sigma_u_mps = 1.0, sigma_v_mps = 1.0, sigma_w_mps = 1.0;
  /// Scale lengths L_u, L_v, L_w [m]; > 0 (533.4 m = 1750 ft above 2000 ft).
  double length_u_m = 533.4, length_v_m = 533.4, length_w_m = 533.4;
  /// Seed of the std::mt19937_64 generators (one per axis, seeded from {seed, axis}).
  std::uint64_t seed = 1;
  bool IsValid(std::string* error) const;
};

/// Gust velocities of the air mass in body axes [m/s] on a uniform time axis: 3 × N, rows
/// u_g, v_g, w_g — the "ug", "vg", "wg" inputs of an AircraftModel with gust inputs.
/// Throws InputError for invalid options or a non-uniform time axis.
Eigen::MatrixXd GenerateDrydenGusts(const DrydenOptions& options, const Eigen::VectorXd& time_s);

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_TURBULENCE_H_
