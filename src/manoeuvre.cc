// SPDX-License-Identifier: Apache-2.0
#include "mlid/manoeuvre.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "mlid/error.h"
#include "nlopt_optimizer.h"

namespace mlid {

bool InputSignal::IsValid(std::string* error) const {
  auto fail = [&](const char* m) {
    if (error) *error = m;
    return false;
  };
  if (!std::isfinite(trim) || !std::isfinite(amplitude) || !std::isfinite(start_s)) {
    return fail("trim, amplitude and start_s must be finite");
  }
  if (!(pulse_s > 0.0) || !std::isfinite(pulse_s)) return fail("pulse_s must be > 0");
  if (shape == Shape::kSweep) {
    if (!(sweep_start_hz > 0.0 && sweep_end_hz > 0.0)) {
      return fail("sweep_start_hz and sweep_end_hz must be > 0");
    }
    if (!(sweep_duration_s > 0.0)) return fail("sweep_duration_s must be > 0");
  }
  if (shape == Shape::kSine) {
    if (!(sine_frequency_hz > 0.0) || !std::isfinite(sine_frequency_hz)) {
      return fail("sine_frequency_hz must be finite and > 0");
    }
    if (!(sine_cycles > 0.0) || !std::isfinite(sine_cycles)) {
      return fail("sine_cycles must be finite and > 0");
    }
  }
  if (shape == Shape::kRampHold) {
    if (!(ramp_s >= 0.0) || !std::isfinite(ramp_s)) return fail("ramp_s must be finite and >= 0");
    if (!(hold_s >= 0.0)) return fail("hold_s must be >= 0 (+inf: hold to the end)");
  }
  return true;
}

bool ParseShape(const std::string& text, InputSignal::Shape* shape) {
  using S = InputSignal::Shape;
  if (text == "constant" || text == "none")
    *shape = S::kConstant;
  else if (text == "step")
    *shape = S::kStep;
  else if (text == "pulse")
    *shape = S::kPulse;
  else if (text == "doublet")
    *shape = S::kDoublet;
  else if (text == "3211" || text == "3-2-1-1")
    *shape = S::k3211;
  else if (text == "sweep")
    *shape = S::kSweep;
  else if (text == "sine" || text == "stick-pumping")
    *shape = S::kSine;
  else if (text == "ramp-hold")
    *shape = S::kRampHold;
  else
    return false;
  return true;
}

const char* ToString(InputSignal::Shape shape) {
  switch (shape) {
    case InputSignal::Shape::kConstant:
      return "constant";
    case InputSignal::Shape::kStep:
      return "step";
    case InputSignal::Shape::kPulse:
      return "pulse";
    case InputSignal::Shape::kDoublet:
      return "doublet";
    case InputSignal::Shape::k3211:
      return "3211";
    case InputSignal::Shape::kSweep:
      return "sweep";
    case InputSignal::Shape::kSine:
      return "sine";
    case InputSignal::Shape::kRampHold:
      return "ramp-hold";
  }
  return "unknown";
}

namespace {

// 0 before τ = 0, up linearly to 1 over `ramp`, 1 for `hold`, down to 0 over `ramp`.
double RampHold(double tau, double ramp, double hold) {
  if (tau < 0.0) return 0.0;
  if (tau < ramp) return tau / ramp;
  if (tau < ramp + hold) return 1.0;
  if (ramp == 0.0) return 0.0;
  const double down = tau - ramp - hold;
  return down < ramp ? 1.0 - down / ramp : 0.0;
}

}  // namespace

Eigen::VectorXd GenerateSignal(const InputSignal& s, const Eigen::VectorXd& time_s) {
  Eigen::VectorXd u = Eigen::VectorXd::Constant(time_s.size(), s.trim);
  const double d = s.pulse_s;
  for (int k = 0; k < time_s.size(); ++k) {
    const double t = time_s[k] - time_s[0] - s.start_s;
    double shape = 0.0;
    switch (s.shape) {
      case InputSignal::Shape::kConstant:
        break;
      case InputSignal::Shape::kStep:
        shape = t >= 0.0 ? 1.0 : 0.0;
        break;
      case InputSignal::Shape::kPulse:
        shape = (t >= 0.0 && t < d) ? 1.0 : 0.0;
        break;
      case InputSignal::Shape::kDoublet:
        shape = (t >= 0.0 && t < d) ? 1.0 : (t >= d && t < 2 * d) ? -1.0 : 0.0;
        break;
      case InputSignal::Shape::k3211:
        if (t >= 0.0 && t < 3 * d)
          shape = 1.0;
        else if (t >= 3 * d && t < 5 * d)
          shape = -1.0;
        else if (t >= 5 * d && t < 6 * d)
          shape = 1.0;
        else if (t >= 6 * d && t < 7 * d)
          shape = -1.0;
        break;
      case InputSignal::Shape::kSweep:
        if (t >= 0.0 && t <= s.sweep_duration_s) {
          const double f0 = s.sweep_start_hz, f1 = s.sweep_end_hz, T = s.sweep_duration_s;
          double phase;
          if (s.sweep_exponential && f1 != f0) {
            const double k = std::log(f1 / f0) / T;
            phase = 2.0 * M_PI * f0 * (std::exp(k * t) - 1.0) / k;
          } else {
            phase = 2.0 * M_PI * (f0 * t + 0.5 * (f1 - f0) / T * t * t);
          }
          shape = std::sin(phase);
        }
        break;
      case InputSignal::Shape::kSine:
        if (t >= 0.0 && t * s.sine_frequency_hz <= s.sine_cycles) {
          shape = std::sin(2.0 * M_PI * s.sine_frequency_hz * t);
        }
        break;
      case InputSignal::Shape::kRampHold:
        shape = RampHold(t, s.ramp_s, s.hold_s);
        break;
    }
    u[k] += s.amplitude * shape;
  }
  return u;
}

double RelativePeakFactor(const Eigen::VectorXd& u) {
  if (u.size() < 2) return std::numeric_limits<double>::quiet_NaN();
  const double rms = std::sqrt(u.squaredNorm() / static_cast<double>(u.size()));
  if (!(rms > 0.0)) return std::numeric_limits<double>::quiet_NaN();
  return (u.maxCoeff() - u.minCoeff()) / (2.0 * std::sqrt(2.0) * rms);
}

// --- multisine ------------------------------------------------------------------------

bool MultisineOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  if (num_inputs < 1) return fail("num_inputs must be >= 1");
  if (!(period_s > 0.0) || !std::isfinite(period_s)) return fail("period_s must be > 0");
  if (!(min_frequency_hz > 0.0) || !std::isfinite(min_frequency_hz)) {
    return fail("min_frequency_hz must be > 0");
  }
  if (!(max_frequency_hz >= min_frequency_hz) || !std::isfinite(max_frequency_hz)) {
    return fail("max_frequency_hz must be finite and >= min_frequency_hz");
  }
  const long k_min = static_cast<long>(std::ceil(min_frequency_hz * period_s - 1e-9));
  const long k_max = static_cast<long>(std::floor(max_frequency_hz * period_s + 1e-9));
  if (k_max - k_min + 1 < num_inputs) {
    std::ostringstream m;
    m << "min_frequency_hz .. max_frequency_hz holds " << std::max(0L, k_max - k_min + 1)
      << " harmonics of 1/period_s = " << 1.0 / period_s
      << " Hz, fewer than num_inputs = " << num_inputs;
    return fail(m.str());
  }
  if (k_max > 100000) return fail("max_frequency_hz * period_s must be <= 100000 harmonics");
  if (!amplitudes.empty()) {
    if (static_cast<int>(amplitudes.size()) != num_inputs) {
      return fail("amplitudes must be empty or hold one entry per input (num_inputs)");
    }
    for (double a : amplitudes) {
      if (!(a > 0.0) || !std::isfinite(a)) return fail("amplitudes must be finite and > 0");
    }
  }
  if (max_evaluations < 1) return fail("max_evaluations must be >= 1");
  if (grid_samples != 0 && grid_samples < 4 * k_max) {
    return fail("grid_samples must be 0 or >= 4 times the highest harmonic");
  }
  return true;
}

namespace {

// The unit-amplitude sum Σ cos(2π k j/N + φ_k) on the grid j = 0…N−1, with the
// smooth peak surrogate f = (1/p) log mean |u|^p and its gradient in φ.
class PeakObjective {
 public:
  PeakObjective(const std::vector<int>& harmonics, int grid)
      : c_(grid, harmonics.size()), s_(grid, harmonics.size()) {
    for (int j = 0; j < grid; ++j) {
      for (size_t i = 0; i < harmonics.size(); ++i) {
        const double angle = 2.0 * M_PI * harmonics[i] * j / grid;
        c_(j, i) = std::cos(angle);
        s_(j, i) = std::sin(angle);
      }
    }
  }

  Eigen::VectorXd Signal(const Eigen::VectorXd& phi) const {
    return c_ * phi.array().cos().matrix() - s_ * phi.array().sin().matrix();
  }

  double Value(const Eigen::VectorXd& phi, double p, Eigen::VectorXd* gradient) const {
    const Eigen::VectorXd u = Signal(phi);
    const double peak = u.cwiseAbs().maxCoeff();
    const Eigen::ArrayXd v = u.array().abs() / peak;
    const double mean = v.pow(p).mean();
    if (gradient) {
      // ∂f/∂φ_k = mean(v^{p−1} sign(u) ∂u/∂φ_k) / (peak · mean), ∂u/∂φ_k = −sin(α + φ_k).
      const Eigen::VectorXd w =
          (v.pow(p - 1.0) * u.array().sign()).matrix() / (peak * mean * u.size());
      const Eigen::ArrayXd sw = (s_.transpose() * w).array();
      const Eigen::ArrayXd cw = (c_.transpose() * w).array();
      *gradient = (-(sw * phi.array().cos()) - cw * phi.array().sin()).matrix();
    }
    return std::log(peak) + std::log(mean) / p;
  }

 private:
  Eigen::MatrixXd c_, s_;
};

struct NloptData {
  const PeakObjective* objective;
  double p;
  int evaluations;
};

double NloptObjective(const std::vector<double>& x, std::vector<double>& grad, void* data) {
  auto* d = static_cast<NloptData*>(data);
  ++d->evaluations;
  const Eigen::Map<const Eigen::VectorXd> phi(x.data(), static_cast<Eigen::Index>(x.size()));
  Eigen::VectorXd g;
  const double f = d->objective->Value(phi, d->p, grad.empty() ? nullptr : &g);
  if (!grad.empty()) std::copy(g.data(), g.data() + g.size(), grad.begin());
  return f;
}

// Σ a_k cos(2π k t/T + φ_k) and its time derivative.
double SumAt(const MultisineInput& in, double period, double t, double* slope) {
  double u = 0.0, du = 0.0;
  for (size_t i = 0; i < in.harmonics.size(); ++i) {
    const double w = 2.0 * M_PI * in.harmonics[i] / period;
    u += in.amplitudes[i] * std::cos(w * t + in.phases_rad[i]);
    du -= in.amplitudes[i] * w * std::sin(w * t + in.phases_rad[i]);
  }
  if (slope) *slope = du;
  return u;
}

}  // namespace

MultisineDesign DesignMultisine(const MultisineOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw InputError("multisine: " + error);
  const double T = options.period_s;
  const int m = options.num_inputs;
  const int k_min = std::max(1, static_cast<int>(std::ceil(options.min_frequency_hz * T - 1e-9)));
  const int k_max = static_cast<int>(std::floor(options.max_frequency_hz * T + 1e-9));
  const int grid = options.grid_samples > 0 ? options.grid_samples : std::max(512, 32 * k_max);
  MultisineDesign design;
  design.period_s = T;
  design.inputs.resize(m);
  for (int k = k_min; k <= k_max; ++k) design.inputs[(k - k_min) % m].harmonics.push_back(k);
  for (int j = 0; j < m; ++j) {
    MultisineInput& in = design.inputs[j];
    const int n = static_cast<int>(in.harmonics.size());
    Eigen::VectorXd phi(n);
    for (int i = 0; i < n; ++i) phi[i] = -M_PI * i * (i + 1.0) / n;  // i + 1 = 1…M
    const PeakObjective objective(in.harmonics, grid);
    in.schroeder_peak_factor = RelativePeakFactor(objective.Signal(phi));
    in.peak_factor = in.schroeder_peak_factor;
    if (options.optimise_phases && n > 1) {
      std::vector<double> x(phi.data(), phi.data() + n);
      for (double p : {8.0, 32.0, 128.0}) {
        NloptData data{&objective, p, 0};
        internal::NloptOptimizer opt(NLOPT_LD_LBFGS, static_cast<unsigned>(n));
        opt.SetMinObjective(NloptObjective, &data);
        opt.SetMaxEvaluations(options.max_evaluations);
        opt.SetRelativeFunctionTolerance(1e-12);
        opt.SetRelativeStepTolerance(1e-10);
        double f = 0.0;
        try {
          opt.Optimize(x, f);
        } catch (const std::exception&) {
          // NLopt's roundoff-limited stop keeps the best x it found.
        }
        design.evaluations += data.evaluations;
      }
      const Eigen::Map<const Eigen::VectorXd> best(x.data(), n);
      const double rpf = RelativePeakFactor(objective.Signal(best));
      if (rpf < in.peak_factor) {
        in.peak_factor = rpf;
        phi = best;
      }
    }
    for (int i = 0; i < n; ++i) phi[i] = std::remainder(phi[i], 2.0 * M_PI);
    in.amplitudes = Eigen::VectorXd::Ones(n);
    in.phases_rad = phi;
    // Shift to the zero crossing of smallest slope: u(t0) = 0 becomes u(0) = 0.
    const Eigen::VectorXd u = objective.Signal(phi);
    double best_t = 0.0, best_slope = std::numeric_limits<double>::infinity();
    for (int g = 0; g < grid; ++g) {
      const double u0 = u[g], u1 = u[(g + 1) % grid];
      if ((u0 <= 0.0) == (u1 <= 0.0)) continue;
      double lo = T * g / grid, hi = T * (g + 1) / grid;
      for (int it = 0; it < 60; ++it) {
        const double mid = 0.5 * (lo + hi);
        ((SumAt(in, T, mid, nullptr) <= 0.0) == (u0 <= 0.0) ? lo : hi) = mid;
      }
      double slope = 0.0;
      SumAt(in, T, 0.5 * (lo + hi), &slope);
      if (std::abs(slope) < best_slope) {
        best_slope = std::abs(slope);
        best_t = 0.5 * (lo + hi);
      }
    }
    for (int i = 0; i < n; ++i) {
      in.phases_rad[i] =
          std::remainder(phi[i] + 2.0 * M_PI * in.harmonics[i] * best_t / T, 2.0 * M_PI);
    }
    const Eigen::VectorXd shifted = objective.Signal(in.phases_rad);
    in.peak_factor = RelativePeakFactor(shifted);
    const double amplitude = options.amplitudes.empty() ? 1.0 : options.amplitudes[j];
    in.amplitudes *= amplitude / shifted.cwiseAbs().maxCoeff();
  }
  return design;
}

Eigen::MatrixXd GenerateMultisine(const MultisineDesign& design, const Eigen::VectorXd& time_s,
                                  double start_s, double cycles) {
  if (!(cycles > 0.0) || !std::isfinite(cycles) || !std::isfinite(start_s)) {
    throw InputError("multisine: cycles must be finite and > 0, start_s finite");
  }
  Eigen::MatrixXd u = Eigen::MatrixXd::Zero(design.inputs.size(), time_s.size());
  const double end = cycles * design.period_s;
  for (int k = 0; k < time_s.size(); ++k) {
    const double t = time_s[k] - time_s[0] - start_s;
    if (t < 0.0 || t > end) continue;
    for (size_t j = 0; j < design.inputs.size(); ++j) {
      u(j, k) = SumAt(design.inputs[j], design.period_s, t, nullptr);
    }
  }
  return u;
}

// --- programmes -----------------------------------------------------------------------

bool ParseProgramme(const std::string& text, Programme* programme) {
  if (text == "level-acceleration")
    *programme = Programme::kLevelAcceleration;
  else if (text == "level-deceleration")
    *programme = Programme::kLevelDeceleration;
  else if (text == "steady-heading-sideslip")
    *programme = Programme::kSteadyHeadingSideslip;
  else if (text == "bank-to-bank")
    *programme = Programme::kBankToBank;
  else
    return false;
  return true;
}

const char* ToString(Programme programme) {
  switch (programme) {
    case Programme::kLevelAcceleration:
      return "level-acceleration";
    case Programme::kLevelDeceleration:
      return "level-deceleration";
    case Programme::kSteadyHeadingSideslip:
      return "steady-heading-sideslip";
    case Programme::kBankToBank:
      return "bank-to-bank";
  }
  return "unknown";
}

bool ProgrammeOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = std::string(ToString(programme)) + ": " + m;
    return false;
  };
  const std::vector<std::string> names = {elevator_channel, aileron_channel, rudder_channel,
                                          throttle_channel};
  for (size_t i = 0; i < names.size(); ++i) {
    if (names[i].empty()) return fail("channel names must not be empty");
    for (size_t j = 0; j < i; ++j) {
      if (names[i] == names[j]) return fail("channel name '" + names[i] + "' is used twice");
    }
  }
  for (double v : {elevator_trim_rad, aileron_trim_rad, rudder_trim_rad}) {
    if (!std::isfinite(v))
      return fail("elevator_trim_rad, aileron_trim_rad, rudder_trim_rad must be finite");
  }
  if (!(throttle_trim >= 0.0 && throttle_trim <= 1.0))
    return fail("throttle_trim must be in [0, 1]");
  if (!std::isfinite(start_s)) return fail("start_s must be finite");
  switch (programme) {
    case Programme::kLevelAcceleration:
    case Programme::kLevelDeceleration: {
      if (!(throttle_change > 0.0)) return fail("throttle_change must be > 0");
      const double end = programme == Programme::kLevelAcceleration
                             ? throttle_trim + throttle_change
                             : throttle_trim - throttle_change;
      if (!(end >= 0.0 && end <= 1.0)) {
        return fail("throttle_trim +/- throttle_change must stay in [0, 1]");
      }
      if (!(throttle_ramp_s >= 0.0) || !std::isfinite(throttle_ramp_s)) {
        return fail("throttle_ramp_s must be finite and >= 0");
      }
      break;
    }
    case Programme::kSteadyHeadingSideslip:
      if (!std::isfinite(rudder_amplitude_rad) || rudder_amplitude_rad == 0.0) {
        return fail("rudder_amplitude_rad must be finite and != 0");
      }
      if (!std::isfinite(aileron_per_rudder)) return fail("aileron_per_rudder must be finite");
      if (!(ramp_s >= 0.0) || !std::isfinite(ramp_s)) return fail("ramp_s must be finite and >= 0");
      if (!(hold_s > 0.0) || !std::isfinite(hold_s)) return fail("hold_s must be finite and > 0");
      break;
    case Programme::kBankToBank:
      if (!std::isfinite(aileron_amplitude_rad) || aileron_amplitude_rad == 0.0) {
        return fail("aileron_amplitude_rad must be finite and != 0");
      }
      if (!(roll_pulse_s > 0.0) || !std::isfinite(roll_pulse_s)) {
        return fail("roll_pulse_s must be finite and > 0");
      }
      if (!(bank_hold_s >= 0.0) || !std::isfinite(bank_hold_s)) {
        return fail("bank_hold_s must be finite and >= 0");
      }
      if (reversals < 0) return fail("reversals must be >= 0");
      break;
  }
  return true;
}

double ProgrammeDuration(const ProgrammeOptions& o) {
  switch (o.programme) {
    case Programme::kLevelAcceleration:
    case Programme::kLevelDeceleration:
      return o.throttle_ramp_s;
    case Programme::kSteadyHeadingSideslip:
      return 2.0 * o.ramp_s + o.hold_s;
    case Programme::kBankToBank:
      return o.roll_pulse_s + (o.reversals + 1) * o.bank_hold_s + o.reversals * o.roll_pulse_s;
  }
  return 0.0;
}

namespace {

// The bank-to-bank aileron shape (±1, 0) at τ after the programme's start.
double BankToBank(const ProgrammeOptions& o, double tau) {
  if (tau < 0.0) return 0.0;
  const double half = 0.5 * o.roll_pulse_s;
  if (tau < half) return 1.0;
  tau -= half + o.bank_hold_s;
  double sign = 1.0;
  for (int r = 0; r < o.reversals; ++r) {
    sign = -sign;
    if (tau < 0.0) return 0.0;
    if (tau < o.roll_pulse_s) return sign;
    tau -= o.roll_pulse_s + o.bank_hold_s;
  }
  if (tau < 0.0) return 0.0;
  return tau < half ? -sign : 0.0;
}

}  // namespace

Record GenerateProgramme(const ProgrammeOptions& o, const Eigen::VectorXd& time_s) {
  std::string error;
  if (!o.IsValid(&error)) throw InputError("programme " + error);
  const int n = static_cast<int>(time_s.size());
  Eigen::VectorXd de = Eigen::VectorXd::Constant(n, o.elevator_trim_rad);
  Eigen::VectorXd da = Eigen::VectorXd::Constant(n, o.aileron_trim_rad);
  Eigen::VectorXd dr = Eigen::VectorXd::Constant(n, o.rudder_trim_rad);
  Eigen::VectorXd throttle = Eigen::VectorXd::Constant(n, o.throttle_trim);
  for (int k = 0; k < n; ++k) {
    const double tau = time_s[k] - time_s[0] - o.start_s;
    switch (o.programme) {
      case Programme::kLevelAcceleration:
      case Programme::kLevelDeceleration: {
        const double sign = o.programme == Programme::kLevelAcceleration ? 1.0 : -1.0;
        const double ramp =
            RampHold(tau, o.throttle_ramp_s, std::numeric_limits<double>::infinity());
        throttle[k] += sign * o.throttle_change * ramp;
        break;
      }
      case Programme::kSteadyHeadingSideslip: {
        const double shape = RampHold(tau, o.ramp_s, o.hold_s);
        dr[k] += o.rudder_amplitude_rad * shape;
        da[k] += o.aileron_per_rudder * o.rudder_amplitude_rad * shape;
        break;
      }
      case Programme::kBankToBank:
        da[k] += o.aileron_amplitude_rad * BankToBank(o, tau);
        break;
    }
  }
  Record r(std::string("programme:") + ToString(o.programme));
  r.set_time_s(time_s);
  r.AddChannel({o.elevator_channel, "rad", "rad", de});
  r.AddChannel({o.aileron_channel, "rad", "rad", da});
  r.AddChannel({o.rudder_channel, "rad", "rad", dr});
  r.AddChannel({o.throttle_channel, "1", "1", throttle});
  r.SetMetadata("programme", ToString(o.programme));
  return r;
}

}  // namespace mlid
