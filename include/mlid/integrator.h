// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_INTEGRATOR_H_
#define MLID_INTEGRATOR_H_

#include <Eigen/Core>
#include <string>
#include <vector>

#include "mlid/model.h"
#include "mlid/option_fields.h"
#include "mlid/segment.h"

namespace mlid {

/// How the state equations are integrated between samples t_k and t_{k+1} = t_k + Δt.
///
/// kRungeKutta4 is the classical fourth-order Runge-Kutta method (Press et al.,
/// Numerical Recipes §17.1) taken in `substeps` equal steps h = Δt / substeps. The
/// input between samples is interpolated linearly, u(t_k + s Δt) = (1 − s) u_k + s u_{k+1}:
/// with one substep this is exactly the convention of the reference cases (u_k at the
/// start, ½(u_k + u_{k+1}) at both mid-points, u_{k+1} at the end; Jategaonkar 2015,
/// §3.6). kZeroOrderHold holds u_k over the whole interval instead.
///
/// kHeun is the second-order Heun (explicit trapezoidal) method, useful to check that
/// an answer does not depend on the integrator.
struct IntegratorOptions {
  enum class Method { kRungeKutta4, kHeun, kEuler };
  enum class InputInterpolation { kLinear, kZeroOrderHold };

  Method method = Method::kRungeKutta4;
  InputInterpolation input_interpolation = InputInterpolation::kLinear;
  /// Integration steps per sample interval; range [1, 1000].
  int substeps = 1;

  /// False (with a message naming the field, "integrator.substeps ...") when an option
  /// is out of range; *key is then the option's key ("substeps").
  bool IsValid(std::string* error, std::string* key) const;
  bool IsValid(std::string* error) const { return IsValid(error, nullptr); }

  /// The fields, their case-file keys, ranges and meanings (option_fields.h).
  template <class Self, class V>
  static void VisitFields(Self& o, V& v) {
    v.Choice({"method", "integrator"}, o.method,
             {{"rk4", Method::kRungeKutta4}, {"heun", Method::kHeun}, {"euler", Method::kEuler}},
             "integration method: rk4, heun or euler");
    v.Integer("substeps", o.substeps, 1, 1000, "integration steps per sample interval");
    v.Choice("input_interpolation", o.input_interpolation,
             {{"linear", InputInterpolation::kLinear},
              {"zero-order-hold", InputInterpolation::kZeroOrderHold}},
             "inputs between samples: linear or zero-order hold");
  }
};

const char* ToString(IntegratorOptions::Method method);
const char* ToString(IntegratorOptions::InputInterpolation interpolation);

/// The integrator's one-sample map with its tangents, the one discrete model that the
/// simulator (simulation.h), the filters (filter_error.h) and the EKF (extended_kalman.h)
/// share:
///
///   x_{k+1} = Φ(x_k, u_k, u_{k+1}, θ),   X_{k+1} = ∂Φ/∂x · X_k + ∂Φ/∂θ · E,
///
/// by the explicit Runge-Kutta method of IntegratorOptions in `substeps` equal steps,
/// the tangent carried through every stage (the forward-mode derivative of the discrete
/// map itself, exact to round-off). With X_k = I and no parameter directions the tangent
/// is the transition matrix Φ_k = ∂Φ/∂x. Owns scratch memory: one per thread.
class StepMap {
 public:
  /// `options` must be valid (IntegratorOptions::IsValid); nx states.
  StepMap(const IntegratorOptions& options, int num_states);

  /// Advances *x (nx) from sample k to k + 1 of `segment` (k + 1 < N; model time
  /// relative to the segment's first sample, inputs interpolated as the options say)
  /// with `evaluator` at `parameters` (np). With `tangent` (nx × ns) it advances X as
  /// well through ModelEvaluator::DynamicsTangent, whose `parameter_direction` (np
  /// entries: the column of X that θ_j seeds, or −1) gives E; without, only
  /// ModelEvaluator::Dynamics is called. False when f fails; *fail_time is then the
  /// failing stage's time [s] on the segment's time axis.
  bool Step(ModelEvaluator& evaluator, const Segment& segment, int k, const double* parameters,
            const int* parameter_direction, Eigen::VectorXd* x, Eigen::MatrixXd* tangent,
            double* fail_time);

  /// Step over part of the interval: advances *x from t_k + from · Δt to t_k + to · Δt
  /// (0 ≤ from ≤ to ≤ 1) in `substeps` equal steps of (to − from) Δt / substeps, the
  /// input interpolated within the sample interval as Step does (fraction from +
  /// (to − from) (i + c) / substeps at stage time c of step i). StepPart(…, 0, 1, …) is
  /// Step, bit for bit; a zero-length part leaves x and the tangent unchanged. The
  /// filter-error estimators split an interval at an instrument delay with it
  /// (docs/filter-error-ekf.md §12).
  bool StepPart(ModelEvaluator& evaluator, const Segment& segment, int k, double from, double to,
                const double* parameters, const int* parameter_direction, Eigen::VectorXd* x,
                Eigen::MatrixXd* tangent, double* fail_time);

 private:
  IntegratorOptions options_;
  int nx_;
  Eigen::MatrixXd k_;                       // nx × stages: the stage derivatives
  std::vector<Eigen::MatrixXd> k_tangent_;  // per stage nx × ns
  Eigen::VectorXd x_stage_, u_stage_;
  Eigen::MatrixXd x_stage_tangent_;
};

}  // namespace mlid

#endif  // MLID_INTEGRATOR_H_
