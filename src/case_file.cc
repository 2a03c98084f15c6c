// SPDX-License-Identifier: Apache-2.0
#include "mlid/case_file.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <map>
#include <set>
#include <sstream>
#include <toml.hpp>

#include "io/toml_reader.h"
#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/autodiff_model.h"
#include "mlid/error.h"
#include "mlid/io/ascii_reader.h"
#include "mlid/io/csv_reader.h"
#include "mlid/io/mat_reader.h"

namespace mlid {
namespace {

using internal::NumberRange;

class CaseReader : private internal::TomlReader {
 public:
  CaseReader(const std::string& text, const std::string& source, const std::string& base)
      : TomlReader(text, source, base) {}

  CaseDefinition Read() { return Read(root()); }

  // The resolved path of `[case] derivative_set`, or "" when the case has none.
  std::string DerivativeSetPath() const {
    const toml::value* c = Find(root(), "case");
    if (c == nullptr || !c->is_table()) return "";
    const toml::value* v = Find(*c, "derivative_set");
    return v == nullptr ? std::string() : ResolvePath(*v, "case.derivative_set");
  }

 private:
  CaseDefinition Read(const toml::value& root);

  // `[case] derivative_set`: the mapping file, loaded, with conventions, naming only
  // parameters of the model.
  void ReadDerivativeSet(const toml::value& v, const ModelSignature& sig,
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
                    "'), which the model " + def->model_path +
                    " does not have (parameters: " + list + ")");
      }
    }
  }

  // Runs `read`, which reads or uses a record; its InputError (naming the record
  // file) is rethrown at the [[records]] entry's `file`, so that the message names
  // the case file and line too.
  template <typename F>
  void InRecord(const toml::value& entry, const std::string& where, F&& read) const {
    try {
      read();
    } catch (const InputError& e) {
      FailAt(entry, "file", where + ": " + e.what());
    }
  }

  void ReadFilterErrorOptions(const toml::value& options, const ModelSignature& sig,
                              FilterErrorOptions* fe) const;
  void ReadExtendedOptions(const toml::value& options, const ModelSignature& sig,
                           FilterErrorOptions* fe) const;
  void ReadSteadyStateOptions(const toml::value& options, FilterErrorOptions* fe) const;
  void ReadProcessNoise(const toml::value* section, CaseDefinition* def) const;
  void ReadGusts(const toml::value& gusts, CaseDefinition* def);
  Parameter ReadGustValue(const toml::value& v, const std::string& what, const std::string& name,
                          double default_lower, bool positive) const;
  void ReadEquationErrorOptions(const toml::value& options, CaseDefinition* def) const;
  void ReadOptions(const toml::value& options, int num_outputs,
                   const std::vector<std::string>& output_names, CaseDefinition* def);
  void ReadParameters(const toml::value& section, const toml::value* priors, CaseDefinition* def);
  void ReadRecord(const toml::value& entry, int index, CaseDefinition* def);

  bool central_differences_ = false;
  double central_difference_step_ = 1e-6;
  // The gusts' intensities f_g (their process-noise elements, named when F is built)
  // and the `[process_noise.gusts]` table they came from.
  std::vector<Parameter> gust_intensities_;
  const toml::value* gusts_table_ = nullptr;
};

// A key's part without surrounding blanks ("q, alpha" names q and alpha).
std::string TrimKey(const std::string& text) {
  const size_t first = text.find_first_not_of(" \t");
  if (first == std::string::npos) return "";
  return text.substr(first, text.find_last_not_of(" \t") - first + 1);
}

// The lower bound of a break frequency not given one [rad/s]: a correlation time of
// 1000 s, longer than any manoeuvre.
constexpr double kDefaultBreakFrequencyLower = 1e-3;

// The keys of the time-varying filter (filter = "extended"): its optimiser, R, P_0,
// sensitivities and divergence test (ExtendedFilterErrorOptions).
void CaseReader::ReadExtendedOptions(const toml::value& o, const ModelSignature& sig,
                                     FilterErrorOptions* fe) const {
  ExtendedFilterErrorOptions& x = fe->extended;
  GaussNewtonOptions& gn = x.optimizer;
  if (auto* v = Find(o, "optimizer")) {
    gn.method = Choice<GaussNewtonOptions::Method>(
        *v, "options.optimizer",
        {{"gauss-newton", GaussNewtonOptions::Method::kGaussNewton},
         {"levenberg-marquardt", GaussNewtonOptions::Method::kLevenbergMarquardt}});
  }
  if (auto* v = Find(o, "levenberg_marquardt_fallback"))
    gn.levenberg_marquardt_fallback = Bool(*v, "options.levenberg_marquardt_fallback");
  if (auto* v = Find(o, "max_iterations"))
    gn.max_iterations = Integer(*v, "options.max_iterations");
  if (auto* v = Find(o, "max_step_halvings"))
    gn.max_step_halvings = Integer(*v, "options.max_step_halvings");
  if (auto* v = Find(o, "relative_cost_tolerance"))
    gn.relative_cost_tolerance = Number(*v, "options.relative_cost_tolerance");
  if (auto* v = Find(o, "newton_decrement_tolerance"))
    gn.newton_decrement_tolerance = Number(*v, "options.newton_decrement_tolerance");
  if (auto* v = Find(o, "step_tolerance")) gn.step_tolerance = Number(*v, "options.step_tolerance");
  if (auto* v = Find(o, "rank_threshold")) gn.rank_threshold = Number(*v, "options.rank_threshold");
  if (auto* v = Find(o, "sensitivities")) {
    x.sensitivities = Choice<ExtendedFilterErrorOptions::Sensitivities>(
        *v, "options.sensitivities",
        {{"exact", ExtendedFilterErrorOptions::Sensitivities::kExact},
         {"central-difference", ExtendedFilterErrorOptions::Sensitivities::kCentralDifference}});
  }
  if (auto* v = Find(o, "sensitivity_step"))
    x.difference_step = Number(*v, "options.sensitivity_step");
  if (auto* v = Find(o, "curvature_step")) x.curvature_step = Number(*v, "options.curvature_step");
  if (auto* v = Find(o, "forward_curvature_step"))
    x.forward_curvature_step = Number(*v, "options.forward_curvature_step");
  if (auto* v = Find(o, "curvature_difference")) {
    x.curvature_difference = Choice<ExtendedFilterErrorOptions::CurvatureDifference>(
        *v, "options.curvature_difference",
        {{"forward", ExtendedFilterErrorOptions::CurvatureDifference::kForward},
         {"central", ExtendedFilterErrorOptions::CurvatureDifference::kCentral}});
  }
  if (auto* v = Find(o, "divergence_ratio"))
    x.divergence_ratio = Number(*v, "options.divergence_ratio", true);
  if (auto* v = Find(o, "divergence_samples"))
    x.divergence_samples = Integer(*v, "options.divergence_samples");
  if (auto* v = Find(o, "start_relaxation_passes"))
    x.start_relaxation_passes = Integer(*v, "options.start_relaxation_passes");
  const int ny = sig.num_outputs(), nx = sig.num_states();
  if (auto* v = Find(o, "measurement_noise_std")) {
    if (!v->is_table())
      Fail(*v, "options.measurement_noise_std must be a table output = standard deviation");
    x.measurement_noise_sigma.assign(ny, 0.0);
    std::vector<bool> seen(ny, false);
    for (const auto& kv : v->as_table()) {
      const int i = IndexOf(sig.outputs, kv.first);
      if (i < 0) {
        Fail(kv.second, "options.measurement_noise_std: '" + kv.first + "' is not a model output");
      }
      const double sd = Number(kv.second, "options.measurement_noise_std." + kv.first);
      if (!(sd > 0.0))
        Fail(kv.second, "options.measurement_noise_std." + kv.first + " must be > 0");
      x.measurement_noise_sigma[i] = sd;
      seen[i] = true;
    }
    for (int i = 0; i < ny; ++i) {
      if (!seen[i]) {
        Fail(*v, "options.measurement_noise_std has no entry for output '" + sig.outputs[i] +
                     "' (give every output, or none for the output-error start)");
      }
    }
  }
  if (auto* v = Find(o, "measurement_noise_free")) {
    if (v->is_boolean()) {
      x.measurement_noise_free.assign(ny, v->as_boolean());
    } else if (v->is_array()) {
      x.measurement_noise_free.assign(ny, false);
      for (const toml::value& n : v->as_array()) {
        const int i = IndexOf(sig.outputs, String(n, "options.measurement_noise_free"));
        if (i < 0) {
          Fail(n,
               "options.measurement_noise_free: '" + n.as_string().str + "' is not a model output");
        }
        x.measurement_noise_free[i] = true;
      }
    } else {
      Fail(*v, "options.measurement_noise_free must be true, false or a list of output names");
    }
  }
  if (auto* v = Find(o, "initial_state_std")) {
    if (!v->is_table()) Fail(*v, "options.initial_state_std must be a table state = sigma");
    x.initial_covariance = Eigen::MatrixXd::Zero(nx, nx);
    for (const auto& kv : v->as_table()) {
      const int i = IndexOf(sig.states, kv.first);
      if (i < 0) Fail(kv.second, "options.initial_state_std: '" + kv.first + "' is not a state");
      const double sd = Number(kv.second, "options.initial_state_std." + kv.first);
      if (sd < 0.0) Fail(kv.second, "options.initial_state_std." + kv.first + " must be >= 0");
      x.initial_covariance(i, i) = sd * sd;
    }
  }
}

// The keys [options] shares with output error go to both option sets; those of the
// filter alone only here. Ranges are checked by FilterErrorOptions::IsValid.
void CaseReader::ReadFilterErrorOptions(const toml::value& o, const ModelSignature& sig,
                                        FilterErrorOptions* fe) const {
  if (auto* v = Find(o, "filter")) {
    fe->filter = Choice<FilterErrorOptions::Filter>(
        *v, "options.filter",
        {{"steady-state", FilterErrorOptions::Filter::kSteadyState},
         {"extended", FilterErrorOptions::Filter::kExtended},
         {"discrete-steady-state", FilterErrorOptions::Filter::kDiscreteSteadyState}});
  }
  const bool extended = EstimatesMeasurementNoise(fe->filter);
  if (extended) ReadExtendedOptions(o, sig, fe);
  if (auto* v = Find(o, "integrator")) {
    fe->integrator.method =
        Choice<IntegratorOptions::Method>(*v, "options.integrator",
                                          {{"rk4", IntegratorOptions::Method::kRungeKutta4},
                                           {"heun", IntegratorOptions::Method::kHeun},
                                           {"euler", IntegratorOptions::Method::kEuler}});
  }
  if (auto* v = Find(o, "substeps")) fe->integrator.substeps = Integer(*v, "options.substeps");
  if (auto* v = Find(o, "input_interpolation")) {
    fe->integrator.input_interpolation = Choice<IntegratorOptions::InputInterpolation>(
        *v, "options.input_interpolation",
        {{"linear", IntegratorOptions::InputInterpolation::kLinear},
         {"zero-order-hold", IntegratorOptions::InputInterpolation::kZeroOrderHold}});
  }
  if (auto* v = Find(o, "correlation_warning"))
    fe->correlation_warning = Number(*v, "options.correlation_warning");
  if (auto* v = Find(o, "fit_max_lag")) fe->fit_max_lag = Integer(*v, "options.fit_max_lag");
  if (auto* v = Find(o, "linearization_point")) {
    // Every state and every input of the model, by name [SI units].
    if (!v->is_table()) {
      Fail(*v, "options.linearization_point must be a table state-or-input = value");
    }
    const int nx = sig.num_states(), nu = sig.num_inputs();
    fe->linearization_state = Eigen::VectorXd::Constant(nx, std::nan(""));
    fe->linearization_input = Eigen::VectorXd::Constant(nu, std::nan(""));
    for (const auto& kv : v->as_table()) {
      const std::string what = "options.linearization_point." + kv.first;
      const int i = IndexOf(sig.states, kv.first), j = IndexOf(sig.inputs, kv.first);
      if (i < 0 && j < 0) Fail(kv.second, what + ": not a state or input of the model");
      if (i >= 0 && j >= 0) {
        Fail(kv.second, what + ": the name is both a state and an input of the model");
      }
      (i >= 0 ? fe->linearization_state[i] : fe->linearization_input[j]) = Number(kv.second, what);
    }
    for (int i = 0; i < nx + nu; ++i) {
      const bool state = i < nx;
      const double value = state ? fe->linearization_state[i] : fe->linearization_input[i - nx];
      if (std::isnan(value)) {
        Fail(*v, "options.linearization_point has no value for " +
                     std::string(state ? "state '" : "input '") +
                     (state ? sig.states[i] : sig.inputs[i - nx]) +
                     "' (give every state and input of the model)");
      }
    }
  }
  if (!extended) ReadSteadyStateOptions(o, fe);
  std::string error;
  if (!fe->IsValid(&error)) {
    // Point at the key the message names (extended.difference_step is sensitivity_step).
    std::string key = error.find("difference_step") != std::string::npos ? "sensitivity_step" : "";
    for (const auto& kv : o.as_table()) {
      if (error.find(kv.first) != std::string::npos && kv.first.size() > key.size()) {
        key = kv.first;
      }
    }
    FailAt(o, key, "[options]: " + error);
  }
}

// The keys of the steady-state filter (FVSysID's ml_fem2).
void CaseReader::ReadSteadyStateOptions(const toml::value& o, FilterErrorOptions* fe) const {
  if (auto* v = Find(o, "max_iterations"))
    fe->max_iterations = Integer(*v, "options.max_iterations");
  if (auto* v = Find(o, "max_step_halvings"))
    fe->max_step_halvings = Integer(*v, "options.max_step_halvings");
  if (auto* v = Find(o, "noise_determinant_tolerance"))
    fe->noise_determinant_tolerance = Number(*v, "options.noise_determinant_tolerance");
  if (auto* v = Find(o, "rank_threshold"))
    fe->rank_threshold = Number(*v, "options.rank_threshold");
  if (auto* v = Find(o, "sensitivities")) {
    fe->sensitivities = Choice<FilterErrorOptions::Sensitivities>(
        *v, "options.sensitivities",
        {{"exact", FilterErrorOptions::Sensitivities::kExact},
         {"forward-difference", FilterErrorOptions::Sensitivities::kForwardDifference}});
  }
  if (auto* v = Find(o, "sensitivity_step"))
    fe->sensitivity_step = Number(*v, "options.sensitivity_step");
  if (auto* v = Find(o, "linearization")) {
    fe->linearization = Choice<FilterErrorOptions::Linearization>(
        *v, "options.linearization",
        {{"central-difference", FilterErrorOptions::Linearization::kCentralDifference},
         {"exact", FilterErrorOptions::Linearization::kExact}});
  }
  if (auto* v = Find(o, "linearization_step"))
    fe->linearization_step = Number(*v, "options.linearization_step");
  if (auto* v = Find(o, "gain_derivative")) {
    fe->gain_derivative = Choice<FilterErrorOptions::GainDerivative>(
        *v, "options.gain_derivative",
        {{"riccati", FilterErrorOptions::GainDerivative::kRiccati},
         {"central-difference", FilterErrorOptions::GainDerivative::kCentralDifference}});
  }
  if (auto* v = Find(o, "gain_derivative_step"))
    fe->gain_derivative_step = Number(*v, "options.gain_derivative_step");
  if (auto* v = Find(o, "compensation_start_iteration"))
    fe->compensation_start_iteration = Integer(*v, "options.compensation_start_iteration");
  if (auto* v = Find(o, "constrain_gain")) fe->constrain_gain = Bool(*v, "options.constrain_gain");
  if (auto* v = Find(o, "covariance_point")) {
    fe->covariance_point = Choice<FilterErrorOptions::CovariancePoint>(
        *v, "options.covariance_point",
        {{"solution", FilterErrorOptions::CovariancePoint::kSolution},
         {"last-step", FilterErrorOptions::CovariancePoint::kLastStep}});
  }
}

// One f_ii per state: a bare number is a free start value (SCIDNT option 5), a table
// may hold it (`free = false`, option 6: given, in the filter, not identified) and
// bound it. States not listed have f_ii = 0, fixed.
void CaseReader::ReadProcessNoise(const toml::value* section, CaseDefinition* def) const {
  const ModelSignature& sig = def->model.model->signature();
  // The model's states, then the gust states (their f_g come from the gust tables).
  const int nx = sig.num_states();
  const int n_total = nx + static_cast<int>(def->gusts.size());
  std::vector<Parameter> f(nx);
  for (const Parameter& g : gust_intensities_) f.push_back(g);
  for (int i = 0; i < n_total; ++i) {
    const std::string n = std::to_string(i + 1);
    f[i].name = n_total < 10 ? "f" + n + n : "f" + n + "_" + n;
    const std::string state = i < nx ? sig.states[i] : def->gusts[i - nx].name;
    if (def->parameters.Find(f[i].name) >= 0) {
      Fail(section != nullptr ? *section : toml::value(),
           "[process_noise]: the model has a parameter named '" + f[i].name +
               "', the name of the process-noise element of state '" + state +
               "'; rename the parameter");
    }
    if (i >= nx) continue;
    f[i].value = 0.0;
    f[i].free = false;
    f[i].lower = 0.0;
  }
  // Off-diagonal elements "row,column" of a full (lower-triangular) F, by state names.
  struct OffDiagonal {
    int row, col;
    Parameter p;
  };
  std::vector<OffDiagonal> off;
  std::vector<std::string> names = sig.states;
  for (const GustChannel& g : def->gusts) names.push_back(g.name);
  if (section != nullptr) {
    if (!section->is_table()) Fail(*section, "[process_noise] must be a table state = f_ii");
    for (const auto& kv : section->as_table()) {
      // `gusts` as a table is the gust section (ReadGusts); a state of that name takes
      // its f_ii as a bare number.
      if (kv.first == "gusts" && kv.second.is_table()) continue;
      const size_t comma = kv.first.find(',');
      if (comma != std::string::npos) {
        const std::string what = "process_noise.\"" + kv.first + "\"";
        const std::string row = TrimKey(kv.first.substr(0, comma));
        const std::string col = TrimKey(kv.first.substr(comma + 1));
        const int i = IndexOf(names, row), j = IndexOf(names, col);
        if (i < 0 || j < 0) {
          Fail(kv.second, what + ": '" + (i < 0 ? row : col) +
                              "' is not a state (an off-diagonal element of F is "
                              "\"row_state,column_state\")");
        }
        if (i == j) Fail(kv.second, what + ": a diagonal element is named by its state alone");
        if (i < j) {
          Fail(kv.second, what + ": F is lower triangular; write \"" + col + "," + row +
                              "\" (the row's state after the column's in the state order)");
        }
        if (def->filter_error_options.filter == FilterErrorOptions::Filter::kSteadyState) {
          Fail(kv.second, what +
                              ": an off-diagonal element of F needs filter = \"extended\" or "
                              "\"discrete-steady-state\" ([options]); the steady-state filter of "
                              "ml_fem2 compensates F element by element and takes a diagonal F");
        }
        OffDiagonal e{i, j, Parameter()};
        e.p.free = true;
        if (kv.second.is_table()) {
          AllowKeys(kv.second, {"value", "free", "lower", "upper"}, "[process_noise] " + kv.first);
          if (!Find(kv.second, "value")) Fail(kv.second, what + " needs value = f_ij");
          e.p.value = Number(kv.second.at("value"), what + ".value");
          if (auto* v = Find(kv.second, "free")) e.p.free = Bool(*v, what + ".free");
          if (auto* v = Find(kv.second, "lower")) e.p.lower = Number(*v, what + ".lower", true);
          if (auto* v = Find(kv.second, "upper")) e.p.upper = Number(*v, what + ".upper", true);
          if (!(e.p.lower <= e.p.value && e.p.value <= e.p.upper)) {
            Fail(kv.second.at("value"), what + ": value lies outside its bounds");
          }
        } else {
          e.p.value = Number(kv.second, what);
        }
        off.push_back(e);
        continue;
      }
      for (const GustChannel& g : def->gusts) {
        if (kv.first == g.name) {
          Fail(kv.second, "[process_noise]: '" + kv.first +
                              "' is a gust state; give its f_g as intensity in "
                              "[process_noise.gusts." +
                              kv.first + "]");
        }
      }
      const int i = IndexOf(sig.states, kv.first);
      if (i < 0) {
        std::string known;
        for (const std::string& s : sig.states) known += (known.empty() ? "" : ", ") + s;
        Fail(kv.second,
             "[process_noise]: '" + kv.first + "' is not a state of the model (" + known + ")");
      }
      const std::string what = "process_noise." + kv.first;
      Parameter& p = f[i];
      p.free = true;
      if (kv.second.is_table()) {
        AllowKeys(kv.second, {"value", "free", "lower", "upper"}, "[process_noise] " + kv.first);
        if (!Find(kv.second, "value")) Fail(kv.second, what + " needs value = f_ii");
        p.value = Number(kv.second.at("value"), what + ".value");
        if (auto* v = Find(kv.second, "free")) p.free = Bool(*v, what + ".free");
        if (auto* v = Find(kv.second, "lower")) {
          p.lower = Number(*v, what + ".lower");
          if (p.lower < 0.0) Fail(*v, what + ".lower must be >= 0 (F enters as F F^T)");
        }
        if (auto* v = Find(kv.second, "upper")) p.upper = Number(*v, what + ".upper", true);
      } else {
        p.value = Number(kv.second, what);
      }
      const toml::value& at = kv.second.is_table() ? kv.second.at("value") : kv.second;
      if (p.value < 0.0) {
        Fail(at, what + " = " + std::to_string(p.value) +
                     " is negative; f_ii is a standard deviation density [state unit/sqrt(s)], "
                     ">= 0");
      }
      if (!(p.lower <= p.value && p.value <= p.upper)) {
        Fail(at, what + ": value " + std::to_string(p.value) + " lies outside [" +
                     std::to_string(p.lower) + ", " + std::to_string(p.upper) + "]");
      }
    }
  }
  if (!off.empty()) {
    // The lower triangle row by row (filter_error.h, ProcessNoiseMatrix); elements not
    // given are 0, fixed.
    std::vector<Parameter> full;
    for (int i = 0; i < n_total; ++i) {
      for (int j = 0; j < i; ++j) {
        Parameter p;
        p.name = ProcessNoiseElementName(i, j, n_total);
        p.value = 0.0;
        p.free = false;
        for (const OffDiagonal& e : off) {
          if (e.row == i && e.col == j) {
            p = e.p;
            p.name = ProcessNoiseElementName(i, j, n_total);
          }
        }
        if (def->parameters.Find(p.name) >= 0) {
          Fail(*section, "[process_noise]: the model has a parameter named '" + p.name +
                             "', the name of the element (" + names[i] + ", " + names[j] +
                             ") of F; rename the parameter");
        }
        full.push_back(p);
      }
      full.push_back(f[i]);
    }
    f = full;
  }
  try {
    def->process_noise = ParameterSet(f);
  } catch (const InputError& e) {
    throw InputError(source() + ": " + e.what());
  }
}

// A break frequency or an intensity: a bare number is a free start value, a table
// {value, free, lower, upper} may hold or bound it. `positive`: the value and its lower
// bound must be > 0 (a break frequency), else >= 0 (an intensity).
Parameter CaseReader::ReadGustValue(const toml::value& v, const std::string& what,
                                    const std::string& name, double default_lower,
                                    bool positive) const {
  Parameter p;
  p.name = name;
  p.free = true;
  p.lower = default_lower;
  const toml::value* at = &v;
  if (v.is_table()) {
    AllowKeys(v, {"value", "free", "lower", "upper"}, what);
    if (!Find(v, "value")) Fail(v, what + " needs value = ...");
    at = &v.at("value");
    p.value = Number(*at, what + ".value");
    if (auto* b = Find(v, "free")) p.free = Bool(*b, what + ".free");
    if (auto* b = Find(v, "lower")) {
      p.lower = Number(*b, what + ".lower");
      if (positive && !(p.lower > 0.0))
        Fail(*b, what + ".lower must be > 0 (a break frequency is positive)");
      if (!positive && p.lower < 0.0) Fail(*b, what + ".lower must be >= 0 (F enters as F F^T)");
    }
    if (auto* b = Find(v, "upper")) p.upper = Number(*b, what + ".upper", true);
  } else {
    p.value = Number(v, what);
  }
  if (positive && !(p.value > 0.0)) {
    Fail(*at, what + " = " + std::to_string(p.value) +
                  " must be > 0: the break frequency omega [rad/s] of the shaping filter "
                  "x_g' = -omega x_g + f_g w");
  }
  if (!positive && p.value < 0.0) {
    Fail(*at, what + " = " + std::to_string(p.value) +
                  " is negative; the intensity f_g is a standard deviation density [target "
                  "unit/sqrt(s)], >= 0");
  }
  if (!(p.lower <= p.value && p.value <= p.upper)) {
    Fail(*at, what + ": value " + std::to_string(p.value) + " lies outside [" +
                  std::to_string(p.lower) + ", " + std::to_string(p.upper) + "]" +
                  (positive && !v.is_table() ? " (give a table with a smaller lower bound)" : ""));
  }
  return p;
}

// `[process_noise.gusts.<name>]`: one first-order shaping filter per table
// (process_noise_shaping.h). The names are checked here, with the table's line, before
// ShapedProcessNoiseModel checks them again.
void CaseReader::ReadGusts(const toml::value& gusts, CaseDefinition* def) {
  const ModelSignature& sig = def->model.model->signature();
  gusts_table_ = &gusts;
  // In the order of the file (a TOML table is not ordered).
  std::vector<std::pair<std::string, const toml::value*>> entries;
  for (const auto& kv : gusts.as_table()) entries.emplace_back(kv.first, &kv.second);
  std::stable_sort(entries.begin(), entries.end(), [](const auto& a, const auto& b) {
    const toml::source_location la = a.second->location(), lb = b.second->location();
    return la.line() != lb.line() ? la.line() < lb.line() : la.column() < lb.column();
  });
  for (const auto& entry : entries) {
    const std::pair<const std::string&, const toml::value&> kv(entry.first, *entry.second);
    const std::string where = "[process_noise.gusts." + kv.first + "]";
    const toml::value& g = kv.second;
    if (!g.is_table()) {
      Fail(g, "process_noise.gusts." + kv.first +
                  " must be a table {target, break_frequency, intensity, enters_outputs}");
    }
    AllowKeys(g, {"target", "enters_outputs", "break_frequency", "intensity"}, where);
    GustChannel channel;
    channel.name = kv.first;
    auto collides = [&](const std::vector<std::string>& names, const char* kind) {
      if (IndexOf(names, kv.first) >= 0) {
        Fail(g, where + ": the gust name '" + kv.first + "' is already " + kind +
                    " of the model; name the gust state differently (e.g. '" + kv.first +
                    "_gust')");
      }
    };
    collides(sig.states, "a state");
    collides(sig.inputs, "an input");
    collides(sig.parameters, "a parameter");
    const std::string omega = "omega_" + kv.first;
    if (IndexOf(sig.parameters, omega) >= 0) {
      Fail(g, where + ": the model has a parameter named '" + omega +
                  "', the name of this gust's break frequency; rename one of them");
    }
    if (!Find(g, "target")) Fail(g, where + " needs target = \"<state or input>\"");
    const toml::value& t = g.at("target");
    channel.target = String(t, "process_noise.gusts." + kv.first + ".target");
    const bool is_state = IndexOf(sig.states, channel.target) >= 0;
    const bool is_input = IndexOf(sig.inputs, channel.target) >= 0;
    if (!is_state && !is_input) {
      std::string known;
      for (const std::string& n : sig.states) known += (known.empty() ? "" : ", ") + n;
      for (const std::string& n : sig.inputs) known += (known.empty() ? "" : ", ") + n;
      Fail(t, "process_noise.gusts." + kv.first + ".target: '" + channel.target +
                  "' is neither a state nor an input of the model (" + known + ")");
    }
    if (is_state && is_input) {
      Fail(t, "process_noise.gusts." + kv.first + ".target: '" + channel.target +
                  "' is both a state and an input of the model; the gust's target is ambiguous");
    }
    if (auto* v = Find(g, "enters_outputs"))
      channel.enters_outputs = Bool(*v, "process_noise.gusts." + kv.first + ".enters_outputs");
    if (!Find(g, "break_frequency"))
      Fail(g, where + " needs break_frequency = omega [rad/s] (its start value)");
    if (!Find(g, "intensity"))
      Fail(g, where + " needs intensity = f_g [target unit/sqrt(s)] (its start value)");
    def->parameters.Add(ReadGustValue(g.at("break_frequency"),
                                      "process_noise.gusts." + kv.first + ".break_frequency", omega,
                                      kDefaultBreakFrequencyLower, true));
    gust_intensities_.push_back(ReadGustValue(
        g.at("intensity"), "process_noise.gusts." + kv.first + ".intensity", "", 0.0, false));
    def->gusts.push_back(channel);
  }
  if (def->gusts.empty()) Fail(gusts, "[process_noise.gusts] names no gust");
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
  AllowKeys(*e,
            {"state_outputs", "smoothing_half_width", "max_iterations", "step_tolerance",
             "rank_threshold"},
            "[options.equation_error]");
  EquationErrorOptions& x = def->equation_error_options;
  const ModelSignature& sig = def->model.model->signature();
  if (auto* v = Find(*e, "state_outputs")) {
    if (!v->is_table())
      Fail(*v, "options.equation_error.state_outputs must be a table state = \"output\"");
    // Unlisted states: the output of the same name, as the library's default.
    x.state_outputs.assign(sig.num_states() + def->gusts.size(), "");
    for (int i = 0; i < sig.num_states(); ++i) {
      if (IndexOf(sig.outputs, sig.states[i]) >= 0) x.state_outputs[i] = sig.states[i];
    }
    for (const auto& kv : v->as_table()) {
      const std::string what = "options.equation_error.state_outputs." + kv.first;
      const int i = IndexOf(sig.states, kv.first);
      if (i < 0) {
        bool gust = false;
        for (const GustChannel& g : def->gusts) gust = gust || g.name == kv.first;
        Fail(kv.second,
             "options.equation_error.state_outputs: '" + kv.first + "' is " +
                 (gust ? "a gust state, which is not measured" : "not a state of the model"));
      }
      const std::string out = String(kv.second, what);
      if (!out.empty() && IndexOf(sig.outputs, out) < 0) {
        Fail(kv.second,
             what + " = \"" + out + "\" is not an output of the model (\"\": not measured)");
      }
      x.state_outputs[i] = out;
    }
  }
  if (auto* v = Find(*e, "smoothing_half_width"))
    x.smoothing_half_width = Integer(*v, "options.equation_error.smoothing_half_width");
  if (auto* v = Find(*e, "max_iterations"))
    x.max_iterations = Integer(*v, "options.equation_error.max_iterations");
  if (auto* v = Find(*e, "step_tolerance"))
    x.step_tolerance = Number(*v, "options.equation_error.step_tolerance");
  if (auto* v = Find(*e, "rank_threshold"))
    x.rank_threshold = Number(*v, "options.equation_error.rank_threshold");
  std::string error;
  if (!x.IsValid(&error)) {
    std::string key;
    for (const auto& kv : e->as_table()) {
      if (error.find(kv.first) != std::string::npos) key = kv.first;
    }
    FailAt(*e, key, "[options.equation_error]: " + error);
  }
}

void CaseReader::ReadOptions(const toml::value& o, int ny,
                             const std::vector<std::string>& output_names, CaseDefinition* def) {
  AllowKeys(o,
            {"noise",
             "noise_std",
             "noise_covariance",
             "integrator",
             "substeps",
             "input_interpolation",
             "optimizer",
             "levenberg_marquardt_fallback",
             "max_iterations",
             "max_step_halvings",
             "noise_determinant_tolerance",
             "relative_cost_tolerance",
             "newton_decrement_tolerance",
             "step_tolerance",
             "rank_threshold",
             "coloured_residual_correction",
             "correlation_warning",
             "fit_max_lag",
             "jacobians",
             "central_difference_step",
             "start_search",
             "start_search_evaluations",
             "start_search_box",
             "sensitivities",
             "sensitivity_step",
             "linearization",
             "linearization_step",
             "linearization_point",
             "gain_derivative",
             "gain_derivative_step",
             "compensation_start_iteration",
             "constrain_gain",
             "covariance_point",
             "filter",
             "curvature_step",
             "forward_curvature_step",
             "curvature_difference",
             "measurement_noise_std",
             "measurement_noise_free",
             "initial_state_std",
             "divergence_ratio",
             "divergence_samples",
             "start_relaxation_passes",
             "start",
             "equation_error"},
            "[options]");
  if (auto* v = Find(o, "start")) {
    def->start = Choice<StartMethod>(
        *v, "options.start",
        {{"given", StartMethod::kGiven}, {"equation-error", StartMethod::kEquationError}});
  }
  // Keys of another method (or filter) are refused, not ignored. Contexts: output
  // error, filter error with the steady-state filter, filter error with the EKF.
  const bool filter_error = def->method == EstimationMethod::kFilterError;
  enum { kOe = 1, kSteady = 2, kEkf = 4, kDiscrete = 8 };
  int context = filter_error ? kSteady : kOe;
  if (filter_error && Find(o, "filter")) {
    context = Choice<int>(
        o.at("filter"), "options.filter",
        {{"steady-state", kSteady}, {"extended", kEkf}, {"discrete-steady-state", kDiscrete}});
  }
  constexpr int kEstimatedR = kEkf | kDiscrete;
  const std::vector<std::pair<const char*, int>> restricted = {
      {"noise", kOe},
      {"noise_std", kOe},
      {"noise_covariance", kOe},
      {"coloured_residual_correction", kOe},
      {"start_search", kOe},
      {"start_search_evaluations", kOe},
      {"start_search_box", kOe},
      {"optimizer", kOe | kEstimatedR},
      {"levenberg_marquardt_fallback", kOe | kEstimatedR},
      {"relative_cost_tolerance", kOe | kEstimatedR},
      {"newton_decrement_tolerance", kOe | kEstimatedR},
      {"step_tolerance", kOe | kEstimatedR},
      {"noise_determinant_tolerance", kOe | kSteady},
      {"linearization", kSteady},
      {"linearization_step", kSteady},
      {"linearization_point", kSteady | kDiscrete},
      {"gain_derivative", kSteady},
      {"gain_derivative_step", kSteady},
      {"compensation_start_iteration", kSteady},
      {"constrain_gain", kSteady},
      {"covariance_point", kSteady},
      {"filter", kSteady | kEstimatedR},
      {"curvature_step", kEstimatedR},
      {"forward_curvature_step", kEkf},
      {"curvature_difference", kEkf},
      {"measurement_noise_std", kEstimatedR},
      {"measurement_noise_free", kEstimatedR},
      {"initial_state_std", kEkf},
      {"divergence_ratio", kEstimatedR},
      {"divergence_samples", kEstimatedR},
      {"start_relaxation_passes", kEstimatedR},
  };
  auto describe = [](int c) {
    std::string out;
    const std::pair<int, const char*> names[] = {
        {kOe, "method = \"output-error\""},
        {kSteady, "method = \"filter-error\" with filter = \"steady-state\""},
        {kEkf, "method = \"filter-error\" with filter = \"extended\""},
        {kDiscrete, "method = \"filter-error\" with filter = \"discrete-steady-state\""}};
    for (const auto& n : names) {
      if (c & n.first) out += (out.empty() ? "" : " or ") + std::string(n.second);
    }
    return out;
  };
  for (const auto& [key, where] : restricted) {
    if ((where & context) == 0 && Find(o, key)) {
      FailAt(o, key,
             std::string("options.") + key + " applies to " + describe(where) +
                 ", not to this case (" + describe(context) + ")");
    }
  }
  if (filter_error)
    ReadFilterErrorOptions(o, def->model.model->signature(), &def->filter_error_options);
  OutputErrorOptions& opt = def->options;
  if (auto* v = Find(o, "noise")) {
    opt.noise =
        Choice<NoiseCovariance>(*v, "options.noise",
                                {{"estimated-diagonal", NoiseCovariance::kEstimatedDiagonal},
                                 {"estimated-full", NoiseCovariance::kEstimatedFull},
                                 {"given", NoiseCovariance::kGiven}});
  }
  if (auto* v = Find(o, "noise_std")) {
    if (!v->is_table()) Fail(*v, "options.noise_std must be a table output = standard deviation");
    opt.noise_covariance = Eigen::MatrixXd::Zero(ny, ny);
    std::set<int> seen;
    for (const auto& kv : v->as_table()) {
      const int i = IndexOf(output_names, kv.first);
      if (i < 0) Fail(kv.second, "options.noise_std: '" + kv.first + "' is not a model output");
      const double s = Number(kv.second, "options.noise_std." + kv.first);
      if (!(s > 0.0)) Fail(kv.second, "options.noise_std." + kv.first + " must be > 0");
      opt.noise_covariance(i, i) = s * s;
      seen.insert(i);
    }
    for (int i = 0; i < ny; ++i) {
      if (!seen.count(i))
        Fail(*v, "options.noise_std has no entry for output '" + output_names[i] + "'");
    }
  }
  if (auto* v = Find(o, "noise_covariance")) {
    if (!v->is_array() || static_cast<int>(v->as_array().size()) != ny) {
      Fail(*v, "options.noise_covariance must be an array of " + std::to_string(ny) + " rows");
    }
    opt.noise_covariance.resize(ny, ny);
    for (int i = 0; i < ny; ++i) {
      const toml::value& row = v->as_array()[i];
      if (!row.is_array() || static_cast<int>(row.as_array().size()) != ny) {
        Fail(row, "options.noise_covariance row " + std::to_string(i + 1) + " must have " +
                      std::to_string(ny) + " numbers");
      }
      for (int j = 0; j < ny; ++j)
        opt.noise_covariance(i, j) = Number(row.as_array()[j], "options.noise_covariance");
    }
  }
  if (opt.noise == NoiseCovariance::kGiven && opt.noise_covariance.size() == 0) {
    FailAt(o, "noise",
           "options.noise = \"given\" needs options.noise_std or options.noise_covariance");
  }
  if (auto* v = Find(o, "integrator")) {
    opt.integrator.method =
        Choice<IntegratorOptions::Method>(*v, "options.integrator",
                                          {{"rk4", IntegratorOptions::Method::kRungeKutta4},
                                           {"heun", IntegratorOptions::Method::kHeun},
                                           {"euler", IntegratorOptions::Method::kEuler}});
  }
  if (auto* v = Find(o, "substeps")) opt.integrator.substeps = Integer(*v, "options.substeps");
  if (auto* v = Find(o, "input_interpolation")) {
    opt.integrator.input_interpolation = Choice<IntegratorOptions::InputInterpolation>(
        *v, "options.input_interpolation",
        {{"linear", IntegratorOptions::InputInterpolation::kLinear},
         {"zero-order-hold", IntegratorOptions::InputInterpolation::kZeroOrderHold}});
  }
  GaussNewtonOptions& gn = opt.optimizer;
  if (auto* v = Find(o, "optimizer")) {
    gn.method = Choice<GaussNewtonOptions::Method>(
        *v, "options.optimizer",
        {{"gauss-newton", GaussNewtonOptions::Method::kGaussNewton},
         {"levenberg-marquardt", GaussNewtonOptions::Method::kLevenbergMarquardt}});
  }
  if (auto* v = Find(o, "levenberg_marquardt_fallback"))
    gn.levenberg_marquardt_fallback = Bool(*v, "options.levenberg_marquardt_fallback");
  if (auto* v = Find(o, "max_iterations"))
    gn.max_iterations = Integer(*v, "options.max_iterations");
  if (auto* v = Find(o, "max_step_halvings"))
    gn.max_step_halvings = Integer(*v, "options.max_step_halvings");
  if (auto* v = Find(o, "noise_determinant_tolerance"))
    gn.noise_determinant_tolerance = Number(*v, "options.noise_determinant_tolerance");
  if (auto* v = Find(o, "relative_cost_tolerance"))
    gn.relative_cost_tolerance = Number(*v, "options.relative_cost_tolerance");
  if (auto* v = Find(o, "newton_decrement_tolerance"))
    gn.newton_decrement_tolerance = Number(*v, "options.newton_decrement_tolerance");
  if (auto* v = Find(o, "step_tolerance")) gn.step_tolerance = Number(*v, "options.step_tolerance");
  if (auto* v = Find(o, "rank_threshold")) gn.rank_threshold = Number(*v, "options.rank_threshold");
  if (auto* v = Find(o, "coloured_residual_correction"))
    opt.coloured_residual_correction = Bool(*v, "options.coloured_residual_correction");
  if (auto* v = Find(o, "correlation_warning"))
    opt.correlation_warning = Number(*v, "options.correlation_warning");
  if (auto* v = Find(o, "fit_max_lag")) opt.fit_max_lag = Integer(*v, "options.fit_max_lag");
  if (auto* v = Find(o, "jacobians")) {
    central_differences_ =
        Choice<bool>(*v, "options.jacobians", {{"exact", false}, {"central-difference", true}});
  }
  if (auto* v = Find(o, "central_difference_step")) {
    central_difference_step_ = Number(*v, "options.central_difference_step");
    if (!(central_difference_step_ > 0.0 && central_difference_step_ < 0.1)) {
      Fail(*v, "options.central_difference_step must lie in (0, 0.1)");
    }
  }
  if (auto* v = Find(o, "start_search")) {
    opt.start_search.mode =
        Choice<StartSearchOptions::Mode>(*v, "options.start_search",
                                         {{"off", StartSearchOptions::Mode::kOff},
                                          {"on-failure", StartSearchOptions::Mode::kOnFailure},
                                          {"always", StartSearchOptions::Mode::kAlways}});
  }
  // With filter error the sensitivity keys mean the filter's (ReadFilterErrorOptions).
  if (auto* v = filter_error ? nullptr : Find(o, "sensitivities")) {
    opt.sensitivities = Choice<OutputErrorOptions::Sensitivities>(
        *v, "options.sensitivities",
        {{"exact", OutputErrorOptions::Sensitivities::kExact},
         {"forward-difference", OutputErrorOptions::Sensitivities::kForwardDifference}});
  }
  if (auto* v = filter_error ? nullptr : Find(o, "sensitivity_step"))
    opt.sensitivity_step = Number(*v, "options.sensitivity_step");
  if (auto* v = Find(o, "start_search_evaluations"))
    opt.start_search.max_evaluations = Integer(*v, "options.start_search_evaluations");
  if (auto* v = Find(o, "start_search_box"))
    opt.start_search.box_half_width = Number(*v, "options.start_search_box");
  std::string error;
  if (!opt.IsValid(&error)) {
    // Point at the key the message names (the longest match: "noise" is in
    // "noise_determinant_tolerance"), else at [options].
    std::string key;
    for (const auto& kv : o.as_table()) {
      if (error.find(kv.first) != std::string::npos && kv.first.size() > key.size()) {
        key = kv.first;
      }
    }
    FailAt(o, key, "[options]: " + error);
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
          Fail(kv.second, what + " = " + std::to_string(p.value) +
                              " lies outside the model's bounds [" + std::to_string(p.lower) +
                              ", " + std::to_string(p.upper) + "]");
        }
        continue;
      }
      AllowKeys(kv.second, {"value", "free", "lower", "upper", "prior"},
                "[parameters] " + kv.first);
      if (auto* v = Find(kv.second, "value")) p.value = Number(*v, what + ".value");
      if (auto* v = Find(kv.second, "free")) p.free = Bool(*v, what + ".free");
      if (auto* v = Find(kv.second, "lower")) p.lower = Number(*v, what + ".lower", true);
      if (auto* v = Find(kv.second, "upper")) p.upper = Number(*v, what + ".upper", true);
      if (!(p.lower <= p.value && p.value <= p.upper)) {
        Fail(kv.second, what + ": value " + std::to_string(p.value) + " lies outside [" +
                            std::to_string(p.lower) + ", " + std::to_string(p.upper) + "]");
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
    if (!priors->is_array()) Fail(*priors, "priors must be an array of tables [[priors]]");
    for (const toml::value& entry : priors->as_array()) {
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
      for (const std::string& n : g.names) overridden_prior.insert(n);
      all.push_back(g);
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

void CaseReader::ReadRecord(const toml::value& entry, int index, CaseDefinition* def) {
  const std::string where = "[[records]] #" + std::to_string(index + 1);
  AllowKeys(entry,
            {"file",
             "format",
             "name",
             "time_channel",
             "separator",
             "time_column",
             "time_unit",
             "columns",
             "skip_lines",
             "variable",
             "split_at_time_jumps",
             "time_step_tolerance",
             "jump_factor",
             "channels",
             "initial_state",
             "initial_state_from",
             "estimate_initial_state",
             "constants",
             "first_sample",
             "num_samples"},
            where);
  if (!Find(entry, "file")) Fail(entry, where + " needs file = \"...\"");
  CaseRecord cr;
  cr.file = String(entry.at("file"), where + ".file");
  cr.path = ResolvePath(entry.at("file"), where + ".file");
  std::string format;
  if (auto* v = Find(entry, "format")) {
    format = Choice<std::string>(*v, where + ".format",
                                 {{"csv", "csv"}, {"ascii", "ascii"}, {"mat", "mat"}});
  } else {
    const size_t dot = cr.path.find_last_of('.');
    const std::string ext = dot == std::string::npos ? "" : cr.path.substr(dot + 1);
    format = ext == "csv" ? "csv" : ext == "mat" ? "mat" : "ascii";
  }
  // Keys of another record format are refused, not ignored.
  const std::vector<std::pair<const char*, const char*>> format_keys = {
      {"time_channel", "csv"},    {"separator", "csv"},    {"time_column", "ascii mat"},
      {"time_unit", "ascii mat"}, {"skip_lines", "ascii"}, {"variable", "mat"}};
  for (const auto& fk : format_keys) {
    if (Find(entry, fk.first) && std::string(fk.second).find(format) == std::string::npos) {
      FailAt(entry, fk.first,
             where + "." + fk.first + " applies to " + fk.second + " records, not to this " +
                 format + " record");
    }
  }
  TimeAxisOptions axis;
  if (auto* v = Find(entry, "time_step_tolerance"))
    axis.relative_step_tolerance = Number(*v, where + ".time_step_tolerance");
  if (auto* v = Find(entry, "jump_factor")) axis.jump_factor = Number(*v, where + ".jump_factor");
  if (!(axis.relative_step_tolerance > 0.0 && axis.relative_step_tolerance < 0.5)) {
    FailAt(entry, "time_step_tolerance", where + ".time_step_tolerance must lie in (0, 0.5)");
  }
  if (!(axis.jump_factor > 1.0)) FailAt(entry, "jump_factor", where + ".jump_factor must be > 1");
  const bool split = Find(entry, "split_at_time_jumps")
                         ? Bool(entry.at("split_at_time_jumps"), where + ".split_at_time_jumps")
                         : false;

  std::vector<ColumnSpec> columns;
  if (auto* v = Find(entry, "columns")) {
    if (!v->is_table()) Fail(*v, where + ".columns must be a table channel = column");
    for (const auto& kv : v->as_table()) {
      ColumnSpec c;
      c.name = kv.first;
      if (kv.second.is_table()) {
        AllowKeys(kv.second, {"column", "unit"}, where + ".columns." + kv.first);
        if (!Find(kv.second, "column"))
          Fail(kv.second, where + ".columns." + kv.first + " needs column = N");
        c.column = Integer(kv.second.at("column"), where + ".columns." + kv.first + ".column");
        if (auto* u = Find(kv.second, "unit"))
          c.unit = String(*u, where + ".columns." + kv.first + ".unit");
      } else {
        c.column = Integer(kv.second, where + ".columns." + kv.first);
      }
      if (c.column < 1)
        Fail(kv.second, where + ".columns." + kv.first + ": column numbers start at 1");
      columns.push_back(c);
    }
  }
  if (format != "csv" && columns.empty())
    Fail(entry,
         where + ": a " + format + " record needs a columns table (channel = column number)");
  if (format == "csv" && Find(entry, "columns"))
    FailAt(entry, "columns",
           where +
               ": a CSV record names its channels in its header; columns is for ascii and mat "
               "records");

  if (format == "csv") {
    CsvReadOptions o;
    o.time_axis = axis;
    if (auto* v = Find(entry, "time_channel")) o.time_channel = String(*v, where + ".time_channel");
    if (auto* v = Find(entry, "separator")) {
      const std::string s = String(*v, where + ".separator");
      if (s.size() != 1) Fail(*v, where + ".separator must be one character");
      o.separator = s[0];
    }
    // Split while reading, so that the tolerance applies to each piece.
    InRecord(entry, where, [&] {
      if (split) {
        cr.records = ReadCsvSegments(cr.path, o);
      } else {
        cr.records.push_back(ReadCsvRecord(cr.path, o));
      }
    });
  } else if (format == "ascii") {
    AsciiReadOptions o;
    o.time_axis = axis;
    o.columns = columns;
    o.split_at_time_jumps = split;
    if (auto* v = Find(entry, "time_column")) o.time_column = Integer(*v, where + ".time_column");
    if (auto* v = Find(entry, "time_unit")) o.time_unit = String(*v, where + ".time_unit");
    if (auto* v = Find(entry, "skip_lines")) o.skip_lines = Integer(*v, where + ".skip_lines");
    InRecord(entry, where, [&] { cr.records = ReadAsciiSegments(cr.path, o); });
  } else {
    MatReadOptions o;
    o.time_axis = axis;
    o.columns = columns;
    o.split_at_time_jumps = split;
    if (auto* v = Find(entry, "variable")) o.variable = String(*v, where + ".variable");
    if (auto* v = Find(entry, "time_column")) o.time_column = Integer(*v, where + ".time_column");
    if (auto* v = Find(entry, "time_unit")) o.time_unit = String(*v, where + ".time_unit");
    InRecord(entry, where, [&] { cr.records = ReadMatSegments(cr.path, o); });
  }
  // Optional window of samples.
  if (Find(entry, "first_sample") || Find(entry, "num_samples")) {
    if (cr.records.size() != 1)
      FailAt(entry, "first_sample", where + ": first_sample/num_samples need an unsplit record");
    const int first = Find(entry, "first_sample")
                          ? Integer(entry.at("first_sample"), where + ".first_sample")
                          : 1;
    const int total = cr.records[0].num_samples();
    const int count = Find(entry, "num_samples")
                          ? Integer(entry.at("num_samples"), where + ".num_samples")
                          : total - first + 1;
    if (first < 1 || count < 2 || first - 1 + count > total) {
      FailAt(entry, Find(entry, "first_sample") ? "first_sample" : "num_samples",
             where + ": samples " + std::to_string(first) + ".." +
                 std::to_string(first + count - 1) + " are not within the record's 1.." +
                 std::to_string(total));
    }
    cr.records[0] = cr.records[0].Slice(first - 1, count);
  }

  const ModelSignature& sig = def->model.model->signature();
  std::vector<std::string> in_channels = def->model.input_channels;
  std::vector<std::string> out_channels = def->model.output_channels;
  if (auto* v = Find(entry, "channels")) {
    if (!v->is_table()) Fail(*v, where + ".channels must be a table model_name = \"channel\"");
    for (const auto& kv : v->as_table()) {
      const std::string ch = String(kv.second, where + ".channels." + kv.first);
      const int i = IndexOf(sig.inputs, kv.first);
      const int o = IndexOf(sig.outputs, kv.first);
      if (i < 0 && o < 0)
        Fail(kv.second, where + ".channels: '" + kv.first +
                            "' is neither an input nor an output of the model");
      if (i >= 0) in_channels[i] = ch;
      if (o >= 0) out_channels[o] = ch;
    }
  }
  Eigen::VectorXd constants = def->model.constants;
  if (auto* v = Find(entry, "constants")) {
    if (!v->is_table()) Fail(*v, where + ".constants must be a table");
    for (const auto& kv : v->as_table()) {
      const int c = IndexOf(sig.constants, kv.first);
      if (c < 0)
        Fail(kv.second, where + ".constants: '" + kv.first + "' is not a constant of the model");
      constants[c] = Number(kv.second, where + ".constants." + kv.first);
    }
  }
  std::vector<bool> free = def->model.initial_state_free;
  if (free.empty()) free.assign(sig.num_states(), false);
  if (auto* v = Find(entry, "estimate_initial_state")) {
    if (v->is_boolean()) {
      free.assign(sig.num_states(), v->as_boolean());
    } else if (v->is_array()) {
      free.assign(sig.num_states(), false);
      for (const toml::value& n : v->as_array()) {
        const int i = IndexOf(sig.states, String(n, where + ".estimate_initial_state"));
        if (i < 0)
          Fail(n, where + ".estimate_initial_state: '" + n.as_string().str + "' is not a state");
        free[i] = true;
      }
    } else {
      Fail(*v, where + ".estimate_initial_state must be true, false or a list of state names");
    }
  }

  for (size_t piece = 0; piece < cr.records.size(); ++piece) {
    Record& record = cr.records[piece];
    if (auto* v = Find(entry, "name")) {
      const std::string n = String(*v, where + ".name");
      record.set_source(cr.records.size() > 1 ? n + "#" + std::to_string(piece + 1) : n);
    }
    Eigen::VectorXd x0 = def->model.initial_state;
    auto measured = [&](const Record& from, int state, const toml::value& at) {
      const int o = IndexOf(sig.outputs, sig.states[state]);
      if (o < 0) {
        Fail(at, where + ": initial state '" + sig.states[state] +
                     "' = \"measured\" needs a model output of the same name");
      }
      double x = 0.0;
      InRecord(entry, where, [&] { x = from.values(out_channels[o])[0]; });
      return x;
    };
    if (auto* v = Find(entry, "initial_state")) {
      if (v->is_string()) {
        if (v->as_string().str != "measured")
          Fail(*v, where + ".initial_state must be \"measured\" or a table");
        // Every state measured by an output of the same name; the others keep the
        // model's initial value.
        int found = 0;
        for (int i = 0; i < sig.num_states(); ++i) {
          if (IndexOf(sig.outputs, sig.states[i]) >= 0) {
            x0[i] = measured(record, i, *v);
            ++found;
          }
        }
        if (found == 0)
          Fail(
              *v,
              where + ": initial_state = \"measured\" but no state has an output of the same name");
      } else if (v->is_table()) {
        for (const auto& kv : v->as_table()) {
          const int i = IndexOf(sig.states, kv.first);
          if (i < 0) Fail(kv.second, where + ".initial_state: '" + kv.first + "' is not a state");
          if (kv.second.is_string()) {
            if (kv.second.as_string().str != "measured")
              Fail(kv.second,
                   where + ".initial_state." + kv.first + " must be a number or \"measured\"");
            x0[i] = measured(record, i, kv.second);
          } else {
            x0[i] = Number(kv.second, where + ".initial_state." + kv.first);
          }
        }
      } else {
        Fail(*v, where + ".initial_state must be \"measured\" or a table");
      }
    }
    if (auto* v = Find(entry, "initial_state_from")) {
      const int from = Integer(*v, where + ".initial_state_from");
      if (from < 1 || from > static_cast<int>(def->segments.size())) {
        Fail(*v, where + ".initial_state_from = " + std::to_string(from) +
                     " must name an earlier segment (1.." + std::to_string(def->segments.size()) +
                     ")");
      }
      const Segment& earlier = def->segments[from - 1];
      for (int i = 0; i < sig.num_states(); ++i) {
        const int o = IndexOf(sig.outputs, sig.states[i]);
        if (o < 0)
          Fail(*v, where + ".initial_state_from: state '" + sig.states[i] +
                       "' has no output of the same name");
        x0[i] = earlier.measurements(o, 0);
      }
    }
    InRecord(entry, where, [&] {
      def->segments.push_back(
          MakeSegment(record, sig, in_channels, out_channels, constants, x0, free));
    });
  }
  def->records.push_back(std::move(cr));
}

CaseDefinition CaseReader::Read(const toml::value& root) {
  AllowKeys(root, {"case", "options", "parameters", "priors", "process_noise", "records"},
            "the case file");
  CaseDefinition def;
  def.path = source();
  if (!Find(root, "case")) Fail(root, "the case file needs a [case] table with model = \"...\"");
  const toml::value& c = root.at("case");
  AllowKeys(c, {"name", "model", "method", "derivative_set"}, "[case]");
  if (auto* v = Find(c, "name")) def.name = String(*v, "case.name");
  if (auto* v = Find(c, "method")) {
    def.method = Choice<EstimationMethod>(*v, "case.method",
                                          {{"output-error", EstimationMethod::kOutputError},
                                           {"filter-error", EstimationMethod::kFilterError},
                                           {"output_error", EstimationMethod::kOutputError},
                                           {"filter_error", EstimationMethod::kFilterError}});
  }
  if (!Find(c, "model")) Fail(c, "[case] needs model = \"model.toml\"");
  def.model_path = ResolvePath(c.at("model"), "case.model");
  def.model = LoadModelFile(def.model_path);
  const ModelSignature& sig = def.model.model->signature();
  if (auto* v = Find(c, "derivative_set")) ReadDerivativeSet(*v, sig, &def);

  if (auto* v = Find(root, "options")) ReadOptions(*v, sig.num_outputs(), sig.outputs, &def);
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
  if (steady_state) {
    if (auto* v = Find(root, "priors")) {
      Fail(*v,
           "[[priors]] apply to method = \"output-error\" and to filter = \"extended\" or "
           "\"discrete-steady-state\"; the "
           "steady-state filter-error estimator takes no priors");
    }
    if (!def.parameters.priors().empty()) {
      const std::string name = def.parameters.priors().front().names.front();
      const toml::value* p = Find(root, "parameters");
      const toml::value* entry = p != nullptr ? Find(*p, name) : nullptr;
      if (entry != nullptr && Find(*entry, "prior")) {
        Fail(entry->at("prior"),
             "parameters." + name + ".prior: the filter-error estimator takes no priors");
      }
      FailAt(c, "model",
             "the model file " + def.model_path + " puts a prior on '" + name +
                 "': the filter-error estimator takes no priors");
    }
  }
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
  for (size_t i = 0; i < records.size(); ++i) {
    const size_t first = def.segments.size();
    ReadRecord(records[i], static_cast<int>(i), &def);
    if (!steady_state) continue;
    // The filter-error estimator holds initial states fixed.
    for (size_t s = first; s < def.segments.size(); ++s) {
      for (size_t k = 0; k < def.segments[s].initial_state_free.size(); ++k) {
        if (def.segments[s].initial_state_free[k]) {
          FailAt(records[i], "estimate_initial_state",
                 "[[records]] #" + std::to_string(i + 1) + ": initial state '" + sig.states[k] +
                     "' is free (estimate_initial_state here or free = true in the model "
                     "file); the steady-state filter-error estimator holds initial states "
                     "fixed (filter = \"extended\" or \"discrete-steady-state\" estimates them)");
        }
      }
    }
  }
  def.estimation_model = central_differences_
                             ? WithCentralDifferences(def.model.model, central_difference_step_)
                             : def.model.model;
  if (!def.gusts.empty()) {
    try {
      def.estimation_model =
          std::make_shared<ShapedProcessNoiseModel>(def.estimation_model, def.gusts);
    } catch (const InputError& e) {
      Fail(*gusts_table_, std::string("[process_noise.gusts]: ") + e.what());
    }
    // The gust states start at 0, held; the EKF's P_0 (initial_state_std) is 0 on them.
    const int nx = sig.num_states(), ng = static_cast<int>(def.gusts.size());
    for (Segment& s : def.segments) {
      s.initial_state.conservativeResize(nx + ng);
      s.initial_state.tail(ng).setZero();
      s.initial_state_free.resize(nx + ng, false);
    }
    Eigen::VectorXd& point = def.filter_error_options.linearization_state;
    if (point.size() == nx) {
      point.conservativeResize(nx + ng);
      point.tail(ng).setZero();
    }
    Eigen::MatrixXd& p0 = def.filter_error_options.extended.initial_covariance;
    if (p0.rows() == nx) {
      Eigen::MatrixXd padded = Eigen::MatrixXd::Zero(nx + ng, nx + ng);
      padded.topLeftCorner(nx, nx) = p0;
      p0 = padded;
    }
  }
  if (auto* v = Find(root, "options")) ReadEquationErrorOptions(*v, &def);
  if (def.options.noise == NoiseCovariance::kGiven &&
      def.options.noise_covariance.rows() != sig.num_outputs()) {
    Fail(root, "options.noise_covariance must be " + std::to_string(sig.num_outputs()) + "x" +
                   std::to_string(sig.num_outputs()));
  }
  return def;
}

}  // namespace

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
  return CaseReader(text, source_name, base_directory).Read();
}

std::string CaseDerivativeSetPath(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot open case file '" + path + "'");
  std::ostringstream text;
  text << in.rdbuf();
  return CaseReader(text.str(), path, internal::DirectoryOf(path)).DerivativeSetPath();
}

CaseDefinition LoadCaseFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot open case file '" + path + "'");
  std::ostringstream text;
  text << in.rdbuf();
  return ParseCaseText(text.str(), path, internal::DirectoryOf(path));
}

}  // namespace mlid
