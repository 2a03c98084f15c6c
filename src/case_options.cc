// SPDX-License-Identifier: Apache-2.0
// [options] of a case file: one table row per key (its contexts, meaning, type and
// range), which drives the allowed keys, the refusal of another method's keys and the
// reading. The rows of OutputErrorOptions' fields come from its VisitFields
// (option_fields.h): their types, ranges and meanings are declared there once, and
// its IsValid names the offending key; FilterErrorOptions' IsValid names its key too.
#include <cmath>
#include <set>
#include <string>
#include <vector>

#include "case_reader.h"
#include "mlid/error.h"
#include "mlid/option_fields.h"

namespace mlid::internal {
namespace {

using Reader = TomlReader;

// The Gauss-Newton options of the context's estimator, besides output error's own:
// the extended and discrete filters' optimizer, or none (the steady-state filter has
// its own fields).
GaussNewtonOptions* FilterOptimizer(CaseOptionState* s) {
  return s->estimates_r() ? &s->filter_error.extended.optimizer : nullptr;
}

// `table` output = standard deviation > 0, one entry for every output.
std::vector<double> ReadOutputSigmas(const Reader& r, const toml::value& v, const std::string& w,
                                     const ModelSignature& sig, const std::string& missing_note) {
  if (!v.is_table()) r.Fail(v, w + " must be a table output = standard deviation");
  const int ny = sig.num_outputs();
  std::vector<double> sigma(ny, 0.0);
  std::vector<bool> seen(ny, false);
  for (const auto& [name, value] : Reader::Entries(v)) {
    const int i = IndexOf(sig.outputs, name);
    if (i < 0) r.Fail(*value, w + ": '" + name + "' is not a model output");
    const double sd = r.Number(*value, w + "." + name);
    if (!(sd > 0.0)) r.Fail(*value, w + "." + name + " must be > 0");
    sigma[i] = sd;
    seen[i] = true;
  }
  for (int i = 0; i < ny; ++i) {
    if (!seen[i]) r.Fail(v, w + " has no entry for output '" + sig.outputs[i] + "'" + missing_note);
  }
  return sigma;
}

void ReadNoiseCovariance(const Reader& r, const toml::value& v, const std::string& w,
                         CaseOptionState* s) {
  const int ny = s->signature->num_outputs();
  if (!v.is_array() || static_cast<int>(v.as_array().size()) != ny) {
    r.Fail(v, w + " must be an array of " + std::to_string(ny) + " rows");
  }
  Eigen::MatrixXd& c = s->output_error.noise_covariance;
  c.resize(ny, ny);
  for (int i = 0; i < ny; ++i) {
    const toml::value& row = v.as_array()[i];
    if (!row.is_array() || static_cast<int>(row.as_array().size()) != ny) {
      r.Fail(row,
             w + " row " + std::to_string(i + 1) + " must have " + std::to_string(ny) + " numbers");
    }
    for (int j = 0; j < ny; ++j) c(i, j) = r.Number(row.as_array()[j], w);
  }
}

// Every state and every input of the model, by name [SI units].
void ReadLinearizationPoint(const Reader& r, const toml::value& v, const std::string& w,
                            CaseOptionState* s) {
  if (!v.is_table()) r.Fail(v, w + " must be a table state-or-input = value");
  const ModelSignature& sig = *s->signature;
  FilterErrorOptions* fe = &s->filter_error;
  const int nx = sig.num_states(), nu = sig.num_inputs();
  fe->linearization_state = Eigen::VectorXd::Constant(nx, std::nan(""));
  fe->linearization_input = Eigen::VectorXd::Constant(nu, std::nan(""));
  for (const auto& [name, value] : Reader::Entries(v)) {
    const std::string what = w + "." + name;
    const int i = IndexOf(sig.states, name), j = IndexOf(sig.inputs, name);
    if (i < 0 && j < 0) r.Fail(*value, what + ": not a state or input of the model");
    if (i >= 0 && j >= 0)
      r.Fail(*value, what + ": the name is both a state and an input of the model");
    (i >= 0 ? fe->linearization_state[i] : fe->linearization_input[j]) = r.Number(*value, what);
  }
  for (int i = 0; i < nx + nu; ++i) {
    const bool state = i < nx;
    const double value = state ? fe->linearization_state[i] : fe->linearization_input[i - nx];
    if (std::isnan(value)) {
      r.Fail(v, w + " has no value for " + std::string(state ? "state '" : "input '") +
                    (state ? sig.states[i] : sig.inputs[i - nx]) +
                    "' (give every state and input of the model)");
    }
  }
}

void ReadMeasurementNoiseFree(const Reader& r, const toml::value& v, const std::string& w,
                              CaseOptionState* s) {
  const ModelSignature& sig = *s->signature;
  std::vector<bool>& free = s->filter_error.extended.measurement_noise_free;
  if (v.is_boolean()) {
    free.assign(sig.num_outputs(), v.as_boolean());
  } else if (v.is_array()) {
    free.assign(sig.num_outputs(), false);
    for (const toml::value& n : v.as_array()) {
      const int i = IndexOf(sig.outputs, r.String(n, w));
      if (i < 0) r.Fail(n, w + ": '" + n.as_string().str + "' is not a model output");
      free[i] = true;
    }
  } else {
    r.Fail(v, w + " must be true, false or a list of output names");
  }
}

void ReadInitialStateStd(const Reader& r, const toml::value& v, const std::string& w,
                         CaseOptionState* s) {
  if (!v.is_table()) r.Fail(v, w + " must be a table state = sigma");
  const ModelSignature& sig = *s->signature;
  Eigen::MatrixXd& p0 = s->filter_error.extended.initial_covariance;
  p0 = Eigen::MatrixXd::Zero(sig.num_states(), sig.num_states());
  for (const auto& [name, value] : Reader::Entries(v)) {
    const int i = IndexOf(sig.states, name);
    if (i < 0) r.Fail(*value, w + ": '" + name + "' is not a state");
    const double sd = r.Number(*value, w + "." + name);
    if (sd < 0.0) r.Fail(*value, w + "." + name + " must be >= 0");
    p0(i, i) = sd * sd;
  }
}

constexpr int kOe = kOutputErrorContext;
constexpr int kSteady = kSteadyStateContext;
constexpr int kEkf = kExtendedContext;
constexpr int kDiscrete = kDiscreteContext;
constexpr int kR = kEstimatedRContext;
constexpr int kFe = kFilterErrorContext;
constexpr int kAll = kAnyContext;

// A key of FilterErrorOptions::VisitFields or ExtendedFilterErrorOptions::VisitFields,
// read by its declared type and range into the filter's options.
CaseOptionRow FilterField(const char* key, int contexts, const char* doc) {
  CaseOptionRow row{key, contexts, doc};
  row.filter_declared = true;
  return row;
}

// The keys read by hand, in the order of application: the filter first (before the
// declared rows), noise_covariance after noise_std (so that it wins).
// Ranges the Options structs check themselves (IsValid) are not repeated here.
const std::vector<CaseOptionRow> kHandRows = {
    // The filter first: the other keys are read for the filter it names.
    FilterField("filter", kFe,
                "the filter: steady-state (ml_fem2), extended (EKF) or discrete-steady-state"),
    // --- output error alone ---
    {"noise_std", kOe, "R = diag(sigma^2) by output, for noise = \"given\"",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const std::vector<double> sd = ReadOutputSigmas(r, v, w, *s->signature, "");
       const int ny = static_cast<int>(sd.size());
       s->output_error.noise_covariance = Eigen::MatrixXd::Zero(ny, ny);
       for (int i = 0; i < ny; ++i) s->output_error.noise_covariance(i, i) = sd[i] * sd[i];
     }},
    {"noise_covariance", kOe, "R itself, for noise = \"given\"", ReadNoiseCovariance},
    {"jacobians", kAll, "model Jacobians: exact (AD) or central differences",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->central_differences = r.Choice(v, w,
                                         std::vector<std::pair<const char*, bool>>{
                                             {"exact", false}, {"central-difference", true}});
     }},
    {"central_difference_step", kAll, "relative step of jacobians = \"central-difference\"",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->central_difference_step = r.Number(v, w, NumberRange::Open(0.0, 0.1));
     }},
    {"start", kAll, "start values: as given, or from the equation-error regression",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->start = r.Choice(
           v, w,
           std::vector<std::pair<const char*, StartMethod>>{
               {"given", StartMethod::kGiven}, {"equation-error", StartMethod::kEquationError}});
     }},
    {"equation_error", kAll,
     "[options.equation_error]: the regression of start = \"equation-error\"",
     // Read once the gusts are known (ReadEquationErrorOptions).
     [](const auto&, const auto&, const auto&, auto*) {}},
    // --- filter error ---
    {"linearization_point", kSteady | kDiscrete, "the steady-state filters' linearisation point",
     ReadLinearizationPoint},
    FilterField("linearization", kSteady,
                "A and C of the gain: central differences or exact Jacobians"),
    FilterField("linearization_step", kSteady, "absolute state step of those central differences"),
    FilterField("gain_derivative", kSteady,
                "dK/dp: differentiated Riccati equation or central differences"),
    FilterField("gain_derivative_step", kSteady,
                "relative step of the gain-derivative differences"),
    FilterField("compensation_start_iteration", kSteady,
                "iteration from which R is re-estimated and F compensated"),
    FilterField("constrain_gain", kSteady, "keep diag(KC) <= 1 in every step"),
    FilterField("covariance_point", kSteady,
                "sigma from the information at the solution or the last step"),
    // --- the filters that estimate R ---
    FilterField("curvature_step", kR, "relative step of the central curvature differences"),
    FilterField("forward_curvature_step", kEkf,
                "relative step of the forward curvature differences"),
    FilterField("curvature_difference", kEkf,
                "the EKF's curvature differences: forward or central"),
    {"measurement_noise_std", kR, "start values of sigma_i by output",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.extended.measurement_noise_sigma = ReadOutputSigmas(
           r, v, w, *s->signature, " (give every output, or none for the output-error start)");
     }},
    {"measurement_noise_free", kR, "which sigma_i are estimated", ReadMeasurementNoiseFree},
    {"initial_state_std", kEkf, "P_0 = diag(sigma^2) of every segment's initial state",
     ReadInitialStateStd},
    FilterField("divergence_ratio", kR, "nu^2/B above which a channel counts towards divergence"),
    FilterField("divergence_samples", kR,
                "samples above divergence_ratio that make the filter diverge"),
    FilterField("start_relaxation_passes", kR,
                "passes of the start-up relaxation of the free sigma_i"),
};

// The context rules of the declared keys that a filter-error case reads too: the
// contexts besides output error, and how the value reaches the filter's options. A
// filter-error case reads them into OutputErrorOptions as well, for its output-error
// start, except those the filter reads itself (`own`: other choices or another range).
struct FilterErrorUse {
  const char* key;
  int contexts;
  void (*share)(CaseOptionState* s) = nullptr;
  CaseOptionRow::Read own = nullptr;
};

// The steady-state filter's own fields, or nullptr in another context.
FilterErrorOptions* Steady(CaseOptionState* s) {
  return s->context == kSteady ? &s->filter_error : nullptr;
}

const FilterErrorUse kFilterErrorUses[] = {
    {"integrator", kFe,
     [](auto* s) { s->filter_error.integrator.method = s->output_error.integrator.method; }},
    {"substeps", kFe,
     [](auto* s) { s->filter_error.integrator.substeps = s->output_error.integrator.substeps; }},
    {"input_interpolation", kFe,
     [](auto* s) {
       s->filter_error.integrator.input_interpolation =
           s->output_error.integrator.input_interpolation;
     }},
    {"optimizer", kR,
     [](auto* s) { FilterOptimizer(s)->method = s->output_error.optimizer.method; }},
    {"levenberg_marquardt_fallback", kR,
     [](auto* s) {
       FilterOptimizer(s)->levenberg_marquardt_fallback =
           s->output_error.optimizer.levenberg_marquardt_fallback;
     }},
    {"max_iterations", kFe,
     [](auto* s) {
       const int n = s->output_error.optimizer.max_iterations;
       if (FilterErrorOptions* f = Steady(s)) f->max_iterations = n;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->max_iterations = n;
     }},
    {"max_step_halvings", kFe,
     [](auto* s) {
       const int n = s->output_error.optimizer.max_step_halvings;
       if (FilterErrorOptions* f = Steady(s)) f->max_step_halvings = n;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->max_step_halvings = n;
     }},
    {"noise_determinant_tolerance", kSteady,
     [](auto* s) {
       s->filter_error.noise_determinant_tolerance =
           s->output_error.optimizer.noise_determinant_tolerance;
     }},
    {"relative_cost_tolerance", kR,
     [](auto* s) {
       FilterOptimizer(s)->relative_cost_tolerance =
           s->output_error.optimizer.relative_cost_tolerance;
     }},
    {"newton_decrement_tolerance", kR,
     [](auto* s) {
       FilterOptimizer(s)->newton_decrement_tolerance =
           s->output_error.optimizer.newton_decrement_tolerance;
     }},
    {"step_tolerance", kR,
     [](auto* s) {
       FilterOptimizer(s)->step_tolerance = s->output_error.optimizer.step_tolerance;
     }},
    {"sigma_step_tolerance", kFe,
     [](auto* s) {
       const double x = s->output_error.optimizer.sigma_step_tolerance;
       if (FilterErrorOptions* f = Steady(s)) f->sigma_step_tolerance = x;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->sigma_step_tolerance = x;
     }},
    {"rank_threshold", kFe,
     [](auto* s) {
       const double x = s->output_error.optimizer.rank_threshold;
       if (FilterErrorOptions* f = Steady(s)) f->rank_threshold = x;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->rank_threshold = x;
     }},
    {"correlation_warning", kFe,
     [](auto* s) { s->filter_error.correlation_warning = s->output_error.correlation_warning; }},
    {"fit_max_lag", kFe,
     [](auto* s) { s->filter_error.fit_max_lag = s->output_error.fit_max_lag; }},
    {"sensitivities", kFe, nullptr,
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       if (FilterErrorOptions* f = Steady(s)) {
         f->sensitivities = r.Choice(
             v, w,
             std::vector<std::pair<const char*, FilterErrorOptions::Sensitivities>>{
                 {"exact", FilterErrorOptions::Sensitivities::kExact},
                 {"forward-difference", FilterErrorOptions::Sensitivities::kForwardDifference}});
         return;
       }
       using S = ExtendedFilterErrorOptions::Sensitivities;
       s->filter_error.extended.sensitivities =
           r.Choice(v, w,
                    std::vector<std::pair<const char*, S>>{
                        {"exact", S::kExact}, {"central-difference", S::kCentralDifference}});
     }},
    {"sensitivity_step", kFe, nullptr,
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const double x = r.Number(v, w);
       if (FilterErrorOptions* f = Steady(s)) f->sensitivity_step = x;
       if (s->estimates_r()) s->filter_error.extended.difference_step = x;
     }},
};

// The visitor (option_fields.h) that makes one table row of each case-file field.
class RowMaker {
 public:
  // `options`: rows of [options] (with the filter-error uses); else of a sub-table.
  RowMaker(std::vector<CaseOptionRow>* rows, bool options) : rows_(rows), options_(options) {}
  template <class E>
  void Choice(const OptionName& name, const E& value, OptionChoices<E> choices, const char* doc) {
    std::string valid, default_value;
    for (const auto& c : choices) {
      valid += (valid.empty() ? "\"" : ", \"") + std::string(c.first) + "\"";
      if (c.second == value) default_value = "\"" + std::string(c.first) + "\"";
    }
    Add(name, doc, "string", valid, default_value);
  }
  void Integer(const OptionName& name, int value, int lower, int upper, const char* doc) {
    Add(name, doc, "integer", "[" + std::to_string(lower) + ", " + std::to_string(upper) + "]",
        std::to_string(value));
  }
  void Number(const OptionName& name, double value, const OptionRange& range, const char* doc) {
    Add(name, doc, "number", range.Describe(), FormatOptionNumber(value));
  }
  void Bool(const OptionName& name, bool value, const char* doc) {
    Add(name, doc, "bool", "", value ? "true" : "false");
  }
  template <class S>
  void Nested(const char*, const S& sub) {
    S::VisitFields(sub, *this);
  }

 private:
  void Add(const OptionName& name, const char* doc, const char* type, std::string valid,
           std::string default_value) {
    if (!name.case_file) return;
    CaseOptionRow row{name.key, kOe, doc};
    row.declared = true;
    row.type = type;
    row.valid = std::move(valid);
    row.default_value = std::move(default_value);
    for (const FilterErrorUse& use : kFilterErrorUses) {
      if (!options_ || std::string(use.key) != name.key) continue;
      row.contexts |= use.contexts;
      row.share = use.share;
      row.read = use.own;
    }
    rows_->push_back(std::move(row));
  }
  std::vector<CaseOptionRow>* rows_;
  bool options_;
};

std::vector<CaseOptionRow> MakeOptionTable() {
  std::vector<CaseOptionRow> rows = {kHandRows.front()};  // the filter
  RowMaker maker(&rows, /*options=*/true);
  const OutputErrorOptions defaults;
  OutputErrorOptions::VisitFields(defaults, maker);
  rows.insert(rows.end(), kHandRows.begin() + 1, kHandRows.end());
  return rows;
}

void ReadRow(const TomlReader& r, const CaseOptionRow& row, const toml::value& v,
             CaseOptionState* s) {
  const std::string what = std::string("options.") + row.key;
  if (row.declared && (s->context == kOe || row.read == nullptr)) {
    FieldReader reader(r, v, row.key, what);
    OutputErrorOptions::VisitFields(s->output_error, reader);
    if (s->context != kOe && row.share != nullptr) row.share(s);
    return;
  }
  if (row.filter_declared) {
    FieldReader reader(r, v, row.key, what);
    FilterErrorOptions::VisitFields(s->filter_error, reader);
    if (s->estimates_r()) ExtendedFilterErrorOptions::VisitFields(s->filter_error.extended, reader);
    return;
  }
  row.read(r, v, what, s);
}

}  // namespace

const std::vector<CaseOptionRow>& EquationErrorOptionTable() {
  static const std::vector<CaseOptionRow> table = [] {
    std::vector<CaseOptionRow> rows;
    RowMaker maker(&rows, /*options=*/false);
    const EquationErrorOptions defaults;
    EquationErrorOptions::VisitFields(defaults, maker);
    return rows;
  }();
  return table;
}

std::vector<CaseOptionRow> FilterOptionRows(bool extended) {
  std::vector<CaseOptionRow> rows;
  RowMaker maker(&rows, /*options=*/false);
  const FilterErrorOptions defaults;
  if (extended) {
    ExtendedFilterErrorOptions::VisitFields(defaults.extended, maker);
  } else {
    FilterErrorOptions::VisitFields(defaults, maker);
  }
  return rows;
}

const std::vector<CaseOptionRow>& CaseOptionTable() {
  static const std::vector<CaseOptionRow> table = MakeOptionTable();
  return table;
}

std::string DescribeContexts(int contexts) {
  const std::pair<int, const char*> names[] = {
      {kOe, "method = \"output-error\""},
      {kSteady, "method = \"filter-error\" with filter = \"steady-state\""},
      {kEkf, "method = \"filter-error\" with filter = \"extended\""},
      {kDiscrete, "method = \"filter-error\" with filter = \"discrete-steady-state\""}};
  std::string out;
  for (const auto& n : names) {
    if (contexts & n.first) out += (out.empty() ? "" : " or ") + std::string(n.second);
  }
  return out;
}

// Reads the keys of `options` in table order.
void CaseReader::ApplyOptions(const toml::value& options, CaseOptionState* state) const {
  for (const CaseOptionRow& row : CaseOptionTable()) {
    if (const toml::value* v = Find(options, row.key)) ReadRow(*this, row, *v, state);
  }
}

void CaseReader::ReadOptions(const toml::value& o, CaseDefinition* def) {
  CaseOptionState state;
  state.signature = &def->model.model->signature();
  state.output_error = def->options;
  state.filter_error = def->filter_error_options;
  state.start = def->start;
  state.central_differences = central_differences_;
  state.central_difference_step = central_difference_step_;
  state.context = kOe;
  if (def->method == EstimationMethod::kFilterError) {
    state.context = kSteady;
    if (auto* v = Find(o, "filter")) {
      state.context = Choice<int>(
          *v, "options.filter",
          {{"steady-state", kSteady}, {"extended", kEkf}, {"discrete-steady-state", kDiscrete}});
    }
  }
  // An unknown key is told the keys of this case's method (and the nearest of them);
  // a key of another method (or filter) is refused below, naming where it applies.
  std::vector<std::string> keys;
  for (const CaseOptionRow& row : CaseOptionTable()) {
    if ((row.contexts & state.context) != 0 || Find(o, row.key)) keys.push_back(row.key);
  }
  AllowKeys(o, keys, "[options] of " + DescribeContexts(state.context));
  // Keys of another method (or filter) are refused, not ignored.
  for (const CaseOptionRow& row : CaseOptionTable()) {
    if (!Find(o, row.key)) continue;
    if ((row.contexts & state.context) == 0) {
      FailAt(o, row.key,
             std::string("options.") + row.key + " applies to " + DescribeContexts(row.contexts) +
                 ", not to this case (" + DescribeContexts(state.context) + ")");
    }
  }
  ApplyOptions(o, &state);
  // Before OutputErrorOptions::IsValid, whose message names noise_covariance alone.
  if (state.output_error.noise == NoiseCovariance::kGiven &&
      state.output_error.noise_covariance.size() == 0) {
    FailAt(o, "noise",
           "options.noise = \"given\" needs options.noise_std or options.noise_covariance");
  }
  // The Options structs name the key of their first offending option.
  std::string message, key;
  if (state.filter_error_case() && !state.filter_error.IsValid(&message, &key)) {
    FailAt(o, key, "[options]: " + message);
  }
  if (!state.output_error.IsValid(&message, &key)) FailAt(o, key, "[options]: " + message);
  def->options = state.output_error;
  def->filter_error_options = state.filter_error;
  def->start = state.start;
  central_differences_ = state.central_differences;
  central_difference_step_ = state.central_difference_step;
}

// `[options.equation_error]`: EquationErrorOptions, read once the gusts are known
// (state_outputs has one entry per state of the estimation model).
void CaseReader::ReadEquationErrorOptions(const toml::value& o, CaseDefinition* def) const {
  const toml::value* e = Find(o, "equation_error");
  if (e == nullptr) return;
  if (def->start != StartMethod::kEquationError) {
    Fail(*e,
         "[options.equation_error] applies to start = \"equation-error\", not to this case "
         "(options.start = \"given\")");
  }
  std::vector<std::string> keys = {"state_outputs"};
  for (const CaseOptionRow& row : EquationErrorOptionTable()) keys.push_back(row.key);
  AllowKeys(*e, keys, "[options.equation_error]");
  const ModelSignature& sig = def->model.model->signature();
  const std::string w = "options.equation_error.";
  auto apply = [&](const std::string& key, const toml::value& v, EquationErrorOptions* x) {
    if (key != "state_outputs") {
      FieldReader reader(*this, v, key.c_str(), w + key);  // by its declared type and range
      EquationErrorOptions::VisitFields(*x, reader);
      return;
    }
    if (!v.is_table()) Fail(v, w + "state_outputs must be a table state = \"output\"");
    // Unlisted states: the output of the same name, as the library's default.
    x->state_outputs.assign(sig.num_states() + def->gusts.size(), "");
    for (int i = 0; i < sig.num_states(); ++i) {
      if (IndexOf(sig.outputs, sig.states[i]) >= 0) x->state_outputs[i] = sig.states[i];
    }
    for (const auto& [state, value] : Entries(v)) {
      const std::string what = w + "state_outputs." + state;
      const int i = IndexOf(sig.states, state);
      if (i < 0) {
        bool gust = false;
        for (const GustChannel& g : def->gusts) gust = gust || g.name == state;
        Fail(*value,
             w + "state_outputs: '" + state + "' is " +
                 (gust ? "a gust state, which is not measured" : "not a state of the model"));
      }
      const std::string out = String(*value, what);
      if (!out.empty() && IndexOf(sig.outputs, out) < 0) {
        Fail(*value,
             what + " = \"" + out + "\" is not an output of the model (\"\": not measured)");
      }
      x->state_outputs[i] = out;
    }
  };
  EquationErrorOptions& x = def->equation_error_options;
  for (const auto& [key, v] : Entries(*e)) apply(key, *v, &x);
  std::string message, bad_key;
  if (!x.IsValid(&message, &bad_key)) {
    FailAt(*e, bad_key, "[options.equation_error]: " + message);
  }
}

}  // namespace mlid::internal
