// SPDX-License-Identifier: Apache-2.0
// Simulated records with process noise: the continuous-time simulation against the
// stationary statistics of an Ornstein-Uhlenbeck process, the innovations form against
// the filter-error predictor (which must recover the drawn innovations exactly), and
// bad input.
#include "mlid/process_noise_shaping.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "mlid/autodiff_model.h"
#include "mlid/error.h"
#include "mlid/filter_error.h"
#include "mlid/simulation.h"
#include "reference_models.h"

namespace mlid {
namespace {

// ẋ = a x, y = x.
struct FirstOrder {
  static constexpr int kNumStates = 1, kNumInputs = 1, kNumOutputs = 1, kNumParameters = 1;
  template <typename T>
  bool Dynamics(double, const T* x, const T*, const T* p, const double*, T* xdot) const {
    xdot[0] = p[0] * x[0];
    return true;
  }
  template <typename T>
  bool Outputs(double, const T* x, const T*, const T*, const double*, T* y) const {
    y[0] = x[0];
    return true;
  }
};

ModelSignature FirstOrderSignature() {
  ModelSignature s;
  s.states = {"x"};
  s.inputs = {"u"};
  s.outputs = {"x"};
  s.parameters = {"a"};
  return s;
}

Segment Quiet(int n, double dt, int nu, int ny, const Eigen::VectorXd& x0) {
  Segment s;
  s.name = "quiet";
  s.sample_time_s = dt;
  s.time_s = Eigen::VectorXd::LinSpaced(n, 0.0, dt * (n - 1));
  s.inputs = Eigen::MatrixXd::Zero(nu, n);
  s.measurements = Eigen::MatrixXd::Zero(ny, n);
  s.initial_state = x0;
  return s;
}

// dx = a x dt + f dW is an Ornstein-Uhlenbeck process: stationary variance f²/(2|a|),
// lag-one autocorrelation e^{aΔt}.
TEST(ProcessNoise, OrnsteinUhlenbeckStatistics) {
  const AutoDiffModel<FirstOrder> model(FirstOrderSignature());
  const double a = -2.0, f = 0.5, dt = 0.05;
  const Segment s = Quiet(40000, dt, 1, 1, Eigen::VectorXd::Zero(1));
  ProcessNoise process;
  process.spectral_density_sqrt = Eigen::VectorXd::Constant(1, f);
  process.seed = 17;
  Eigen::MatrixXd z, x;
  std::string message;
  ASSERT_TRUE(SimulateWithProcessNoise(model, Eigen::VectorXd::Constant(1, a), s, process,
                                       MeasurementNoise(), &z, &x, &message))
      << message;
  EXPECT_EQ((z - x).cwiseAbs().maxCoeff(), 0.0);  // no measurement noise: y = x
  const int skip = 200;                           // 10 s, twenty time constants, to forget x0 = 0
  const Eigen::VectorXd v = x.row(0).tail(x.cols() - skip).transpose();
  const double mean = v.mean();
  const Eigen::ArrayXd c = v.array() - mean;
  const double variance = c.square().mean();
  const double lag1 = (c.head(c.size() - 1) * c.tail(c.size() - 1)).mean() / variance;
  const double expected = f * f / (2.0 * std::abs(a));
  // 1990 s of a process with correlation time 0.5 s: the variance is known to about
  // 2.2 % (one standard error), the autocorrelation to about 0.5 %.
  EXPECT_NEAR(variance / expected, 1.0, 0.08)
      << "variance " << variance << ", expected " << expected;
  EXPECT_NEAR(lag1, std::exp(a * dt), 0.01);
  EXPECT_NEAR(mean, 0.0, 4.0 * std::sqrt(expected * 0.5 / 1990.0));

  // Measurement noise rides on top with its own seed and leaves the states alone.
  MeasurementNoise measurement;
  measurement.std_dev = Eigen::VectorXd::Constant(1, 0.1);
  Eigen::MatrixXd z2, x2;
  ASSERT_TRUE(SimulateWithProcessNoise(model, Eigen::VectorXd::Constant(1, a), s, process,
                                       measurement, &z2, &x2, &message));
  EXPECT_EQ((x2 - x).cwiseAbs().maxCoeff(), 0.0);
  EXPECT_NEAR(std::sqrt((z2 - x2).array().square().mean()), 0.1, 0.003);
}

// Without process noise the simulation is the deterministic one of simulation.h with
// the same number of RK4 substeps.
TEST(ProcessNoise, ZeroNoiseIsTheDeterministicSimulation) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = Quiet(200, 0.04, 1, 2, Eigen::Vector2d(0.06, 0.0));
  for (int k = 0; k < 200; ++k) s.inputs(0, k) = -0.06 + 0.02 * std::sin(0.1 * k);
  Eigen::VectorXd theta(8);
  theta << -8.98779e-3, -0.483362, 0.104198, 0.676322, 0.475234, -4.92651, -2.00573, -7.20806;
  ProcessNoise process;
  process.substeps = 4;
  Eigen::MatrixXd z;
  std::string message;
  ASSERT_TRUE(SimulateWithProcessNoise(model, theta, s, process, MeasurementNoise(), &z, nullptr,
                                       &message));
  IntegratorOptions integrator;
  integrator.substeps = 4;
  Simulator sim(model, integrator);
  Eigen::MatrixXd y;
  ASSERT_TRUE(sim.Simulate(s, theta, s.initial_state, &y).ok);
  EXPECT_LT((z - y).cwiseAbs().maxCoeff(), 1e-14);
}

// The innovations form is the filter-error model exactly: the steady-state filter run
// with the same K on the simulated record returns the drawn innovations to round-off.
TEST(ProcessNoise, InnovationsFormIsWhatTheFilterPredicts) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = Quiet(300, 0.04, 1, 2, Eigen::Vector2d(0.06, 0.0));
  for (int k = 0; k < 300; ++k) s.inputs(0, k) = -0.06 + (k / 25 % 2 ? 0.02 : -0.02);
  Eigen::VectorXd theta(8);
  theta << -8.98779e-3, -0.483362, 0.104198, 0.676322, 0.475234, -4.92651, -2.00573, -7.20806;
  ParameterSet p, f;
  for (int j = 0; j < 8; ++j) p.Add({model.signature().parameters[j], theta[j]});
  f.Add({"f11", 0.004});
  f.Add({"f22", 0.015});
  const Eigen::Vector2d sigma(2e-3, 4e-3);
  FilterErrorProblem problem(model, p, f, {s}, FilterErrorOptions());
  problem.set_innovation_covariance(sigma.cwiseAbs2().asDiagonal());
  FilterErrorEvaluation at_zero;
  std::string message;
  ASSERT_TRUE(problem.Evaluate(problem.start(), false, &at_zero, &message)) << message;
  const Eigen::MatrixXd gain = at_zero.gains.front();
  ASSERT_GT(gain.norm(), 0.0);

  Eigen::MatrixXd z;
  ASSERT_TRUE(
      SimulateInnovationsForm(model, theta, s, gain, sigma, IntegratorOptions(), 99, &z, &message))
      << message;
  s.measurements = z;
  FilterErrorProblem on_record(model, p, f, {s}, FilterErrorOptions());
  on_record.set_innovation_covariance(sigma.cwiseAbs2().asDiagonal());
  FilterErrorEvaluation e;
  ASSERT_TRUE(on_record.Evaluate(on_record.start(), false, &e, &message)) << message;
  // The filter's innovations are the drawn ones: white, with covariance diag(σ²).
  const Eigen::MatrixXd& nu = e.innovations.front();
  for (int i = 0; i < 2; ++i) {
    const double rms = std::sqrt(nu.row(i).array().square().mean());
    EXPECT_NEAR(rms / sigma[i], 1.0, 0.15) << "output " << i;
  }
  // And exactly: with the same seed, ν_k are the simulator's draws.
  Eigen::MatrixXd z0;
  ASSERT_TRUE(SimulateInnovationsForm(model, theta, s, Eigen::MatrixXd::Zero(2, 2), sigma,
                                      IntegratorOptions(), 99, &z0, &message));
  Simulator sim(model, IntegratorOptions());
  Eigen::MatrixXd y;
  ASSERT_TRUE(sim.Simulate(s, theta, s.initial_state, &y).ok);
  const Eigen::MatrixXd drawn = z0 - y;  // K = 0: the innovations ride on the simulation
  EXPECT_LT((nu - drawn).cwiseAbs().maxCoeff(), 1e-12 + 1e-9 * drawn.cwiseAbs().maxCoeff());
}

TEST(ProcessNoise, BadInputIsNamed) {
  const AutoDiffModel<FirstOrder> model(FirstOrderSignature());
  const Segment s = Quiet(50, 0.1, 1, 1, Eigen::VectorXd::Zero(1));
  Eigen::MatrixXd z;
  std::string message, error;
  ProcessNoise process;
  process.spectral_density_sqrt = Eigen::Vector2d(0.1, 0.1);
  EXPECT_FALSE(process.IsValid(1, &error));
  EXPECT_NE(error.find("spectral_density_sqrt"), std::string::npos) << error;
  EXPECT_THROW(SimulateWithProcessNoise(model, Eigen::VectorXd::Constant(1, -1.0), s, process,
                                        MeasurementNoise(), &z, nullptr, &message),
               InputError);
  process.spectral_density_sqrt = Eigen::VectorXd::Constant(1, std::nan(""));
  EXPECT_FALSE(process.IsValid(1, &error));
  process.spectral_density_sqrt = Eigen::VectorXd::Constant(1, 0.1);
  process.substeps = 0;
  EXPECT_FALSE(process.IsValid(1, &error));
  EXPECT_NE(error.find("substeps"), std::string::npos) << error;
  process.substeps = 10;
  // A diverging model is reported with segment and time, not thrown.
  EXPECT_FALSE(SimulateWithProcessNoise(model, Eigen::VectorXd::Constant(1, 2000.0), s, process,
                                        MeasurementNoise(), &z, nullptr, &message));
  EXPECT_NE(message.find("segment 'quiet'"), std::string::npos) << message;
  EXPECT_THROW(SimulateInnovationsForm(model, Eigen::VectorXd::Constant(1, -1.0), s,
                                       Eigen::MatrixXd::Zero(2, 1), Eigen::VectorXd::Ones(1),
                                       IntegratorOptions(), 1, &z, &message),
               InputError);
}

// Closed loop: the recorded inputs are the commands plus G (z_{k−1} − z_ref), and the
// filter run on the recorded inputs returns the drawn innovations (the loop's delay keeps
// the predictor exact). With G = 0 the record is the open-loop one.
TEST(ProcessNoise, ClosedLoopInnovationsForm) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = Quiet(300, 0.04, 1, 2, Eigen::Vector2d(0.06, 0.0));
  for (int k = 0; k < 300; ++k) s.inputs(0, k) = -0.06 + (k / 25 % 2 ? 0.02 : -0.02);
  Eigen::VectorXd theta(8);
  theta << -8.98779e-3, -0.483362, 0.104198, 0.676322, 0.475234, -4.92651, -2.00573, -7.20806;
  ParameterSet p, f;
  for (int j = 0; j < 8; ++j) p.Add({model.signature().parameters[j], theta[j]});
  f.Add({"f11", 0.004});
  f.Add({"f22", 0.015});
  const Eigen::Vector2d sigma(2e-3, 4e-3);
  FilterErrorProblem problem(model, p, f, {s}, FilterErrorOptions());
  problem.set_innovation_covariance(sigma.cwiseAbs2().asDiagonal());
  FilterErrorEvaluation at_truth;
  std::string message;
  ASSERT_TRUE(problem.Evaluate(problem.start(), false, &at_truth, &message)) << message;
  const Eigen::MatrixXd gain = at_truth.gains.front();

  OutputFeedback feedback;  // a pitch damper on α and q (δe positive trailing edge down)
  feedback.gain = Eigen::RowVector2d(-0.3, -0.5);
  feedback.reference = Eigen::Vector2d(0.06, 0.0);
  Eigen::MatrixXd z, u;
  ASSERT_TRUE(SimulateInnovationsForm(model, theta, s, gain, sigma, feedback, IntegratorOptions(),
                                      7, &z, &u, &message))
      << message;
  ASSERT_EQ(u.cols(), 300);
  EXPECT_EQ(u(0, 0), s.inputs(0, 0));
  double max_feedback = 0.0;
  for (int k = 1; k < 300; ++k) {
    const double expected =
        s.inputs(0, k) + (feedback.gain * (z.col(k - 1) - feedback.reference)).value();
    EXPECT_NEAR(u(0, k), expected, 1e-15) << "sample " << k;
    max_feedback = std::max(max_feedback, std::abs(u(0, k) - s.inputs(0, k)));
  }
  EXPECT_GT(max_feedback, 1e-3);  // the loop is closed: the surface moves by milliradians

  Segment record = s;
  record.inputs = u;
  record.measurements = z;
  FilterErrorProblem on_record(model, p, f, {record}, FilterErrorOptions());
  on_record.set_innovation_covariance(sigma.cwiseAbs2().asDiagonal());
  FilterErrorEvaluation e;
  ASSERT_TRUE(on_record.Evaluate(on_record.start(), false, &e, &message)) << message;
  // The same seed draws the same innovations in open loop; the filter recovers them.
  Eigen::MatrixXd z_open, u_open;
  ASSERT_TRUE(SimulateInnovationsForm(model, theta, s, gain, sigma, OutputFeedback(),
                                      IntegratorOptions(), 7, &z_open, &u_open, &message));
  EXPECT_EQ((u_open - s.inputs).cwiseAbs().maxCoeff(), 0.0);
  Eigen::MatrixXd z_old;
  ASSERT_TRUE(SimulateInnovationsForm(model, theta, s, gain, sigma, IntegratorOptions(), 7, &z_old,
                                      &message));
  EXPECT_EQ((z_open - z_old).cwiseAbs().maxCoeff(), 0.0);
  s.measurements = z_open;
  FilterErrorProblem open(model, p, f, {s}, FilterErrorOptions());
  open.set_innovation_covariance(sigma.cwiseAbs2().asDiagonal());
  FilterErrorEvaluation e_open;
  ASSERT_TRUE(open.Evaluate(open.start(), false, &e_open, &message)) << message;
  const Eigen::MatrixXd& nu = e.innovations.front();
  const Eigen::MatrixXd& nu_open = e_open.innovations.front();
  EXPECT_LT((nu - nu_open).cwiseAbs().maxCoeff(), 1e-12 + 1e-9 * nu_open.cwiseAbs().maxCoeff());

  // Bad feedback is refused with the field named.
  OutputFeedback bad;
  bad.gain = Eigen::MatrixXd::Zero(2, 2);
  try {
    SimulateInnovationsForm(model, theta, s, gain, sigma, bad, IntegratorOptions(), 7, &z, &u,
                            &message);
    ADD_FAILURE() << "a 2 x 2 gain for one input was accepted";
  } catch (const InputError& error) {
    EXPECT_NE(std::string(error.what()).find("OutputFeedback.gain"), std::string::npos)
        << error.what();
  }
  bad.gain = Eigen::RowVector2d(std::nan(""), 0.0);
  EXPECT_THROW(SimulateInnovationsForm(model, theta, s, gain, sigma, bad, IntegratorOptions(), 7,
                                       &z, &u, &message),
               InputError);
  bad.gain = Eigen::RowVector2d(0.1, 0.0);
  bad.reference = Eigen::Vector3d::Zero();
  EXPECT_THROW(SimulateInnovationsForm(model, theta, s, gain, sigma, bad, IntegratorOptions(), 7,
                                       &z, &u, &message),
               InputError);
}

// ---------------------------------------------------------------------------------------
// The shaping-filter adapter.

std::shared_ptr<const Model> ShortPeriodBase() {
  return std::make_shared<AutoDiffModel<testing::AttasShortPeriod>>(
      testing::AttasShortPeriod::Signature());
}

Eigen::VectorXd AttasTruth() {
  Eigen::VectorXd theta(8);
  theta << -8.98779e-3, -0.483362, 0.104198, 0.676322, 0.475234, -4.92651, -2.00573, -7.20806;
  return theta;
}

TEST(ShapedProcessNoise, SignatureAndBadInput) {
  const ShapedProcessNoiseModel m(ShortPeriodBase(),
                                  {{"alpha_gust", "alpha", true}, {"de_gust", "de", false}});
  const ModelSignature& s = m.signature();
  EXPECT_EQ(s.states, (std::vector<std::string>{"alpha", "q", "alpha_gust", "de_gust"}));
  EXPECT_EQ(s.parameters.back(), "omega_de_gust");
  EXPECT_EQ(s.num_parameters(), 10);
  EXPECT_EQ(s.outputs, testing::AttasShortPeriod::Signature().outputs);
  try {
    ShapedProcessNoiseModel bad(ShortPeriodBase(), {{"g", "beta", true}});
    FAIL() << "an unknown target must be refused";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("'beta'"), std::string::npos) << e.what();
  }
  EXPECT_THROW(ShapedProcessNoiseModel(ShortPeriodBase(), {{"g", "q", true}, {"g", "alpha", true}}),
               InputError);
  EXPECT_THROW(ShapedProcessNoiseModel(ShortPeriodBase(), {{"q", "alpha", true}}), InputError);
}

// The adapter's Jacobians (built from the base model's exact ones) against central
// differences of its own values, for a gust on a state that enters the outputs and a
// gust on an input that does not.
TEST(ShapedProcessNoise, JacobiansMatchCentralDifferences) {
  const ShapedProcessNoiseModel m(ShortPeriodBase(),
                                  {{"alpha_gust", "alpha", true}, {"de_gust", "de", false}});
  auto e = m.NewEvaluator();
  const int nx = 4, nu = 1, ny = 2, np = 10;
  Eigen::VectorXd x(nx), u(nu), p(np);
  x << 0.07, -0.02, 0.004, -0.003;
  u << -0.05;
  p << AttasTruth(), 1.7, 0.8;
  auto eval = [&](bool dynamics, const Eigen::VectorXd& xv, const Eigen::VectorXd& uv,
                  const Eigen::VectorXd& pv) {
    ModelPoint pt;
    pt.state = xv.data();
    pt.input = uv.data();
    pt.parameters = pv.data();
    Eigen::VectorXd out(dynamics ? nx : ny);
    EXPECT_TRUE(dynamics ? e->Dynamics(pt, out.data(), {}) : e->Outputs(pt, out.data(), {}));
    return out;
  };
  for (bool dynamics : {true, false}) {
    const int rows = dynamics ? nx : ny;
    Eigen::MatrixXd jx(rows, nx), ju(rows, nu), jp(rows, np);
    ModelPoint pt;
    pt.state = x.data();
    pt.input = u.data();
    pt.parameters = p.data();
    Eigen::VectorXd value(rows);
    const ModelJacobians jac{jx.data(), ju.data(), jp.data()};
    ASSERT_TRUE(dynamics ? e->Dynamics(pt, value.data(), jac) : e->Outputs(pt, value.data(), jac));
    const double h = 1e-6;
    for (int c = 0; c < nx; ++c) {
      Eigen::VectorXd a = x, b = x;
      a[c] += h;
      b[c] -= h;
      const Eigen::VectorXd fd = (eval(dynamics, a, u, p) - eval(dynamics, b, u, p)) / (2 * h);
      EXPECT_LT((jx.col(c) - fd).cwiseAbs().maxCoeff(), 1e-7) << "state " << c << " " << dynamics;
    }
    for (int c = 0; c < nu; ++c) {
      Eigen::VectorXd a = u, b = u;
      a[c] += h;
      b[c] -= h;
      const Eigen::VectorXd fd = (eval(dynamics, x, a, p) - eval(dynamics, x, b, p)) / (2 * h);
      EXPECT_LT((ju.col(c) - fd).cwiseAbs().maxCoeff(), 1e-7) << "input " << c;
    }
    for (int c = 0; c < np; ++c) {
      Eigen::VectorXd a = p, b = p;
      a[c] += h;
      b[c] -= h;
      const Eigen::VectorXd fd = (eval(dynamics, x, u, a) - eval(dynamics, x, u, b)) / (2 * h);
      EXPECT_LT((jp.col(c) - fd).cwiseAbs().maxCoeff(), 1e-7) << "parameter " << c;
    }
  }
  // The gust on de does not reach the outputs; the one on alpha does.
  Eigen::MatrixXd hx(ny, nx);
  ModelPoint pt;
  pt.state = x.data();
  pt.input = u.data();
  pt.parameters = p.data();
  Eigen::VectorXd y(ny);
  ASSERT_TRUE(e->Outputs(pt, y.data(), {hx.data(), nullptr, nullptr}));
  EXPECT_EQ(hx(0, 2), 1.0);
  EXPECT_EQ(hx.col(3).cwiseAbs().maxCoeff(), 0.0);
}

// Coloured process noise: an α gust with break frequency ω = 2 rad/s (τ = 0.5 s) and
// σ_g = 4e-3 rad on the ATTAS short-period model (40 s at 0.02 s, a 3-2-1-1 every 10 s),
// and the filter-error method on the augmented model with process noise free on the gust
// state only, ω starting at 1 rad/s. 40 seeds each.
struct BreakFrequencyStatistics {
  double mean = 0.0, sample_std_dev = 0.0, mean_sigma = 0.0, bias_score = 0.0;
  int no_descent = 0;
};

BreakFrequencyStatistics EstimateBreakFrequency(bool innovations_form, double accept_below) {
  const ShapedProcessNoiseModel model(ShortPeriodBase(), {{"alpha_gust", "alpha", true}});
  const double omega = 2.0, sigma_g = 4e-3, f_g = sigma_g * std::sqrt(2.0 * omega);
  const int samples = 2000;
  const double dt = 0.02;
  const Eigen::Vector2d measurement_sigma(1e-3, 2e-3);
  Segment s = Quiet(samples, dt, 1, 2, Eigen::Vector3d(0.06, 0.0, 0.0));
  for (int k = 0; k < samples; ++k) {
    const double t = std::fmod(dt * k, 10.0);
    double de = 0.0;
    if (t >= 1.0 && t < 2.2) de = 0.02;
    if (t >= 2.2 && t < 3.0) de = -0.02;
    if (t >= 3.0 && t < 3.4) de = 0.02;
    if (t >= 3.4 && t < 3.8) de = -0.02;
    s.inputs(0, k) = de - 0.06;
  }
  Eigen::VectorXd truth(9);
  truth << AttasTruth(), omega;
  ParameterSet true_theta, true_f, start_theta, start_f;
  for (int j = 0; j < 9; ++j) {
    const std::string& name = model.signature().parameters[j];
    true_theta.Add({name, truth[j]});
    Parameter q;
    q.name = name;
    q.value = j == 8 ? 1.0 : truth[j] * (j % 2 ? 1.1 : 0.9);
    if (j == 8) q.lower = 0.05;
    start_theta.Add(q);
  }
  for (int i = 0; i < 3; ++i) {
    Parameter q;
    q.name = "f" + std::to_string(i + 1) + std::to_string(i + 1);
    q.value = i == 2 ? f_g : 0.0;
    true_f.Add(q);
    q.value = i == 2 ? 0.01 : 0.0;
    q.free = i == 2;
    q.lower = 0.0;
    start_f.Add(q);
  }
  Eigen::MatrixXd gain;
  std::string message;
  if (innovations_form) {
    FilterErrorProblem problem(model, true_theta, true_f, {s}, FilterErrorOptions());
    problem.set_innovation_covariance(measurement_sigma.cwiseAbs2().asDiagonal());
    FilterErrorEvaluation e;
    EXPECT_TRUE(problem.Evaluate(problem.start(), false, &e, &message)) << message;
    gain = e.gains.front();
  }
  const int runs = 40;
  std::vector<double> estimates;
  BreakFrequencyStatistics stats;
  for (int r = 0; r < runs; ++r) {
    bool simulated = false;
    if (innovations_form) {
      simulated = SimulateInnovationsForm(model, truth, s, gain, measurement_sigma,
                                          IntegratorOptions(), 300 + r, &s.measurements, &message);
    } else {
      ProcessNoise process;
      process.spectral_density_sqrt = Eigen::Vector3d(0.0, 0.0, f_g);
      process.seed = 300 + r;
      MeasurementNoise measurement;
      measurement.std_dev = measurement_sigma;
      measurement.seed = 900 + r;
      simulated = SimulateWithProcessNoise(model, truth, s, process, measurement, &s.measurements,
                                           nullptr, &message);
    }
    EXPECT_TRUE(simulated) << message;
    if (!simulated) return stats;
    FilterErrorOptions o;
    o.noise_determinant_tolerance = 1e-6;
    o.max_iterations = 100;
    const EstimationSummary e = EstimateFilterError(model, start_theta, start_f, {s}, o);
    const bool no_descent = e.termination == TerminationType::kNoDescent && e.log.size() > 1 &&
                            e.log.back().relative_change < accept_below;
    EXPECT_TRUE(e.converged() || no_descent) << "seed " << r << ": " << e.message;
    if (!(e.converged() || no_descent) || e.parameters.size() != 12u) return stats;
    stats.no_descent += no_descent;
    const ParameterEstimate& w = e.parameters[8];
    EXPECT_EQ(w.name, "omega_alpha_gust");
    EXPECT_TRUE(std::isfinite(w.cramer_rao_sigma)) << "seed " << r;
    EXPECT_LT(std::abs(w.value - omega), 4.0 * w.cramer_rao_sigma)
        << "seed " << r << ": omega " << w.value << " ± " << w.cramer_rao_sigma;
    estimates.push_back(w.value);
    stats.mean += w.value / runs;
    stats.mean_sigma += w.cramer_rao_sigma / runs;
  }
  double squares = 0.0;
  for (double v : estimates) squares += (v - stats.mean) * (v - stats.mean);
  stats.sample_std_dev = std::sqrt(squares / (runs - 1));
  stats.bias_score = (stats.mean - omega) / (stats.sample_std_dev / std::sqrt(runs));
  std::printf(
      "%s: omega truth %.3f, mean %.4f, s %.4f, mean σ %.4f, bias %.2f s/√N, s/σ %.3f; "
      "%d runs ended with no descent\n",
      innovations_form ? "innovations form" : "continuous-time gust", omega, stats.mean,
      stats.sample_std_dev, stats.mean_sigma, stats.bias_score,
      stats.sample_std_dev / stats.mean_sigma, stats.no_descent);
  return stats;
}

// Records from the innovations form (the filter's own model): ω is unbiased and scatters
// as its σ says (measured: mean 1.988, −0.26 s/√N, s/σ 0.86; 12 of 40 runs end with no
// descent after a last change of det R̂ below 0.2, accepted here).
TEST(ShapedProcessNoise, FilterErrorIdentifiesTheBreakFrequencyInnovationsForm) {
  const BreakFrequencyStatistics s = EstimateBreakFrequency(true, 0.2);
  ASSERT_FALSE(HasFailure());
  EXPECT_LT(std::abs(s.bias_score), 3.0);
  EXPECT_GT(s.sample_std_dev / s.mean_sigma, 0.7);
  EXPECT_LT(s.sample_std_dev / s.mean_sigma, 1.4);
}

// Physical coloured noise (the gust simulated in continuous time): every estimate lies
// within 4 of its σ, the scatter matches σ, but ω comes out about 10 % high (measured:
// mean 2.22, +4.2 s/√N, s/σ 0.83 at Δt = 0.02 s; 2.18, +3.6 s/√N with the same record at
// 0.01 s), the bias of the continuous Riccati approximation (docs/filter-error.md §3 and
// §10) when the process noise per sample is comparable to the measurement noise; the
// innovations form above removes it. The check is that ω is
// identified to within 15 %.
TEST(ShapedProcessNoise, FilterErrorIdentifiesTheBreakFrequencyContinuousGust) {
  const BreakFrequencyStatistics s = EstimateBreakFrequency(false, 1e-3);
  ASSERT_FALSE(HasFailure());
  EXPECT_LT(std::abs(s.mean / 2.0 - 1.0), 0.15) << "mean " << s.mean;
  EXPECT_GT(s.sample_std_dev / s.mean_sigma, 0.7);
  EXPECT_LT(s.sample_std_dev / s.mean_sigma, 1.4);
}

}  // namespace
}  // namespace mlid
