// SPDX-License-Identifier: Apache-2.0
// The case file's reader: the whole file in order, [case], [parameters] and [[priors]];
// the other sections are read in case_options.cc, case_records.cc and
// case_process_noise.cc (case_reader.h).
#include "mlid/case_file.h"

#include <cmath>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include "case_reader.h"
#include "io/input_file.h"
#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/error.h"

namespace mlid {
namespace internal {

std::string CaseReader::DerivativeSetPath() const {
  const toml::value* c = Find(root(), "case");
  if (c == nullptr || !c->is_table()) return "";
  const toml::value* v = Find(*c, "derivative_set");
  return v == nullptr ? std::string() : ResolvePath(*v, "case.derivative_set");
}

// `[case] derivative_set`: the mapping file, loaded, with conventions, naming only
// parameters of the model.
void CaseReader::ReadDerivativeSet(const toml::value& v, const ModelSignature& sig,
                                   CaseDefinition* def) const {
  def->derivative_set_path = ResolvePath(v, "case.derivative_set");
  try {
    def->derivative_set = aircraft::LoadDerivativeSetMapping(def->derivative_set_path);
  } catch (const InputError& e) {
    Fail(v, std::string("case.derivative_set: ") + e.what());
  }
  if (!def->derivative_set->conventions) {
    Fail(v, "case.derivative_set: the mapping file " + def->derivative_set_path +
                " has no [conventions]; the result would carry numbers without them");
  }
  for (const aircraft::ParameterMapping& t : def->derivative_set->terms) {
    if (IndexOf(sig.parameters, t.parameter) < 0) {
      std::string list;
      for (const std::string& n : sig.parameters) list += (list.empty() ? "" : ", ") + n;
      Fail(v, "case.derivative_set: the mapping file " + def->derivative_set_path +
                  " maps parameter '" + t.parameter + "' (derivative '" + t.derivative +
                  "'), which the model " + def->model_path + " does not have (parameters: " + list +
                  ")");
    }
  }
}

void CaseReader::ReadParameters(const toml::value& section, const toml::value* priors,
                                CaseDefinition* def) {
  const ParameterSet& original = def->model.parameters;
  std::vector<Parameter> params = original.parameters();
  std::map<std::string, GaussianPrior> single_priors;
  std::set<std::string> overridden_prior;
  if (section.is_table()) {
    for (const auto& kv : section.as_table()) {
      const int j = original.Find(kv.first);
      if (j < 0) {
        std::string known;
        for (const Parameter& p : params) known += (known.empty() ? "" : ", ") + p.name;
        Fail(kv.second,
             "[parameters]: '" + kv.first + "' is not a parameter of the model (" + known + ")");
      }
      Parameter& p = params[j];
      const std::string what = "parameters." + kv.first;
      if (!kv.second.is_table()) {
        p.value = Number(kv.second, what);
        if (!(p.lower <= p.value && p.value <= p.upper)) {
          Fail(kv.second, what + " = " + FormatNumber(p.value) +
                              " lies outside the model's bounds [" + FormatNumber(p.lower) + ", " +
                              FormatNumber(p.upper) + "]");
        }
        continue;
      }
      AllowKeys(kv.second, {"value", "free", "lower", "upper", "prior"},
                "[parameters] " + kv.first);
      if (auto* v = Find(kv.second, "value")) p.value = Number(*v, what + ".value");
      if (auto* v = Find(kv.second, "free")) p.free = Bool(*v, what + ".free");
      if (auto* v = Find(kv.second, "lower")) p.lower = Number(*v, what + ".lower", true);
      if (auto* v = Find(kv.second, "upper")) p.upper = Number(*v, what + ".upper", true);
      if (p.lower > p.upper) {
        Fail(kv.second, what + ": the lower bound " + FormatNumber(p.lower) +
                            " is above the upper bound " + FormatNumber(p.upper));
      }
      if (!(p.lower <= p.value && p.value <= p.upper)) {
        Fail(kv.second, what + ": value " + FormatNumber(p.value) + " lies outside [" +
                            FormatNumber(p.lower) + ", " + FormatNumber(p.upper) + "]");
      }
      if (auto* v = Find(kv.second, "prior")) {
        AllowKeys(*v, {"mean", "sigma"}, what + ".prior");
        if (!Find(*v, "mean") || !Find(*v, "sigma")) Fail(*v, what + ".prior needs mean and sigma");
        GaussianPrior g;
        g.names = {kv.first};
        g.mean = Eigen::VectorXd::Constant(1, Number(v->at("mean"), what + ".prior.mean"));
        const double s = Number(v->at("sigma"), what + ".prior.sigma");
        if (!(s > 0.0) || !std::isfinite(s))
          Fail(v->at("sigma"), what + ".prior.sigma must be > 0");
        g.covariance = Eigen::MatrixXd::Constant(1, 1, s * s);
        single_priors[kv.first] = g;
        overridden_prior.insert(kv.first);
      }
    }
  }
  std::vector<GaussianPrior> all;
  if (priors != nullptr) {
    all = ReadPriors(*priors, original);
    for (const GaussianPrior& g : all) {
      for (const std::string& n : g.names) overridden_prior.insert(n);
    }
  }
  ParameterSet set;
  try {
    for (const Parameter& p : params) set.Add(p);
    for (const GaussianPrior& g : original.priors()) {
      bool replaced = false;
      for (const std::string& n : g.names) replaced = replaced || overridden_prior.count(n);
      if (!replaced) set.AddPrior(g);
    }
    for (const auto& kv : single_priors) set.AddPrior(kv.second);
    for (const GaussianPrior& g : all) set.AddPrior(g);
  } catch (const InputError& e) {
    throw InputError(source() + ": " + e.what());
  }
  def->parameters = set;
}

// `[[priors]]`: joint Gaussian priors on parameters of the model.
std::vector<GaussianPrior> CaseReader::ReadPriors(const toml::value& priors,
                                                  const ParameterSet& original) const {
  std::vector<GaussianPrior> all;
  if (!priors.is_array()) Fail(priors, "priors must be an array of tables [[priors]]");
  for (const toml::value& entry : priors.as_array()) {
    AllowKeys(entry, {"names", "mean", "covariance", "sigma"}, "[[priors]]");
    GaussianPrior g;
    if (!Find(entry, "names") || !entry.at("names").is_array())
      Fail(entry, "[[priors]] needs names = [...]");
    for (const toml::value& n : entry.at("names").as_array()) {
      g.names.push_back(String(n, "a prior name"));
      if (original.Find(g.names.back()) < 0) {
        Fail(n, "[[priors]]: '" + g.names.back() + "' is not a parameter of the model");
      }
    }
    const int m = static_cast<int>(g.names.size());
    if (!Find(entry, "mean") || !entry.at("mean").is_array() ||
        static_cast<int>(entry.at("mean").as_array().size()) != m) {
      Fail(entry, "[[priors]] needs mean = [...] with " + std::to_string(m) + " numbers");
    }
    g.mean.resize(m);
    for (int a = 0; a < m; ++a) g.mean[a] = Number(entry.at("mean").as_array()[a], "prior mean");
    g.covariance = Eigen::MatrixXd::Zero(m, m);
    if (auto* c = Find(entry, "covariance")) {
      if (!c->is_array() || static_cast<int>(c->as_array().size()) != m)
        Fail(*c, "prior covariance must have " + std::to_string(m) + " rows");
      for (int a = 0; a < m; ++a) {
        const toml::value& row = c->as_array()[a];
        if (!row.is_array() || static_cast<int>(row.as_array().size()) != m)
          Fail(row, "prior covariance rows must have " + std::to_string(m) + " numbers");
        for (int b = 0; b < m; ++b)
          g.covariance(a, b) = Number(row.as_array()[b], "prior covariance");
      }
    } else if (auto* s = Find(entry, "sigma")) {
      if (!s->is_array() || static_cast<int>(s->as_array().size()) != m)
        Fail(*s, "prior sigma must have " + std::to_string(m) + " numbers");
      for (int a = 0; a < m; ++a) {
        const double sa = Number(s->as_array()[a], "prior sigma");
        if (!(sa > 0.0))
          Fail(s->as_array()[a], "[[priors]] sigma must be > 0, got " + std::to_string(sa));
        g.covariance(a, a) = sa * sa;
      }
    } else {
      Fail(entry, "[[priors]] needs covariance = [[...]] or sigma = [...]");
    }
    all.push_back(g);
  }
  return all;
}

// `[case]`: name, method, the model file (loaded) and the derivative-set mapping.
void CaseReader::ReadCase(const toml::value& c, CaseDefinition* def) {
  AllowKeys(c, {"name", "model", "method", "derivative_set"}, "[case]");
  const toml::value* aircraft = Find(root(), "aircraft");
  const toml::value* rig = Find(root(), "rig");  // case_aircraft.cc: the 3-DOF rig
  if (aircraft != nullptr && rig != nullptr) {
    Fail(*rig, "[aircraft] and [rig] both name the model to estimate; give one of them");
  }
  if (auto* v = Find(c, "name")) def->name = String(*v, "case.name");
  if (auto* v = Find(c, "method")) {
    def->method = Choice<EstimationMethod>(*v, "case.method",
                                           {{"output-error", EstimationMethod::kOutputError},
                                            {"filter-error", EstimationMethod::kFilterError},
                                            {"output_error", EstimationMethod::kOutputError},
                                            {"filter_error", EstimationMethod::kFilterError}});
  }
  if (aircraft != nullptr && Find(c, "model")) {
    FailAt(c, "model",
           "[case] model and [aircraft] both name the model to estimate; give one of them");
  }
  if (rig != nullptr && Find(c, "model")) {
    FailAt(c, "model", "[case] model and [rig] both name the model to estimate; give one of them");
  }
  if (given_model_ != nullptr) {
    if (Find(c, "model")) {
      FailAt(c, "model", "[case] model names a model file, and the model is given as text too");
    }
    if (aircraft != nullptr) Fail(*aircraft, "[aircraft] and a model given as text");
    if (rig != nullptr) Fail(*rig, "[rig] and a model given as text");
    def->model_path = given_model_->source;
    def->model = *given_model_;
  } else if (aircraft != nullptr) {
    ReadAircraft(*aircraft, def);
  } else if (rig != nullptr) {
    ReadRig(*rig, def);
  } else {
    if (!Find(c, "model")) {
      Fail(c, "[case] needs model = \"model.toml\" (or an [aircraft] table with a flight file)");
    }
    def->model_path = ResolvePath(c.at("model"), "case.model");
    def->model = LoadModelFile(def->model_path);
  }
  if (auto* v = Find(c, "derivative_set")) {
    ReadDerivativeSet(*v, def->model.model->signature(), def);
  }
}

// The steady-state filter's likelihood has no prior term (the time-varying and the
// discrete filters take priors): refused where the prior is written.
// The steady-state filter's refusal (RefuseForSteadyState, the estimator's own rule),
// said where the case file gives what it refuses. record_of[s] is the [[records]] entry
// segment s came from.
void CaseReader::CheckSteadyStateRules(const toml::value& root, const CaseDefinition& def,
                                       const std::vector<int>& record_of) const {
  using Rule = SteadyStateRefusal::Rule;
  const SteadyStateRefusal r = RefuseForSteadyState(
      def.estimation_model->signature(), def.parameters, def.process_noise, def.segments);
  switch (r.rule) {
    case Rule::kNone:
      return;
    case Rule::kPrior: {
      if (auto* v = Find(root, "priors")) Fail(*v, "[[priors]]: " + r.message);
      const toml::value* p = Find(root, "parameters");
      const toml::value* entry = p != nullptr ? Find(*p, r.parameter) : nullptr;
      if (entry != nullptr && Find(*entry, "prior")) {
        Fail(entry->at("prior"), "parameters." + r.parameter + ".prior: " + r.message);
      }
      if (!Find(root, "case")) Fail(root, "the model " + def.model_path + " puts " + r.message);
      FailAt(root.at("case"), "model", "the model file " + def.model_path + " puts " + r.message);
    }
    case Rule::kFreeInitialState:
      for (size_t s = 0; s < def.segments.size(); ++s) {
        if (def.segments[s].name != r.segment) continue;
        const int i = record_of[s];
        FailAt(root.at("records").as_array()[i], "estimate_initial_state",
               "[[records]] #" + std::to_string(i + 1) + ": " + r.message +
                   " (estimate_initial_state here or free = true in the model file)");
      }
      break;
    case Rule::kFullProcessNoise: {
      const toml::value& noise = root.at("process_noise");
      for (const auto& [key, value] : Entries(noise)) {
        if (key.find(',') != std::string::npos) {
          Fail(*value, "process_noise." + key + ": " + r.message + " ([options] filter)");
        }
      }
      break;
    }
  }
  Fail(root, r.message);
}

CaseDefinition CaseReader::Read() {
  const toml::value& root = TomlReader::root();
  AllowKeys(root,
            {"case", "options", "parameters", "priors", "process_noise", "records", "stabilisation",
             "instruments", "aircraft", "rig"},
            "the case file");
  CaseDefinition def;
  def.path = source();
  // With the model given as a value, [case] (name, method) may be left out.
  if (!Find(root, "case") && given_model_ == nullptr) {
    Fail(root, "the case file needs a [case] table with model = \"...\"");
  }
  const toml::value no_case = toml::table{};
  ReadCase(Find(root, "case") ? root.at("case") : no_case, &def);
  const ModelSignature& sig = def.model.model->signature();

  if (auto* v = Find(root, "options")) ReadOptions(*v, &def);
  if (auto* v = Find(root, "stabilisation")) ReadStabilisation(*v, &def);
  ReadParameters(Find(root, "parameters") ? root.at("parameters") : toml::value(),
                 Find(root, "priors"), &def);
  const bool filter_error = def.method == EstimationMethod::kFilterError;
  // The steady-state filter's likelihood has no prior term and holds x0; the
  // time-varying one (filter = "extended") takes both.
  const bool steady_state =
      filter_error && def.filter_error_options.filter == FilterErrorOptions::Filter::kSteadyState;
  // Coloured process noise: the gusts first, so that F is named over all states.
  const toml::value* process_noise = Find(root, "process_noise");
  const toml::value* gusts = process_noise != nullptr && process_noise->is_table()
                                 ? Find(*process_noise, "gusts")
                                 : nullptr;
  if (gusts != nullptr && gusts->is_table()) {
    if (IndexOf(sig.states, "gusts") >= 0) {
      Fail(*gusts,
           "[process_noise]: the model has a state named 'gusts'; give its f_ii as a bare "
           "number (gusts = 0.1), a table here is the gust section");
    }
    if (!filter_error) {
      Fail(*gusts,
           "[process_noise.gusts] (coloured process noise) applies to method = "
           "\"filter-error\"; this case is \"output-error\" ([case] method)");
    }
    ReadGusts(*gusts, &def);
  }
  if (filter_error) ReadProcessNoise(process_noise, &def);
  if (auto* v = filter_error ? nullptr : Find(root, "process_noise")) {
    Fail(*v,
         "[process_noise] applies to method = \"filter-error\"; this case is "
         "\"output-error\" ([case] method)");
  }
  if (!Find(root, "records") || !root.at("records").is_array() ||
      root.at("records").as_array().empty()) {
    Fail(root, "the case file needs at least one [[records]] entry");
  }
  const toml::array& records = root.at("records").as_array();
  std::vector<int> record_of;  // the [[records]] entry of every segment
  for (size_t i = 0; i < records.size(); ++i) {
    ReadRecord(records[i], static_cast<int>(i), &def);
    record_of.resize(def.segments.size(), static_cast<int>(i));
  }
  AssembleEstimationModel(&def);
  AssembleFrozenStates(&def);
  if (auto* v = Find(root, "instruments")) {
    ReadInstruments(*v, def);
    AssembleInstruments(&def);
  }
  if (steady_state) CheckSteadyStateRules(root, def, record_of);
  if (auto* v = Find(root, "options")) ReadEquationErrorOptions(*v, &def);
  return def;
}

}  // namespace internal

const char* ToString(EstimationMethod method) {
  switch (method) {
    case EstimationMethod::kFilterError:
      return "filter-error";
    case EstimationMethod::kOutputError:
      break;
  }
  return "output-error";
}

const char* ToString(StartMethod start) {
  return start == StartMethod::kEquationError ? "equation-error" : "given";
}

CaseDefinition ParseCaseText(const std::string& text, const std::string& source_name,
                             const std::string& base_directory) {
  return internal::CaseReader(text, source_name, base_directory).Read();
}

CaseDefinition ParseCaseText(const std::string& text, const std::string& source_name,
                             const std::string& base_directory, const ModelDefinition& model) {
  return internal::CaseReader(text, source_name, base_directory, &model).Read();
}

std::string CaseDerivativeSetPath(const std::string& path) {
  internal::RequireRegularFile(path, "case file");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot open case file '" + path + "'");
  std::ostringstream text;
  text << in.rdbuf();
  return internal::CaseReader(text.str(), path, internal::DirectoryOf(path)).DerivativeSetPath();
}

CaseDefinition LoadCaseFile(const std::string& path) {
  internal::RequireRegularFile(path, "case file");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot open case file '" + path + "'");
  std::ostringstream text;
  text << in.rdbuf();
  return ParseCaseText(text.str(), path, internal::DirectoryOf(path));
}

}  // namespace mlid
