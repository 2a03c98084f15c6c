// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_CONTROL_EFFECTS_H_
#define MLID_AIRCRAFT_CONTROL_EFFECTS_H_

#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

#include "mlid/model.h"
#include "mlid/parameters.h"

namespace mlid::aircraft {

/// One control-system effect between a pilot command and an input of a base model,
/// placed inside the model so that its parameters are entries of θ (ControlEffectsModel;
/// docs/control-system.md, "Control-system effects inside the model"). With v the signal
/// the effect receives and v' the one it passes on:
///
///   kActuatorLag      T ṡ = v − s,  v' = s                                          (CE-1)
///   kTimeDelay        v' ≈ v(t − τ) by the Padé approximant of order 1 or 2:
///                       order 1: ż₁ = (2/τ)(v − z₁),  v' = 2 z₁ − v                   (CE-2)
///                       order 2: ż₁ = z₂/τ,  ż₂ = (12/τ)(v − z₁ − z₂/2),  v' = v − z₂  (CE-3)
///   kShaping          v' = k c_r sign(v) |v/c_r|ⁿ   (power-law gearing)               (CE-4)
///   kDeadzone         v' = D_ε(v; w), the deadzone v − w sign v for |v| > w, 0 inside,
///                     smoothed over ε at its corners:
///                       D_ε = ½[(v − w) + √((v − w)² + ε²)] + ½[(v + w) − √((v + w)² + ε²)]
///                                                                                    (CE-5)
///   kBreakout         as kDeadzone, on the pilot's force (the feel system's threshold)
///   kRateLimitedLag   ṡ = R sat_δ((v − s)/(T R)),  v' = s, with the smoothed saturation
///                       sat_δ(z) = ½ [√((z + 1)² + δ²) − √((z − 1)² + δ²)]:
///                     the lag (CE-1) for small errors, the rate ±R for large ones    (CE-6)
///
/// Parameters (appended to θ, "<name>." prefix): kActuatorLag "lag" T [s];
/// kTimeDelay "time_delay" τ [s]; kShaping "gearing" k [-] and "gearing_exponent" n [-];
/// kDeadzone "deadzone" w and kBreakout "breakout" F_b [command unit];
/// kRateLimitedLag "lag" T [s] and "rate_limit" R [command unit / s]. States (appended
/// after the base's): kActuatorLag and kRateLimitedLag "<name>.actuator" s;
/// kTimeDelay "<name>.pade1" z₁ [command unit] and, for order 2, "<name>.pade2" z₂.
///
/// The Padé approximants are all-pass (gain exactly 1); their phase, −2 atan(ωτ/2) and
/// −2 atan((ωτ/2)/(1 − ω²τ²/12)) against −ωτ, is within 1° of the pure delay's up to
/// ωτ = 0.60 (order 1) and ωτ = 1.72 (order 2). Near a step they ring: a pure delay is
/// approximated well only below the record's bandwidth (table in the docs).
struct ControlEffect {
  enum class Kind {
    kActuatorLag,
    kTimeDelay,
    kShaping,
    kDeadzone,
    kBreakout,
    kRateLimitedLag,
  };
  Kind kind = Kind::kActuatorLag;
  /// The base model's input the effect acts on ("de"). Effects on the same input form
  /// one chain in the order they are listed: the first reads the wrapper's input of that
  /// name (the pilot command), the last feeds the base model (the surface).
  std::string input;
  /// Prefix of the effect's parameter and state names ("elevator"); empty: `input`.
  std::string name;
  /// kTimeDelay: order of the Padé approximant, 1 or 2.
  int pade_order = 2;
  /// kShaping: c_r, the command at which the gain is k (the shaping is |v/c_r|ⁿ about it,
  /// which keeps k and n nearly uncorrelated when c_r is near the record's amplitude)
  /// [command unit]; > 0, finite.
  double reference = 1.0;
  /// kDeadzone, kBreakout: ε, the smoothing width of the corners [command unit]; > 0,
  /// finite. The largest error of (CE-5) against the exact deadzone is ε/2 − ε²/(8w) (at
  /// v = ±w); it falls as ε²/(4 |v ∓ w|) away from the corners, D_ε is exactly 0 at v = 0
  /// and the identity at w = 0 (to round-off).
  /// kRateLimitedLag: δ, the smoothing of the saturation (CE-6) [-, in units of the
  /// normalised error z = (v − s)/(T R)]; > 0, finite. sat_δ tends to ±1 (the rate ±R) for
  /// large |z|, its slope at z = 0 is 1/√(1 + δ²) (a lag of T √(1 + δ²)), and its largest
  /// error against the hard saturation, δ/2 at |z| = 1, falls as δ²/(4 ||z| − 1|) away
  /// from the corner.
  double smoothing = 1e-3;
};

/// "actuator_lag", "time_delay", "shaping", "deadzone", "breakout", "rate_limited_lag".
const char* ToString(ControlEffect::Kind kind);

/// A model wrapper that puts control-system effects (ControlEffect) between the pilot's
/// commands and a base model's inputs, so that time delays, actuator lags, control
/// shaping and deadzones are estimated with the aerodynamics by any estimator of Model:
///
///   ẋ = f(t, x, g(u, s, θ_e), θ; c),   ṡ = a(u, s, θ_e),   y = h(t, x, g(u, s, θ_e), θ; c),
///
/// where u are the wrapper's inputs (same names and order as the base's: an input with
/// effects is now the pilot command, the base sees the surface g), s the effect states
/// (after the base states x) and θ_e the effect parameters (after the base's θ). The
/// Jacobians are the chain rule through each chain of effects, exact when the base
/// model's are: ∂ẋ/∂s = f_u ∂g/∂s, ∂ẋ/∂θ_e = f_u ∂g/∂θ_e, ∂ẋ/∂u = f_u ∂g/∂u, and the
/// effects' own derivatives in closed form (jacobian_method() is the base's). What is
/// approximate is stated per effect: the delay is a Padé approximant of a pure delay,
/// the deadzone and breakout are smoothed over ε (CE-5) and the rate limit over δ (CE-6).
///
/// The initial effect states are part of the segment's initial state; InitialState puts
/// them in equilibrium with the first command (s = v at t₀, z₁ = v, z₂ = 0). That
/// equilibrium depends on θ_e only when a shaping or a deadzone precedes a lag or a delay
/// and the first command is not zero: free those initial states then, or start the
/// record at zero command.
///
/// Stability of the explicit integrator: the lag's eigenvalue is −1/T, the first-order
/// Padé's −2/τ, the second-order's (−3 ± i√3)/τ (modulus 3.46/τ at 150°). RK4 is stable
/// for |λ| h < 2.78 on the negative real axis and < 2.84 at 150° (h the integration step):
/// T > 0.36 h, τ > 0.72 h (order 1), τ > 1.22 h (order 2). Bound the parameters below accordingly,
/// or raise IntegratorOptions::substeps. Dynamics returns false (cannot be evaluated) for T ≤ 0, τ
/// ≤ 0, R ≤ 0, and for n < 1 at v = 0 (an infinite slope). Immutable and shareable like any Model;
/// holds the base model by shared_ptr.
class ControlEffectsModel final : public Model {
 public:
  /// Throws InputError when an effect names no input of the base model, a parameter or
  /// state name repeats or collides with the base model's, or an option is out of range
  /// (naming the effect).
  ControlEffectsModel(std::shared_ptr<const Model> base, std::vector<ControlEffect> effects);
  ~ControlEffectsModel() override;

  const ModelSignature& signature() const override { return signature_; }
  std::unique_ptr<ModelEvaluator> NewEvaluator() const override;
  JacobianMethod jacobian_method() const override { return base_->jacobian_method(); }
  /// The base model's output delays and parameter segments (indices unchanged: the
  /// outputs are the base's and its parameters come first).
  std::vector<OutputDelay> output_delays() const override { return base_->output_delays(); }
  int parameter_segment(int parameter) const override;

  const Model& base() const { return *base_; }
  const std::vector<ControlEffect>& effects() const { return effects_; }
  /// θ index of effect e's first parameter, and its state index (−1 for a static
  /// effect). kShaping has two parameters (k, then n), kRateLimitedLag two (T, then R),
  /// kTimeDelay of order 2 two states (z₁, then z₂).
  int parameter_of(int effect) const { return parameter_index_[effect]; }
  int state_of(int effect) const { return state_index_[effect]; }

  /// The wrapper's initial state: the base state `base_state` (nx_base) followed by the
  /// effect states in equilibrium with the commands `input` (nu) at θ `parameters` (np).
  Eigen::VectorXd InitialState(const Eigen::VectorXd& base_state, const Eigen::VectorXd& input,
                               const Eigen::VectorXd& parameters) const;

  /// The effect parameters as Parameters (names, units, start values and lower bounds
  /// that keep them evaluable): T = 0.05 s ≥ 0.005 s, τ = 0.05 s ≥ 0.01 s, k = 1, n = 1
  /// ≥ 1, w = F_b = 0 ≥ 0, R = 1 > 0. With `integration_step_s` h > 0 (Δt / substeps) the
  /// lower bounds of T and τ are raised to keep RK4 stable with a margin, T ≥ 0.5 h,
  /// τ ≥ h (order 1) or 1.5 h (order 2), and a start value below twice its bound is
  /// raised to it. Append them to the base model's ParameterSet.
  std::vector<Parameter> EffectParameters(double integration_step_s = 0.0) const;

  /// The surface each chain feeds the base (nu; inputs without effects pass through) at
  /// a point of the wrapper, e.g. to plot the estimated surface against a measured one.
  Eigen::VectorXd Surfaces(const Eigen::VectorXd& state, const Eigen::VectorXd& input,
                           const Eigen::VectorXd& parameters) const;

 private:
  class Evaluator;
  std::shared_ptr<const Model> base_;
  std::vector<ControlEffect> effects_;
  ModelSignature signature_;
  std::vector<int> parameter_index_, state_index_, input_index_;
};

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_CONTROL_EFFECTS_H_
