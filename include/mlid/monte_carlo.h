// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_MONTE_CARLO_H_
#define MLID_MONTE_CARLO_H_

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "mlid/batch.h"
#include "mlid/case_file.h"
#include "mlid/estimation.h"
#include "mlid/model.h"
#include "mlid/output_error.h"
#include "mlid/parameters.h"
#include "mlid/segment.h"

namespace mlid {

/// What a seeded Monte Carlo study of the output-error estimator simulates and estimates
/// (`mlid montecarlo`, docs/montecarlo.md). Each seed s simulates every segment at the true
/// parameters and initial states, adds Gaussian measurement noise, and estimates from the
/// start values: the scatter of the estimates over the seeds is then compared with the
/// Cramér-Rao bounds the estimator reports (Jategaonkar 2015, § 4.19; Morelli & Klein
/// 2016, § 6.6).
struct MonteCarloProblem {
  /// The case (or study) name, for the report.
  std::string name;
  /// The estimation model; shared by every thread (immutable).
  std::shared_ptr<const Model> model;
  /// Start of every estimation: values, free flags, bounds and priors. Its free model
  /// parameters are the ones the study reports.
  ParameterSet start;
  /// True θ, one entry per model parameter in signature order [SI].
  Eigen::VectorXd truth;
  /// The segments: their time axes, inputs, constants, output masks (deleted samples stay
  /// deleted) and initial states, which are the true x0 (and the start of a free one).
  /// Their measurements are replaced by each seed's simulation.
  std::vector<Segment> segments;
  /// σ of the white measurement noise per model output [SI] (ny entries, ≥ 0).
  Eigen::VectorXd noise_std_dev;
  /// τ of a first-order colouring filter of the noise [s] (simulation.h
  /// MeasurementNoise); 0 = white.
  double noise_time_constant_s = 0.0;
  /// Options of every estimation (callbacks are not called).
  OutputErrorOptions options;
  /// Where the truth and the noise came from, as the report says it ("the case's start
  /// values", "result fit.json", "√diag R of result fit.json", ...).
  std::string truth_source;
  std::string noise_source;
};

/// The problem of `mlid montecarlo CASE [--parameters RESULT]` (output-error cases only):
///  - truth: the result file's parameter values (and its initial states of the segments
///    it names by name) when `result_path` is given, else the case's start values;
///  - noise: σ_i = √R_ii of the result file's noise covariance (matched by output name),
///    else the RMS over the used samples of the case's measured records minus the
///    simulation at the truth (the maximum-likelihood R at the truth);
///  - start: the case's parameter set (its given values; `[options] start =
///    "equation-error"` is not run per seed).
/// Throws InputError for a filter-error case, a result parameter or output the model does
/// not have, a result without noise covariance, or a simulation at the truth that fails.
MonteCarloProblem MonteCarloProblemFromCase(const CaseDefinition& c,
                                            const std::string& result_path = "");

/// Options of RunMonteCarlo.
struct MonteCarloOptions {
  /// Number of seeds N; ≥ 2 (the sample standard deviation needs two).
  int num_seeds = 100;
  /// Seeds first_seed … first_seed + N − 1.
  std::uint64_t first_seed = 1;
  /// Worker threads per MPI rank (batch.h); 0 = all cores. The results do not depend on
  /// it, nor on the number of ranks.
  int num_threads = 0;
  /// k of the coverage: the fraction of converged seeds with |θ̂ − θ| ≤ k σ̂ (σ̂ the seed's
  /// own Cramér-Rao σ); > 0. k = 2 has the nominal coverage erf(2/√2) = 95.45 %.
  double coverage_sigma_multiple = 2.0;
  /// Called on rank 0 once per finished seed; empty: silent.
  std::function<void(const BatchProgress&)> progress;

  /// False, with a message naming the field, for N < 2 or k ≤ 0 or a negative thread count.
  bool IsValid(std::string* error) const;
};

/// One seed's estimate of the studied (free model) parameters.
struct MonteCarloRun {
  std::uint64_t seed = 0;
  /// Converged, and every studied parameter has a finite value and Cramér-Rao σ.
  bool converged = false;
  /// Why not (the termination and its message, or the exception's), "" when converged.
  std::string message;
  int iterations = 0;
  /// Per studied parameter [SI]; NaN where the seed gave none.
  Eigen::VectorXd value, cramer_rao_sigma, corrected_sigma;
};

/// The statistics of one parameter over the N_c converged seeds.
struct MonteCarloParameter {
  std::string name;
  /// The parameter's unit (units.h notation; "" when the model gives none).
  std::string unit;
  double truth = 0.0;
  /// θ̄ = Σ θ̂_s / N_c.
  double mean = 0.0;
  /// θ̄ − θ.
  double bias = 0.0;
  /// (θ̄ − θ) / (s / √N_c): standard normal for an unbiased estimator.
  double bias_score = 0.0;
  /// Mean of the seeds' Cramér-Rao σ̂.
  double mean_sigma = 0.0;
  /// Empirical standard deviation s = √(Σ (θ̂_s − θ̄)² / (N_c − 1)).
  double std_dev = 0.0;
  /// s / mean σ̂: 1 when the bounds describe the scatter (±1/√(2 N_c) sampling error).
  double ratio = 0.0;
  /// Fraction of the converged seeds with |θ̂_s − θ| ≤ k σ̂_s.
  double coverage = 0.0;
};

/// Statistics of the given runs (only those with converged set), one per name.
/// `truth` has one entry per name. With fewer than two converged runs the spread
/// statistics are NaN.
std::vector<MonteCarloParameter> SummariseMonteCarloRuns(const std::vector<std::string>& names,
                                                         const Eigen::VectorXd& truth,
                                                         const std::vector<MonteCarloRun>& runs,
                                                         double coverage_sigma_multiple);

/// What RunMonteCarlo returns (on every MPI rank; the same on every rank).
struct MonteCarloSummary {
  std::string name;
  std::string truth_source, noise_source;
  /// Model output names and the σ of their simulated noise [SI].
  std::vector<std::string> outputs;
  Eigen::VectorXd noise_std_dev;
  double noise_time_constant_s = 0.0;
  std::uint64_t first_seed = 1;
  int num_seeds = 0;
  double coverage_sigma_multiple = 2.0;
  /// Per studied parameter, in model order.
  std::vector<MonteCarloParameter> parameters;
  /// Every seed in seed order, converged or not.
  std::vector<MonteCarloRun> runs;
  /// Seeds that converged / did not (these are never left out silently: the report and
  /// the JSON list them).
  int num_converged = 0;
  int num_failed = 0;
  /// Threads per rank, MPI ranks and wall time (reports only; not in the JSON, which is
  /// byte-identical whatever they are).
  int num_threads = 1;
  int num_ranks = 1;
  double wall_time_s = 0.0;

  /// One line: seeds, converged, threads × ranks, wall time.
  std::string BriefReport() const;
  /// The table: per parameter truth, mean, bias, bias score, mean σ, s, s/σ, coverage.
  std::string Table() const;
  /// BriefReport, truth and noise sources, the table and the non-converged seeds.
  std::string FullReport() const;
};

/// Simulates seed `seed` and estimates it: each segment k gets the simulation at the
/// truth plus noise from std::mt19937_64 seeded with seed + k · 0x9E3779B97F4A7C15
/// (SimulateRecord's noise; segment 0 uses `seed` itself), then EstimateOutputError from
/// problem.start. `noisy_segments` (optional) receives the simulated segments. Throws
/// InputError when a simulation fails.
EstimationSummary EstimateMonteCarloSeed(const MonteCarloProblem& problem, std::uint64_t seed,
                                         std::vector<Segment>* noisy_segments = nullptr);

/// Runs the seeds with RunBatch (batch.h: threads, and MPI ranks under mpirun) and
/// summarises them. A seed that throws or does not converge counts as failed, with its
/// message. Throws InputError for invalid options or problem (sizes, no free parameter).
MonteCarloSummary RunMonteCarlo(const MonteCarloProblem& problem, const MonteCarloOptions& options);

/// The study as JSON (schema "mlid-montecarlo/1", docs/montecarlo.md): the problem's
/// sources and noise, the seeds, the per-parameter statistics and every run. Numbers
/// round-trip exactly; no timing or rank count, so the file is the same for any run.
std::string MonteCarloJson(const MonteCarloSummary& summary);
/// Writes MonteCarloJson; throws InputError when the file cannot be written.
void WriteMonteCarloJson(const std::string& path, const MonteCarloSummary& summary);

}  // namespace mlid

#endif  // MLID_MONTE_CARLO_H_
