// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_REPORT_RUN_REPORTS_H_
#define MLID_REPORT_RUN_REPORTS_H_

#include <string>
#include <vector>

#include "mlid/aerodb/aero_database.h"
#include "mlid/estimation.h"
#include "mlid/extended_kalman.h"
#include "mlid/report.h"
#include "mlid/segment.h"

namespace mlid {
namespace report {

/// The report of each run (`--report PATH.html` on `mlid estimate`, `predict`, `smooth`
/// and `aerodb`; docs/report.md): builders of a report::Document from the library's
/// result types. Each whole-report builder is made of the section builders below, which
/// another command's report reuses (the gap diagnosis: the estimate, fit and record
/// sections of its derivative fit, its own sections beside them).
///
/// Plot ids are fixed, so that the browser test (and a reader's script) can find them;
/// s, i, j, d and v count from 0:
///   seg<s>-out<i>-fit         measured and model output i of segment s (2 series)
///   seg<s>-out<i>-residual    residual (innovation) with the ±2σ band, σ = √R_ii (2)
///   seg<s>-out<i>-acf         residual autocorrelation, lags 0 … AutocorrelationLags(N),
///                             with the ±1.96/√N whiteness band (2)
///   seg<s>-out<i>-normalised  normalised innovation with ±2 (filter error, 2)
///   seg<s>-in<j>              input j of segment s (1)
///   iter-cost, iter-detr, iter-step, iter-halvings   the iteration history (1 each,
///                             one point per IterationRecord; iter-detr only where det R
///                             is known)
///   seg<s>-state<j>           smoothed state j with its ±σ band (mlid smooth, 1)
///   seg<s>-out<i>-innovation  innovation with ±2√B_ii (mlid smooth, 2)
///   seg<s>-nis                normalised innovation squared and its mean (mlid smooth, 2)
///   der<d>-var<v>             derivative d against grid variable v, ±σ bars (aerodb)

/// What a builder is told about the run besides its result.
struct RunInfo {
  /// Report title ("mlid estimate: HFB-320 example").
  std::string title;
  /// Lines under the title (command line, files, version, time).
  std::vector<std::string> lines;
  /// Names and units of the model's inputs (nu each, units "" where unknown): the
  /// segments hold only their values.
  std::vector<std::string> input_names;
  std::vector<std::string> input_units;
  /// Notes of the caller, shown among the status lines (a prediction's noise reference).
  std::vector<std::string> notes;
};

/// Most lags of a residual autocorrelation plot.
constexpr int kMaxAutocorrelationLag = 50;
/// Lags shown for N used samples: min(kMaxAutocorrelationLag, N − 1), at least 0.
int AutocorrelationLags(int num_samples);
/// Autocorrelation coefficients r(k)/r(0), k = 0 … max_lag, of `residuals` with their
/// mean removed, r(k) = Σ v_t v_{t+k} / N over pairs of samples both finite (a NaN marks
/// a deleted sample); NaN for all lags when r(0) is 0 or no sample is finite.
std::vector<double> Autocorrelation(const std::vector<double>& residuals, int max_lag);

/// Whether the report quotes the corrected σ rather than the Cramér-Rao σ: exactly when
/// the summary says so (its coloured-residual warning "quote the corrected sigma", given
/// when some corrected σ exceeds twice its Cramér-Rao σ; src/summary_builder.cc).
bool QuoteCorrectedSigma(const EstimationSummary& summary);

/// The status lines of a run, in this order: "did not converge" (an error, first, with
/// the termination and its message) or "converged"; each warning of the summary; the
/// deleted samples; the flagged segment_fit cells; the dropped directions; the notes.
std::vector<Paragraph> EstimationStatus(const EstimationSummary& summary, const RunInfo& info);

/// "Estimates": the parameter table (value, unit, start, Cramér-Rao σ, corrected σ, the
/// σ to quote marked, σ in %, flags), the initial-state table, a line saying which σ is
/// quoted and why, the correlation heat map of the free variables, the dropped
/// (unidentifiable) directions, and the noise covariance R with σ_i = √R_ii.
Section EstimateSection(const EstimationSummary& summary);
/// "Fit": per output (RMS, Theil U, R², lag-1 autocorrelation, fraction outside the
/// whiteness band) and per segment and output (SegmentFit, flagged cells marked).
Section FitSection(const EstimationSummary& summary);
/// "Iterations": the log as a table (cost, det R, relative change, halvings, LM λ,
/// relative step, step/σ, active bounds) and the plots iter-cost, iter-detr, iter-step,
/// iter-halvings.
/// A prediction (no log) gets a line saying so.
Section IterationSection(const EstimationSummary& summary);
/// "Deleted samples": EstimationSummary::deletions as a table ("none" when empty).
Section DeletionSection(const EstimationSummary& summary);
/// "Record <name>": segment `s`'s initial state (estimated or held), then per output the
/// fit, residual, autocorrelation (and, for the steady-state filter, normalised
/// innovation) plots, then the inputs. Throws std::invalid_argument when the segment and
/// the summary's model outputs disagree in size.
Section RecordSection(const EstimationSummary& summary, const Segment& segment, int s,
                      const RunInfo& info);

/// The report of `mlid estimate` and `mlid predict`: status, EstimateSection,
/// FitSection, IterationSection, DeletionSection, then one RecordSection per segment.
/// `segments` are the ones the summary was computed on, in its order.
Document EstimationReport(const EstimationSummary& summary, const std::vector<Segment>& segments,
                          const RunInfo& info);

/// Names and units of what `mlid smooth` reconstructs.
struct SmootherNames {
  std::vector<std::string> states;        ///< nx
  std::vector<std::string> state_units;   ///< nx, "" where unknown
  std::vector<std::string> outputs;       ///< ny
  std::vector<std::string> output_units;  ///< ny, "" where unknown
};

/// The report of `mlid smooth`: per segment its filter's BriefReport, the smoothed
/// states x̂(k|N) with their ±σ bands (σ = √P(k|N)_jj), the innovations with
/// ±2√(B_k)_ii, the normalised innovations ν_i/√(B_k)_ii with ±2, and the normalised
/// innovation squared against its mean. A segment whose filter failed gets its message
/// as an error at the top and in its section, and no plots. `results[s]` belongs to
/// `segments[s]`.
Document SmootherReport(const std::vector<Segment>& segments,
                        const std::vector<ExtendedKalmanResult>& results,
                        const SmootherNames& names, const RunInfo& info);

/// The report of `mlid aerodb`: the brief report, the flags (filled cells and jumps,
/// prominently), the table of cells (grid point, status, iterations, failure), and per
/// derivative one plot against each grid variable with more than one breakpoint (one
/// series per combination of the other variables' breakpoints, ±σ bars; a "filled"
/// marker series when cells were filled and a "jump" marker series when the derivative
/// has jump flags).
Document AeroDatabaseReport(const AeroDatabaseSummary& summary, const RunInfo& info);

}  // namespace report
}  // namespace mlid

#endif  // MLID_REPORT_RUN_REPORTS_H_
