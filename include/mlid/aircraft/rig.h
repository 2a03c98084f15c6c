// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_RIG_H_
#define MLID_AIRCRAFT_RIG_H_

#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

#include "mlid/aircraft/aero_model.h"
#include "mlid/aircraft/derivative_set.h"
#include "mlid/aircraft/derivative_set_model.h"
#include "mlid/model.h"

namespace mlid::aircraft {

/// A three-degree-of-freedom rotational rig: a (scaled) model on a gimbal at its centre of
/// gravity in a wind tunnel. The model rotates freely in roll, pitch and yaw but does not
/// translate, so there is no plunge, no side translation and no phugoid; gravity acts at
/// the pivot and exerts no moment.
struct RigOptions {
  /// Inertia of the model about the pivot (body axes), and the pivot position relative to
  /// the datum (cg_m) [m]; the mass itself does not enter the rotational equations.
  MassProperties mass;
  /// Tunnel speed [m/s] > 0 (the air flows along the tunnel axis, north in the NED frame,
  /// towards the model: at φ = θ = ψ = 0 the model faces the flow), air density [kg/m³] > 0,
  /// speed of sound [m/s] > 0 (for the Mach number the aerodynamics read), and the altitude
  /// the aerodynamics see [m]. With tunnel_speed_input the speed is each sample's input V
  /// and tunnel_speed_mps is not used (it must still be positive).
  double tunnel_speed_mps = 0.0;
  double density_kg_m3 = 1.225;
  double speed_of_sound_mps = 340.294;
  double altitude_m = 0.0;
  /// Nominal viscous friction of the three gimbal joints [N·m·s/rad], ≥ 0: the inner joint
  /// (roll, about body x, rate φ̇), the middle (pitch, about the intermediate y axis, rate θ̇)
  /// and the outer (yaw, about the vertical, rate ψ̇). Each joint j exerts −c_j (joint rate)
  /// about its own axis. These follow the derivative set's parameters in θ
  /// ("rig_damping_roll", "rig_damping_pitch", "rig_damping_yaw"), so they can be identified.
  Eigen::Vector3d joint_damping_nms_rad = Eigen::Vector3d::Zero();
  /// Nominal Coulomb (dry) friction of the three joints [N·m], ≥ 0, in the same order: the
  /// joint exerts −T_j tanh(ε̇_j / w) about its axis, the sliding torque T_j smoothed over
  /// the joint rate w = friction_smoothing_rad_s so that the likelihood stays differentiable
  /// (the stiction band of a real joint, where it sticks, is not modelled). The last three
  /// parameters of the model ("rig_friction_roll", "rig_friction_pitch", "rig_friction_yaw").
  Eigen::Vector3d joint_friction_nm = Eigen::Vector3d::Zero();
  /// w [rad/s], > 0: the joint rate over which the Coulomb torque changes sign. Well below
  /// the rates of the decays to be fitted (the torque is within 1 % of ±T_j beyond 2.65 w)
  /// and large enough that the friction's slope T_j / (w I) near a rate reversal stays
  /// within what the integrator's step resolves (docs/aircraft-model.md §5).
  double friction_smoothing_rad_s = 0.01;
  /// When true the tunnel speed is the model's last input, named "V" [m/s] (> 0 at every
  /// sample), so that records flown at several tunnel speeds share one model; when false
  /// it is tunnel_speed_mps.
  bool tunnel_speed_input = false;

  bool IsValid(std::string* error) const;
};

/// The rig's own parameters, in θ after the derivative set's: the viscous dampings c_j
/// [N·m·s/rad] and the Coulomb torques T_j [N·m] of the roll, pitch and yaw joints.
inline constexpr const char* kRigParameterNames[6] = {"rig_damping_roll",   "rig_damping_pitch",
                                                      "rig_damping_yaw",    "rig_friction_roll",
                                                      "rig_friction_pitch", "rig_friction_yaw"};

/// The rig's equations:
///
///   I ω̇ + ω × I ω = M_a,pivot − Σ_j (c_j ε̇_j + T_j tanh(ε̇_j / w)) e_j,
///   φ̇ = p + (q sin φ + r cos φ) tan θ,  θ̇ = q cos φ − r sin φ,  ψ̇ = (q sin φ + r cos φ)/cos θ,
///
/// with the Euler-angle joint rates ε̇ = (φ̇, θ̇, ψ̇) and joint axes e_φ = (1, 0, 0),
/// e_θ = (0, cos φ, −sin φ), e_ψ = (−sin θ, sin φ cos θ, cos φ cos θ) in body axes. The air
/// moves at −V along north, so its velocity relative to the body is v_a = C_bn (V, 0, 0):
/// α = atan2(w_a, u_a), β = asin(v_a / V), and α̇, β̇ follow from v̇_a = −ω × v_a (rotation
/// alone changes the flow angles). The aerodynamic moment is moved from the moment
/// reference point to the pivot with the aerodynamic force.
///
/// Signature: x = p q r phi theta psi;  u = the AeroModel's inputs (then V, with
/// tunnel_speed_input); y = alpha beta p q r phi theta psi pdot qdot rdot;  θ = the
/// DerivativeSetModel's constant terms, then the three viscous joint dampings c_j, then the
/// three Coulomb torques T_j (kRigParameterNames). Jacobians are exact (AD) for a
/// DerivativeSetModel and central differences for any other AeroModel.
///
/// The aerodynamic damping moment of a rate, q̄ S l C_lp p l/(2V) = ¼ ρ V S l² C_lp p, grows
/// with the tunnel speed while c_j does not: one tunnel speed determines only their sum,
/// decays at several speeds separate them (docs/aircraft-model.md §5). T_j decays the
/// amplitude linearly rather than geometrically and is separable at one speed.
class RigModel final : public Model {
 public:
  enum State { kP = 0, kQ, kR, kPhi, kTheta, kPsi };
  /// Throws InputError naming the option when `options` is invalid.
  RigModel(std::shared_ptr<const AeroModel> aero, RigOptions options);

  const ModelSignature& signature() const override { return signature_; }
  std::unique_ptr<ModelEvaluator> NewEvaluator() const override;
  JacobianMethod jacobian_method() const override;
  const RigOptions& options() const { return options_; }
  /// The set's θ followed by the nominal joint dampings and Coulomb torques.
  Eigen::VectorXd nominal_parameters() const;
  /// Count of the derivative set's parameters at the head of θ (0 for other aerodynamics).
  int num_aero_parameters() const { return num_aero_parameters_; }
  /// The aerodynamics (the derivative-set model, or null for other aerodynamics).
  const DerivativeSetModel* derivative_set_model() const { return set_model_; }

  template <typename T>
  bool Evaluate(const T* x, const T* u, const T* theta, T* xdot, T* y) const;

 private:
  std::shared_ptr<const AeroModel> aero_;
  const DerivativeSetModel* set_model_ = nullptr;
  RigOptions options_;
  Eigen::Matrix3d inertia_, inertia_inverse_;
  ModelSignature signature_;
  int num_aero_parameters_ = 0;
  int num_aero_inputs_ = 0;
};

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_RIG_H_
