// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_OUTPUT_ERROR_H_
#define MLID_OUTPUT_ERROR_H_

#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

#include "mlid/estimation.h"
#include "mlid/gauss_newton.h"
#include "mlid/integrator.h"
#include "mlid/model.h"
#include "mlid/parameters.h"
#include "mlid/segment.h"
#include "mlid/start_search.h"

namespace mlid {

/// How the measurement-noise covariance R is obtained.
enum class NoiseCovariance {
  /// R = diag((1/N) Σ_k v_k v_kᵀ) re-estimated from the residuals at every point
  /// (relaxation; FVSysID and SCIDNT default). The cost is then the concentrated
  /// likelihood ½ N ln det R (+ const).
  kEstimatedDiagonal,
  /// As above with the full residual covariance.
  kEstimatedFull,
  /// R given in OutputErrorOptions::noise_covariance and held.
  kGiven,
};
const char* ToString(NoiseCovariance noise);

/// Options of the output-error estimator. The defaults reproduce FVSysID's ml_oem2
/// (Jategaonkar 2015, ch. 4): RK4 with averaged mid-point inputs, diagonal R by
/// relaxation, Gauss-Newton with step halving, stop when the relative change of
/// det R falls below 1e-4.
struct OutputErrorOptions {
  IntegratorOptions integrator;
  NoiseCovariance noise = NoiseCovariance::kEstimatedDiagonal;
  /// R (ny × ny, symmetric positive definite) when noise == kGiven.
  Eigen::MatrixXd noise_covariance;
  GaussNewtonOptions optimizer;
  /// How the output sensitivities ∂y_k/∂p are obtained.
  enum class Sensitivities {
    /// Exact derivatives of the simulation as run (tangent-mode AD through every
    /// Runge-Kutta stage). The default.
    kExact,
    /// FVSysID's route: one perturbed simulation per free variable and forward
    /// differences, δ_j = sensitivity_step · |p_j| (sensitivity_step when p_j = 0).
    /// An explicit opt-in, for reproducing that program's iterates.
    kForwardDifference,
  };
  Sensitivities sensitivities = Sensitivities::kExact;
  /// Relative perturbation of kForwardDifference; range (0, 0.1].
  double sensitivity_step = 1e-6;
  /// NLopt search for start values when Gauss-Newton cannot start (start_search.h).
  StartSearchOptions start_search;
  /// Compute the Morelli-Klein coloured-residual corrected σ (a second column).
  bool coloured_residual_correction = true;
  /// |ρ| above which a pair of free variables is flagged as highly correlated; (0, 1).
  double correlation_warning = 0.9;
  /// Lags for the residual-whiteness figure of the fit statistics; [1, 10000].
  int fit_max_lag = 20;
  /// The stabilised output-error method for unstable models (Jategaonkar 2015, ch. 9):
  /// the fixed output-feedback gain K (nx × ny, rows in the model's state order, columns
  /// in its output order) [state unit per output unit, applied once per sample] that
  /// corrects the simulated state at every sample, x_k ← x_k + K (z_k − y_k), before the
  /// step to the next (Simulator, simulation.h). K is held, not estimated; the estimates
  /// are conditional on it. Empty or all zero: plain output error, bit-identical. Case
  /// file: the `[stabilisation]` section (docs/case-file.md).
  Eigen::MatrixXd stabilisation_gain;
  /// Wild-point deletion: after the fit, a sample whose residual exceeds this many
  /// robust standard deviations of its channel (1.4826 × the median absolute residual)
  /// is deleted (Segment::output_used) and the fit repeated from its estimate, until no
  /// new wild point is found (at most 5 rounds). 0: off (the default); otherwise in
  /// [3, 100].
  double wild_point_gate = 0.0;

  /// True when stabilisation_gain has a non-zero element.
  bool stabilised() const;

  /// False, with a message naming the field ("optimizer.max_iterations must lie in
  /// [0, 10000], got -1"), when an option is out of range or noise = kGiven lacks a
  /// valid noise_covariance; *key is then the option's key ("max_iterations").
  bool IsValid(std::string* error, std::string* key) const;
  bool IsValid(std::string* error) const { return IsValid(error, nullptr); }

  /// The fields, their case-file keys, ranges and meanings (option_fields.h);
  /// noise_covariance and stabilisation_gain, matrices, are checked by IsValid alone
  /// (stabilisation_gain finite; its size against the model by the estimators).
  template <class Self, class V>
  static void VisitFields(Self& o, V& v) {
    v.Choice("noise", o.noise,
             {{"estimated-diagonal", NoiseCovariance::kEstimatedDiagonal},
              {"estimated-full", NoiseCovariance::kEstimatedFull},
              {"given", NoiseCovariance::kGiven}},
             "how R is obtained: estimated (diagonal or full) or given");
    v.Nested("integrator", o.integrator);
    v.Nested("optimizer", o.optimizer);
    v.Choice("sensitivities", o.sensitivities,
             {{"exact", Sensitivities::kExact},
              {"forward-difference", Sensitivities::kForwardDifference}},
             "output sensitivities: exact, or by forward differences");
    v.Number("sensitivity_step", o.sensitivity_step, OptionRange::OpenClosed(0.0, 0.1),
             "relative step of the sensitivity differences");
    v.Nested("start_search", o.start_search);
    v.Bool("coloured_residual_correction", o.coloured_residual_correction,
           "compute the Morelli-Klein corrected sigma");
    v.Number("correlation_warning", o.correlation_warning, OptionRange::Open(0.0, 1.0),
             "|rho| above which a pair of estimates is flagged");
    v.Integer("fit_max_lag", o.fit_max_lag, 1, 10000, "lags of the whiteness figure");
    v.Number("wild_point_gate", o.wild_point_gate, OptionRange::Closed(0.0, 100.0),
             "residual test ratio above which a sample is deleted as wild (0: off)");
  }
};

/// The output-error likelihood of a problem as a standalone object, for composing it
/// with other terms in MinimizeGaussNewton or for timing one iteration: its variables
/// are the free parameters, then each segment's free initial states (the order of
/// EstimationSummary::free_labels). Holds its own copies of everything it needs.
class OutputErrorProblem {
 public:
  OutputErrorProblem(const Model& model, const ParameterSet& parameters,
                     std::vector<Segment> segments, const OutputErrorOptions& options);
  ~OutputErrorProblem();
  OutputErrorProblem(const OutputErrorProblem&) = delete;
  OutputErrorProblem& operator=(const OutputErrorProblem&) = delete;

  /// J, ∂J/∂p and M at p (LikelihoodPoint); one evaluation with derivatives is one
  /// Gauss-Newton iteration's work.
  Likelihood& likelihood();
  /// Start values and bounds of the variables, and their labels.
  const Eigen::VectorXd& start() const;
  const Eigen::VectorXd& lower() const;
  const Eigen::VectorXd& upper() const;
  const std::vector<std::string>& labels() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Maximum-likelihood output-error estimation (Maine & Iliff, NASA RP-1168, 1986;
/// Jategaonkar 2015, ch. 4). Minimises over the free parameters θ and the free
/// initial states of every segment
///
///   J = ½ Σ_k v_kᵀ R⁻¹ v_k + ½ N ln det R,   v_k = z_k − y_k(θ, x_0),
///
/// by Gauss-Newton with the exact sensitivities of the simulated outputs, with
/// bounds, Gaussian priors and a rank-deficient information-matrix inverse. The
/// parameters are shared by all segments; each segment has its own initial state and
/// constants; R is shared. Invalid input (sizes, options) throws InputError; numerical
/// trouble is reported in the summary.
///
/// With a non-zero OutputErrorOptions::stabilisation_gain K this is the stabilised
/// output-error method (Jategaonkar 2015, ch. 9) for models whose open-loop simulation
/// diverges (an unstable short period, M_α > 0): the same J, with y_k simulated from the
/// state corrected at every sample,
///
///   y_k = h(x_k, u_k, θ),   x_k⁺ = x_k + K (z_k − y_k),   x_{k+1} = Φ(x_k⁺, u_k, u_{k+1}, θ),
///
/// and the exact sensitivities through the correction, ∂x_k⁺/∂θ = (I − K C_k) ∂x_k/∂θ
/// − K D_k (C_k = ∂h/∂x, D_k = ∂h/∂θ at sample k). The summary's method is
/// kStabilisedOutputError and it carries K. The feedback pulls the simulation toward the
/// data, so the estimates depend on K and are biased by it (the more, the larger K): use
/// the smallest gain that keeps the simulation bounded. With turbulence, filter error
/// (filter_error.h), whose gain is the Kalman gain of the estimated noise, is the method.
///
/// Deleted samples (Segment::output_used) drop out of every sum: R_ii is estimated over
/// the N_i samples of output i that remain, and J = ½ Σ_k Σ_i w_ki v_ki²/R_ii +
/// ½ Σ_i N_i ln R_ii (a diagonal R is then required). The summary then also gives each
/// σ as it would be with the deleted samples measured (ParameterEstimate::
/// sigma_without_deletion), the cost of the deletion. A model with output delays
/// (Model::output_delays, InstrumentedModel) has them applied to its simulated outputs.
EstimationSummary EstimateOutputError(const Model& model, const ParameterSet& parameters,
                                      const std::vector<Segment>& segments,
                                      const OutputErrorOptions& options = {});

/// Checks a model on records not used to find it: simulates every segment with the
/// parameters held (only the segments' free initial states, if any, are estimated)
/// and reports fit figures per output. R follows options.noise (estimated from the
/// prediction residuals by default). A stabilisation_gain is applied as in
/// EstimateOutputError (the outputs are then not an open-loop prediction: the summary
/// carries the gain and says so).
EstimationSummary PredictOutputError(const Model& model, const ParameterSet& parameters,
                                     const std::vector<Segment>& segments,
                                     const OutputErrorOptions& options = {});

}  // namespace mlid

#endif  // MLID_OUTPUT_ERROR_H_
