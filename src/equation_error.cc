// SPDX-License-Identifier: Apache-2.0
#include "mlid/equation_error.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <memory>
#include <sstream>
#include <utility>

#include "mlid/error.h"
#include "mlid/process_noise_shaping.h"
#include "mlid/statistics.h"

namespace mlid {

bool EquationErrorOptions::IsValid(std::string* error, std::string* key) const {
  return ValidateFields(*this, error, key, "EquationErrorOptions::");
}

std::string EquationErrorSummary::BriefReport() const {
  std::ostringstream s;
  s << "equation error: " << (ok ? "estimate formed" : "no estimate") << ", " << iterations
    << " iterations";
  if (!message.empty()) s << " (" << message << ")";
  s << "\n";
  for (size_t e = 0; e < equations.size(); ++e) {
    char line[160];
    std::snprintf(line, sizeof(line), "  %-16s residual RMS %.4g\n", equations[e].c_str(),
                  residual_rms[e]);
    s << line;
  }
  bool header = false;
  for (int j = 0; j < parameters.size(); ++j) {
    if (!parameters[j].free) continue;
    if (!header) {
      s << "  parameter           start       estimate   std. error\n";
      header = true;
    }
    const double start = j < start_values.size() ? start_values[j] : parameters[j].value;
    const double se =
        j < standard_error.size() ? standard_error[j] : std::numeric_limits<double>::quiet_NaN();
    char line[160];
    std::snprintf(line, sizeof(line), "  %-10s %14.6g %14.6g  ± %.3g\n", parameters[j].name.c_str(),
                  start, parameters[j].value, se);
    s << line;
  }
  for (const std::string& u : undetermined) s << "  undetermined: " << u << "\n";
  return s.str();
}

namespace {

// Measured states of one segment: smoothed values and derivatives at the usable samples
// k = m … N − m − 1 (Savitzky-Golay quadratic, centred window of 2m + 1 samples).
struct Regressors {
  Eigen::MatrixXd state, state_derivative;  // nx × N (unmeasured rows: x0)
  int first = 0, last = -1;                 // usable samples [first, last]
};

Regressors Smooth(const Segment& seg, const std::vector<int>& state_output, int m) {
  const int nx = static_cast<int>(state_output.size()), n = seg.num_samples();
  Regressors r;
  r.state = seg.initial_state.replicate(1, n);
  r.state_derivative = Eigen::MatrixXd::Zero(nx, n);
  r.first = m;
  r.last = n - m - 1;
  const double denominator = (2.0 * m + 1.0) * (4.0 * m * m + 4.0 * m - 3.0);
  const double sum_squares = m * (m + 1.0) * (2.0 * m + 1.0) / 3.0;
  for (int i = 0; i < nx; ++i) {
    if (state_output[i] < 0) continue;
    const auto z = seg.measurements.row(state_output[i]);
    for (int k = r.first; k <= r.last; ++k) {
      double value = 0.0, slope = 0.0;
      for (int j = -m; j <= m; ++j) {
        value += (3.0 * (3.0 * m * m + 3.0 * m - 1.0) - 15.0 * j * j) * z[k + j];
        slope += j * z[k + j];
      }
      r.state(i, k) = value / denominator;
      r.state_derivative(i, k) = slope / (sum_squares * seg.sample_time_s);
    }
  }
  return r;
}

// Which output measures each state (−1: none), from the options or by equal names.
std::vector<int> StateOutputs(const ModelSignature& sig, const EquationErrorOptions& options) {
  const int nx = sig.num_states();
  std::vector<int> state_output(nx, -1);
  if (options.state_outputs.empty()) {
    for (int i = 0; i < nx; ++i) state_output[i] = IndexOf(sig.outputs, sig.states[i]);
    return state_output;
  }
  if (static_cast<int>(options.state_outputs.size()) != nx) {
    throw InputError("equation error: state_outputs has " +
                     std::to_string(options.state_outputs.size()) + " names for " +
                     std::to_string(nx) + " states");
  }
  for (int i = 0; i < nx; ++i) {
    if (options.state_outputs[i].empty()) continue;
    state_output[i] = IndexOf(sig.outputs, options.state_outputs[i]);
    if (state_output[i] < 0) {
      throw InputError("equation error: state_outputs names output '" + options.state_outputs[i] +
                       "' for state '" + sig.states[i] + "', which the model does not have");
    }
  }
  return state_output;
}

void CheckInputs(const Model& model, const ParameterSet& parameters,
                 const std::vector<Segment>& segments, const EquationErrorOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw InputError("equation error: " + error);
  parameters.CheckAgainst(model.signature().parameters);
  if (segments.empty()) throw InputError("equation error: no segments");
  for (const Segment& seg : segments) {
    CheckSegment(seg, model.signature());
    if (seg.num_samples() < 2 * options.smoothing_half_width + 2) {
      throw InputError("equation error: segment '" + seg.name + "' has " +
                       std::to_string(seg.num_samples()) + " samples, fewer than the " +
                       std::to_string(2 * options.smoothing_half_width + 2) +
                       " the smoothing window needs");
    }
  }
}

// The weighted regression of the usable equations on the free parameters. Equation e
// (0 … nx − 1: state equations, nx … nx + ny − 1: outputs) is evaluated at the smoothed
// measured states of every usable sample.
class Regression {
 public:
  Regression(const Model& model, const std::vector<Segment>& segments,
             std::vector<Regressors> regressors, std::vector<int> state_output,
             std::vector<int> free)
      : sig_(model.signature()),
        segments_(segments),
        regressors_(std::move(regressors)),
        state_output_(std::move(state_output)),
        free_(std::move(free)),
        nx_(sig_.num_states()),
        ny_(sig_.num_outputs()),
        nf_(static_cast<int>(free_.size())),
        evaluator_(model.NewEvaluator()),
        value_f_(nx_),
        value_h_(ny_),
        fx_(nx_, nx_),
        fp_(nx_, sig_.num_parameters()),
        hx_(ny_, nx_),
        hp_(ny_, sig_.num_parameters()) {}

  // Usable equations: measured state (state equations), some free θ, no unmeasured state.
  // Their labels go to `equations`; false (with `message`) when the model fails.
  bool SelectEquations(const Eigen::VectorXd& theta, std::vector<std::string>* equations,
                       std::string* message) {
    const int ne = nx_ + ny_;
    std::vector<bool> depends_on_theta(ne, false), depends_on_unmeasured(ne, false);
    for (size_t s = 0; s < segments_.size(); ++s) {
      const Regressors& r = regressors_[s];
      for (int k = r.first; k <= r.last; ++k) {
        if (!Evaluate(segments_[s], r, k, theta, message)) return false;
        for (int e = 0; e < ne; ++e) {
          const Eigen::MatrixXd& jx = e < nx_ ? fx_ : hx_;
          const Eigen::MatrixXd& jp = e < nx_ ? fp_ : hp_;
          const int row = e < nx_ ? e : e - nx_;
          for (int j : free_) depends_on_theta[e] = depends_on_theta[e] || jp(row, j) != 0.0;
          for (int i = 0; i < nx_; ++i) {
            if (state_output_[i] < 0 && jx(row, i) != 0.0) depends_on_unmeasured[e] = true;
          }
        }
      }
    }
    for (int e = 0; e < ne; ++e) {
      if (e < nx_ && state_output_[e] < 0) continue;
      if (!depends_on_theta[e] || depends_on_unmeasured[e]) continue;
      used_.push_back(e);
      equations->push_back(e < nx_ ? "d(" + sig_.states[e] + ")/dt" : "y:" + sig_.outputs[e - nx_]);
    }
    nu_eq_ = static_cast<int>(used_.size());
    rows_ = 0;
    for (const Regressors& r : regressors_) rows_ += (r.last - r.first + 1) * nu_eq_;
    residual_.resize(rows_);
    jacobian_.resize(rows_, nf_);
    return true;
  }

  int num_equations() const { return nu_eq_; }

  // Residuals d − g(θ) and ∂g/∂θ_free at θ.
  bool Assemble(const Eigen::VectorXd& th, std::string* message) {
    int row = 0;
    for (size_t s = 0; s < segments_.size(); ++s) {
      const Segment& seg = segments_[s];
      const Regressors& r = regressors_[s];
      for (int k = r.first; k <= r.last; ++k) {
        if (!Evaluate(seg, r, k, th, message)) return false;
        for (int e : used_) {
          if (e < nx_) {
            residual_[row] = r.state_derivative(e, k) - value_f_[e];
            for (int v = 0; v < nf_; ++v) jacobian_(row, v) = fp_(e, free_[v]);
          } else {
            residual_[row] = seg.measurements(e - nx_, k) - value_h_[e - nx_];
            for (int v = 0; v < nf_; ++v) jacobian_(row, v) = hp_(e - nx_, free_[v]);
          }
          ++row;
        }
      }
    }
    return true;
  }

  // Mean square residual of each used equation.
  Eigen::VectorXd Variances() const {
    Eigen::VectorXd v = Eigen::VectorXd::Zero(nu_eq_);
    for (int row = 0; row < rows_; ++row) v[row % nu_eq_] += residual_[row] * residual_[row];
    return Eigen::VectorXd(v / (rows_ / nu_eq_));
  }

  // Iteratively reweighted Gauss-Newton on θ_free; the last inverse information goes to
  // `inverse`. False (with `message`) when the regression breaks down.
  bool Iterate(const EquationErrorOptions& options, Eigen::VectorXd* theta,
               Eigen::VectorXd* variance, InformationInverse* inverse, int* iterations,
               std::string* message) {
    if (!Assemble(*theta, message)) return false;
    *variance = Variances();
    for (int it = 0; it < options.max_iterations; ++it) {
      // An equation that fits exactly (noise-free data) must not get an infinite weight:
      // variances are floored at 1e-12 of the largest (all equal weights if all vanish).
      const double largest = variance->maxCoeff();
      const double floor = largest > 0.0 ? 1e-12 * largest : 1.0;
      Eigen::VectorXd weight(rows_);
      for (int row = 0; row < rows_; ++row) {
        weight[row] = 1.0 / std::max((*variance)[row % nu_eq_], floor);
      }
      const Eigen::MatrixXd weighted = weight.asDiagonal() * jacobian_;
      const Eigen::MatrixXd information = jacobian_.transpose() * weighted;
      const Eigen::VectorXd gradient = weighted.transpose() * residual_;
      *inverse = InvertInformation(information, options.rank_threshold);
      if (!inverse->ok) {
        *message = "the regression's normal matrix: " + inverse->message;
        return false;
      }
      const Eigen::VectorXd step = inverse->covariance * gradient;
      if (!step.allFinite()) {
        *message = "the regression step is not finite";
        return false;
      }
      bool small = true;
      for (int v = 0; v < nf_; ++v) {
        (*theta)[free_[v]] += step[v];
        small = small && std::abs(step[v]) <=
                             options.step_tolerance * std::max(std::abs((*theta)[free_[v]]), 1e-3);
      }
      *iterations = it + 1;
      if (!Assemble(*theta, message)) return false;
      const Eigen::VectorXd next = Variances();
      const bool weights_settled =
          ((next - *variance).array().abs() <= 1e-6 * variance->array().abs()).all();
      *variance = next;
      if (small && weights_settled) break;
    }
    return true;
  }

  // True for a free parameter (by its index among the free ones) that enters no used
  // equation at the last assembly.
  bool EntersNoEquation(int v) const { return jacobian_.col(v).cwiseAbs().maxCoeff() == 0.0; }

 private:
  bool Evaluate(const Segment& seg, const Regressors& r, int k, const Eigen::VectorXd& th,
                std::string* message) {
    ModelPoint point;
    point.time_s = seg.time_s[k] - seg.time_s[0];
    point.state = r.state.col(k).data();
    point.input = seg.inputs.col(k).data();
    point.parameters = th.data();
    point.constants = seg.constants.size() ? seg.constants.data() : nullptr;
    const bool ok =
        evaluator_->Dynamics(point, value_f_.data(), {fx_.data(), nullptr, fp_.data()}) &&
        evaluator_->Outputs(point, value_h_.data(), {hx_.data(), nullptr, hp_.data()}) &&
        value_f_.allFinite() && value_h_.allFinite() && fp_.allFinite() && hp_.allFinite() &&
        fx_.allFinite() && hx_.allFinite();
    if (!ok) {
      std::ostringstream m;
      m << "segment '" << seg.name
        << "': the model cannot be evaluated at the measured states, t = " << seg.time_s[k] << " s";
      *message = m.str();
    }
    return ok;
  }

  const ModelSignature& sig_;
  const std::vector<Segment>& segments_;
  const std::vector<Regressors> regressors_;
  const std::vector<int> state_output_;
  const std::vector<int> free_;
  const int nx_, ny_, nf_;
  std::unique_ptr<ModelEvaluator> evaluator_;
  Eigen::VectorXd value_f_, value_h_;
  Eigen::MatrixXd fx_, fp_, hx_, hp_;
  std::vector<int> used_;
  int nu_eq_ = 0, rows_ = 0;
  Eigen::VectorXd residual_;
  Eigen::MatrixXd jacobian_;
};

// The estimates and their standard errors into the summary: parameters that enter no
// equation or lie along a dropped direction are named undetermined and keep their start;
// the others are held within their bounds.
void FillEstimates(const Regression& regression, const InformationInverse& inverse,
                   const Eigen::VectorXd& theta, const std::vector<int>& free,
                   const std::vector<std::string>& free_names, EquationErrorSummary* summary) {
  const int nf = static_cast<int>(free.size());
  std::vector<bool> undetermined(nf, false);
  for (int v = 0; v < nf; ++v) {
    if (regression.EntersNoEquation(v)) {
      undetermined[v] = true;
      summary->undetermined.push_back(free_names[v] + ": enters no usable equation");
    }
  }
  for (const Eigen::VectorXd& d : inverse.dropped_directions) {
    Eigen::Index largest = 0;
    d.cwiseAbs().maxCoeff(&largest);
    if (undetermined[largest]) continue;
    undetermined[largest] = true;
    summary->undetermined.push_back(free_names[largest] +
                                    ": not separable from the others by the regression (" +
                                    DescribeDirection(d, free_names) + ")");
  }
  for (int v = 0; v < nf; ++v) {
    Parameter& p = summary->parameters[free[v]];
    if (undetermined[v]) continue;
    double value = theta[free[v]];
    if (value < p.lower || value > p.upper) {
      value = std::min(std::max(value, p.lower), p.upper);
      summary->message += (summary->message.empty() ? "" : "; ") + p.name +
                          " held at a bound (the regression gave " +
                          std::to_string(theta[free[v]]) + ")";
    }
    p.value = value;
    summary->standard_error[free[v]] = std::sqrt(inverse.covariance(v, v));
  }
}

}  // namespace

EquationErrorSummary EstimateEquationError(const Model& model, const ParameterSet& parameters,
                                           const std::vector<Segment>& segments,
                                           const EquationErrorOptions& options) {
  const int np = model.signature().num_parameters();
  CheckInputs(model, parameters, segments, options);
  std::vector<int> state_output = StateOutputs(model.signature(), options);

  EquationErrorSummary summary;
  summary.parameters = parameters;
  summary.start_values = parameters.values();
  summary.standard_error = Eigen::VectorXd::Constant(np, std::numeric_limits<double>::quiet_NaN());
  Eigen::VectorXd theta(np);
  for (int j = 0; j < np; ++j) theta[j] = parameters[j].value;
  std::vector<int> free;
  std::vector<std::string> free_names;
  for (int j = 0; j < np; ++j) {
    if (parameters[j].free) {
      free.push_back(j);
      free_names.push_back(parameters[j].name);
    }
  }
  if (free.empty()) {
    summary.ok = true;
    summary.message = "no free parameters";
    return summary;
  }

  std::vector<Regressors> regressors;
  for (const Segment& seg : segments) {
    regressors.push_back(Smooth(seg, state_output, options.smoothing_half_width));
  }
  Regression regression(model, segments, std::move(regressors), std::move(state_output), free);
  if (!regression.SelectEquations(theta, &summary.equations, &summary.message)) return summary;
  if (regression.num_equations() == 0) {
    summary.message =
        "no usable equation: no state equation of a measured state and no output equation "
        "depends on a free parameter without involving an unmeasured state";
    for (const std::string& name : free_names) {
      summary.undetermined.push_back(name + ": enters no usable equation");
    }
    return summary;
  }

  Eigen::VectorXd variance;
  InformationInverse inverse;
  if (!regression.Iterate(options, &theta, &variance, &inverse, &summary.iterations,
                          &summary.message)) {
    return summary;
  }
  FillEstimates(regression, inverse, theta, free, free_names, &summary);
  summary.residual_rms = variance.cwiseSqrt();
  summary.ok = true;
  return summary;
}

namespace {

// The rules a start obeys whatever the regression did: fixed parameters and estimates
// that are not finite keep their given values, the others lie within their bounds.
void KeepAStart(const ParameterSet& given, EquationErrorSummary* summary) {
  if (!summary->ok) {
    summary->parameters = given;
    return;
  }
  for (int j = 0; j < given.size(); ++j) {
    Parameter& p = summary->parameters[j];
    const Parameter& g = given[j];
    if (!g.free) {
      p.value = g.value;
      continue;
    }
    if (!std::isfinite(p.value)) {
      summary->message += (summary->message.empty() ? "" : "; ") + p.name +
                          " kept at its given value (the regression gave a non-finite value)";
      p.value = g.value;
      continue;
    }
    if (p.value < g.lower || p.value > g.upper) {
      const double clamped = std::min(std::max(p.value, g.lower), g.upper);
      summary->message += (summary->message.empty() ? "" : "; ") + p.name +
                          " held at a bound (the regression gave " + std::to_string(p.value) + ")";
      p.value = clamped;
    }
  }
}

}  // namespace

EquationErrorSummary StartFromEquationError(const Model& model, const ParameterSet& parameters,
                                            const std::vector<Segment>& segments,
                                            const EquationErrorOptions& options) {
  const auto* shaped = dynamic_cast<const ShapedProcessNoiseModel*>(&model);
  if (shaped == nullptr) {
    EquationErrorSummary s = EstimateEquationError(model, parameters, segments, options);
    KeepAStart(parameters, &s);
    return s;
  }
  // Coloured process noise: the regression sees the base model only.
  const ModelSignature& sig = model.signature();
  parameters.CheckAgainst(sig.parameters);
  const Model& base = shaped->base();
  const int nx_base = base.signature().num_states();
  const int np_base = base.signature().num_parameters();
  ParameterSet base_parameters;
  for (int j = 0; j < np_base; ++j) base_parameters.Add(parameters[j]);
  std::vector<Segment> base_segments = segments;
  for (Segment& s : base_segments) {
    CheckSegment(s, sig);
    s.initial_state.conservativeResize(nx_base);
    s.initial_state_free.resize(nx_base);
  }
  EquationErrorOptions base_options = options;
  if (!options.state_outputs.empty()) {
    if (static_cast<int>(options.state_outputs.size()) != sig.num_states()) {
      throw InputError("equation error: state_outputs has " +
                       std::to_string(options.state_outputs.size()) + " names for " +
                       std::to_string(sig.num_states()) + " states");
    }
    for (int i = nx_base; i < sig.num_states(); ++i) {
      if (!options.state_outputs[i].empty()) {
        throw InputError("equation error: state_outputs names output '" + options.state_outputs[i] +
                         "' for the gust state '" + sig.states[i] +
                         "'; a shaping-filter state is not measured");
      }
    }
    base_options.state_outputs.resize(nx_base);
  }
  const EquationErrorSummary b =
      EstimateEquationError(base, base_parameters, base_segments, base_options);
  EquationErrorSummary s = b;
  s.parameters = parameters;
  s.start_values = parameters.values();
  s.standard_error =
      Eigen::VectorXd::Constant(parameters.size(), std::numeric_limits<double>::quiet_NaN());
  for (int j = 0; j < np_base; ++j) {
    s.parameters[j].value = b.parameters[j].value;
    if (j < b.standard_error.size()) s.standard_error[j] = b.standard_error[j];
  }
  for (int j = np_base; j < parameters.size(); ++j) {
    if (parameters[j].free) {
      s.undetermined.push_back(parameters[j].name +
                               ": a shaping-filter parameter, not in the regression");
    }
  }
  KeepAStart(parameters, &s);
  return s;
}

}  // namespace mlid
