// SPDX-License-Identifier: Apache-2.0
// StepMap, the one-sample map x_{k+1} = Φ(x_k, u_k, u_{k+1}, θ) with its tangents: the
// transition of a linear system against RK4's closed form, the state and parameter
// tangents of a nonlinear model against central differences of the map itself, the part
// of an interval (StepPart) against the whole step, the Simulator's states reproduced bit
// for bit, and the failure time.
#include "mlid/integrator.h"

#include <gtest/gtest.h>

#include <Eigen/Core>
#include <cmath>
#include <limits>
#include <memory>
#include <vector>

#include "mlid/autodiff_model.h"
#include "mlid/simulation.h"
#include "reference_models.h"

namespace mlid {
namespace {

using testing::Hfb320;

// ẋ = A x + B u with θ = (a11, a21, a12, a22, b1, b2) (A column-major); y = x. With
// `fail_above`, f fails once x_1 exceeds it.
struct Lti {
  static constexpr int kNumStates = 2, kNumInputs = 1, kNumOutputs = 2, kNumParameters = 6;
  double fail_above = std::numeric_limits<double>::infinity();
  template <typename T>
  bool Dynamics(double, const T* x, const T* u, const T* p, const double*, T* xdot) const {
    if (x[0] > fail_above) return false;
    xdot[0] = p[0] * x[0] + p[2] * x[1] + p[4] * u[0];
    xdot[1] = p[1] * x[0] + p[3] * x[1] + p[5] * u[0];
    return true;
  }
  template <typename T>
  bool Outputs(double, const T* x, const T*, const T*, const double*, T* y) const {
    y[0] = x[0];
    y[1] = x[1];
    return true;
  }
};

ModelSignature LtiSignature() {
  ModelSignature s;
  s.states = {"x1", "x2"};
  s.inputs = {"u"};
  s.outputs = {"y1", "y2"};
  s.parameters = {"a11", "a21", "a12", "a22", "b1", "b2"};
  return s;
}

Segment MakeSegment(double dt, const Eigen::MatrixXd& u, int num_outputs,
                    const Eigen::VectorXd& x0) {
  Segment s;
  s.name = "test";
  s.sample_time_s = dt;
  const int n = static_cast<int>(u.cols());
  s.time_s.resize(n);
  for (int k = 0; k < n; ++k) s.time_s[k] = 2.0 + k * dt;
  s.inputs = u;
  s.measurements = Eigen::MatrixXd::Zero(num_outputs, n);
  s.initial_state = x0;
  return s;
}

TEST(StepMapTest, LinearTransitionIsTheFourthOrderTaylorPolynomial) {
  const AutoDiffModel<Lti> model(LtiSignature());
  std::unique_ptr<ModelEvaluator> evaluator = model.NewEvaluator();
  evaluator->SetDimensions(2, 2, 6);
  Eigen::VectorXd theta(6);
  theta << -0.8, 2.0, -1.5, -0.6, 0.5, -1.2;
  Eigen::Matrix2d a;
  a << theta[0], theta[2], theta[1], theta[3];
  const double dt = 0.1;
  const Segment seg = MakeSegment(dt, Eigen::MatrixXd::Zero(1, 3), 2, Eigen::Vector2d(1, 0));
  StepMap map(IntegratorOptions{}, 2);
  Eigen::VectorXd x = seg.initial_state;
  Eigen::MatrixXd phi = Eigen::MatrixXd::Identity(2, 2);
  const std::vector<int> none(6, -1);
  double fail_time = 0.0;
  ASSERT_TRUE(map.Step(*evaluator, seg, 0, theta.data(), none.data(), &x, &phi, &fail_time));
  const Eigen::Matrix2d h = a * dt;
  const Eigen::Matrix2d i = Eigen::Matrix2d::Identity();
  const Eigen::Matrix2d taylor = i + h * (i + h / 2.0 * (i + h / 3.0 * (i + h / 4.0)));
  EXPECT_LT((phi - taylor).cwiseAbs().maxCoeff(), 1e-15) << phi << "\n" << taylor;
  EXPECT_LT((x - taylor.col(0)).cwiseAbs().maxCoeff(), 1e-15);
}

TEST(StepMapTest, TangentsMatchCentralDifferencesOfTheMap) {
  const AutoDiffModel<Hfb320> model(Hfb320::Signature());
  std::unique_ptr<ModelEvaluator> evaluator = model.NewEvaluator();
  evaluator->SetDimensions(4, 7, 11);
  Eigen::VectorXd theta(11);
  theta << 0.12, 0.18, 0.39, -0.09, 0.15, 4.9, 0.12, 0.017, -0.8, -30.0, -1.6;
  Eigen::MatrixXd u(2, 2);
  u << -0.05, -0.06, 25000.0, 26000.0;
  const Eigen::Vector4d x0(105.0, 0.11, 0.1, 0.02);
  const Segment seg = MakeSegment(0.1, u, 7, x0);
  IntegratorOptions options;
  options.substeps = 2;
  StepMap map(options, 4);
  // Directions: the four states, then C_mq and C_mde.
  std::vector<int> direction(11, -1);
  direction[9] = 4;
  direction[10] = 5;
  Eigen::VectorXd x = x0;
  Eigen::MatrixXd tangent = Eigen::MatrixXd::Zero(4, 6);
  tangent.leftCols(4).setIdentity();
  double fail_time = 0.0;
  ASSERT_TRUE(
      map.Step(*evaluator, seg, 0, theta.data(), direction.data(), &x, &tangent, &fail_time));
  auto step = [&](const Eigen::VectorXd& from, const Eigen::VectorXd& th) {
    Eigen::VectorXd to = from;
    EXPECT_TRUE(
        map.Step(*evaluator, seg, 0, th.data(), direction.data(), &to, nullptr, &fail_time));
    return to;
  };
  for (int d = 0; d < 6; ++d) {
    Eigen::VectorXd xp = x0, xm = x0, tp = theta, tm = theta;
    const double h = d < 4 ? 1e-6 * std::max(std::abs(x0[d]), 1.0) : 1e-6 * std::abs(theta[5 + d]);
    if (d < 4) {
      xp[d] += h;
      xm[d] -= h;
    } else {
      tp[5 + d] += h;
      tm[5 + d] -= h;
    }
    const Eigen::VectorXd difference = (step(xp, tp) - step(xm, tm)) / (2.0 * h);
    for (int i = 0; i < 4; ++i) {
      EXPECT_NEAR(tangent(i, d), difference[i], 1e-6 * std::max(std::abs(difference[i]), 1.0))
          << "state " << i << ", direction " << d;
    }
  }
}

// StepPart: the whole interval is Step bit for bit, a zero-length part changes nothing,
// two parts meeting at s are one step to the method's order, and a part's map of a linear
// system is the Taylor polynomial of its length with the input interpolated at its
// stages (here held, so exactly that).
TEST(StepMapTest, StepPartSplitsTheIntervalConsistently) {
  const AutoDiffModel<Hfb320> model(Hfb320::Signature());
  std::unique_ptr<ModelEvaluator> evaluator = model.NewEvaluator();
  evaluator->SetDimensions(4, 7, 11);
  Eigen::VectorXd theta(11);
  theta << 0.12, 0.18, 0.39, -0.09, 0.15, 4.9, 0.12, 0.017, -0.8, -30.0, -1.6;
  Eigen::MatrixXd u(2, 2);
  u << -0.05, -0.06, 25000.0, 26000.0;
  const Eigen::Vector4d x0(105.0, 0.11, 0.1, 0.02);
  const Segment seg = MakeSegment(0.1, u, 7, x0);
  IntegratorOptions options;
  options.substeps = 2;
  StepMap map(options, 4);
  std::vector<int> direction(11, -1);
  direction[9] = 4;
  double fail_time = 0.0;
  Eigen::VectorXd whole = x0, part = x0;
  Eigen::MatrixXd whole_tangent = Eigen::MatrixXd::Identity(4, 5);
  Eigen::MatrixXd part_tangent = whole_tangent;
  ASSERT_TRUE(map.Step(*evaluator, seg, 0, theta.data(), direction.data(), &whole, &whole_tangent,
                       &fail_time));
  ASSERT_TRUE(map.StepPart(*evaluator, seg, 0, 0.0, 1.0, theta.data(), direction.data(), &part,
                           &part_tangent, &fail_time));
  EXPECT_TRUE(part == whole);
  EXPECT_TRUE(part_tangent == whole_tangent);
  Eigen::VectorXd same = x0;
  Eigen::MatrixXd same_tangent = Eigen::MatrixXd::Identity(4, 5);
  ASSERT_TRUE(map.StepPart(*evaluator, seg, 0, 0.4, 0.4, theta.data(), direction.data(), &same,
                           &same_tangent, &fail_time));
  EXPECT_TRUE(same == x0);
  EXPECT_TRUE(same_tangent == Eigen::MatrixXd::Identity(4, 5));
  Eigen::VectorXd split = x0;
  ASSERT_TRUE(map.StepPart(*evaluator, seg, 0, 0.0, 0.37, theta.data(), direction.data(), &split,
                           nullptr, &fail_time));
  ASSERT_TRUE(map.StepPart(*evaluator, seg, 0, 0.37, 1.0, theta.data(), direction.data(), &split,
                           nullptr, &fail_time));
  // RK4 in steps of 0.05 s and of 0.0185/0.0315 s: both within 1e-7 relative of the flow.
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(split[i], whole[i], 1e-7 * std::max(std::abs(whole[i]), 1.0)) << "state " << i;
  }
  const AutoDiffModel<Lti> lti(LtiSignature());
  std::unique_ptr<ModelEvaluator> lti_evaluator = lti.NewEvaluator();
  lti_evaluator->SetDimensions(2, 2, 6);
  Eigen::VectorXd a_theta(6);
  a_theta << -0.8, 2.0, -1.5, -0.6, 0.5, -1.2;
  Eigen::Matrix2d a;
  a << a_theta[0], a_theta[2], a_theta[1], a_theta[3];
  const Segment lti_seg = MakeSegment(0.1, Eigen::MatrixXd::Zero(1, 3), 2, Eigen::Vector2d(1, 0));
  StepMap lti_map(IntegratorOptions{}, 2);
  Eigen::VectorXd x = lti_seg.initial_state;
  Eigen::MatrixXd phi = Eigen::MatrixXd::Identity(2, 2);
  const std::vector<int> none(6, -1);
  ASSERT_TRUE(lti_map.StepPart(*lti_evaluator, lti_seg, 0, 0.25, 0.85, a_theta.data(), none.data(),
                               &x, &phi, &fail_time));
  const Eigen::Matrix2d h = a * (0.6 * 0.1);
  const Eigen::Matrix2d i = Eigen::Matrix2d::Identity();
  const Eigen::Matrix2d taylor = i + h * (i + h / 2.0 * (i + h / 3.0 * (i + h / 4.0)));
  EXPECT_LT((phi - taylor).cwiseAbs().maxCoeff(), 1e-15) << phi << "\n" << taylor;
}

TEST(StepMapTest, ReproducesTheSimulatorsStatesExactly) {
  const AutoDiffModel<Hfb320> model(Hfb320::Signature());
  std::unique_ptr<ModelEvaluator> evaluator = model.NewEvaluator();
  evaluator->SetDimensions(4, 7, 11);
  Eigen::VectorXd theta(11);
  theta << 0.12, 0.18, 0.39, -0.09, 0.15, 4.9, 0.12, 0.017, -0.8, -30.0, -1.6;
  const int n = 40;
  Eigen::MatrixXd u(2, n);
  for (int k = 0; k < n; ++k) {
    u(0, k) = -0.05 + 0.02 * std::sin(0.3 * k);
    u(1, k) = 25000.0;
  }
  const Segment seg = MakeSegment(0.1, u, 7, Eigen::Vector4d(105.0, 0.11, 0.1, 0.02));
  for (IntegratorOptions::Method method :
       {IntegratorOptions::Method::kRungeKutta4, IntegratorOptions::Method::kHeun,
        IntegratorOptions::Method::kEuler}) {
    IntegratorOptions options;
    options.method = method;
    options.substeps = 3;
    Simulator simulator(model, options);
    Eigen::MatrixXd y, states;
    ASSERT_TRUE(
        simulator.Simulate(seg, theta, seg.initial_state, &y, nullptr, nullptr, &states).ok);
    StepMap map(options, 4);
    Eigen::VectorXd x = seg.initial_state;
    double fail_time = 0.0;
    for (int k = 0; k + 1 < n; ++k) {
      ASSERT_TRUE(map.Step(*evaluator, seg, k, theta.data(), nullptr, &x, nullptr, &fail_time));
      for (int i = 0; i < 4; ++i) {
        EXPECT_EQ(x[i], states(i, k + 1)) << ToString(method) << ", sample " << k + 1;
      }
    }
  }
}

TEST(StepMapTest, ReportsTheFailingStageTime) {
  Lti functor;
  functor.fail_above = 1.5;
  const AutoDiffModel<Lti> model(LtiSignature(), functor);
  std::unique_ptr<ModelEvaluator> evaluator = model.NewEvaluator();
  evaluator->SetDimensions(2, 2, 6);
  Eigen::VectorXd theta = Eigen::VectorXd::Zero(6);
  theta[4] = 20.0;  // ẋ_1 = 20 u
  const Segment seg = MakeSegment(0.1, Eigen::MatrixXd::Ones(1, 2), 2, Eigen::Vector2d(0, 0));
  StepMap map(IntegratorOptions{}, 2);
  Eigen::VectorXd x = seg.initial_state;
  double fail_time = 0.0;
  // Stages 2 and 3 evaluate f at x_1 = ½ h · 20 = 1, stage 4 (t_0 + h) at h · 20 = 2.
  EXPECT_FALSE(map.Step(*evaluator, seg, 0, theta.data(), nullptr, &x, nullptr, &fail_time));
  EXPECT_DOUBLE_EQ(fail_time, 2.1);
}

}  // namespace
}  // namespace mlid
