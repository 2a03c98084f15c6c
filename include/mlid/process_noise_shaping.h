// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_PROCESS_NOISE_SHAPING_H_
#define MLID_PROCESS_NOISE_SHAPING_H_

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "mlid/integrator.h"
#include "mlid/model.h"
#include "mlid/segment.h"
#include "mlid/simulation.h"

namespace mlid {

/// One first-order shaping filter (a Dryden-like gust of one component): a state x_g
/// driven by white process noise,
///
///   ẋ_g = −ω_g x_g + f_g w,
///
/// whose value is added to a state or an input of the base model wherever the base
/// model's equations read it. x_g is coloured noise with autocorrelation
/// σ_g² e^{−ω_g |τ|}, σ_g² = f_g² / (2 ω_g), and break frequency ω_g = 1/τ_g [rad/s],
/// an identified parameter. f_g is the process-noise element of the gust state
/// (filter_error.h).
struct GustChannel {
  /// Name of the gust state, e.g. "alpha_gust"; its break frequency parameter is
  /// "omega_<name>" [1/s].
  std::string name;
  /// The base model's state or input the gust is added to, e.g. "alpha" (air-relative
  /// angle of attack = inertial + gust). A name that is both a state and an input is
  /// refused.
  std::string target;
  /// Whether the output equations also read the gusted value (true: outputs computed
  /// from air-relative quantities, such as a vane angle or an accelerometer driven by
  /// aerodynamic forces, see it; false: h reads the base states and inputs).
  bool enters_outputs = true;
};

/// A Model adapter that augments a base model with first-order shaping filters for
/// coloured process noise (turbulence). With gust states g (ng) and break frequencies
/// ω (ng),
///
///   ẋ = f(t, x + E_x g, u + E_u g, θ; c),   ġ = −diag(ω) g,
///   y = h(t, x + E_x g, u + E_u g, θ; c)   (E_x, E_u zero for gusts with
///                                           enters_outputs = false),
///
/// where E_x (nx × ng) and E_u (nu × ng) place each gust on its target. The augmented
/// model has the states x then g, the base inputs and outputs, and the parameters θ then
/// ω ("omega_<name>"). Its Jacobians are exact when the base model's are:
///
///   ∂ẋ/∂[x g] = [f_x, f_x E_x + f_u E_u],  ∂ġ/∂g = −diag(ω),  ∂ġ/∂ω = −diag(g).
///
/// The first-order form is that of the Dryden longitudinal gust spectrum (MIL-F-8785C),
/// Φ(Ω) ∝ 1 / (1 + (Ω/ω)²). The white noise that drives the gusts is the filter-error
/// method's process noise: estimating with F nonzero only on the gust states identifies
/// ω (and the gust intensities f_g) with the model parameters. Immutable and shareable
/// like any Model; holds the base model by shared_ptr.
class ShapedProcessNoiseModel : public Model {
 public:
  /// Throws InputError when a target is not a state or input of the base model (or is
  /// both), or when a gust name repeats or collides with a base state or parameter.
  ShapedProcessNoiseModel(std::shared_ptr<const Model> base, std::vector<GustChannel> gusts);

  const ModelSignature& signature() const override { return signature_; }
  std::unique_ptr<ModelEvaluator> NewEvaluator() const override;
  JacobianMethod jacobian_method() const override { return base_->jacobian_method(); }

  const Model& base() const { return *base_; }
  const std::vector<GustChannel>& gusts() const { return gusts_; }

 private:
  class Evaluator;
  std::shared_ptr<const Model> base_;
  std::vector<GustChannel> gusts_;
  ModelSignature signature_;
  // Per gust: index of the target state or input in the base model, and which.
  std::vector<int> target_index_;
  std::vector<bool> target_is_input_;
};

/// Seeded process noise for simulated records: the state equation is driven by
/// continuous white noise of unit spectral density through F = diag(f_11 ... f_nn),
///
///   dx = f(t, x, u, θ; c) dt + F dW,
///
/// the model the filter-error method assumes (filter_error.h; Jategaonkar 2015, eq. 5.1).
struct ProcessNoise {
  /// f_ii per state [state unit / √s] (nx entries); empty or zeros: no process noise.
  Eigen::VectorXd spectral_density_sqrt;
  /// Integration steps per sample interval; range [1, 10000]. Each step is one RK4
  /// step of the deterministic part (input interpolated linearly, as
  /// IntegratorOptions' default) followed by the increment F √h ξ, ξ ~ N(0, I):
  /// a weak order-one scheme whose discrete process-noise covariance approaches
  /// Q_d = ∫₀^Δt e^{Aτ} F Fᵀ e^{Aᵀτ} dτ as the steps shrink (relative error O(h ‖A‖)).
  int substeps = 20;
  /// Seed of the std::mt19937_64 generator (the measurement noise has its own).
  std::uint64_t seed = 1;

  /// False, with a message naming the field, when an option is out of range for a
  /// model with `num_states` states.
  bool IsValid(int num_states, std::string* error) const;
};

/// Simulates a segment's inputs through the model with process noise (`process`)
/// and adds white or coloured measurement noise (`measurement`, simulation.h),
///
///   z_k = h(t_k, x(t_k), u_k, θ; c) + v_k.
///
/// Writes the measurements z (ny × N) and, if non-null, the states x(t_k) (nx × N).
/// The segment's initial state is x(t_0) (the process noise starts at t_0); its
/// measurements are not read (they may be empty). Throws
/// InputError for inconsistent sizes or options; returns false with *message naming
/// segment and time when the model cannot be evaluated (a NaN, a diverging state).
bool SimulateWithProcessNoise(const Model& model, const Eigen::VectorXd& parameters,
                              const Segment& segment, const ProcessNoise& process,
                              const MeasurementNoise& measurement, Eigen::MatrixXd* measurements,
                              Eigen::MatrixXd* states, std::string* message);

/// Simulates a segment from the innovations form of the steady-state filter,
///
///   z_k = h(t_k, x̃_k, u_k, θ; c) + ν_k,   ν_k ~ N(0, diag(σ²)) white,
///   x̃_{k+1} = Φ(x̃_k + K ν_k, u_k, u_{k+1}, θ),   x̃_0 = x(t_0),
///
/// where Φ is one sample of classical RK4 in `integrator.substeps` steps with the
/// integrator's input interpolation (the filter-error predictor's map, filter_error.h).
/// This is the stochastic model the filter-error likelihood assumes exactly: with the
/// gain K (nx × ny) and innovation σ (ny) of FilterErrorProblem::Evaluate at the true
/// θ, F and R, the steady-state filter is the optimal predictor of these records. Writes
/// z (ny × N). Throws InputError for inconsistent sizes or a non-RK4 integrator;
/// returns false with *message naming segment and time when the model fails.
bool SimulateInnovationsForm(const Model& model, const Eigen::VectorXd& parameters,
                             const Segment& segment, const Eigen::MatrixXd& gain,
                             const Eigen::VectorXd& innovation_std_dev,
                             const IntegratorOptions& integrator, std::uint64_t seed,
                             Eigen::MatrixXd* measurements, std::string* message);

/// Output feedback inside the simulation loop, for closed-loop records (a stability
/// augmentation system or a pilot acting on the measured response): the input applied and
/// recorded at t_k is
///
///   u_k = u_cmd,k + G (z_{k−1} − z_ref),   u_0 = u_cmd,0,
///
/// with u_cmd the segment's inputs (the commands), z_{k−1} the previous *measured* output
/// (noise included, as a sensor feeds it back) and a one-sample transport delay, as in a
/// digital flight-control computer. The delay keeps the loop causal: u_{k+1} is known once
/// z_k is drawn, so the predictor Φ(·, u_k, u_{k+1}) of the filter-error method sees the
/// recorded input exactly, and no output that depends on u (an accelerometer, q̇) creates
/// an algebraic loop. Because u then carries the response to the process noise, the input
/// is correlated with the disturbance: output error becomes biased, while a
/// prediction-error method (filter error) with the right noise model stays consistent
/// (Ljung 1999, §13.4; Klein & Morelli 2006, ch. 10).
struct OutputFeedback {
  /// G (nu × ny) [input unit / output unit]; empty: open loop.
  Eigen::MatrixXd gain;
  /// z_ref (ny), e.g. the trim outputs; empty: zero.
  Eigen::VectorXd reference;

  /// False, with a message naming the field, for sizes that do not match a model with
  /// `num_inputs` inputs and `num_outputs` outputs or for non-finite entries.
  bool IsValid(int num_inputs, int num_outputs, std::string* error) const;
};

/// SimulateInnovationsForm in closed loop: the segment's inputs are the commands u_cmd,
/// `feedback` closes the loop as OutputFeedback describes, and the applied inputs u_k
/// are written to `inputs` (nu × N; the record's input channels). With an empty
/// feedback gain this is SimulateInnovationsForm and `inputs` is the segment's inputs.
/// Throws InputError for an invalid `feedback`, besides SimulateInnovationsForm's cases.
bool SimulateInnovationsForm(const Model& model, const Eigen::VectorXd& parameters,
                             const Segment& segment, const Eigen::MatrixXd& gain,
                             const Eigen::VectorXd& innovation_std_dev,
                             const OutputFeedback& feedback, const IntegratorOptions& integrator,
                             std::uint64_t seed, Eigen::MatrixXd* measurements,
                             Eigen::MatrixXd* inputs, std::string* message);

}  // namespace mlid

#endif  // MLID_PROCESS_NOISE_SHAPING_H_
