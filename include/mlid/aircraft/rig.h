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
  /// the aerodynamics see [m].
  double tunnel_speed_mps = 0.0;
  double density_kg_m3 = 1.225;
  double speed_of_sound_mps = 340.294;
  double altitude_m = 0.0;
  /// Nominal viscous friction of the three gimbal joints [N·m·s/rad], ≥ 0: the inner joint
  /// (roll, about body x, rate φ̇), the middle (pitch, about the intermediate y axis, rate θ̇)
  /// and the outer (yaw, about the vertical, rate ψ̇). Each joint j exerts −c_j (joint rate)
  /// about its own axis. These are the last three parameters of the model
  /// ("rig_damping_roll", "rig_damping_pitch", "rig_damping_yaw"), so they can be identified.
  Eigen::Vector3d joint_damping_nms_rad = Eigen::Vector3d::Zero();

  bool IsValid(std::string* error) const;
};

/// The rig's equations:
///
///   I ω̇ + ω × I ω = M_a,pivot + Σ_j −c_j ε̇_j e_j,
///   φ̇ = p + (q sin φ + r cos φ) tan θ,  θ̇ = q cos φ − r sin φ,  ψ̇ = (q sin φ + r cos φ)/cos θ,
///
/// with the Euler-angle joint rates ε̇ = (φ̇, θ̇, ψ̇) and joint axes e_φ = (1, 0, 0),
/// e_θ = (0, cos φ, −sin φ), e_ψ = (−sin θ, sin φ cos θ, cos φ cos θ) in body axes. The air
/// moves at −V along north, so its velocity relative to the body is v_a = C_bn (V, 0, 0):
/// α = atan2(w_a, u_a), β = asin(v_a / V), and α̇, β̇ follow from v̇_a = −ω × v_a (rotation
/// alone changes the flow angles). The aerodynamic moment is moved from the moment
/// reference point to the pivot with the aerodynamic force.
///
/// Signature: x = p q r phi theta psi;  u = the AeroModel's inputs;
/// y = alpha beta p q r phi theta psi pdot qdot rdot;  θ = the DerivativeSetModel's constant
/// terms, then the three joint dampings. Jacobians are exact (AD) for a DerivativeSetModel
/// and central differences for any other AeroModel.
class RigModel final : public Model {
 public:
  enum State { kP = 0, kQ, kR, kPhi, kTheta, kPsi };
  /// Throws InputError naming the option when `options` is invalid.
  RigModel(std::shared_ptr<const AeroModel> aero, RigOptions options);

  const ModelSignature& signature() const override { return signature_; }
  std::unique_ptr<ModelEvaluator> NewEvaluator() const override;
  JacobianMethod jacobian_method() const override;
  const RigOptions& options() const { return options_; }
  /// The set's θ followed by the nominal joint dampings.
  Eigen::VectorXd nominal_parameters() const;

  template <typename T>
  bool Evaluate(const T* x, const T* u, const T* theta, T* xdot, T* y) const;

 private:
  std::shared_ptr<const AeroModel> aero_;
  const DerivativeSetModel* set_model_ = nullptr;
  RigOptions options_;
  Eigen::Matrix3d inertia_, inertia_inverse_;
  ModelSignature signature_;
  int num_aero_parameters_ = 0;
};

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_RIG_H_
