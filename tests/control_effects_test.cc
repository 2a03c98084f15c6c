// SPDX-License-Identifier: Apache-2.0
// Control-system effects inside the model (control_effects.h): names and refusals, the
// Jacobians of every effect against central differences (on a short-period text model and
// on the AircraftModel), the lag and the Padé delay against ControlChannel's open-loop
// result on a doublet, and the estimation of each effect's parameters by output error from
// records flown through ControlChannel (a pure delay, an exact lag, an exact deadzone) or
// through the effect itself (shaping, rate limit), over 50 seeds each: the bias and scatter
// against the Cramér-Rao σ the estimator reports; and a delay with a lag on the
// AircraftModel.
#include "mlid/aircraft/control_effects.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "aircraft_test_sets.h"
#include "mlid/aircraft/aircraft_model.h"
#include "mlid/aircraft/control_system.h"
#include "mlid/error.h"
#include "mlid/manoeuvre.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "mlid/simulation.h"
#include "monte_carlo_support.h"
#include "short_period_model.h"

namespace mlid::aircraft {
namespace {

using Kind = ControlEffect::Kind;

// The shared short-period model with a normal-acceleration output (short_period_model.h).
const char* const kModel = testing_models::kShortPeriodModel;

ControlEffect Effect(Kind kind, const std::string& input, const std::string& name = "") {
  ControlEffect e;
  e.kind = kind;
  e.input = input;
  e.name = name;
  return e;
}

// A rate-limited lag on "de" with parameter names "<name>." and smoothing δ.
ControlEffect RateLimit(const std::string& name, double delta) {
  ControlEffect e = Effect(Kind::kRateLimitedLag, "de", name);
  e.smoothing = delta;
  return e;
}

ModelDefinition ShortPeriod() { return ParseModelText(kModel, "short_period.toml"); }

const double kDt = 0.02;
const int kSamples = 1000;
const Eigen::Vector3d kNoise(2e-3, 3e-3, 0.08);

// A multisine pilot command [rad], zero at t = 0 (the channels start at rest there).
double Command(double t) {
  return 0.03 * std::sin(2.0 * M_PI * 0.3 * t) + 0.02 * std::sin(2.0 * M_PI * 0.9 * t) +
         0.015 * std::sin(2.0 * M_PI * 1.7 * t);
}

Segment MakeSegmentOn(const Eigen::VectorXd& input, int nx) {
  Segment s;
  s.name = "sp";
  s.sample_time_s = kDt;
  s.time_s = Eigen::VectorXd::LinSpaced(input.size(), 0.0, kDt * (input.size() - 1));
  s.inputs = input.transpose();
  s.measurements = Eigen::MatrixXd::Zero(3, input.size());
  s.initial_state = Eigen::VectorXd::Zero(nx);
  s.initial_state_free.assign(nx, false);
  return s;
}

Eigen::VectorXd Multisine() {
  Eigen::VectorXd c(kSamples);
  for (int k = 0; k < kSamples; ++k) c[k] = Command(k * kDt);
  return c;
}

Eigen::MatrixXd Simulate(const Model& model, const Eigen::VectorXd& theta, const Segment& segment,
                         Eigen::MatrixXd* states = nullptr) {
  Simulator simulator(model, IntegratorOptions());
  Eigen::MatrixXd y;
  const SimulationStatus status =
      simulator.Simulate(segment, theta, segment.initial_state, &y, nullptr, nullptr, states);
  EXPECT_TRUE(status.ok) << status.message;
  return y;
}

// The base parameters (free) then the effects' (free, at `start`).
ParameterSet Parameters(const ModelDefinition& def, const ControlEffectsModel& model,
                        const std::vector<double>& start) {
  ParameterSet set = def.parameters;
  std::vector<Parameter> effects = model.EffectParameters();
  for (size_t j = 0; j < effects.size(); ++j) {
    effects[j].value = start[j];
    set.Add(effects[j]);
  }
  return set;
}

// Evaluates f or h of `model` at (x, u, θ) with all three Jacobians, and checks each
// against central differences (relative step 1e-6, tolerance 1e-6 · max(1, |J|)).
void ExpectJacobiansMatchDifferences(const Model& model, const Eigen::VectorXd& x,
                                     const Eigen::VectorXd& u, const Eigen::VectorXd& theta,
                                     bool dynamics) {
  const int nx = model.num_states(), nu = model.num_inputs(), np = model.num_parameters();
  const int rows = dynamics ? nx : model.num_outputs();
  auto evaluator = model.NewEvaluator();
  evaluator->SetDimensions(nx, model.num_outputs(), np);
  auto eval = [&](const Eigen::VectorXd& xs, const Eigen::VectorXd& us, const Eigen::VectorXd& ts,
                  Eigen::MatrixXd* jx, Eigen::MatrixXd* ju, Eigen::MatrixXd* jp) {
    ModelPoint p;
    p.state = xs.data();
    p.input = us.data();
    p.parameters = ts.data();
    ModelJacobians jac;
    if (jx) {
      jx->resize(rows, nx);
      ju->resize(rows, nu);
      jp->resize(rows, np);
      jac = {jx->data(), ju->data(), jp->data()};
    }
    Eigen::VectorXd v(rows);
    const bool ok =
        dynamics ? evaluator->Dynamics(p, v.data(), jac) : evaluator->Outputs(p, v.data(), jac);
    EXPECT_TRUE(ok);
    return v;
  };
  Eigen::MatrixXd jx, ju, jp;
  const Eigen::VectorXd v0 = eval(x, u, theta, &jx, &ju, &jp);
  const Eigen::VectorXd again = eval(x, u, theta, nullptr, nullptr, nullptr);
  EXPECT_EQ((v0 - again).norm(), 0.0);  // the values do not depend on the Jacobians asked
  const char* what = dynamics ? "f" : "h";
  auto check = [&](const Eigen::MatrixXd& analytic, const Eigen::VectorXd& at, int which,
                   const std::vector<std::string>& names) {
    for (int j = 0; j < at.size(); ++j) {
      const double h = 1e-6 * std::max(1.0, std::abs(at[j]));
      Eigen::VectorXd plus = at, minus = at;
      plus[j] += h;
      minus[j] -= h;
      Eigen::VectorXd vp, vm;
      if (which == 0) {
        vp = eval(plus, u, theta, nullptr, nullptr, nullptr);
        vm = eval(minus, u, theta, nullptr, nullptr, nullptr);
      } else if (which == 1) {
        vp = eval(x, plus, theta, nullptr, nullptr, nullptr);
        vm = eval(x, minus, theta, nullptr, nullptr, nullptr);
      } else {
        vp = eval(x, u, plus, nullptr, nullptr, nullptr);
        vm = eval(x, u, minus, nullptr, nullptr, nullptr);
      }
      const Eigen::VectorXd fd = (vp - vm) / (2.0 * h);
      for (int r = 0; r < rows; ++r) {
        EXPECT_NEAR(analytic(r, j), fd[r], 1e-6 * std::max(1.0, std::abs(fd[r])))
            << "d" << what << "[" << r << "]/d " << names[j];
      }
    }
  };
  check(jx, x, 0, model.signature().states);
  check(ju, u, 1, model.signature().inputs);
  check(jp, theta, 2, model.signature().parameters);
}

TEST(ControlEffectsModel, AppendsItsStatesAndParametersAfterTheBase) {
  const ModelDefinition def = ShortPeriod();
  ControlEffect lag = Effect(Kind::kActuatorLag, "de", "elevator");
  ControlEffect delay = Effect(Kind::kTimeDelay, "de", "elevator");
  ControlEffect shaping = Effect(Kind::kShaping, "de");
  const ControlEffectsModel model(def.model, {shaping, delay, lag});
  EXPECT_EQ(model.signature().states,
            (std::vector<std::string>{"alpha", "q", "elevator.pade1", "elevator.pade2",
                                      "elevator.actuator"}));
  EXPECT_EQ(
      model.signature().parameters,
      (std::vector<std::string>{"Za", "Zde", "Ma", "Mq", "Mde", "de.gearing", "de.gearing_exponent",
                                "elevator.time_delay", "elevator.lag"}));
  EXPECT_EQ(model.signature().inputs, def.model->signature().inputs);
  EXPECT_EQ(model.signature().outputs, def.model->signature().outputs);
  EXPECT_EQ(model.parameter_of(1), 7);
  EXPECT_EQ(model.state_of(1), 2);
  EXPECT_EQ(model.state_of(0), -1);
  EXPECT_EQ(model.EffectParameters().size(), 4u);
  EXPECT_EQ(model.EffectParameters()[3].name, "elevator.lag");
  EXPECT_EQ(model.EffectParameters()[3].lower, 0.005);
  // For an integration step of 0.02 s the bounds keep RK4 stable: τ ≥ 1.5 h, T ≥ 0.5 h,
  // and τ starts at twice its bound.
  const std::vector<Parameter> stable = model.EffectParameters(0.02);
  EXPECT_EQ(stable[0].lower, -std::numeric_limits<double>::infinity());
  EXPECT_EQ(stable[0].value, 1.0);
  EXPECT_EQ(stable[1].lower, 1.0);
  EXPECT_EQ(stable[1].value, 1.0);
  EXPECT_NEAR(stable[2].lower, 0.03, 1e-15);
  EXPECT_NEAR(stable[2].value, 0.06, 1e-15);
  EXPECT_NEAR(stable[3].lower, 0.01, 1e-15);
  EXPECT_EQ(stable[3].value, 0.05);
  EXPECT_THROW(model.EffectParameters(-1.0), InputError);
  // Trim: a command of 0.02 rad with k = 1.5, n = 1 puts both delay states and the lag at
  // the shaped command 0.03 (z₂ = 0), and the surface there.
  Eigen::VectorXd theta(9);
  theta << -1.2, -0.15, -5.0, -1.8, -7.0, 1.5, 1.0, 0.1, 0.05;
  const Eigen::VectorXd x0 =
      model.InitialState(Eigen::Vector2d(0.1, 0.2), Eigen::VectorXd::Constant(1, 0.02), theta);
  ASSERT_EQ(x0.size(), 5);
  EXPECT_EQ(x0[0], 0.1);
  EXPECT_NEAR(x0[2], 0.03, 1e-15);
  EXPECT_EQ(x0[3], 0.0);
  EXPECT_NEAR(x0[4], 0.03, 1e-15);
  EXPECT_NEAR(model.Surfaces(x0, Eigen::VectorXd::Constant(1, 0.02), theta)[0], 0.03, 1e-15);
  // There the effect states are at rest.
  auto evaluator = model.NewEvaluator();
  ModelPoint point;
  const Eigen::VectorXd u0 = Eigen::VectorXd::Constant(1, 0.02);
  point.state = x0.data();
  point.input = u0.data();
  point.parameters = theta.data();
  Eigen::VectorXd xdot(5);
  ASSERT_TRUE(evaluator->Dynamics(point, xdot.data(), ModelJacobians()));
  EXPECT_LT(xdot.tail(3).norm(), 1e-15);
}

TEST(ControlEffectsModel, RefusesBadEffectsNamingThem) {
  const ModelDefinition def = ShortPeriod();
  auto message = [&](std::vector<ControlEffect> effects) {
    try {
      ControlEffectsModel model(def.model, std::move(effects));
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message({Effect(Kind::kActuatorLag, "dr")}).find("has no input 'dr' (its inputs: de)"),
            std::string::npos);
  ControlEffect pade3 = Effect(Kind::kTimeDelay, "de");
  pade3.pade_order = 3;
  EXPECT_NE(message({pade3}).find("control effect 1 (time_delay on 'de'): pade_order"),
            std::string::npos);
  EXPECT_NE(message({Effect(Kind::kActuatorLag, "de"), Effect(Kind::kActuatorLag, "de")})
                .find("control effect 2 (actuator_lag on 'de'): the parameter 'de.lag' is "
                      "already a parameter"),
            std::string::npos);
  ControlEffect sharp = Effect(Kind::kDeadzone, "de");
  sharp.smoothing = 0.0;
  EXPECT_NE(message({sharp}).find("smoothing must be > 0"), std::string::npos);
  EXPECT_NE(message({Effect(Kind::kActuatorLag, "de", "Za"), Effect(Kind::kShaping, "de", "Za")})
                .find("no error"),
            std::string::npos);  // "Za.lag" is not "Za"
}

// Every effect in one chain (breakout, shaping, deadzone, a second-order Padé delay, a
// rate-limited lag) and a first-order delay then a lag: f and h with their Jacobians wrt
// x, u and θ against central differences, at points inside and outside the deadzone and
// the rate limit.
TEST(ControlEffectsModel, JacobiansMatchCentralDifferences) {
  const ModelDefinition def = ShortPeriod();
  ControlEffect breakout = Effect(Kind::kBreakout, "de"), deadzone = Effect(Kind::kDeadzone, "de");
  breakout.smoothing = 2e-3;
  deadzone.smoothing = 1e-3;
  ControlEffect shaping = Effect(Kind::kShaping, "de");
  shaping.reference = 0.05;
  const ControlEffectsModel all(def.model, {breakout, shaping, deadzone,
                                            Effect(Kind::kTimeDelay, "de"), RateLimit("de", 0.1)});
  Eigen::VectorXd theta(all.num_parameters());
  // base, breakout, k, n, deadzone, τ, T, R
  theta << -1.2, -0.15, -5.0, -1.8, -7.0, 0.004, 1.3, 1.6, 0.006, 0.08, 0.05, 0.4;
  for (const double command : {0.03, -0.011, 0.0105, 0.002}) {
    for (const double lag_state : {0.01, 0.04}) {  // |v − s|/(T R) small and large
      SCOPED_TRACE("command " + std::to_string(command) + ", s " + std::to_string(lag_state));
      Eigen::VectorXd x(5);
      x << 0.05, -0.1, 0.012, 0.003, lag_state;
      const Eigen::VectorXd u = Eigen::VectorXd::Constant(1, command);
      ExpectJacobiansMatchDifferences(all, x, u, theta, true);
      ExpectJacobiansMatchDifferences(all, x, u, theta, false);
    }
  }
  ControlEffect pade1 = Effect(Kind::kTimeDelay, "de");
  pade1.pade_order = 1;
  const ControlEffectsModel lag_delay(def.model, {pade1, Effect(Kind::kActuatorLag, "de")});
  Eigen::VectorXd t2(7);
  t2 << -1.2, -0.15, -5.0, -1.8, -7.0, 0.07, 0.09;
  Eigen::VectorXd x2(4);
  x2 << 0.05, -0.1, 0.012, -0.004;
  ExpectJacobiansMatchDifferences(lag_delay, x2, Eigen::VectorXd::Constant(1, 0.02), t2, true);
  ExpectJacobiansMatchDifferences(lag_delay, x2, Eigen::VectorXd::Constant(1, 0.02), t2, false);
}

// The wrapper on the AircraftModel (longitudinal reduction of the Navion, four inputs): an
// elevator delay and lag, a throttle lag; the other inputs pass through.
TEST(ControlEffectsModel, WrapsTheAircraftModelWithExactJacobians) {
  using F = testing::NavionFacts;
  AircraftModelOptions options;
  options.engine.max_thrust_n = 3000.0;
  options.engine.time_constant_s = 1.5;
  options.reduction = AircraftReduction::kLongitudinal;
  Eigen::VectorXd trim = Eigen::VectorXd::Zero(13);
  trim[AircraftModel::kU] = F::kSpeedMps;
  const double drag = F::Qbar() * F::kAreaM2 * 0.05;
  trim[AircraftModel::kThrust] = drag;
  options.reference_state = trim;
  auto aircraft = std::make_shared<AircraftModel>(
      std::make_shared<DerivativeSetModel>(testing::NavionSet()), options);
  ControlEffect throttle = Effect(Kind::kActuatorLag, "throttle", "engine");
  const ControlEffectsModel model(aircraft,
                                  {Effect(Kind::kTimeDelay, "de", "elevator"),
                                   Effect(Kind::kActuatorLag, "de", "elevator"), throttle});
  ASSERT_EQ(model.num_states(), aircraft->num_states() + 4);
  EXPECT_EQ(model.jacobian_method(), Model::JacobianMethod::kAutomatic);
  Eigen::VectorXd theta(model.num_parameters());
  theta.head(aircraft->num_parameters()) = aircraft->nominal_parameters();
  theta.tail(3) << 0.1, 0.06, 0.4;
  Eigen::VectorXd u(4);
  u << 0.01, 0.0, 0.0, drag / 3000.0 + 0.05;
  Eigen::VectorXd x = model.InitialState(aircraft->ReduceState(trim), u, theta);
  x.tail(4) += Eigen::Vector4d(0.004, -0.002, 0.003, 0.01);
  ExpectJacobiansMatchDifferences(model, x, u, theta, true);
  ExpectJacobiansMatchDifferences(model, x, u, theta, false);
}

// A 0.05 rad doublet (1 s pulses from t = 1 s) through an actuator lag of 0.1 s, and through
// a delay of 0.1 s then the lag, flown by ControlChannel open loop and by the wrapper's
// states under RK4 at 50 Hz. The lag agrees to 1e-6 of the amplitude (RK4's error on the
// exact ramp solution CS-7); the Padé delay, second order, to 3.3 % of the amplitude at
// the doublet's steps (its ringing) and to 0.6 % RMS, and the short-period outputs driven
// by the two surfaces to 0.5 % of their RMS.
TEST(ControlEffectsModel, LagAndPadeDelayFollowTheControlChannelOnADoublet) {
  const ModelDefinition def = ShortPeriod();
  const int n = 400;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, kDt * (n - 1));
  InputSignal doublet;
  doublet.shape = InputSignal::Shape::kDoublet;
  doublet.amplitude = 0.05;
  doublet.start_s = 1.0;
  doublet.pulse_s = 1.0;
  const Eigen::VectorXd pilot = GenerateSignal(doublet, time);
  ASSERT_NEAR(pilot.maxCoeff(), 0.05, 1e-15);
  const Eigen::VectorXd base_theta = def.parameters.values();
  // Case 0: the lag alone; 1 and 2: a delay by Padé of that order, then the lag.
  const double max_limit[3] = {5e-5, 0.3, 0.13}, rms_limit[3] = {5e-6, 0.035, 0.015};
  const double output_limit[3] = {1e-3, 0.013, 0.005};
  for (int order = 0; order <= 2; ++order) {
    SCOPED_TRACE("Pade order " + std::to_string(order));
    ControlChannelOptions channel;
    channel.actuator_time_constant_s = 0.1;
    channel.time_delay_s = order > 0 ? 0.1 : 0.0;
    const Eigen::VectorXd open_loop = ApplyControlChannel(channel, time, pilot);
    std::vector<ControlEffect> effects = {Effect(Kind::kActuatorLag, "de")};
    if (order > 0) {
      ControlEffect delay = Effect(Kind::kTimeDelay, "de");
      delay.pade_order = order;
      effects.insert(effects.begin(), delay);
    }
    const auto model = std::make_shared<ControlEffectsModel>(def.model, effects);
    Eigen::VectorXd theta(model->num_parameters());
    theta.head(5) = base_theta;
    theta.tail(theta.size() - 5).setConstant(0.1);
    Segment segment = MakeSegmentOn(pilot, model->num_states());
    segment.initial_state =
        model->InitialState(Eigen::Vector2d::Zero(), Eigen::VectorXd::Constant(1, 0.0), theta);
    Eigen::MatrixXd states;
    const Eigen::MatrixXd y = Simulate(*model, theta, segment, &states);
    const Eigen::VectorXd surface = states.row(model->num_states() - 1).transpose();
    const double max_error = (surface - open_loop).cwiseAbs().maxCoeff() / 0.05;
    const double rms_error = std::sqrt((surface - open_loop).squaredNorm() / n) / 0.05;
    // The base model flown with ControlChannel's surface, and with the wrapper's surface
    // sampled: both interpolate the surface linearly between samples, where the wrapper
    // integrates the lag within the step.
    const Eigen::MatrixXd y_open = Simulate(*def.model, base_theta, MakeSegmentOn(open_loop, 2));
    const Eigen::MatrixXd y_sampled = Simulate(*def.model, base_theta, MakeSegmentOn(surface, 2));
    double output_error = 0.0, interpolation = 0.0;
    for (int i = 0; i < 3; ++i) {
      const double rms = std::sqrt(y_open.row(i).squaredNorm() / n);
      output_error =
          std::max(output_error, std::sqrt((y.row(i) - y_open.row(i)).squaredNorm() / n) / rms);
      interpolation =
          std::max(interpolation, std::sqrt((y.row(i) - y_sampled.row(i)).squaredNorm() / n) / rms);
    }
    std::printf(
        "%s: surface max error %.3g, RMS %.3g of the amplitude; outputs %.3g of their RMS "
        "(%.3g of it from interpolating the surface between samples)\n",
        order == 0   ? "lag 0.1 s"
        : order == 1 ? "Pade-1 delay 0.1 s + lag"
                     : "Pade-2 delay 0.1 s + lag",
        max_error, rms_error, output_error, interpolation);
    EXPECT_LT(max_error, max_limit[order]);
    EXPECT_LT(rms_error, rms_limit[order]);
    EXPECT_LT(output_error, output_limit[order]);
  }
}

// The smoothed deadzone (CE-5) against the exact one (CS-3) on a sweep of commands: the
// error is largest at the corners v = ±w, ε/2 − ε²/(8w), falls as ε²/(4 |v ∓ w|) away from
// them, and is zero at v = 0; with w = 0 the effect is the identity to round-off.
TEST(ControlEffectsModel, SmoothedDeadzoneIsWithinItsStatedErrorOfTheExactOne) {
  const ModelDefinition def = ShortPeriod();
  ControlEffect deadzone = Effect(Kind::kDeadzone, "de");
  const double eps = 1e-3, w = 0.01;
  deadzone.smoothing = eps;
  const ControlEffectsModel model(def.model, {deadzone});
  Eigen::VectorXd theta(6);
  theta << def.parameters.values(), w;
  const Eigen::Vector2d x = Eigen::Vector2d::Zero();
  auto surface = [&](double v, double width) {
    theta[5] = width;
    return model.Surfaces(x, Eigen::VectorXd::Constant(1, v), theta)[0];
  };
  double largest = 0.0;
  for (int i = -400; i <= 400; ++i) {
    const double v = 1e-4 * i;
    const double exact = std::abs(v) <= w ? 0.0 : v - w * (v > 0 ? 1.0 : -1.0);
    const double error = std::abs(surface(v, w) - exact);
    largest = std::max(largest, error);
    const double distance = std::abs(std::abs(v) - w);
    if (distance > 5.0 * eps) {
      EXPECT_LT(error, 1.01 * eps * eps / (4.0 * distance)) << v;
    }
    EXPECT_NEAR(surface(v, 0.0), v, 1e-17 + 4e-16 * std::abs(v));
  }
  const double corner = 0.5 * eps - eps * eps / (8.0 * w);  // to O(ε⁴/w³)
  EXPECT_NEAR(largest, corner, 1e-3 * eps);
  EXPECT_NEAR(surface(w, w), corner, 1e-3 * eps);
  EXPECT_EQ(surface(0.0, w), 0.0);
}

// The smoothed rate limit (CE-6, δ = 0.1) against ControlChannel's lag with a hard rate
// limit (T = 0.05 s, R = 0.2 rad/s) on the multisine, whose peak rate is 0.33 rad/s: 1.2 %
// of the amplitude at most, 0.4 % RMS, where the lag alone is 4.9 % RMS off.
TEST(ControlEffectsModel, SmoothedRateLimitFollowsTheHardOne) {
  const ModelDefinition def = ShortPeriod();
  const auto model = std::make_shared<ControlEffectsModel>(
      def.model, std::vector<ControlEffect>{RateLimit("de", 0.1)});
  const Eigen::VectorXd pilot = Multisine();
  ControlChannelOptions channel;
  channel.actuator_time_constant_s = 0.05;
  channel.rate_limit = 0.2;
  const Eigen::VectorXd hard = ApplyControlChannel(
      channel, Eigen::VectorXd::LinSpaced(kSamples, 0.0, kDt * (kSamples - 1)), pilot);
  Eigen::VectorXd theta(7);
  theta << def.parameters.values(), 0.05, 0.2;
  Segment segment = MakeSegmentOn(pilot, model->num_states());
  Eigen::MatrixXd states;
  Simulate(*model, theta, segment, &states);
  const Eigen::VectorXd smooth = states.row(2).transpose();
  const double amplitude = pilot.cwiseAbs().maxCoeff();
  const double max_error = (smooth - hard).cwiseAbs().maxCoeff() / amplitude;
  const double rms_error = std::sqrt((smooth - hard).squaredNorm() / kSamples) / amplitude;
  // Without the limit the lag alone is this far from the hard-limited surface.
  ControlChannelOptions unlimited = channel;
  unlimited.rate_limit = std::numeric_limits<double>::infinity();
  const Eigen::VectorXd lag = ApplyControlChannel(
      unlimited, Eigen::VectorXd::LinSpaced(kSamples, 0.0, kDt * (kSamples - 1)), pilot);
  const double lag_rms = std::sqrt((lag - hard).squaredNorm() / kSamples) / amplitude;
  std::printf(
      "smoothed rate limit: max error %.3g, RMS %.3g of the amplitude (lag alone: RMS %.3g)\n",
      max_error, rms_error, lag_rms);
  EXPECT_LT(max_error, 0.015);
  EXPECT_LT(rms_error, 0.005);
  EXPECT_GT(lag_rms, 0.04);  // the limit is engaged
}

// The output-error gradient with every effect's parameters free (a chain of shaping,
// deadzone, a second-order Padé delay and a rate-limited lag, and the base derivatives)
// against central differences of the cost: the sensitivities through the integrator are
// those of the simulation as run.
TEST(ControlEffectsModel, OutputErrorGradientMatchesTheCostsDifferences) {
  const ModelDefinition def = ShortPeriod();
  ControlEffect shaping = Effect(Kind::kShaping, "de"), deadzone = Effect(Kind::kDeadzone, "de");
  shaping.reference = 0.04;
  deadzone.smoothing = 1e-3;
  const auto model = std::make_shared<ControlEffectsModel>(
      def.model, std::vector<ControlEffect>{shaping, deadzone, Effect(Kind::kTimeDelay, "de"),
                                            RateLimit("de", 0.1)});
  Eigen::VectorXd truth(model->num_parameters());
  truth << def.parameters.values(), 0.9, 1.3, 0.004, 0.08, 0.05, 0.3;
  Segment segment = MakeSegmentOn(Multisine(), model->num_states());
  segment.measurements = Simulate(*model, truth, segment);
  std::mt19937_64 rng(5);
  std::normal_distribution<double> noise(0.0, 1.0);
  for (int k = 0; k < segment.num_samples(); ++k) {
    for (int i = 0; i < 3; ++i) segment.measurements(i, k) += kNoise[i] * noise(rng);
  }
  ParameterSet parameters = Parameters(def, *model, {1.0, 1.2, 0.002, 0.06, 0.07, 0.5});
  OutputErrorProblem problem(*model, parameters, {segment}, OutputErrorOptions());
  const Eigen::VectorXd p = problem.start();
  LikelihoodPoint at;
  std::string message;
  ASSERT_TRUE(problem.likelihood().Evaluate(p, true, &at, &message)) << message;
  for (int j = 0; j < p.size(); ++j) {
    const double h = 1e-6 * std::max(1.0, std::abs(p[j]));
    Eigen::VectorXd plus = p, minus = p;
    plus[j] += h;
    minus[j] -= h;
    LikelihoodPoint a, b;
    ASSERT_TRUE(problem.likelihood().Evaluate(plus, false, &a, &message));
    ASSERT_TRUE(problem.likelihood().Evaluate(minus, false, &b, &message));
    const double fd = (a.cost - b.cost) / (2.0 * h);
    EXPECT_NEAR(at.gradient[j], fd, 1e-5 * std::max(1.0, std::abs(fd))) << problem.labels()[j];
  }
}

// One Monte Carlo of 50 seeds: records `clean` plus noise, the estimate from `start`, and
// the consistency of every free parameter with its Cramér-Rao σ (|bias| ≤ 3 s/√N, s/σ in
// [0.7, 1.4]); prints the table.
void MonteCarlo(const char* title, const Model& model, const ParameterSet& start,
                const Segment& clean, const Eigen::VectorXd& truth, std::uint64_t first_seed,
                int seeds = 50) {
  std::vector<int> free;
  std::vector<std::string> names;
  for (int j = 0; j < start.size(); ++j) {
    if (!start[j].free) continue;
    free.push_back(j);
    names.push_back(start[j].name);
  }
  const int nf = static_cast<int>(free.size());
  Eigen::VectorXd free_truth(nf);
  for (int f = 0; f < nf; ++f) free_truth[f] = truth[free[f]];
  std::vector<Eigen::VectorXd> values, sigmas;
  for (int seed = 0; seed < seeds; ++seed) {
    Segment segment = clean;
    std::mt19937_64 rng(first_seed + seed);
    std::normal_distribution<double> noise(0.0, 1.0);
    for (int k = 0; k < segment.num_samples(); ++k) {
      for (int i = 0; i < 3; ++i) segment.measurements(i, k) += kNoise[i] * noise(rng);
    }
    const EstimationSummary s = EstimateOutputError(model, start, {segment});
    ASSERT_TRUE(s.converged()) << title << ", seed " << seed << ": " << s.message;
    Eigen::VectorXd v(nf), sigma(nf);
    for (int f = 0; f < nf; ++f) {
      v[f] = s.parameters[free[f]].value;
      sigma[f] = s.parameters[free[f]].cramer_rao_sigma;
    }
    values.push_back(v);
    sigmas.push_back(sigma);
  }
  const mlid::testing::Statistics stats = mlid::testing::Summarise(values, sigmas, free_truth);
  mlid::testing::PrintTable(title, stats, free_truth, names);
  mlid::testing::ExpectConsistent(stats, free_truth, names, seeds);
}

// Records made by flying the pilot command through ControlChannel (a pure delay of 0.1 s,
// five samples) into the short-period model; estimated with the second-order Padé delay
// inside the model from τ = 0.03 s and the derivatives 20 % off.
TEST(ControlEffectsEstimation, RecoversAPureDelayWithThePadeApproximant) {
  const ModelDefinition def = ShortPeriod();
  const auto model = std::make_shared<ControlEffectsModel>(
      def.model, std::vector<ControlEffect>{Effect(Kind::kTimeDelay, "de", "elevator")});
  const Eigen::VectorXd pilot = Multisine();
  ControlChannelOptions channel;
  channel.time_delay_s = 0.1;
  const Eigen::VectorXd surface = ApplyControlChannel(
      channel, Eigen::VectorXd::LinSpaced(kSamples, 0.0, kDt * (kSamples - 1)), pilot);
  Segment segment = MakeSegmentOn(pilot, model->num_states());
  segment.measurements = Simulate(*def.model, def.parameters.values(), MakeSegmentOn(surface, 2));
  Eigen::VectorXd truth(6);
  truth << def.parameters.values(), 0.1;
  ParameterSet start = Parameters(def, *model, {0.03});
  for (int j = 0; j < 5; ++j) start[j].value *= 1.2;
  MonteCarlo("pure delay 0.1 s, estimated with Pade-2", *model, start, segment, truth, 1000);
}

// Records through ControlChannel's exact first-order actuator (T = 0.08 s); the lag inside
// the model estimated from T = 0.2 s.
TEST(ControlEffectsEstimation, RecoversAnActuatorLag) {
  const ModelDefinition def = ShortPeriod();
  const auto model = std::make_shared<ControlEffectsModel>(
      def.model, std::vector<ControlEffect>{Effect(Kind::kActuatorLag, "de", "elevator")});
  const Eigen::VectorXd pilot = Multisine();
  ControlChannelOptions channel;
  channel.actuator_time_constant_s = 0.08;
  const Eigen::VectorXd surface = ApplyControlChannel(
      channel, Eigen::VectorXd::LinSpaced(kSamples, 0.0, kDt * (kSamples - 1)), pilot);
  Segment segment = MakeSegmentOn(pilot, model->num_states());
  segment.measurements = Simulate(*def.model, def.parameters.values(), MakeSegmentOn(surface, 2));
  Eigen::VectorXd truth(6);
  truth << def.parameters.values(), 0.08;
  ParameterSet start = Parameters(def, *model, {0.2});
  for (int j = 0; j < 5; ++j) start[j].value *= 0.85;
  MonteCarlo("actuator lag 0.08 s", *model, start, segment, truth, 2000);
}

// Records through ControlChannel's exact deadzone (w = 0.008 rad on a command of ±0.065
// rad); the smoothed deadzone (ε = 2e-4 rad) estimated from w = 0 with the derivatives 15 %
// off. Away from the corners the surface is c − w sign c: w is told from the gains by the
// sign term.
TEST(ControlEffectsEstimation, RecoversADeadzoneThroughItsSmoothedCorners) {
  const ModelDefinition def = ShortPeriod();
  ControlEffect deadzone = Effect(Kind::kDeadzone, "de", "elevator");
  deadzone.smoothing = 2e-4;
  const auto model =
      std::make_shared<ControlEffectsModel>(def.model, std::vector<ControlEffect>{deadzone});
  const Eigen::VectorXd pilot = Multisine();
  ControlChannelOptions channel;
  channel.deadzone = 0.008;
  const Eigen::VectorXd surface = ApplyControlChannel(
      channel, Eigen::VectorXd::LinSpaced(kSamples, 0.0, kDt * (kSamples - 1)), pilot);
  Segment segment = MakeSegmentOn(pilot, model->num_states());
  segment.measurements = Simulate(*def.model, def.parameters.values(), MakeSegmentOn(surface, 2));
  Eigen::VectorXd truth(6);
  truth << def.parameters.values(), 0.008;
  ParameterSet start = Parameters(def, *model, {0.0});
  for (int j = 0; j < 5; ++j) start[j].value *= 1.15;
  MonteCarlo("deadzone 0.008 rad (smoothing 2e-4 rad)", *model, start, segment, truth, 3000);
}

// Power-law shaping δ = k c_r sign(c) |c/c_r|ⁿ with c_r = 0.04 rad, k = 0.8, n = 1.6 (the
// memo's square law δ_af = δ_a²/40 is n = 2, k = 1 at c_r = 40°), records flown through the
// wrapper itself; estimated from k = 1, n = 1 with Mde held (k scales Mde and Zde alike).
TEST(ControlEffectsEstimation, RecoversControlShaping) {
  const ModelDefinition def = ShortPeriod();
  ControlEffect shaping = Effect(Kind::kShaping, "de", "elevator");
  shaping.reference = 0.04;
  const auto model =
      std::make_shared<ControlEffectsModel>(def.model, std::vector<ControlEffect>{shaping});
  Eigen::VectorXd truth(7);
  truth << def.parameters.values(), 0.8, 1.6;
  Segment segment = MakeSegmentOn(Multisine(), model->num_states());
  segment.measurements = Simulate(*model, truth, segment);
  ParameterSet start = Parameters(def, *model, {1.0, 1.0});
  start[4].free = false;  // Mde
  for (int j = 0; j < 4; ++j) start[j].value *= 1.15;
  MonteCarlo("shaping k = 0.8, n = 1.6 at c_r = 0.04 rad", *model, start, segment, truth, 4000);
}

// A rate-limited actuator (T = 0.05 s, R = 0.2 rad/s against the command's peak rate of
// 0.33 rad/s) with the saturation smoothed over δ = 0.01, estimated from T = 0.08 s,
// R = 0.25 rad/s: from records flown through the wrapper itself (CE-6), and from records
// flown through ControlChannel's hard rate limit (CS-6), where the smoothing's bias stays
// within the Monte Carlo's resolution.
TEST(ControlEffectsEstimation, RecoversARateLimit) {
  const ModelDefinition def = ShortPeriod();
  const auto model = std::make_shared<ControlEffectsModel>(
      def.model, std::vector<ControlEffect>{RateLimit("elevator", 0.01)});
  Eigen::VectorXd truth(7);
  truth << def.parameters.values(), 0.05, 0.2;
  Segment segment = MakeSegmentOn(Multisine(), model->num_states());
  segment.measurements = Simulate(*model, truth, segment);
  ParameterSet start = Parameters(def, *model, {0.08, 0.25});
  for (int j = 0; j < 5; ++j) start[j].value *= 1.1;
  MonteCarlo("rate-limited lag T = 0.05 s, R = 0.2 rad/s", *model, start, segment, truth, 5000);
  // The same from records flown through ControlChannel's hard rate limit.
  ControlChannelOptions channel;
  channel.actuator_time_constant_s = 0.05;
  channel.rate_limit = 0.2;
  const Eigen::VectorXd surface = ApplyControlChannel(
      channel, Eigen::VectorXd::LinSpaced(kSamples, 0.0, kDt * (kSamples - 1)), Multisine());
  segment.measurements = Simulate(*def.model, def.parameters.values(), MakeSegmentOn(surface, 2));
  MonteCarlo("hard rate limit, estimated smoothed", *model, start, segment, truth, 6000);
}

// The AircraftModel (Navion, longitudinal reduction; 12 s at 50 Hz) flown with a 3-2-1-1
// elevator command through ControlChannel's pure delay of 0.08 s and exact lag of 0.06 s; estimated
// with both effects inside the model (Padé 2, then the lag) from τ = 0.02 s, T = 0.15 s and four
// derivatives 15 % off, one seeded record: every free parameter within 3 σ of its truth.
TEST(ControlEffectsEstimation, RecoversDelayAndLagOnTheAircraftModel) {
  using F = testing::NavionFacts;
  constexpr double kMaxThrust = 3000.0;
  AircraftModelOptions options;
  options.engine.max_thrust_n = kMaxThrust;
  options.engine.time_constant_s = 1.5;
  options.reduction = AircraftReduction::kLongitudinal;
  Eigen::VectorXd trim = Eigen::VectorXd::Zero(13);
  trim[AircraftModel::kU] = F::kSpeedMps;
  const double drag = F::Qbar() * F::kAreaM2 * 0.05;
  trim[AircraftModel::kThrust] = drag;
  options.reference_state = trim;
  const auto aircraft = std::make_shared<AircraftModel>(
      std::make_shared<DerivativeSetModel>(testing::NavionSet()), options);
  const auto model = std::make_shared<ControlEffectsModel>(
      aircraft, std::vector<ControlEffect>{Effect(Kind::kTimeDelay, "de", "elevator"),
                                           Effect(Kind::kActuatorLag, "de", "elevator")});
  const int n = 601;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, kDt * (n - 1));
  InputSignal signal;
  signal.shape = InputSignal::Shape::k3211;
  signal.amplitude = 0.02;
  signal.start_s = 1.0;
  signal.pulse_s = 0.4;
  const Eigen::VectorXd pilot = GenerateSignal(signal, time);
  ControlChannelOptions channel;
  channel.time_delay_s = 0.08;
  channel.actuator_time_constant_s = 0.06;
  const Eigen::VectorXd surface = ApplyControlChannel(channel, time, pilot);
  Segment segment;
  segment.name = "navion-3211";
  segment.sample_time_s = kDt;
  segment.time_s = time;
  segment.inputs = Eigen::MatrixXd::Zero(4, n);
  segment.inputs.row(3).setConstant(drag / kMaxThrust);
  segment.inputs.row(0) = surface.transpose();
  const Eigen::VectorXd x0 = aircraft->ReduceState(trim);
  segment.initial_state = x0;
  Simulator simulator(*aircraft, IntegratorOptions());
  Eigen::MatrixXd y;
  const SimulationStatus status =
      simulator.Simulate(segment, aircraft->nominal_parameters(), x0, &y);
  ASSERT_TRUE(status.ok) << status.message;
  Eigen::VectorXd noise_std(7);
  noise_std << 0.1, 0.002, 0.002, 0.002, 0.05, 0.1, 0.01;
  std::mt19937_64 rng(77);
  std::normal_distribution<double> noise(0.0, 1.0);
  for (int k = 0; k < n; ++k) {
    for (int i = 0; i < 7; ++i) y(i, k) += noise_std[i] * noise(rng);
  }
  segment.measurements = y;
  segment.inputs.row(0) = pilot.transpose();  // the wrapper reads the pilot's command
  Eigen::VectorXd truth(model->num_parameters());
  truth << aircraft->nominal_parameters(), 0.08, 0.06;
  segment.initial_state =
      model->InitialState(x0, segment.inputs.col(0), truth);  // at rest: the command is 0
  segment.initial_state_free.assign(model->num_states(), false);
  const std::vector<std::string> free = {"CLalpha", "Cmalpha", "Cmq", "Cmde"};
  ParameterSet start;
  for (int j = 0; j < aircraft->num_parameters(); ++j) {
    Parameter p;
    p.name = aircraft->signature().parameters[j];
    p.value = truth[j];
    p.free = std::find(free.begin(), free.end(), p.name) != free.end();
    if (p.free) p.value *= 1.15;
    start.Add(p);
  }
  std::vector<Parameter> effects = model->EffectParameters();
  effects[0].value = 0.02;
  effects[1].value = 0.15;
  for (const Parameter& p : effects) start.Add(p);
  const EstimationSummary s = EstimateOutputError(*model, start, {segment});
  ASSERT_TRUE(s.converged()) << s.BriefReport();
  for (const ParameterEstimate& e : s.parameters) {
    if (!e.free) continue;
    const int j = IndexOf(model->signature().parameters, e.name);
    const double z = (e.value - truth[j]) / e.cramer_rao_sigma;
    std::printf("%-20s %12.6g +- %10.4g (true %10.6g, %+.2f sigma)\n", e.name.c_str(), e.value,
                e.cramer_rao_sigma, truth[j], z);
    EXPECT_LT(std::abs(z), 3.0) << e.name;
  }
}

}  // namespace
}  // namespace mlid::aircraft
