// SPDX-License-Identifier: Apache-2.0
#include "mlid/filter_error.h"

#include <chrono>
#include <cmath>

#include "filter_error/problem.h"
#include "filter_error/steady_state.h"
#include "mlid/error.h"
#include "mlid/process_noise_layout.h"

namespace mlid {

bool FilterErrorOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  std::string sub;
  if (!integrator.IsValid(&sub)) return fail(sub);
  if (EstimatesMeasurementNoise(filter) && !extended.IsValid(&sub)) return fail(sub);
  if (!(linearization_step > 0.0 && linearization_step <= 1.0)) {
    return fail("linearization_step must lie in (0, 1]");
  }
  if (linearization_state.size() == 0 && linearization_input.size() > 0) {
    return fail("linearization_input is given without linearization_state");
  }
  if (!linearization_state.allFinite() || !linearization_input.allFinite()) {
    return fail("linearization_state and linearization_input must be finite");
  }
  if (!(gain_derivative_step > 0.0 && gain_derivative_step <= 0.1)) {
    return fail("gain_derivative_step must lie in (0, 0.1]");
  }
  if (!(sensitivity_step > 0.0 && sensitivity_step <= 0.1)) {
    return fail("sensitivity_step must lie in (0, 0.1]");
  }
  if (max_iterations < 0 || max_iterations > 10000) {
    return fail("max_iterations must lie in [0, 10000]");
  }
  if (!(noise_determinant_tolerance >= 0.0 && noise_determinant_tolerance < 1.0)) {
    return fail("noise_determinant_tolerance must lie in [0, 1)");
  }
  if (max_step_halvings < 0 || max_step_halvings > 60) {
    return fail("max_step_halvings must lie in [0, 60]");
  }
  if (compensation_start_iteration < 0 || compensation_start_iteration > 10000) {
    return fail("compensation_start_iteration must lie in [0, 10000]");
  }
  if (!(rank_threshold > 0.0 && rank_threshold < 1.0)) {
    return fail("rank_threshold must lie in (0, 1)");
  }
  if (!(correlation_warning > 0.0 && correlation_warning < 1.0)) {
    return fail("correlation_warning must lie in (0, 1)");
  }
  if (fit_max_lag < 1 || fit_max_lag > 10000) return fail("fit_max_lag must lie in [1, 10000]");
  return true;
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

bool ExtendedFilterErrorOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  if (!(curvature_step > 0.0 && curvature_step <= 0.01)) {
    return fail("extended.curvature_step must lie in (0, 0.01]");
  }
  if (!(difference_step > 0.0 && difference_step <= 0.01)) {
    return fail("extended.difference_step must lie in (0, 0.01]");
  }
  if (!(forward_curvature_step > 0.0 && forward_curvature_step <= 1e-3)) {
    return fail("extended.forward_curvature_step must lie in (0, 0.001]");
  }
  if (start_relaxation_passes < 0 || start_relaxation_passes > 1000) {
    return fail("extended.start_relaxation_passes must lie in [0, 1000]");
  }
  for (size_t i = 0; i < measurement_noise_sigma.size(); ++i) {
    if (!(measurement_noise_sigma[i] > 0.0) || !std::isfinite(measurement_noise_sigma[i])) {
      return fail("extended.measurement_noise_sigma[" + std::to_string(i) +
                  "] must be positive and finite, got " +
                  std::to_string(measurement_noise_sigma[i]));
    }
  }
  if (!(divergence_ratio > 1.0)) return fail("extended.divergence_ratio must lie in (1, ∞]");
  if (divergence_samples < 1 || divergence_samples > 1000000) {
    return fail("extended.divergence_samples must lie in [1, 1000000]");
  }
  std::string sub;
  if (!optimizer.IsValid(&sub)) return fail("extended.optimizer: " + sub);
  return true;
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
