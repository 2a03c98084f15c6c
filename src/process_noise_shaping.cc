// SPDX-License-Identifier: Apache-2.0
#include "mlid/process_noise_shaping.h"

#include <cmath>
#include <memory>
#include <random>
#include <sstream>
#include <utility>

#include "mlid/error.h"

namespace mlid {
namespace {

// CheckSegment without the measurements (which a simulation writes, not reads).
void CheckSimulationSegment(const Segment& segment, const ModelSignature& signature) {
  if (segment.measurements.rows() == signature.num_outputs() &&
      segment.measurements.cols() == segment.num_samples()) {
    CheckSegment(segment, signature);
    return;
  }
  Segment copy = segment;
  copy.measurements.setZero(signature.num_outputs(), segment.num_samples());
  CheckSegment(copy, signature);
}

}  // namespace

ShapedProcessNoiseModel::ShapedProcessNoiseModel(std::shared_ptr<const Model> base,
                                                 std::vector<GustChannel> gusts)
    : base_(std::move(base)), gusts_(std::move(gusts)) {
  if (!base_) throw InputError("shaped process noise: no base model");
  const ModelSignature& b = base_->signature();
  signature_ = b;
  for (const GustChannel& g : gusts_) {
    if (g.name.empty()) throw InputError("shaped process noise: a gust has no name");
    const std::string omega = "omega_" + g.name;
    if (IndexOf(signature_.states, g.name) >= 0 || IndexOf(signature_.parameters, omega) >= 0) {
      throw InputError("shaped process noise: gust '" + g.name +
                       "' repeats or collides with a state or parameter of the model");
    }
    const int state = IndexOf(b.states, g.target), input = IndexOf(b.inputs, g.target);
    if (state >= 0 && input >= 0) {
      throw InputError("shaped process noise: gust '" + g.name + "' targets '" + g.target +
                       "', which is both a state and an input of the model");
    }
    if (state < 0 && input < 0) {
      throw InputError("shaped process noise: gust '" + g.name + "' targets '" + g.target +
                       "', which is neither a state nor an input of the model");
    }
    target_index_.push_back(state >= 0 ? state : input);
    target_is_input_.push_back(input >= 0);
    signature_.states.push_back(g.name);
    signature_.parameters.push_back(omega);
  }
}

class ShapedProcessNoiseModel::Evaluator : public ModelEvaluator {
 public:
  explicit Evaluator(const ShapedProcessNoiseModel& m) : m_(m), base_(m.base_->NewEvaluator()) {
    const ModelSignature& b = m.base_->signature();
    nx_ = b.num_states();
    nu_ = b.num_inputs();
    ny_ = b.num_outputs();
    np_ = b.num_parameters();
    ng_ = static_cast<int>(m.gusts_.size());
    base_->SetDimensions(nx_, ny_, np_);
    x_.resize(nx_);
    u_.resize(nu_);
    fx_.resize(static_cast<size_t>(nx_) * nx_);
    fu_.resize(static_cast<size_t>(nx_) * nu_);
    fp_.resize(static_cast<size_t>(nx_) * np_);
    hx_.resize(static_cast<size_t>(ny_) * nx_);
    hu_.resize(static_cast<size_t>(ny_) * nu_);
    hp_.resize(static_cast<size_t>(ny_) * np_);
  }

  bool Dynamics(const ModelPoint& point, double* xdot, const ModelJacobians& jac) override {
    const ModelPoint p = Gusted(point, true);
    const bool ok = base_->Dynamics(p, xdot, BaseJacobians(jac, true));
    if (!ok) return false;
    const int nxa = nx_ + ng_;
    const double* g = point.state + nx_;
    const double* omega = point.parameters + np_;
    for (int i = 0; i < ng_; ++i) xdot[nx_ + i] = -omega[i] * g[i];
    if (jac.wrt_state) {
      double* j = jac.wrt_state;  // nxa × nxa, column-major
      for (int c = 0; c < nxa; ++c) {
        for (int r = 0; r < nxa; ++r) j[r + c * nxa] = 0.0;
      }
      for (int c = 0; c < nx_; ++c) {
        for (int r = 0; r < nx_; ++r) j[r + c * nxa] = fx_[r + c * nx_];
      }
      for (int i = 0; i < ng_; ++i) {
        const int t = m_.target_index_[i];
        const std::vector<double>& src = m_.target_is_input_[i] ? fu_ : fx_;
        for (int r = 0; r < nx_; ++r) j[r + (nx_ + i) * nxa] = src[r + t * nx_];
        j[(nx_ + i) + (nx_ + i) * nxa] = -omega[i];
      }
    }
    if (jac.wrt_input) {
      double* j = jac.wrt_input;  // nxa × nu
      for (int c = 0; c < nu_; ++c) {
        for (int r = 0; r < nx_; ++r) j[r + c * nxa] = fu_[r + c * nx_];
        for (int i = 0; i < ng_; ++i) j[nx_ + i + c * nxa] = 0.0;
      }
    }
    if (jac.wrt_parameters) {
      double* j = jac.wrt_parameters;  // nxa × (np + ng)
      for (int c = 0; c < np_ + ng_; ++c) {
        for (int r = 0; r < nxa; ++r) {
          j[r + c * nxa] = (c < np_ && r < nx_) ? fp_[r + c * nx_] : 0.0;
        }
      }
      for (int i = 0; i < ng_; ++i) j[(nx_ + i) + (np_ + i) * nxa] = -g[i];
    }
    return true;
  }

  bool Outputs(const ModelPoint& point, double* y, const ModelJacobians& jac) override {
    const ModelPoint p = Gusted(point, false);
    if (!base_->Outputs(p, y, BaseJacobians(jac, false))) return false;
    if (jac.wrt_state) {
      double* j = jac.wrt_state;  // ny × nxa
      for (int c = 0; c < nx_; ++c) {
        for (int r = 0; r < ny_; ++r) j[r + c * ny_] = hx_[r + c * ny_];
      }
      for (int i = 0; i < ng_; ++i) {
        const int t = m_.target_index_[i];
        const std::vector<double>& src = m_.target_is_input_[i] ? hu_ : hx_;
        const bool enters = m_.gusts_[i].enters_outputs;
        for (int r = 0; r < ny_; ++r) j[r + (nx_ + i) * ny_] = enters ? src[r + t * ny_] : 0.0;
      }
    }
    if (jac.wrt_input) {
      for (int c = 0; c < nu_; ++c) {
        for (int r = 0; r < ny_; ++r) jac.wrt_input[r + c * ny_] = hu_[r + c * ny_];
      }
    }
    if (jac.wrt_parameters) {
      for (int c = 0; c < np_ + ng_; ++c) {
        for (int r = 0; r < ny_; ++r) {
          jac.wrt_parameters[r + c * ny_] = c < np_ ? hp_[r + c * ny_] : 0.0;
        }
      }
    }
    return true;
  }

 private:
  // The base model's point: gusts added to their targets (for the outputs only those
  // that enter them).
  ModelPoint Gusted(const ModelPoint& point, bool dynamics) {
    for (int i = 0; i < nx_; ++i) x_[i] = point.state[i];
    for (int i = 0; i < nu_; ++i) u_[i] = point.input[i];
    for (int i = 0; i < ng_; ++i) {
      if (!dynamics && !m_.gusts_[i].enters_outputs) continue;
      const double g = point.state[nx_ + i];
      if (m_.target_is_input_[i]) {
        u_[m_.target_index_[i]] += g;
      } else {
        x_[m_.target_index_[i]] += g;
      }
    }
    ModelPoint p = point;
    p.state = x_.data();
    p.input = u_.data();
    return p;
  }

  // Base Jacobians are always taken in full when any is wanted (the gust columns need
  // the state or input Jacobian of the target).
  ModelJacobians BaseJacobians(const ModelJacobians& jac, bool dynamics) {
    ModelJacobians b;
    if (!jac.any()) return b;
    b.wrt_state = dynamics ? fx_.data() : hx_.data();
    b.wrt_input = dynamics ? fu_.data() : hu_.data();
    b.wrt_parameters = dynamics ? fp_.data() : hp_.data();
    return b;
  }

  const ShapedProcessNoiseModel& m_;
  std::unique_ptr<ModelEvaluator> base_;
  int nx_ = 0, nu_ = 0, ny_ = 0, np_ = 0, ng_ = 0;
  std::vector<double> x_, u_, fx_, fu_, fp_, hx_, hu_, hp_;
};

std::unique_ptr<ModelEvaluator> ShapedProcessNoiseModel::NewEvaluator() const {
  return std::make_unique<Evaluator>(*this);
}

bool ProcessNoise::IsValid(int num_states, std::string* error) const {
  if (spectral_density_sqrt.size() != 0 && spectral_density_sqrt.size() != num_states) {
    *error = "ProcessNoise::spectral_density_sqrt has " +
             std::to_string(spectral_density_sqrt.size()) + " entries for " +
             std::to_string(num_states) + " states";
    return false;
  }
  for (Eigen::Index i = 0; i < spectral_density_sqrt.size(); ++i) {
    if (!std::isfinite(spectral_density_sqrt[i]) || spectral_density_sqrt[i] < 0.0) {
      *error =
          "ProcessNoise::spectral_density_sqrt[" + std::to_string(i) + "] must be finite and >= 0";
      return false;
    }
  }
  if (substeps < 1 || substeps > 10000) {
    *error = "ProcessNoise::substeps must be in [1, 10000]";
    return false;
  }
  return true;
}

bool SimulateWithProcessNoise(const Model& model, const Eigen::VectorXd& parameters,
                              const Segment& segment, const ProcessNoise& process,
                              const MeasurementNoise& measurement, Eigen::MatrixXd* measurements,
                              Eigen::MatrixXd* states, std::string* message) {
  const ModelSignature& sig = model.signature();
  const int nx = sig.num_states(), ny = sig.num_outputs(), n = segment.num_samples();
  CheckSimulationSegment(segment, sig);
  std::string error;
  if (!process.IsValid(nx, &error)) throw InputError("segment '" + segment.name + "': " + error);
  if (parameters.size() != sig.num_parameters()) {
    throw InputError("process-noise simulation: " + std::to_string(parameters.size()) +
                     " parameter values for " + std::to_string(sig.num_parameters()) +
                     " model parameters");
  }
  if (measurement.std_dev.size() != 0 && measurement.std_dev.size() != ny) {
    throw InputError("process-noise simulation: measurement noise has " +
                     std::to_string(measurement.std_dev.size()) + " standard deviations for " +
                     std::to_string(ny) + " outputs");
  }
  if (!(measurement.time_constant_s >= 0.0)) {
    throw InputError("process-noise simulation: measurement noise time constant must be >= 0");
  }

  std::unique_ptr<ModelEvaluator> evaluator = model.NewEvaluator();
  std::mt19937_64 process_rng(process.seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  const double h = segment.sample_time_s / process.substeps;
  const bool noisy = process.spectral_density_sqrt.size() > 0;
  Eigen::VectorXd x = segment.initial_state, k1(nx), k2(nx), k3(nx), k4(nx), stage(nx),
                  u(sig.num_inputs());
  measurements->resize(ny, n);
  if (states) states->resize(nx, n);
  const double* constants = segment.constants.size() ? segment.constants.data() : nullptr;
  auto fail = [&](double t, const std::string& what) {
    std::ostringstream s;
    s << "segment '" << segment.name << "', t = " << t << " s: " << what;
    *message = s.str();
    return false;
  };
  auto dynamics = [&](double t, const Eigen::VectorXd& state, double frac, int k,
                      Eigen::VectorXd* xdot) {
    const int next = k + 1 < n ? k + 1 : k;
    u = (1.0 - frac) * segment.inputs.col(k) + frac * segment.inputs.col(next);
    ModelPoint p;
    p.time_s = t;
    p.state = state.data();
    p.input = u.data();
    p.parameters = parameters.data();
    p.constants = constants;
    return evaluator->Dynamics(p, xdot->data(), {}) && xdot->allFinite();
  };
  for (int k = 0; k < n; ++k) {
    const double tk = segment.time_s[k] - segment.time_s[0];
    if (!x.allFinite()) return fail(tk, "the state is not finite (the simulation diverged)");
    if (states) states->col(k) = x;
    ModelPoint p;
    p.time_s = tk;
    p.state = x.data();
    p.input = segment.inputs.col(k).data();
    p.parameters = parameters.data();
    p.constants = constants;
    if (!evaluator->Outputs(p, measurements->col(k).data(), {}) ||
        !measurements->col(k).allFinite()) {
      return fail(tk, "the model's outputs cannot be evaluated");
    }
    if (k + 1 == n) break;
    for (int j = 0; j < process.substeps; ++j) {
      const double s0 = double(j) / process.substeps, s1 = double(j + 1) / process.substeps;
      const double sm = 0.5 * (s0 + s1), t0 = tk + s0 * segment.sample_time_s;
      bool ok = dynamics(t0, x, s0, k, &k1);
      stage = x + 0.5 * h * k1;
      ok = ok && dynamics(t0 + 0.5 * h, stage, sm, k, &k2);
      stage = x + 0.5 * h * k2;
      ok = ok && dynamics(t0 + 0.5 * h, stage, sm, k, &k3);
      stage = x + h * k3;
      ok = ok && dynamics(t0 + h, stage, s1, k, &k4);
      if (!ok) return fail(t0, "the model's state equations cannot be evaluated");
      x += (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
      if (noisy) {
        for (int i = 0; i < nx; ++i) {
          x[i] += process.spectral_density_sqrt[i] * std::sqrt(h) * normal(process_rng);
        }
      }
    }
  }
  if (measurement.std_dev.size() > 0) {
    std::mt19937_64 rng(measurement.seed);
    const double a = measurement.time_constant_s > 0.0
                         ? std::exp(-segment.sample_time_s / measurement.time_constant_s)
                         : 0.0;
    const double b = std::sqrt(1.0 - a * a);
    for (int i = 0; i < ny; ++i) {
      double state = normal(rng);
      for (int k = 0; k < n; ++k) {
        if (k > 0) state = a * state + b * normal(rng);
        (*measurements)(i, k) += measurement.std_dev[i] * state;
      }
    }
  }
  return true;
}

bool OutputFeedback::IsValid(int num_inputs, int num_outputs, std::string* error) const {
  if (gain.size() == 0) {
    if (reference.size() != 0) {
      *error = "OutputFeedback.reference is given without a gain";
      return false;
    }
    return true;
  }
  if (gain.rows() != num_inputs || gain.cols() != num_outputs) {
    *error = "OutputFeedback.gain must be " + std::to_string(num_inputs) + " x " +
             std::to_string(num_outputs) + " (inputs x outputs), not " +
             std::to_string(gain.rows()) + " x " + std::to_string(gain.cols());
    return false;
  }
  if (!gain.allFinite()) {
    *error = "OutputFeedback.gain has a non-finite entry";
    return false;
  }
  if (reference.size() != 0 && reference.size() != num_outputs) {
    *error = "OutputFeedback.reference must have " + std::to_string(num_outputs) +
             " entries (one per output), not " + std::to_string(reference.size());
    return false;
  }
  if (!reference.allFinite()) {
    *error = "OutputFeedback.reference has a non-finite entry";
    return false;
  }
  return true;
}

bool SimulateInnovationsForm(const Model& model, const Eigen::VectorXd& parameters,
                             const Segment& segment, const Eigen::MatrixXd& gain,
                             const Eigen::VectorXd& innovation_std_dev,
                             const IntegratorOptions& integrator, std::uint64_t seed,
                             Eigen::MatrixXd* measurements, std::string* message) {
  Eigen::MatrixXd inputs;
  return SimulateInnovationsForm(model, parameters, segment, gain, innovation_std_dev,
                                 OutputFeedback(), integrator, seed, measurements, &inputs,
                                 message);
}

bool SimulateInnovationsForm(const Model& model, const Eigen::VectorXd& parameters,
                             const Segment& segment, const Eigen::MatrixXd& gain,
                             const Eigen::VectorXd& innovation_std_dev,
                             const OutputFeedback& feedback, const IntegratorOptions& integrator,
                             std::uint64_t seed, Eigen::MatrixXd* measurements,
                             Eigen::MatrixXd* inputs, std::string* message) {
  const ModelSignature& sig = model.signature();
  const int nx = sig.num_states(), ny = sig.num_outputs(), n = segment.num_samples();
  CheckSimulationSegment(segment, sig);
  std::string error;
  if (!integrator.IsValid(&error)) throw InputError("innovations-form simulation: " + error);
  if (integrator.method != IntegratorOptions::Method::kRungeKutta4) {
    throw InputError("innovations-form simulation: only the RK4 integrator is supported");
  }
  if (parameters.size() != sig.num_parameters() || gain.rows() != nx || gain.cols() != ny ||
      innovation_std_dev.size() != ny) {
    throw InputError("innovations-form simulation: expected " +
                     std::to_string(sig.num_parameters()) + " parameters, a " + std::to_string(nx) +
                     " x " + std::to_string(ny) + " gain and " + std::to_string(ny) +
                     " innovation standard deviations");
  }
  if (inputs == nullptr) throw InputError("innovations-form simulation: no inputs matrix given");
  if (!feedback.IsValid(sig.num_inputs(), sig.num_outputs(), &error)) {
    throw InputError("innovations-form simulation: " + error);
  }
  const bool closed_loop = feedback.gain.size() > 0;
  const Eigen::VectorXd reference =
      feedback.reference.size() ? feedback.reference : Eigen::VectorXd(Eigen::VectorXd::Zero(ny));
  // The applied inputs: the commands, plus G (z_{k−1} − z_ref) filled in as each z_k is
  // drawn (column k + 1 is complete before the step from t_k to t_{k+1} reads it).
  *inputs = segment.inputs;
  std::unique_ptr<ModelEvaluator> evaluator = model.NewEvaluator();
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  const int substeps = integrator.substeps;
  const bool zoh =
      integrator.input_interpolation == IntegratorOptions::InputInterpolation::kZeroOrderHold;
  const double h = segment.sample_time_s / substeps;
  Eigen::VectorXd x = segment.initial_state, k1(nx), k2(nx), k3(nx), k4(nx), stage(nx),
                  u(sig.num_inputs()), nu(ny);
  measurements->resize(ny, n);
  const double* constants = segment.constants.size() ? segment.constants.data() : nullptr;
  auto fail = [&](double t, const std::string& what) {
    std::ostringstream s;
    s << "segment '" << segment.name << "', t = " << t << " s: " << what;
    *message = s.str();
    return false;
  };
  auto dynamics = [&](double t, const Eigen::VectorXd& state, double frac, int k,
                      Eigen::VectorXd* xdot) {
    u = zoh ? Eigen::VectorXd(inputs->col(k))
            : Eigen::VectorXd((1.0 - frac) * inputs->col(k) + frac * inputs->col(k + 1));
    ModelPoint p;
    p.time_s = t;
    p.state = state.data();
    p.input = u.data();
    p.parameters = parameters.data();
    p.constants = constants;
    return evaluator->Dynamics(p, xdot->data(), {}) && xdot->allFinite();
  };
  for (int k = 0; k < n; ++k) {
    const double tk = segment.time_s[k] - segment.time_s[0];
    if (!x.allFinite()) return fail(tk, "the state is not finite (the simulation diverged)");
    ModelPoint p;
    p.time_s = tk;
    p.state = x.data();
    p.input = inputs->col(k).data();
    p.parameters = parameters.data();
    p.constants = constants;
    if (!evaluator->Outputs(p, measurements->col(k).data(), {}) ||
        !measurements->col(k).allFinite()) {
      return fail(tk, "the model's outputs cannot be evaluated");
    }
    for (int i = 0; i < ny; ++i) nu[i] = innovation_std_dev[i] * normal(rng);
    measurements->col(k) += nu;
    if (k + 1 == n) break;
    if (closed_loop) inputs->col(k + 1) += feedback.gain * (measurements->col(k) - reference);
    x += gain * nu;
    for (int j = 0; j < substeps; ++j) {
      const double s0 = double(j) / substeps, s1 = double(j + 1) / substeps;
      const double sm = 0.5 * (s0 + s1), t0 = tk + s0 * segment.sample_time_s;
      bool ok = dynamics(t0, x, s0, k, &k1);
      stage = x + 0.5 * h * k1;
      ok = ok && dynamics(t0 + 0.5 * h, stage, sm, k, &k2);
      stage = x + 0.5 * h * k2;
      ok = ok && dynamics(t0 + 0.5 * h, stage, sm, k, &k3);
      stage = x + h * k3;
      ok = ok && dynamics(t0 + h, stage, s1, k, &k4);
      if (!ok) return fail(t0, "the model's state equations cannot be evaluated");
      x += (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
    }
  }
  return true;
}

}  // namespace mlid
