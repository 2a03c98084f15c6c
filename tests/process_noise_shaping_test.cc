// SPDX-License-Identifier: Apache-2.0
// Simulated records with process noise: the continuous-time simulation against the
// stationary statistics of an Ornstein-Uhlenbeck process, the innovations form against
// the filter-error predictor (which must recover the drawn innovations exactly), and
// bad input.
#include "mlid/process_noise_shaping.h"

#include <gtest/gtest.h>

#include <cmath>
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

}  // namespace
}  // namespace mlid
