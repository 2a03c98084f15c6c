// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_PROCESS_NOISE_SHAPING_H_
#define MLID_PROCESS_NOISE_SHAPING_H_

#include <Eigen/Core>
#include <cstdint>
#include <string>

#include "mlid/integrator.h"
#include "mlid/model.h"
#include "mlid/segment.h"
#include "mlid/simulation_case.h"

namespace mlid {

/// Seeded process noise for simulated records: the state equation is driven by
/// continuous white noise of unit spectral density through F = diag(f_11 ... f_nn),
///
///   dx = f(t, x, u, θ; c) dt + F dW,
///
/// the model the filter-error method assumes (filter_error.h; Jategaonkar 2015, eq. 5.1).
struct ProcessNoise {
  /// f_ii per state [state unit / √s] (nx entries); empty or zeros: no process noise.
  Eigen::VectorXd spectral_density_sqrt;
  /// Integration steps per sample interval; range [1, 10000]. Each step is one RK4
  /// step of the deterministic part (input interpolated linearly, as
  /// IntegratorOptions' default) followed by the increment F √h ξ, ξ ~ N(0, I):
  /// a weak order-one scheme whose discrete process-noise covariance approaches
  /// Q_d = ∫₀^Δt e^{Aτ} F Fᵀ e^{Aᵀτ} dτ as the steps shrink (relative error O(h ‖A‖)).
  int substeps = 20;
  /// Seed of the std::mt19937_64 generator (the measurement noise has its own).
  std::uint64_t seed = 1;

  /// False, with a message naming the field, when an option is out of range for a
  /// model with `num_states` states.
  bool IsValid(int num_states, std::string* error) const;
};

/// Simulates a segment's inputs through the model with process noise (`process`)
/// and adds white or coloured measurement noise (`measurement`, simulation_case.h),
///
///   z_k = h(t_k, x(t_k), u_k, θ; c) + v_k.
///
/// Writes the measurements z (ny × N) and, if non-null, the states x(t_k) (nx × N).
/// The segment's initial state is x(t_0) (the process noise starts at t_0); its
/// measurements are not read (they may be empty). Throws
/// InputError for inconsistent sizes or options; returns false with *message naming
/// segment and time when the model cannot be evaluated (a NaN, a diverging state).
bool SimulateWithProcessNoise(const Model& model, const Eigen::VectorXd& parameters,
                              const Segment& segment, const ProcessNoise& process,
                              const MeasurementNoise& measurement, Eigen::MatrixXd* measurements,
                              Eigen::MatrixXd* states, std::string* message);

/// Simulates a segment from the innovations form of the steady-state filter,
///
///   z_k = h(t_k, x̃_k, u_k, θ; c) + ν_k,   ν_k ~ N(0, diag(σ²)) white,
///   x̃_{k+1} = Φ(x̃_k + K ν_k, u_k, u_{k+1}, θ),   x̃_0 = x(t_0),
///
/// where Φ is one sample of classical RK4 in `integrator.substeps` steps with the
/// integrator's input interpolation (the filter-error predictor's map, filter_error.h).
/// This is the stochastic model the filter-error likelihood assumes exactly: with the
/// gain K (nx × ny) and innovation σ (ny) of FilterErrorProblem::Evaluate at the true
/// θ, F and R, the steady-state filter is the optimal predictor of these records. Writes
/// z (ny × N). Throws InputError for inconsistent sizes or a non-RK4 integrator;
/// returns false with *message naming segment and time when the model fails.
bool SimulateInnovationsForm(const Model& model, const Eigen::VectorXd& parameters,
                             const Segment& segment, const Eigen::MatrixXd& gain,
                             const Eigen::VectorXd& innovation_std_dev,
                             const IntegratorOptions& integrator, std::uint64_t seed,
                             Eigen::MatrixXd* measurements, std::string* message);

}  // namespace mlid

#endif  // MLID_PROCESS_NOISE_SHAPING_H_
