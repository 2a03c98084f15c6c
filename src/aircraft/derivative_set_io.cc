// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/derivative_set_io.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iomanip>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <toml.hpp>

#include "io/input_file.h"
#include "io/toml_reader.h"
#include "mlid/aircraft/atmosphere.h"
#include "mlid/error.h"
#include "mlid/io/hash.h"

namespace mlid::aircraft {
namespace {

constexpr double kPi = 3.14159265358979323846;

constexpr Coefficient kCoefficientOrder[] = {
    Coefficient::kCD, Coefficient::kCL, Coefficient::kCX, Coefficient::kCY,
    Coefficient::kCZ, Coefficient::kCl, Coefficient::kCm, Coefficient::kCn,
};

bool IsRateVariable(const std::string& v) {
  return v == "phat" || v == "qhat" || v == "rhat" || v == "alphadot_hat" || v == "betadot_hat";
}

bool IsAngleVariable(const std::string& v, const std::vector<std::string>& inputs,
                     const std::vector<std::string>& non_angle_inputs) {
  if (v == "alpha" || v == "beta") return true;
  auto has = [&v](const std::vector<std::string>& list) {
    return std::find(list.begin(), list.end(), v) != list.end();
  };
  return has(inputs) && !has(non_angle_inputs);
}

std::string Number17(double x) {
  // The shortest of 15, 16, 17 significant digits that reads back to the same double.
  char buf[32];
  for (int digits = 15; digits <= 17; ++digits) {
    std::snprintf(buf, sizeof(buf), "%.*g", digits, x);
    if (std::strtod(buf, nullptr) == x) break;
  }
  std::string s = buf;
  // A TOML float needs a '.' or an exponent; keep the file's numbers visibly real.
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";
  return s;
}

std::string Quoted(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    switch (c) {
      case '"':
        out += "\\\"";
        break;
      case '\\':
        out += "\\\\";
        break;
      case '\n':
        out += "\\n";
        break;
      case '\t':
        out += "\\t";
        break;
      default:
        if (static_cast<unsigned char>(c) < 0x20) {
          char buf[8];
          std::snprintf(buf, sizeof(buf), "\\u%04x", c);
          out += buf;
        } else {
          out += c;
        }
    }
  }
  return out + "\"";
}

// ---------------------------------------------------------------------------------------
// Reading (TOML)

struct ReadTerm {
  AeroTerm term;
  Coefficient coefficient;
  bool is_mapping = false;
  std::string parameter;
  double scale = 1.0;
  int line = 0;
};

struct ReadFile {
  std::string name, provenance;
  std::optional<AeroConventions> conventions;
  std::vector<std::pair<std::string, double>> condition;
  std::optional<MassProperties> mass;
  std::vector<std::string> inputs;
  std::vector<ReadTerm> terms;
};

class SetReader : private mlid::internal::TomlReader {
 public:
  SetReader(const std::string& text, const std::string& source) : TomlReader(text, source, "") {}

  ReadFile Read(bool mapping) { return Read(root(), mapping); }

 private:
  ReadFile Read(const toml::value& root, bool mapping);

  Eigen::Vector3d Vector3(const toml::value& v, const std::string& what) const {
    const std::vector<double> x = Numbers(v, what);
    if (x.size() != 3)
      Fail(v, what + " must have 3 entries [x, y, z], got " + std::to_string(x.size()));
    return Eigen::Vector3d(x[0], x[1], x[2]);
  }

  AeroConventions ReadConventions(const toml::value& c) const;
  MassProperties ReadMass(const toml::value& m) const;
  ReadTerm ReadOneTerm(const toml::value& t, Coefficient coefficient, bool mapping,
                       const std::set<std::string>& known) const;
};

AeroConventions SetReader::ReadConventions(const toml::value& c) const {
  AllowKeys(c,
            {"reference_area_m2", "span_m", "chord_m", "moment_reference_m", "rate_normalization",
             "reference_speed_mps", "angle_unit", "force_axes"},
            "[conventions]");
  AeroConventions out;
  out.reference_area_m2 =
      Number(Require(c, "reference_area_m2", "[conventions]"), "conventions.reference_area_m2");
  out.span_m = Number(Require(c, "span_m", "[conventions]"), "conventions.span_m");
  out.chord_m = Number(Require(c, "chord_m", "[conventions]"), "conventions.chord_m");
  if (auto* v = Find(c, "moment_reference_m")) {
    out.moment_reference_m = Vector3(*v, "conventions.moment_reference_m");
  }
  const toml::value& rn = Require(c, "rate_normalization", "[conventions]");
  if (!ParseRateNormalization(String(rn, "conventions.rate_normalization"),
                              &out.rate_normalization)) {
    Fail(rn, "conventions.rate_normalization = \"" + rn.as_string().str +
                 "\" is not one of \"true_airspeed\", \"reference_speed\"");
  }
  if (auto* v = Find(c, "reference_speed_mps")) {
    out.reference_speed_mps = Number(*v, "conventions.reference_speed_mps");
    if (out.rate_normalization != RateNormalization::kReferenceSpeed) {
      Fail(*v,
           "conventions.reference_speed_mps is given but rate_normalization is "
           "\"true_airspeed\" (remove it, or set rate_normalization = \"reference_speed\")");
    }
  }
  const toml::value& au = Require(c, "angle_unit", "[conventions]");
  if (!ParseAngleUnit(String(au, "conventions.angle_unit"), &out.angle_unit)) {
    Fail(au,
         "conventions.angle_unit = \"" + au.as_string().str + "\" is not one of \"rad\", \"deg\"");
  }
  const toml::value& fa = Require(c, "force_axes", "[conventions]");
  if (!ParseForceAxes(String(fa, "conventions.force_axes"), &out.force_axes)) {
    Fail(fa, "conventions.force_axes = \"" + fa.as_string().str +
                 "\" is not one of \"stability\", \"body\"");
  }
  std::string message;
  if (!out.IsValid(&message)) Fail(c, "[conventions]: " + message);
  return out;
}

MassProperties SetReader::ReadMass(const toml::value& m) const {
  AllowKeys(m, {"mass_kg", "cg_m", "ixx_kgm2", "iyy_kgm2", "izz_kgm2", "ixz_kgm2"}, "[mass]");
  MassProperties out;
  out.mass_kg = Number(Require(m, "mass_kg", "[mass]"), "mass.mass_kg");
  if (auto* v = Find(m, "cg_m")) out.cg_m = Vector3(*v, "mass.cg_m");
  out.ixx_kgm2 = Number(Require(m, "ixx_kgm2", "[mass]"), "mass.ixx_kgm2");
  out.iyy_kgm2 = Number(Require(m, "iyy_kgm2", "[mass]"), "mass.iyy_kgm2");
  out.izz_kgm2 = Number(Require(m, "izz_kgm2", "[mass]"), "mass.izz_kgm2");
  if (auto* v = Find(m, "ixz_kgm2")) out.ixz_kgm2 = Number(*v, "mass.ixz_kgm2");
  std::string message;
  if (!out.IsValid(&message)) Fail(m, "[mass]: " + message);
  return out;
}

ReadTerm SetReader::ReadOneTerm(const toml::value& t, Coefficient coefficient, bool mapping,
                                const std::set<std::string>& known) const {
  const std::string cname = ToString(coefficient);
  ReadTerm out;
  out.coefficient = coefficient;
  out.line = static_cast<int>(t.location().line());
  if (!t.is_table()) Fail(t, "[[coefficients." + cname + "]] entries must be tables");
  const std::string derivative =
      String(Require(t, "derivative", "a [[coefficients." + cname + "]] term"),
             "coefficients." + cname + ".derivative");
  const std::string where = "term '" + derivative + "' of " + cname;
  out.term.derivative = derivative;
  if (mapping) {
    AllowKeys(t, {"derivative", "regressor", "parameter", "scale"}, where);
  } else {
    if (Find(t, "parameter")) {
      Fail(t.at("parameter"), where +
                                  " names a parameter: this is a mapping file (read it with "
                                  "LoadDerivativeSetMapping / --mapping), not a derivative set");
    }
    AllowKeys(t, {"derivative", "regressor", "value", "sigma", "variables", "breakpoints"}, where);
  }
  if (auto* r = Find(t, "regressor")) {
    out.term.regressor = Strings(*r, where + " regressor");
    for (const std::string& v : out.term.regressor) {
      if (!known.count(v)) {
        Fail(*r, where + ": unknown regressor variable '" + v +
                     "' (state variables: alpha, beta, alphadot_hat, betadot_hat, phat, qhat, "
                     "rhat, mach, altitude_m, qbar_pa, tas_mps; or a name in inputs)");
      }
    }
  }
  if (mapping) {
    out.is_mapping = true;
    out.parameter = String(Require(t, "parameter", where), where + " parameter");
    if (auto* s = Find(t, "scale")) {
      out.scale = Number(*s, where + " scale");
      if (out.scale == 0.0) Fail(*s, where + " scale must not be 0");
    }
    return out;
  }
  const toml::value& value = Require(t, "value", where);
  std::vector<std::string> variables;
  std::vector<std::vector<double>> breakpoints;
  const toml::value* vars = Find(t, "variables");
  const toml::value* bps = Find(t, "breakpoints");
  if (value.is_array()) {
    if (vars == nullptr || bps == nullptr) {
      Fail(value, where + ": a table value needs variables = [...] and breakpoints = [[...], ...]");
    }
    variables = Strings(*vars, where + " variables");
    for (const std::string& v : variables) {
      if (!known.count(v)) Fail(*vars, where + ": unknown table variable '" + v + "'");
    }
    if (!bps->is_array()) Fail(*bps, where + " breakpoints must be an array of arrays");
    for (const toml::value& b : bps->as_array()) {
      breakpoints.push_back(Numbers(b, where + " breakpoints"));
    }
    try {
      out.term.value =
          GriddedTable(variables, breakpoints, Numbers(value, where + " value"), derivative);
    } catch (const InputError& e) {
      Fail(value, e.what());
    }
  } else {
    if (vars != nullptr) Fail(*vars, where + ": variables given but value is a single number");
    if (bps != nullptr) Fail(*bps, where + ": breakpoints given but value is a single number");
    out.term.value = GriddedTable(Number(value, where + " value"));
  }
  if (auto* s = Find(t, "sigma")) {
    if (s->is_array()) {
      if (variables.empty()) Fail(*s, where + ": a σ table needs a table value");
      try {
        out.term.sigma =
            GriddedTable(variables, breakpoints, Numbers(*s, where + " sigma"), derivative + " σ");
      } catch (const InputError& e) {
        Fail(*s, e.what());
      }
      for (double x : out.term.sigma.values()) {
        if (x < 0.0) Fail(*s, where + ": sigma must not be negative");
      }
    } else {
      const double x = Number(*s, where + " sigma");
      if (x < 0.0) Fail(*s, where + ": sigma must not be negative, got " + Number17(x));
      out.term.sigma = GriddedTable(x);
    }
  }
  return out;
}

ReadFile SetReader::Read(const toml::value& root, bool mapping) {
  AllowKeys(root, {"derivative_set", "conventions", "condition", "mass", "coefficients"},
            "the file's top level");
  ReadFile out;
  if (auto* d = Find(root, "derivative_set")) {
    AllowKeys(*d, {"name", "provenance", "inputs"}, "[derivative_set]");
    if (auto* v = Find(*d, "name")) out.name = String(*v, "derivative_set.name");
    if (auto* v = Find(*d, "provenance")) out.provenance = String(*v, "derivative_set.provenance");
    if (auto* v = Find(*d, "inputs")) {
      out.inputs = Strings(*v, "derivative_set.inputs");
      std::set<std::string> seen;
      for (const std::string& i : out.inputs) {
        if (IsStateVariableName(i)) {
          Fail(*v, "input '" + i + "' clashes with a state variable name");
        }
        if (!seen.insert(i).second) Fail(*v, "input '" + i + "' is listed twice");
      }
    }
  }
  if (auto* c = Find(root, "conventions")) {
    out.conventions = ReadConventions(*c);
  } else if (!mapping) {
    Fail(root,
         "a derivative set needs [conventions] (reference geometry, rate normalisation, "
         "angle unit, force axes)");
  }
  if (auto* c = Find(root, "condition")) {
    if (!c->is_table()) Fail(*c, "[condition] must be a table");
    std::map<std::string, const toml::value*> sorted;
    for (const auto& kv : c->as_table()) sorted[kv.first] = &kv.second;
    for (const auto& kv : sorted) {
      const bool known_name =
          IsStateVariableName(kv.first) ||
          std::find(out.inputs.begin(), out.inputs.end(), kv.first) != out.inputs.end();
      if (!known_name) {
        Fail(*kv.second, "unknown condition variable '" + kv.first +
                             "' (a state variable such as mach, altitude_m, tas_mps, alpha, or "
                             "a name in inputs)");
      }
      out.condition.emplace_back(kv.first, Number(*kv.second, "condition." + kv.first));
    }
  }
  if (auto* m = Find(root, "mass")) out.mass = ReadMass(*m);
  std::set<std::string> known(out.inputs.begin(), out.inputs.end());
  for (const char* v : {"alpha", "beta", "alphadot_hat", "betadot_hat", "phat", "qhat", "rhat",
                        "mach", "altitude_m", "qbar_pa", "tas_mps"}) {
    known.insert(v);
  }
  if (auto* cs = Find(root, "coefficients")) {
    if (!cs->is_table()) Fail(*cs, "coefficients must be a table of [[coefficients.<C>]] arrays");
    for (const auto& kv : cs->as_table()) {
      Coefficient c;
      if (!ParseCoefficient(kv.first, &c)) {
        Fail(kv.second, "unknown coefficient '" + kv.first +
                            "' (CD, CL, CX, CY, CZ, Cl, Cm, Cn; case matters)");
      }
    }
    std::set<std::string> names;
    for (Coefficient c : kCoefficientOrder) {
      const toml::value* list = Find(*cs, ToString(c));
      if (list == nullptr) continue;
      if (!list->is_array()) {
        Fail(*list, std::string("coefficients.") + ToString(c) +
                        " must be an array of tables ([[coefficients." + ToString(c) + "]])");
      }
      for (const toml::value& t : list->as_array()) {
        ReadTerm rt = ReadOneTerm(t, c, mapping, known);
        if (!names.insert(rt.term.derivative).second) {
          Fail(t, "derivative '" + rt.term.derivative + "' appears twice");
        }
        out.terms.push_back(std::move(rt));
      }
    }
  }
  if (out.terms.empty()) Fail(root, "no [[coefficients.<C>]] terms");
  return out;
}

std::string ReadWholeFile(const std::string& path, const std::string& what) {
  mlid::internal::RequireRegularFile(path, what);
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path + ": cannot open " + what);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<CoefficientBuildup> GroupTerms(std::vector<std::pair<Coefficient, AeroTerm>> terms) {
  std::vector<CoefficientBuildup> out;
  for (Coefficient c : kCoefficientOrder) {
    CoefficientBuildup b;
    b.coefficient = c;
    for (auto& t : terms) {
      if (t.first == c) b.terms.push_back(std::move(t.second));
    }
    if (!b.terms.empty()) out.push_back(std::move(b));
  }
  return out;
}

void CheckSet(const DerivativeSet& set, const std::string& where) {
  std::string message;
  if (!set.IsValid(&message)) throw InputError(where + ": " + message);
}

// ---------------------------------------------------------------------------------------
// Conversions

// σ of a term on the grid of its value (a constant σ spread over the grid).
std::vector<double> SigmaOnGrid(const AeroTerm& t) {
  if (t.sigma.SameGrid(t.value)) return t.sigma.values();
  return std::vector<double>(t.value.size(), t.sigma.is_constant() ? t.sigma.at(0) : 0.0);
}

GriddedTable WithValues(const GriddedTable& grid, std::vector<double> values,
                        const std::string& name) {
  if (grid.is_constant()) return GriddedTable(values[0]);
  return GriddedTable(grid.variables(), grid.breakpoints(), std::move(values), name);
}

// Multiplies a term's value and σ by factor(grid point) at every grid point.
template <typename F>
void ScaleTerm(AeroTerm* t, F&& factor) {
  std::vector<double> v = t->value.values();
  std::vector<double> s = SigmaOnGrid(*t);
  for (int i = 0; i < t->value.size(); ++i) {
    const double f = factor(i);
    v[i] *= f;
    s[i] *= std::abs(f);
  }
  const bool sigma_table = !t->sigma.is_constant() || t->value.is_constant();
  const bool sigma_uniform = std::all_of(s.begin(), s.end(), [&](double x) { return x == s[0]; });
  t->value = WithValues(t->value, std::move(v), t->derivative);
  t->sigma = (sigma_table || !sigma_uniform) ? WithValues(t->value, std::move(s), t->derivative)
                                             : GriddedTable(s[0]);
}

double ConditionValue(const std::vector<std::pair<std::string, double>>& condition,
                      const std::string& name, bool* found) {
  for (const auto& c : condition) {
    if (c.first == name) {
      *found = true;
      return c.second;
    }
  }
  *found = false;
  return 0.0;
}

// True airspeed at grid point `flat` of a table: the table's own tas_mps or mach (with
// its altitude_m, else the condition's), else the condition's speed.
double SpeedAtGridPoint(const GriddedTable& table, int flat,
                        const std::vector<std::pair<std::string, double>>& condition,
                        const std::string& what) {
  std::vector<std::pair<std::string, double>> c = condition;
  if (!table.is_constant()) {
    const std::vector<int> index = table.GridIndex(flat);
    for (int k = 0; k < table.dimensions(); ++k) {
      const std::string& v = table.variables()[k];
      if (v == "tas_mps" || v == "mach" || v == "altitude_m") {
        const double x = table.breakpoints()[k][index[k]];
        bool replaced = false;
        for (auto& e : c) {
          if (e.first == v) {
            e.second = x;
            replaced = true;
          }
        }
        if (!replaced) c.emplace_back(v, x);
      }
    }
    if (table.VariableIndex("mach") >= 0 && table.VariableIndex("tas_mps") < 0) {
      // The table's Mach wins over a condition speed.
      c.erase(std::remove_if(
                  c.begin(), c.end(),
                  [](const std::pair<std::string, double>& e) { return e.first == "tas_mps"; }),
              c.end());
    }
  }
  return ConditionSpeed(c, what);
}

bool SameRegressor(std::vector<std::string> a, std::vector<std::string> b) {
  std::sort(a.begin(), a.end());
  std::sort(b.begin(), b.end());
  return a == b;
}

void TransferMomentReference(DerivativeSet* set, const Eigen::Vector3d& d,
                             const std::string& where) {
  const AeroConventions& c = set->conventions;
  // Body-axis X, Y, Z weights of each force coefficient.
  struct Weights {
    double x = 0, y = 0, z = 0;
  };
  auto weights = [&](Coefficient f) -> Weights {
    switch (f) {
      case Coefficient::kCX:
        return {1, 0, 0};
      case Coefficient::kCY:
        return {0, 1, 0};
      case Coefficient::kCZ:
        return {0, 0, 1};
      default:
        break;
    }
    bool found = false;
    double alpha = ConditionValue(set->condition, "alpha", &found);
    if (!found) {
      throw InputError(where +
                       ": moving the moment reference point of a set with stability-axis "
                       "forces (CL, CD) needs the condition's alpha (add alpha to [condition])");
    }
    if (c.angle_unit == AngleUnit::kDegree) alpha *= kPi / 180.0;
    const double s = std::sin(alpha), co = std::cos(alpha);
    if (f == Coefficient::kCL) return {s, 0, -co};
    return {-co, 0, -s};  // CD
  };
  std::vector<std::pair<Coefficient, AeroTerm>> additions;
  for (const CoefficientBuildup& b : set->coefficients) {
    if (b.coefficient == Coefficient::kCl || b.coefficient == Coefficient::kCm ||
        b.coefficient == Coefficient::kCn) {
      continue;
    }
    const Weights w = weights(b.coefficient);
    const double to_cl = (d.y() * w.z - d.z() * w.y) / c.span_m;
    const double to_cm = (d.z() * w.x - d.x() * w.z) / c.chord_m;
    const double to_cn = (d.x() * w.y - d.y() * w.x) / c.span_m;
    for (const AeroTerm& t : b.terms) {
      for (auto [moment, f] :
           {std::pair{Coefficient::kCl, to_cl}, std::pair{Coefficient::kCm, to_cm},
            std::pair{Coefficient::kCn, to_cn}}) {
        if (f == 0.0) continue;
        AeroTerm scaled = t;
        // An init-capture: C++17 cannot capture a structured binding by name.
        ScaleTerm(&scaled, [factor = f](int) { return factor; });
        additions.emplace_back(moment, std::move(scaled));
      }
    }
  }
  for (auto& [moment, add] : additions) {
    CoefficientBuildup* target = nullptr;
    for (CoefficientBuildup& b : set->coefficients) {
      if (b.coefficient == moment) target = &b;
    }
    if (target == nullptr) {
      set->coefficients.push_back(CoefficientBuildup{moment, {}});
      target = &set->coefficients.back();
    }
    AeroTerm* match = nullptr;
    for (AeroTerm& t : target->terms) {
      if (SameRegressor(t.regressor, add.regressor) && t.value.SameGrid(add.value)) match = &t;
    }
    if (match == nullptr) {
      add.derivative = std::string(ToString(moment)) + "_" + add.derivative;
      target->terms.push_back(std::move(add));
      continue;
    }
    std::vector<double> v = match->value.values();
    std::vector<double> s = SigmaOnGrid(*match);
    const std::vector<double> sa = SigmaOnGrid(add);
    for (size_t i = 0; i < v.size(); ++i) {
      v[i] += add.value.at(static_cast<int>(i));
      s[i] = std::hypot(s[i], sa[i]);
    }
    const bool uniform = std::all_of(s.begin(), s.end(), [&](double x) { return x == s[0]; });
    match->value = WithValues(match->value, std::move(v), match->derivative);
    match->sigma = (uniform && match->sigma.is_constant() && add.sigma.is_constant())
                       ? GriddedTable(s[0])
                       : WithValues(match->value, std::move(s), match->derivative);
  }
  std::vector<std::pair<Coefficient, AeroTerm>> all;
  for (CoefficientBuildup& b : set->coefficients) {
    for (AeroTerm& t : b.terms) all.emplace_back(b.coefficient, std::move(t));
  }
  set->coefficients = GroupTerms(std::move(all));
}

// ---------------------------------------------------------------------------------------
// JSON (the result's "derivative_set" object)

[[noreturn]] void JsonFail(const std::string& file, const std::string& message) {
  throw InputError(file + ": " + message);
}

double JsonNumber(const nlohmann::json& j, const std::string& key, const std::string& file,
                  const std::string& where) {
  if (!j.contains(key) || !j.at(key).is_number()) {
    JsonFail(file, where + "." + key + " must be a number");
  }
  return j.at(key).get<double>();
}

DerivativeSetMapping MappingFromJson(const nlohmann::json& d, const std::string& file) {
  const std::string w = "derivative_set";
  if (!d.is_object()) JsonFail(file, w + " must be an object");
  DerivativeSetMapping m;
  m.source = file;
  if (d.contains("name") && d["name"].is_string()) m.name = d["name"].get<std::string>();
  if (d.contains("inputs")) {
    for (const auto& i : d["inputs"]) {
      if (!i.is_string()) JsonFail(file, w + ".inputs must be strings");
      m.input_names.push_back(i.get<std::string>());
    }
  }
  if (d.contains("conventions")) {
    const nlohmann::json& c = d["conventions"];
    const std::string wc = w + ".conventions";
    AeroConventions a;
    a.reference_area_m2 = JsonNumber(c, "reference_area_m2", file, wc);
    a.span_m = JsonNumber(c, "span_m", file, wc);
    a.chord_m = JsonNumber(c, "chord_m", file, wc);
    if (c.contains("moment_reference_m")) {
      const auto& r = c["moment_reference_m"];
      if (!r.is_array() || r.size() != 3)
        JsonFail(file, wc + ".moment_reference_m must be [x, y, z]");
      for (int k = 0; k < 3; ++k) a.moment_reference_m[k] = r[k].get<double>();
    }
    auto text = [&](const char* key) {
      if (!c.contains(key) || !c[key].is_string())
        JsonFail(file, wc + "." + key + " must be a string");
      return c[key].get<std::string>();
    };
    if (!ParseRateNormalization(text("rate_normalization"), &a.rate_normalization)) {
      JsonFail(file, wc + ".rate_normalization is not \"true_airspeed\" or \"reference_speed\"");
    }
    if (c.contains("reference_speed_mps")) {
      a.reference_speed_mps = JsonNumber(c, "reference_speed_mps", file, wc);
    }
    if (!ParseAngleUnit(text("angle_unit"), &a.angle_unit)) {
      JsonFail(file, wc + ".angle_unit is not \"rad\" or \"deg\"");
    }
    if (!ParseForceAxes(text("force_axes"), &a.force_axes)) {
      JsonFail(file, wc + ".force_axes is not \"stability\" or \"body\"");
    }
    std::string message;
    if (!a.IsValid(&message)) JsonFail(file, wc + ": " + message);
    m.conventions = a;
  }
  if (d.contains("condition")) {
    std::map<std::string, double> sorted;
    for (const auto& kv : d["condition"].items()) {
      if (!kv.value().is_number())
        JsonFail(file, w + ".condition." + kv.key() + " must be a number");
      sorted[kv.key()] = kv.value().get<double>();
    }
    m.condition.assign(sorted.begin(), sorted.end());
  }
  if (d.contains("mass")) {
    const nlohmann::json& j = d["mass"];
    const std::string wm = w + ".mass";
    MassProperties p;
    p.mass_kg = JsonNumber(j, "mass_kg", file, wm);
    p.ixx_kgm2 = JsonNumber(j, "ixx_kgm2", file, wm);
    p.iyy_kgm2 = JsonNumber(j, "iyy_kgm2", file, wm);
    p.izz_kgm2 = JsonNumber(j, "izz_kgm2", file, wm);
    if (j.contains("ixz_kgm2")) p.ixz_kgm2 = JsonNumber(j, "ixz_kgm2", file, wm);
    if (j.contains("cg_m")) {
      for (int k = 0; k < 3; ++k) p.cg_m[k] = j["cg_m"].at(k).get<double>();
    }
    m.mass = p;
  }
  if (d.contains("terms")) {
    for (const auto& t : d["terms"]) {
      ParameterMapping pm;
      if (!t.contains("parameter") || !t.contains("derivative") || !t.contains("coefficient")) {
        JsonFail(file, w + ".terms entries need parameter, coefficient and derivative");
      }
      pm.parameter = t["parameter"].get<std::string>();
      pm.derivative = t["derivative"].get<std::string>();
      if (!ParseCoefficient(t["coefficient"].get<std::string>(), &pm.coefficient)) {
        JsonFail(file, w + ".terms: unknown coefficient of '" + pm.derivative + "'");
      }
      if (t.contains("regressor")) {
        for (const auto& r : t["regressor"]) pm.regressor.push_back(r.get<std::string>());
      }
      if (t.contains("scale")) pm.scale = t["scale"].get<double>();
      m.terms.push_back(pm);
    }
  }
  return m;
}

bool SameConventions(const AeroConventions& a, const AeroConventions& b) {
  return a.reference_area_m2 == b.reference_area_m2 && a.span_m == b.span_m &&
         a.chord_m == b.chord_m && a.moment_reference_m == b.moment_reference_m &&
         a.rate_normalization == b.rate_normalization &&
         (a.rate_normalization != RateNormalization::kReferenceSpeed ||
          a.reference_speed_mps == b.reference_speed_mps) &&
         a.angle_unit == b.angle_unit && a.force_axes == b.force_axes;
}

}  // namespace

// ---------------------------------------------------------------------------------------

DerivativeSet ParseDerivativeSetText(const std::string& text, const std::string& source_name) {
  ReadFile f = SetReader(text, source_name).Read(/*mapping=*/false);
  DerivativeSet set;
  set.name = f.name;
  set.provenance = f.provenance;
  set.conventions = *f.conventions;
  set.condition = f.condition;
  set.mass = f.mass;
  set.input_names = f.inputs;
  std::vector<std::pair<Coefficient, AeroTerm>> terms;
  for (ReadTerm& t : f.terms) terms.emplace_back(t.coefficient, std::move(t.term));
  set.coefficients = GroupTerms(std::move(terms));
  CheckSet(set, source_name);
  return set;
}

DerivativeSet LoadDerivativeSetFile(const std::string& path) {
  return ParseDerivativeSetText(ReadWholeFile(path, "derivative-set file"), path);
}

DerivativeSetMapping ParseDerivativeSetMappingText(const std::string& text,
                                                   const std::string& source_name) {
  ReadFile f = SetReader(text, source_name).Read(/*mapping=*/true);
  DerivativeSetMapping m;
  m.name = f.name;
  m.conventions = f.conventions;
  m.condition = f.condition;
  m.mass = f.mass;
  m.input_names = f.inputs;
  m.source = source_name;
  for (ReadTerm& t : f.terms) {
    ParameterMapping p;
    p.parameter = t.parameter;
    p.coefficient = t.coefficient;
    p.derivative = t.term.derivative;
    p.regressor = t.term.regressor;
    p.scale = t.scale;
    m.terms.push_back(std::move(p));
  }
  return m;
}

DerivativeSetMapping LoadDerivativeSetMapping(const std::string& path) {
  return ParseDerivativeSetMappingText(ReadWholeFile(path, "derivative-set mapping file"), path);
}

std::string MappingToJson(const DerivativeSetMapping& mapping) {
  nlohmann::json d = nlohmann::json::object();
  d["name"] = mapping.name;
  d["inputs"] = mapping.input_names;
  if (mapping.conventions) {
    const AeroConventions& a = *mapping.conventions;
    nlohmann::json c;
    c["reference_area_m2"] = a.reference_area_m2;
    c["span_m"] = a.span_m;
    c["chord_m"] = a.chord_m;
    c["moment_reference_m"] = {a.moment_reference_m.x(), a.moment_reference_m.y(),
                               a.moment_reference_m.z()};
    c["rate_normalization"] = ToString(a.rate_normalization);
    if (a.rate_normalization == RateNormalization::kReferenceSpeed) {
      c["reference_speed_mps"] = a.reference_speed_mps;
    }
    c["angle_unit"] = ToString(a.angle_unit);
    c["force_axes"] = ToString(a.force_axes);
    d["conventions"] = c;
  }
  if (!mapping.condition.empty()) {
    nlohmann::json c = nlohmann::json::object();
    for (const auto& [key, value] : mapping.condition) c[key] = value;
    d["condition"] = c;
  }
  if (mapping.mass) {
    const MassProperties& p = *mapping.mass;
    d["mass"] = {{"mass_kg", p.mass_kg},   {"cg_m", {p.cg_m.x(), p.cg_m.y(), p.cg_m.z()}},
                 {"ixx_kgm2", p.ixx_kgm2}, {"iyy_kgm2", p.iyy_kgm2},
                 {"izz_kgm2", p.izz_kgm2}, {"ixz_kgm2", p.ixz_kgm2}};
  }
  nlohmann::json terms = nlohmann::json::array();
  for (const ParameterMapping& t : mapping.terms) {
    terms.push_back({{"parameter", t.parameter},
                     {"coefficient", ToString(t.coefficient)},
                     {"derivative", t.derivative},
                     {"regressor", t.regressor},
                     {"scale", t.scale}});
  }
  d["terms"] = terms;
  return d.dump();
}

DerivativeSetMapping ParseDerivativeSetMappingJson(const std::string& json_text,
                                                   const std::string& source_name) {
  try {
    return MappingFromJson(nlohmann::json::parse(json_text), source_name);
  } catch (const nlohmann::json::exception& e) {
    throw InputError(source_name + ": malformed \"derivative_set\" object: " + e.what());
  }
}

std::string DerivativeSetToToml(const DerivativeSet& set) {
  CheckSet(set, "derivative set '" + set.name + "'");
  std::ostringstream o;
  auto vec3 = [](const Eigen::Vector3d& v) {
    return "[" + Number17(v.x()) + ", " + Number17(v.y()) + ", " + Number17(v.z()) + "]";
  };
  auto list = [](const std::vector<double>& x) {
    std::string s = "[";
    for (size_t i = 0; i < x.size(); ++i) s += (i ? ", " : "") + Number17(x[i]);
    return s + "]";
  };
  auto strings = [](const std::vector<std::string>& x) {
    std::string s = "[";
    for (size_t i = 0; i < x.size(); ++i) s += (i ? ", " : "") + Quoted(x[i]);
    return s + "]";
  };
  o << "# Derivative set (docs/derivative-set.md), written by mlid.\n\n[derivative_set]\n";
  o << "name = " << Quoted(set.name) << "\n";
  if (!set.provenance.empty()) o << "provenance = " << Quoted(set.provenance) << "\n";
  o << "inputs = " << strings(set.input_names) << "\n\n";
  const AeroConventions& c = set.conventions;
  o << "[conventions]\nreference_area_m2 = " << Number17(c.reference_area_m2)
    << "\nspan_m = " << Number17(c.span_m) << "\nchord_m = " << Number17(c.chord_m)
    << "\nmoment_reference_m = " << vec3(c.moment_reference_m)
    << "\nrate_normalization = " << Quoted(ToString(c.rate_normalization)) << "\n";
  if (c.rate_normalization == RateNormalization::kReferenceSpeed) {
    o << "reference_speed_mps = " << Number17(c.reference_speed_mps) << "\n";
  }
  o << "angle_unit = " << Quoted(ToString(c.angle_unit))
    << "\nforce_axes = " << Quoted(ToString(c.force_axes)) << "\n";
  if (!set.condition.empty()) {
    o << "\n[condition]\n";
    for (const auto& e : set.condition) o << e.first << " = " << Number17(e.second) << "\n";
  }
  if (set.mass) {
    const MassProperties& m = *set.mass;
    o << "\n[mass]\nmass_kg = " << Number17(m.mass_kg) << "\ncg_m = " << vec3(m.cg_m)
      << "\nixx_kgm2 = " << Number17(m.ixx_kgm2) << "\niyy_kgm2 = " << Number17(m.iyy_kgm2)
      << "\nizz_kgm2 = " << Number17(m.izz_kgm2) << "\nixz_kgm2 = " << Number17(m.ixz_kgm2) << "\n";
  }
  for (const CoefficientBuildup& b : set.coefficients) {
    for (const AeroTerm& t : b.terms) {
      o << "\n[[coefficients." << ToString(b.coefficient)
        << "]]\nderivative = " << Quoted(t.derivative) << "\n";
      if (!t.regressor.empty()) o << "regressor = " << strings(t.regressor) << "\n";
      if (t.value.is_constant()) {
        o << "value = " << Number17(t.value.at(0)) << "\n";
        if (!t.sigma.is_constant())
          throw InputError("term '" + t.derivative + "': σ table on a constant value");
        o << "sigma = " << Number17(t.sigma.at(0)) << "\n";
      } else {
        o << "variables = " << strings(t.value.variables()) << "\nbreakpoints = [";
        for (size_t k = 0; k < t.value.breakpoints().size(); ++k) {
          o << (k ? ", " : "") << list(t.value.breakpoints()[k]);
        }
        o << "]\nvalue = " << list(t.value.values()) << "\n";
        if (t.sigma.is_constant()) {
          o << "sigma = " << Number17(t.sigma.at(0)) << "\n";
        } else {
          o << "sigma = " << list(t.sigma.values()) << "\n";
        }
      }
    }
  }
  return o.str();
}

void WriteDerivativeSetFile(const std::string& path, const DerivativeSet& set) {
  const std::string text = DerivativeSetToToml(set);
  std::ofstream out(path, std::ios::binary);
  if (!out) throw InputError(path + ": cannot write the derivative-set file");
  out << text;
  if (!out) throw InputError(path + ": writing the derivative-set file failed");
}

DerivativeSet DerivativeSetFromEstimates(const std::vector<ParameterEstimate>& estimates,
                                         const DerivativeSetMapping& mapping,
                                         const std::string& provenance,
                                         const EstimateLinkOptions& options,
                                         std::vector<std::string>* warnings) {
  const std::string where =
      mapping.source.empty() ? std::string("derivative-set mapping") : mapping.source;
  if (!mapping.conventions) {
    throw InputError(where +
                     ": no conventions (reference area, span, chord, moment reference point, "
                     "rate normalisation, angle unit, force axes): the estimates cannot be "
                     "loaded as a derivative set without them; add [conventions]");
  }
  DerivativeSet set;
  set.name = mapping.name;
  set.conventions = *mapping.conventions;
  set.condition = mapping.condition;
  set.mass = mapping.mass;
  set.input_names = mapping.input_names;
  set.provenance = provenance;
  std::vector<std::pair<Coefficient, AeroTerm>> terms;
  for (const ParameterMapping& p : mapping.terms) {
    const ParameterEstimate* e = nullptr;
    for (const ParameterEstimate& x : estimates) {
      if (x.kind == ParameterEstimate::Kind::kParameter && x.name == p.parameter) e = &x;
    }
    if (e == nullptr) {
      std::string names;
      for (const ParameterEstimate& x : estimates) {
        if (x.kind == ParameterEstimate::Kind::kParameter)
          names += (names.empty() ? "" : ", ") + x.name;
      }
      throw InputError(where + ": term '" + p.derivative + "' maps parameter '" + p.parameter +
                       "', which the estimation does not have (parameters: " + names + ")");
    }
    AeroTerm t;
    t.derivative = p.derivative;
    t.regressor = p.regressor;
    t.value = GriddedTable(p.scale * e->value);
    double sigma = options.use_corrected_sigma && std::isfinite(e->corrected_sigma)
                       ? e->corrected_sigma
                       : e->cramer_rao_sigma;
    if (!std::isfinite(sigma)) {
      if (warnings != nullptr) {
        warnings->push_back("parameter '" + p.parameter + "' (" + p.derivative +
                            ") has no σ (held fixed, at a bound or unidentifiable): σ = 0");
      }
      sigma = 0.0;
    }
    t.sigma = GriddedTable(std::abs(p.scale) * sigma);
    terms.emplace_back(p.coefficient, std::move(t));
  }
  set.coefficients = GroupTerms(std::move(terms));
  CheckSet(set, where);
  return set;
}

DerivativeSet LoadEstimateResult(const std::string& result_path,
                                 const DerivativeSetMapping* mapping,
                                 const EstimateLinkOptions& options,
                                 std::vector<std::string>* warnings) {
  const std::string text = ReadWholeFile(result_path, "result file");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::parse_error& e) {
    throw InputError(result_path + ": malformed JSON: " + e.what());
  }
  if (!j.is_object() || !j.contains("schema") || j["schema"] != "mlid-result/1") {
    throw InputError(result_path + ": not an mlid result (schema \"mlid-result/1\" expected)");
  }
  if (options.require_converged && !(j.contains("converged") && j["converged"] == true)) {
    throw InputError(result_path + ": the estimation did not converge (termination \"" +
                     (j.contains("termination") && j["termination"].is_string()
                          ? j["termination"].get<std::string>()
                          : std::string("?")) +
                     "\"); its derivatives are not loaded");
  }
  if (!j.contains("parameters") || !j["parameters"].is_array()) {
    throw InputError(result_path + ": no \"parameters\" list");
  }
  std::vector<ParameterEstimate> estimates;
  for (const auto& p : j["parameters"]) {
    if (!p.is_object() || !p.contains("name") || !p["name"].is_string() || !p.contains("value") ||
        !p["value"].is_number()) {
      throw InputError(result_path +
                       ": a \"parameters\" entry lacks a string name or a numeric value");
    }
    ParameterEstimate e;
    e.name = p["name"].get<std::string>();
    e.value = p["value"].get<double>();
    if (p.contains("std_dev") && p["std_dev"].is_number())
      e.cramer_rao_sigma = p["std_dev"].get<double>();
    if (p.contains("corrected_std_dev") && p["corrected_std_dev"].is_number()) {
      e.corrected_sigma = p["corrected_std_dev"].get<double>();
    }
    if (p.contains("free") && p["free"].is_boolean()) e.free = p["free"].get<bool>();
    estimates.push_back(e);
  }
  std::optional<DerivativeSetMapping> carried;
  if (j.contains("derivative_set")) {
    try {
      carried = MappingFromJson(j["derivative_set"], result_path);
    } catch (const nlohmann::json::exception& e) {
      throw InputError(result_path + ": malformed \"derivative_set\" object: " + e.what());
    }
  }
  DerivativeSetMapping use;
  if (mapping != nullptr) {
    use = *mapping;
    if (carried && carried->conventions) {
      if (use.conventions && !SameConventions(*use.conventions, *carried->conventions)) {
        throw InputError(use.source + ": its [conventions] differ from those " + result_path +
                         " carries; convert explicitly (ConvertConventions) instead");
      }
      if (!use.conventions) use.conventions = carried->conventions;
    }
  } else if (carried) {
    use = *carried;
  } else {
    throw InputError(result_path +
                     ": the result carries no conventions (no \"derivative_set\" object) and no "
                     "mapping file was given: its numbers cannot be loaded as a derivative set "
                     "without the reference geometry, rate normalisation, angle unit and axes "
                     "(give a mapping file, docs/derivative-set.md)");
  }
  if (!use.conventions) {
    throw InputError(result_path + ": neither the result nor the mapping " + use.source +
                     " gives conventions ([conventions])");
  }
  if (use.terms.empty()) throw InputError(result_path + ": the mapping names no terms");
  if (use.source.empty()) use.source = result_path;
  try {
    return DerivativeSetFromEstimates(
        estimates, use,
        "mlid estimate result " + result_path + " (sha256 " + Sha256OfFile(result_path) + ")",
        options, warnings);
  } catch (const InputError& e) {
    throw InputError(result_path + ": " + e.what());
  }
}

double IsaSpeedOfSound(double altitude_m) {
  AtmosphereSample<double> air;
  if (!IsaAtmosphere(altitude_m, &air)) {
    throw InputError("altitude_m = " + Number17(altitude_m) +
                     " is outside the ISA range used (-5000 m to 47000 m)");
  }
  return air.speed_of_sound_mps;
}

double ConditionSpeed(const std::vector<std::pair<std::string, double>>& condition,
                      const std::string& what) {
  bool found = false;
  const double tas = ConditionValue(condition, "tas_mps", &found);
  if (found) {
    if (!(tas > 0.0)) throw InputError(what + ": condition tas_mps must be positive");
    return tas;
  }
  const double mach = ConditionValue(condition, "mach", &found);
  if (found) {
    bool has_altitude = false;
    const double h = ConditionValue(condition, "altitude_m", &has_altitude);
    if (!has_altitude) {
      throw InputError(what +
                       ": the condition has mach but no altitude_m, so its true airspeed "
                       "is unknown (add altitude_m or tas_mps)");
    }
    if (!(mach > 0.0)) throw InputError(what + ": condition mach must be positive");
    return mach * IsaSpeedOfSound(h);
  }
  throw InputError(what +
                   ": the condition gives no speed (tas_mps, or mach and altitude_m), "
                   "which converting the rate normalisation needs");
}

DerivativeSet ConvertConventions(const DerivativeSet& set, const AeroConventions& target,
                                 const std::vector<std::string>& non_angle_inputs) {
  const std::string where = "converting derivative set '" + set.name + "'";
  std::string message;
  if (!target.IsValid(&message)) throw InputError(where + ": target conventions: " + message);
  CheckSet(set, where);
  const AeroConventions& source = set.conventions;
  if (source.reference_area_m2 != target.reference_area_m2 || source.span_m != target.span_m ||
      source.chord_m != target.chord_m) {
    throw InputError(where + ": the reference area, span and chord must be equal (" +
                     Number17(source.reference_area_m2) + " m², " + Number17(source.span_m) +
                     " m, " + Number17(source.chord_m) + " m vs " +
                     Number17(target.reference_area_m2) + " m², " + Number17(target.span_m) +
                     " m, " + Number17(target.chord_m) +
                     " m); rescaling them is not a "
                     "conversion mlid makes");
  }
  if (source.force_axes != target.force_axes) {
    throw InputError(where + ": force axes " + ToString(source.force_axes) + " → " +
                     ToString(target.force_axes) +
                     " are not converted (the rotation by α mixes terms nonlinearly)");
  }
  DerivativeSet out = set;
  // 1. Angle unit.
  if (source.angle_unit != target.angle_unit) {
    const double per_regressor =
        target.angle_unit == AngleUnit::kDegree ? kPi / 180.0 : 180.0 / kPi;
    const double breakpoint_scale = 1.0 / per_regressor;
    for (CoefficientBuildup& b : out.coefficients) {
      for (AeroTerm& t : b.terms) {
        int k = 0;
        for (const std::string& v : t.regressor)
          k += IsAngleVariable(v, set.input_names, non_angle_inputs) ? 1 : 0;
        if (k > 0) {
          const double f = std::pow(per_regressor, k);
          ScaleTerm(&t, [f](int) { return f; });
        }
        if (!t.value.is_constant()) {
          std::vector<std::vector<double>> bps = t.value.breakpoints();
          bool changed = false;
          for (int d = 0; d < t.value.dimensions(); ++d) {
            if (IsAngleVariable(t.value.variables()[d], set.input_names, non_angle_inputs)) {
              for (double& x : bps[d]) x *= breakpoint_scale;
              changed = true;
            }
          }
          if (changed) {
            const bool sigma_table = !t.sigma.is_constant();
            t.value = GriddedTable(t.value.variables(), bps, t.value.values(), t.derivative);
            if (sigma_table) {
              t.sigma = GriddedTable(t.value.variables(), bps, t.sigma.values(), t.derivative);
            }
          }
        }
      }
    }
    for (auto& c : out.condition) {
      if (IsAngleVariable(c.first, set.input_names, non_angle_inputs)) c.second *= breakpoint_scale;
    }
    out.conventions.angle_unit = target.angle_unit;
  }
  // 2. Rate normalisation: x̂ with V_s = x̂ with V_t × (V_t / V_s) per rate regressor.
  const bool source_ref = source.rate_normalization == RateNormalization::kReferenceSpeed;
  const bool target_ref = target.rate_normalization == RateNormalization::kReferenceSpeed;
  if (source_ref != target_ref ||
      (source_ref && source.reference_speed_mps != target.reference_speed_mps)) {
    for (CoefficientBuildup& b : out.coefficients) {
      for (AeroTerm& t : b.terms) {
        int k = 0;
        for (const std::string& v : t.regressor) k += IsRateVariable(v) ? 1 : 0;
        if (k == 0) continue;
        const GriddedTable grid = t.value;
        ScaleTerm(&t, [&](int flat) {
          const double v = (source_ref && target_ref)
                               ? 0.0
                               : SpeedAtGridPoint(grid, flat, set.condition,
                                                  where + ", term '" + t.derivative + "'");
          const double vs = source_ref ? source.reference_speed_mps : v;
          const double vt = target_ref ? target.reference_speed_mps : v;
          return std::pow(vt / vs, k);
        });
      }
    }
  }
  out.conventions.rate_normalization = target.rate_normalization;
  out.conventions.reference_speed_mps = target.reference_speed_mps;
  // 3. Moment reference point.
  const Eigen::Vector3d d = source.moment_reference_m - target.moment_reference_m;
  if (d.squaredNorm() > 0.0) TransferMomentReference(&out, d, where);
  out.conventions.moment_reference_m = target.moment_reference_m;
  CheckSet(out, where);
  return out;
}

}  // namespace mlid::aircraft
