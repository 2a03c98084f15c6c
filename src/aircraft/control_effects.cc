// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/control_effects.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include "mlid/error.h"

namespace mlid::aircraft {
namespace {

using Kind = ControlEffect::Kind;

int NumParameters(Kind kind) {
  return kind == Kind::kShaping || kind == Kind::kRateLimitedLag ? 2 : 1;
}

int NumStates(const ControlEffect& e) {
  switch (e.kind) {
    case Kind::kActuatorLag:
    case Kind::kRateLimitedLag:
      return 1;
    case Kind::kTimeDelay:
      return e.pade_order;
    default:
      return 0;
  }
}

// ½ (a + √(a² + ε²)), the smoothed max(a, 0), written without cancellation for a < 0, and
// its slope ½ (1 + a/√(a² + ε²)).
double SoftPlus(double a, double eps, double* slope) {
  const double r = std::hypot(a, eps);
  *slope = 0.5 * (1.0 + a / r);
  return a >= 0.0 ? 0.5 * (a + r) : 0.5 * eps * eps / (r - a);
}

// A static effect v' = g(v; θ_e) with ∂g/∂v and ∂g/∂θ_e (one or two entries). False where
// g cannot be evaluated.
bool StaticEffect(const ControlEffect& e, const double* theta, double v, double* out, double* dv,
                  double* dtheta) {
  if (e.kind == Kind::kShaping) {
    const double k = theta[0], n = theta[1], cr = e.reference;
    const double a = std::abs(v / cr);
    if (a == 0.0) {
      if (n < 1.0) return false;  // infinite slope at zero
      *out = 0.0;
      *dv = n == 1.0 ? k : 0.0;
      dtheta[0] = dtheta[1] = 0.0;
      return true;
    }
    const double sign = v < 0.0 ? -1.0 : 1.0, power = std::pow(a, n);
    *out = k * cr * sign * power;
    *dv = k * n * std::pow(a, n - 1.0);
    dtheta[0] = cr * sign * power;
    dtheta[1] = *out * std::log(a);
    return std::isfinite(*out) && std::isfinite(*dv);
  }
  // kDeadzone, kBreakout: D_ε(v; w) = P(v − w) − P(−v − w).
  const double w = theta[0];
  double s1 = 0.0, s2 = 0.0;
  *out = SoftPlus(v - w, e.smoothing, &s1) - SoftPlus(-v - w, e.smoothing, &s2);
  *dv = s1 + s2;
  dtheta[0] = s2 - s1;
  return std::isfinite(*out);
}

bool IsStatic(Kind kind) {
  return kind == Kind::kShaping || kind == Kind::kDeadzone || kind == Kind::kBreakout;
}

}  // namespace

const char* ToString(ControlEffect::Kind kind) {
  switch (kind) {
    case Kind::kActuatorLag:
      return "actuator_lag";
    case Kind::kTimeDelay:
      return "time_delay";
    case Kind::kShaping:
      return "shaping";
    case Kind::kDeadzone:
      return "deadzone";
    case Kind::kBreakout:
      return "breakout";
    case Kind::kRateLimitedLag:
      return "rate_limited_lag";
  }
  return "unknown";
}

ControlEffectsModel::ControlEffectsModel(std::shared_ptr<const Model> base,
                                         std::vector<ControlEffect> effects)
    : base_(std::move(base)), effects_(std::move(effects)) {
  if (!base_) throw InputError("control effects: no base model");
  const ModelSignature& b = base_->signature();
  signature_ = b;
  for (size_t q = 0; q < effects_.size(); ++q) {
    ControlEffect& e = effects_[q];
    const std::string what = "control effect " + std::to_string(q + 1) + " (" + ToString(e.kind) +
                             " on '" + e.input + "')";
    const int input = IndexOf(b.inputs, e.input);
    if (input < 0) {
      std::string known;
      for (const std::string& name : b.inputs) known += (known.empty() ? "" : ", ") + name;
      throw InputError(what + ": the base model has no input '" + e.input +
                       "' (its inputs: " + known + ")");
    }
    if (e.name.empty()) e.name = e.input;
    if (e.kind == Kind::kTimeDelay && e.pade_order != 1 && e.pade_order != 2) {
      throw InputError(what + ": pade_order must be 1 or 2, got " + std::to_string(e.pade_order));
    }
    if (e.kind == Kind::kShaping && !(e.reference > 0.0 && std::isfinite(e.reference))) {
      throw InputError(what + ": reference must be > 0 and finite");
    }
    if ((e.kind == Kind::kDeadzone || e.kind == Kind::kBreakout ||
         e.kind == Kind::kRateLimitedLag) &&
        !(e.smoothing > 0.0 && std::isfinite(e.smoothing))) {
      throw InputError(what + ": smoothing must be > 0 and finite");
    }
    std::vector<std::string> parameters, states;
    switch (e.kind) {
      case Kind::kActuatorLag:
        parameters = {"lag"};
        states = {"actuator"};
        break;
      case Kind::kTimeDelay:
        parameters = {"time_delay"};
        states = e.pade_order == 1 ? std::vector<std::string>{"pade1"}
                                   : std::vector<std::string>{"pade1", "pade2"};
        break;
      case Kind::kShaping:
        parameters = {"gearing", "gearing_exponent"};
        break;
      case Kind::kDeadzone:
        parameters = {"deadzone"};
        break;
      case Kind::kBreakout:
        parameters = {"breakout"};
        break;
      case Kind::kRateLimitedLag:
        parameters = {"lag", "rate_limit"};
        states = {"actuator"};
        break;
    }
    input_index_.push_back(input);
    parameter_index_.push_back(signature_.num_parameters());
    state_index_.push_back(states.empty() ? -1 : signature_.num_states());
    for (const std::string& p : parameters) {
      const std::string name = e.name + "." + p;
      if (IndexOf(signature_.parameters, name) >= 0) {
        throw InputError(what + ": the parameter '" + name + "' is already a parameter");
      }
      signature_.parameters.push_back(name);
    }
    for (const std::string& s : states) {
      const std::string name = e.name + "." + s;
      if (IndexOf(signature_.states, name) >= 0) {
        throw InputError(what + ": the state '" + name + "' is already a state");
      }
      signature_.states.push_back(name);
    }
  }
}

ControlEffectsModel::~ControlEffectsModel() = default;

int ControlEffectsModel::parameter_segment(int parameter) const {
  return parameter < base_->num_parameters() ? base_->parameter_segment(parameter) : -1;
}

// The chains of effects, one per base input that has effects, and the base evaluator at
// the surfaces they give. A chain's derivatives are taken over its local variables: the
// command (0), its states (1 …), its parameters (1 + ns …); the assembly scatters them
// into the wrapper's Jacobians.
class ControlEffectsModel::Evaluator : public ModelEvaluator {
 public:
  explicit Evaluator(const ControlEffectsModel& m) : m_(m), base_(m.base_->NewEvaluator()) {
    const ModelSignature& b = m.base_->signature();
    nxb_ = b.num_states();
    nu_ = b.num_inputs();
    ny_ = b.num_outputs();
    npb_ = b.num_parameters();
    nx_ = m.signature_.num_states();
    np_ = m.signature_.num_parameters();
    base_->SetDimensions(nxb_, ny_, npb_);
    chain_of_input_.assign(nu_, -1);
    for (size_t q = 0; q < m.effects_.size(); ++q) {
      const int input = m.input_index_[q];
      if (chain_of_input_[input] < 0) {
        chain_of_input_[input] = static_cast<int>(chains_.size());
        chains_.emplace_back();
        chains_.back().input = input;
      }
      Chain& c = chains_[chain_of_input_[input]];
      c.effects.push_back(static_cast<int>(q));
      c.first_state.push_back(static_cast<int>(c.states.size()));
      c.first_parameter.push_back(static_cast<int>(c.parameters.size()));
      for (int s = 0; s < NumStates(m.effects_[q]); ++s) c.states.push_back(m.state_index_[q] + s);
      for (int p = 0; p < NumParameters(m.effects_[q].kind); ++p) {
        c.parameters.push_back(m.parameter_index_[q] + p);
      }
    }
    for (Chain& c : chains_) {
      const int ns = static_cast<int>(c.states.size());
      const int local = 1 + ns + static_cast<int>(c.parameters.size());
      c.gradient.resize(local);
      c.rates.resize(ns);
      c.rate_jacobian.resize(ns, local);
    }
    u_.resize(nu_);
    fx_.resize(static_cast<size_t>(nxb_) * nxb_);
    fu_.resize(static_cast<size_t>(nxb_) * nu_);
    fp_.resize(static_cast<size_t>(nxb_) * npb_);
    hx_.resize(static_cast<size_t>(ny_) * nxb_);
    hu_.resize(static_cast<size_t>(ny_) * nu_);
    hp_.resize(static_cast<size_t>(ny_) * npb_);
  }

  bool Dynamics(const ModelPoint& point, double* xdot, const ModelJacobians& jac) override {
    if (!RunChains(point.state, point.input, point.parameters)) return false;
    if (!base_->Dynamics(BasePoint(point), xdot, BaseJacobians(jac, true))) return false;
    for (const Chain& c : chains_) {
      for (size_t j = 0; j < c.states.size(); ++j) xdot[c.states[j]] = c.rates[j];
    }
    Assemble(jac, nx_, fx_.data(), fu_.data(), fp_.data(), true);
    return true;
  }

  bool Outputs(const ModelPoint& point, double* y, const ModelJacobians& jac) override {
    if (!RunChains(point.state, point.input, point.parameters)) return false;
    if (!base_->Outputs(BasePoint(point), y, BaseJacobians(jac, false))) return false;
    Assemble(jac, ny_, hx_.data(), hu_.data(), hp_.data(), false);
    return true;
  }

  // Every chain at (x, u, θ): the surfaces into u_, their gradients and the effect states'
  // rates with their Jacobians. False where an effect cannot be evaluated.
  bool RunChains(const double* x, const double* u, const double* theta) {
    for (int i = 0; i < nu_; ++i) u_[i] = u[i];
    for (Chain& c : chains_) {
      if (!RunChain(c, x, u[c.input], theta)) return false;
      u_[c.input] = c.surface;
    }
    return true;
  }

  const Eigen::VectorXd& surfaces() const { return u_; }

 private:
  struct Chain {
    int input = -1;
    std::vector<int> effects;
    std::vector<int> first_state, first_parameter;  // per effect, local offsets
    std::vector<int> states, parameters;            // wrapper indices
    double surface = 0.0;
    Eigen::VectorXd gradient;       // ∂surface/∂(command, states, parameters)
    Eigen::VectorXd rates;          // ṡ of the chain's states
    Eigen::MatrixXd rate_jacobian;  // ∂ṡ/∂(command, states, parameters)
  };

  bool RunChain(Chain& c, const double* x, double command, const double* theta) {
    const int ns = static_cast<int>(c.states.size());
    double v = command;
    Eigen::VectorXd& g = c.gradient;
    Eigen::MatrixXd& a = c.rate_jacobian;
    g.setZero();
    g[0] = 1.0;
    a.setZero();
    for (size_t q = 0; q < c.effects.size(); ++q) {
      const ControlEffect& e = m_.effects_[c.effects[q]];
      const double* th = theta + m_.parameter_index_[c.effects[q]];
      const int row = c.first_state[q], ls = 1 + row, lp = 1 + ns + c.first_parameter[q];
      if (IsStatic(e.kind)) {
        double out = 0.0, dv = 0.0, dtheta[2] = {0.0, 0.0};
        if (!StaticEffect(e, th, v, &out, &dv, dtheta)) return false;
        g *= dv;
        g[lp] += dtheta[0];
        if (e.kind == Kind::kShaping) g[lp + 1] += dtheta[1];
        v = out;
        continue;
      }
      const double* s = x + m_.state_index_[c.effects[q]];
      switch (e.kind) {
        case Kind::kActuatorLag: {  // (CE-1)
          const double t = th[0];
          if (!(t > 0.0)) return false;
          c.rates[row] = (v - s[0]) / t;
          a.row(row) = g.transpose() / t;
          a(row, ls) -= 1.0 / t;
          a(row, lp) -= (v - s[0]) / (t * t);
          break;
        }
        case Kind::kRateLimitedLag: {  // (CE-6)
          const double t = th[0], r = th[1], delta = e.smoothing;
          if (!(t > 0.0) || !(r > 0.0)) return false;
          // sat(z) = ½ (√((z + 1)² + δ²) − √((z − 1)² + δ²)), written as 2z / (r₊ + r₋).
          const double err = v - s[0], z = err / (t * r);
          const double rp = std::hypot(z + 1.0, delta), rm = std::hypot(z - 1.0, delta);
          const double sat = 2.0 * z / (rp + rm);
          const double slope = 0.5 * ((z + 1.0) / rp - (z - 1.0) / rm);
          c.rates[row] = r * sat;
          a.row(row) = (slope / t) * g.transpose();
          a(row, ls) -= slope / t;
          a(row, lp) -= r * z * slope / t;
          a(row, lp + 1) += sat - z * slope;
          break;
        }
        case Kind::kTimeDelay: {
          const double tau = th[0];
          if (!(tau > 0.0)) return false;
          if (e.pade_order == 1) {  // (CE-2)
            const double d = v - s[0];
            c.rates[row] = 2.0 * d / tau;
            a.row(row) = (2.0 / tau) * g.transpose();
            a(row, ls) -= 2.0 / tau;
            a(row, lp) -= 2.0 * d / (tau * tau);
            v = 2.0 * s[0] - v;
            g *= -1.0;
            g[ls] += 2.0;
          } else {  // (CE-3)
            const double d = v - s[0] - 0.5 * s[1];
            c.rates[row] = s[1] / tau;
            a(row, ls + 1) = 1.0 / tau;
            a(row, lp) = -s[1] / (tau * tau);
            c.rates[row + 1] = 12.0 * d / tau;
            a.row(row + 1) = (12.0 / tau) * g.transpose();
            a(row + 1, ls) -= 12.0 / tau;
            a(row + 1, ls + 1) -= 6.0 / tau;
            a(row + 1, lp) -= 12.0 * d / (tau * tau);
            v -= s[1];
            g[ls + 1] -= 1.0;
          }
          continue;  // the delay's output is set; the lags' is their state
        }
        default:
          break;
      }
      v = s[0];
      g.setZero();
      g[ls] = 1.0;
    }
    c.surface = v;
    return std::isfinite(v) && c.rates.allFinite();
  }

  ModelPoint BasePoint(const ModelPoint& point) const {
    ModelPoint p = point;  // the base reads the leading nx_base states and np_base θ
    p.input = u_.data();
    return p;
  }

  ModelJacobians BaseJacobians(const ModelJacobians& jac, bool dynamics) {
    ModelJacobians b;
    if (!jac.any()) return b;
    b.wrt_state = dynamics ? fx_.data() : hx_.data();
    b.wrt_input = dynamics ? fu_.data() : hu_.data();
    b.wrt_parameters = dynamics ? fp_.data() : hp_.data();
    return b;
  }

  // The wrapper's Jacobians (rows: nx for f, ny for h) from the base's (bx, bu, bp with
  // `base_rows` = nx_base or ny rows) and the chains'; the effect-state rows only for f.
  void Assemble(const ModelJacobians& jac, int rows, const double* bx, const double* bu,
                const double* bp, bool dynamics) const {
    const int br = dynamics ? nxb_ : ny_;
    if (jac.wrt_state) {
      double* j = jac.wrt_state;
      for (int k = 0; k < rows * nx_; ++k) j[k] = 0.0;
      for (int col = 0; col < nxb_; ++col) {
        for (int r = 0; r < br; ++r) j[r + col * rows] = bx[r + col * br];
      }
      for (const Chain& c : chains_) {
        const double* bu_col = bu + static_cast<size_t>(c.input) * br;
        const int ns = static_cast<int>(c.states.size());
        for (int s = 0; s < ns; ++s) {
          const int col = c.states[s];
          for (int r = 0; r < br; ++r) j[r + col * rows] += bu_col[r] * c.gradient[1 + s];
          if (!dynamics) continue;
          for (int q = 0; q < ns; ++q) j[c.states[q] + col * rows] = c.rate_jacobian(q, 1 + s);
        }
      }
    }
    if (jac.wrt_input) {
      double* j = jac.wrt_input;
      for (int col = 0; col < nu_; ++col) {
        const int ch = chain_of_input_[col];
        const double scale = ch < 0 ? 1.0 : chains_[ch].gradient[0];
        for (int r = 0; r < br; ++r) j[r + col * rows] = bu[r + col * br] * scale;
        for (int r = br; r < rows; ++r) j[r + col * rows] = 0.0;
        if (ch < 0 || !dynamics) continue;
        const Chain& c = chains_[ch];
        for (size_t q = 0; q < c.states.size(); ++q) {
          j[c.states[q] + col * rows] = c.rate_jacobian(static_cast<int>(q), 0);
        }
      }
    }
    if (jac.wrt_parameters) {
      double* j = jac.wrt_parameters;
      for (int k = 0; k < rows * np_; ++k) j[k] = 0.0;
      for (int col = 0; col < npb_; ++col) {
        for (int r = 0; r < br; ++r) j[r + col * rows] = bp[r + col * br];
      }
      for (const Chain& c : chains_) {
        const double* bu_col = bu + static_cast<size_t>(c.input) * br;
        const int ns = static_cast<int>(c.states.size());
        for (size_t p = 0; p < c.parameters.size(); ++p) {
          const int col = c.parameters[p], local = 1 + ns + static_cast<int>(p);
          for (int r = 0; r < br; ++r) j[r + col * rows] = bu_col[r] * c.gradient[local];
          if (!dynamics) continue;
          for (int q = 0; q < ns; ++q) j[c.states[q] + col * rows] = c.rate_jacobian(q, local);
        }
      }
    }
  }

  const ControlEffectsModel& m_;
  std::unique_ptr<ModelEvaluator> base_;
  int nxb_ = 0, nu_ = 0, ny_ = 0, npb_ = 0, nx_ = 0, np_ = 0;
  std::vector<int> chain_of_input_;
  std::vector<Chain> chains_;
  Eigen::VectorXd u_;
  std::vector<double> fx_, fu_, fp_, hx_, hu_, hp_;
};

std::unique_ptr<ModelEvaluator> ControlEffectsModel::NewEvaluator() const {
  return std::make_unique<Evaluator>(*this);
}

Eigen::VectorXd ControlEffectsModel::InitialState(const Eigen::VectorXd& base_state,
                                                  const Eigen::VectorXd& input,
                                                  const Eigen::VectorXd& parameters) const {
  if (base_state.size() != base_->num_states() || input.size() != num_inputs() ||
      parameters.size() != num_parameters()) {
    throw InputError("control effects: InitialState needs " + std::to_string(base_->num_states()) +
                     " base states, " + std::to_string(num_inputs()) + " inputs and " +
                     std::to_string(num_parameters()) + " parameters");
  }
  Eigen::VectorXd x = Eigen::VectorXd::Zero(num_states());
  x.head(base_state.size()) = base_state;
  // Each chain in the order of its effects: a static effect maps the signal, a lag or a
  // delay sits at rest on it (s = v, z₁ = v, z₂ = 0) and passes it on unchanged.
  std::vector<double> signal(input.data(), input.data() + input.size());
  for (size_t q = 0; q < effects_.size(); ++q) {
    const ControlEffect& e = effects_[q];
    double& v = signal[input_index_[q]];
    if (IsStatic(e.kind)) {
      double out = 0.0, dv = 0.0, dtheta[2];
      if (!StaticEffect(e, parameters.data() + parameter_index_[q], v, &out, &dv, dtheta)) {
        throw InputError("control effect '" + e.name + "' (" + ToString(e.kind) +
                         ") cannot be evaluated at the initial command");
      }
      v = out;
    } else {
      x[state_index_[q]] = v;
    }
  }
  return x;
}

std::vector<Parameter> ControlEffectsModel::EffectParameters(double integration_step_s) const {
  if (!(integration_step_s >= 0.0) || !std::isfinite(integration_step_s)) {
    throw InputError("control effects: EffectParameters needs an integration step >= 0 s");
  }
  const double inf = std::numeric_limits<double>::infinity(), h = integration_step_s;
  std::vector<Parameter> out;
  auto add = [&](int index, double value, double lower, const std::string& unit) {
    Parameter p;
    p.name = signature_.parameters[index];
    p.value = std::max(value, 2.0 * lower);
    p.lower = lower;
    p.upper = inf;
    p.unit = unit;
    out.push_back(p);
  };
  for (size_t q = 0; q < effects_.size(); ++q) {
    const int j = parameter_index_[q];
    switch (effects_[q].kind) {
      case Kind::kActuatorLag:
        add(j, 0.05, std::max(0.005, 0.5 * h), "s");
        break;
      case Kind::kTimeDelay:
        add(j, 0.05, std::max(0.01, (effects_[q].pade_order == 1 ? 1.0 : 1.5) * h), "s");
        break;
      case Kind::kShaping: {
        Parameter k;  // unbounded; add() would double a lower bound
        k.name = signature_.parameters[j];
        k.value = 1.0;
        out.push_back(k);
        add(j + 1, 1.0, 1.0, "");
        out.back().value = 1.0;
        break;
      }
      case Kind::kDeadzone:
      case Kind::kBreakout:
        add(j, 0.0, 0.0, "");
        break;
      case Kind::kRateLimitedLag:
        add(j, 0.05, std::max(0.005, 0.5 * h), "s");
        add(j + 1, 1.0, 1e-6, "");
        break;
    }
  }
  return out;
}

Eigen::VectorXd ControlEffectsModel::Surfaces(const Eigen::VectorXd& state,
                                              const Eigen::VectorXd& input,
                                              const Eigen::VectorXd& parameters) const {
  if (state.size() != num_states() || input.size() != num_inputs() ||
      parameters.size() != num_parameters()) {
    throw InputError("control effects: Surfaces needs " + std::to_string(num_states()) +
                     " states, " + std::to_string(num_inputs()) + " inputs and " +
                     std::to_string(num_parameters()) + " parameters");
  }
  Evaluator evaluator(*this);
  if (!evaluator.RunChains(state.data(), input.data(), parameters.data())) {
    return Eigen::VectorXd::Constant(num_inputs(), std::numeric_limits<double>::quiet_NaN());
  }
  return evaluator.surfaces();
}

}  // namespace mlid::aircraft
