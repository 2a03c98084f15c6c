// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_STATISTICS_H_
#define MLID_STATISTICS_H_

#include <Eigen/Core>
#include <limits>
#include <string>
#include <vector>

namespace mlid {

/// The inverse of a (possibly rank-deficient) information matrix M, computed from the
/// eigen-decomposition of the scaled matrix M̃ = D^-½ M D^-½, D = diag(M), so that the
/// rank decision does not depend on the parameters' units:
///
///   M̃ = V Λ Vᵀ,   M⁺ = D^-½ V_r Λ_r⁻¹ V_rᵀ D^-½,
///
/// keeping the eigenvalues λ_i > threshold · λ_max (r of them). The dropped
/// eigenvectors are the directions the data cannot determine (Klein & Morelli 2006,
/// §5.3 uses the same truncation on singular values). A parameter with M_jj = 0 has
/// no influence on the cost at all and is dropped by itself.
struct InformationInverse {
  /// M⁺ (n × n): the Cramér-Rao covariance bound when M is the Fisher information.
  Eigen::MatrixXd covariance;
  /// Number of kept directions.
  int rank = 0;
  /// Dropped directions as unit vectors of the scaled space (n entries each).
  std::vector<Eigen::VectorXd> dropped_directions;
  /// Eigenvalues of M̃, ascending.
  Eigen::VectorXd scaled_eigenvalues;
  /// False when M is not finite, not symmetric or has a negative diagonal.
  bool ok = true;
  std::string message;
};

/// Inverts an information matrix as described above. `relative_threshold` in (0, 1).
InformationInverse InvertInformation(const Eigen::MatrixXd& information, double relative_threshold);

/// Writes a direction as a combination of names, largest weights first, omitting
/// weights below 0.05: "0.707 Cm_q + 0.707 Cm_adot".
std::string DescribeDirection(const Eigen::VectorXd& direction,
                              const std::vector<std::string>& names);

/// Correlation matrix ρ_ij = P_ij / √(P_ii P_jj); rows/columns with P_ii ≤ 0 or NaN
/// get NaN off the diagonal and 1 on it.
Eigen::MatrixXd CorrelationFromCovariance(const Eigen::MatrixXd& covariance);

/// Residuals and output sensitivities of one segment for the coloured-residual
/// correction: residuals v_k = z_k − y_k (ny × N) and sensitivities ∂y_k/∂p stored
/// as ny × (N · np), block k in columns [k·np, (k+1)·np).
struct ResidualSequence {
  const Eigen::MatrixXd* residuals = nullptr;
  const Eigen::MatrixXd* sensitivities = nullptr;
  /// The other layout of `sensitivities`, output error's own: (N · ny) × np, row k · ny + q
  /// holding ∂y_q(t_k)/∂p (read in place, no copy).
  bool sample_major = false;
};

/// Parameter covariance corrected for coloured residuals (Morelli & Klein, "Determining
/// the accuracy of maximum likelihood parameter estimates with colored residuals",
/// NASA CR-194893 / AIAA 95-3499; Klein & Morelli 2006, eq. 6.19):
///
///   Cov(θ̂) ≈ M⁻¹ [ Σ_i Σ_j S_iᵀ R⁻¹ R_vv(j − i) R⁻¹ S_j ] M⁻¹,
///   R_vv(τ) = (1/N) Σ_k v_k v_{k+τ}ᵀ,
///
/// so that R_vv(j − i) estimates E[v_i v_jᵀ] (with i − j the cross-correlations between
/// different outputs would enter transposed; for one output the two agree).
/// summed over all lags within each segment (segments are independent). The double
/// sum is evaluated through FFT correlations in O(ny² N log N + ny N np²) per segment.
/// `information_inverse` is M⁻¹ (np × np, e.g. InformationInverse::covariance) and
/// `noise_covariance_inverse` is R⁻¹ (ny × ny). Returns np × np.
Eigen::MatrixXd ColouredResidualCovariance(const std::vector<ResidualSequence>& segments,
                                           const Eigen::MatrixXd& noise_covariance_inverse,
                                           const Eigen::MatrixXd& information_inverse);

/// The bracket of ColouredResidualCovariance for one segment,
///
///   Σ_i Σ_j S_iᵀ R⁻¹ R_vv(j − i) R⁻¹ S_j   (np × np, positive semi-definite),
///
/// over the segment's own `num_columns` = np sensitivity columns (`segment.sensitivities`
/// is ny × (N · np)). Segments are independent, so the bracket of several is the sum of
/// theirs, each scattered into the rows and columns of the variables it has: this is how
/// output error forms the correction of many manoeuvres with their own initial states and
/// biases (per manoeuvre, then combined; docs/estimator.md §11), without expanding every
/// segment's sensitivities to all variables. Throws std::invalid_argument on bad shapes or
/// an asymmetric R⁻¹, like ColouredResidualCovariance.
Eigen::MatrixXd ColouredResidualLagSum(const ResidualSequence& segment,
                                       const Eigen::MatrixXd& noise_covariance_inverse,
                                       int num_columns);

/// Fit figures of one output over one or more segments.
struct OutputFit {
  std::string name;
  /// Root mean square of the residuals z − y [output unit, SI].
  double residual_rms = 0.0;
  /// Theil inequality coefficient U = √(Σ(z−y)²/N) / (√(Σz²/N) + √(Σy²/N)), in [0, 1];
  /// 0 is a perfect fit, values below about 0.3 are an acceptable match (Jategaonkar
  /// 2015, §11.2).
  double theil_inequality = 0.0;
  /// Coefficient of determination R² = 1 − Σ(z−y)² / Σ(z − z̄)².
  double coefficient_of_determination = 0.0;
  /// Residual autocorrelation coefficient at lag 1, r(1)/r(0).
  double autocorrelation_lag1 = 0.0;
  /// Fraction of the autocorrelation coefficients at lags 1..max_lag outside the 95 %
  /// whiteness band ±1.96/√N (about 0.05 for white residuals).
  double autocorrelation_outside_band = 0.0;
  /// Lags examined for autocorrelation_outside_band.
  int max_lag = 0;
  /// Samples used.
  int num_samples = 0;
};

/// Computes fit figures from measured and modelled time histories of one output,
/// concatenated over segments (autocorrelations are taken within each segment and
/// pooled). `measured[s]` and `modelled[s]` are the samples of segment s.
OutputFit ComputeOutputFit(const std::string& name, const std::vector<Eigen::VectorXd>& measured,
                           const std::vector<Eigen::VectorXd>& modelled, int max_lag = 20);

/// Where the noise standard deviation σ_i of a SegmentFit comes from, which says how to read
/// its ratios.
enum class FitNoiseReference {
  /// The run's own noise covariance, estimated from the same residuals (relaxed R, or
  /// the filter's estimated σ or innovation covariance): pooled over the segments the mean
  /// square of residual / σ is 1 by construction, so the ratios are relative (one segment
  /// against the others), not absolute.
  kOwnEstimate,
  /// The run's noise covariance held at a given value (NoiseCovariance::kGiven).
  kGiven,
  /// The noise covariance of another run, the identification a prediction checks
  /// (ReferSegmentFitToNoise, estimation.h): the ratios say how far this record's
  /// residuals exceed the noise the identification found.
  kIdentification,
};
/// "own estimate", "given", "identification".
const char* ToString(FitNoiseReference reference);

/// Fit figures of one output in one segment (manoeuvre), in units of that output's noise
/// standard deviation σ_i. A model that explains the segment leaves white residuals of
/// the noise's size: rms_over_noise ≈ 1 (within about 1/√(2N)), mean_residual_over_noise
/// ≈ 0 (within 1/√N) and autocorrelation_lag1 ≈ 0 (within ±1.96/√N). An unmodelled
/// effect adds a systematic part e: rms_over_noise = √(1 + rms(e)²/σ²), and a smooth e
/// drives autocorrelation_lag1 towards 1.
struct SegmentFit {
  /// Segment::name.
  std::string segment;
  /// Output name.
  std::string output;
  /// Samples used (Segment::output_used; deleted samples are left out).
  int num_samples = 0;
  /// √(Σ v_k² / N), v = z − y [output unit, SI].
  double residual_rms = std::numeric_limits<double>::quiet_NaN();
  /// Σ v_k / N [output unit, SI].
  double mean_residual = std::numeric_limits<double>::quiet_NaN();
  /// σ_i = √R_ii the ratios below are in [output unit, SI]; NaN when R_ii is not positive.
  double noise_sigma = std::numeric_limits<double>::quiet_NaN();
  FitNoiseReference noise_reference = FitNoiseReference::kOwnEstimate;
  /// residual_rms / σ_i [-].
  double rms_over_noise = std::numeric_limits<double>::quiet_NaN();
  /// mean_residual / σ_i [-].
  double mean_residual_over_noise = std::numeric_limits<double>::quiet_NaN();
  /// r(1)/r(0) = Σ v_k v_{k+1} / Σ v_k², the sum over pairs of adjacent samples both used
  /// (not mean-removed, as OutputFit's: a bias drives it towards 1 too) [-].
  double autocorrelation_lag1 = std::numeric_limits<double>::quiet_NaN();
  /// Whether the cell is where a model misses the record: rms_over_noise >
  /// kSegmentFitRmsLimit or autocorrelation_lag1 > kSegmentFitLag1Limit.
  bool flagged() const;
};

/// rms_over_noise above this flags a SegmentFit: a systematic residual at least 1.1 σ in
/// rms (√(1.5² − 1)), ten times the sampling scatter of the ratio at N = 200 (1/√(2N)).
constexpr double kSegmentFitRmsLimit = 1.5;
/// autocorrelation_lag1 above this flags a SegmentFit (white residuals: ±1.96/√N): the
/// coloured-residual limit of the estimators' warning, and the figure that still locates
/// a segment when σ is the run's own estimate (a ratio is then relative).
constexpr double kSegmentFitLag1Limit = 0.9;

/// The SegmentFit of one output in one segment from its residuals v = z − y (1 × N) and
/// its use mask (1 × N, 1 used and 0 deleted; empty: every sample used), with the noise
/// standard deviation `noise_sigma` [output unit, SI].
SegmentFit ComputeSegmentFit(const std::string& segment, const std::string& output,
                             const Eigen::RowVectorXd& residuals, const Eigen::RowVectorXd& used,
                             double noise_sigma, FitNoiseReference reference);

/// Puts a SegmentFit in units of another σ_i (rms_over_noise, mean_residual_over_noise,
/// noise_sigma, noise_reference).
void SetSegmentFitNoise(double noise_sigma, FitNoiseReference reference, SegmentFit* fit);

}  // namespace mlid

#endif  // MLID_STATISTICS_H_
