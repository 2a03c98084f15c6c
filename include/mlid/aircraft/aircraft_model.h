// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_AIRCRAFT_MODEL_H_
#define MLID_AIRCRAFT_AIRCRAFT_MODEL_H_

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "mlid/aircraft/aero_effects.h"
#include "mlid/aircraft/aero_model.h"
#include "mlid/aircraft/derivative_set.h"
#include "mlid/aircraft/derivative_set_model.h"
#include "mlid/aircraft/turbulence.h"
#include "mlid/integrator.h"
#include "mlid/model.h"
#include "mlid/record.h"
#include "mlid/simulation.h"

namespace mlid::aircraft {

/// A thrust source: a thrust line with a first-order engine lag driven by a throttle.
///
///   T_c = δ_th · T_max · (ρ/ρ₀)^k,    Ṫ = (T_c − T) / τ,
///
/// acting at `position_m` along `direction_body`, so it adds the moment (r_T − r_cg) × T d̂.
struct EngineOptions {
  /// Thrust at throttle 1 at sea-level density [N]; ≥ 0 (0: no engine).
  double max_thrust_n = 0.0;
  /// Density exponent k of the thrust lapse [-]; range [0, 2].
  double density_exponent = 0.0;
  /// Engine lag τ [s]; > 0.
  double time_constant_s = 1.0;
  /// Point of application relative to the reference datum, body axes [m].
  Eigen::Vector3d position_m = Eigen::Vector3d::Zero();
  /// Direction of the thrust line, body axes (normalised on use; not zero).
  Eigen::Vector3d direction_body = Eigen::Vector3d::UnitX();
};

/// Which equations the model integrates.
enum class AircraftReduction {
  /// All six degrees of freedom: states u v w p q r φ θ ψ x y h T.
  kFull,
  /// Longitudinal: states V α q θ [h]; β = p = r = φ = 0 (or read from inputs:
  /// FrozenSource); thrust is quasi-steady (T = T_c).
  kLongitudinal,
  /// Lateral-directional: states β p r φ [ψ]; V, α, q, θ and h held at the reference state
  /// (or read from inputs: FrozenSource).
  kLateralDirectional,
};
const char* ToString(AircraftReduction reduction);

/// Where a reduction takes the quantities it does not integrate (its frozen quantities).
enum class FrozenSource {
  /// From `reference_state`: V α q θ h of a trim for the lateral-directional reduction,
  /// β = p = r = φ = 0 (and h of the reference) for the longitudinal one. Right only while
  /// the other axis stays at its trim; on a flown record the missing coupling biases the
  /// estimates (docs/aircraft-model.md §3, null case).
  kReferenceState,
  /// From extra inputs appended after "throttle" (and the gust inputs), named as the
  /// channels that measure them, so that a record's measured channels feed them directly
  /// (Jategaonkar 2015, ch. 3 and 8; SIDPAC's reduced models with measured V, α, θ):
  ///   kLateralDirectional: "V" [m/s], "alpha" [rad], "q" [rad/s], "theta" [rad], "h" [m];
  ///   kLongitudinal:       "beta" [rad], "p" [rad/s], "r" [rad/s], "phi" [rad], and "h" [m]
  ///                        unless longitudinal_with_altitude makes h a state.
  /// V, α and β are the air-relative quantities at the CG (a vane away from the CG reads
  /// them with its lever arm, §3.8 of the docs: correct the channel or mount the vane at
  /// the CG). ψ, x and y stay at the reference (ψ only turns the constant wind into body
  /// axes) and thrust is quasi-steady, as with kReferenceState.
  kInputs,
};
const char* ToString(FrozenSource source);

/// Everything about the airframe that is not aerodynamics.
struct AircraftModelOptions {
  /// Mass, centre of gravity (relative to the reference datum) and inertia. Empty: the
  /// derivative set's mass (an error when it has none).
  std::optional<MassProperties> mass;
  EngineOptions engine;
  /// Air-data vane (α, β, V sensor) position relative to the reference datum (the frame
  /// of MassProperties::cg_m), body axes [m]. The lever arm the vane sees is
  /// r_v − r_cg: moving the CG with the vane fixed on the airframe changes the vane
  /// readings, and a vane at cg_m reads the CG's V, α, β.
  Eigen::Vector3d vane_position_m = Eigen::Vector3d::Zero();
  /// Accelerometer position relative to the reference datum, body axes [m]; its lever arm
  /// is r_a − r_cg, as for the vane.
  Eigen::Vector3d accelerometer_position_m = Eigen::Vector3d::Zero();
  /// Constant wind: velocity of the air mass in north-east-down axes [m/s].
  Eigen::Vector3d wind_ned_mps = Eigen::Vector3d::Zero();
  /// Adds the inputs "ug", "vg", "wg": gust velocity of the air mass in body axes [m/s]
  /// (GenerateDrydenGusts). The gust's own rate is not fed to α̇ and β̇, and gust
  /// gradients (rotary gusts) are not modelled.
  bool gust_inputs = false;
  /// Gravity [m/s²], > 0; flat earth.
  double gravity_mps2 = 9.80665;
  /// Altitude of the ground [m] (the aerodynamics see h − ground as height above ground).
  double ground_altitude_m = 0.0;
  AircraftReduction reduction = AircraftReduction::kFull;
  /// Longitudinal reduction only: adds the altitude h as the fifth state and the eighth
  /// output (the density then follows the climb instead of the reference state's h).
  bool longitudinal_with_altitude = false;
  /// Lateral-directional reduction only: adds the heading ψ as the fifth state and the
  /// eighth output.
  bool lateral_with_heading = false;
  /// Reductions: the full 13-element state (u v w p q r φ θ ψ x y h T) that frozen
  /// quantities are taken from (a trim point, trim.h). Required for the reductions, also
  /// with FrozenSource::kInputs (ψ and the check that the model can be evaluated).
  Eigen::VectorXd reference_state;
  /// Reductions: where the frozen quantities come from (kInputs adds their inputs). The
  /// default keeps them at `reference_state`; kInputs needs a reduction.
  FrozenSource frozen_source = FrozenSource::kReferenceState;
  /// Uses central differences (step 1e-6 · max(|v|, 1)) for the Jacobians even when the
  /// aerodynamics are a DerivativeSetModel (for cross-checks); models built on any other
  /// AeroModel always do.
  bool central_differences = false;
  /// Terms added to the derivative set's loads (aero_effects.h): stall and wing rock need
  /// a derivative set (its S, b, c̄), ram drag an engine (max_thrust_n > 0); at most one of
  /// each kind. Their parameters follow the set's in θ. Empty: none (the default).
  std::vector<AeroEffect> aero_effects;

  bool IsValid(std::string* error) const;
};

/// The nonlinear rigid-body aircraft over a flat, non-rotating earth, in body axes with
/// Euler angles (Etkin & Reid 1996, ch. 4; Stevens, Lewis & Johnson 2016, §1.7–1.8;
/// Jategaonkar 2015, §3.2):
///
///   m (v̇ + ω × v) = F_a + F_T + m C_bn [0 0 g]ᵀ,            v = (u, v, w) inertial, body
///   I ω̇ + ω × I ω = M_a,cg + (r_T − r_cg) × F_T,           ω = (p, q, r)
///   φ̇ = p + (q sin φ + r cos φ) tan θ,  θ̇ = q cos φ − r sin φ,  ψ̇ = (q sin φ + r cos φ)/cos θ,
///   [ẋ ẏ −ḣ]ᵀ = C_nb v,   Ṫ = (T_c − T)/τ,
///
/// with I = [[Ixx, 0, −Ixz], [0, Iyy, 0], [−Ixz, 0, Izz]], the aerodynamic moment moved from
/// the moment reference point to the centre of gravity, M_a,cg = M_a + (r_ref − r_cg) × F_a,
/// and the ISA atmosphere (atmosphere.h). The air-relative velocity is
/// v_a = v − C_bn W − v_g (constant wind W, gusts v_g); V = |v_a|, α = atan2(w_a, u_a),
/// β = asin(v_a/V). The aerodynamics see α̇ and β̇ of v_a; because the loads are affine in
/// them (a DerivativeSetModel guarantees it; for another AeroModel the model evaluates it
/// three times and assumes it) the 2 × 2 linear system that couples them to the
/// translational equations is solved exactly, so C_Lα̇ in a force coefficient is as
/// exact as C_mα̇.
///
/// Outputs are what flight-test instrumentation measures. The sensor positions are given
/// relative to the reference datum and their lever arms are taken from the CG of the mass
/// properties: l_v = vane_position_m − cg_m, l_a = accelerometer_position_m − cg_m. The
/// vane sees v_a + ω × l_v, which gives V, α and β; the accelerometer measures the specific
/// force (F_a + F_T)/m + ω̇ × l_a + ω × (ω × l_a) [m/s²]; plus p q r, φ θ ψ, h and ṗ q̇ ṙ.
///
/// The reductions evaluate these equations at a full state built from their own states and
/// the frozen quantities (FrozenSource): from the reference state, or from inputs, in
/// which case every coupling term reads the input — for the lateral-directional reduction
/// φ̇ = p + (q sin φ + r cos φ) tan θ and the side gravity g cos θ sin φ with the measured
/// q and θ, the Coriolis terms and the inertial velocity with the measured V, α and q, the
/// dynamic pressure with the measured V and the ISA density at the measured h; for the
/// longitudinal one the measured β, p, r, φ in v_a, ω × v, ω × Iω and the gravity
/// components, and h when it is not a state.
///
/// Signatures (names as CSV channels of `mlid estimate` read them, SI units):
///
///   kFull:               x = u v w p q r phi theta psi x y h thrust
///                        y = V alpha beta p q r phi theta psi ax ay az h pdot qdot rdot
///   kLongitudinal:       x = V alpha q theta [h];  y = V alpha q theta ax az qdot [h]
///   kLateralDirectional: x = beta p r phi [psi];  y = beta p r phi ay pdot rdot [psi]
///   u = the AeroModel's inputs, then "throttle" [0–1], then ug vg wg with gust inputs,
///       then the frozen quantities with FrozenSource::kInputs (V alpha q theta h, or
///       beta p r phi [h]);
///   θ = the DerivativeSetModel's constant terms by derivative name (none otherwise), then
///       the aero effects' parameters (AeroEffectParameterNames).
///
/// Jacobians are exact (forward-mode AD through the derivative set, the atmosphere and the
/// equations) for a DerivativeSetModel, and central differences for any other AeroModel
/// (JSBSim or DAVE-ML databases) — jacobian_method() says which. A null aero model flies
/// without aerodynamic loads (for the free-fall and torque-free checks).
class AircraftModel final : public Model {
 public:
  static constexpr int kNumFullStates = 13;
  enum FullState { kU = 0, kV, kW, kP, kQ, kR, kPhi, kTheta, kPsi, kX, kY, kH, kThrust };

  /// Throws InputError naming the option when `options` is invalid or no mass is known.
  AircraftModel(std::shared_ptr<const AeroModel> aero, AircraftModelOptions options);
  ~AircraftModel() override;

  const ModelSignature& signature() const override { return signature_; }
  std::unique_ptr<ModelEvaluator> NewEvaluator() const override;
  JacobianMethod jacobian_method() const override;

  const AircraftModelOptions& options() const { return options_; }
  const MassProperties& mass() const { return mass_; }
  const AeroModel* aero() const { return aero_.get(); }
  /// The aerodynamic derivative set when the aero model is one, else null.
  const DerivativeSetModel* derivative_set_model() const { return set_model_; }
  /// θ of the set (parameter order of the signature), then the aero effects' parameters
  /// at their "off" values (AeroEffectParameters); empty without a derivative set.
  Eigen::VectorXd nominal_parameters() const;
  /// The same aircraft with `effects` in place of its aero effects (options().aero_effects).
  /// Throws InputError as the constructor does.
  std::shared_ptr<const AircraftModel> WithAeroEffects(std::vector<AeroEffect> effects) const;
  /// θ index of the first aero-effect parameter (the set's count).
  int first_effect_parameter() const { return first_effect_parameter_; }
  /// Index of the throttle input and of the first gust input (−1 without gusts).
  int throttle_input() const { return throttle_input_; }
  int first_gust_input() const { return gust_input_; }
  /// Index of the first frozen-quantity input (FrozenSource::kInputs), else −1.
  int first_frozen_input() const { return frozen_input_; }

  /// The model's state for a full 13-element state (identity for kFull; V α q θ [h] or
  /// β p r φ [ψ] of the air-relative velocity otherwise).
  Eigen::VectorXd ReduceState(const Eigen::VectorXd& full_state) const;
  /// The full state a model state stands for: the frozen quantities from the reference,
  /// or with FrozenSource::kInputs from `inputs` (the model's input vector, num_inputs();
  /// required then, ignored otherwise).
  Eigen::VectorXd FullState(const Eigen::VectorXd& state,
                            const Eigen::VectorXd& inputs = Eigen::VectorXd()) const;
  /// With FrozenSource::kInputs: the values of the frozen-quantity inputs at a full
  /// 13-element state (V and α of its air-relative velocity without gusts, q, θ, h; or
  /// β, p, r, φ [h]), in the order of the signature; empty otherwise. With them the
  /// reduction reproduces the full model's equations at that state.
  Eigen::VectorXd FrozenInputs(const Eigen::VectorXd& full_state) const;
  /// Commanded thrust T_c [N] at a throttle setting and altitude.
  double CommandedThrust(double throttle, double altitude_m) const;

  /// The equations for any scalar (double or a ceres::Jet): ẋ (nx) and y (ny) at x, u, θ.
  /// False when they cannot be evaluated (outside the atmosphere, V = 0, a NaN, aero
  /// failure). Instantiated for double and the evaluators' jets.
  template <typename T>
  bool Evaluate(const T* x, const T* u, const T* theta, T* xdot, T* y) const;

 private:
  template <typename T>
  bool FullEquations(const T* x, const T* u, const T* theta, bool quasi_steady_thrust, T* xdot,
                     T* y_full, T* air_rates) const;
  template <typename T>
  bool AeroAffine(const AeroState<T>& state, const T* theta, AeroLoads<T>* base,
                  AeroLoads<T>* per_alpha_dot, AeroLoads<T>* per_beta_dot) const;

  std::shared_ptr<const AeroModel> aero_;
  const DerivativeSetModel* set_model_ = nullptr;
  AircraftModelOptions options_;
  MassProperties mass_;
  Eigen::Matrix3d inertia_, inertia_inverse_;
  Eigen::Vector3d thrust_direction_;
  ModelSignature signature_;
  int num_aero_inputs_ = 0;
  int throttle_input_ = 0;
  int gust_input_ = -1;
  int frozen_input_ = -1;
  int first_effect_parameter_ = 0;
};

/// How SimulateFlight flies a model.
struct FlightSimulationOptions {
  IntegratorOptions integrator;
  /// Measurement noise on the outputs (simulation.h); empty σ: none.
  MeasurementNoise noise;
  /// Adds the states as channels "state:<name>".
  bool with_states = false;
  /// An optional control-system layer between pilot inputs and the model's inputs: it
  /// receives the time axis and the pilot inputs (nu × N, the model's input order) and
  /// returns the model's inputs (surfaces). It runs open loop before the aircraft (a
  /// control system without feedback from the aircraft states).
  std::function<Eigen::MatrixXd(const Eigen::VectorXd& time_s, const Eigen::MatrixXd& pilot)>
      control_system;
  /// The record's name.
  std::string name = "simulated flight";
};

/// Flies `model` from `initial_state` through the input time histories (nu × N on the
/// uniform `time_s`) and returns a record with the inputs and the outputs under their
/// signature names, in SI (the format WriteCsvRecord writes and `mlid estimate` reads).
/// Throws InputError when sizes disagree, the time axis is not uniform or the flight
/// cannot be evaluated (naming the time).
Record SimulateFlight(const AircraftModel& model, const Eigen::VectorXd& initial_state,
                      const Eigen::VectorXd& time_s, const Eigen::MatrixXd& inputs,
                      const FlightSimulationOptions& options = {});

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_AIRCRAFT_MODEL_H_
