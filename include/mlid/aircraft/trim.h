// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_TRIM_H_
#define MLID_AIRCRAFT_TRIM_H_

#include <Eigen/Core>
#include <complex>
#include <string>
#include <utility>
#include <vector>

#include "mlid/aircraft/aircraft_model.h"
#include "mlid/model.h"

namespace mlid::aircraft {

/// The steady (or, for a pull-up, instantaneously steady) flight to trim for.
enum class TrimManoeuvre {
  /// Straight flight at the flight-path angle γ with the sideslip β (0: wings-level
  /// trim; β ≠ 0: a steady-heading sideslip, balanced by bank and rudder).
  kStraight,
  /// A steady turn at the normal load factor n_z (coordinated when β = 0): turn rate Ω
  /// about the vertical, p = −Ω sin θ, q = Ω sin φ cos θ, r = Ω cos φ cos θ.
  kTurn,
  /// A wings-level pull-up through the flight-path angle γ at the load factor n_z:
  /// q = g (n_z − cos γ) / V, p = r = 0 (u̇ = v̇ = ẇ = ṗ = q̇ = ṙ = 0 at that instant).
  kPullUp,
};
const char* ToString(TrimManoeuvre manoeuvre);

/// What to trim for. The normal load factor is n_z = −f_z / g with f the specific force of
/// aerodynamics and thrust at the centre of gravity, body z.
struct TrimTarget {
  TrimManoeuvre manoeuvre = TrimManoeuvre::kStraight;
  /// True airspeed [m/s], > 0; altitude [m] inside the ISA range.
  double airspeed_mps = 0.0;
  double altitude_m = 0.0;
  /// Flight-path angle γ [rad] of the inertial velocity (climb positive), |γ| < π/2.
  double flight_path_angle_rad = 0.0;
  /// Sideslip β [rad] held (kStraight: steady-heading sideslip; kTurn: 0 = coordinated).
  double sideslip_rad = 0.0;
  /// n_z [-] of kTurn (> 1) and kPullUp; ignored for kStraight.
  double load_factor = 1.0;
  /// Heading ψ [rad] of the trimmed state.
  double heading_rad = 0.0;
  /// Inputs held at given values (configuration: flaps, gear, speed brake), by name.
  std::vector<std::pair<std::string, double>> fixed_inputs;

  bool IsValid(std::string* error) const;
};

/// How Trim solves.
struct TrimOptions {
  /// Names of the aero inputs trim may move. An empty name, or one the model does not
  /// have, leaves that control out (e.g. a longitudinal set without aileron and rudder).
  std::string elevator = "de";
  std::string aileron = "da";
  std::string rudder = "dr";
  /// Levenberg-Marquardt iterations; range [1, 1000].
  int max_iterations = 100;
  /// Trim is found when the residual norm (accelerations [m/s², rad/s²] and the path
  /// constraints [m/s]) is at most this; range (0, 1e-3].
  double residual_tolerance = 1e-9;
  /// Largest surface deflection a trim may use [rad]; range (0, π/2].
  double max_surface_rad = 0.5;
  /// Largest angle of attack a trim may use [rad]; range (0, π/2).
  double max_alpha_rad = 0.5;

  bool IsValid(std::string* error) const;
};

enum class TrimStatus {
  kConverged,  ///< residual below tolerance, controls within limits
  kNoTrim,     ///< no trim: the residual stays above tolerance or a control is out of range
  kFailed,     ///< the model could not be evaluated near the trim
};
const char* ToString(TrimStatus status);

/// The trimmed flight.
struct TrimSummary {
  TrimStatus status = TrimStatus::kFailed;
  /// Why it stopped (with the largest residual and the limit exceeded when kNoTrim).
  std::string message;
  int iterations = 0;
  /// Euclidean norm of the residual vector at the end.
  double residual_norm = 0.0;
  /// Residuals by name ("udot", "vdot", "wdot", "pdot", "qdot", "rdot", "climb", "nz").
  std::vector<std::pair<std::string, double>> residuals;
  /// The trimmed full state (u v w p q r φ θ ψ x y h T; x = y = 0) and inputs (the
  /// model's input order; gust inputs 0).
  Eigen::VectorXd state;
  Eigen::VectorXd inputs;
  /// α, β, bank φ and pitch θ [rad], throttle [0–1], turn rate Ω [rad/s].
  double alpha_rad = 0.0, beta_rad = 0.0, phi_rad = 0.0, theta_rad = 0.0;
  double throttle = 0.0, turn_rate_rad_s = 0.0;

  bool converged() const { return status == TrimStatus::kConverged; }
  /// One paragraph: status, residual, attitude and controls.
  std::string BriefReport() const;
};

/// Trims a full (AircraftReduction::kFull) aircraft model with its nominal parameters:
/// solves for α, φ, θ, elevator, aileron, rudder, throttle (and Ω in a turn) such that
///
///   u̇ = v̇ = ẇ = ṗ = q̇ = ṙ = 0,   ḣ = |v| sin γ   (and n_z = target in a turn),
///
/// with the thrust state at its command (Ṫ = 0), by Levenberg-Marquardt on central-
/// difference Jacobians of the residuals (Stevens, Lewis & Johnson 2016, §3.6). A trim
/// that does not exist (too slow, throttle beyond 1, a surface beyond its limit) is
/// reported as kNoTrim with the residual, never returned as converged. Throws InputError
/// for invalid target or options, a reduced model, or an unknown fixed input.
TrimSummary Trim(const AircraftModel& model, const TrimTarget& target,
                 const TrimOptions& options = {});

// ---------------------------------------------------------------------------------------
// Linearisation and modes
// ---------------------------------------------------------------------------------------

/// A linear model ẋ = A x + B u, y = C x + D u of perturbations about a point.
struct LinearModel {
  Eigen::MatrixXd a, b, c, d;
  std::vector<std::string> states, inputs, outputs;
};

/// The exact Jacobians of `model` at (x, u, θ) (the model's own Jacobians: AD for an
/// AircraftModel on a derivative set). Throws InputError when sizes disagree or the model
/// cannot be evaluated there.
LinearModel Linearize(const Model& model, const Eigen::VectorXd& state,
                      const Eigen::VectorXd& inputs, const Eigen::VectorXd& parameters);

/// One mode: an eigenvalue λ (the upper-half-plane member of a complex pair) with its
/// natural frequency ω_n = |λ| [rad/s], damping ratio ζ = −Re λ / |λ| and, for a real mode,
/// time constant τ = −1/λ [s] (negative: divergent, the time to double is −τ ln 2).
struct FlightMode {
  std::complex<double> eigenvalue;
  double natural_frequency_rad_s = 0.0;
  double damping_ratio = 0.0;
  double time_constant_s = 0.0;
  bool oscillatory() const { return eigenvalue.imag() != 0.0; }
};

/// The classical modes of an aircraft at a symmetric trim (wings level, β = 0), where the
/// longitudinal (u, w, q, θ) and lateral-directional (v, p, r, φ) blocks of A decouple
/// (Etkin & Reid 1996, ch. 6): of the longitudinal eigenvalues the pair of larger modulus
/// is the short period and the other the phugoid; of the lateral ones the complex pair is
/// the Dutch roll, the real eigenvalue of larger modulus the roll subsidence and the other
/// the spiral. The navigation states (ψ, x, y, h) and the engine lag are left out.
struct ModalSummary {
  bool ok = false;
  /// What could not be classified (e.g. no complex lateral pair: an overdamped Dutch roll).
  std::string message;
  FlightMode short_period, phugoid, roll, spiral, dutch_roll;
  /// Largest |A_ij| coupling the two blocks, relative to the largest entry of A's blocks
  /// (0 at a symmetric trim).
  double coupling = 0.0;
  std::string Report() const;
};

/// Modes of the A matrix of a full AircraftModel (states u v w p q r φ θ ψ x y h T).
ModalSummary AnalyzeModes(const LinearModel& linear);
/// One mode from an eigenvalue.
FlightMode MakeMode(std::complex<double> eigenvalue);

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_TRIM_H_
