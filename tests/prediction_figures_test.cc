// SPDX-License-Identifier: Apache-2.0
// The per-segment, per-output fit figures of a prediction (SegmentFit, statistics.h;
// EstimationSummary::segment_fit): ComputeSegmentFit against hand-computed sums, and on
// simulated ATTAS short-period records with seeded noise of known R a prediction with the
// true model gives RMS/σ ≈ 1 and r1 ≈ 0 in every cell, while an effect added to one channel
// of one manoeuvre is flagged there and nowhere else.
#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <cmath>
#include <cstdio>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "mlid/autodiff_model.h"
#include "mlid/estimation.h"
#include "mlid/output_error.h"
#include "mlid/simulation.h"
#include "mlid/statistics.h"
#include "reference_models.h"

namespace mlid {
namespace {

using testing::AttasShortPeriod;

TEST(ComputeSegmentFit, SumsOverUsedSamplesAndAdjacentPairs) {
  const Eigen::RowVectorXd v = (Eigen::RowVectorXd(4) << 1.0, -1.0, 1.0, -1.0).finished();
  const SegmentFit all =
      ComputeSegmentFit("s", "q", v, Eigen::RowVectorXd(), 2.0, FitNoiseReference::kGiven);
  EXPECT_EQ(all.num_samples, 4);
  EXPECT_DOUBLE_EQ(all.residual_rms, 1.0);
  EXPECT_DOUBLE_EQ(all.mean_residual, 0.0);
  EXPECT_DOUBLE_EQ(all.autocorrelation_lag1, -0.75);  // three pairs of -1 over Σv² = 4
  EXPECT_DOUBLE_EQ(all.rms_over_noise, 0.5);
  EXPECT_EQ(all.noise_reference, FitNoiseReference::kGiven);
  EXPECT_FALSE(all.flagged());

  // Sample 1 deleted: the samples 1, 1, -1 and the one adjacent pair (2, 3) remain.
  const Eigen::RowVectorXd used = (Eigen::RowVectorXd(4) << 1.0, 0.0, 1.0, 1.0).finished();
  const SegmentFit masked =
      ComputeSegmentFit("s", "q", v, used, 0.5, FitNoiseReference::kOwnEstimate);
  EXPECT_EQ(masked.num_samples, 3);
  EXPECT_DOUBLE_EQ(masked.residual_rms, 1.0);
  EXPECT_DOUBLE_EQ(masked.mean_residual, 1.0 / 3.0);
  EXPECT_DOUBLE_EQ(masked.mean_residual_over_noise, 2.0 / 3.0);
  EXPECT_DOUBLE_EQ(masked.autocorrelation_lag1, -1.0 / 3.0);
  EXPECT_DOUBLE_EQ(masked.rms_over_noise, 2.0);
  EXPECT_TRUE(masked.flagged());  // 2 > kSegmentFitRmsLimit

  // A constant residual: r1 → (N − 1)/N, flagged as coloured whatever σ is.
  const SegmentFit bias = ComputeSegmentFit("s", "q", Eigen::RowVectorXd::Constant(20, 0.1),
                                            Eigen::RowVectorXd(), 1.0, FitNoiseReference::kGiven);
  EXPECT_NEAR(bias.autocorrelation_lag1, 19.0 / 20.0, 1e-12);
  EXPECT_TRUE(bias.flagged());

  // No usable σ: the ratios are NaN and nothing is flagged on them.
  SegmentFit no_sigma =
      ComputeSegmentFit("s", "q", v, Eigen::RowVectorXd(), 0.0, FitNoiseReference::kOwnEstimate);
  EXPECT_TRUE(std::isnan(no_sigma.rms_over_noise));
  EXPECT_TRUE(std::isnan(no_sigma.noise_sigma));
  SetSegmentFitNoise(4.0, FitNoiseReference::kIdentification, &no_sigma);
  EXPECT_DOUBLE_EQ(no_sigma.rms_over_noise, 0.25);
  EXPECT_EQ(no_sigma.noise_reference, FitNoiseReference::kIdentification);
}

// The ATTAS output-error estimates of the reference case (as in output_error_test.cc).
Eigen::VectorXd TrueTheta() {
  Eigen::VectorXd p(8);
  p << -8.98779e-3, -0.483362, 0.104198, 0.676322, 0.475234, -4.92651, -2.00573, -7.20806;
  return p;
}

// The measurement-noise covariance of the records: diag(σ_alpha², σ_q²).
Eigen::Matrix2d TrueNoise() { return Eigen::Vector2d(2.7265e-6, 7.9391e-6).asDiagonal(); }

class PredictionFiguresTest : public ::testing::Test {
 protected:
  PredictionFiguresTest() : model_(AttasShortPeriod::Signature()) {}

  // A held-out segment of 400 samples at 25 Hz around trim: elevator doublet (shape 0),
  // 3-2-1-1 (1) or slow doublet (2), the truth from x0 plus seeded noise of TrueNoise().
  Segment NoisySegment(const std::string& name, int shape, unsigned seed) const {
    const int n = 400;
    const double dt = 0.04;
    const Eigen::VectorXd p = TrueTheta();
    Eigen::Matrix2d a;
    a << p[1], p[3], p[5], p[7];
    const Eigen::Vector2d trim = a.partialPivLu().solve(Eigen::Vector2d(-p[0], -p[4]));
    Segment s;
    s.name = name;
    s.sample_time_s = dt;
    s.time_s.resize(n);
    s.inputs.resize(1, n);
    for (int k = 0; k < n; ++k) {
      const double t = k * dt;
      s.time_s[k] = t;
      double pulse = 0.0;
      if (shape == 0) {
        pulse = t >= 1.0 && t < 2.0 ? 1.0 : (t >= 2.0 && t < 3.0 ? -1.0 : 0.0);
      } else if (shape == 1) {
        pulse = t >= 1.0 && t < 2.5   ? 1.0
                : t >= 2.5 && t < 3.5 ? -1.0
                : t >= 3.5 && t < 4.0 ? 1.0
                : t >= 4.0 && t < 4.5 ? -1.0
                                      : 0.0;
      } else {
        pulse = t >= 2.0 && t < 4.0 ? -1.0 : (t >= 4.0 && t < 6.0 ? 1.0 : 0.0);
      }
      s.inputs(0, k) = trim[1] + 0.02 * pulse;
    }
    s.initial_state = Eigen::Vector2d(trim[0] + 0.01 * (shape - 1), 0.01);
    Simulator sim(model_, IntegratorOptions{});
    Eigen::MatrixXd y;
    const SimulationStatus status = sim.Simulate(s, p, s.initial_state, &y);
    EXPECT_TRUE(status.ok) << status.message;
    std::mt19937 rng(seed);
    std::normal_distribution<double> normal;
    const Eigen::Vector2d sigma = TrueNoise().diagonal().cwiseSqrt();
    for (int k = 0; k < n; ++k) {
      for (int i = 0; i < 2; ++i) y(i, k) += sigma[i] * normal(rng);
    }
    s.measurements = y;
    return s;
  }

  std::vector<Segment> ThreeSegments() const {
    return {NoisySegment("doublet", 0, 11), NoisySegment("3211", 1, 12),
            NoisySegment("slow_doublet", 2, 13)};
  }

  // The model's parameters held at the truth, every initial state estimated (as
  // `mlid predict` on a case with estimate_initial_state).
  EstimationSummary Predict(std::vector<Segment> segments) const {
    ParameterSet set;
    const std::vector<std::string> names = AttasShortPeriod::Signature().parameters;
    for (int j = 0; j < 8; ++j) {
      Parameter q;
      q.name = names[j];
      q.value = TrueTheta()[j];
      set.Add(q);
    }
    for (Segment& s : segments) s.initial_state_free = {true, true};
    EstimationSummary summary = PredictOutputError(model_, set, segments);
    EXPECT_TRUE(summary.converged()) << summary.message;
    return summary;
  }

  static std::string Cells(const EstimationSummary& s) {
    std::string text;
    char line[160];
    for (const SegmentFit& f : s.segment_fit) {
      std::snprintf(line, sizeof(line), "%s %s: N %d rms/sigma %.4f mean/sigma %.4f r1 %.4f%s\n",
                    f.segment.c_str(), f.output.c_str(), f.num_samples, f.rms_over_noise,
                    f.mean_residual_over_noise, f.autocorrelation_lag1,
                    f.flagged() ? " flagged" : "");
      text += line;
    }
    return text;
  }

  AutoDiffModel<AttasShortPeriod> model_;
};

// Measured (Release build, these seeds): rms/sigma 0.961 to 1.042, |mean/sigma| at most
// 0.098, |r1| at most 0.027 in the six cells.
TEST_F(PredictionFiguresTest, PerfectModelGivesUnitRmsOverSigmaAndWhiteResiduals) {
  EstimationSummary s = Predict(ThreeSegments());
  ASSERT_EQ(s.segment_fit.size(), 6u);
  // Filled by the summary builder with the run's own R, relaxed from these residuals: the
  // mean square of residual / σ over all segments is 1 by construction.
  for (int i = 0; i < 2; ++i) {
    double weighted = 0.0;
    int samples = 0;
    for (const SegmentFit& f : s.segment_fit) {
      if (f.output != s.output_names[i]) continue;
      EXPECT_EQ(f.noise_reference, FitNoiseReference::kOwnEstimate);
      weighted += f.num_samples * f.rms_over_noise * f.rms_over_noise;
      samples += f.num_samples;
    }
    EXPECT_EQ(samples, 1200);
    EXPECT_NEAR(weighted / samples, 1.0, 1e-9) << s.output_names[i];
  }

  // In units of the identification's R (here the true noise): absolute.
  ASSERT_EQ(ReferSegmentFitToNoise({"alpha", "q"}, TrueNoise(), &s), 2);
  const std::string cells = Cells(s);
  for (size_t c = 0; c < s.segment_fit.size(); ++c) {
    const SegmentFit& f = s.segment_fit[c];
    EXPECT_EQ(f.segment, s.segment_names[c / 2]);
    EXPECT_EQ(f.output, s.output_names[c % 2]);
    EXPECT_EQ(f.num_samples, 400);
    EXPECT_EQ(f.noise_reference, FitNoiseReference::kIdentification);
    EXPECT_DOUBLE_EQ(f.noise_sigma, std::sqrt(TrueNoise()(c % 2, c % 2)));
    // Sampling scatter of the ratio 1/√(2N) = 0.035, of the mean and r1 1/√N = 0.05.
    EXPECT_NEAR(f.rms_over_noise, 1.0, 0.08) << cells;
    EXPECT_LT(std::abs(f.mean_residual_over_noise), 0.15) << cells;
    EXPECT_LT(std::abs(f.autocorrelation_lag1), 0.15) << cells;
    EXPECT_FALSE(f.flagged()) << cells;
  }
  const std::string table = s.SegmentFitTable();
  EXPECT_NE(table.find("noise of the identification"), std::string::npos) << table;
  EXPECT_NE(table.find("): none"), std::string::npos) << table;
}

// A q-sensor scale factor of 1.25 in the 3-2-1-1 only (a channel re-rigged for that
// manoeuvre): the gap sits in one segment and one channel. Measured (Release build):
// 3211 q rms/sigma 1.99, r1 0.62; every other cell within 0.96 to 1.05, |r1| below 0.03.
TEST_F(PredictionFiguresTest, EffectInOneSegmentAndChannelIsFlaggedThereOnly) {
  std::vector<Segment> segments = ThreeSegments();
  segments[1].measurements.row(1) *= 1.25;
  EstimationSummary s = Predict(segments);
  ASSERT_EQ(ReferSegmentFitToNoise({"alpha", "q"}, TrueNoise(), &s), 2);
  const std::string cells = Cells(s);
  for (const SegmentFit& f : s.segment_fit) {
    const bool gap = f.segment == "3211" && f.output == "q";
    EXPECT_EQ(f.flagged(), gap) << f.segment << " " << f.output << "\n" << cells;
    if (gap) {
      EXPECT_GT(f.rms_over_noise, 1.7) << cells;
    } else {
      EXPECT_LT(f.rms_over_noise, 1.2) << cells;
      EXPECT_LT(std::abs(f.autocorrelation_lag1), 0.3) << cells;
    }
  }
  const std::string table = s.SegmentFitTable();
  EXPECT_NE(table.find("): 3211 q\n"), std::string::npos) << table;
  // Theil U over all segments, the figure the gap hid behind, stays small for q.
  ASSERT_EQ(s.fit.size(), 2u);
  EXPECT_LT(s.fit[1].theil_inequality, 0.3) << "q Theil U " << s.fit[1].theil_inequality;
}

// A q-gyro bias of 2 σ in the slow doublet only (a wrong bias parameter of one manoeuvre):
// flagged there, by RMS/σ ≈ √(1 + 2²) and by the mean, and nowhere else. Measured (Release
// build): slow_doublet q rms/sigma 2.16, mean/sigma 1.94, r1 0.80 (the free x0 takes a little
// of the bias); the other cells 0.98 to 1.05.
TEST_F(PredictionFiguresTest, BiasInOneSegmentAndChannelIsFlaggedThereOnly) {
  std::vector<Segment> segments = ThreeSegments();
  const double sigma_q = std::sqrt(TrueNoise()(1, 1));
  segments[2].measurements.row(1).array() += 2.0 * sigma_q;
  EstimationSummary s = Predict(segments);
  ASSERT_EQ(ReferSegmentFitToNoise({"alpha", "q"}, TrueNoise(), &s), 2);
  const std::string cells = Cells(s);
  for (const SegmentFit& f : s.segment_fit) {
    const bool gap = f.segment == "slow_doublet" && f.output == "q";
    EXPECT_EQ(f.flagged(), gap) << f.segment << " " << f.output << "\n" << cells;
    if (gap) {
      EXPECT_GT(f.rms_over_noise, 1.8) << cells;
      EXPECT_GT(f.mean_residual_over_noise, 1.5) << cells;
    } else {
      EXPECT_LT(f.rms_over_noise, 1.2) << cells;
    }
  }
}

// Samples deleted by the mask (Segment::output_used) are left out of the figures: a wild
// stretch of q in the doublet, deleted, leaves that cell unflagged with N reduced.
TEST_F(PredictionFiguresTest, DeletedSamplesAreLeftOut) {
  std::vector<Segment> segments = ThreeSegments();
  Segment& d = segments[0];
  d.output_used = Eigen::MatrixXd::Ones(2, d.num_samples());
  for (int k = 100; k < 140; ++k) {
    d.measurements(1, k) = 0.0;  // deleted samples hold 0 (ApplyDeletions)
    d.output_used(1, k) = 0.0;
  }
  EstimationSummary s = Predict(segments);
  ASSERT_EQ(ReferSegmentFitToNoise({"alpha", "q"}, TrueNoise(), &s), 2);
  const std::string cells = Cells(s);
  ASSERT_EQ(s.segment_fit.size(), 6u);
  EXPECT_EQ(s.segment_fit[0].num_samples, 400) << cells;  // doublet alpha
  EXPECT_EQ(s.segment_fit[1].num_samples, 360) << cells;  // doublet q
  for (const SegmentFit& f : s.segment_fit) {
    EXPECT_FALSE(f.flagged()) << cells;
    EXPECT_NEAR(f.rms_over_noise, 1.0, 0.08) << cells;
  }
  // Without the mask, the failed channel's stretch (1 rad/s, 350 σ) is flagged in that cell.
  segments[0].output_used.resize(0, 0);
  segments[0].measurements.row(1).segment(100, 40).setConstant(1.0);
  EstimationSummary unmasked = Predict(segments);
  ReferSegmentFitToNoise({"alpha", "q"}, TrueNoise(), &unmasked);
  EXPECT_TRUE(unmasked.segment_fit[1].flagged()) << Cells(unmasked);
}

TEST(ReferSegmentFitToNoise, MatchesOutputsByNameAndKeepsTheOthers) {
  EstimationSummary s;
  s.output_names = {"alpha", "q"};
  s.output_units = {"rad", "rad/s"};
  for (const char* output : {"alpha", "q"}) {
    s.segment_fit.push_back(ComputeSegmentFit("a", output, Eigen::RowVectorXd::Constant(4, 0.3),
                                              Eigen::RowVectorXd(), 0.1,
                                              FitNoiseReference::kOwnEstimate));
  }
  // A result file whose outputs are in another order and lack alpha.
  const Eigen::Matrix2d r = Eigen::Vector2d(0.09, 4.0).asDiagonal();
  EXPECT_EQ(ReferSegmentFitToNoise({"q", "V"}, r, &s), 1);
  EXPECT_EQ(s.segment_fit[0].noise_reference, FitNoiseReference::kOwnEstimate);
  EXPECT_DOUBLE_EQ(s.segment_fit[0].rms_over_noise, 3.0);
  EXPECT_EQ(s.segment_fit[1].noise_reference, FitNoiseReference::kIdentification);
  EXPECT_DOUBLE_EQ(s.segment_fit[1].noise_sigma, 0.3);
  EXPECT_DOUBLE_EQ(s.segment_fit[1].rms_over_noise, 1.0);
  EXPECT_THROW(ReferSegmentFitToNoise({"q"}, r, &s), std::invalid_argument);
  // Both references named in the table, alpha's flagged (3 > 1.5; r1 = 0.75).
  const std::string table = s.SegmentFitTable();
  EXPECT_NE(table.find("own R"), std::string::npos) << table;
  EXPECT_NE(table.find("(outputs alpha)"), std::string::npos) << table;
  EXPECT_NE(table.find("(outputs q)"), std::string::npos) << table;
  EXPECT_NE(table.find("): a alpha\n"), std::string::npos) << table;
}

}  // namespace
}  // namespace mlid
