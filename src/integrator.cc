// SPDX-License-Identifier: Apache-2.0
#include "mlid/integrator.h"

namespace mlid {
namespace {

// Explicit Runge-Kutta tableau: stage i evaluates f at x + h Σ_{j<i} a[i][j] k_j and
// time fraction c[i]; the step is x + h Σ b[i] k_i.
struct Tableau {
  int stages;
  double a[4][4];
  double b[4];
  double c[4];
};

const Tableau& TableauFor(IntegratorOptions::Method method) {
  static const Tableau kRk4 = {4,
                               {{0, 0, 0, 0}, {0.5, 0, 0, 0}, {0, 0.5, 0, 0}, {0, 0, 1, 0}},
                               {1.0 / 6, 1.0 / 3, 1.0 / 3, 1.0 / 6},
                               {0, 0.5, 0.5, 1}};
  static const Tableau kHeun = {2, {{0, 0, 0, 0}, {1, 0, 0, 0}, {0}, {0}}, {0.5, 0.5}, {0, 1}};
  static const Tableau kEuler = {1, {{0}}, {1}, {0}};
  switch (method) {
    case IntegratorOptions::Method::kHeun:
      return kHeun;
    case IntegratorOptions::Method::kEuler:
      return kEuler;
    case IntegratorOptions::Method::kRungeKutta4:
      break;
  }
  return kRk4;
}

}  // namespace

bool IntegratorOptions::IsValid(std::string* error, std::string* key) const {
  return ValidateFields(*this, error, key, "integrator.");
}

const char* ToString(IntegratorOptions::Method method) {
  switch (method) {
    case IntegratorOptions::Method::kRungeKutta4:
      return "rk4";
    case IntegratorOptions::Method::kHeun:
      return "heun";
    case IntegratorOptions::Method::kEuler:
      return "euler";
  }
  return "unknown";
}

const char* ToString(IntegratorOptions::InputInterpolation interpolation) {
  switch (interpolation) {
    case IntegratorOptions::InputInterpolation::kLinear:
      return "linear";
    case IntegratorOptions::InputInterpolation::kZeroOrderHold:
      return "zero-order-hold";
  }
  return "unknown";
}

StepMap::StepMap(const IntegratorOptions& options, int num_states)
    : options_(options), nx_(num_states), k_(num_states, 4), x_stage_(num_states) {}

bool StepMap::Step(ModelEvaluator& evaluator, const Segment& segment, int k,
                   const double* parameters, const int* parameter_direction, Eigen::VectorXd* x,
                   Eigen::MatrixXd* tangent, double* fail_time) {
  return StepPart(evaluator, segment, k, 0.0, 1.0, parameters, parameter_direction, x, tangent,
                  fail_time);
}

bool StepMap::StepPart(ModelEvaluator& evaluator, const Segment& segment, int k, double from,
                       double to, const double* parameters, const int* parameter_direction,
                       Eigen::VectorXd* x, Eigen::MatrixXd* tangent, double* fail_time) {
  const Tableau& tab = TableauFor(options_.method);
  const int substeps = options_.substeps;
  const double dt = segment.sample_time_s;
  // With from = 0 and to = 1 every expression below is Step's to the last bit.
  const double part = to - from;
  const double h = part * dt / substeps;
  const double t0 = segment.time_s[0];
  const bool zoh =
      options_.input_interpolation == IntegratorOptions::InputInterpolation::kZeroOrderHold;
  const bool inputs = segment.inputs.rows() > 0;
  const auto u0 = segment.inputs.col(k);
  const auto u1 = segment.inputs.col(k + 1);
  const int ns = tangent ? static_cast<int>(tangent->cols()) : 0;
  if (tangent && (static_cast<int>(k_tangent_.size()) != tab.stages ||
                  k_tangent_[0].rows() != nx_ || k_tangent_[0].cols() != ns)) {
    k_tangent_.assign(tab.stages, Eigen::MatrixXd(nx_, ns));
    x_stage_tangent_.resize(nx_, ns);
  }
  ModelPoint point;
  point.parameters = parameters;
  point.constants = segment.constants.size() ? segment.constants.data() : nullptr;
  for (int sub = 0; sub < substeps; ++sub) {
    for (int st = 0; st < tab.stages; ++st) {
      x_stage_ = *x;
      if (tangent) x_stage_tangent_ = *tangent;
      for (int j = 0; j < st; ++j) {
        if (tab.a[st][j] == 0.0) continue;
        x_stage_.noalias() += (h * tab.a[st][j]) * k_.col(j);
        if (tangent) x_stage_tangent_.noalias() += (h * tab.a[st][j]) * k_tangent_[j];
      }
      const double frac = from + part * ((sub + tab.c[st]) / substeps);
      if (zoh || !inputs) {
        u_stage_ = u0;
      } else {
        u_stage_ = (1.0 - frac) * u0 + frac * u1;
      }
      point.time_s = segment.time_s[k] - t0 + frac * dt;
      point.state = x_stage_.data();
      point.input = u_stage_.data();
      const bool ok =
          tangent ? evaluator.DynamicsTangent(point, x_stage_tangent_.data(), parameter_direction,
                                              ns, k_.col(st).data(), k_tangent_[st].data())
                  : evaluator.Dynamics(point, k_.col(st).data(), {});
      if (!ok) {
        *fail_time = segment.time_s[k] + frac * dt;
        return false;
      }
    }
    for (int st = 0; st < tab.stages; ++st) {
      x->noalias() += (h * tab.b[st]) * k_.col(st);
      if (tangent) tangent->noalias() += (h * tab.b[st]) * k_tangent_[st];
    }
  }
  return true;
}

}  // namespace mlid
