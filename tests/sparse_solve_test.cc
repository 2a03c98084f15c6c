// SPDX-License-Identifier: Apache-2.0
#include "mlid/sparse_solve.h"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <cstdio>
#include <random>

#include "mlid/autodiff_model.h"
#include "mlid/manoeuvre.h"
#include "mlid/output_error.h"
#include "mlid/simulation.h"
#include "mlid/statistics.h"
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

// `count` ATTAS manoeuvres with their own free initial states (the arrow-shaped M).
std::vector<Segment> Manoeuvres(const Model& model, const Eigen::VectorXd& truth, int count) {
  std::vector<Segment> segments;
  for (int s = 0; s < count; ++s) {
    Segment seg;
    seg.name = "manoeuvre " + std::to_string(s + 1);
    seg.sample_time_s = 0.04;
    seg.time_s = Eigen::VectorXd::LinSpaced(150, 0.0, 0.04 * 149);
    InputSignal doublet;
    doublet.shape = InputSignal::Shape::kDoublet;
    doublet.trim = -0.05;
    doublet.amplitude = 0.02 + 0.0002 * s;
    doublet.start_s = 0.5;
    doublet.pulse_s = 0.6 + 0.002 * s;
    seg.inputs = GenerateSignal(doublet, seg.time_s).transpose();
    seg.initial_state = Eigen::Vector2d(0.04 + 0.0002 * s, -0.002);
    seg.initial_state_free = {true, true};
    seg.measurements.setZero(2, 150);
    MeasurementNoise noise;
    noise.std_dev = Eigen::Vector2d(1.6e-3, 2.8e-3);
    noise.seed = 100 + s;
    const Record r =
        SimulateRecord(model, truth, seg, {"de"}, {"alpha", "q"}, IntegratorOptions(), noise);
    seg.measurements.row(0) = r.values("alpha").transpose();
    seg.measurements.row(1) = r.values("q").transpose();
    segments.push_back(seg);
  }
  return segments;
}

// 100 manoeuvres (8 shared parameters, 200 initial states): the covariance from the sparse
// factorisation equals the dense rank-truncating inverse to round-off, and so do the σ the
// estimator reports with the sparse and the dense path.
TEST(SparseInformationInverse, EqualsTheDenseInverseOn100Manoeuvres) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Eigen::VectorXd truth(8);
  truth << -8.98779e-3, -0.483362, 0.104198, 0.676322, 0.475234, -4.92651, -2.00573, -7.20806;
  const std::vector<Segment> segments = Manoeuvres(model, truth, 100);
  ParameterSet p;
  for (int j = 0; j < 8; ++j) p.Add({model.signature().parameters[j], truth[j]});
  OutputErrorProblem problem(model, p, segments, OutputErrorOptions());
  LikelihoodPoint point;
  std::string message;
  ASSERT_TRUE(problem.likelihood().Evaluate(problem.start(), true, &point, &message)) << message;
  ASSERT_EQ(point.information.rows(), 208);
  InformationInverse sparse;
  ASSERT_TRUE(SparseInformationInverse(point.information, 1e-10, &sparse, &message)) << message;
  const InformationInverse dense = InvertInformation(point.information, 1e-10);
  ASSERT_TRUE(dense.ok);
  ASSERT_EQ(dense.rank, 208);
  EXPECT_EQ(sparse.rank, 208);
  EXPECT_TRUE(sparse.dropped_directions.empty());
  const Eigen::VectorXd sd = dense.covariance.diagonal().cwiseSqrt();
  double worst = 0.0, worst_sigma = 0.0;
  for (int a = 0; a < 208; ++a) {
    worst_sigma = std::max(worst_sigma, std::abs(std::sqrt(sparse.covariance(a, a)) / sd[a] - 1.0));
    for (int b = 0; b < 208; ++b) {
      worst = std::max(
          worst, std::abs(sparse.covariance(a, b) - dense.covariance(a, b)) / (sd[a] * sd[b]));
    }
  }
  std::printf(
      "sparse against dense covariance: max |ΔP_ab| / (σ_a σ_b) = %.3g, max |Δσ/σ| = %.3g\n", worst,
      worst_sigma);
  EXPECT_LT(worst, 1e-11);
  EXPECT_LT(worst_sigma, 1e-12);

  // Through the estimator: the summary's σ by the sparse path (≥ 64 variables, the
  // default) and by the dense one (sparse_threshold 0) at the same solution.
  OutputErrorOptions with_sparse;
  with_sparse.optimizer.max_iterations = 0;  // the σ at the start, the same point for both
  with_sparse.coloured_residual_correction = false;
  OutputErrorOptions with_dense = with_sparse;
  with_dense.optimizer.sparse_threshold = 0;
  const EstimationSummary a = EstimateOutputError(model, p, segments, with_sparse);
  const EstimationSummary b = EstimateOutputError(model, p, segments, with_dense);
  ASSERT_EQ(a.parameters.size(), 8u);
  for (int j = 0; j < 8; ++j) {
    ASSERT_TRUE(std::isfinite(b.parameters[j].cramer_rao_sigma));
    EXPECT_NEAR(a.parameters[j].cramer_rao_sigma, b.parameters[j].cramer_rao_sigma,
                1e-12 * b.parameters[j].cramer_rao_sigma)
        << a.parameters[j].name;
  }
  for (size_t i = 0; i < a.initial_states.size(); ++i) {
    EXPECT_NEAR(a.initial_states[i].cramer_rao_sigma, b.initial_states[i].cramer_rao_sigma,
                1e-12 * b.initial_states[i].cramer_rao_sigma)
        << a.initial_states[i].label();
  }
}

// What the sparse inverse cannot decide it leaves to the dense one: a direction the data
// barely determine (two parameters entering as their sum), a zero diagonal, an indefinite M.
TEST(SparseInformationInverse, LeavesRankDecisionsToTheDensePath) {
  std::mt19937_64 rng(5);
  Eigen::MatrixXd m = Arrow(8, 50, &rng);
  InformationInverse out;
  std::string message;
  ASSERT_TRUE(SparseInformationInverse(m, 1e-10, &out, &message)) << message;
  // Column 1 nearly a copy of column 0 (M = Jᵀ J with such a J).
  Eigen::MatrixXd j = Eigen::MatrixXd::Identity(m.rows(), m.cols());
  j(0, 1) = 1.0;
  j(1, 1) = 1e-7;
  const Eigen::MatrixXd near = j.transpose() * m * j;
  EXPECT_FALSE(SparseInformationInverse(near, 1e-10, &out, &message));
  EXPECT_NE(message.find("rank threshold"), std::string::npos) << message;
  EXPECT_EQ(InvertInformation(near, 1e-10).rank, m.rows() - 1);
  Eigen::MatrixXd zero = m;
  zero.row(3).setZero();
  zero.col(3).setZero();
  EXPECT_FALSE(SparseInformationInverse(zero, 1e-10, &out, &message));
  EXPECT_NE(message.find("diagonal"), std::string::npos) << message;
  Eigen::MatrixXd indefinite = Eigen::MatrixXd::Identity(4, 4);
  indefinite(0, 1) = indefinite(1, 0) = 2.0;
  EXPECT_FALSE(SparseInformationInverse(indefinite, 1e-10, &out, &message));
  EXPECT_NE(message.find("positive definite"), std::string::npos) << message;
}

}  // namespace
}  // namespace mlid
