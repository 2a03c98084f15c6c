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
    case InstrumentTerm::Kind::kPositionX:
      return "x";
    case InstrumentTerm::Kind::kPositionY:
      return "y";
    case InstrumentTerm::Kind::kPositionZ:
      return "z";
  }
  return "unknown";
}

bool IsPosition(InstrumentTerm::Kind kind) {
  return kind == InstrumentTerm::Kind::kPositionX || kind == InstrumentTerm::Kind::kPositionY ||
         kind == InstrumentTerm::Kind::kPositionZ;
}

const char* ToString(InstrumentTerm::Sensor sensor) {
  switch (sensor) {
    case InstrumentTerm::Sensor::kNone:
      return "none";
    case InstrumentTerm::Sensor::kAlphaVane:
      return "alpha-vane";
    case InstrumentTerm::Sensor::kBetaVane:
      return "beta-vane";
    case InstrumentTerm::Sensor::kAccelerometerX:
      return "accelerometer-x";
    case InstrumentTerm::Sensor::kAccelerometerY:
      return "accelerometer-y";
    case InstrumentTerm::Sensor::kAccelerometerZ:
      return "accelerometer-z";
  }
  return "unknown";
}

namespace {

using Sensor = InstrumentTerm::Sensor;

// The signals of a position correction, in this order.
enum Signal { kP, kQ, kR, kV, kPDot, kQDot, kRDot, kNumSignals };
const char* const kSignalNames[kNumSignals] = {"p", "q", "r", "V", "pdot", "qdot", "rdot"};
const char* const kSignalMeaning[kNumSignals] = {"the roll rate p [rad/s]",
                                                 "the pitch rate q [rad/s]",
                                                 "the yaw rate r [rad/s]",
                                                 "the airspeed V [m/s]",
                                                 "the roll acceleration pdot [rad/s^2]",
                                                 "the pitch acceleration qdot [rad/s^2]",
                                                 "the yaw acceleration rdot [rad/s^2]"};

// The lever-arm correction is Δ = Σ_c r_c g_c(S): g[c] = ∂Δ/∂r_c and dg[c][s] = ∂g_c/∂S_s
// at the signals S. Derived from v_s = v + ω × r (vanes, small angles: Δα = Δw/V,
// Δβ = Δv/V) and a_s = a + ω̇ × r + ω × (ω × r).
void Coefficients(Sensor sensor, const double* S, double g[3], double dg[3][kNumSignals]) {
  for (int c = 0; c < 3; ++c) {
    g[c] = 0.0;
    for (int s = 0; s < kNumSignals; ++s) dg[c][s] = 0.0;
  }
  const double p = S[kP], q = S[kQ], r = S[kR], V = S[kV];
  const double pd = S[kPDot], qd = S[kQDot], rd = S[kRDot];
  switch (sensor) {
    case Sensor::kAlphaVane:  // Δw = p y − q x
      g[0] = -q / V;
      dg[0][kQ] = -1.0 / V;
      dg[0][kV] = q / (V * V);
      g[1] = p / V;
      dg[1][kP] = 1.0 / V;
      dg[1][kV] = -p / (V * V);
      break;
    case Sensor::kBetaVane:  // Δv = r x − p z
      g[0] = r / V;
      dg[0][kR] = 1.0 / V;
      dg[0][kV] = -r / (V * V);
      g[2] = -p / V;
      dg[2][kP] = -1.0 / V;
      dg[2][kV] = p / (V * V);
      break;
    case Sensor::kAccelerometerX:
      g[0] = -(q * q + r * r);
      dg[0][kQ] = -2.0 * q;
      dg[0][kR] = -2.0 * r;
      g[1] = p * q - rd;
      dg[1][kP] = q;
      dg[1][kQ] = p;
      dg[1][kRDot] = -1.0;
      g[2] = p * r + qd;
      dg[2][kP] = r;
      dg[2][kR] = p;
      dg[2][kQDot] = 1.0;
      break;
    case Sensor::kAccelerometerY:
      g[0] = p * q + rd;
      dg[0][kP] = q;
      dg[0][kQ] = p;
      dg[0][kRDot] = 1.0;
      g[1] = -(p * p + r * r);
      dg[1][kP] = -2.0 * p;
      dg[1][kR] = -2.0 * r;
      g[2] = q * r - pd;
      dg[2][kQ] = r;
      dg[2][kR] = q;
      dg[2][kPDot] = -1.0;
      break;
    case Sensor::kAccelerometerZ:
      g[0] = p * r - qd;
      dg[0][kP] = r;
      dg[0][kR] = p;
      dg[0][kQDot] = -1.0;
      g[1] = q * r + pd;
      dg[1][kQ] = r;
      dg[1][kR] = q;
      dg[1][kPDot] = 1.0;
      g[2] = -(p * p + q * q);
      dg[2][kP] = -2.0 * p;
      dg[2][kQ] = -2.0 * q;
      break;
    case Sensor::kNone:
      break;
  }
}

// The signals component c (0 x, 1 y, 2 z) of `sensor` reads (a bit per Signal).
unsigned SignalsOf(Sensor sensor, int c) {
  double S[kNumSignals] = {0.3, 0.5, 0.7, 50.0, 1.1, 1.3, 1.7};
  double g[3], dg[3][kNumSignals];
  Coefficients(sensor, S, g, dg);
  unsigned bits = 0;
  for (int s = 0; s < kNumSignals; ++s) {
    if (dg[c][s] != 0.0) bits |= 1u << s;
  }
  return bits;
}

}  // namespace

std::vector<std::string> PositionSignals(InstrumentTerm::Sensor sensor, InstrumentTerm::Kind kind) {
  std::vector<std::string> names;
  if (!IsPosition(kind)) return names;
  const int c = static_cast<int>(kind) - static_cast<int>(InstrumentTerm::Kind::kPositionX);
  const unsigned bits = SignalsOf(sensor, c);
  for (int s = 0; s < kNumSignals; ++s) {
    if (bits & (1u << s)) names.push_back(kSignalNames[s]);
  }
  return names;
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
    if (IsPosition(term.kind) && term.sensor == InstrumentTerm::Sensor::kNone) {
      throw InputError("instrument model: the position " + std::string(ToString(term.kind)) +
                       " of output '" + output +
                       "' needs its sensor (alpha-vane, beta-vane, accelerometer-x, -y or -z)");
    }
    if (term.segment >= 0 && term.kind != InstrumentTerm::Kind::kBias) {
      throw InputError("instrument model: the " + std::string(ToString(term.kind)) +
                       " of output '" + output + "' cannot be per segment (only a bias can)");
    }
    for (size_t u = 0; u < t; ++u) {
      const InstrumentTerm& other = terms_[u];
      const bool both_bias = term.kind == InstrumentTerm::Kind::kBias && other.kind == term.kind;
      const bool clash =
          other.output == term.output && other.kind == term.kind &&
          (!both_bias || other.segment == term.segment || other.segment < 0 || term.segment < 0);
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
  ResolvePlacements();
}

void InstrumentedModel::ResolvePlacements() {
  const ModelSignature& b = base_->signature();
  for (size_t t = 0; t < terms_.size(); ++t) {
    const InstrumentTerm& term = terms_[t];
    if (!IsPosition(term.kind)) continue;
    const std::string& output = b.outputs[term.output];
    Placement* placement = nullptr;
    for (Placement& p : placements_) {
      if (p.output == term.output) placement = &p;
    }
    if (placement == nullptr) {
      placements_.emplace_back();
      placement = &placements_.back();
      placement->output = term.output;
      placement->sensor = term.sensor;
    }
    const InstrumentTerm* first = &term;
    for (size_t u = 0; u < t; ++u) {
      if (IsPosition(terms_[u].kind) && terms_[u].output == term.output) {
        first = &terms_[u];
        break;
      }
    }
    if (term.sensor != first->sensor || !(term.signals == first->signals)) {
      throw InputError("instrument model: the position components of output '" + output +
                       "' disagree on the sensor (" + ToString(first->sensor) + ", " +
                       ToString(term.sensor) + ") or on its signals");
    }
    placement
        ->term[static_cast<int>(term.kind) - static_cast<int>(InstrumentTerm::Kind::kPositionX)] =
        static_cast<int>(t);
  }
  for (Placement& placement : placements_) {
    unsigned needed = 0;
    int any_term = -1;
    for (int c = 0; c < 3; ++c) {
      if (placement.term[c] < 0) continue;
      needed |= SignalsOf(placement.sensor, c);
      any_term = placement.term[c];
    }
    const InstrumentTerm& term = terms_[any_term];
    const std::string& output = b.outputs[placement.output];
    const std::string* named[kNumSignals] = {
        &term.signals.p,     &term.signals.q,     &term.signals.r,    &term.signals.airspeed,
        &term.signals.p_dot, &term.signals.q_dot, &term.signals.r_dot};
    for (int s = 0; s < kNumSignals; ++s) {
      if ((needed & (1u << s)) == 0) continue;
      const std::string name = named[s]->empty() ? kSignalNames[s] : *named[s];
      Source& src = placement.source[s];
      if (int i = IndexOf(b.outputs, name); i >= 0) {
        src = {Source::From::kOutput, i};
      } else if (int i = IndexOf(b.states, name); i >= 0) {
        src = {Source::From::kState, i};
      } else if (int i = IndexOf(b.inputs, name); i >= 0) {
        src = {Source::From::kInput, i};
      } else if (int i = IndexOf(b.constants, name); i >= 0) {
        src = {Source::From::kConstant, i};
      } else if (s >= kPDot && named[s]->empty()) {
        // The derivative of the state the rate signal names.
        const std::string* rate = named[s - kPDot];
        const std::string state = rate->empty() ? kSignalNames[s - kPDot] : *rate;
        const int i = IndexOf(b.states, state);
        if (i < 0) {
          throw InputError("instrument model: the position of output '" + output + "' (" +
                           ToString(placement.sensor) + ") needs " + kSignalMeaning[s] +
                           ": the model has no output '" + name + "' and no state '" + state +
                           "' to differentiate; name the signal (position.rates." +
                           kSignalNames[s] + ")");
        }
        src = {Source::From::kStateDerivative, i};
        needs_dynamics_ = true;
      } else {
        throw InputError("instrument model: the position of output '" + output + "' (" +
                         ToString(placement.sensor) + ") needs " + kSignalMeaning[s] +
                         ", but the model has no output, state, input or constant '" + name +
                         "'; name the signal (position.rates." + kSignalNames[s] + ")");
      }
    }
  }
  for (const Placement& placement : placements_) {
    for (const Placement& other : placements_) {
      for (int s = 0; s < kNumSignals; ++s) {
        const Source& src = other.source[s];
        if (src.from == Source::From::kOutput && src.index == placement.output) {
          throw InputError("instrument model: the position correction of output '" +
                           b.outputs[other.output] + "' reads its signal " + kSignalNames[s] +
                           " from output '" + b.outputs[placement.output] +
                           "', which has a position correction itself");
        }
      }
    }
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
    // The terms by kind, and the biases by segment: an evaluation visits only the terms
    // of its own segment, so that a per-manoeuvre bias costs its manoeuvre alone.
    for (size_t t = 0; t < m.terms_.size(); ++t) {
      const InstrumentTerm& term = m.terms_[t];
      if (term.kind == InstrumentTerm::Kind::kScale) scales_.push_back(static_cast<int>(t));
      if (term.kind != InstrumentTerm::Kind::kBias) continue;
      if (term.segment < 0) {
        shared_biases_.push_back(static_cast<int>(t));
        continue;
      }
      if (static_cast<int>(segment_biases_.size()) <= term.segment) {
        segment_biases_.resize(term.segment + 1);
      }
      segment_biases_[term.segment].push_back(static_cast<int>(t));
    }
    if (m.needs_dynamics_) {
      xdot_.resize(nx_);
      fx_.resize(static_cast<size_t>(nx_) * nx_);
      fu_.resize(static_cast<size_t>(nx_) * nu_);
      fp_.resize(static_cast<size_t>(nx_) * npb_);
    }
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
    if (!m_.placements_.empty() && !ApplyPositions(point, y, jac)) return false;
    for (const int t : scales_) {
      const InstrumentTerm& term = m_.terms_[t];
      const double s = point.parameters[m_.parameter_of(static_cast<int>(t))];
      const int i = term.output;
      if (jac.wrt_parameters != nullptr) {  // the base's columns and the positions'
        for (int c = 0; c < np_; ++c) jac.wrt_parameters[i + c * ny_] *= 1.0 + s;
        jac.wrt_parameters[i + m_.parameter_of(static_cast<int>(t)) * ny_] = y[i];
      }
      if (jac.wrt_state != nullptr) {
        for (int c = 0; c < nx_; ++c) jac.wrt_state[i + c * ny_] *= 1.0 + s;
      }
      if (jac.wrt_input != nullptr) {
        for (int c = 0; c < nu_; ++c) jac.wrt_input[i + c * ny_] *= 1.0 + s;
      }
      y[i] *= 1.0 + s;
    }
    for (const int t : Biases(point)) {
      const InstrumentTerm& term = m_.terms_[t];
      const int j = m_.parameter_of(t);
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
    if (!m_.placements_.empty() && !ApplyPositionTangents(point, state_tangent, parameter_direction,
                                                          num_directions, y, y_tangent)) {
      return false;
    }
    for (const int t : scales_) {
      const InstrumentTerm& term = m_.terms_[t];
      const int j = m_.parameter_of(t);
      const double s = point.parameters[j];
      const int i = term.output;
      for (int d = 0; d < num_directions; ++d) y_tangent[i + d * ny_] *= 1.0 + s;
      if (parameter_direction[j] >= 0) y_tangent[i + parameter_direction[j] * ny_] += y[i];
      y[i] *= 1.0 + s;
    }
    for (const int t : Biases(point)) {
      const InstrumentTerm& term = m_.terms_[t];
      const int j = m_.parameter_of(t);
      y[term.output] += point.parameters[j];
      if (parameter_direction[j] >= 0) y_tangent[term.output + parameter_direction[j] * ny_] += 1.0;
    }
    return AllFinite(y);
  }

 private:
  // The bias terms that apply at `point`: the shared ones, then its segment's.
  const std::vector<int>& Biases(const ModelPoint& point) {
    const int segment = Segment(point);
    if (segment < 0 || segment >= static_cast<int>(segment_biases_.size()) ||
        segment_biases_[segment].empty()) {
      return shared_biases_;
    }
    biases_ = shared_biases_;
    biases_.insert(biases_.end(), segment_biases_[segment].begin(), segment_biases_[segment].end());
    return biases_;
  }

  using Source = InstrumentedModel::Source;
  using Placement = InstrumentedModel::Placement;

  // The value of a signal; `y` holds the base outputs (a signal is never an output with
  // a position correction, so the rows it reads are still the base's).
  double SignalValue(const Source& src, const ModelPoint& point, const double* y) const {
    switch (src.from) {
      case Source::From::kOutput:
        return y[src.index];
      case Source::From::kState:
        return point.state[src.index];
      case Source::From::kInput:
        return point.input[src.index];
      case Source::From::kConstant:
        return point.constants[src.index];
      case Source::From::kStateDerivative:
        return xdot_[src.index];
      case Source::From::kNone:
        break;
    }
    return 0.0;
  }

  // The correction Δ of one placement, its coefficients g_c = ∂Δ/∂r_c and ∂Δ/∂S_s.
  bool Correction(const Placement& pl, const ModelPoint& point, const double* y, double* delta,
                  double g[3], double d_signal[kNumSignals]) const {
    double S[kNumSignals];
    for (int s = 0; s < kNumSignals; ++s) S[s] = SignalValue(pl.source[s], point, y);
    const bool vane = pl.sensor == Sensor::kAlphaVane || pl.sensor == Sensor::kBetaVane;
    if (vane && !(S[kV] > 0.0)) return false;  // the vane's correction divides by V
    double dg[3][kNumSignals];
    Coefficients(pl.sensor, S, g, dg);
    *delta = 0.0;
    for (int s = 0; s < kNumSignals; ++s) d_signal[s] = 0.0;
    for (int c = 0; c < 3; ++c) {
      if (pl.term[c] < 0) {
        g[c] = 0.0;
        continue;
      }
      const double rc = point.parameters[m_.parameter_of(pl.term[c])];
      *delta += rc * g[c];
      for (int s = 0; s < kNumSignals; ++s) d_signal[s] += rc * dg[c][s];
    }
    return true;
  }

  // Adds the position corrections to y and their derivatives (through the signals and
  // in the position parameters) to the Jacobians, before scale and bias.
  bool ApplyPositions(const ModelPoint& point, double* y, const ModelJacobians& jac) {
    if (m_.needs_dynamics_) {
      ModelJacobians f;
      f.wrt_state = jac.wrt_state != nullptr ? fx_.data() : nullptr;
      f.wrt_input = jac.wrt_input != nullptr ? fu_.data() : nullptr;
      f.wrt_parameters = jac.wrt_parameters != nullptr ? fp_.data() : nullptr;
      if (!base_->Dynamics(point, xdot_.data(), f)) return false;
    }
    for (const Placement& pl : m_.placements_) {
      double delta, g[3], d_signal[kNumSignals];
      if (!Correction(pl, point, y, &delta, g, d_signal)) return false;
      const int i = pl.output;
      for (int s = 0; s < kNumSignals; ++s) {
        const Source& src = pl.source[s];
        const double w = d_signal[s];
        if (w == 0.0 || src.from == Source::From::kNone) continue;
        const int k = src.index;
        switch (src.from) {
          case Source::From::kOutput:
            if (jac.wrt_state != nullptr) {
              for (int c = 0; c < nx_; ++c)
                jac.wrt_state[i + c * ny_] += w * jac.wrt_state[k + c * ny_];
            }
            if (jac.wrt_input != nullptr) {
              for (int c = 0; c < nu_; ++c)
                jac.wrt_input[i + c * ny_] += w * jac.wrt_input[k + c * ny_];
            }
            if (jac.wrt_parameters != nullptr) {
              for (int c = 0; c < npb_; ++c) {
                jac.wrt_parameters[i + c * ny_] += w * jac.wrt_parameters[k + c * ny_];
              }
            }
            break;
          case Source::From::kState:
            if (jac.wrt_state != nullptr) jac.wrt_state[i + k * ny_] += w;
            break;
          case Source::From::kInput:
            if (jac.wrt_input != nullptr) jac.wrt_input[i + k * ny_] += w;
            break;
          case Source::From::kStateDerivative:
            if (jac.wrt_state != nullptr) {
              for (int c = 0; c < nx_; ++c) jac.wrt_state[i + c * ny_] += w * fx_[k + c * nx_];
            }
            if (jac.wrt_input != nullptr) {
              for (int c = 0; c < nu_; ++c) jac.wrt_input[i + c * ny_] += w * fu_[k + c * nx_];
            }
            if (jac.wrt_parameters != nullptr) {
              for (int c = 0; c < npb_; ++c)
                jac.wrt_parameters[i + c * ny_] += w * fp_[k + c * nx_];
            }
            break;
          case Source::From::kConstant:
          case Source::From::kNone:
            break;
        }
      }
      if (jac.wrt_parameters != nullptr) {
        for (int c = 0; c < 3; ++c) {
          if (pl.term[c] >= 0) jac.wrt_parameters[i + m_.parameter_of(pl.term[c]) * ny_] = g[c];
        }
      }
      y[i] += delta;
    }
    return true;
  }

  // As ApplyPositions along the tangent directions: Y_i += Σ_s ∂Δ/∂S_s Ṡ_s + g_c E_c.
  bool ApplyPositionTangents(const ModelPoint& point, const double* state_tangent,
                             const int* parameter_direction, int ns, double* y, double* y_tangent) {
    if (m_.needs_dynamics_) {
      xdot_tangent_.resize(static_cast<size_t>(nx_) * ns);  // grows once, then reused
      if (!base_->DynamicsTangent(point, state_tangent, parameter_direction, ns, xdot_.data(),
                                  xdot_tangent_.data())) {
        return false;
      }
    }
    for (const Placement& pl : m_.placements_) {
      double delta, g[3], d_signal[kNumSignals];
      if (!Correction(pl, point, y, &delta, g, d_signal)) return false;
      const int i = pl.output;
      for (int s = 0; s < kNumSignals; ++s) {
        const Source& src = pl.source[s];
        const double w = d_signal[s];
        if (w == 0.0) continue;
        const int k = src.index;
        for (int d = 0; d < ns; ++d) {
          double rate = 0.0;
          if (src.from == Source::From::kOutput) rate = y_tangent[k + d * ny_];
          if (src.from == Source::From::kState) rate = state_tangent[k + d * nx_];
          if (src.from == Source::From::kStateDerivative) rate = xdot_tangent_[k + d * nx_];
          y_tangent[i + d * ny_] += w * rate;
        }
      }
      for (int c = 0; c < 3; ++c) {
        if (pl.term[c] < 0) continue;
        const int d = parameter_direction[m_.parameter_of(pl.term[c])];
        if (d >= 0) y_tangent[i + d * ny_] += g[c];
      }
      y[i] += delta;
    }
    return true;
  }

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

  std::vector<int> scales_, shared_biases_, biases_;
  std::vector<std::vector<int>> segment_biases_;
  const InstrumentedModel& m_;
  std::unique_ptr<ModelEvaluator> base_;
  int nx_ = 0, nu_ = 0, ny_ = 0, npb_ = 0, np_ = 0, nc_base_ = 0;
  std::vector<double> jp_;
  // The base's ẋ and its Jacobians (or tangent), for the signals ṗ, q̇, ṙ taken from it.
  std::vector<double> xdot_, fx_, fu_, fp_, xdot_tangent_;
};

std::unique_ptr<ModelEvaluator> InstrumentedModel::NewEvaluator() const {
  return std::make_unique<Evaluator>(*this);
}

}  // namespace mlid
