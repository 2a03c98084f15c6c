// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_EXTENDED_KALMAN_H_
#define MLID_EXTENDED_KALMAN_H_

#include <Eigen/Core>
#include <limits>
#include <string>
#include <vector>

#include "mlid/integrator.h"
#include "mlid/model.h"
#include "mlid/segment.h"

namespace mlid {

/// Why an extended Kalman filter (and smoother) run stopped.
enum class ExtendedKalmanStatus {
  kSuccess,  ///< every sample filtered (and smoothed, when asked)
  /// R, P_0 or the process-noise covariance is not symmetric positive semi-definite,
  /// or holds a NaN or infinity.
  kInvalidCovariance,
  /// The filter diverged: B_k not positive definite, a state or covariance not finite,
  /// or innovation test ratios beyond ExtendedKalmanOptions::divergence_ratio on
  /// `divergence_samples` consecutive samples. The message names the sample time and,
  /// where one is to blame, the channel.
  kDiverged,
  /// f or h could not be evaluated (NaN, domain error, table out of range), or a
  /// measurement or input is not finite; the message names the sample time.
  kModelFailure,
};
const char* ToString(ExtendedKalmanStatus status);

/// How the continuous process noise F w is discretised over one sample interval.
enum class ProcessNoiseDiscretization {
  /// Q_k = F Fᵀ Δt (first order in Δt; Jategaonkar 2015, eq. 5.57).
  kFirstOrder,
  /// Q_k = ∫₀^Δt e^{A_k τ} F Fᵀ e^{A_kᵀ τ} dτ with A_k = ∂f/∂x at x̂_k, by Van Loan's
  /// matrix exponential (kalman.h DiscretizeLinearSystem).
  kVanLoan,
};

/// Options of the extended Kalman filter and Rauch-Tung-Striebel smoother.
struct ExtendedKalmanOptions {
  /// How f is integrated between samples (the prediction of the state and of Φ_k).
  IntegratorOptions integrator;
  /// How F w becomes the discrete Q_k.
  ProcessNoiseDiscretization process_noise_discretization = ProcessNoiseDiscretization::kFirstOrder;
  /// Covariance update in Joseph form P = (I − K C) P⁻ (I − K C)ᵀ + K R Kᵀ (Bucy &
  /// Joseph 1968), symmetric positive semi-definite in round-off; false: the short form
  /// P = (I − K C) P⁻. Either is symmetrised.
  bool joseph_form = true;
  /// Run the RTS smoother after the filter (needs the stored covariances).
  bool smooth = true;
  /// Per-channel test ratio ν_i² / B_ii above which a sample is counted in
  /// ExtendedKalmanResult::innovation_ratio_exceedances (9: a 3σ test); range (0, ∞).
  double innovation_ratio_threshold = 9.0;
  /// A channel whose test ratio exceeds this on `divergence_samples` consecutive samples
  /// declares the filter diverged (1e4: 100σ); range (innovation_ratio_threshold, ∞].
  /// Infinity disables the test.
  double divergence_ratio = 1e4;
  /// Consecutive samples of the divergence test; range [1, 1000000].
  int divergence_samples = 5;
  /// Relative tolerance of the semi-definiteness checks of R, P_0 and F Fᵀ: the smallest
  /// eigenvalue must be ≥ −tolerance · (largest |eigenvalue|); range [0, 1).
  double semidefinite_tolerance = 1e-10;

  /// False, with a message naming the field, when an option is out of range.
  bool IsValid(std::string* error) const;
};

/// Everything an extended Kalman filter (and smoother) run computes, per sample k = 0 …
/// N−1, samples as columns. "Predicted" (superscript −) is conditioned on z_0 … z_{k−1},
/// "filtered" on z_0 … z_k, "smoothed" on all N. When the run stops early the columns
/// from failed_sample on are NaN and the likelihood covers the samples before it.
struct ExtendedKalmanResult {
  ExtendedKalmanStatus status = ExtendedKalmanStatus::kSuccess;
  /// Why it stopped ("segment 'x': filter diverged at t = 12.3 s (sample 123), channel
  /// 'alpha': ν²/B = 2.1e4 for 5 samples"); empty on success.
  std::string message;
  bool ok() const { return status == ExtendedKalmanStatus::kSuccess; }
  /// 0-based sample and its time [s] at which the run stopped (−1, NaN on success).
  int failed_sample = -1;
  double failed_time_s = std::numeric_limits<double>::quiet_NaN();
  /// Output channel to blame (−1 when none is).
  int failed_channel = -1;
  int num_samples = 0;

  /// x̂_k⁻ (nx × N), x̂_0⁻ = x_0; x̂_{k+1}⁻ = Φ(x̂_k, u_k, u_{k+1}, θ), the integrator's map.
  Eigen::MatrixXd predicted_states;
  /// x̂_k = x̂_k⁻ + K_k ν_k (nx × N).
  Eigen::MatrixXd filtered_states;
  /// P_k⁻ and P_k (nx × nx each, N of them).
  std::vector<Eigen::MatrixXd> predicted_covariances;
  std::vector<Eigen::MatrixXd> filtered_covariances;
  /// Φ_k = ∂Φ/∂x at x̂_k (nx × nx, N−1 of them): the exact Jacobian of the integrator's
  /// one-sample map (Runge-Kutta stage tangents), used by P_{k+1}⁻ and the smoother.
  std::vector<Eigen::MatrixXd> transitions;
  /// Predicted outputs h(x̂_k⁻, u_k, θ) (ny × N) in SI units.
  Eigen::MatrixXd predicted_outputs;
  /// Innovations ν_k = z_k − h(x̂_k⁻, u_k, θ) (ny × N), SI units; NaN (and NaN in
  /// normalised_innovations) at a deleted sample (Segment::output_used), which is not used.
  Eigen::MatrixXd innovations;
  /// B_k = C_k P_k⁻ C_kᵀ + R (ny × ny each), C_k = ∂h/∂x at x̂_k⁻.
  std::vector<Eigen::MatrixXd> innovation_covariances;
  /// K_k = P_k⁻ C_kᵀ B_k⁻¹ (nx × ny each).
  std::vector<Eigen::MatrixXd> gains;
  /// Per-channel normalised innovations ν_{k,i} / √(B_k)_ii (ny × N): N(0, 1) for a
  /// consistent filter.
  Eigen::MatrixXd normalised_innovations;
  /// Normalised innovation squared ν_kᵀ B_k⁻¹ ν_k (N): χ²(ny) for a consistent filter
  /// (Bar-Shalom, Li & Kirubarajan 2001, §5.4), and its mean over the samples (≈ ny).
  Eigen::VectorXd normalised_innovation_squared;
  double mean_normalised_innovation_squared = 0.0;
  /// Per channel (ny), the samples whose ν_i² / B_ii exceeded the threshold.
  std::vector<int> innovation_ratio_exceedances;

  /// cost = ½ Σ_k (ν_kᵀ B_k⁻¹ ν_k + ln det B_k), the innovations form of the negative
  /// log-likelihood (Schweppe 1965; Jategaonkar 2015, eq. 5.16); log_likelihood =
  /// −cost − ½ N ny ln 2π (N ny: the samples used, without deleted ones).
  double cost = 0.0;
  double log_likelihood = 0.0;

  /// True when the smoother ran (ExtendedKalmanOptions::smooth and a successful filter).
  bool smoothed = false;
  /// x̂_{k|N} (nx × N) and P_{k|N} (nx × nx each, N of them), RTS.
  Eigen::MatrixXd smoothed_states;
  std::vector<Eigen::MatrixXd> smoothed_covariances;

  /// One paragraph: status, samples, cost, mean NIS, exceedances per channel.
  std::string BriefReport() const;
};

/// The continuous-discrete extended Kalman filter (Gelb 1974, §6.1; Jazwinski 1970,
/// §8.3; Jategaonkar 2015, §5.6) for
///
///   ẋ = f(t, x, u, θ; c) + F w,   z_k = h(t_k, x_k, u_k, θ; c) + v_k,   v_k ~ N(0, R),
///
/// w continuous white noise of unit spectral density, on one segment (its inputs,
/// measurements, constants and time axis; `initial_state` replaces the segment's x_0).
/// From x̂_0⁻ = x_0, P_0⁻ = P_0, for k = 0 … N−1:
///
///   ν_k = z_k − h(x̂_k⁻),   C_k = ∂h/∂x(x̂_k⁻),   B_k = C_k P_k⁻ C_kᵀ + R,
///   K_k = P_k⁻ C_kᵀ B_k⁻¹,  x̂_k = x̂_k⁻ + K_k ν_k,
///   P_k = (I − K_k C_k) P_k⁻ (I − K_k C_k)ᵀ + K_k R K_kᵀ          (Joseph form),
///   x̂_{k+1}⁻ = Φ(x̂_k, u_k, u_{k+1}, θ),   Φ_k = ∂Φ/∂x(x̂_k),
///   P_{k+1}⁻ = Φ_k P_k Φ_kᵀ + Q_k,
///
/// where Φ is the integrator's one-sample map (integrator.h) and Φ_k its exact Jacobian.
/// Then, with ExtendedKalmanOptions::smooth, the Rauch-Tung-Striebel smoother (Rauch,
/// Tung & Striebel 1965) backwards from x̂_{N−1|N} = x̂_{N−1}:
///
///   G_k = P_k Φ_kᵀ (P_{k+1}⁻)⁻¹,   x̂_{k|N} = x̂_k + G_k (x̂_{k+1|N} − x̂_{k+1}⁻),
///   P_{k|N} = P_k + G_k (P_{k+1|N} − P_{k+1}⁻) G_kᵀ,
///
/// (a pseudo-inverse where P_{k+1}⁻ is singular). A deleted sample (Segment::output_used
/// 0: failed-channel deletion) is not used: the update at k takes the outputs S present
/// there, B_k = C_S P_k⁻ C_Sᵀ + R_SS and K_k = P_k⁻ C_Sᵀ B_k⁻¹ (held at full size with
/// C_o = 0, ν_o = 0 and R's row and column o set to e_o for each deleted o, so that K's
/// column o is 0 and the cost has the present outputs' terms only); a sample with every
/// output deleted is a pure prediction. The smoother then runs on that filter as it is.
/// On a model linear in x and u the
/// filter and smoother are kalman.h's RunKalmanFilter and RunRauchTungStriebelSmoother
/// on the discrete system (Φ_k, Q_k) to round-off (tests/extended_kalman_test.cc).
///
/// Sizes: θ (np), F (nx × nq, any nq ≥ 0; state units / √s per unit noise), R (ny × ny,
/// SI units of z squared), x_0 (nx), P_0 (nx × nx). Sizes that do not fit, and invalid
/// options, throw InputError naming the argument; non-definite covariances, model
/// failures and divergence are reported in the status with the sample time, never thrown.
ExtendedKalmanResult RunExtendedKalmanFilter(const Model& model, const Segment& segment,
                                             const Eigen::VectorXd& parameters,
                                             const Eigen::MatrixXd& process_noise_input,
                                             const Eigen::MatrixXd& measurement_noise,
                                             const Eigen::VectorXd& initial_state,
                                             const Eigen::MatrixXd& initial_covariance,
                                             const ExtendedKalmanOptions& options = {});

}  // namespace mlid

#endif  // MLID_EXTENDED_KALMAN_H_
