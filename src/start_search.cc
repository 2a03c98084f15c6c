// SPDX-License-Identifier: Apache-2.0
#include "mlid/start_search.h"

#include <cmath>
#include <limits>

#include "nlopt_optimizer.h"

namespace mlid {

bool StartSearchOptions::IsValid(std::string* error, std::string* key) const {
  return ValidateFields(*this, error, key, "start_search.");
}

const char* ToString(StartSearchOptions::Mode mode) {
  switch (mode) {
    case StartSearchOptions::Mode::kOff:
      return "off";
    case StartSearchOptions::Mode::kOnFailure:
      return "on-failure";
    case StartSearchOptions::Mode::kAlways:
      return "always";
  }
  return "unknown";
}

namespace {

struct Objective {
  Likelihood* likelihood = nullptr;
  const std::vector<VariablePrior>* priors = nullptr;
  int evaluations = 0;
  double best = std::numeric_limits<double>::infinity();
  Eigen::VectorXd best_point;
  // NLopt cannot use infinity in every algorithm; failures get a huge finite cost.
  static constexpr double kFailed = 1e300;
};

double Cost(const std::vector<double>& x, std::vector<double>& /*gradient*/, void* data) {
  Objective& o = *static_cast<Objective*>(data);
  ++o.evaluations;
  const Eigen::Map<const Eigen::VectorXd> p(x.data(), static_cast<Eigen::Index>(x.size()));
  LikelihoodPoint point;
  std::string message;
  if (!o.likelihood->Evaluate(p, false, &point, &message)) return Objective::kFailed;
  AddPriors(*o.priors, p, false, &point);
  if (!std::isfinite(point.cost)) return Objective::kFailed;
  if (point.cost < o.best) {
    o.best = point.cost;
    o.best_point = p;
  }
  return point.cost;
}

}  // namespace

StartSearchResult SearchStart(Likelihood& likelihood, const Eigen::VectorXd& start,
                              const Eigen::VectorXd& lower, const Eigen::VectorXd& upper,
                              const std::vector<VariablePrior>& priors,
                              const StartSearchOptions& options) {
  StartSearchResult result;
  result.ran = true;
  const int n = static_cast<int>(start.size());
  if (n == 0) {
    result.message = "no free variables";
    return result;
  }
  std::vector<double> lo(n), hi(n), x(n);
  for (int j = 0; j < n; ++j) {
    const double width = options.box_half_width * std::max(std::abs(start[j]), 1.0);
    lo[j] = std::isfinite(lower[j]) ? lower[j] : start[j] - width;
    hi[j] = std::isfinite(upper[j]) ? upper[j] : start[j] + width;
    x[j] = std::min(std::max(start[j], lo[j]), hi[j]);
  }
  Objective objective;
  objective.likelihood = &likelihood;
  objective.priors = &priors;
  std::vector<double> unused;
  Cost(x, unused, &objective);  // the start itself
  try {
    internal::NloptOptimizer global(NLOPT_GN_DIRECT_L, static_cast<unsigned>(n));
    global.SetLowerBounds(lo);
    global.SetUpperBounds(hi);
    global.SetMinObjective(Cost, &objective);
    global.SetMaxEvaluations(options.max_evaluations);
    double value = 0.0;
    std::vector<double> g = x;
    global.Optimize(g, value);
  } catch (const std::exception& e) {
    result.message = std::string("global stage stopped: ") + e.what() + "; ";
  }
  if (std::isfinite(objective.best)) {
    try {
      internal::NloptOptimizer local(NLOPT_LN_BOBYQA, static_cast<unsigned>(n));
      local.SetLowerBounds(lo);
      local.SetUpperBounds(hi);
      local.SetMinObjective(Cost, &objective);
      local.SetMaxEvaluations(options.max_evaluations);
      local.SetRelativeStepTolerance(1e-6);
      std::vector<double> l(objective.best_point.data(), objective.best_point.data() + n);
      double value = 0.0;
      local.Optimize(l, value);
    } catch (const std::exception& e) {
      result.message += std::string("local stage stopped: ") + e.what() + "; ";
    }
  }
  result.evaluations = objective.evaluations;
  result.found = std::isfinite(objective.best);
  if (result.found) {
    result.point = objective.best_point;
    result.cost = objective.best;
    result.message += "best cost " + std::to_string(objective.best) + " after " +
                      std::to_string(objective.evaluations) + " evaluations";
  } else {
    result.point = start;
    result.message += "no point of the box could be evaluated in " +
                      std::to_string(objective.evaluations) + " evaluations";
  }
  return result;
}

}  // namespace mlid
