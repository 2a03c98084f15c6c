// SPDX-License-Identifier: Apache-2.0
// JsbsimText / WriteJsbsim: a derivative set as the aerodynamics of a JSBSim fdm_config.
#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "aerodb/jsbsim_units.h"
#include "mlid/aerodb/gridded_table.h"
#include "mlid/aerodb/jsbsim.h"
#include "mlid/aerodb/xml.h"
#include "mlid/aircraft/atmosphere.h"
#include "mlid/error.h"

namespace mlid {
namespace {

using aircraft::AeroConventions;
using aircraft::AeroTerm;
using aircraft::AngleUnit;
using aircraft::Coefficient;
using aircraft::CoefficientBuildup;
using aircraft::DerivativeSet;
using aircraft::ForceAxes;
using aircraft::RateNormalization;
using internal::jsbsim::kDegPerRad;
using internal::jsbsim::kFt;
using internal::jsbsim::kIn;
using internal::jsbsim::kLbm;
using internal::jsbsim::kPsf;
using internal::jsbsim::kSlugFt2;
using internal::jsbsim::kSlugFt3;

// JSBSim's electric engine: HP = P_W · throttle / 745.7, thrust of a direct thruster
// = HP · 550 [lbf] (FGElectric, FGThruster).
constexpr double kWattsPerHp = 745.7;
constexpr double kFtLbfPerSecPerHp = 550.0;

// Shortest round-trip decimal; −0 is written as 0.
std::string Num(double v) { return xml::FormatExact(v == 0.0 ? 0.0 : v); }

// A JSBSim property name piece: letters, digits, '_', '-', '.'.
std::string PropertyPiece(const std::string& name) {
  std::string out;
  for (char c : name) {
    out +=
        (std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.') ? c : '_';
  }
  return out.empty() ? "_" : out;
}

std::string InputBase(const std::string& input, const JsbsimWriteOptions& options) {
  for (const auto& [name, property] : options.input_properties) {
    if (name == input) return property;
  }
  static const std::map<std::string, std::string> defaults = {
      {"de", "fcs/elevator-pos"},    {"da", "fcs/left-aileron-pos"},
      {"dr", "fcs/rudder-pos"},      {"df", "fcs/flap-pos"},
      {"flap", "fcs/flap-pos"},      {"flaps", "fcs/flap-pos"},
      {"dsb", "fcs/speedbrake-pos"}, {"speedbrake", "fcs/speedbrake-pos"},
  };
  auto it = defaults.find(input);
  return it != defaults.end() ? it->second : "fcs/mlid/" + PropertyPiece(input) + "-pos";
}

// The property that carries an mlid variable, and the factor from the property's value to
// the variable's value (variable = factor × property).
struct PropertyOf {
  std::string property;
  double factor = 1.0;
};

PropertyOf VariableProperty(const std::string& variable, const DerivativeSet& set,
                            const JsbsimWriteOptions& options) {
  const bool deg = set.conventions.angle_unit == AngleUnit::kDegree;
  if (variable == "alpha") return {deg ? "aero/alpha-deg" : "aero/alpha-rad", 1.0};
  if (variable == "beta") return {deg ? "aero/beta-deg" : "aero/beta-rad", 1.0};
  if (variable == "mach") return {"velocities/mach", 1.0};
  if (variable == "altitude_m") return {"position/h-sl-meters", 1.0};
  if (variable == "qbar_pa") return {"aero/qbar-psf", kPsf};
  if (variable == "tas_mps") return {"velocities/vt-fps", kFt};
  if (variable == "phat" || variable == "qhat" || variable == "rhat" ||
      variable == "alphadot_hat" || variable == "betadot_hat") {
    return {"aero/mlid/" + variable, 1.0};
  }
  for (const JsbsimInputBinding& b : JsbsimInputBindings(set, options)) {
    if (b.input == variable) return {b.property, 1.0};
  }
  throw InputError("JSBSim export of '" + set.name + "': unknown variable '" + variable + "'");
}

bool IsAngleInput(const std::string& input, const JsbsimWriteOptions& options) {
  const std::vector<std::string>& non = options.model_options.non_angle_inputs;
  return std::find(non.begin(), non.end(), input) == non.end();
}

// JSBSim's pilot command and trim command of a surface property base ("" when JSBSim
// has no trim command for it); surfaces JSBSim does not know get a command property of
// their own, fcs/mlid/<input>-cmd-norm, declared in <flight_control>.
struct SurfaceCommand {
  std::string command;
  std::string trim;
  bool declared = false;
};

SurfaceCommand CommandOf(const std::string& input, const std::string& base) {
  if (base == "fcs/elevator-pos") return {"fcs/elevator-cmd-norm", "fcs/pitch-trim-cmd-norm"};
  if (base == "fcs/left-aileron-pos" || base == "fcs/aileron-pos") {
    return {"fcs/aileron-cmd-norm", "fcs/roll-trim-cmd-norm"};
  }
  if (base == "fcs/rudder-pos") return {"fcs/rudder-cmd-norm", "fcs/yaw-trim-cmd-norm"};
  if (base == "fcs/flap-pos") return {"fcs/flap-cmd-norm", ""};
  if (base == "fcs/speedbrake-pos") return {"fcs/speedbrake-cmd-norm", ""};
  return {"fcs/mlid/" + PropertyPiece(input) + "-cmd-norm", "", true};
}

JsbsimSurfaceGearing GearingOf(const std::string& input, const JsbsimWriteOptions& options) {
  for (const JsbsimSurfaceGearing& g : options.surfaces) {
    if (g.input == input) return g;
  }
  JsbsimSurfaceGearing g;
  g.input = input;
  return g;
}

}  // namespace

std::vector<JsbsimInputBinding> JsbsimInputBindings(const DerivativeSet& set,
                                                    const JsbsimWriteOptions& options) {
  const bool deg = set.conventions.angle_unit == AngleUnit::kDegree;
  std::vector<JsbsimInputBinding> bindings;
  for (const std::string& input : set.input_names) {
    const bool angle = std::find(options.model_options.non_angle_inputs.begin(),
                                 options.model_options.non_angle_inputs.end(),
                                 input) == options.model_options.non_angle_inputs.end();
    const std::string base = InputBase(input, options);
    if (!angle) {
      bindings.push_back({input,
                          base == "fcs/mlid/" + PropertyPiece(input) + "-pos"
                              ? "fcs/mlid/" + PropertyPiece(input)
                              : base + "-norm",
                          1.0});
    } else {
      bindings.push_back({input, base + (deg ? "-deg" : "-rad"), deg ? kDegPerRad : 1.0});
    }
  }
  return bindings;
}

const char* ToString(JsbsimRelease release) {
  switch (release) {
    case JsbsimRelease::kAlpha:
      return "ALPHA";
    case JsbsimRelease::kBeta:
      return "BETA";
    case JsbsimRelease::kProduction:
      return "PRODUCTION";
  }
  return "BETA";
}

bool ParseJsbsimRelease(const std::string& text, JsbsimRelease* release) {
  std::string lower;
  for (char c : text) lower += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (lower == "alpha") {
    *release = JsbsimRelease::kAlpha;
  } else if (lower == "beta") {
    *release = JsbsimRelease::kBeta;
  } else if (lower == "production") {
    *release = JsbsimRelease::kProduction;
  } else {
    return false;
  }
  return true;
}

bool JsbsimWriteOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  for (const JsbsimSurfaceGearing& g : surfaces) {
    const std::string f = "surfaces['" + g.input + "']";
    if (!IsAngleInput(g.input, *this)) {
      return fail(f + ": '" + g.input + "' is not an angle input (model_options.non_angle_inputs)");
    }
    if (!(std::isfinite(g.min_rad) && g.min_rad < 0.0)) return fail(f + ".min_rad must be < 0");
    if (!(std::isfinite(g.max_rad) && g.max_rad > 0.0)) return fail(f + ".max_rad must be > 0");
    if (!(std::isfinite(g.gain) && g.gain != 0.0)) return fail(f + ".gain must be finite and != 0");
  }
  if (mass) {
    std::string m;
    if (!mass->IsValid(&m)) return fail("mass: " + m);
  }
  if (engine) {
    aircraft::AircraftModelOptions o;
    o.engine = *engine;
    std::string m;
    if (!o.IsValid(&m)) return fail(m);
  }
  return true;
}

namespace {

// JsbsimText's steps, in the order the file is written.
class JsbsimWriter {
 public:
  JsbsimWriter(const DerivativeSet& set, const JsbsimWriteOptions& options)
      : set_(set), options_(options), conv_(set.conventions) {}

  std::string Text() {
    WriteHeader();
    WriteMetrics();
    WriteMassBalance();
    // JSBSim's loader requires the element (JSBSim.xsd does not): "No ground_reactions
    // element was found in the aircraft config file."
    out_ << "  <ground_reactions/>\n";
    WritePropulsion();
    WriteFlightControl();
    out_ << "  <aerodynamics>\n";
    WriteRateFunctions();
    WriteAxes();
    out_ << "  </aerodynamics>\n</fdm_config>\n";
    return out_.str();
  }

 private:
  // One axis of the aerodynamics: the coefficient it sums, its frame (or none: body axes)
  // and the moment arm property (or none: a force).
  struct AxisOut {
    Coefficient coefficient;
    std::string axis;
    std::string frame;
    std::string length;
  };

  void WriteHeader() {
    const std::string name = options_.aircraft_name.empty() ? set_.name : options_.aircraft_name;
    out_ << "<?xml version=\"1.0\"?>\n"
         << "<fdm_config name=\"" << xml::Escape(name) << "\" version=\"2.0\" release=\""
         << ToString(options_.release) << "\">\n"
         << "  <fileheader>\n    <author>" << xml::Escape(options_.author) << "</author>\n"
         << "    <description>" << xml::Escape(set_.name)
         << ": aerodynamics written by mlid from a derivative set. Provenance: "
         << xml::Escape(set_.provenance.empty() ? "not stated" : set_.provenance)
         << "</description>\n  </fileheader>\n";
  }

  void WriteMetrics() {
    const Eigen::Vector3d& mrp = conv_.moment_reference_m;
    out_ << "  <metrics>\n"
         << "    <wingarea unit=\"FT2\">" << Num(conv_.reference_area_m2 / (kFt * kFt))
         << "</wingarea>\n"
         << "    <wingspan unit=\"FT\">" << Num(conv_.span_m / kFt) << "</wingspan>\n"
         << "    <chord unit=\"FT\">" << Num(conv_.chord_m / kFt) << "</chord>\n"
         << "    <location name=\"AERORP\" unit=\"IN\">\n"
         << "      <x>" << Num(-mrp.x() / kIn) << "</x>\n      <y>" << Num(mrp.y() / kIn)
         << "</y>\n      <z>" << Num(-mrp.z() / kIn) << "</z>\n    </location>\n  </metrics>\n";
  }

  // JSBSim builds the tensor [[Ixx, ., −ixz], ., [−ixz, ., Izz]] from the file's ixz when
  // negated_crossproduct_inertia="false" and [[Ixx, ., +ixz], ...] when it is absent or
  // "true" (FGMassBalance::ReadInertiaMatrix). mlid's tensor has −Ixz with Ixz = ∫xz dm
  // (which is the same in the structural frame: x and z both flip), so the attribute is
  // written "false" and ixz = ∫xz dm.
  void WriteMassBalance() {
    const aircraft::MassProperties& m = options_.mass ? *options_.mass : *set_.mass;
    out_ << "  <mass_balance negated_crossproduct_inertia=\"false\">\n"
         << "    <documentation>Inertias about the CG in body axes; ixz = +integral of x z dm "
            "(negated_crossproduct_inertia=\"false\": JSBSim enters it as -ixz in the "
            "tensor)</documentation>\n"
         << "    <ixx unit=\"SLUG*FT2\">" << Num(m.ixx_kgm2 / kSlugFt2) << "</ixx>\n"
         << "    <iyy unit=\"SLUG*FT2\">" << Num(m.iyy_kgm2 / kSlugFt2) << "</iyy>\n"
         << "    <izz unit=\"SLUG*FT2\">" << Num(m.izz_kgm2 / kSlugFt2) << "</izz>\n"
         << "    <ixz unit=\"SLUG*FT2\">" << Num(m.ixz_kgm2 / kSlugFt2) << "</ixz>\n"
         << "    <emptywt unit=\"LBS\">" << Num(m.mass_kg / kLbm) << "</emptywt>\n"
         << "    <location name=\"CG\" unit=\"IN\">\n      <x>" << Num(-m.cg_m.x() / kIn)
         << "</x>\n      <y>" << Num(m.cg_m.y() / kIn) << "</y>\n      <z>"
         << Num(-m.cg_m.z() / kIn) << "</z>\n    </location>\n  </mass_balance>\n";
  }

  bool HasEngine() const { return options_.engine && options_.engine->max_thrust_n > 0.0; }

  // One electric engine with a direct thruster at the engine's position, pointing along
  // its thrust line: pitch = asin(−d_z) (nose up positive), yaw = atan2(d_y, d_x), as
  // JSBSim's FGForce rotates the thruster's x axis.
  void WritePropulsion() {
    if (!HasEngine()) return;
    const aircraft::EngineOptions& e = *options_.engine;
    const Eigen::Vector3d d = e.direction_body.normalized();
    out_ << "  <propulsion>\n"
         << "    <engine file=\"mlid_thrust\">\n"
         << "      <description>thrust = throttle-pos-norm x " << Num(e.max_thrust_n)
         << " N (Engines/mlid_thrust.xml, Engines/mlid_direct.xml)</description>\n"
         << "      <thruster file=\"mlid_direct\">\n"
         << "        <location unit=\"IN\">\n          <x>" << Num(-e.position_m.x() / kIn)
         << "</x>\n          <y>" << Num(e.position_m.y() / kIn) << "</y>\n          <z>"
         << Num(-e.position_m.z() / kIn) << "</z>\n        </location>\n"
         << "        <orient unit=\"DEG\">\n          <roll>0</roll>\n          <pitch>"
         << Num(std::asin(std::clamp(-d.z(), -1.0, 1.0)) * kDegPerRad)
         << "</pitch>\n          <yaw>" << Num(std::atan2(d.y(), d.x()) * kDegPerRad)
         << "</yaw>\n        </orient>\n      </thruster>\n    </engine>\n  </propulsion>\n";
  }

  // Pilot and trim commands to the surfaces the aerodynamics read: per angle input a
  // summer (command + trim, clipped to ±1) and an aerosurface_scale to the surface
  // property; with a density lapse, the throttle position (ρ/ρ0)^k × command.
  void WriteFlightControl() {
    const bool deg = conv_.angle_unit == AngleUnit::kDegree;
    const double unit = deg ? kDegPerRad : 1.0;
    out_ << "  <flight_control name=\"mlid\">\n";
    const std::vector<JsbsimInputBinding> bindings = JsbsimInputBindings(set_, options_);
    // Properties JSBSim does not define: declared so that the aerodynamics can read them.
    for (size_t i = 0; i < set_.input_names.size(); ++i) {
      const std::string& input = set_.input_names[i];
      if (IsAngleInput(input, options_)) {
        const SurfaceCommand c = CommandOf(input, InputBase(input, options_));
        if (c.declared) out_ << "    <property value=\"0\">" << c.command << "</property>\n";
      } else if (bindings[i].property.rfind("fcs/mlid/", 0) == 0) {
        out_ << "    <property value=\"0\">" << bindings[i].property << "</property>\n";
      }
    }
    for (size_t i = 0; i < set_.input_names.size(); ++i) {
      const std::string& input = set_.input_names[i];
      if (!IsAngleInput(input, options_)) continue;
      const SurfaceCommand c = CommandOf(input, InputBase(input, options_));
      const JsbsimSurfaceGearing g = GearingOf(input, options_);
      const std::string piece = PropertyPiece(input);
      out_ << "    <channel name=\"" << xml::Escape(input) << "\">\n"
           << "      <summer name=\"fcs/mlid/" << piece << "-cmd-sum\">\n"
           << "        <input>" << c.command << "</input>\n";
      if (!c.trim.empty()) out_ << "        <input>" << c.trim << "</input>\n";
      out_ << "        <clipto>\n          <min>-1</min>\n          <max>1</max>\n"
           << "        </clipto>\n      </summer>\n"
           << "      <aerosurface_scale name=\"fcs/mlid/" << piece << "-scale\">\n"
           << "        <input>fcs/mlid/" << piece << "-cmd-sum</input>\n"
           << "        <domain>\n          <min>-1</min>\n          <max>1</max>\n"
           << "        </domain>\n        <range>\n          <min>" << Num(g.min_rad * unit)
           << "</min>\n          <max>" << Num(g.max_rad * unit) << "</max>\n        </range>\n";
      if (g.gain != 1.0) out_ << "        <gain>" << Num(g.gain) << "</gain>\n";
      out_ << "        <output>" << bindings[i].property << "</output>\n"
           << "      </aerosurface_scale>\n    </channel>\n";
    }
    if (HasEngine() && options_.engine->density_exponent != 0.0) {
      const double rho0 = aircraft::IsaConstants::kSeaLevelDensityKgM3 / kSlugFt3;
      out_ << "    <channel name=\"throttle\">\n"
           << "      <fcs_function name=\"fcs/mlid/throttle-lapse\">\n"
           << "        <description>throttle position = command x (rho/rho0)^k</description>\n"
           << "        <function>\n          <product>\n"
           << "            <property>fcs/throttle-cmd-norm</property>\n"
           << "            <pow>\n              <quotient>\n"
           << "                <property>atmosphere/rho-slugs_ft3</property>\n"
           << "                <value>" << Num(rho0) << "</value>\n"
           << "              </quotient>\n              <value>"
           << Num(options_.engine->density_exponent) << "</value>\n            </pow>\n"
           << "          </product>\n        </function>\n"
           << "        <output>fcs/throttle-pos-norm</output>\n"
           << "      </fcs_function>\n    </channel>\n";
    }
    out_ << "  </flight_control>\n";
  }

  // Helper functions: the normalised rates the set reads.
  void WriteRateFunctions() {
    std::set<std::string> used;
    for (const CoefficientBuildup& b : set_.coefficients) {
      for (const AeroTerm& t : b.terms) {
        used.insert(t.regressor.begin(), t.regressor.end());
        used.insert(t.value.variables().begin(), t.value.variables().end());
      }
    }
    const bool reference = conv_.rate_normalization == RateNormalization::kReferenceSpeed;
    struct Rate {
      const char* name;
      const char* rate;
      bool longitudinal;
    };
    const Rate rates[] = {{"phat", "velocities/p-aero-rad_sec", false},
                          {"qhat", "velocities/q-aero-rad_sec", true},
                          {"rhat", "velocities/r-aero-rad_sec", false},
                          {"alphadot_hat", "aero/alphadot-rad_sec", true},
                          {"betadot_hat", "aero/betadot-rad_sec", false}};
    for (const Rate& r : rates) {
      if (used.count(r.name) == 0) continue;
      const double length = r.longitudinal ? conv_.chord_m : conv_.span_m;
      out_ << "    <function name=\"aero/mlid/" << r.name << "\">\n      <description>" << r.name
           << " = rate × " << (r.longitudinal ? "c" : "b") << " / (2 " << (reference ? "V0" : "V")
           << ")</description>\n      <product>\n        <property>" << r.rate << "</property>\n";
      if (reference) {
        out_ << "        <value>" << Num(length / (2.0 * conv_.reference_speed_mps))
             << "</value>\n";
      } else {
        out_ << "        <property>" << (r.longitudinal ? "aero/ci2vel" : "aero/bi2vel")
             << "</property>\n";
      }
      out_ << "      </product>\n    </function>\n";
    }
  }

  // One axis per coefficient, one dimensional function per term.
  void WriteAxes() {
    std::vector<AxisOut> axes;
    if (conv_.force_axes == ForceAxes::kStability) {
      axes = {{Coefficient::kCD, "X", "STABILITY", ""},
              {Coefficient::kCY, "Y", "STABILITY", ""},
              {Coefficient::kCL, "Z", "STABILITY", ""}};
    } else {
      axes = {{Coefficient::kCX, "X", "", ""},
              {Coefficient::kCY, "Y", "", ""},
              {Coefficient::kCZ, "Z", "", ""}};
    }
    axes.push_back({Coefficient::kCl, "ROLL", "", "metrics/bw-ft"});
    axes.push_back({Coefficient::kCm, "PITCH", "", "metrics/cbarw-ft"});
    axes.push_back({Coefficient::kCn, "YAW", "", "metrics/bw-ft"});
    for (const AxisOut& a : axes) {
      const CoefficientBuildup* b = set_.FindCoefficient(a.coefficient);
      if (b == nullptr || b->terms.empty()) continue;
      out_ << "    <axis name=\"" << a.axis << "\"";
      if (!a.frame.empty()) out_ << " frame=\"" << a.frame << "\"";
      out_ << ">\n";
      for (const AeroTerm& t : b->terms) WriteTerm(a, t);
      out_ << "    </axis>\n";
    }
  }

  // A term: q̄ S [arm] × its regressors' properties × its value.
  void WriteTerm(const AxisOut& a, const AeroTerm& t) {
    std::string regressor;
    for (const std::string& r : t.regressor) regressor += (regressor.empty() ? "" : " ") + r;
    out_ << "      <function name=\"aero/coefficient/" << PropertyPiece(t.derivative)
         << "\">\n        <description>" << xml::Escape(t.derivative) << ": "
         << aircraft::ToString(a.coefficient) << " term"
         << (regressor.empty() ? "" : " × " + xml::Escape(regressor));
    if (a.coefficient == Coefficient::kCD || a.coefficient == Coefficient::kCL) {
      out_ << " (stability axes: X positive aft, Z positive up)";
    }
    out_ << "</description>\n        <product>\n"
         << "          <property>aero/qbar-area</property>\n";
    if (!a.length.empty()) out_ << "          <property>" << a.length << "</property>\n";
    double factor = 1.0;
    for (const std::string& r : t.regressor) {
      const PropertyOf p = VariableProperty(r, set_, options_);
      out_ << "          <property>" << p.property << "</property>\n";
      factor *= p.factor;
    }
    if (factor != 1.0) out_ << "          <value>" << Num(factor) << "</value>\n";
    WriteTermValue(t);
    out_ << "        </product>\n      </function>\n";
  }

  // The value: a constant, or a table over the variables with more than one breakpoint.
  void WriteTermValue(const AeroTerm& t) {
    const GriddedTable& g = t.value;
    std::vector<int> kept;
    for (int d = 0; d < g.dimensions(); ++d) {
      if (g.breakpoints()[d].size() > 1) kept.push_back(d);
    }
    if (kept.size() > 3) {
      throw InputError("JSBSim export of '" + set_.name + "': the table of " + t.derivative +
                       " has " + std::to_string(kept.size()) +
                       " variables; JSBSim tables hold at most three");
    }
    if (kept.empty()) {
      out_ << "          <value>" << Num(g.at(0)) << "</value>\n";
      return;
    }
    // JSBSim roles: 1-D row; 2-D row, column; 3-D table, row, column (last fastest).
    const int n = static_cast<int>(kept.size());
    std::vector<PropertyOf> props;
    for (int d : kept) props.push_back(VariableProperty(g.variables()[d], set_, options_));
    const char* roles1[] = {"row"};
    const char* roles2[] = {"row", "column"};
    const char* roles3[] = {"table", "row", "column"};
    const char** roles = n == 1 ? roles1 : n == 2 ? roles2 : roles3;
    out_ << "          <table>\n";
    // JSBSim lists row, column, table.
    const int order3[] = {1, 2, 0};
    for (int i = 0; i < n; ++i) {
      const int k = n == 3 ? order3[i] : i;
      out_ << "            <independentVar lookup=\"" << roles[k] << "\">" << props[k].property
           << "</independentVar>\n";
    }
    auto bp = [&](int k, int i) { return g.breakpoints()[kept[k]][i] / props[k].factor; };
    auto value = [&](const std::vector<int>& kept_index) {
      std::vector<int> index(g.dimensions(), 0);
      for (int k = 0; k < n; ++k) index[kept[k]] = kept_index[k];
      return g.at(g.FlatIndex(index));
    };
    auto size = [&](int k) { return static_cast<int>(g.breakpoints()[kept[k]].size()); };
    auto table_2d = [&](int row_k, int col_k, std::vector<int> index, const std::string& attr) {
      out_ << "            <tableData" << attr << ">\n              ";
      for (int j = 0; j < size(col_k); ++j) out_ << "  " << Num(bp(col_k, j));
      out_ << "\n";
      for (int i = 0; i < size(row_k); ++i) {
        index[row_k] = i;
        out_ << "              " << Num(bp(row_k, i));
        for (int j = 0; j < size(col_k); ++j) {
          index[col_k] = j;
          out_ << "  " << Num(value(index));
        }
        out_ << "\n";
      }
      out_ << "            </tableData>\n";
    };
    if (n == 1) {
      out_ << "            <tableData>\n";
      for (int i = 0; i < size(0); ++i) {
        out_ << "              " << Num(bp(0, i)) << "  " << Num(value({i})) << "\n";
      }
      out_ << "            </tableData>\n";
    } else if (n == 2) {
      table_2d(0, 1, {0, 0}, "");
    } else {
      for (int k = 0; k < size(0); ++k) {
        table_2d(1, 2, {k, 0, 0}, " breakPoint=\"" + Num(bp(0, k)) + "\"");
      }
    }
    out_ << "          </table>\n";
  }

  const DerivativeSet& set_;
  const JsbsimWriteOptions& options_;
  const AeroConventions& conv_;
  std::ostringstream out_;
};

}  // namespace

std::string JsbsimText(const DerivativeSet& set, const JsbsimWriteOptions& options) {
  std::string error;
  if (!set.IsValid(&error)) throw InputError("JSBSim export of '" + set.name + "': " + error);
  if (!options.IsValid(&error)) {
    throw InputError("JSBSim export of '" + set.name + "': options: " + error);
  }
  for (const JsbsimSurfaceGearing& g : options.surfaces) {
    if (std::find(set.input_names.begin(), set.input_names.end(), g.input) ==
        set.input_names.end()) {
      throw InputError("JSBSim export of '" + set.name + "': options: surfaces['" + g.input +
                       "']: the set has no input '" + g.input + "'");
    }
  }
  if (!options.mass && !set.mass) {
    throw InputError("JSBSim export of '" + set.name +
                     "': no mass properties (a [mass] table in the derivative set or its "
                     "mapping, or the flight file's mass); JSBSim needs the weight and "
                     "inertia (an empty <mass_balance/> stops it with SIGFPE)");
  }
  return JsbsimWriter(set, options).Text();
}

std::vector<std::pair<std::string, std::string>> JsbsimEngineFiles(
    const DerivativeSet& set, const JsbsimWriteOptions& options) {
  if (!options.engine || !(options.engine->max_thrust_n > 0.0)) return {};
  std::string error;
  if (!options.IsValid(&error)) {
    throw InputError("JSBSim export of '" + set.name + "': options: " + error);
  }
  const double thrust_lbf = options.engine->max_thrust_n / internal::jsbsim::kLbf;
  const double power_w = thrust_lbf * kWattsPerHp / kFtLbfPerSecPerHp;
  std::ostringstream engine;
  engine << "<?xml version=\"1.0\"?>\n<!-- written by mlid for '" << xml::Escape(set.name)
         << "': with the direct thruster of mlid_direct.xml, thrust [lbf] = power [ft lbf/s] = "
         << Num(thrust_lbf) << " lbf (" << Num(options.engine->max_thrust_n)
         << " N) x throttle -->\n<electric_engine name=\"mlid_thrust\">\n"
         << "  <power unit=\"WATTS\">" << Num(power_w) << "</power>\n</electric_engine>\n";
  const std::string thruster =
      "<?xml version=\"1.0\"?>\n<!-- written by mlid: thrust equals the engine's output -->\n"
      "<direct name=\"mlid_direct\">\n</direct>\n";
  return {{"Engines/mlid_thrust.xml", engine.str()}, {"Engines/mlid_direct.xml", thruster}};
}

void WriteJsbsim(const DerivativeSet& set, const std::string& path,
                 const JsbsimWriteOptions& options) {
  const std::string text = JsbsimText(set, options);
  std::ofstream file(path, std::ios::binary);
  file << text;
  if (!file) throw InputError(Located(path, 0, "cannot write the JSBSim file"));
  const std::filesystem::path folder = std::filesystem::path(path).parent_path();
  for (const auto& [relative, content] : JsbsimEngineFiles(set, options)) {
    const std::filesystem::path target = folder / relative;
    std::error_code ec;
    std::filesystem::create_directories(target.parent_path(), ec);
    std::ofstream out(target, std::ios::binary);
    out << content;
    if (!out) throw InputError(Located(target.string(), 0, "cannot write the JSBSim engine file"));
  }
}

}  // namespace mlid
