// SPDX-License-Identifier: Apache-2.0
// The parts of an EstimationSummary that every estimator assembles the same way from its
// solution: the estimates table's parameter rows, the Cramér-Rao bounds with held and
// undeterminable variables, the correlation warnings, and the fit figures.
#ifndef MLID_SUMMARY_BUILDER_H_
#define MLID_SUMMARY_BUILDER_H_

#include <Eigen/Core>
#include <functional>
#include <string>
#include <vector>

#include "mlid/estimation.h"
#include "mlid/parameters.h"
#include "mlid/segment.h"

namespace mlid {

// One estimates-table row per entry of `set` (name, start value, free, bounds) with its
// value at the solution from `values` (one per entry), appended to *rows.
void AppendParameterRows(const ParameterSet& set, const Eigen::VectorXd& values,
                         std::vector<ParameterEstimate>* rows);

struct CramerRaoInputs {
  // The information matrix at the solution over all n variables, priors included.
  const Eigen::MatrixXd* information = nullptr;
  // The solution, its bounds and which variables the optimiser held at a bound (n each).
  const Eigen::VectorXd* solution = nullptr;
  const Eigen::VectorXd* lower = nullptr;
  const Eigen::VectorXd* upper = nullptr;
  const std::vector<bool>* at_bound = nullptr;
  const std::vector<std::string>* labels = nullptr;
  double rank_threshold = 1e-10;
  double correlation_warning = 0.9;
  // Whether the warning of an undeterminable direction names the information matrix's
  // rank (output error does).
  bool rank_in_direction_warning = false;
  // The table row of variable v.
  std::function<ParameterEstimate&(int v)> estimate_for;
};

// Cramér-Rao bounds: variables at an active bound are held (warned, no σ); the others'
// information is inverted with rank truncation in the scaled space (statistics.h); a
// variable with a component ≥ 0.1 in a dropped direction is unidentifiable (no σ).
// Fills information_size, covariance (rows and columns of held and unidentifiable
// variables zero), information_rank, dropped_directions, correlation, high_correlations,
// the rows' σ and flags, and appends the warnings in that order. False when the
// information could not be inverted (the covariance is then zero).
bool AddCramerRaoBounds(const CramerRaoInputs& in, EstimationSummary* out);

// Fit figures per output (statistics.h, ComputeOutputFit) over all segments: measured
// z of the segments against `outputs` (per segment ny × N).
void AddOutputFit(const std::vector<Segment>& segments, const std::vector<Eigen::MatrixXd>& outputs,
                  const std::vector<std::string>& output_names, int max_lag,
                  EstimationSummary* out);

}  // namespace mlid

#endif  // MLID_SUMMARY_BUILDER_H_
