// SPDX-License-Identifier: Apache-2.0
// What the filter-error estimators share: variable packing, the linearisation-point
// check, the Runge-Kutta step with tangents and the per-segment run record.
#ifndef MLID_FILTER_ERROR_COMMON_H_
#define MLID_FILTER_ERROR_COMMON_H_

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <complex>
#include <cstdio>
#include <limits>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "mlid/error.h"
#include "mlid/filter_error.h"
#include "mlid/kalman.h"
#include "mlid/statistics.h"

namespace mlid::filter_error {

// Writes the start values, bounds and labels of the free entries `free` of `set` into the
// variables from index v on; returns the index after them.
int PackVariables(const ParameterSet& set, const std::vector<int>& free, int v,
                  Eigen::VectorXd* start, Eigen::VectorXd* lower, Eigen::VectorXd* upper,
                  std::vector<std::string>* labels);

// A chosen linearisation point must fit the model (FilterErrorOptions::linearization_state).
void CheckLinearizationPoint(const FilterErrorOptions& o, int nx, int nu);

// Explicit Runge-Kutta tableaux as in simulation.cc (the prediction must be the
// same discrete map as the output-error simulation).
struct Tableau {
  int stages;
  double a[4][4];
  double b[4];
  double c[4];
};

const Tableau& TableauFor(IntegratorOptions::Method method);

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// x ← Φ(x, u_k, u_{k+1}, θ) with the tangent X ← ∂Φ/∂x X + ∂Φ/∂θ E (columns `direction`
// as in ModelEvaluator::DynamicsTangent), the integrator's map as simulation.cc runs it.
class TangentStep {
 public:
  TangentStep(ModelEvaluator& evaluator, const IntegratorOptions& options, int nx)
      : evaluator_(evaluator), options_(options), tab_(TableauFor(options.method)), nx_(nx) {
    k_.resize(nx, 4);
    xi_.resize(nx);
  }

  bool Step(const Segment& seg, int k, const double* theta, const int* direction, int ns,
            Eigen::VectorXd* x, Eigen::MatrixXd* tangent, double* fail_time) {
    const int substeps = options_.substeps;
    const double dt = seg.sample_time_s;
    const double h = dt / substeps;
    const bool zoh =
        options_.input_interpolation == IntegratorOptions::InputInterpolation::kZeroOrderHold;
    const auto u0 = seg.inputs.col(k);
    const auto u1 = seg.inputs.col(k + 1);
    if (static_cast<int>(kt_.size()) != tab_.stages || kt_[0].cols() != ns) {
      kt_.assign(tab_.stages, Eigen::MatrixXd(nx_, ns));
      xti_.resize(nx_, ns);
    }
    ModelPoint point;
    point.parameters = theta;
    point.constants = seg.constants.size() ? seg.constants.data() : nullptr;
    for (int sub = 0; sub < substeps; ++sub) {
      for (int st = 0; st < tab_.stages; ++st) {
        xi_ = *x;
        xti_ = *tangent;
        for (int j = 0; j < st; ++j) {
          if (tab_.a[st][j] == 0.0) continue;
          xi_.noalias() += (h * tab_.a[st][j]) * k_.col(j);
          xti_.noalias() += (h * tab_.a[st][j]) * kt_[j];
        }
        const double frac = (sub + tab_.c[st]) / substeps;
        if (zoh || seg.inputs.rows() == 0) {
          ui_ = u0;
        } else {
          ui_ = (1.0 - frac) * u0 + frac * u1;
        }
        point.time_s = seg.time_s[k] - seg.time_s[0] + frac * dt;
        point.state = xi_.data();
        point.input = ui_.data();
        if (!evaluator_.DynamicsTangent(point, xti_.data(), direction, ns, k_.col(st).data(),
                                        kt_[st].data())) {
          *fail_time = seg.time_s[k] + frac * dt;
          return false;
        }
      }
      for (int st = 0; st < tab_.stages; ++st) {
        x->noalias() += (h * tab_.b[st]) * k_.col(st);
        tangent->noalias() += (h * tab_.b[st]) * kt_[st];
      }
    }
    return true;
  }

 private:
  ModelEvaluator& evaluator_;
  IntegratorOptions options_;
  const Tableau& tab_;
  int nx_;
  Eigen::MatrixXd k_, xti_;
  std::vector<Eigen::MatrixXd> kt_;
  Eigen::VectorXd xi_, ui_;
};

// What one segment's filter run leaves behind: the per-sample innovations and their
// covariances, and (with derivatives) their sensitivities along the segment's directions.
struct SegmentRun {
  Eigen::MatrixXd innovations, outputs;          // ny × N
  std::vector<Eigen::MatrixXd> covariances;      // B_k
  Eigen::MatrixXd innovation_sensitivities;      // (N · ny) × m
  std::vector<Eigen::MatrixXd> covariance_sens;  // [k · m + d], ny × ny; [d] when constant
  // How B_k and ∂B_k/∂p are held: one per sample (the EKF), or one for the whole
  // segment (the steady-state filter).
  enum class Covariance { kPerSample, kConstant };
  Covariance covariance = Covariance::kPerSample;
  double cost = 0.0, nis_sum = 0.0;
  std::vector<int> exceedances;
};

}  // namespace mlid::filter_error

#endif  // MLID_FILTER_ERROR_COMMON_H_
