// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_AERO_MODEL_H_
#define MLID_AIRCRAFT_AERO_MODEL_H_

#include <Eigen/Core>
#include <string>
#include <vector>

namespace mlid::aircraft {

/// The air-relative state the aerodynamics see at one instant, in SI units and radians
/// (whatever unit a derivative set or an imported database uses internally, it converts
/// from these). Templated on the scalar so that derivative sets evaluate under ceres::Jet.
template <typename T>
struct AeroState {
  /// Angle of attack and sideslip at the centre of gravity [rad], and their rates [rad/s].
  T alpha_rad = T(0.0), beta_rad = T(0.0);
  T alpha_dot_rad_s = T(0.0), beta_dot_rad_s = T(0.0);
  /// Body-axis angular rates relative to the air mass [rad/s].
  T p_rad_s = T(0.0), q_rad_s = T(0.0), r_rad_s = T(0.0);
  /// True airspeed [m/s], Mach number [-], dynamic pressure ½ρV² [Pa], density [kg/m³].
  T true_airspeed_mps = T(0.0), mach = T(0.0), dynamic_pressure_pa = T(0.0);
  T density_kg_m3 = T(0.0);
  /// Geometric altitude above mean sea level [m] and height of the wheels/CG above
  /// ground [m] (for ground effect; a large value when not modelled).
  T altitude_m = T(0.0), height_above_ground_m = T(1.0e4);
  /// Named inputs (surface deflections [rad], flap [rad], gear [0 = up, 1 = down],
  /// speed brake [rad] or fraction, ...), in the order of AeroModel::input_names(). At most
  /// 16, stored without heap allocation.
  Eigen::Matrix<T, Eigen::Dynamic, 1, 0, 16, 1> inputs;
};

/// Aerodynamic force and moment, body axes (x forward, y right, z down).
template <typename T>
struct AeroLoads {
  /// Force [N] in body axes.
  Eigen::Matrix<T, 3, 1> force_body_n = Eigen::Matrix<T, 3, 1>::Zero();
  /// Moment [N·m] in body axes about the model's moment reference point.
  Eigen::Matrix<T, 3, 1> moment_body_nm = Eigen::Matrix<T, 3, 1>::Zero();
};

/// Any source of aerodynamic loads that the aircraft model can fly: a derivative set
/// (derivative_set.h), or a database read from JSBSim or DAVE-ML (aerodb/). Immutable;
/// Evaluate is thread-safe.
class AeroModel {
 public:
  virtual ~AeroModel() = default;
  /// Names of the inputs AeroState::inputs carries, in order (e.g. "de", "da", "dr").
  virtual const std::vector<std::string>& input_names() const = 0;
  /// Position of the moment reference point in body axes relative to the aircraft's
  /// reference datum [m] (the centre-of-gravity position in MassProperties uses the same
  /// datum); the aircraft model transfers the moment to the centre of gravity.
  virtual Eigen::Vector3d moment_reference_m() const = 0;
  /// Loads at `state`. False, with *message naming the cause (a table variable out of
  /// its domain that cannot be clamped, a NaN input, ...), when they cannot be evaluated.
  virtual bool Evaluate(const AeroState<double>& state, AeroLoads<double>* loads,
                        std::string* message) const = 0;
};

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_AERO_MODEL_H_
