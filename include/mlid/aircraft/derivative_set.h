// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_DERIVATIVE_SET_H_
#define MLID_AIRCRAFT_DERIVATIVE_SET_H_

#include <Eigen/Core>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "mlid/aerodb/gridded_table.h"

namespace mlid::aircraft {

/// The non-dimensional aerodynamic coefficients a derivative set builds up.
enum class Coefficient {
  kCD,  ///< drag, stability axes, positive aft along −x_s
  kCL,  ///< lift, stability axes, positive up along −z_s
  kCX,  ///< body-axis axial force, positive forward
  kCY,  ///< side force along body y (= stability y), positive right
  kCZ,  ///< body-axis normal force, positive down
  kCl,  ///< rolling moment, body axes, about the moment reference point
  kCm,  ///< pitching moment, body axes
  kCn,  ///< yawing moment, body axes
};
/// "CD", "CL", "CX", "CY", "CZ", "Cl", "Cm", "Cn".
const char* ToString(Coefficient coefficient);
bool ParseCoefficient(const std::string& text, Coefficient* coefficient);

/// Which force coefficients a set uses: {CD, CY, CL} with the stability axes (rotated
/// from body axes by α about y) or {CX, CY, CZ} in body axes. Moments are always body axes.
enum class ForceAxes { kStability, kBody };
/// The speed V that normalises rate terms: p̂ = p b / (2V), q̂ = q c̄ / (2V), ...
enum class RateNormalization {
  kTrueAirspeed,    ///< V = the current true airspeed
  kReferenceSpeed,  ///< V = AeroConventions::reference_speed_mps (e.g. the HFB-320 model's V0)
};
/// Unit of the angles the set's terms and tables read (α, β, deflections) and of the
/// derivatives per angle (C_Lα per rad or per deg). Normalised rates are dimensionless in
/// radians either way.
enum class AngleUnit { kRadian, kDegree };
const char* ToString(ForceAxes axes);
const char* ToString(RateNormalization normalization);
const char* ToString(AngleUnit unit);
bool ParseForceAxes(const std::string& text, ForceAxes* axes);  // "stability", "body"
bool ParseRateNormalization(
    const std::string& text,
    RateNormalization* normalization);  // "true_airspeed", "reference_speed"
bool ParseAngleUnit(const std::string& text, AngleUnit* unit);  // "rad", "deg"

/// The conventions a derivative set's numbers mean something under. A set without them
/// cannot be flown; converting between conventions is explicit (never silent).
struct AeroConventions {
  /// Reference area S [m²], span b [m] and mean aerodynamic chord c̄ [m]; all > 0.
  double reference_area_m2 = 0.0;
  double span_m = 0.0;
  double chord_m = 0.0;
  /// Moment reference point in body axes relative to the aircraft's reference datum [m].
  Eigen::Vector3d moment_reference_m = Eigen::Vector3d::Zero();
  RateNormalization rate_normalization = RateNormalization::kTrueAirspeed;
  /// V of kReferenceSpeed [m/s]; > 0 then, ignored otherwise.
  double reference_speed_mps = 0.0;
  AngleUnit angle_unit = AngleUnit::kRadian;
  ForceAxes force_axes = ForceAxes::kStability;

  /// False, with a message naming the field, when a value is missing or out of range.
  bool IsValid(std::string* error) const;
};

/// Mass, centre of gravity and inertia of the aircraft the set was identified on.
struct MassProperties {
  /// Mass [kg], > 0.
  double mass_kg = 0.0;
  /// Centre of gravity in body axes relative to the reference datum [m].
  Eigen::Vector3d cg_m = Eigen::Vector3d::Zero();
  /// Moments of inertia about the centre of gravity, body axes [kg·m²], and the product
  /// of inertia I_xz = ∫ x z dm; the inertia matrix is [[Ixx, 0, −Ixz], [0, Iyy, 0],
  /// [−Ixz, 0, Izz]] (I_xy = I_yz = 0 by symmetry). Ixx, Iyy, Izz > 0 and Ixx Izz > Ixz².
  double ixx_kgm2 = 0.0, iyy_kgm2 = 0.0, izz_kgm2 = 0.0, ixz_kgm2 = 0.0;

  bool IsValid(std::string* error) const;
};

/// One term of a coefficient build-up: value(condition) × Π regressor variables.
///
/// Variable names, for regressors and for table variables alike:
///   alpha, beta          angle of attack and sideslip, in the set's angle unit
///   alphadot_hat         α̇ c̄ / (2V)       betadot_hat   β̇ b / (2V)
///   phat, qhat, rhat     p b/(2V), q c̄/(2V), r b/(2V)   (V per RateNormalization)
///   mach, altitude_m, qbar_pa, tas_mps
///   any name in DerivativeSet::input_names (angles in the set's angle unit)
/// An empty regressor list is the constant 1 (a zero-lift term such as C_L0).
struct AeroTerm {
  /// The derivative's name, unique within the set (e.g. "CL0", "CLalpha", "Cmq").
  std::string derivative;
  /// Variables whose product multiplies the value (e.g. {"alpha"}, {"qhat"}, {"alpha", "de"}).
  std::vector<std::string> regressor;
  /// The derivative's value: a constant, or a table over flight condition and state.
  GriddedTable value;
  /// Its Cramér-Rao σ on the same grid (a constant 0 when unknown).
  GriddedTable sigma;
};

/// A coefficient as the sum of its terms.
struct CoefficientBuildup {
  Coefficient coefficient = Coefficient::kCL;
  std::vector<AeroTerm> terms;
};

/// Stability and control derivatives with their conventions, flight condition and mass:
/// what an estimation produces at one flight condition, and — with table-valued terms —
/// what an aero database holds over many. The aircraft model flies it; the aero-database
/// writers export it.
struct DerivativeSet {
  /// A name for messages and file headers (e.g. "HFB-320 M0.5 h6000").
  std::string name;
  AeroConventions conventions;
  /// Flight condition as named values (e.g. {"mach", 0.5}, {"altitude_m", 6000},
  /// {"flaps_rad", 0}); names follow the variable list of AeroTerm.
  std::vector<std::pair<std::string, double>> condition;
  /// Mass properties, when known.
  std::optional<MassProperties> mass;
  /// The inputs (controls, configuration) the terms read, in the order the aircraft
  /// model's AeroState::inputs carries them.
  std::vector<std::string> input_names;
  std::vector<CoefficientBuildup> coefficients;
  /// Where the numbers came from (a result file and its SHA-256, a database, a paper).
  std::string provenance;

  /// False, with a message naming the term and variable, when the conventions are
  /// invalid, a coefficient appears twice, a force coefficient does not belong to the
  /// force axes, a derivative name repeats, a σ table is on another grid, or a
  /// regressor or table variable is not a known variable name.
  bool IsValid(std::string* error) const;
  /// The term of that derivative name, or nullptr.
  const AeroTerm* FindTerm(const std::string& derivative) const;
  AeroTerm* FindTerm(const std::string& derivative);
  /// The build-up of that coefficient, or nullptr.
  const CoefficientBuildup* FindCoefficient(Coefficient coefficient) const;
};

/// True for the variable names AeroTerm lists (without the set's input names).
bool IsStateVariableName(const std::string& name);

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_DERIVATIVE_SET_H_
