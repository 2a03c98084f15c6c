// SPDX-License-Identifier: Apache-2.0
#include "mlid/model.h"

#include <stdexcept>
#include <utility>

namespace mlid {

namespace {

class SelectedOutputsModel final : public Model {
 public:
  SelectedOutputsModel(std::shared_ptr<const Model> base, std::vector<int> outputs,
                       std::vector<int> surfaces)
      : base_(std::move(base)), rows_(std::move(outputs)), surfaces_(std::move(surfaces)) {
    signature_ = base_->signature();
    signature_.outputs.clear();
    std::vector<bool> taken(base_->num_outputs(), false);
    for (int i : rows_) {
      if (i < 0 || i >= base_->num_outputs() || taken[i]) {
        throw std::invalid_argument("SelectOutputs: output index " + std::to_string(i) +
                                    " is out of range or repeated");
      }
      taken[i] = true;
      signature_.outputs.push_back(base_->signature().outputs[i]);
    }
    std::vector<bool> echoed(base_->num_inputs(), false);
    for (int j : surfaces_) {
      if (j < 0 || j >= base_->num_inputs() || echoed[j]) {
        throw std::invalid_argument("SelectOutputs: surface input index " + std::to_string(j) +
                                    " is out of range or repeated");
      }
      echoed[j] = true;
      signature_.outputs.push_back(base_->signature().inputs[j] + "_surface");
    }
  }
  const ModelSignature& signature() const override { return signature_; }
  const std::shared_ptr<const Model>& base() const { return base_; }
  const std::vector<int>& rows() const { return rows_; }
  const std::vector<int>& surfaces() const { return surfaces_; }
  JacobianMethod jacobian_method() const override { return base_->jacobian_method(); }
  std::vector<OutputDelay> output_delays() const override {
    std::vector<OutputDelay> kept;
    for (const OutputDelay& d : base_->output_delays()) {
      for (size_t r = 0; r < rows_.size(); ++r) {
        if (rows_[r] == d.output) kept.push_back({static_cast<int>(r), d.parameter});
      }
    }
    return kept;
  }
  int parameter_segment(int parameter) const override {
    return base_->parameter_segment(parameter);
  }
  std::unique_ptr<ModelEvaluator> NewEvaluator() const override;

 private:
  friend class SelectedOutputsEvaluator;
  std::shared_ptr<const Model> base_;
  std::vector<int> rows_, surfaces_;
  ModelSignature signature_;
};

// The base's evaluator; outputs evaluated in full, then the chosen rows copied.
class SelectedOutputsEvaluator final : public ModelEvaluator {
 public:
  explicit SelectedOutputsEvaluator(const SelectedOutputsModel& m)
      : m_(m), base_(m.base_->NewEvaluator()) {
    const ModelSignature& b = m.base_->signature();
    nx_ = b.num_states();
    nu_ = b.num_inputs();
    np_ = b.num_parameters();
    nyb_ = b.num_outputs();
    base_->SetDimensions(nx_, nyb_, np_);
    y_.resize(nyb_);
    hx_.resize(static_cast<size_t>(nyb_) * nx_);
    hu_.resize(static_cast<size_t>(nyb_) * nu_);
    hp_.resize(static_cast<size_t>(nyb_) * np_);
  }
  bool Dynamics(const ModelPoint& point, double* xdot, const ModelJacobians& jac) override {
    return base_->Dynamics(point, xdot, jac);
  }
  bool DynamicsTangent(const ModelPoint& point, const double* state_tangent,
                       const int* parameter_direction, int num_directions, double* xdot,
                       double* xdot_tangent) override {
    return base_->DynamicsTangent(point, state_tangent, parameter_direction, num_directions, xdot,
                                  xdot_tangent);
  }
  bool Outputs(const ModelPoint& point, double* y, const ModelJacobians& jac) override {
    ModelJacobians b;
    b.wrt_state = jac.wrt_state ? hx_.data() : nullptr;
    b.wrt_input = jac.wrt_input ? hu_.data() : nullptr;
    b.wrt_parameters = jac.wrt_parameters ? hp_.data() : nullptr;
    if (!base_->Outputs(point, y_.data(), b)) return false;
    const int nr = static_cast<int>(m_.rows_.size());
    const int ny = nr + static_cast<int>(m_.surfaces_.size());
    for (int r = 0; r < nr; ++r) {
      const int i = m_.rows_[r];
      y[r] = y_[i];
      for (int c = 0; jac.wrt_state && c < nx_; ++c) jac.wrt_state[r + c * ny] = hx_[i + c * nyb_];
      for (int c = 0; jac.wrt_input && c < nu_; ++c) jac.wrt_input[r + c * ny] = hu_[i + c * nyb_];
      for (int c = 0; jac.wrt_parameters && c < np_; ++c) {
        jac.wrt_parameters[r + c * ny] = hp_[i + c * nyb_];
      }
    }
    // A surface row: y = u_j, whose only derivative is ∂y/∂u_j = 1.
    for (int r = nr; r < ny; ++r) {
      const int j = m_.surfaces_[r - nr];
      y[r] = point.input[j];
      for (int c = 0; jac.wrt_state && c < nx_; ++c) jac.wrt_state[r + c * ny] = 0.0;
      for (int c = 0; jac.wrt_input && c < nu_; ++c) jac.wrt_input[r + c * ny] = c == j ? 1.0 : 0.0;
      for (int c = 0; jac.wrt_parameters && c < np_; ++c) jac.wrt_parameters[r + c * ny] = 0.0;
    }
    return true;
  }
  bool OutputsTangent(const ModelPoint& point, const double* state_tangent,
                      const int* parameter_direction, int num_directions, double* y,
                      double* y_tangent) override {
    yt_.resize(static_cast<size_t>(nyb_) * num_directions);
    if (!base_->OutputsTangent(point, state_tangent, parameter_direction, num_directions, y_.data(),
                               yt_.data())) {
      return false;
    }
    const int nr = static_cast<int>(m_.rows_.size());
    const int ny = nr + static_cast<int>(m_.surfaces_.size());
    for (int r = 0; r < nr; ++r) {
      const int i = m_.rows_[r];
      y[r] = y_[i];
      for (int d = 0; d < num_directions; ++d) y_tangent[r + d * ny] = yt_[i + d * nyb_];
    }
    // A surface row depends on neither the state nor θ.
    for (int r = nr; r < ny; ++r) {
      y[r] = point.input[m_.surfaces_[r - nr]];
      for (int d = 0; d < num_directions; ++d) y_tangent[r + d * ny] = 0.0;
    }
    return true;
  }

 private:
  const SelectedOutputsModel& m_;
  std::unique_ptr<ModelEvaluator> base_;
  int nx_ = 0, nu_ = 0, np_ = 0, nyb_ = 0;
  std::vector<double> y_, hx_, hu_, hp_, yt_;
};

std::unique_ptr<ModelEvaluator> SelectedOutputsModel::NewEvaluator() const {
  return std::make_unique<SelectedOutputsEvaluator>(*this);
}

}  // namespace

std::shared_ptr<const Model> SelectOutputs(std::shared_ptr<const Model> base,
                                           std::vector<int> outputs, std::vector<int> surfaces) {
  return std::make_shared<SelectedOutputsModel>(std::move(base), std::move(outputs),
                                                std::move(surfaces));
}

std::shared_ptr<const Model> SelectedOutputsBase(const Model& model, std::vector<int>* outputs,
                                                 std::vector<int>* surfaces) {
  const auto* selected = dynamic_cast<const SelectedOutputsModel*>(&model);
  if (selected == nullptr) return nullptr;
  if (outputs != nullptr) *outputs = selected->rows();
  if (surfaces != nullptr) *surfaces = selected->surfaces();
  return selected->base();
}

int IndexOf(const std::vector<std::string>& names, const std::string& name) {
  for (size_t i = 0; i < names.size(); ++i) {
    if (names[i] == name) return static_cast<int>(i);
  }
  return -1;
}

bool ModelEvaluator::DynamicsTangent(const ModelPoint& point, const double* state_tangent,
                                     const int* parameter_direction, int num_directions,
                                     double* state_derivative, double* state_derivative_tangent) {
  return Tangent(true, point, state_tangent, parameter_direction, num_directions, state_derivative,
                 state_derivative_tangent);
}

bool ModelEvaluator::OutputsTangent(const ModelPoint& point, const double* state_tangent,
                                    const int* parameter_direction, int num_directions,
                                    double* output, double* output_tangent) {
  return Tangent(false, point, state_tangent, parameter_direction, num_directions, output,
                 output_tangent);
}

bool ModelEvaluator::Tangent(bool dynamics, const ModelPoint& point, const double* x_tangent,
                             const int* parameter_direction, int ns, double* value,
                             double* tangent) {
  if (nx_ < 0) {
    throw std::logic_error(
        "ModelEvaluator: SetDimensions was not called by the model's NewEvaluator");
  }
  const int rows = dynamics ? nx_ : ny_;
  jacobian_state_.resize(static_cast<size_t>(rows) * nx_);
  jacobian_parameters_.resize(static_cast<size_t>(rows) * np_);
  ModelJacobians jac;
  jac.wrt_state = jacobian_state_.data();
  jac.wrt_parameters = jacobian_parameters_.data();
  const bool ok = dynamics ? Dynamics(point, value, jac) : Outputs(point, value, jac);
  if (!ok) return false;
  for (int d = 0; d < ns; ++d) {
    for (int r = 0; r < rows; ++r) {
      double sum = 0.0;
      for (int c = 0; c < nx_; ++c) sum += jacobian_state_[r + c * rows] * x_tangent[c + d * nx_];
      tangent[r + d * rows] = sum;
    }
  }
  for (int j = 0; j < np_; ++j) {
    const int d = parameter_direction[j];
    if (d < 0) continue;
    for (int r = 0; r < rows; ++r) tangent[r + d * rows] += jacobian_parameters_[r + j * rows];
  }
  return true;
}

const char* ToString(Model::JacobianMethod method) {
  switch (method) {
    case Model::JacobianMethod::kAutomatic:
      return "automatic differentiation";
    case Model::JacobianMethod::kAnalytic:
      return "analytic";
    case Model::JacobianMethod::kCentralDifference:
      return "central differences";
  }
  return "unknown";
}

}  // namespace mlid
