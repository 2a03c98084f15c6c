// SPDX-License-Identifier: Apache-2.0
#include "mlid/state_deletion.h"

#include <algorithm>
#include <utility>

#include "mlid/error.h"

namespace mlid {

FrozenStatesModel::FrozenStatesModel(std::shared_ptr<const Model> base,
                                     std::vector<std::string> states)
    : base_(std::move(base)) {
  if (!base_) throw InputError("state deletion: no base model");
  signature_ = base_->signature();
  for (const std::string& name : states) {
    const int i = IndexOf(base_->signature().states, name);
    if (i < 0) {
      throw InputError("state deletion: '" + name + "' is not a state of the model");
    }
    for (int j : states_) {
      if (j == i) throw InputError("state deletion: state '" + name + "' is named twice");
    }
    const std::string input = name + "_measured", flag = "freeze_" + name;
    if (IndexOf(signature_.inputs, input) >= 0 || IndexOf(signature_.constants, flag) >= 0) {
      throw InputError("state deletion: the model already has an input '" + input +
                       "' or a constant '" + flag + "'");
    }
    states_.push_back(i);
    signature_.inputs.push_back(input);
    signature_.constants.push_back(flag);
  }
}

FrozenStatesModel::~FrozenStatesModel() = default;

// The base evaluated at the state with every frozen element replaced by its measurement;
// the Jacobians rearranged: a frozen state's column becomes its input's, its row (ẋ_i = 0)
// is zero.
class FrozenStatesModel::Evaluator : public ModelEvaluator {
 public:
  explicit Evaluator(const FrozenStatesModel& m) : m_(m), base_(m.base_->NewEvaluator()) {
    const ModelSignature& b = m.base_->signature();
    nx_ = b.num_states();
    nub_ = b.num_inputs();
    nu_ = m.signature_.num_inputs();
    ny_ = b.num_outputs();
    np_ = b.num_parameters();
    ncb_ = b.num_constants();
    base_->SetDimensions(nx_, ny_, np_);
    x_.resize(nx_);
    const int rows = std::max(nx_, ny_);
    jx_.resize(static_cast<size_t>(rows) * nx_);
    ju_.resize(static_cast<size_t>(rows) * nub_);
  }

  bool Dynamics(const ModelPoint& point, double* xdot, const ModelJacobians& jac) override {
    if (!Evaluate(true, point, xdot, jac)) return false;
    for (size_t k = 0; k < m_.states_.size(); ++k) {
      if (!Frozen(point, k)) continue;
      const int i = m_.states_[k];
      xdot[i] = 0.0;
      if (jac.wrt_state != nullptr) {
        for (int c = 0; c < nx_; ++c) jac.wrt_state[i + c * nx_] = 0.0;
      }
      if (jac.wrt_input != nullptr) {
        for (int c = 0; c < nu_; ++c) jac.wrt_input[i + c * nx_] = 0.0;
      }
      if (jac.wrt_parameters != nullptr) {
        for (int c = 0; c < np_; ++c) jac.wrt_parameters[i + c * nx_] = 0.0;
      }
    }
    return true;
  }

  bool Outputs(const ModelPoint& point, double* y, const ModelJacobians& jac) override {
    return Evaluate(false, point, y, jac);
  }

 private:
  bool Frozen(const ModelPoint& point, size_t k) const {
    return point.constants != nullptr && point.constants[ncb_ + k] != 0.0;
  }

  // f or h of the base at the substituted state; Jacobians of nrows = nx or ny rows.
  bool Evaluate(bool dynamics, const ModelPoint& point, double* value, const ModelJacobians& jac) {
    for (int i = 0; i < nx_; ++i) x_[i] = point.state[i];
    bool any = false;
    for (size_t k = 0; k < m_.states_.size(); ++k) {
      if (!Frozen(point, k)) continue;
      x_[m_.states_[k]] = point.input[nub_ + k];
      any = true;
    }
    ModelPoint p = point;
    p.state = x_.data();
    ModelJacobians b;
    const bool want_x = jac.wrt_state != nullptr, want_u = jac.wrt_input != nullptr;
    b.wrt_state = want_x || want_u ? jx_.data() : nullptr;
    b.wrt_input = want_u ? ju_.data() : nullptr;
    b.wrt_parameters = jac.wrt_parameters;
    const bool ok = dynamics ? base_->Dynamics(p, value, b) : base_->Outputs(p, value, b);
    if (!ok) return false;
    const int rows = dynamics ? nx_ : ny_;
    if (want_u) {
      for (int c = 0; c < nu_; ++c) {
        for (int r = 0; r < rows; ++r) {
          jac.wrt_input[r + c * rows] = c < nub_ ? ju_[r + static_cast<size_t>(c) * rows] : 0.0;
        }
      }
    }
    if (want_x) {
      for (int c = 0; c < nx_; ++c) {
        for (int r = 0; r < rows; ++r) jac.wrt_state[r + c * rows] = jx_[r + c * rows];
      }
    }
    if (!any) return true;
    for (size_t k = 0; k < m_.states_.size(); ++k) {
      if (!Frozen(point, k)) continue;
      const int i = m_.states_[k];
      for (int r = 0; r < rows; ++r) {
        if (want_u) jac.wrt_input[r + (nub_ + static_cast<int>(k)) * rows] = jx_[r + i * rows];
        if (want_x) jac.wrt_state[r + i * rows] = 0.0;
      }
    }
    return true;
  }

  const FrozenStatesModel& m_;
  std::unique_ptr<ModelEvaluator> base_;
  int nx_ = 0, nub_ = 0, nu_ = 0, ny_ = 0, np_ = 0, ncb_ = 0;
  std::vector<double> x_, jx_, ju_;
};

std::unique_ptr<ModelEvaluator> FrozenStatesModel::NewEvaluator() const {
  return std::make_unique<Evaluator>(*this);
}

}  // namespace mlid
