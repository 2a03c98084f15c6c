// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AERODB_JSBSIM_H_
#define MLID_AERODB_JSBSIM_H_

#include <Eigen/Core>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "mlid/aircraft/aero_model.h"
#include "mlid/aircraft/aircraft_model.h"
#include "mlid/aircraft/derivative_set.h"
#include "mlid/aircraft/derivative_set_model.h"

namespace mlid {

/// JSBSim `<aerodynamics>` import and export (JSBSim 1.x, Berndt 2004, "JSBSim: An open
/// source flight dynamics model in C++", AIAA 2004-4923; the XML format of JSBSim.xsd).
/// docs/jsbsim.md maps the properties, units and axis frames and lists what is supported.

/// One AeroState input as one JSBSim property: property value = scale × input [rad],
/// e.g. {"de", "fcs/elevator-pos-rad", 1} or {"flap", "fcs/flap-pos-deg", 180/π}. A
/// property "fcs/mag-X" is |fcs/X| when fcs/X is bound (as JSBSim's FCS defines it).
struct JsbsimInputBinding {
  std::string input;
  std::string property;
  double scale = 1.0;
};

/// Options of reading a JSBSim file into a JsbsimAeroModel.
struct JsbsimReadOptions {
  /// How AeroState::inputs reach fcs/ (or any) properties; their order is the model's
  /// input_names().
  std::vector<JsbsimInputBinding> inputs;
  /// Properties held at a fixed value (states outside AeroState such as
  /// "aero/stall-hyst-norm", or FCS outputs not bound to an input).
  std::vector<std::pair<std::string, double>> constants;
};

/// An AeroModel over the `<aerodynamics>` section of a JSBSim aircraft file: JSBSim's
/// function language evaluated over a property map built from AeroState, per axis, in
/// the axis frames JSBSim defines, with the result in SI body axes about AERORP.
///
/// Properties from AeroState (JSBSim units; V = true airspeed):
///   aero/qbar-psf, aero/qbar-area (= q̄ S, lbf), metrics/Sw-sqft, metrics/bw-ft,
///   metrics/cbarw-ft, aero/ci2vel = c̄/(2V), aero/bi2vel = b/(2V) [s] (0 at V = 0),
///   aero/alpha-rad|-deg, aero/beta-rad|-deg, aero/mag-beta-rad|-deg,
///   aero/alphadot-rad_sec|-deg_sec, aero/betadot-rad_sec|-deg_sec,
///   velocities/{p,q,r}-aero-rad_sec (also {p,q,r}-rad_sec: no wind here),
///   velocities/vt-fps, velocities/mach, velocities/{u,v,w}-aero-fps,
///   atmosphere/rho-slugs_ft3, position/h-sl-ft, position/h-sl-meters, position/h-agl-ft,
///   aero/h_b-cg-ft and aero/h_b-mac-ft (= height above ground / span).
/// Any `<function name="...">` of the section defines a property for the others (evaluated
/// on demand, so order does not matter).
///
/// Axes: DRAG, SIDE, LIFT are wind axes, F_body = T_wb (−D, S, −L); X, Y, Z with
/// frame="BODY" (the default) are body axes; with frame="STABILITY", X is positive aft and
/// Z positive up (JSBSim's sign flip): F_body = T_sb (−X, Y, −Z). ROLL, PITCH, YAW are body
/// axes. Forces lbf → N, moments lbf·ft → N·m.
class JsbsimAeroModel : public aircraft::AeroModel {
 public:
  /// Reads an aircraft file: <fdm_config> with <metrics> (wingarea, wingspan, chord, the
  /// AERORP location) and <aerodynamics>. Throws InputError "file:line: ..." for
  /// malformed XML, a missing section or metric, an unknown function element, a property
  /// that is neither a state property, an input binding, a constant nor a function of
  /// the file, table breakpoints not strictly increasing, a table row of the wrong
  /// length, a function that depends on itself, or an unsupported axis frame.
  static std::shared_ptr<const JsbsimAeroModel> ReadFile(const std::string& path,
                                                         const JsbsimReadOptions& options);
  static std::shared_ptr<const JsbsimAeroModel> ReadString(const std::string& text,
                                                           const std::string& name,
                                                           const JsbsimReadOptions& options);
  ~JsbsimAeroModel() override;

  const std::vector<std::string>& input_names() const override;
  /// AERORP in body axes relative to JSBSim's structural origin [m]: x_body = −x_s,
  /// y_body = y_s, z_body = −z_s (the structural frame is x aft, z up).
  Eigen::Vector3d moment_reference_m() const override;
  bool Evaluate(const aircraft::AeroState<double>& state, aircraft::AeroLoads<double>* loads,
                std::string* message) const override;

  /// The value of one property at `state` (a function of the file such as
  /// "aero/coefficient/CLwbh", in JSBSim units, or a state property). False, with a
  /// message, when the property is unknown or cannot be evaluated.
  bool EvaluateProperty(const aircraft::AeroState<double>& state, const std::string& property,
                        double* value, std::string* message) const;

  /// Reference geometry read from <metrics>, SI.
  double reference_area_m2() const;
  double span_m() const;
  double chord_m() const;

  struct Impl;

 private:
  explicit JsbsimAeroModel(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// How the exported `<flight_control>` moves one angle input's surface: JSBSim's pilot
/// command c (fcs/<surface>-cmd-norm plus its trim command), summed and clipped to
/// [−1, 1], goes through an `aerosurface_scale` to the surface position the aerodynamics
/// read: δ = gain · (c > 0 ? c · max : −c · min) — min at c = −1, 0 at c = 0, max at
/// c = +1 (docs/jsbsim.md, "Flight control").
struct JsbsimSurfaceGearing {
  /// The set's input name ("de", "da", ...).
  std::string input;
  /// Surface position at c = −1 and c = +1 [rad] (written in degrees for a degree set);
  /// min < 0 < max.
  double min_rad = -0.5235987755982988;
  double max_rad = 0.5235987755982988;
  /// Sign (or scale) between JSBSim's command and the set's input: −1 when the set's
  /// positive deflection is the opposite of JSBSim's positive command (see docs/jsbsim.md
  /// for the stock aircraft's conventions); finite, ≠ 0.
  double gain = 1.0;
};

/// JSBSim's aircraft-file release status (`fdm_config release`): ALPHA and BETA make
/// JSBSim print a warning that the model is pre-production; PRODUCTION does not.
enum class JsbsimRelease { kAlpha, kBeta, kProduction };
/// "ALPHA", "BETA", "PRODUCTION".
const char* ToString(JsbsimRelease release);
/// Case-insensitive "alpha", "beta", "production".
bool ParseJsbsimRelease(const std::string& text, JsbsimRelease* release);

/// Options of writing a DerivativeSet as a JSBSim aircraft.
struct JsbsimWriteOptions {
  /// Property (without unit suffix) per input name; inputs not listed use the defaults
  /// de → fcs/elevator-pos, da → fcs/left-aileron-pos, dr → fcs/rudder-pos, df/flap/flaps →
  /// fcs/flap-pos, dsb/speedbrake → fcs/speedbrake-pos, other → fcs/mlid/<name>-pos. The
  /// suffix -rad or -deg follows the set's angle unit.
  std::vector<std::pair<std::string, std::string>> input_properties;
  /// Aircraft name (fdm_config name attribute); empty → the set's name.
  std::string aircraft_name;
  /// Author written in the fileheader.
  std::string author = "mlid";
  /// Which inputs are not angles (as aircraft::DerivativeSetModel reads them): written
  /// as <base>-norm (or fcs/mlid/<name>), never rescaled.
  aircraft::DerivativeSetModelOptions model_options;
  /// The file's release status; BETA by default, as the numbers come from identification
  /// and have not been qualified by the person who flies them.
  JsbsimRelease release = JsbsimRelease::kBeta;
  /// Mass properties written to `<mass_balance>`; empty: the set's. One of them is
  /// required (JSBSim divides by the weight: an empty mass_balance stops it with SIGFPE).
  std::optional<aircraft::MassProperties> mass;
  /// Gearing of the angle inputs that `<flight_control>` drives; an angle input not
  /// listed gets JsbsimSurfaceGearing's defaults (±30°, gain 1).
  std::vector<JsbsimSurfaceGearing> surfaces;
  /// The engine to write as `<propulsion>` (docs/jsbsim.md, "Propulsion"): a JSBSim
  /// electric engine with a direct thruster (thrust [lbf] = power [ft·lbf/s]), so that
  /// thrust = throttle · T_max at sea level; the density lapse (ρ/ρ₀)^k is applied to
  /// the throttle position in `<flight_control>`. The engine lag τ is not written (JSBSim's
  /// electric engine responds at once). Empty or T_max = 0: no propulsion (JSBSim then
  /// cannot trim level flight: its udot axis moves the throttle). The engine and thruster
  /// definitions are separate files (JsbsimEngineFiles; JSBSim.xsd does not allow them
  /// inline).
  std::optional<aircraft::EngineOptions> engine;

  /// False, with a message naming the field, for a gearing with min ≥ 0, max ≤ 0 or a
  /// zero or non-finite gain, a gearing of a non-angle input, invalid mass properties, or
  /// an engine that AircraftModelOptions would refuse. (A gearing of an input the set does
  /// not have is refused by JsbsimText, which knows the set.)
  bool IsValid(std::string* error) const;
};

/// The input bindings that read back what JsbsimText writes for `set` (one per input).
std::vector<JsbsimInputBinding> JsbsimInputBindings(const aircraft::DerivativeSet& set,
                                                    const JsbsimWriteOptions& options = {});

/// The set as a JSBSim fdm_config that validates against JSBSim.xsd and loads, trims and
/// flies in JSBSim unchanged (docs/jsbsim.md): fileheader, metrics with AERORP,
/// mass_balance (with negated_crossproduct_inertia="false" and Ixz = ∫xz dm, as mlid's
/// MassProperties), an empty ground_reactions (the loader requires the element),
/// propulsion when options.engine has thrust, flight_control routing JSBSim's pilot and
/// trim commands to the surfaces (JsbsimSurfaceGearing), and aerodynamics. Each term
/// becomes one dimensional `<function name="aero/coefficient/<derivative>">` = q̄S [× b
/// or c̄ for moments] × its regressor properties × its value (a `<value>` or a `<table>`
/// over at most three independent variables; variables with one breakpoint are dropped).
/// Normalised rates are written as helper functions
/// aero/mlid/{phat,qhat,rhat,alphadot_hat,betadot_hat} (rate × ci2vel or bi2vel, or ×
/// c̄/(2V0), b/(2V0) for reference-speed sets). Stability sets write X/Y/Z with
/// frame="STABILITY" (CD on X, CY on Y, CL on Z: positive aft and up, as JSBSim defines
/// that frame); body sets write X/Y/Z in body axes. Angles of a degree set read -deg
/// properties, so no derivative is rescaled. Throws InputError when the set or the
/// options are invalid, neither has mass properties, or a table has more than three
/// variables.
std::string JsbsimText(const aircraft::DerivativeSet& set,
                       const JsbsimWriteOptions& options = JsbsimWriteOptions());
/// The engine and thruster files the aircraft file's `<propulsion>` names, as (path
/// relative to the aircraft file's folder, text): "Engines/mlid_thrust.xml" (an
/// electric_engine) and "Engines/mlid_direct.xml" (a direct thruster). Empty without an
/// engine. JSBSim looks for them in the aircraft's Engines/ folder first.
std::vector<std::pair<std::string, std::string>> JsbsimEngineFiles(
    const aircraft::DerivativeSet& set, const JsbsimWriteOptions& options = JsbsimWriteOptions());
/// Writes JsbsimText to `path` and JsbsimEngineFiles beside it (creating Engines/);
/// throws InputError naming the path when a file cannot be written.
void WriteJsbsim(const aircraft::DerivativeSet& set, const std::string& path,
                 const JsbsimWriteOptions& options = JsbsimWriteOptions());

/// The `<mass_balance>` of a JSBSim aircraft file as mlid mass properties (SI, body axes,
/// docs/jsbsim.md "Mass and inertia"): emptywt, the CG location and the inertias of the
/// empty aircraft. The product of inertia follows JSBSim's rule (FGMassBalance): with
/// negated_crossproduct_inertia absent or "true" the file's ixz is −∫xz dm, with "false"
/// it is +∫xz dm; the result's ixz_kgm2 is ∫xz dm either way. Point masses and tank
/// contents are not added (an aircraft file's `<pointmass>` elements are refused with
/// their line, so that a partial mass is never returned silently). Throws InputError
/// "file:line: ..." for malformed XML, no `<mass_balance>`, a missing or non-positive
/// emptywt or inertia, an unsupported unit, or a tensor that is not positive definite.
aircraft::MassProperties ReadJsbsimMassBalanceFile(const std::string& path);
aircraft::MassProperties ReadJsbsimMassBalanceString(const std::string& text,
                                                     const std::string& name);

}  // namespace mlid

#endif  // MLID_AERODB_JSBSIM_H_
