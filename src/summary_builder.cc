// SPDX-License-Identifier: Apache-2.0
#include "summary_builder.h"

#include <cmath>
#include <cstdio>

#include "mlid/statistics.h"

namespace mlid {

void AppendParameterRows(const ParameterSet& set, const Eigen::VectorXd& values,
                         std::vector<ParameterEstimate>* rows) {
  for (int j = 0; j < set.size(); ++j) {
    ParameterEstimate pe;
    pe.kind = ParameterEstimate::Kind::kParameter;
    pe.name = set[j].name;
    pe.start_value = set[j].value;
    pe.value = values[j];
    pe.free = set[j].free;
    pe.lower = set[j].lower;
    pe.upper = set[j].upper;
    rows->push_back(pe);
  }
}

bool AddCramerRaoBounds(const CramerRaoInputs& in, EstimationSummary* out) {
  const Eigen::MatrixXd& information = *in.information;
  const Eigen::VectorXd& solution = *in.solution;
  const std::vector<bool>& at_bound = *in.at_bound;
  const std::vector<std::string>& labels = *in.labels;
  const int n = static_cast<int>(solution.size());
  std::vector<int> live;
  for (int v = 0; v < n; ++v) {
    if (!at_bound[v]) {
      live.push_back(v);
    } else {
      in.estimate_for(v).at_bound = true;
      out->warnings.push_back("'" + labels[v] + "' is held at its " +
                              (solution[v] <= (*in.lower)[v] ? "lower" : "upper") + " bound " +
                              std::to_string(solution[v]) + "; its σ is not reported");
    }
  }
  const int m = static_cast<int>(live.size());
  out->information_size = m;
  Eigen::MatrixXd reduced(m, m);
  for (int a = 0; a < m; ++a) {
    for (int b = 0; b < m; ++b) reduced(a, b) = information(live[a], live[b]);
  }
  const InformationInverse inverse = InvertInformation(reduced, in.rank_threshold);
  out->covariance = Eigen::MatrixXd::Zero(n, n);
  std::vector<std::string> live_labels;
  for (int v : live) live_labels.push_back(labels[v]);
  if (!inverse.ok) {
    out->warnings.push_back("information matrix could not be inverted: " + inverse.message);
  } else {
    for (int a = 0; a < m; ++a) {
      for (int b = 0; b < m; ++b) out->covariance(live[a], live[b]) = inverse.covariance(a, b);
    }
    out->information_rank = inverse.rank;
    std::vector<bool> unidentifiable(n, false);
    for (const Eigen::VectorXd& d : inverse.dropped_directions) {
      const std::string text = DescribeDirection(d, live_labels);
      out->dropped_directions.push_back(text);
      std::string warning = "the data cannot determine the direction " + text;
      if (in.rank_in_direction_warning) {
        warning += " (information matrix rank " + std::to_string(inverse.rank) + " of " +
                   std::to_string(m) + ")";
      }
      out->warnings.push_back(warning);
      for (int a = 0; a < m; ++a) {
        if (std::abs(d[a]) >= 0.1) unidentifiable[live[a]] = true;
      }
    }
    for (int v : live) {
      ParameterEstimate& e = in.estimate_for(v);
      if (unidentifiable[v]) {
        e.unidentifiable = true;
      } else {
        e.cramer_rao_sigma = std::sqrt(out->covariance(v, v));
      }
    }
  }
  for (int v = 0; v < n; ++v) {
    if (at_bound[v] || in.estimate_for(v).unidentifiable) {
      out->covariance.row(v).setZero();
      out->covariance.col(v).setZero();
    }
  }
  out->correlation = CorrelationFromCovariance(out->covariance);
  for (int a = 0; a < n; ++a) {
    for (int b = a + 1; b < n; ++b) {
      const double rho = out->correlation(a, b);
      if (std::isfinite(rho) && std::abs(rho) > in.correlation_warning) {
        in.estimate_for(a).highly_correlated = true;
        in.estimate_for(b).highly_correlated = true;
        char buffer[32];
        std::snprintf(buffer, sizeof(buffer), "%.3f", rho);
        out->high_correlations.push_back(labels[a] + " / " + labels[b] + ": " + buffer);
      }
    }
  }
  return inverse.ok;
}

void AddOutputFit(const std::vector<Segment>& segments, const std::vector<Eigen::MatrixXd>& outputs,
                  const std::vector<std::string>& output_names, int max_lag,
                  EstimationSummary* out) {
  for (size_t i = 0; i < output_names.size(); ++i) {
    const Eigen::Index row = static_cast<Eigen::Index>(i);
    std::vector<Eigen::VectorXd> measured, modelled;
    for (size_t s = 0; s < segments.size(); ++s) {
      measured.push_back(segments[s].measurements.row(row).transpose());
      modelled.push_back(outputs[s].row(row).transpose());
    }
    out->fit.push_back(ComputeOutputFit(output_names[i], measured, modelled, max_lag));
  }
}

}  // namespace mlid
