// SPDX-License-Identifier: Apache-2.0
#include "mlid/sparse_solve.h"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <random>

#include "mlid/autodiff_model.h"
#include "mlid/manoeuvre.h"
#include "mlid/output_error.h"
#include "mlid/simulation.h"
#include "reference_models.h"

namespace mlid {
namespace {

// An arrow matrix: a dense border of `shared` rows, then 2×2 diagonal blocks.
Eigen::MatrixXd Arrow(int shared, int blocks, std::mt19937_64* rng) {
  const int n = shared + 2 * blocks;
  std::normal_distribution<double> normal;
  Eigen::MatrixXd j = Eigen::MatrixXd::Zero(3 * n, n);
  for (int r = 0; r < 3 * n; ++r) {
    for (int c = 0; c < shared; ++c) j(r, c) = normal(*rng);
    const int b = (r / 3) % blocks;
    j(r, shared + 2 * b) = normal(*rng);
    j(r, shared + 2 * b + 1) = normal(*rng);
  }
  return j.transpose() * j;
}

TEST(SparseCholeskySolve, MatchesDenseCholeskyOnArrowMatrix) {
  std::mt19937_64 rng(3);
  const Eigen::MatrixXd m = Arrow(8, 50, &rng);
  const Eigen::VectorXd b = Eigen::VectorXd::LinSpaced(m.rows(), -1.0, 2.0);
  Eigen::VectorXd x;
  std::string message;
  ASSERT_TRUE(SparseCholeskySolve(m, b, 1e-14, &x, &message)) << message;
  Eigen::LLT<Eigen::MatrixXd> llt(m);
  ASSERT_EQ(llt.info(), Eigen::Success);
  const Eigen::VectorXd expected = llt.solve(b);
  EXPECT_LT((x - expected).norm(), 1e-10 * expected.norm());
}

TEST(SparseCholeskySolve, RefusesIndefiniteAndIllConditioned) {
  Eigen::MatrixXd m = Eigen::MatrixXd::Identity(4, 4);
  m(2, 2) = -1.0;
  Eigen::VectorXd x;
  std::string message;
  EXPECT_FALSE(SparseCholeskySolve(m, Eigen::VectorXd::Ones(4), 1e-12, &x, &message));
  EXPECT_NE(message.find("positive definite"), std::string::npos) << message;
  m(2, 2) = 1e-20;
  EXPECT_FALSE(SparseCholeskySolve(m, Eigen::VectorXd::Ones(4), 1e-12, &x, &message));
  EXPECT_NE(message.find("ill-conditioned"), std::string::npos) << message;
}

// Many manoeuvres, each with its own free initial state: the sparse and the dense
// step give the same estimate.
TEST(SparseCholeskySolve, ManySegmentsEstimateEqualsDensePath) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Eigen::VectorXd truth(8);
  truth << -8.98779e-3, -0.483362, 0.104198, 0.676322, 0.475234, -4.92651, -2.00573, -7.20806;
  std::vector<Segment> segments;
  for (int s = 0; s < 40; ++s) {
    Segment seg;
    seg.name = "manoeuvre " + std::to_string(s + 1);
    seg.sample_time_s = 0.04;
    seg.time_s = Eigen::VectorXd::LinSpaced(150, 0.0, 0.04 * 149);
    InputSignal doublet;
    doublet.shape = InputSignal::Shape::kDoublet;
    doublet.trim = -0.05;
    doublet.amplitude = 0.02 + 0.001 * s;
    doublet.start_s = 0.5;
    doublet.pulse_s = 0.6 + 0.01 * s;
    seg.inputs = GenerateSignal(doublet, seg.time_s).transpose();
    seg.initial_state = Eigen::Vector2d(0.04 + 0.001 * s, -0.002);
    seg.initial_state_free = {true, true};
    seg.measurements.setZero(2, 150);
    MeasurementNoise noise;
    noise.std_dev = Eigen::Vector2d(1.6e-3, 2.8e-3);
    noise.seed = 100 + s;
    const Record r =
        SimulateRecord(model, truth, seg, {"de"}, {"alpha", "q"}, IntegratorOptions(), noise);
    seg.measurements.row(0) = r.values("alpha").transpose();
    seg.measurements.row(1) = r.values("q").transpose();
    seg.initial_state += Eigen::Vector2d(0.002, 0.001);  // start away from the truth
    segments.push_back(seg);
  }
  ParameterSet p;
  for (int j = 0; j < 8; ++j) p.Add({model.signature().parameters[j], 0.8 * truth[j]});
  OutputErrorOptions sparse;
  sparse.optimizer.noise_determinant_tolerance = 0.0;
  sparse.optimizer.newton_decrement_tolerance = 1e-10;
  sparse.coloured_residual_correction = false;
  OutputErrorOptions dense = sparse;
  dense.optimizer.sparse_threshold = 0;
  const EstimationSummary a = EstimateOutputError(model, p, segments, sparse);
  const EstimationSummary b = EstimateOutputError(model, p, segments, dense);
  ASSERT_TRUE(a.converged()) << a.message;
  ASSERT_TRUE(b.converged()) << b.message;
  ASSERT_EQ(a.free_labels.size(), 88u);
  for (int j = 0; j < 8; ++j) {
    EXPECT_NEAR(a.parameters[j].value, b.parameters[j].value,
                1e-6 * b.parameters[j].cramer_rao_sigma)
        << a.parameters[j].name;
    EXPECT_NEAR(a.parameters[j].value, truth[j], 4.0 * a.parameters[j].cramer_rao_sigma)
        << a.parameters[j].name;
  }
}

}  // namespace
}  // namespace mlid
