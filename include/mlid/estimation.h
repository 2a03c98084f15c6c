// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_ESTIMATION_H_
#define MLID_ESTIMATION_H_

#include <Eigen/Core>
#include <iosfwd>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "mlid/gauss_newton.h"
#include "mlid/segment.h"
#include "mlid/statistics.h"

namespace mlid {

/// One estimated (or held) quantity: a model parameter or an initial-state element.
struct ParameterEstimate {
  enum class Kind { kParameter, kInitialState };
  Kind kind = Kind::kParameter;
  /// Parameter name, or the state name for an initial state.
  std::string name;
  /// Segment name for an initial state; empty for a model parameter.
  std::string segment;
  double start_value = 0.0;
  double value = 0.0;
  /// False: held at its start value.
  bool free = false;
  double lower = -std::numeric_limits<double>::infinity();
  double upper = std::numeric_limits<double>::infinity();
  /// Cramér-Rao standard deviation √(M⁻¹)_jj; NaN when the parameter is fixed, at an
  /// active bound, or lies in a direction the data cannot determine.
  double cramer_rao_sigma = std::numeric_limits<double>::quiet_NaN();
  /// The σ corrected for coloured residuals (Morelli & Klein); NaN as above or when
  /// the correction was not computed.
  double corrected_sigma = std::numeric_limits<double>::quiet_NaN();
  /// With deleted samples (failed channels, missing samples, wild points): the
  /// Cramér-Rao σ at the same estimate had those samples been measured, the cost of the
  /// deletion; NaN without deletions.
  double sigma_without_deletion = std::numeric_limits<double>::quiet_NaN();
  /// Held at a bound at the solution (its σ is not reported).
  bool at_bound = false;
  /// Has a weight ≥ 0.1 in a dropped (unidentifiable) direction of the information
  /// matrix (its σ is not reported).
  bool unidentifiable = false;
  /// |correlation| > 0.9 with at least one other free variable.
  bool highly_correlated = false;
  /// The unit of `value` ("1/s^2"; Parameter::unit, or the state's declared unit for an
  /// initial state); "" when unknown. Reports print it; no value is converted.
  std::string unit;
  /// A term of the instrument model (Parameter::instrument), kept apart from the
  /// aerodynamic derivatives in reports, the result JSON and the derivative-set link.
  bool instrument = false;
  /// The label used in reports: "CL_alpha" or "x0[segment].alpha".
  std::string label() const;
};

/// The estimator behind a summary. Code compares it as this enumeration; its text is
/// written only by ToString, at the edges (reports, the result file's "method").
enum class EstimationKind {
  kOutputError,  ///< EstimateOutputError (output_error.h)
  kFilterError,  ///< EstimateFilterError, every filter (filter_error.h)
  kPrediction,   ///< PredictOutputError: no estimation, the model at given values
  /// EstimateOutputError with a non-zero OutputErrorOptions::stabilisation_gain: the
  /// stabilised output-error method (output_error.h).
  kStabilisedOutputError,
};
/// "output error", "filter error", "prediction", "stabilised output error".
const char* ToString(EstimationKind kind);
/// The kind whose ToString is `text`; nullopt for any other text.
std::optional<EstimationKind> ParseEstimationKind(const std::string& text);

/// Writes ToString(kind) (test failures print it).
std::ostream& operator<<(std::ostream& out, EstimationKind kind);

/// How EstimationSummary::noise_covariance was obtained, which also says what it is: the
/// measurement-noise covariance, or the steady-state filter's innovation covariance.
enum class NoiseCovarianceSource {
  /// Output error (and prediction) with R re-estimated from the residuals at the
  /// solution, diagonal or full (OutputErrorOptions::noise, relaxation).
  kRelaxed,
  /// Output error (and prediction) with R held at OutputErrorOptions::noise_covariance
  /// (NoiseCovariance::kGiven).
  kGiven,
  /// Filter error with the extended or the discrete steady-state filter: R = diag(σ_i²)
  /// with the σ_i estimated (or held) beside the parameters as the ln_sigma[output] rows.
  kEstimatedLogSigma,
  /// Filter error with the steady-state filter of ml_fem2: the innovation covariance
  /// R = C P Cᵀ + R_measurement of the filter, relaxed from the innovations.
  kRelaxedInnovation,
};

/// The result of an estimation run (output error, filter error or a prediction): why it
/// stopped, the iterations, the estimates with Cramér-Rao bounds, correlations, the
/// noise covariance, fit figures and the model's time histories.
struct EstimationSummary {
  /// Which estimator produced it (its text: ToString(EstimationKind)).
  EstimationKind method = EstimationKind::kOutputError;
  TerminationType termination = TerminationType::kMaxIterations;
  /// Why it stopped, in words.
  std::string message;
  bool converged() const { return termination == TerminationType::kConverged; }

  int iterations = 0;
  double initial_cost = 0.0;
  double final_cost = 0.0;
  std::vector<IterationRecord> log;

  /// All model parameters in model order (fixed ones too).
  std::vector<ParameterEstimate> parameters;
  /// Every initial-state element of every segment (fixed ones too).
  std::vector<ParameterEstimate> initial_states;

  /// Labels of the free variables, in the order of the matrices below.
  std::vector<std::string> free_labels;
  /// Cramér-Rao covariance of the free variables (rank-deficient inverse; rows and
  /// columns of variables at a bound or in an undetermined direction are zero).
  Eigen::MatrixXd covariance;
  /// The coloured-residual corrected covariance (empty when not computed).
  Eigen::MatrixXd corrected_covariance;
  /// Correlation matrix of the free variables (NaN where σ is not reported).
  Eigen::MatrixXd correlation;
  /// Information matrix at the solution (free variables, priors included).
  Eigen::MatrixXd information;
  /// Rank kept by the inverse, and the dropped directions as combinations of labels.
  int information_rank = 0;
  /// Free variables not held at a bound: the size of the inverted matrix.
  int information_size = 0;
  std::vector<std::string> dropped_directions;
  /// Pairs with |ρ| > 0.9, "CL0 / CL_V: -0.93".
  std::vector<std::string> high_correlations;

  /// Output names, and the noise covariance R (ny × ny) at the solution and its
  /// determinant: the measurement-noise covariance (relaxed, given or estimated), or the
  /// steady-state filter's innovation covariance, as noise_covariance_source says.
  std::vector<std::string> output_names;
  /// The unit of each output's measurements and model values (the model's declared
  /// units, ModelDefinition::output_units; "" where unknown). Empty when the estimator's
  /// caller gave none (LabelUnits, model_file.h, fills it and the initial states' units).
  std::vector<std::string> output_units;
  Eigen::MatrixXd noise_covariance;
  /// How noise_covariance was obtained (and whether it is R or the innovation covariance).
  NoiseCovarianceSource noise_covariance_source = NoiseCovarianceSource::kRelaxed;
  double noise_determinant = 0.0;
  /// Fit per output, over all segments.
  std::vector<OutputFit> fit;
  /// Fit per segment and output, in units of each output's noise σ_i (statistics.h),
  /// segment-major: every output of the first segment, then of the next. The estimators
  /// fill it with σ_i = √R_ii of noise_covariance (FitNoiseReference::kOwnEstimate, or
  /// kGiven with NoiseCovarianceSource::kGiven); a prediction refers it to the
  /// identification's R with ReferSegmentFitToNoise. These are the figures that locate a
  /// model's gap to a record: per manoeuvre and channel, where Theil U of the absolute
  /// signals is dominated by the large ones (V, h).
  std::vector<SegmentFit> segment_fit;
  /// Model outputs at the solution, per segment (ny × N).
  std::vector<Eigen::MatrixXd> model_outputs;
  /// Segment names and sample counts.
  std::vector<std::string> segment_names;
  /// The samples the estimator did not use (failed-channel deletion, Segment::deleted),
  /// with the name of their segment.
  struct Deletion {
    std::string segment;
    DeletedSamples samples;
  };
  std::vector<Deletion> deletions;
  int num_samples = 0;

  /// The fixed output-feedback gain K of stabilised output error (and of a prediction
  /// run with one), nx × ny [state unit per output unit, per sample]: rows named by
  /// stabilisation_states, columns by output_names. Empty for every other run.
  Eigen::MatrixXd stabilisation_gain;
  std::vector<std::string> stabilisation_states;
  /// The non-zero elements of stabilisation_gain, "K[alpha, alpha] = 0.2, K[q, q] = 0.2"
  /// ("" without a gain).
  std::string StabilisationGainText() const;

  /// Non-fatal findings: active bounds, rank deficiency, high correlations, ...
  std::vector<std::string> warnings;
  /// Wall-clock time of the run [s].
  double wall_time_s = 0.0;

  /// One paragraph: method (with the gain of stabilised output error), termination,
  /// iterations, cost, rank.
  std::string BriefReport() const;
  /// The iteration log, the estimate table (name, value, σ, σ %, corrected σ, flags),
  /// R, fit figures, dropped directions, high correlations and warnings.
  std::string FullReport() const;
  /// The iteration log only (as printed during a run).
  std::string IterationTable() const;
  /// The estimate table only.
  std::string EstimateTable() const;
  /// The segment_fit table: one line per segment and output with N, RMS [unit], RMS/σ,
  /// mean/σ and r1, a "<-" on each flagged cell (SegmentFit::flagged), a header line saying
  /// where σ comes from and what that means, and a closing line naming the flagged cells
  /// (or saying there are none). "" when segment_fit is empty.
  std::string SegmentFitTable() const;
};

/// Refers summary->segment_fit to the noise covariance of another run, `noise_covariance`
/// (ny × ny, SI) of the outputs `output_names` — a prediction's to the R its parameters
/// were identified with (a result file's "noise_covariance"), so that RMS/σ is absolute
/// instead of 1 by construction. Each output found by name gets σ_i = √R_ii and
/// FitNoiseReference::kIdentification; the others keep their σ. Returns how many of the
/// summary's outputs were found. Throws std::invalid_argument when the sizes disagree.
int ReferSegmentFitToNoise(const std::vector<std::string>& output_names,
                           const Eigen::MatrixXd& noise_covariance, EstimationSummary* summary);

/// Formats one iteration line as the CLI prints it (header when `header`).
std::string FormatIteration(const IterationRecord& record, bool header = false);

}  // namespace mlid

#endif  // MLID_ESTIMATION_H_
