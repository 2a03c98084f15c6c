// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/rig.h"

#include <Eigen/LU>
#include <cmath>
#include <type_traits>
#include <utility>

#include "aircraft/chunked_evaluator.h"
#include "mlid/error.h"

namespace mlid::aircraft {
namespace {

using internal::ChunkJet;

bool Fail(std::string* error, const std::string& message) {
  if (error != nullptr) *error = message;
  return false;
}

template <typename T>
using Vec3 = Eigen::Matrix<T, 3, 1>;

template <typename T>
Vec3<T> Cross(const Vec3<T>& a, const Vec3<T>& b) {
  return Vec3<T>(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]);
}

}  // namespace

bool RigOptions::IsValid(std::string* error) const {
  std::string message;
  if (!mass.IsValid(&message)) return Fail(error, "rig mass: " + message);
  if (!(std::isfinite(tunnel_speed_mps) && tunnel_speed_mps > 0.0)) {
    return Fail(error,
                "rig tunnel_speed_mps must be positive, got " + std::to_string(tunnel_speed_mps));
  }
  if (!(std::isfinite(density_kg_m3) && density_kg_m3 > 0.0)) {
    return Fail(error, "rig density_kg_m3 must be positive");
  }
  if (!(std::isfinite(speed_of_sound_mps) && speed_of_sound_mps > 0.0)) {
    return Fail(error, "rig speed_of_sound_mps must be positive");
  }
  if (!std::isfinite(altitude_m)) return Fail(error, "rig altitude_m is not finite");
  if (!joint_damping_nms_rad.allFinite() || (joint_damping_nms_rad.array() < 0.0).any()) {
    return Fail(error, "rig joint_damping_nms_rad must be finite and >= 0");
  }
  if (!joint_friction_nm.allFinite() || (joint_friction_nm.array() < 0.0).any()) {
    return Fail(error, "rig joint_friction_nm must be finite and >= 0");
  }
  if (!(std::isfinite(friction_smoothing_rad_s) && friction_smoothing_rad_s > 0.0)) {
    return Fail(error, "rig friction_smoothing_rad_s must be positive, got " +
                           std::to_string(friction_smoothing_rad_s));
  }
  return true;
}

RigModel::RigModel(std::shared_ptr<const AeroModel> aero, RigOptions options)
    : aero_(std::move(aero)), options_(std::move(options)) {
  std::string error;
  if (!options_.IsValid(&error)) throw InputError(error);
  set_model_ = dynamic_cast<const DerivativeSetModel*>(aero_.get());
  const MassProperties& m = options_.mass;
  inertia_ << m.ixx_kgm2, 0.0, -m.ixz_kgm2, 0.0, m.iyy_kgm2, 0.0, -m.ixz_kgm2, 0.0, m.izz_kgm2;
  inertia_inverse_ = inertia_.inverse();
  signature_.states = {"p", "q", "r", "phi", "theta", "psi"};
  if (aero_) signature_.inputs = aero_->input_names();
  num_aero_inputs_ = signature_.num_inputs();
  if (options_.tunnel_speed_input) {
    if (IndexOf(signature_.inputs, "V") >= 0) {
      throw InputError("rig: the aero model already has an input called V (the tunnel speed)");
    }
    signature_.inputs.push_back("V");
  }
  if (signature_.num_inputs() > 16) {
    throw InputError("rig: the aero model has " + std::to_string(signature_.num_inputs()) +
                     " inputs, at most 16 are supported");
  }
  signature_.outputs = {"alpha", "beta", "p",    "q",    "r",   "phi",
                        "theta", "psi",  "pdot", "qdot", "rdot"};
  if (set_model_ != nullptr) {
    signature_.parameters = set_model_->parameter_names();
    num_aero_parameters_ = static_cast<int>(signature_.parameters.size());
  }
  for (const char* name : kRigParameterNames) {
    if (IndexOf(signature_.parameters, name) >= 0) {
      throw InputError(std::string("rig: the derivative set already has a term called ") + name);
    }
    signature_.parameters.push_back(name);
  }
}

Model::JacobianMethod RigModel::jacobian_method() const {
  return (aero_ == nullptr || set_model_ != nullptr) ? JacobianMethod::kAutomatic
                                                     : JacobianMethod::kCentralDifference;
}

Eigen::VectorXd RigModel::nominal_parameters() const {
  Eigen::VectorXd theta(num_aero_parameters_ + 6);
  if (set_model_ != nullptr) theta.head(num_aero_parameters_) = set_model_->parameter_values();
  theta.segment<3>(num_aero_parameters_) = options_.joint_damping_nms_rad;
  theta.tail<3>() = options_.joint_friction_nm;
  return theta;
}

template <typename T>
bool RigModel::Evaluate(const T* x, const T* u, const T* theta, T* xdot, T* y) const {
  using std::asin;
  using std::atan2;
  using std::cos;
  using std::sin;
  using std::sqrt;
  using std::tan;
  using std::tanh;
  const Vec3<T> omega(x[kP], x[kQ], x[kR]);
  const T &phi = x[kPhi], &th = x[kTheta], &psi = x[kPsi];
  const T cf = cos(phi), sf = sin(phi), ct = cos(th), st = sin(th), cp = cos(psi), sp = sin(psi);
  if (!(std::abs(ScalarPart(ct)) > 1e-9)) return false;  // gimbal lock
  const T v = options_.tunnel_speed_input ? u[num_aero_inputs_] : T(options_.tunnel_speed_mps);
  if (!(ScalarPart(v) > 0.0)) return false;  // no flow: α and β are undefined
  // First column of C_bn times V: the air's velocity relative to the body.
  const Vec3<T> v_air(ct * cp * v, (sf * st * cp - cf * sp) * v, (cf * st * cp + sf * sp) * v);
  const T uw_sq = v_air[0] * v_air[0] + v_air[2] * v_air[2];
  if (!(ScalarPart(uw_sq) > 1e-12)) return false;
  const T alpha = atan2(v_air[2], v_air[0]);
  const T beta = asin(v_air[1] / v);
  const Vec3<T> v_air_dot = -Cross(omega, v_air);
  const T alpha_dot = (v_air[0] * v_air_dot[2] - v_air[2] * v_air_dot[0]) / uw_sq;
  const T beta_dot =
      (v_air_dot[1] * v * v - v_air[1] * v_air.dot(v_air_dot)) / (v * v * sqrt(uw_sq));

  AeroState<T> state;
  state.alpha_rad = alpha;
  state.beta_rad = beta;
  state.alpha_dot_rad_s = alpha_dot;
  state.beta_dot_rad_s = beta_dot;
  state.p_rad_s = omega[0];
  state.q_rad_s = omega[1];
  state.r_rad_s = omega[2];
  state.true_airspeed_mps = v;
  state.mach = v / options_.speed_of_sound_mps;
  state.dynamic_pressure_pa = 0.5 * options_.density_kg_m3 * v * v;
  state.density_kg_m3 = T(options_.density_kg_m3);
  state.altitude_m = T(options_.altitude_m);
  const int ni = num_aero_inputs_;
  state.inputs.resize(ni);
  for (int i = 0; i < ni; ++i) state.inputs[i] = u[i];
  AeroLoads<T> loads;
  if (aero_ != nullptr) {
    if (set_model_ != nullptr) {
      if (!set_model_->Loads(state, theta, &loads)) return false;
    } else if constexpr (std::is_same_v<T, double>) {
      if (!aero_->Evaluate(state, &loads, nullptr)) return false;
    } else {
      return false;  // jets never reach a black-box aero model (central differences)
    }
  }
  const Eigen::Vector3d ref = aero_ ? aero_->moment_reference_m() : options_.mass.cg_m;
  const Eigen::Vector3d arm_d = ref - options_.mass.cg_m;
  const Vec3<T> arm = arm_d.cast<T>();
  Vec3<T> moment = loads.moment_body_nm + Cross(arm, loads.force_body_n);

  // Euler-angle (joint) rates and the joint friction about each joint axis: viscous c_j ε̇_j
  // and the smoothed Coulomb T_j tanh(ε̇_j / w).
  const T tt = tan(th);
  const T phi_dot = omega[0] + (omega[1] * sf + omega[2] * cf) * tt;
  const T theta_dot = omega[1] * cf - omega[2] * sf;
  const T psi_dot = (omega[1] * sf + omega[2] * cf) / ct;
  const T* damping = theta + num_aero_parameters_;
  const T* coulomb = damping + 3;
  const double w = options_.friction_smoothing_rad_s;
  const T joint_roll = damping[0] * phi_dot + coulomb[0] * tanh(phi_dot / w);
  const T joint_pitch = damping[1] * theta_dot + coulomb[1] * tanh(theta_dot / w);
  const T joint_yaw = damping[2] * psi_dot + coulomb[2] * tanh(psi_dot / w);
  moment[0] -= joint_roll;
  moment += -joint_pitch * Vec3<T>(T(0.0), cf, -sf);
  moment += -joint_yaw * Vec3<T>(-st, sf * ct, cf * ct);

  const Eigen::Matrix<T, 3, 3> inertia = inertia_.cast<T>();
  const Vec3<T> omega_dot =
      inertia_inverse_.cast<T>() * (moment - Cross(omega, Vec3<T>(inertia * omega)));
  xdot[kP] = omega_dot[0];
  xdot[kQ] = omega_dot[1];
  xdot[kR] = omega_dot[2];
  xdot[kPhi] = phi_dot;
  xdot[kTheta] = theta_dot;
  xdot[kPsi] = psi_dot;
  y[0] = alpha;
  y[1] = beta;
  for (int i = 0; i < 6; ++i) y[2 + i] = x[i];
  y[8] = omega_dot[0];
  y[9] = omega_dot[1];
  y[10] = omega_dot[2];
  return true;
}

template bool RigModel::Evaluate<double>(const double*, const double*, const double*, double*,
                                         double*) const;
template bool RigModel::Evaluate<ChunkJet>(const ChunkJet*, const ChunkJet*, const ChunkJet*,
                                           ChunkJet*, ChunkJet*) const;

std::unique_ptr<ModelEvaluator> RigModel::NewEvaluator() const {
  return std::make_unique<internal::ChunkedEvaluator<RigModel>>(*this);
}

}  // namespace mlid::aircraft
