// SPDX-License-Identifier: Apache-2.0
#include "mlid/filter_error.h"

#include <chrono>
#include <cmath>

#include "filter_error/problem.h"
#include "filter_error/steady_state.h"
#include "mlid/error.h"
#include "mlid/process_noise_layout.h"

namespace mlid {

bool FilterErrorOptions::IsValid(std::string* error, std::string* key) const {
  OptionValidator v;
  VisitFields(*this, v);
  if (EstimatesMeasurementNoise(filter)) v.Nested("extended", extended);
  v.Require(linearization_state.size() > 0 || linearization_input.size() == 0,
            "linearization_point", "linearization_input is given without linearization_state");
  v.Require(linearization_state.allFinite() && linearization_input.allFinite(),
            "linearization_point", "linearization_state and linearization_input must be finite");
  if (EstimatesMeasurementNoise(filter)) extended.CheckNoiseSigma(&v, "extended.");
  return v.Report(error, key);
}

SteadyStateRefusal RefuseForSteadyState(const ModelSignature& signature,
                                        const ParameterSet& parameters,
                                        const ParameterSet& process_noise,
                                        const std::vector<Segment>& segments) {
  using Rule = SteadyStateRefusal::Rule;
  SteadyStateRefusal r;
  if (!parameters.priors().empty()) {
    r.rule = Rule::kPrior;
    r.parameter = parameters.priors().front().names.front();
    r.message = "the prior on '" + r.parameter +
                "': the steady-state filter-error estimator (ml_fem2) takes no priors "
                "(filter = \"extended\" or \"discrete-steady-state\" does)";
    return r;
  }
  for (const Segment& seg : segments) {
    for (size_t k = 0; k < seg.initial_state_free.size(); ++k) {
      if (!seg.initial_state_free[k]) continue;
      r.rule = Rule::kFreeInitialState;
      r.segment = seg.name;
      r.state = k < signature.states.size() ? signature.states[k] : std::to_string(k);
      r.message = "segment '" + r.segment + "': initial state '" + r.state +
                  "' is free; the steady-state filter-error estimator holds initial states "
                  "fixed (filter = \"extended\" or \"discrete-steady-state\" estimates them)";
      return r;
    }
  }
  const int nx = signature.num_states(), nf = process_noise.size();
  if (ProcessNoiseLayout::IsLayout(nf, nx) && ProcessNoiseLayout(nf, nx).full()) {
    r.rule = Rule::kFullProcessNoise;
    r.message =
        "an off-diagonal element of F needs filter = \"extended\" or \"discrete-steady-state\"; "
        "the steady-state filter of ml_fem2 compensates F for the change of R element by "
        "element (eq. 5.41) and takes a diagonal F";
  }
  return r;
}

bool EstimatesMeasurementNoise(FilterErrorOptions::Filter filter) {
  return filter == FilterErrorOptions::Filter::kExtended ||
         filter == FilterErrorOptions::Filter::kDiscreteSteadyState;
}

Eigen::MatrixXd ProcessNoiseMatrix(const Eigen::VectorXd& elements, int nx) {
  const ProcessNoiseLayout layout(static_cast<int>(elements.size()), nx);
  Eigen::MatrixXd fm = Eigen::MatrixXd::Zero(nx, nx);
  for (int e = 0; e < layout.num_elements(); ++e) {
    const auto [i, j] = layout.Element(e);
    fm(i, j) = elements[e];
  }
  return fm;
}

void ExtendedFilterErrorOptions::CheckNoiseSigma(OptionValidator* v,
                                                 const std::string& prefix) const {
  for (size_t i = 0; i < measurement_noise_sigma.size(); ++i) {
    const double sigma = measurement_noise_sigma[i];
    v->Require(sigma > 0.0 && std::isfinite(sigma), "measurement_noise_std",
               prefix + "measurement_noise_sigma[" + std::to_string(i) +
                   "] must be positive and finite, got " + FormatOptionNumber(sigma));
  }
}

bool ExtendedFilterErrorOptions::IsValid(std::string* error, std::string* key) const {
  OptionValidator v("extended.");
  VisitFields(*this, v);
  CheckNoiseSigma(&v, "extended.");
  return v.Report(error, key);
}

EstimationSummary EstimateFilterError(const Model& model, const ParameterSet& parameters,
                                      const ParameterSet& process_noise,
                                      const std::vector<Segment>& segments,
                                      const FilterErrorOptions& options) {
  const auto started = std::chrono::steady_clock::now();
  if (EstimatesMeasurementNoise(options.filter)) {
    ExtendedFilterErrorProblem problem(model, parameters, process_noise, segments, options);
    return problem.impl_->Estimate(started);
  }
  FilterErrorProblem problem(model, parameters, process_noise, segments, options);
  return problem.impl_->Estimate(problem, started);
}

}  // namespace mlid
