// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_GAP_H_
#define MLID_GAP_H_

#include <Eigen/Core>
#include <string>
#include <vector>

#include "mlid/case_file.h"
#include "mlid/statistics.h"

namespace mlid {

/// What a flight record of a gap diagnosis is for (docs/gap.md).
enum class GapRole {
  /// Used to find and fit the effect: the noise level, the derivative fit and every
  /// candidate's fit.
  kIdentify,
  /// Kept out of every fit; only shows whether the gap shrinks.
  kProof,
};
/// "identify", "proof".
const char* ToString(GapRole role);

/// Options of DiagnoseGap.
struct GapOptions {
  /// A candidate is favoured when ΔBIC = BIC_candidate − BIC_simulator < −bic_margin [-],
  /// (0, ∞); 10 is "very strong" evidence on the Kass-Raftery scale.
  double bic_margin = 10.0;
  /// A derivative identified on the identify records differs from the simulator's when
  /// |Δ|/σ exceeds this [-], (0, ∞).
  double derivative_z_limit = 3.0;
  /// The inputs that get a time_delay and an actuator_lag candidate; empty: the model's
  /// inputs named de, da, dr, df or throttle.
  std::vector<std::string> controls;
  /// Which kinds of candidate the catalogue holds.
  bool time_delay = true;
  bool actuator_lag = true;
  bool sensor_bias = true;
  bool derivative = true;

  /// False, with a message naming the field, when bic_margin or derivative_z_limit is not
  /// positive and finite or a control name is empty.
  bool IsValid(std::string* error) const;
};

/// One parameter of a candidate, at its estimate.
struct GapParameter {
  std::string name;
  double value = 0.0;
  /// Cramér-Rao σ of the estimate (NaN when the fit gives none).
  double std_dev = 0.0;
};

/// One candidate effect: a parametrised term added to the simulator, fitted by output
/// error on the identify records with the simulator's derivatives held (docs/gap.md).
struct GapCandidate {
  /// "time_delay", "actuator_lag", "sensor_bias" or "derivative".
  std::string effect;
  /// The control input (time_delay, actuator_lag), the output channel (sensor_bias) or
  /// the derivative's name (derivative).
  std::string target;
  std::vector<GapParameter> parameters;
  /// J, the negative log-likelihood (7) of docs/estimator.md at the candidate's fit.
  double cost = 0.0;
  /// Likelihood-ratio statistic 2 (J_simulator − J_candidate) [-] (χ² with k degrees of
  /// freedom when the candidate is not there).
  double score = 0.0;
  /// BIC_candidate − BIC_simulator = −score + k ln N [-]; negative favours the candidate.
  double delta_bic = 0.0;
  /// Gap figure on the proof records with the candidate in the simulator [-].
  double proof_gap = 0.0;
  /// Per proof record and channel figures with the candidate in the simulator.
  std::vector<SegmentFit> proof_fit;
  bool converged = false;
  bool accepted = false;
  /// Why a fit failed, or empty.
  std::string message;
};

/// A derivative of the simulator against the one identified on the identify records.
struct GapDerivative {
  std::string name;
  double simulator = 0.0;
  double identified = 0.0;
  /// Cramér-Rao σ of the identified value.
  double sigma = 0.0;
  /// (identified − simulator) / σ [-].
  double z = 0.0;
  bool differs = false;
};

/// The result of DiagnoseGap.
struct GapSummary {
  std::vector<std::string> segment_names;
  std::vector<GapRole> roles;
  std::vector<std::string> output_names;
  /// The noise standard deviation σ_i of each output [output unit, SI]: the smallest
  /// √R̂_ii over the output-error fits on the identify records (the simulator held, its
  /// derivatives free, every converged candidate), the channel's best explanation; a fit
  /// that lacks the effect puts it into its R̂ (docs/gap.md, "The noise level").
  Eigen::VectorXd noise_sigma;
  /// The simulator flown with its parameters held on every record, per record and
  /// channel, in units of noise_sigma (FitNoiseReference::kIdentification).
  std::vector<SegmentFit> simulator_fit;
  /// The derivatives freed in the derivative fit, in model order.
  std::vector<GapDerivative> derivatives;
  bool derivative_fit_converged = false;
  /// J of the simulator on the identify records (parameters held), and N·ny, the count
  /// of the residuals the fits use.
  double simulator_cost = 0.0;
  int num_data = 0;
  /// Ranked: accepted first, then by ΔBIC ascending.
  std::vector<GapCandidate> candidates;
  /// Indices into candidates of the accepted ones (at most one in this slice).
  std::vector<int> accepted;
  /// "effect", "derivative", "none" or "unexplained".
  std::string verdict;
  /// Gap figure G = mean over proof cells of (RMS/σ)² − 1, before (the simulator) and
  /// after (with the accepted candidate; = before when none is accepted).
  double gap_before = 0.0;
  double gap_after = 0.0;
  /// G above this is significant: max(0.1, 5 √(2 / N̄)), N̄ the mean samples per proof cell.
  double gap_limit = 0.0;
  bool gap_significant = false;
  std::vector<SegmentFit> proof_before;
  std::vector<SegmentFit> proof_after;

  /// A few lines: the verdict, the gap before and after, the best candidates.
  std::string BriefReport() const;
  /// Everything above as text.
  std::string FullReport() const;
};

/// Diagnoses the gap between the simulator (the case's model at its parameter values:
/// the case must be an output-error case) and the case's records, segment s having the
/// role roles[s] (one per segment, at least one identify and one proof). Throws
/// InputError on bad roles or options; a failed fit is reported in its candidate.
///
/// Each candidate adds k = 1 parameter and is fitted on the identify records with the
/// simulator's parameters held; with J the negative log-likelihood (final_cost) and n the
/// residuals used, score = 2 (J_simulator − J) and ΔBIC = −score + k ln n (docs/gap.md,
/// G-1, G-2). The best-ranked candidate with ΔBIC < −bic_margin whose proof gap figure
/// falls below gap_before − ½ gap_limit is accepted.
GapSummary DiagnoseGap(const CaseDefinition& simulator, const std::vector<GapRole>& roles,
                       const GapOptions& options = {});

/// A gap file (docs/gap.md) as read.
struct GapFile {
  std::string path;
  CaseDefinition simulator;
  std::vector<GapRole> roles;
  GapOptions options;
};

/// Reads a gap file; errors name file:line:column and the key.
GapFile LoadGapFile(const std::string& path);
GapFile ParseGapText(const std::string& text, const std::string& source_name,
                     const std::string& base_directory);

/// gap.json (docs/gap.md): candidates, accepted, verdict, gap {before, after}, and the
/// simulator's per-record figures and derivatives.
std::string GapJson(const GapSummary& summary);

}  // namespace mlid

#endif  // MLID_GAP_H_
