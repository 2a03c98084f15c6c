// SPDX-License-Identifier: Apache-2.0
// DAVE-ML export of a DerivativeSet, the CSV of its tables, and the AeroModel adapter
// that reads such a file back.
#include <algorithm>
#include <cmath>
#include <ctime>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include "mlid/aerodb/daveml.h"
#include "mlid/aerodb/xml.h"
#include "mlid/error.h"

namespace mlid {
namespace {

using aircraft::AeroConventions;
using aircraft::AeroLoads;
using aircraft::AeroState;
using aircraft::AeroTerm;
using aircraft::AngleUnit;
using aircraft::Coefficient;
using aircraft::CoefficientBuildup;
using aircraft::DerivativeSet;
using aircraft::ForceAxes;
using aircraft::RateNormalization;

constexpr double kPi = 3.14159265358979323846;
constexpr double kDegPerRad = 180.0 / kPi;

// The state fields an input variable of the file can carry.
enum StateField {
  kAlpha,
  kBeta,
  kAlphaDot,
  kBetaDot,
  kP,
  kQ,
  kR,
  kTas,
  kMach,
  kQbar,
  kAltitude,
};

struct StandardInput {
  const char* var_id;
  const char* units;
  StateField field;
  double scale;  // file value = scale × SI value
  const char* description;
};

const std::vector<StandardInput>& StandardInputs() {
  static const std::vector<StandardInput> table = {
      {"angleOfAttack_r", "rad", kAlpha, 1.0, "angle of attack, body axes, +ANU"},
      {"angleOfAttack_d", "deg", kAlpha, kDegPerRad, "angle of attack, body axes, +ANU"},
      {"angleOfSideslip_r", "rad", kBeta, 1.0, "angle of sideslip, +ANL"},
      {"angleOfSideslip_d", "deg", kBeta, kDegPerRad, "angle of sideslip, +ANL"},
      {"angleOfAttackRate_r_s", "rad_s", kAlphaDot, 1.0, "rate of the angle of attack"},
      {"angleOfSideslipRate_r_s", "rad_s", kBetaDot, 1.0, "rate of the angle of sideslip"},
      {"bodyRollRate_r_s", "rad_s", kP, 1.0, "body-axis roll rate p relative to the air"},
      {"bodyPitchRate_r_s", "rad_s", kQ, 1.0, "body-axis pitch rate q relative to the air"},
      {"bodyYawRate_r_s", "rad_s", kR, 1.0, "body-axis yaw rate r relative to the air"},
      {"trueAirspeed_m_s", "m_s", kTas, 1.0, "true airspeed"},
      {"mach", "nd", kMach, 1.0, "Mach number"},
      {"dynamicPressure_Pa", "Pa", kQbar, 1.0, "dynamic pressure"},
      {"altitudeMSL_m", "m", kAltitude, 1.0, "geometric altitude above mean sea level"},
  };
  return table;
}

double FieldValue(const AeroState<double>& s, StateField f) {
  switch (f) {
    case kAlpha:
      return s.alpha_rad;
    case kBeta:
      return s.beta_rad;
    case kAlphaDot:
      return s.alpha_dot_rad_s;
    case kBetaDot:
      return s.beta_dot_rad_s;
    case kP:
      return s.p_rad_s;
    case kQ:
      return s.q_rad_s;
    case kR:
      return s.r_rad_s;
    case kTas:
      return s.true_airspeed_mps;
    case kMach:
      return s.mach;
    case kQbar:
      return s.dynamic_pressure_pa;
    case kAltitude:
      return s.altitude_m;
  }
  return 0.0;
}

const char* OutputId(Coefficient c) {
  switch (c) {
    case Coefficient::kCD:
      return "totalCoefficientOfDrag";
    case Coefficient::kCL:
      return "totalCoefficientOfLift";
    case Coefficient::kCX:
      return "totalCoefficientOfForceX";
    case Coefficient::kCY:
      return "totalCoefficientOfSideForce";
    case Coefficient::kCZ:
      return "totalCoefficientOfForceZ";
    case Coefficient::kCl:
      return "totalCoefficientOfRoll";
    case Coefficient::kCm:
      return "totalCoefficientOfPitch";
    case Coefficient::kCn:
      return "totalCoefficientOfYaw";
  }
  return "";
}

// The six coefficients of a set in output order: force axes, then moments.
std::array<Coefficient, 6> OutputCoefficients(ForceAxes axes) {
  if (axes == ForceAxes::kStability) {
    return {Coefficient::kCD, Coefficient::kCY, Coefficient::kCL,
            Coefficient::kCl, Coefficient::kCm, Coefficient::kCn};
  }
  return {Coefficient::kCX, Coefficient::kCY, Coefficient::kCZ,
          Coefficient::kCl, Coefficient::kCm, Coefficient::kCn};
}

// An XML ID from a name: letters, digits, '_', '-', '.'; a leading digit gets '_'.
std::string XmlId(const std::string& name) {
  std::string id;
  for (char c : name) {
    id +=
        (std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.') ? c : '_';
  }
  if (id.empty() || std::isdigit(static_cast<unsigned char>(id[0])) || id[0] == '-' ||
      id[0] == '.') {
    id = "_" + id;
  }
  return id;
}

std::string Num(double v) { return xml::FormatExact(v); }

bool IsAngleInput(const std::string& input, const aircraft::DerivativeSetModelOptions& o) {
  return std::find(o.non_angle_inputs.begin(), o.non_angle_inputs.end(), input) ==
         o.non_angle_inputs.end();
}

std::string Today() {
  std::time_t now = std::time(nullptr);
  std::tm utc{};
  gmtime_r(&now, &utc);
  char buffer[16];
  std::strftime(buffer, sizeof(buffer), "%Y-%m-%d", &utc);
  return buffer;
}

}  // namespace

std::array<double, 6> CoefficientsFromLoads(const AeroLoads<double>& loads,
                                            const AeroState<double>& state,
                                            const AeroConventions& conventions) {
  const double qs = state.dynamic_pressure_pa * conventions.reference_area_m2;
  const double x = loads.force_body_n.x(), y = loads.force_body_n.y(), z = loads.force_body_n.z();
  std::array<double, 6> c{};
  if (conventions.force_axes == ForceAxes::kStability) {
    const double ca = std::cos(state.alpha_rad), sa = std::sin(state.alpha_rad);
    c[0] = -(x * ca + z * sa) / qs;
    c[2] = -(-x * sa + z * ca) / qs;
  } else {
    c[0] = x / qs;
    c[2] = z / qs;
  }
  c[1] = y / qs;
  c[3] = loads.moment_body_nm.x() / (qs * conventions.span_m);
  c[4] = loads.moment_body_nm.y() / (qs * conventions.chord_m);
  c[5] = loads.moment_body_nm.z() / (qs * conventions.span_m);
  return c;
}

namespace {

// DaveMlText's steps, in the order the file is written. The ids are assigned first
// (AssignIds) and grow as breakpoint and table definitions are added.
class DaveMlWriter {
 public:
  DaveMlWriter(const DerivativeSet& set, const DaveMlWriteOptions& options)
      : set_(set),
        options_(options),
        conv_(set.conventions),
        degrees_(conv_.angle_unit == AngleUnit::kDegree),
        reference_speed_(conv_.rate_normalization == RateNormalization::kReferenceSpeed),
        angle_units_(degrees_ ? "deg" : "rad") {}

  std::string Text() {
    AssignIds();
    WriteFileHeader();
    WriteInputs();
    WriteReferenceGeometry();
    WriteNormalizedRates();
    WriteDerivatives();
    WriteBuildups();
    WriteBreakpoints();
    WriteTablesAndFunctions();
    WriteCheckData();
    return out_.str();
  }

 private:
  // Which mlid variables the set reads (regressors and table variables), and the varID
  // of each variable and term.
  void AssignIds() {
    for (const CoefficientBuildup& b : set_.coefficients) {
      for (const AeroTerm& t : b.terms) {
        used_.insert(t.regressor.begin(), t.regressor.end());
        used_.insert(t.value.variables().begin(), t.value.variables().end());
      }
    }
    var_id_ = {
        {"alpha", degrees_ ? "angleOfAttack_d" : "angleOfAttack_r"},
        {"beta", degrees_ ? "angleOfSideslip_d" : "angleOfSideslip_r"},
        {"mach", "mach"},
        {"altitude_m", "altitudeMSL_m"},
        {"qbar_pa", "dynamicPressure_Pa"},
        {"tas_mps", "trueAirspeed_m_s"},
        {"phat", "normalizedRollRate"},
        {"qhat", "normalizedPitchRate"},
        {"rhat", "normalizedYawRate"},
        {"alphadot_hat", "normalizedAngleOfAttackRate"},
        {"betadot_hat", "normalizedAngleOfSideslipRate"},
    };
    for (const StandardInput& s : StandardInputs()) ids_.insert(s.var_id);
    for (const std::string& input : set_.input_names) {
      std::string id = XmlId(input);
      if (ids_.count(id) > 0) id = "input_" + id;
      var_id_[input] = id;
      ids_.insert(id);
    }
    for (const CoefficientBuildup& b : set_.coefficients) {
      for (const AeroTerm& t : b.terms) {
        std::string id = XmlId(t.derivative);
        while (ids_.count(id) > 0) id += "_";
        term_id_[&t] = id;
        ids_.insert(id);
      }
    }
  }

  void WriteFileHeader() {
    out_ << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
            "<!DOCTYPE DAVEfunc PUBLIC \"-//AIAA//DTD for Flight Dynamic Models - Functions "
            "2.0//EN\" \"http://daveml.org/DTDs/2p0/DAVEfunc.dtd\">\n"
            "<DAVEfunc xmlns=\"http://daveml.org/2010/DAVEML\">\n";
    out_ << "  <fileHeader name=\"" << xml::Escape(set_.name) << "\">\n"
         << "    <author name=\"" << xml::Escape(options_.author) << "\" org=\"mlid\"/>\n"
         << "    <creationDate date=\"" << (options_.date.empty() ? Today() : options_.date)
         << "\"/>\n"
         << "    <description>" << xml::Escape(set_.name)
         << ": aerodynamic coefficients written by mlid. Provenance: "
         << xml::Escape(set_.provenance.empty() ? "not stated" : set_.provenance)
         << ". Conventions: force axes " << aircraft::ToString(conv_.force_axes)
         << ", rate normalisation " << aircraft::ToString(conv_.rate_normalization)
         << ", angles in " << angle_units_
         << "; moments in body axes about the moment reference point. Flight condition:";
    for (const auto& [name, value] : set_.condition)
      out_ << " " << xml::Escape(name) << " = " << Num(value);
    if (set_.condition.empty()) out_ << " not stated";
    out_ << ".</description>\n  </fileHeader>\n";
  }

  void WriteVariableDef(const std::string& id, const std::string& name, const std::string& units,
                        const std::string& attributes, const std::string& description,
                        const std::string& body) {
    out_ << "  <variableDef name=\"" << xml::Escape(name) << "\" varID=\"" << id << "\" units=\""
         << units << "\"" << attributes << ">\n";
    if (!description.empty()) {
      out_ << "    <description>" << xml::Escape(description) << "</description>\n";
    }
    out_ << body << "  </variableDef>\n";
  }

  // Inputs: the standard state variables and the set's inputs.
  void WriteInputs() {
    for (const StandardInput& s : StandardInputs()) {
      const std::string id = s.var_id;
      const bool angle = s.field == kAlpha || s.field == kBeta;
      if (angle && (std::string(s.units) == "deg") != degrees_) continue;
      WriteVariableDef(id, id, s.units, "", s.description, "    <isInput/>\n    <isStdAIAA/>\n");
    }
    for (const std::string& input : set_.input_names) {
      const bool angle = IsAngleInput(input, options_.model_options);
      WriteVariableDef(
          var_id_[input], input, angle ? angle_units_ : "nd", "",
          std::string("input ") + input + (angle ? " (deflection)" : " (not an angle)"),
          "    <isInput/>\n");
    }
  }

  // Reference geometry, and the reference speed when it normalises the rates.
  void WriteReferenceGeometry() {
    const Eigen::Vector3d& mrp = conv_.moment_reference_m;
    const std::pair<const char*, double> constants[] = {
        {"referenceWingArea_m2", conv_.reference_area_m2},
        {"referenceWingSpan_m", conv_.span_m},
        {"referenceWingChord_m", conv_.chord_m},
        {"momentReferencePointX_m", mrp.x()},
        {"momentReferencePointY_m", mrp.y()},
        {"momentReferencePointZ_m", mrp.z()},
    };
    for (const auto& [id, value] : constants) {
      const bool length = std::string(id).find("Area") == std::string::npos;
      WriteVariableDef(id, id, length ? "m" : "m2", " initialValue=\"" + Num(value) + "\"",
                       std::string(id).rfind("moment", 0) == 0
                           ? "moment reference point, body axes (x forward, y right, z down), "
                             "from the reference datum"
                           : "reference geometry",
                       "");
    }
    speed_id_ = "trueAirspeed_m_s";
    if (reference_speed_) {
      speed_id_ = "referenceSpeed_m_s";
      WriteVariableDef(speed_id_, speed_id_, "m_s",
                       " initialValue=\"" + Num(conv_.reference_speed_mps) + "\"",
                       "the speed V0 that normalises the rates", "");
    }
  }

  // Normalised rates: rate × length / (2 V).
  void WriteNormalizedRates() {
    struct Rate {
      const char* name;
      const char* rate;
      const char* length;
    };
    const Rate rates[] = {
        {"phat", "bodyRollRate_r_s", "referenceWingSpan_m"},
        {"qhat", "bodyPitchRate_r_s", "referenceWingChord_m"},
        {"rhat", "bodyYawRate_r_s", "referenceWingSpan_m"},
        {"alphadot_hat", "angleOfAttackRate_r_s", "referenceWingChord_m"},
        {"betadot_hat", "angleOfSideslipRate_r_s", "referenceWingSpan_m"},
    };
    for (const Rate& r : rates) {
      if (used_.count(r.name) == 0) continue;
      std::ostringstream math;
      math << "    <calculation>\n      <math xmlns=\"http://www.w3.org/1998/Math/MathML\">\n"
           << "        <apply><divide/><apply><times/><ci>" << r.rate << "</ci><ci>" << r.length
           << "</ci></apply><apply><times/><cn>2</cn><ci>" << speed_id_
           << "</ci></apply></apply>\n      </math>\n    </calculation>\n";
      WriteVariableDef(
          var_id_[r.name], var_id_[r.name], "nd", "",
          std::string(r.name) + " = " + r.rate + " " + r.length + " / (2 " + speed_id_ + ")",
          math.str());
    }
  }

  // Derivatives: constants carry their value; tables are the outputs of functions.
  void WriteDerivatives() {
    for (const CoefficientBuildup& b : set_.coefficients) {
      for (const AeroTerm& t : b.terms) {
        std::string body;
        const bool has_sigma = !(t.sigma.is_constant() && t.sigma.at(0) == 0.0);
        if (t.value.is_constant() && has_sigma) {
          body =
              "    <uncertainty effect=\"additive\">\n      <normalPDF numSigmas=\"1\">\n"
              "        <bounds>" +
              Num(t.sigma.at(0)) + "</bounds>\n      </normalPDF>\n    </uncertainty>\n";
        }
        std::string regressor;
        for (const std::string& r : t.regressor) regressor += (regressor.empty() ? "" : " ") + r;
        WriteVariableDef(
            term_id_[&t], t.derivative, "nd",
            t.value.is_constant() ? " initialValue=\"" + Num(t.value.at(0)) + "\"" : "",
            std::string(aircraft::ToString(b.coefficient)) + " term " + t.derivative +
                (regressor.empty() ? "" : " × " + regressor),
            body);
      }
    }
  }

  // Coefficient build-ups: C = Σ derivative × Π regressors.
  void WriteBuildups() {
    for (Coefficient c : OutputCoefficients(conv_.force_axes)) {
      const CoefficientBuildup* b = set_.FindCoefficient(c);
      std::ostringstream math;
      math << "    <calculation>\n      <math xmlns=\"http://www.w3.org/1998/Math/MathML\">\n";
      if (b == nullptr || b->terms.empty()) {
        math << "        <cn>0</cn>\n";
      } else {
        math << "        <apply><plus/>\n";
        for (const AeroTerm& t : b->terms) {
          if (t.regressor.empty()) {
            math << "          <ci>" << term_id_[&t] << "</ci>\n";
          } else {
            math << "          <apply><times/><ci>" << term_id_[&t] << "</ci>";
            for (const std::string& r : t.regressor) math << "<ci>" << var_id_[r] << "</ci>";
            math << "</apply>\n";
          }
        }
        math << "        </apply>\n";
      }
      math << "      </math>\n    </calculation>\n    <isOutput/>\n";
      const bool standard = c != Coefficient::kCX && c != Coefficient::kCZ;
      WriteVariableDef(
          OutputId(c), OutputId(c), "nd", "",
          std::string(aircraft::ToString(c)) +
              (c == Coefficient::kCD || c == Coefficient::kCL ? ", stability axes" : ", body axes"),
          math.str() + (standard ? "    <isStdAIAA/>\n" : ""));
    }
  }

  // Breakpoints, one definition per distinct (variable, values).
  void WriteBreakpoints() {
    for (const CoefficientBuildup& b : set_.coefficients) {
      for (const AeroTerm& t : b.terms) {
        for (int d = 0; d < t.value.dimensions(); ++d) {
          auto key = std::make_pair(t.value.variables()[d], t.value.breakpoints()[d]);
          if (bp_id_.count(key) > 0) continue;
          std::string id = XmlId(key.first) + "_bp";
          int k = 1;
          while (ids_.count(id) > 0) id = XmlId(key.first) + "_bp" + std::to_string(++k);
          ids_.insert(id);
          bp_id_[key] = id;
          out_ << "  <breakpointDef name=\"" << xml::Escape(key.first) << "\" bpID=\"" << id
               << "\">\n    <bpVals>";
          for (size_t i = 0; i < key.second.size(); ++i) {
            out_ << (i ? ", " : "") << Num(key.second[i]);
          }
          out_ << "</bpVals>\n  </breakpointDef>\n";
        }
      }
    }
  }

  // The values of `g` (the table of term `t`, or its σ) in the layout of t's table.
  static std::string TableData(const AeroTerm& t, const GriddedTable& g, bool broadcast) {
    std::ostringstream d;
    const int n = t.value.size();
    const int last = static_cast<int>(t.value.breakpoints().back().size());
    for (int i = 0; i < n; ++i) {
      d << Num(broadcast ? g.at(0) : g.at(i)) << (i + 1 < n ? "," : "")
        << ((i + 1) % last == 0 ? "\n" : " ");
    }
    return d.str();
  }

  // Tables with their σ, and (after all tables) the functions that tie them to the
  // variables.
  void WriteTablesAndFunctions() {
    std::ostringstream functions;
    for (const CoefficientBuildup& b : set_.coefficients) {
      for (const AeroTerm& t : b.terms) {
        if (t.value.is_constant()) continue;
        const std::string table_id = term_id_[&t] + "_table";
        ids_.insert(table_id);
        out_ << "  <griddedTableDef name=\"" << xml::Escape(t.derivative) << "\" gtID=\""
             << table_id << "\">\n    <breakpointRefs>\n";
        for (int d = 0; d < t.value.dimensions(); ++d) {
          out_ << "      <bpRef bpID=\""
               << bp_id_[{t.value.variables()[d], t.value.breakpoints()[d]}] << "\"/>\n";
        }
        out_ << "    </breakpointRefs>\n";
        const bool has_sigma = !(t.sigma.is_constant() && t.sigma.at(0) == 0.0);
        if (has_sigma) {
          out_ << "    <uncertainty effect=\"additive\">\n      <normalPDF numSigmas=\"1\">\n"
                  "        <bounds>\n          <dataTable>\n"
               << TableData(t, t.sigma, t.sigma.is_constant())
               << "          </dataTable>\n        </bounds>\n      </normalPDF>\n"
                  "    </uncertainty>\n";
        }
        out_ << "    <dataTable>\n" << TableData(t, t.value, false) << "    </dataTable>\n";
        out_ << "  </griddedTableDef>\n";
        functions << "  <function name=\"" << xml::Escape(t.derivative) << "\">\n";
        for (const std::string& v : t.value.variables()) {
          functions << "    <independentVarRef varID=\"" << var_id_[v]
                    << "\" extrapolate=\"neither\"/>\n";
        }
        functions << "    <dependentVarRef varID=\"" << term_id_[&t] << "\"/>\n"
                  << "    <functionDefn name=\"" << table_id << "_fn\">\n"
                  << "      <griddedTableRef gtID=\"" << table_id << "\"/>\n"
                  << "    </functionDefn>\n  </function>\n";
      }
    }
    out_ << functions.str();
  }

  // The check states when the options give none: three shots at the low end, the middle
  // and beyond the high end of every variable's breakpoints.
  std::vector<AeroState<double>> DefaultCheckStates() const {
    std::map<std::string, std::pair<double, double>> range;
    for (const CoefficientBuildup& b : set_.coefficients) {
      for (const AeroTerm& t : b.terms) {
        for (int d = 0; d < t.value.dimensions(); ++d) {
          const std::vector<double>& bp = t.value.breakpoints()[d];
          auto it = range.find(t.value.variables()[d]);
          if (it == range.end()) {
            range[t.value.variables()[d]] = {bp.front(), bp.back()};
          } else {
            it->second.first = std::min(it->second.first, bp.front());
            it->second.second = std::max(it->second.second, bp.back());
          }
        }
      }
    }
    std::vector<AeroState<double>> states;
    const double to_rad = degrees_ ? 1.0 / kDegPerRad : 1.0;
    for (int shot = 0; shot < 3; ++shot) {
      auto pick = [&](const std::string& name, double fallback) {
        auto it = range.find(name);
        if (it == range.end()) return fallback;
        const double lo = it->second.first, hi = it->second.second;
        return shot == 0 ? lo : shot == 1 ? 0.5 * (lo + hi) : hi + 0.5 * (hi - lo) + 1.0;
      };
      AeroState<double> s;
      s.alpha_rad = pick("alpha", 0.05 / to_rad) * to_rad;
      s.beta_rad = pick("beta", 0.02 / to_rad) * to_rad;
      s.p_rad_s = 0.1;
      s.q_rad_s = 0.05;
      s.r_rad_s = -0.04;
      s.alpha_dot_rad_s = 0.02;
      s.beta_dot_rad_s = -0.01;
      s.true_airspeed_mps = pick("tas_mps", 100.0);
      s.mach = pick("mach", 0.3);
      s.altitude_m = pick("altitude_m", 1000.0);
      s.dynamic_pressure_pa = pick("qbar_pa", 5000.0);
      s.density_kg_m3 = 1.0;
      s.inputs.resize(static_cast<Eigen::Index>(set_.input_names.size()));
      for (size_t i = 0; i < set_.input_names.size(); ++i) {
        const bool angle = IsAngleInput(set_.input_names[i], options_.model_options);
        s.inputs[i] = pick(set_.input_names[i],
                           (angle ? 0.01 / to_rad : 0.5) * (1.0 + 0.5 * static_cast<double>(i))) *
                      (angle ? to_rad : 1.0);
      }
      states.push_back(s);
    }
    return states;
  }

  // checkData: coefficients computed by DerivativeSetModel.
  void WriteCheckData() {
    std::vector<AeroState<double>> states = options_.check_states;
    if (states.empty()) states = DefaultCheckStates();
    const std::array<Coefficient, 6> outputs = OutputCoefficients(conv_.force_axes);
    aircraft::DerivativeSetModel model(set_, options_.model_options);
    out_ << "  <checkData>\n";
    for (size_t k = 0; k < states.size(); ++k) {
      const AeroState<double>& s = states[k];
      AeroLoads<double> loads;
      std::string message;
      if (!model.Evaluate(s, &loads, &message) || !(s.dynamic_pressure_pa > 0.0)) {
        throw InputError("DAVE-ML export of '" + set_.name + "': check state " +
                         std::to_string(k + 1) + " cannot be evaluated: " +
                         (message.empty() ? "dynamic pressure must be > 0" : message));
      }
      const std::array<double, 6> c = CoefficientsFromLoads(loads, s, conv_);
      out_ << "    <staticShot name=\"mlid check " << k + 1 << "\">\n      <checkInputs>\n";
      auto signal = [&](const std::string& id, double value) {
        out_ << "        <signal><varID>" << id << "</varID><signalValue>" << Num(value)
             << "</signalValue></signal>\n";
      };
      for (const StandardInput& si : StandardInputs()) {
        const bool angle = si.field == kAlpha || si.field == kBeta;
        if (angle && (std::string(si.units) == "deg") != degrees_) continue;
        signal(si.var_id, si.scale * FieldValue(s, si.field));
      }
      for (size_t i = 0; i < set_.input_names.size(); ++i) {
        const bool angle = IsAngleInput(set_.input_names[i], options_.model_options);
        signal(var_id_[set_.input_names[i]], s.inputs[i] * (angle && degrees_ ? kDegPerRad : 1.0));
      }
      out_ << "      </checkInputs>\n      <checkOutputs>\n";
      for (int i = 0; i < 6; ++i) {
        out_ << "        <signal><varID>" << OutputId(outputs[i]) << "</varID><signalValue>"
             << Num(c[i]) << "</signalValue><tol>" << Num(options_.check_tolerance)
             << "</tol></signal>\n";
      }
      out_ << "      </checkOutputs>\n    </staticShot>\n";
    }
    out_ << "  </checkData>\n</DAVEfunc>\n";
  }

  const DerivativeSet& set_;
  const DaveMlWriteOptions& options_;
  const AeroConventions& conv_;
  const bool degrees_;
  const bool reference_speed_;
  const std::string angle_units_;
  std::ostringstream out_;
  std::set<std::string> used_;                      // the variables the set reads
  std::map<std::string, std::string> var_id_;       // mlid variable → varID
  std::set<std::string> ids_;                       // every id taken so far
  std::map<const AeroTerm*, std::string> term_id_;  // term → varID
  std::string speed_id_;                            // the speed of the rates
  std::map<std::pair<std::string, std::vector<double>>, std::string> bp_id_;  // → bpID
};

}  // namespace

std::string DaveMlText(const DerivativeSet& set, const DaveMlWriteOptions& options) {
  std::string error;
  if (!set.IsValid(&error)) throw InputError("DAVE-ML export of '" + set.name + "': " + error);
  return DaveMlWriter(set, options).Text();
}

void WriteDaveMl(const DerivativeSet& set, const std::string& path,
                 const DaveMlWriteOptions& options) {
  const std::string text = DaveMlText(set, options);
  std::ofstream file(path, std::ios::binary);
  file << text;
  if (!file) throw InputError(Located(path, 0, "cannot write the DAVE-ML file"));
}

std::string DerivativeTablesCsv(const DerivativeSet& set) {
  std::ostringstream out;
  char buffer[40];
  auto num = [&](double v) {
    std::snprintf(buffer, sizeof(buffer), "%.17g", v);
    return std::string(buffer);
  };
  out << "# " << set.name << ": derivative tables (angles in "
      << aircraft::ToString(set.conventions.angle_unit) << ")\n";
  for (const CoefficientBuildup& b : set.coefficients) {
    for (const AeroTerm& t : b.terms) {
      std::string regressor;
      for (const std::string& r : t.regressor) regressor += (regressor.empty() ? "" : "*") + r;
      out << "# " << t.derivative << ", " << aircraft::ToString(b.coefficient) << ", "
          << (regressor.empty() ? "1" : regressor) << "\n";
      for (const std::string& v : t.value.variables()) out << v << ",";
      out << "value,sigma\n";
      for (int i = 0; i < t.value.size(); ++i) {
        const std::vector<int> index = t.value.GridIndex(i);
        for (int d = 0; d < t.value.dimensions(); ++d) {
          out << num(t.value.breakpoints()[d][index[d]]) << ",";
        }
        const double sigma = t.sigma.is_constant() ? t.sigma.at(0) : t.sigma.at(i);
        out << num(t.value.at(i)) << "," << num(sigma) << "\n";
      }
    }
  }
  return out.str();
}

// ------------------------------------------------------------------ DaveAeroModel

DaveAeroModel::DaveAeroModel(std::shared_ptr<const DaveModel> model, DaveAeroOptions options)
    : model_(std::move(model)) {
  const DaveModel& m = *model_;
  auto require = [&](const char* id) {
    const int i = m.Find(id);
    if (i < 0 || !m.variables()[i].initial_value) {
      throw InputError(m.file() + ": DAVE-ML aero model needs the constant '" + id +
                       "' (or the reference geometry in DaveAeroOptions)");
    }
    return *m.variables()[i].initial_value;
  };
  if (options.reference_area_m2 > 0.0 && options.span_m > 0.0 && options.chord_m > 0.0) {
    area_m2_ = options.reference_area_m2;
    span_m_ = options.span_m;
    chord_m_ = options.chord_m;
    moment_reference_m_ = options.moment_reference_m;
  } else {
    area_m2_ = require("referenceWingArea_m2");
    span_m_ = require("referenceWingSpan_m");
    chord_m_ = require("referenceWingChord_m");
    moment_reference_m_ =
        Eigen::Vector3d(require("momentReferencePointX_m"), require("momentReferencePointY_m"),
                        require("momentReferencePointZ_m"));
  }
  for (const StandardInput& s : StandardInputs()) {
    const int i = m.Find(s.var_id);
    if (i >= 0) state_bindings_.push_back({double(i), double(s.field), s.scale});
  }
  static const std::map<std::string, StateField> kQuantities = {{"alpha", kAlpha},
                                                                {"beta", kBeta},
                                                                {"alphadot", kAlphaDot},
                                                                {"betadot", kBetaDot},
                                                                {"p", kP},
                                                                {"q", kQ},
                                                                {"r", kR},
                                                                {"tas", kTas},
                                                                {"mach", kMach},
                                                                {"qbar", kQbar},
                                                                {"altitude", kAltitude}};
  for (const DaveStateBinding& b : options.state_bindings) {
    const int i = m.Find(b.var_id);
    auto q = kQuantities.find(b.quantity);
    if (i < 0 || q == kQuantities.end()) {
      throw InputError(m.file() + ": state binding {" + b.var_id + ", " + b.quantity + "}: " +
                       (i < 0 ? "no variable of that varID"
                              : "unknown quantity (alpha, beta, alphadot, betadot, p, q, r, "
                                "tas, mach, qbar, altitude)"));
    }
    state_bindings_.push_back({double(i), double(q->second), b.scale});
  }
  std::vector<std::string> outputs;
  if (!options.output_var_ids.empty()) {
    if (options.output_var_ids.size() != 6) {
      throw InputError(m.file() +
                       ": output_var_ids needs six varIDs (force, side, force, "
                       "roll, pitch, yaw)");
    }
    outputs = options.output_var_ids;
    body_forces_ = options.body_forces;
  } else {
    body_forces_ = m.Find("totalCoefficientOfForceX") >= 0;
    for (Coefficient c :
         OutputCoefficients(body_forces_ ? ForceAxes::kBody : ForceAxes::kStability)) {
      outputs.push_back(OutputId(c));
    }
  }
  for (int k = 0; k < 6; ++k) {
    output_[k] = m.Find(outputs[k]);
    if (output_[k] < 0) {
      throw InputError(m.file() + ": DAVE-ML aero model needs the output '" + outputs[k] + "'");
    }
  }
  initial_values_ = m.InitialValues();
  if (options.input_var_ids.empty()) {
    for (const std::string& name : options.input_names)
      options.input_var_ids.push_back({name, name});
  }
  for (const auto& [name, id] : options.input_var_ids) {
    input_names_.push_back(name);
    const int i = m.Find(id);
    if (i < 0) {
      throw InputError(m.file() + ": input '" + name + "' is bound to varID '" + id +
                       "', which the file does not define");
    }
    input_index_.push_back(i);
    input_scale_.push_back(m.variables()[i].units == "deg" ? kDegPerRad : 1.0);
  }
}

bool DaveAeroModel::Evaluate(const AeroState<double>& state, AeroLoads<double>* loads,
                             std::string* message) const {
  // Scratch per thread: no allocation per call once warm.
  thread_local std::vector<double> values;
  values = initial_values_;
  for (const std::array<double, 3>& b : state_bindings_) {
    values[static_cast<size_t>(b[0])] = b[2] * FieldValue(state, static_cast<StateField>(b[1]));
  }
  if (state.inputs.size() < static_cast<Eigen::Index>(input_index_.size())) {
    if (message) *message = model_->file() + ": the state carries too few inputs";
    return false;
  }
  for (size_t k = 0; k < input_index_.size(); ++k) {
    values[input_index_[k]] = input_scale_[k] * state.inputs[static_cast<Eigen::Index>(k)];
  }
  if (!model_->Evaluate(&values, message)) return false;
  const double qs = state.dynamic_pressure_pa * area_m2_;
  const double c0 = values[output_[0]], cy = values[output_[1]], c2 = values[output_[2]];
  if (body_forces_) {
    loads->force_body_n = Eigen::Vector3d(c0, cy, c2) * qs;
  } else {
    const double ca = std::cos(state.alpha_rad), sa = std::sin(state.alpha_rad);
    loads->force_body_n = Eigen::Vector3d(-c0 * ca + c2 * sa, cy, -c0 * sa - c2 * ca) * qs;
  }
  loads->moment_body_nm =
      Eigen::Vector3d(values[output_[3]] * span_m_, values[output_[4]] * chord_m_,
                      values[output_[5]] * span_m_) *
      qs;
  return true;
}

}  // namespace mlid
