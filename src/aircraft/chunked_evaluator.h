// SPDX-License-Identifier: Apache-2.0
// Jacobians of the aircraft-family models (AircraftModel, RigModel) by chunked forward-mode
// AD: the variables (x, u, θ) are seeded kChunk at a time, so a derivative set with any
// number of parameters is differentiated with one fixed-width jet type.
#ifndef MLID_SRC_AIRCRAFT_CHUNKED_EVALUATOR_H_
#define MLID_SRC_AIRCRAFT_CHUNKED_EVALUATOR_H_

#include <ceres/jet.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "mlid/model.h"

namespace mlid::aircraft::internal {

constexpr int kChunk = 16;
using ChunkJet = ceres::Jet<double, kChunk>;

// Evaluates a model class M that provides `template <typename T> bool Evaluate(x, u, θ,
// ẋ, y) const` (instantiated for double and ChunkJet) and jacobian_method(): plain doubles
// without Jacobians; with them, chunked jets (exact) or central differences (explicit, for
// black-box aerodynamics).
template <class M>
class ChunkedEvaluator final : public ModelEvaluator {
 public:
  explicit ChunkedEvaluator(const M& model)
      : model_(model),
        nx_(model.num_states()),
        nu_(model.num_inputs()),
        np_(model.num_parameters()),
        ny_(model.num_outputs()),
        central_(model.jacobian_method() == Model::JacobianMethod::kCentralDifference),
        xdot_(nx_),
        y_(ny_),
        xdot2_(nx_),
        y2_(ny_),
        variables_(nx_ + nu_ + np_),
        jx_(nx_),
        ju_(nu_),
        jp_(np_),
        jxdot_(nx_),
        jy_(ny_) {}

  bool Dynamics(const ModelPoint& point, double* xdot, const ModelJacobians& jac) override {
    return Run(point, true, xdot, jac);
  }
  bool Outputs(const ModelPoint& point, double* y, const ModelJacobians& jac) override {
    return Run(point, false, y, jac);
  }
  // Sensitivity propagation: up to kChunk directions in one jet pass, seeded with the
  // state tangents and the parameters' unit directions (no Jacobian is formed).
  bool DynamicsTangent(const ModelPoint& point, const double* state_tangent,
                       const int* parameter_direction, int num_directions, double* xdot,
                       double* xdot_tangent) override {
    if (central_ || num_directions > kChunk) {
      return ModelEvaluator::DynamicsTangent(point, state_tangent, parameter_direction,
                                             num_directions, xdot, xdot_tangent);
    }
    return Tangent(point, true, state_tangent, parameter_direction, num_directions, xdot,
                   xdot_tangent);
  }
  bool OutputsTangent(const ModelPoint& point, const double* state_tangent,
                      const int* parameter_direction, int num_directions, double* y,
                      double* y_tangent) override {
    if (central_ || num_directions > kChunk) {
      return ModelEvaluator::OutputsTangent(point, state_tangent, parameter_direction,
                                            num_directions, y, y_tangent);
    }
    return Tangent(point, false, state_tangent, parameter_direction, num_directions, y, y_tangent);
  }

 private:
  bool Plain(const double* x, const double* u, const double* p, double* xdot, double* y) {
    if (!model_.template Evaluate<double>(x, u, p, xdot, y)) return false;
    for (int i = 0; i < nx_; ++i) {
      if (!std::isfinite(xdot[i])) return false;
    }
    for (int i = 0; i < ny_; ++i) {
      if (!std::isfinite(y[i])) return false;
    }
    return true;
  }

  // Column `c` of the stacked Jacobian [∂/∂x ∂/∂u ∂/∂θ] of the rows of f or h.
  static void Store(const ModelJacobians& jac, int rows, int nx, int nu, int c, int r,
                    double value) {
    if (c < nx) {
      if (jac.wrt_state) jac.wrt_state[r + c * rows] = value;
    } else if (c < nx + nu) {
      if (jac.wrt_input) jac.wrt_input[r + (c - nx) * rows] = value;
    } else if (jac.wrt_parameters) {
      jac.wrt_parameters[r + (c - nx - nu) * rows] = value;
    }
  }

  bool Run(const ModelPoint& point, bool dynamics, double* out, const ModelJacobians& jac) {
    const double* x = point.state;
    const double* u = point.input;
    const double* p = point.parameters;
    if (!Plain(x, u, p, xdot_.data(), y_.data())) return false;
    const int rows = dynamics ? nx_ : ny_;
    const double* value = dynamics ? xdot_.data() : y_.data();
    for (int r = 0; r < rows; ++r) out[r] = value[r];
    if (!jac.any()) return true;
    const int nv = nx_ + nu_ + np_;
    if (central_) {
      for (int i = 0; i < nx_; ++i) variables_[i] = x[i];
      for (int i = 0; i < nu_; ++i) variables_[nx_ + i] = u[i];
      for (int i = 0; i < np_; ++i) variables_[nx_ + nu_ + i] = p[i];
      for (int c = 0; c < nv; ++c) {
        const double v0 = variables_[c];
        const double h = 1e-6 * std::max(std::abs(v0), 1.0);
        variables_[c] = v0 + h;
        if (!PlainFromVariables(xdot_.data(), y_.data())) return false;
        variables_[c] = v0 - h;
        if (!PlainFromVariables(xdot2_.data(), y2_.data())) return false;
        variables_[c] = v0;
        const double* plus = dynamics ? xdot_.data() : y_.data();
        const double* minus = dynamics ? xdot2_.data() : y2_.data();
        for (int r = 0; r < rows; ++r) {
          Store(jac, rows, nx_, nu_, c, r, (plus[r] - minus[r]) / (2.0 * h));
        }
      }
      return true;
    }
    for (int first = 0; first < nv; first += kChunk) {
      auto seed = [&](ChunkJet* jets, const double* values, int n, int offset) {
        for (int i = 0; i < n; ++i) {
          jets[i] = ChunkJet(values[i]);
          const int c = offset + i - first;
          if (c >= 0 && c < kChunk) jets[i].v[c] = 1.0;
        }
      };
      seed(jx_.data(), x, nx_, 0);
      seed(ju_.data(), u, nu_, nx_);
      seed(jp_.data(), p, np_, nx_ + nu_);
      if (!model_.template Evaluate<ChunkJet>(jx_.data(), ju_.data(), jp_.data(), jxdot_.data(),
                                              jy_.data())) {
        return false;
      }
      const ChunkJet* result = dynamics ? jxdot_.data() : jy_.data();
      const int last = std::min(nv, first + kChunk);
      for (int r = 0; r < rows; ++r) {
        for (int c = first; c < last; ++c) {
          const double d = result[r].v[c - first];
          if (!std::isfinite(d)) return false;
          Store(jac, rows, nx_, nu_, c, r, d);
        }
      }
    }
    return true;
  }

  bool Tangent(const ModelPoint& point, bool dynamics, const double* state_tangent,
               const int* parameter_direction, int ns, double* value, double* tangent) {
    for (int i = 0; i < nx_; ++i) {
      jx_[i] = ChunkJet(point.state[i]);
      for (int d = 0; d < ns; ++d) jx_[i].v[d] = state_tangent[i + d * nx_];
    }
    for (int i = 0; i < nu_; ++i) ju_[i] = ChunkJet(point.input[i]);
    for (int j = 0; j < np_; ++j) {
      jp_[j] = ChunkJet(point.parameters[j]);
      if (parameter_direction[j] >= 0) jp_[j].v[parameter_direction[j]] = 1.0;
    }
    if (!model_.template Evaluate<ChunkJet>(jx_.data(), ju_.data(), jp_.data(), jxdot_.data(),
                                            jy_.data())) {
      return false;
    }
    const ChunkJet* result = dynamics ? jxdot_.data() : jy_.data();
    const int rows = dynamics ? nx_ : ny_;
    for (int r = 0; r < rows; ++r) {
      value[r] = result[r].a;
      if (!std::isfinite(value[r])) return false;
      for (int d = 0; d < ns; ++d) {
        tangent[r + d * rows] = result[r].v[d];
        if (!std::isfinite(tangent[r + d * rows])) return false;
      }
    }
    return true;
  }

  bool PlainFromVariables(double* xdot, double* y) {
    return Plain(variables_.data(), variables_.data() + nx_, variables_.data() + nx_ + nu_, xdot,
                 y);
  }

  const M& model_;
  const int nx_, nu_, np_, ny_;
  const bool central_;
  std::vector<double> xdot_, y_, xdot2_, y2_, variables_;
  std::vector<ChunkJet> jx_, ju_, jp_, jxdot_, jy_;
};

}  // namespace mlid::aircraft::internal

#endif  // MLID_SRC_AIRCRAFT_CHUNKED_EVALUATOR_H_
