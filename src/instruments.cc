// SPDX-License-Identifier: Apache-2.0
#include "mlid/instruments.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include "mlid/error.h"

namespace mlid {

const char* ToString(InstrumentTerm::Kind kind) {
  switch (kind) {
    case InstrumentTerm::Kind::kBias:
      return "bias";
    case InstrumentTerm::Kind::kScale:
      return "scale";
    case InstrumentTerm::Kind::kDelay:
      return "delay";
  }
  return "unknown";
}

std::string InstrumentParameterName(const std::string& output, InstrumentTerm::Kind kind,
                                    const std::string& segment) {
  std::string name = output + "." + ToString(kind);
  if (!segment.empty()) name += "[" + segment + "]";
  return name;
}

InstrumentedModel::InstrumentedModel(std::shared_ptr<const Model> base,
                                     std::vector<InstrumentTerm> terms,
                                     std::vector<std::string> segment_names)
    : base_(std::move(base)), terms_(std::move(terms)) {
  if (!base_) throw InputError("instrument model: no base model");
  signature_ = base_->signature();
  const int ny = signature_.num_outputs();
  for (size_t t = 0; t < terms_.size(); ++t) {
    const InstrumentTerm& term = terms_[t];
    if (term.output < 0 || term.output >= ny) {
      throw InputError("instrument model: term " + std::to_string(t + 1) + " names output " +
                       std::to_string(term.output) + " of a model with " + std::to_string(ny) +
                       " outputs");
    }
    const std::string& output = signature_.outputs[term.output];
    if (term.segment >= 0 && term.segment >= static_cast<int>(segment_names.size())) {
      throw InputError("instrument model: the " + std::string(ToString(term.kind)) +
                       " of output '" + output + "' belongs to segment " +
                       std::to_string(term.segment + 1) + ", which has no name");
    }
    if (term.segment >= 0 && term.kind != InstrumentTerm::Kind::kBias) {
      throw InputError("instrument model: the " + std::string(ToString(term.kind)) +
                       " of output '" + output + "' cannot be per segment (only a bias can)");
    }
    for (size_t u = 0; u < t; ++u) {
      const InstrumentTerm& other = terms_[u];
      const bool both_bias = term.kind == InstrumentTerm::Kind::kBias && other.kind == term.kind;
      const bool clash = other.output == term.output && other.kind == term.kind &&
                         (!both_bias || other.segment == term.segment || other.segment < 0 ||
                          term.segment < 0);
      if (clash) {
        throw InputError("instrument model: output '" + output + "' has its " +
                         ToString(term.kind) + " twice");
      }
    }
    const std::string name = InstrumentParameterName(
        output, term.kind, term.segment >= 0 ? segment_names[term.segment] : std::string());
    if (IndexOf(signature_.parameters, name) >= 0) {
      throw InputError("instrument model: the parameter '" + name +
                       "' is already a parameter of the model");
    }
    signature_.parameters.push_back(name);
    segment_constant_ = segment_constant_ || term.segment >= 0;
  }
  if (segment_constant_) {
    if (IndexOf(signature_.constants, "instrument_segment") >= 0) {
      throw InputError("instrument model: the model already has a constant 'instrument_segment'");
    }
    signature_.constants.push_back("instrument_segment");
  }
}

InstrumentedModel::~InstrumentedModel() = default;

std::vector<OutputDelay> InstrumentedModel::output_delays() const {
  std::vector<OutputDelay> delays;
  for (size_t t = 0; t < terms_.size(); ++t) {
    if (terms_[t].kind == InstrumentTerm::Kind::kDelay) {
      delays.push_back({terms_[t].output, parameter_of(static_cast<int>(t))});
    }
  }
  return delays;
}

int InstrumentedModel::parameter_segment(int parameter) const {
  const int t = parameter - base_->num_parameters();
  return t >= 0 && t < static_cast<int>(terms_.size()) ? terms_[t].segment : -1;
}

// The base model's evaluator with the bias and scale terms applied to its outputs. The
// base reads the leading np_base entries of θ, of the parameter directions and of the
// constants, so those arrays pass through unchanged.
class InstrumentedModel::Evaluator : public ModelEvaluator {
 public:
  explicit Evaluator(const InstrumentedModel& m) : m_(m), base_(m.base_->NewEvaluator()) {
    const ModelSignature& b = m.base_->signature();
    nx_ = b.num_states();
    nu_ = b.num_inputs();
    ny_ = b.num_outputs();
    npb_ = b.num_parameters();
    np_ = m.signature_.num_parameters();
    nc_base_ = b.num_constants();
    base_->SetDimensions(nx_, ny_, npb_);
    jp_.resize(static_cast<size_t>(std::max(nx_, ny_)) * npb_);
  }

  bool Dynamics(const ModelPoint& point, double* xdot, const ModelJacobians& jac) override {
    ModelJacobians b = jac;
    b.wrt_parameters = jac.wrt_parameters != nullptr ? jp_.data() : nullptr;
    if (!base_->Dynamics(point, xdot, b)) return false;
    if (jac.wrt_parameters != nullptr) CopyParameterJacobian(nx_, jac.wrt_parameters);
    return true;
  }

  bool Outputs(const ModelPoint& point, double* y, const ModelJacobians& jac) override {
    ModelJacobians b = jac;
    b.wrt_parameters = jac.wrt_parameters != nullptr ? jp_.data() : nullptr;
    if (!base_->Outputs(point, y, b)) return false;
    if (jac.wrt_parameters != nullptr) CopyParameterJacobian(ny_, jac.wrt_parameters);
    const int segment = Segment(point);
    for (size_t t = 0; t < m_.terms_.size(); ++t) {
      const InstrumentTerm& term = m_.terms_[t];
      if (term.kind != InstrumentTerm::Kind::kScale) continue;
      const double s = point.parameters[m_.parameter_of(static_cast<int>(t))];
      const int i = term.output;
      if (jac.wrt_parameters != nullptr) {
        jac.wrt_parameters[i + m_.parameter_of(static_cast<int>(t)) * ny_] = y[i];
        for (int c = 0; c < npb_; ++c) jac.wrt_parameters[i + c * ny_] *= 1.0 + s;
      }
      if (jac.wrt_state != nullptr) {
        for (int c = 0; c < nx_; ++c) jac.wrt_state[i + c * ny_] *= 1.0 + s;
      }
      if (jac.wrt_input != nullptr) {
        for (int c = 0; c < nu_; ++c) jac.wrt_input[i + c * ny_] *= 1.0 + s;
      }
      y[i] *= 1.0 + s;
    }
    for (size_t t = 0; t < m_.terms_.size(); ++t) {
      const InstrumentTerm& term = m_.terms_[t];
      if (term.kind != InstrumentTerm::Kind::kBias) continue;
      if (term.segment >= 0 && term.segment != segment) continue;
      const int j = m_.parameter_of(static_cast<int>(t));
      y[term.output] += point.parameters[j];
      if (jac.wrt_parameters != nullptr) jac.wrt_parameters[term.output + j * ny_] = 1.0;
    }
    return AllFinite(y);
  }

  bool DynamicsTangent(const ModelPoint& point, const double* state_tangent,
                       const int* parameter_direction, int num_directions, double* xdot,
                       double* xdot_tangent) override {
    return base_->DynamicsTangent(point, state_tangent, parameter_direction, num_directions, xdot,
                                  xdot_tangent);
  }

  bool OutputsTangent(const ModelPoint& point, const double* state_tangent,
                      const int* parameter_direction, int num_directions, double* y,
                      double* y_tangent) override {
    if (!base_->OutputsTangent(point, state_tangent, parameter_direction, num_directions, y,
                               y_tangent)) {
      return false;
    }
    const int segment = Segment(point);
    for (size_t t = 0; t < m_.terms_.size(); ++t) {
      const InstrumentTerm& term = m_.terms_[t];
      if (term.kind != InstrumentTerm::Kind::kScale) continue;
      const int j = m_.parameter_of(static_cast<int>(t));
      const double s = point.parameters[j];
      const int i = term.output;
      for (int d = 0; d < num_directions; ++d) y_tangent[i + d * ny_] *= 1.0 + s;
      if (parameter_direction[j] >= 0) y_tangent[i + parameter_direction[j] * ny_] += y[i];
      y[i] *= 1.0 + s;
    }
    for (size_t t = 0; t < m_.terms_.size(); ++t) {
      const InstrumentTerm& term = m_.terms_[t];
      if (term.kind != InstrumentTerm::Kind::kBias) continue;
      if (term.segment >= 0 && term.segment != segment) continue;
      const int j = m_.parameter_of(static_cast<int>(t));
      y[term.output] += point.parameters[j];
      if (parameter_direction[j] >= 0) y_tangent[term.output + parameter_direction[j] * ny_] += 1.0;
    }
    return AllFinite(y);
  }

 private:
  // The base Jacobian (rows × np_base) into the wrapped one (rows × np), the instrument
  // columns zero.
  void CopyParameterJacobian(int rows, double* out) const {
    for (int c = 0; c < np_; ++c) {
      for (int r = 0; r < rows; ++r) {
        out[r + c * rows] = c < npb_ ? jp_[r + static_cast<size_t>(c) * rows] : 0.0;
      }
    }
  }

  int Segment(const ModelPoint& point) const {
    if (!m_.segment_constant_ || point.constants == nullptr) return -1;
    return static_cast<int>(std::lround(point.constants[nc_base_]));
  }

  bool AllFinite(const double* y) const {
    for (int i = 0; i < ny_; ++i) {
      if (!std::isfinite(y[i])) return false;
    }
    return true;
  }

  const InstrumentedModel& m_;
  std::unique_ptr<ModelEvaluator> base_;
  int nx_ = 0, nu_ = 0, ny_ = 0, npb_ = 0, np_ = 0, nc_base_ = 0;
  std::vector<double> jp_;
};

std::unique_ptr<ModelEvaluator> InstrumentedModel::NewEvaluator() const {
  return std::make_unique<Evaluator>(*this);
}

}  // namespace mlid
