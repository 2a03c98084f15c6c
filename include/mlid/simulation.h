// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_SIMULATION_H_
#define MLID_SIMULATION_H_

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "mlid/integrator.h"
#include "mlid/model.h"
#include "mlid/record.h"
#include "mlid/segment.h"

namespace mlid {

/// The variables whose sensitivities a simulation carries: some parameters θ_j and
/// some initial-state elements x_0,i. The sensitivity columns are ordered
/// parameters first, then initial states, as listed.
struct SensitivityPattern {
  /// Indices into θ.
  std::vector<int> parameters;
  /// Indices into x(t_0).
  std::vector<int> initial_states;
  int size() const { return static_cast<int>(parameters.size() + initial_states.size()); }
};

/// Result of a simulation: ok, or the sample where the model could not be evaluated.
struct SimulationStatus {
  bool ok = true;
  /// 0-based sample at which evaluation failed (-1 when ok).
  int failed_sample = -1;
  /// What failed, naming segment and time.
  std::string message;
};

/// Integrates a model over a segment and evaluates its outputs,
///
///   x_{k+1} = Φ(x_k, u_k, u_{k+1}, θ),   y_k = h(x_k, u_k, θ),   y_0 = h(x(t_0), u_0, θ),
///
/// where Φ is the discrete map of the integrator (integrator.h). With a sensitivity
/// pattern it also propagates the exact derivatives of that discrete map,
///
///   S_{k+1} = ∂Φ/∂x S_k + ∂Φ/∂θ,   ∂y_k/∂(θ, x_0) = C_k S_k + D_k,
///
/// by differentiating every Runge-Kutta stage (stage Jacobians from the model), so
/// the output sensitivities equal those of the simulation that is actually run,
/// not of the continuous system (Jategaonkar 2015, §4.5 computes them by finite
/// differences instead).
///
/// A simulator owns the model evaluator and its scratch memory: one per thread.
class Simulator {
 public:
  Simulator(const Model& model, const IntegratorOptions& options);
  ~Simulator();
  Simulator(const Simulator&) = delete;
  Simulator& operator=(const Simulator&) = delete;

  /// Simulates `segment` with parameters θ (np) from initial state x0 (nx).
  /// `outputs` becomes ny × N. When `pattern` and `output_sensitivities` are given,
  /// the latter becomes (N · ny) × ns with the ny × ns block ∂y_k/∂(θ, x_0) of sample
  /// k in rows [k·ny, (k+1)·ny): stacked this way, the information matrix of a segment
  /// is one matrix product Sᵀ W S. `states` (optional) becomes nx × N.
  SimulationStatus Simulate(const Segment& segment, const Eigen::VectorXd& parameters,
                            const Eigen::VectorXd& initial_state, Eigen::MatrixXd* outputs,
                            const SensitivityPattern* pattern = nullptr,
                            Eigen::MatrixXd* output_sensitivities = nullptr,
                            Eigen::MatrixXd* states = nullptr);

 private:
  struct Workspace;
  const Model& model_;
  IntegratorOptions options_;
  std::unique_ptr<ModelEvaluator> evaluator_;
  std::unique_ptr<Workspace> work_;
};

/// Seeded measurement noise added to simulated outputs: zero-mean Gaussian with the
/// given standard deviation per output, optionally coloured by a first-order filter
/// n_k = a n_{k−1} + √(1 − a²) w_k, a = exp(−Δt/τ), which keeps the variance σ².
struct MeasurementNoise {
  /// σ per output [SI]; empty or zeros: no noise.
  Eigen::VectorXd std_dev;
  /// τ [s] of the colouring filter; 0 = white.
  double time_constant_s = 0.0;
  /// Seed of the std::mt19937_64 generator.
  std::uint64_t seed = 1;
};

/// Simulates a model on a segment's inputs and returns a record with the time axis,
/// the inputs (named by `input_channels`), the outputs with noise (named by
/// `output_channels`) and, when `with_states`, the states (named "state:<name>").
/// Throws InputError when a channel name appears twice, and when the simulation
/// fails (naming segment and time).
Record SimulateRecord(const Model& model, const Eigen::VectorXd& parameters, const Segment& segment,
                      const std::vector<std::string>& input_channels,
                      const std::vector<std::string>& output_channels,
                      const IntegratorOptions& integrator, const MeasurementNoise& noise,
                      bool with_states = false);

}  // namespace mlid

#endif  // MLID_SIMULATION_H_
