// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_EQUATION_ERROR_H_
#define MLID_EQUATION_ERROR_H_

#include <Eigen/Core>
#include <string>
#include <vector>

#include "mlid/model.h"
#include "mlid/option_fields.h"
#include "mlid/parameters.h"
#include "mlid/segment.h"

namespace mlid {

/// Options of the equation-error start-up estimate.
struct EquationErrorOptions {
  /// The measured output that gives each state, one name per state in the model's
  /// state order ("" = the state is not measured). Empty: a state is measured by the
  /// output of the same name, if there is one.
  std::vector<std::string> state_outputs;
  /// Half-width m of the smoothing window [samples]: the states and their derivatives
  /// are taken from a least-squares quadratic through the 2m + 1 samples around each
  /// sample (Savitzky-Golay), and the first and last m samples of a segment are not
  /// used. Range [1, 100].
  int smoothing_half_width = 3;
  /// Gauss-Newton steps on the regression (one suffices when f and h are linear in θ);
  /// range [1, 100].
  int max_iterations = 10;
  /// Stop when every step is below this fraction of max(|θ_j|, 1e-3); range [0, 1).
  double step_tolerance = 1e-8;
  /// Eigenvalues of the scaled normal matrix (statistics.h, InvertInformation) below
  /// this fraction of the largest are dropped; the parameters that dominate the
  /// dropped directions are reported as undetermined. Range (0, 1).
  double rank_threshold = 1e-10;
  /// False, with a message naming the field, when an option is out of range; *key is
  /// then the option's key in [options.equation_error].
  bool IsValid(std::string* error, std::string* key) const;
  bool IsValid(std::string* error) const { return IsValid(error, nullptr); }

  /// The scalar fields, their keys, ranges and meanings (option_fields.h);
  /// state_outputs is read by the case reader against the model.
  template <class Self, class V>
  static void VisitFields(Self& o, V& v) {
    v.Integer("smoothing_half_width", o.smoothing_half_width, 1, 100,
              "half-width m of the Savitzky-Golay smoothing window [samples]");
    v.Integer("max_iterations", o.max_iterations, 1, 100, "Gauss-Newton steps of the regression");
    v.Number("step_tolerance", o.step_tolerance, OptionRange::ClosedOpen(0.0, 1.0),
             "stop when every step is below this fraction of max(|theta_j|, 1e-3)");
    v.Number("rank_threshold", o.rank_threshold, OptionRange::Open(0.0, 1.0),
             "relative eigenvalue cut of the regression's normal matrix");
  }
};

/// What the equation-error estimate found.
struct EquationErrorSummary {
  /// The input parameter set with every determined free parameter set to its
  /// estimate (fixed and undetermined parameters keep their values): a start for
  /// EstimateOutputError or EstimateFilterError.
  ParameterSet parameters;
  /// Free parameters that could not be determined, each with the reason ("enters no
  /// usable equation", or the dropped direction it dominates, e.g. "0.71 Cm0 + 0.71 CmV").
  std::vector<std::string> undetermined;
  /// The equations regressed on: "d(alpha)/dt" for a state equation, "y:az" for an
  /// output equation; and their residual RMS at the estimate [equation unit].
  std::vector<std::string> equations;
  Eigen::VectorXd residual_rms;
  /// The free parameters' values before the regression, in the order of `parameters`
  /// (fixed ones too), for the report.
  Eigen::VectorXd start_values;
  /// Least-squares standard errors of the determined free parameters (NaN for the
  /// others), in the order of `parameters`. They neglect the errors in the regressors
  /// and the colouring of the residuals, so they are optimistic.
  Eigen::VectorXd standard_error;
  int iterations = 0;
  /// False when no estimate could be formed (no usable equation, or the model could
  /// not be evaluated at the measured states); `message` says why.
  bool ok = false;
  std::string message;
  /// One line per free parameter: start, estimate, standard error, and the notes.
  std::string BriefReport() const;
};

/// Equation-error (regression) estimate of the free model parameters, used as a
/// start-up step for the output-error or filter-error method when the start values
/// are poor (Jategaonkar 2015, ch. 6; Klein & Morelli 2006, ch. 5).
///
/// The measured states x̄_k (smoothed, EquationErrorOptions::state_outputs) and their
/// smoothed numerical derivatives x̄̇_k replace the simulated ones, so that each state
/// equation and each output equation becomes a regression in θ:
///
///   e_k(θ) = [ x̄̇_k − f(x̄_k, u_k, θ) ;  z_k − h(x̄_k, u_k, θ) ],
///
/// minimised as J(θ) = ½ Σ_k e_kᵀ W e_k by Gauss-Newton with the exact ∂f/∂θ, ∂h/∂θ
/// (one step when f and h are linear in θ), W = diag of the inverse residual variance
/// of each equation re-estimated after every step. A state equation is used when its
/// state is measured and it depends on no unmeasured state (∂f_i/∂x_j = 0 over the
/// record); an output equation when it depends on θ and on no unmeasured state. The
/// least-squares step is rank-truncated (EquationErrorOptions::rank_threshold), so a
/// parameter the equations cannot see keeps its start value and is reported.
///
/// The estimate is biased by the noise on the regressors (errors in variables) and
/// by process noise no more than a regression always is; it is a start, not the
/// answer. Throws InputError on inconsistent sizes or options and an unknown output
/// name in `state_outputs`.
EquationErrorSummary EstimateEquationError(const Model& model, const ParameterSet& parameters,
                                           const std::vector<Segment>& segments,
                                           const EquationErrorOptions& options = {});

/// Start values for EstimateOutputError or EstimateFilterError from the equation-error
/// regression, in one call: the returned summary's `parameters` are the start, to be
/// passed on as they are,
///
///   EquationErrorSummary ee = StartFromEquationError(model, parameters, segments);
///   EstimationSummary s = EstimateOutputError(model, ee.parameters, segments, options);
///
/// Compared with EstimateEquationError it
///  - regresses a ShapedProcessNoiseModel (process_noise_shaping.h) on its base model:
///    the gust states are not measured and would remove every equation they enter, so
///    the base parameters are estimated from the base model with the segments' first
///    nx_base initial states, and the break frequencies keep their values and are listed
///    in `undetermined` ("omega_alpha_gust: a shaping-filter parameter, not in the
///    regression"); `options.state_outputs`, when given, has one entry per state of
///    `model` and the gust states' entries must be empty;
///  - keeps every fixed parameter, and every undetermined or non-finite estimate, at its
///    given value, and clamps the others into [lower, upper] (noted in `message`);
///  - returns the given parameters unchanged, with ok = false and the reason in
///    `message`, when no estimate can be formed (the caller then starts from them).
/// Priors are kept. Throws InputError as EstimateEquationError does.
EquationErrorSummary StartFromEquationError(const Model& model, const ParameterSet& parameters,
                                            const std::vector<Segment>& segments,
                                            const EquationErrorOptions& options = {});

}  // namespace mlid

#endif  // MLID_EQUATION_ERROR_H_
