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
#include "mlid/gauss_newton.h"
#include "mlid/model.h"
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
  // With at least this many variables not at a bound, the covariance comes from the
  // sparse Cholesky factorisation when that is certain to equal the dense inverse
  // (sparse_solve.h, SparseInformationInverse); 0: always the dense inverse. The
  // estimators pass GaussNewtonOptions::sparse_threshold, the step's own rule.
  int sparse_threshold = 0;
  double correlation_warning = 0.9;
  // Whether the warning of an undeterminable direction names the information matrix's
  // rank (output error does).
  bool rank_in_direction_warning = false;
  // The table row of variable v.
  std::function<ParameterEstimate&(int v)> estimate_for;
};

// The optimiser's verdict in the summary: termination, message, iterations, start and
// final cost, and the iteration log.
void RecordOptimizerRun(const GaussNewtonSummary& run, EstimationSummary* out);

// Cramér-Rao bounds: variables at an active bound are held (warned, no σ); the others'
// information is inverted with rank truncation in the scaled space (statistics.h); a
// variable with a component ≥ 0.1 in a dropped direction is unidentifiable (no σ).
// Fills information_size, covariance (rows and columns of held and unidentifiable
// variables zero), information_rank, dropped_directions, correlation, high_correlations,
// the rows' σ and flags, and appends the warnings in that order. False when the
// information could not be inverted (the covariance is then zero).
bool AddCramerRaoBounds(const CramerRaoInputs& in, EstimationSummary* out);

// What deleted samples (Segment::output_used) cost: `present` is the information matrix
// at the solution as if every deleted sample had been measured (over the same variables
// as estimate_for, priors included). Each row not at a bound gets its
// sigma_without_deletion from the rank-truncated inverse of `present`; one warning names
// the parameters whose σ the deletion raised by half or more, another those it left
// unidentifiable. Call after AddCramerRaoBounds.
void ReportDeletionCost(const Eigen::MatrixXd& present, double rank_threshold,
                        const std::function<ParameterEstimate&(int v)>& estimate_for,
                        EstimationSummary* out);

// Fit figures per output (statistics.h, ComputeOutputFit) over all segments: measured
// z of the segments against `outputs` (per segment ny × N); and per segment and output
// (ComputeSegmentFit) in units of σ_i = √R_ii of out->noise_covariance, which the caller
// sets first (with out->noise_covariance_source). Deleted samples are left out of both.
void AddOutputFit(const std::vector<Segment>& segments, const std::vector<Eigen::MatrixXd>& outputs,
                  const std::vector<std::string>& output_names, int max_lag,
                  EstimationSummary* out);

// The warnings MakeSegment left in the segments (Segment::warnings: a channel without a
// unit where the model declares one), then named warnings on records that are
// implausible as flight records: a time step above
// 10 s or below 10 µs (a time column in milliseconds read as seconds), a measured output
// or input constant to the last digit over a whole segment (a dead channel), an angle of
// attack or sideslip channel ("alpha", "beta", "aoa", "aos") above 1 rad in magnitude over
// a whole segment (degrees labelled as radians). Estimators call it first, so that the
// warnings stand beside whatever the run comes to.
void AddRecordPlausibilityWarnings(const std::vector<Segment>& segments,
                                   const ModelSignature& signature, EstimationSummary* out);

// Output error's warnings on coloured residuals: the outputs whose residual lag-1
// autocorrelation exceeds 0.9 (white residuals give about 0), with what it means and what
// fits such a record; and, when a corrected σ (Morelli-Klein) exceeds twice its
// Cramér-Rao σ, which of the two to quote. Call after AddOutputFit.
void AddColouredResidualWarnings(EstimationSummary* out);

// Why a point where a convergence rule was met is not an estimate, or "": the
// information has rank at most half of the n free variables (the data determine almost
// nothing there, e.g. a simulation diverged from unstable start values), or the cost or
// det R (NaN when R is not estimated) is not finite.
std::string FalseConvergenceReason(int rank, int n, double cost, double noise_determinant);

// The verdict on a summary whose optimiser met a convergence rule: with a
// FalseConvergenceReason, when there are no more data (samples × outputs) than free
// variables, or when no output is fitted better than by its mean (R² < 0 on every output), the
// termination becomes TerminationType::kFalseConvergence and the message says why and what to try.
// Call after AddCramerRaoBounds and AddOutputFit.
void JudgeConvergence(EstimationSummary* out);

}  // namespace mlid

#endif  // MLID_SUMMARY_BUILDER_H_
