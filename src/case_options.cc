// SPDX-License-Identifier: Apache-2.0
// [options] of a case file: one table row per key (its contexts, meaning, type and
// range), which drives the allowed keys, the refusal of another method's keys and the
// reading; a key that makes an Options struct invalid is found by applying the keys
// one by one, not by searching the message for key names.
#include <cmath>
#include <set>
#include <string>
#include <vector>

#include "case_reader.h"
#include "mlid/error.h"

namespace mlid::internal {
namespace {

using Reader = TomlReader;

const std::vector<std::pair<const char*, IntegratorOptions::Method>> kIntegrators = {
    {"rk4", IntegratorOptions::Method::kRungeKutta4},
    {"heun", IntegratorOptions::Method::kHeun},
    {"euler", IntegratorOptions::Method::kEuler}};
const std::vector<std::pair<const char*, IntegratorOptions::InputInterpolation>> kInterpolations = {
    {"linear", IntegratorOptions::InputInterpolation::kLinear},
    {"zero-order-hold", IntegratorOptions::InputInterpolation::kZeroOrderHold}};
const std::vector<std::pair<const char*, GaussNewtonOptions::Method>> kOptimizers = {
    {"gauss-newton", GaussNewtonOptions::Method::kGaussNewton},
    {"levenberg-marquardt", GaussNewtonOptions::Method::kLevenbergMarquardt}};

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

// Rows in the order of application: the filter first, noise_covariance after noise_std (so
// that it wins).
// Ranges the Options structs check themselves (IsValid) are not repeated here.
const std::vector<CaseOptionRow> kOptionTable = {
    // The filter first: the other keys are read for the filter it names.
    {"filter", kFe, "the filter: steady-state (ml_fem2), extended (EKF) or discrete-steady-state",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.filter = r.Choice(
           v, w,
           std::vector<std::pair<const char*, FilterErrorOptions::Filter>>{
               {"steady-state", FilterErrorOptions::Filter::kSteadyState},
               {"extended", FilterErrorOptions::Filter::kExtended},
               {"discrete-steady-state", FilterErrorOptions::Filter::kDiscreteSteadyState}});
     }},
    // --- output error alone ---
    {"noise", kOe, "how R is obtained: estimated (diagonal or full) or given",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->output_error.noise =
           r.Choice(v, w,
                    std::vector<std::pair<const char*, NoiseCovariance>>{
                        {"estimated-diagonal", NoiseCovariance::kEstimatedDiagonal},
                        {"estimated-full", NoiseCovariance::kEstimatedFull},
                        {"given", NoiseCovariance::kGiven}});
     }},
    {"noise_std", kOe, "R = diag(sigma^2) by output, for noise = \"given\"",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const std::vector<double> sd = ReadOutputSigmas(r, v, w, *s->signature, "");
       const int ny = static_cast<int>(sd.size());
       s->output_error.noise_covariance = Eigen::MatrixXd::Zero(ny, ny);
       for (int i = 0; i < ny; ++i) s->output_error.noise_covariance(i, i) = sd[i] * sd[i];
     }},
    {"noise_covariance", kOe, "R itself, for noise = \"given\"", ReadNoiseCovariance},
    {"coloured_residual_correction", kOe, "compute the Morelli-Klein corrected sigma",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->output_error.coloured_residual_correction = r.Bool(v, w);
     }},
    {"start_search", kOe, "derivative-free start-value search: off, on failure or always",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->output_error.start_search.mode =
           r.Choice(v, w,
                    std::vector<std::pair<const char*, StartSearchOptions::Mode>>{
                        {"off", StartSearchOptions::Mode::kOff},
                        {"on-failure", StartSearchOptions::Mode::kOnFailure},
                        {"always", StartSearchOptions::Mode::kAlways}});
     }},
    {"start_search_evaluations", kOe, "cost evaluations per start-search stage",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->output_error.start_search.max_evaluations = r.Integer(v, w);
     }},
    {"start_search_box", kOe, "start-search box half-width, times max(|start|, 1)",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->output_error.start_search.box_half_width = r.Number(v, w);
     }},
    // --- every estimator ---
    {"integrator", kAll, "integration method: rk4, heun or euler",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const auto m = r.Choice(v, w, kIntegrators);
       s->output_error.integrator.method = m;
       if (s->filter_error_case()) s->filter_error.integrator.method = m;
     }},
    {"substeps", kAll, "integration steps per sample interval",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const int n = r.Integer(v, w);
       s->output_error.integrator.substeps = n;
       if (s->filter_error_case()) s->filter_error.integrator.substeps = n;
     }},
    {"input_interpolation", kAll, "inputs between samples: linear or zero-order hold",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const auto m = r.Choice(v, w, kInterpolations);
       s->output_error.integrator.input_interpolation = m;
       if (s->filter_error_case()) s->filter_error.integrator.input_interpolation = m;
     }},
    {"optimizer", kOe | kR, "step halving (Gauss-Newton) or Levenberg-Marquardt",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const auto m = r.Choice(v, w, kOptimizers);
       s->output_error.optimizer.method = m;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->method = m;
     }},
    {"levenberg_marquardt_fallback", kOe | kR, "try LM steps when step halving fails",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const bool b = r.Bool(v, w);
       s->output_error.optimizer.levenberg_marquardt_fallback = b;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->levenberg_marquardt_fallback = b;
     }},
    {"max_iterations", kAll, "iteration cap; 0 evaluates the start only",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const int n = r.Integer(v, w);
       s->output_error.optimizer.max_iterations = n;
       if (s->context == kSteady) s->filter_error.max_iterations = n;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->max_iterations = n;
     }},
    {"max_step_halvings", kAll, "halvings before a step is declared failed",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const int n = r.Integer(v, w);
       s->output_error.optimizer.max_step_halvings = n;
       if (s->context == kSteady) s->filter_error.max_step_halvings = n;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->max_step_halvings = n;
     }},
    {"noise_determinant_tolerance", kOe | kSteady, "converged when det R changes less than this",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const double x = r.Number(v, w);
       s->output_error.optimizer.noise_determinant_tolerance = x;
       if (s->context == kSteady) s->filter_error.noise_determinant_tolerance = x;
     }},
    {"relative_cost_tolerance", kOe | kR, "stopping rule on the relative cost change",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const double x = r.Number(v, w);
       s->output_error.optimizer.relative_cost_tolerance = x;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->relative_cost_tolerance = x;
     }},
    {"newton_decrement_tolerance", kOe | kR, "stopping rule on g^T M^-1 g",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const double x = r.Number(v, w);
       s->output_error.optimizer.newton_decrement_tolerance = x;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->newton_decrement_tolerance = x;
     }},
    {"step_tolerance", kOe | kR, "stopping rule on the relative step",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const double x = r.Number(v, w);
       s->output_error.optimizer.step_tolerance = x;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->step_tolerance = x;
     }},
    {"rank_threshold", kAll, "relative eigenvalue cut of the scaled information matrix",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const double x = r.Number(v, w);
       s->output_error.optimizer.rank_threshold = x;
       if (s->context == kSteady) s->filter_error.rank_threshold = x;
       if (GaussNewtonOptions* gn = FilterOptimizer(s)) gn->rank_threshold = x;
     }},
    {"correlation_warning", kAll, "|rho| above which a pair of estimates is flagged",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const double x = r.Number(v, w);
       s->output_error.correlation_warning = x;
       if (s->filter_error_case()) s->filter_error.correlation_warning = x;
     }},
    {"fit_max_lag", kAll, "lags of the whiteness figure",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const int n = r.Integer(v, w);
       s->output_error.fit_max_lag = n;
       if (s->filter_error_case()) s->filter_error.fit_max_lag = n;
     }},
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
    {"sensitivities", kAll, "output or innovation sensitivities: exact, or by differences",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       if (s->context == kOe) {
         s->output_error.sensitivities = r.Choice(
             v, w,
             std::vector<std::pair<const char*, OutputErrorOptions::Sensitivities>>{
                 {"exact", OutputErrorOptions::Sensitivities::kExact},
                 {"forward-difference", OutputErrorOptions::Sensitivities::kForwardDifference}});
       } else if (s->context == kSteady) {
         s->filter_error.sensitivities = r.Choice(
             v, w,
             std::vector<std::pair<const char*, FilterErrorOptions::Sensitivities>>{
                 {"exact", FilterErrorOptions::Sensitivities::kExact},
                 {"forward-difference", FilterErrorOptions::Sensitivities::kForwardDifference}});
       } else {
         using S = ExtendedFilterErrorOptions::Sensitivities;
         s->filter_error.extended.sensitivities =
             r.Choice(v, w,
                      std::vector<std::pair<const char*, S>>{
                          {"exact", S::kExact}, {"central-difference", S::kCentralDifference}});
       }
     }},
    {"sensitivity_step", kAll, "relative step of the sensitivity differences",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       const double x = r.Number(v, w);
       if (s->context == kOe) s->output_error.sensitivity_step = x;
       if (s->context == kSteady) s->filter_error.sensitivity_step = x;
       if (s->estimates_r()) s->filter_error.extended.difference_step = x;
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
    {"linearization", kSteady, "A and C of the gain: central differences or exact Jacobians",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.linearization = r.Choice(
           v, w,
           std::vector<std::pair<const char*, FilterErrorOptions::Linearization>>{
               {"central-difference", FilterErrorOptions::Linearization::kCentralDifference},
               {"exact", FilterErrorOptions::Linearization::kExact}});
     }},
    {"linearization_step", kSteady, "absolute state step of those central differences",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.linearization_step = r.Number(v, w);
     }},
    {"gain_derivative", kSteady, "dK/dp: differentiated Riccati equation or central differences",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.gain_derivative = r.Choice(
           v, w,
           std::vector<std::pair<const char*, FilterErrorOptions::GainDerivative>>{
               {"riccati", FilterErrorOptions::GainDerivative::kRiccati},
               {"central-difference", FilterErrorOptions::GainDerivative::kCentralDifference}});
     }},
    {"gain_derivative_step", kSteady, "relative step of the gain-derivative differences",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.gain_derivative_step = r.Number(v, w);
     }},
    {"compensation_start_iteration", kSteady,
     "iteration from which R is re-estimated and F compensated",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.compensation_start_iteration = r.Integer(v, w);
     }},
    {"constrain_gain", kSteady, "keep diag(KC) <= 1 in every step",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.constrain_gain = r.Bool(v, w);
     }},
    {"covariance_point", kSteady, "sigma from the information at the solution or the last step",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.covariance_point =
           r.Choice(v, w,
                    std::vector<std::pair<const char*, FilterErrorOptions::CovariancePoint>>{
                        {"solution", FilterErrorOptions::CovariancePoint::kSolution},
                        {"last-step", FilterErrorOptions::CovariancePoint::kLastStep}});
     }},
    // --- the filters that estimate R ---
    {"curvature_step", kR, "relative step of the central curvature differences",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.extended.curvature_step = r.Number(v, w);
     }},
    {"forward_curvature_step", kEkf, "relative step of the forward curvature differences",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.extended.forward_curvature_step = r.Number(v, w);
     }},
    {"curvature_difference", kEkf, "the EKF's curvature differences: forward or central",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       using C = ExtendedFilterErrorOptions::CurvatureDifference;
       s->filter_error.extended.curvature_difference =
           r.Choice(v, w,
                    std::vector<std::pair<const char*, C>>{{"forward", C::kForward},
                                                           {"central", C::kCentral}});
     }},
    {"measurement_noise_std", kR, "start values of sigma_i by output",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.extended.measurement_noise_sigma = ReadOutputSigmas(
           r, v, w, *s->signature, " (give every output, or none for the output-error start)");
     }},
    {"measurement_noise_free", kR, "which sigma_i are estimated", ReadMeasurementNoiseFree},
    {"initial_state_std", kEkf, "P_0 = diag(sigma^2) of every segment's initial state",
     ReadInitialStateStd},
    {"divergence_ratio", kR, "nu^2/B above which a channel counts towards divergence",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.extended.divergence_ratio = r.Number(v, w, /*allow_infinite=*/true);
     }},
    {"divergence_samples", kR, "samples above divergence_ratio that make the filter diverge",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.extended.divergence_samples = r.Integer(v, w);
     }},
    {"start_relaxation_passes", kR, "passes of the start-up relaxation of the free sigma_i",
     [](const auto& r, const auto& v, const auto& w, auto* s) {
       s->filter_error.extended.start_relaxation_passes = r.Integer(v, w);
     }},
};

// The first complaint of the Options structs the state fills, or "".
std::string Invalid(const CaseOptionState& s) {
  std::string error;
  if (s.filter_error_case() && !s.filter_error.IsValid(&error)) return error;
  if (!s.output_error.IsValid(&error)) return error;
  return "";
}

}  // namespace

const std::vector<CaseOptionRow>& CaseOptionTable() { return kOptionTable; }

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

// Applies the first `count` keys of `options` present in the table, in table order.
void CaseReader::ApplyOptions(const toml::value& options, size_t count,
                              CaseOptionState* state) const {
  size_t applied = 0;
  for (const CaseOptionRow& row : kOptionTable) {
    if (applied == count) return;
    const toml::value* v = Find(options, row.key);
    if (v == nullptr) continue;
    row.read(*this, *v, std::string("options.") + row.key, state);
    ++applied;
  }
}

void CaseReader::ReadOptions(const toml::value& o, CaseDefinition* def) {
  std::vector<std::string> keys;
  for (const CaseOptionRow& row : kOptionTable) keys.push_back(row.key);
  AllowKeys(o, keys, "[options]");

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
  // Keys of another method (or filter) are refused, not ignored.
  size_t present = 0;
  for (const CaseOptionRow& row : kOptionTable) {
    if (!Find(o, row.key)) continue;
    ++present;
    if ((row.contexts & state.context) == 0) {
      FailAt(o, row.key,
             std::string("options.") + row.key + " applies to " + DescribeContexts(row.contexts) +
                 ", not to this case (" + DescribeContexts(state.context) + ")");
    }
  }
  const CaseOptionState initial = state;
  ApplyOptions(o, present, &state);
  // Before OutputErrorOptions::IsValid, whose message names noise_covariance alone.
  if (state.output_error.noise == NoiseCovariance::kGiven &&
      state.output_error.noise_covariance.size() == 0) {
    FailAt(o, "noise",
           "options.noise = \"given\" needs options.noise_std or options.noise_covariance");
  }
  const std::string error = Invalid(state);
  if (!error.empty()) {
    // The key after whose application the options first give this complaint.
    for (size_t k = 1; k <= present; ++k) {
      CaseOptionState partial = initial;
      ApplyOptions(o, k, &partial);
      if (Invalid(partial) != error) continue;
      size_t seen = 0;
      for (const CaseOptionRow& row : kOptionTable) {
        if (Find(o, row.key) && ++seen == k) FailAt(o, row.key, "[options]: " + error);
      }
    }
    Fail(o, "[options]: " + error);
  }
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
  AllowKeys(*e,
            {"state_outputs", "smoothing_half_width", "max_iterations", "step_tolerance",
             "rank_threshold"},
            "[options.equation_error]");
  const ModelSignature& sig = def->model.model->signature();
  const std::string w = "options.equation_error.";
  auto apply = [&](const std::string& key, const toml::value& v, EquationErrorOptions* x) {
    if (key == "smoothing_half_width") x->smoothing_half_width = Integer(v, w + key);
    if (key == "max_iterations") x->max_iterations = Integer(v, w + key);
    if (key == "step_tolerance") x->step_tolerance = Number(v, w + key);
    if (key == "rank_threshold") x->rank_threshold = Number(v, w + key);
    if (key != "state_outputs") return;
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
  const EquationErrorOptions initial = def->equation_error_options;
  EquationErrorOptions& x = def->equation_error_options;
  for (const auto& [key, v] : Entries(*e)) apply(key, *v, &x);
  auto check = [](const EquationErrorOptions& options) {
    std::string error;
    return options.IsValid(&error) ? std::string() : error;
  };
  const std::string error = check(x);
  if (!error.empty()) {
    Fail(OffendingEntry(*e, initial, apply, check, error), "[options.equation_error]: " + error);
  }
}

}  // namespace mlid::internal
