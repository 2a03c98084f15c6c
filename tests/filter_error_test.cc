// SPDX-License-Identifier: Apache-2.0
// Filter-error estimator: the output-error limit (F = 0), the innovation sensitivities
// against central differences, and reference case 1 (HFB-320, Jategaonkar 2015 ch. 5).
#include "mlid/filter_error.h"

#include <gtest/gtest.h>
#include <sys/stat.h>

#include <Eigen/LU>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "mlid/autodiff_model.h"
#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/io/ascii_reader.h"
#include "mlid/kalman.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "mlid/process_noise_layout.h"
#include "mlid/simulation.h"
#include "reference_models.h"
#include "test_files.h"

namespace mlid {
namespace {

const std::string kData = MLID_SHARED_DATA_DIR;

bool HaveData() {
  struct stat st;
  return stat((kData + "/fvsysid-flt_data/hfb320_1_10.asc").c_str(), &st) == 0;
}

#define REQUIRE_DATA()                                                                \
  do {                                                                                \
    if (!HaveData()) {                                                                \
      if (MLID_REQUIRE_REFERENCE_DATA) FAIL() << "reference data missing: " << kData; \
      GTEST_SKIP() << "reference data missing: " << kData;                            \
    }                                                                                 \
  } while (0)

const double kAttasTruth[8] = {-8.98779e-3, -0.483362, 0.104198, 0.676322,
                               0.475234,    -4.92651,  -2.00573, -7.20806};

// A synthetic ATTAS short-period record: 3-2-1-1 elevator, seeded measurement noise
// and, optionally, a low-frequency disturbance on the measurements (so that a filter
// has something to track).
Segment AttasRecord(const Model& model, unsigned seed, double disturbance) {
  const int n = 400;
  const double dt = 0.04;
  Segment s;
  s.name = "attas-synthetic";
  s.sample_time_s = dt;
  s.time_s.resize(n);
  s.inputs.resize(1, n);
  for (int k = 0; k < n; ++k) {
    const double t = k * dt;
    s.time_s[k] = t;
    double de = 0.0;
    if (t >= 1.0 && t < 2.2) de = 0.02;
    if (t >= 2.2 && t < 3.0) de = -0.02;
    if (t >= 3.0 && t < 3.4) de = 0.02;
    if (t >= 3.4 && t < 3.8) de = -0.02;
    s.inputs(0, k) = de - 0.06;  // trim elevator balances M0
  }
  s.initial_state = Eigen::Vector2d(0.06, 0.0);
  s.initial_state_free.assign(2, false);
  Simulator sim(model, IntegratorOptions{});
  Eigen::VectorXd truth = Eigen::Map<const Eigen::VectorXd>(kAttasTruth, 8);
  Eigen::MatrixXd y;
  EXPECT_TRUE(sim.Simulate(s, truth, s.initial_state, &y).ok);
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, 1.0);
  s.measurements = y;
  for (int k = 0; k < n; ++k) {
    const double t = k * dt;
    s.measurements(0, k) += 1.5e-3 * noise(rng) + disturbance * std::sin(1.3 * t + 0.4);
    s.measurements(1, k) += 2.5e-3 * noise(rng) + disturbance * std::cos(2.1 * t);
  }
  return s;
}

ParameterSet AttasStart() {
  const std::vector<std::string> names = testing::AttasShortPeriod::Signature().parameters;
  ParameterSet p;
  for (int j = 0; j < 8; ++j) p.Add({names[j], kAttasTruth[j] * (j % 2 ? 1.1 : 0.9)});
  return p;
}

ParameterSet ProcessNoise(const std::vector<double>& f, bool free) {
  ParameterSet p;
  for (size_t i = 0; i < f.size(); ++i) {
    Parameter q;
    q.name = "f" + std::to_string(i + 1) + std::to_string(i + 1);
    q.value = f[i];
    q.free = free;
    p.Add(q);
  }
  return p;
}

TEST(FilterError, OptionsRejectNonsense) {
  FilterErrorOptions o;
  std::string error;
  EXPECT_TRUE(o.IsValid(&error));
  o.linearization_step = 0.0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("linearization_step"), std::string::npos);
  o = FilterErrorOptions();
  o.max_step_halvings = -1;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("max_step_halvings"), std::string::npos);
}

// Issue 15: on a noise-free record the innovations vanish as the estimate reaches the
// truth. A relaxation to an innovation variance that is not positive threw an InputError
// mid-run ("the innovation covariance must be 2x2 with a positive diagonal") and lost the
// result; it is now a status naming the output. On this record the variances stay
// positive (det R 3.6e-66) and the run ends when no halving lowers det R any further: a
// status and the estimates, never an exception.
TEST(FilterError, ANoiseFreeRecordEndsWithAStatusNotAnException) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasRecord(model, 7, 0.0);
  Simulator sim(model, IntegratorOptions{});
  Eigen::MatrixXd y;
  ASSERT_TRUE(
      sim.Simulate(s, Eigen::Map<const Eigen::VectorXd>(kAttasTruth, 8), s.initial_state, &y).ok);
  s.measurements = y;
  EstimationSummary r;
  ASSERT_NO_THROW(r = EstimateFilterError(model, AttasStart(), ProcessNoise({1e-3, 1e-3}, true),
                                          {s}, FilterErrorOptions()));
  std::printf("noise-free record: %s\n", r.BriefReport().c_str());
  EXPECT_FALSE(r.message.empty());
  ASSERT_EQ(r.parameters.size(), 10u);
  for (int j = 0; j < 8; ++j) {
    EXPECT_TRUE(std::isfinite(r.parameters[j].value)) << r.parameters[j].name;
  }
}

// The steady-state filter of ml_fem2 has no prior term: it used to ignore a prior given
// through the library without a word (only the case reader refused it). Its rules are
// now the estimator's own (RefuseForSteadyState), which the case reader reports with
// their place in the file.
TEST(FilterError, TheSteadyStateFilterRefusesWhatItCannotUse) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment s = AttasRecord(model, 11, 2e-3);
  ParameterSet theta = AttasStart();
  GaussianPrior prior;
  prior.names = {"Ma"};
  prior.mean = Eigen::VectorXd::Constant(1, -4.5);
  prior.covariance = Eigen::MatrixXd::Constant(1, 1, 0.01);
  theta.AddPrior(prior);
  try {
    EstimateFilterError(model, theta, ProcessNoise({0.01, 0.01}, true), {s}, FilterErrorOptions());
    ADD_FAILURE() << "a prior was accepted by the steady-state filter";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("prior on 'Ma'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("takes no priors"), std::string::npos) << e.what();
  }
  Segment free = s;
  free.initial_state_free = {false, true};
  try {
    EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {free},
                        FilterErrorOptions());
    ADD_FAILURE() << "a free initial state was accepted by the steady-state filter";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("initial state 'q' is free"), std::string::npos)
        << e.what();
  }
}

// With F = 0 held, K = 0 and the filter-error method is the output-error method: both
// fully converged must land on the same estimates, σ and R.
TEST(FilterError, ZeroProcessNoiseIsOutputError) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment s = AttasRecord(model, 7, 0.0);
  OutputErrorOptions oe_options;
  oe_options.optimizer.noise_determinant_tolerance = 0.0;
  oe_options.optimizer.newton_decrement_tolerance = 1e-14;
  oe_options.coloured_residual_correction = false;
  const EstimationSummary oe = EstimateOutputError(model, AttasStart(), {s}, oe_options);
  ASSERT_TRUE(oe.converged()) << oe.message;

  FilterErrorOptions fe_options;
  fe_options.noise_determinant_tolerance = 1e-12;
  fe_options.max_iterations = 60;
  const EstimationSummary fe =
      EstimateFilterError(model, AttasStart(), ProcessNoise({0.0, 0.0}, false), {s}, fe_options);
  ASSERT_TRUE(fe.converged()) << fe.message;
  EXPECT_EQ(fe.method, EstimationKind::kFilterError);
  ASSERT_EQ(fe.parameters.size(), 10u);
  for (int j = 0; j < 8; ++j) {
    EXPECT_NEAR(fe.parameters[j].value, oe.parameters[j].value,
                1e-6 * oe.parameters[j].cramer_rao_sigma)
        << oe.parameters[j].name;
    EXPECT_NEAR(fe.parameters[j].cramer_rao_sigma / oe.parameters[j].cramer_rao_sigma, 1.0, 1e-6)
        << oe.parameters[j].name;
  }
  EXPECT_EQ(fe.parameters[8].value, 0.0);
  EXPECT_TRUE(std::isnan(fe.parameters[8].cramer_rao_sigma));
  for (int i = 0; i < 2; ++i) {
    EXPECT_NEAR(fe.noise_covariance(i, i) / oe.noise_covariance(i, i), 1.0, 1e-9);
  }
  // The report names what R is here and the size of the inverted information (8 θ).
  EXPECT_EQ(fe.information_rank, 8);
  EXPECT_EQ(fe.information_size, 8);
  const std::string report = fe.FullReport();
  EXPECT_NE(report.find("information rank 8 of 8"), std::string::npos) << report;
  EXPECT_NE(report.find("innovation covariance R of the steady-state filter"), std::string::npos)
      << report;
  EXPECT_EQ(report.find("measurement-noise covariance"), std::string::npos) << report;
  EXPECT_EQ(fe.noise_covariance_source, NoiseCovarianceSource::kRelaxedInnovation);
}

// Known truth: a short-period record simulated with process noise (Euler-Maruyama on
// 20 sub-steps per sample) and measurement noise, seeded. The filter-error estimates
// must lie within 4 of their own Cramér-Rao σ of the truth (θ and F).
TEST(FilterError, RecoversTruthWithProcessNoise) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasRecord(model, 3, 0.0);
  const testing::AttasShortPeriod functor;
  const double f_true[2] = {0.004, 0.015};
  std::mt19937 rng(2024);
  std::normal_distribution<double> noise(0.0, 1.0);
  const int sub = 20;
  const double h = s.sample_time_s / sub;
  Eigen::Vector2d x = s.initial_state;
  for (int k = 0; k < s.num_samples(); ++k) {
    s.measurements(0, k) = x[0] + 1.5e-3 * noise(rng);
    s.measurements(1, k) = x[1] + 2.5e-3 * noise(rng);
    if (k + 1 == s.num_samples()) break;
    for (int j = 0; j < sub; ++j) {
      const double frac = (j + 0.5) / sub;
      const double u = (1.0 - frac) * s.inputs(0, k) + frac * s.inputs(0, k + 1);
      double xdot[2];
      functor.Dynamics(0.0, x.data(), &u, kAttasTruth, nullptr, xdot);
      for (int i = 0; i < 2; ++i) x[i] += h * xdot[i] + f_true[i] * std::sqrt(h) * noise(rng);
    }
  }
  FilterErrorOptions o;
  o.noise_determinant_tolerance = 1e-6;
  o.max_iterations = 100;
  const EstimationSummary e =
      EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {s}, o);
  for (const IterationRecord& r : e.log) {
    std::printf("iteration %2d  det R %.9e  rel %.3e  halvings %d\n", r.iteration,
                r.noise_determinant, r.relative_change, r.step_halvings);
  }
  ASSERT_TRUE(e.converged()) << e.message;
  ASSERT_EQ(e.parameters.size(), 10u);
  for (int j = 0; j < 10; ++j) {
    const double truth = j < 8 ? kAttasTruth[j] : f_true[j - 8];
    const ParameterEstimate& p = e.parameters[j];
    ASSERT_TRUE(std::isfinite(p.cramer_rao_sigma)) << p.name;
    std::printf("%-4s truth %12.6g estimate %12.6g sigma %10.4g  (%.2f sigma)\n", p.name.c_str(),
                truth, p.value, p.cramer_rao_sigma, (p.value - truth) / p.cramer_rao_sigma);
    EXPECT_LT(std::abs(p.value - truth), 4.0 * p.cramer_rao_sigma)
        << p.name << ": estimate " << p.value << ", truth " << truth;
  }
}

// The exact innovation sensitivities (stage tangents, corrected-state recursion and
// ∂K/∂p) against central differences of the innovations, with R held.
void CheckSensitivities(FilterErrorProblem& problem, const Eigen::VectorXd& p, double tolerance) {
  FilterErrorEvaluation at;
  std::string message;
  ASSERT_TRUE(problem.Evaluate(p, true, &at, &message)) << message;
  const int n = problem.num_variables();
  for (int v = 0; v < n; ++v) {
    const double h = 1e-6 * std::max(std::abs(p[v]), 1e-3);
    Eigen::VectorXd pp = p, pm = p;
    pp[v] += h;
    pm[v] -= h;
    FilterErrorEvaluation ep, em;
    ASSERT_TRUE(problem.Evaluate(pp, false, &ep, &message)) << message;
    ASSERT_TRUE(problem.Evaluate(pm, false, &em, &message)) << message;
    for (size_t s = 0; s < at.innovations.size(); ++s) {
      const Eigen::MatrixXd fd = (ep.innovations[s] - em.innovations[s]) / (2.0 * h);
      const Eigen::Map<const Eigen::VectorXd> fd_column(fd.data(), fd.size());
      const Eigen::VectorXd exact = at.innovation_sensitivities[s].col(v);
      // Rows are (sample, output) in the same order as the column-major innovations.
      const double scale = fd_column.cwiseAbs().maxCoeff();
      ASSERT_GT(scale, 0.0) << problem.labels()[v];
      const double error = (exact - fd_column).cwiseAbs().maxCoeff() / scale;
      EXPECT_LT(error, tolerance) << problem.labels()[v]
                                  << ": max |exact - central| / max |central| = " << error;
    }
  }
}

TEST(FilterError, InnovationSensitivitiesMatchCentralDifferencesLinearModel) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment s = AttasRecord(model, 11, 2e-3);
  for (auto method : {FilterErrorOptions::GainDerivative::kRiccati,
                      FilterErrorOptions::GainDerivative::kCentralDifference}) {
    FilterErrorOptions o;
    o.linearization = FilterErrorOptions::Linearization::kExact;
    o.gain_derivative = method;
    FilterErrorProblem problem(model, AttasStart(), ProcessNoise({0.01, 0.03}, true), {s}, o);
    Eigen::MatrixXd r = Eigen::Vector2d(4e-6, 9e-6).asDiagonal();
    problem.set_innovation_covariance(r);
    CheckSensitivities(problem, problem.start(), 1e-6);
  }
}

// ∂K/∂p from the differentiated Riccati equation against central differences of K.
TEST(FilterError, RiccatiGainDerivativeMatchesCentralDifferences) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment s = AttasRecord(model, 11, 2e-3);
  std::vector<FilterErrorEvaluation> e(2);
  for (int m = 0; m < 2; ++m) {
    FilterErrorOptions o;
    o.linearization = FilterErrorOptions::Linearization::kExact;
    o.gain_derivative = m == 0 ? FilterErrorOptions::GainDerivative::kRiccati
                               : FilterErrorOptions::GainDerivative::kCentralDifference;
    FilterErrorProblem problem(model, AttasStart(), ProcessNoise({0.01, 0.03}, true), {s}, o);
    problem.set_innovation_covariance(Eigen::Vector2d(4e-6, 9e-6).asDiagonal());
    std::string message;
    ASSERT_TRUE(problem.Evaluate(problem.start(), true, &e[m], &message)) << message;
  }
  ASSERT_GT(e[0].gains[0].norm(), 0.0);
  for (size_t v = 0; v < e[0].gain_sensitivities[0].size(); ++v) {
    const Eigen::MatrixXd& a = e[0].gain_sensitivities[0][v];
    const Eigen::MatrixXd& b = e[1].gain_sensitivities[0][v];
    EXPECT_LT((a - b).norm(), 1e-6 * std::max(b.norm(), 1e-12)) << "variable " << v << "\n"
                                                                << a << "\nvs\n"
                                                                << b;
  }
}

// Reference case 1 (README): HFB-320 longitudinal.
Segment Hfb320Segment(const ModelSignature& sig,
                      const std::string& file = kData + "/fvsysid-flt_data/hfb320_1_10.asc") {
  AsciiReadOptions o;
  o.time_column = 1;
  o.columns = {{2, "de", ""}, {4, "Fe", ""},   {5, "V", ""},   {6, "alpha", ""}, {7, "theta", ""},
               {8, "q", ""},  {9, "qdot", ""}, {10, "ax", ""}, {11, "az", ""}};
  const Record r = ReadAsciiRecord(file, o);
  Eigen::VectorXd x0(4);
  x0 << 106.023, 0.111685, 0.104887, -0.00332659;
  Segment s = MakeSegment(r, sig, {"de", "Fe"}, sig.outputs, Eigen::VectorXd(), x0,
                          std::vector<bool>(4, false));
  s.sample_time_s = 0.1;  // FVSysID regenerates the time axis with dt = 0.1 s
  return s;
}

ParameterSet Hfb320Start(const ModelSignature& sig) {
  const double start[11] = {5.67516e-3, 7.72612e-3, 0.674256,  -0.318267, 0.260317, 5.37576,
                            4.98218e-2, 1.89182e-2, -0.498586, -25.8439,  -0.990687};
  ParameterSet p;
  for (int j = 0; j < 11; ++j) p.Add({sig.parameters[j], start[j]});
  return p;
}

TEST(FilterError, InnovationSensitivitiesMatchCentralDifferencesHfb320) {
  REQUIRE_DATA();
  const AutoDiffModel<testing::Hfb320> model(testing::Hfb320::Signature());
  FilterErrorOptions o;
  FilterErrorProblem problem(model, Hfb320Start(model.signature()),
                             ProcessNoise({0.02, 0.002, 0.02, 0.02}, true),
                             {Hfb320Segment(model.signature())}, o);
  Eigen::VectorXd r(7);
  r << 0.01758669, 9.9021e-7, 1.9774e-7, 3.3836e-7, 3.16841e-5, 4.19098e-4, 0.0202031;
  problem.set_innovation_covariance(r.asDiagonal());
  // At the published filter-error estimate (where the gain belongs to this R).
  Eigen::VectorXd p(15);
  p << 0.122688, -0.0644969, 0.320055, -0.0929113, 0.148726, 4.32785, 0.111905, 0.00395154,
      -0.967854, -34.7098, -1.52913, 0.358553, 2.42099e-3, 4.47607e-4, 1.73778e-3;
  CheckSensitivities(problem, p, 1e-5);
}

struct Reference {
  std::vector<std::string> names;
  std::vector<double> value, sigma;
};
const Reference kFilterError = {
    {"CD0", "CDV", "CDa", "CL0", "CLV", "CLa", "Cm0", "CmV", "Cma", "Cmq", "Cmde", "f11", "f22",
     "f33", "f44"},
    {0.122688, -0.0644969, 0.320055, -0.0929113, 0.148726, 4.32785, 0.111905, 0.00395154, -0.967854,
     -34.7098, -1.52913, 0.358553, 2.42099e-3, 4.47607e-4, 1.73778e-3},
    {3.0116e-3, 2.5476e-3, 7.2315e-3, 1.9521e-2, 1.6515e-2, 4.6744e-2, 3.6600e-3, 3.2446e-3,
     1.0858e-2, 0.78633, 1.9412e-2, 1.6837e-2, 7.4349e-5, 4.6632e-5, 9.9789e-5}};
const double kFilterErrorDiagR[7] = {0.01758669, 9.9021e-7,  1.9774e-7, 3.3836e-7,
                                     3.16841e-5, 4.19098e-4, 0.0202031};

double Digits(double a, double b) {
  const double rel = std::abs(a - b) / std::abs(b);
  return rel == 0.0 ? 17.0 : -std::log10(rel);
}

// Runs reference case 1 and prints the agreement table.
// FVSysID's table is the iterate where its det R rule stops (iteration 12); the σ-step
// rule that also holds by default goes on (ReferenceCase1Hfb320DefaultRuleGoesOn).
FilterErrorOptions FvsysidStoppingRule() {
  FilterErrorOptions o;
  o.sigma_step_tolerance = 0.0;
  return o;
}

EstimationSummary RunReferenceCase1(const FilterErrorOptions& options) {
  const AutoDiffModel<testing::Hfb320> model(testing::Hfb320::Signature());
  FilterErrorOptions o = options;
  o.callback = [](const IterationRecord& r) {
    std::printf("iteration %2d  det R %.6e  rel %.3e  halvings %d\n", r.iteration,
                r.noise_determinant, r.relative_change, r.step_halvings);
    return true;
  };
  const EstimationSummary s = EstimateFilterError(model, Hfb320Start(model.signature()),
                                                  ProcessNoise({0.02, 0.002, 0.02, 0.02}, true),
                                                  {Hfb320Segment(model.signature())}, o);
  if (s.parameters.size() != 15u) return s;
  std::printf("%-5s %14s %14s %7s %9s %11s %11s %8s\n", "name", "mlid", "reference", "digits",
              "delta/sig", "sigma", "sigma ref", "ratio");
  for (size_t j = 0; j < 15; ++j) {
    const ParameterEstimate& e = s.parameters[j];
    std::printf("%-5s %14.7g %14.7g %7.2f %9.2e %11.5g %11.5g %8.5f\n", e.name.c_str(), e.value,
                kFilterError.value[j], Digits(e.value, kFilterError.value[j]),
                (e.value - kFilterError.value[j]) / kFilterError.sigma[j], e.cramer_rao_sigma,
                kFilterError.sigma[j], e.cramer_rao_sigma / kFilterError.sigma[j]);
  }
  for (int i = 0; i < 7; ++i) {
    std::printf("R(%d) %.6g  reference %.6g\n", i, s.noise_covariance(i, i), kFilterErrorDiagR[i]);
  }
  std::printf("iterations %d  det R %.6g\n", s.iterations, s.noise_determinant);
  for (const std::string& w : s.warnings) std::printf("warning: %s\n", w.c_str());
  return s;
}

// Scores a run against the table: digits, |Δ|/σ, σ ratio and diag R.
void ScoreReferenceCase1(const EstimationSummary& s, const std::vector<double>& min_digits,
                         double sigma_fraction, double sigma_tolerance, double r_tolerance) {
  ASSERT_TRUE(s.converged()) << s.message;
  ASSERT_EQ(s.parameters.size(), 15u);
  EXPECT_EQ(s.iterations, 12);
  for (size_t j = 0; j < 15; ++j) {
    const ParameterEstimate& e = s.parameters[j];
    EXPECT_EQ(e.name, kFilterError.names[j]);
    EXPECT_GE(Digits(e.value, kFilterError.value[j]), min_digits[j])
        << e.name << ": mlid " << e.value << " vs reference " << kFilterError.value[j];
    EXPECT_LE(std::abs(e.value - kFilterError.value[j]), sigma_fraction * kFilterError.sigma[j])
        << e.name << ": mlid " << e.value << " vs reference " << kFilterError.value[j];
    EXPECT_NEAR(e.cramer_rao_sigma / kFilterError.sigma[j], 1.0, sigma_tolerance)
        << e.name << ": sigma mlid " << e.cramer_rao_sigma << " vs " << kFilterError.sigma[j];
  }
  for (int i = 0; i < 7; ++i) {
    EXPECT_NEAR(s.noise_covariance(i, i) / kFilterErrorDiagR[i], 1.0, r_tolerance)
        << "R(" << i << ")";
  }
  // The KC ≤ 1 constraint holds at the solution (the estimator warns otherwise).
  for (const std::string& w : s.warnings) {
    EXPECT_EQ(w.find("diag(KC)"), std::string::npos) << w;
  }
}

// Exact sensitivities (the default): the 12th iterate lies within 0.005 σ of the
// table, 3.7 to 5.4 digits (CmV, whose value is 1.2 σ, 2.5 digits); σ within 0.7 %.
// FVSysID's forward-difference path stops at a slightly different 12th iterate.
TEST(FilterError, ReferenceCase1Hfb320) {
  REQUIRE_DATA();
  const EstimationSummary s = RunReferenceCase1(FvsysidStoppingRule());
  ScoreReferenceCase1(s,
                      {3.8, 3.6, 4.2, 3.9, 4.6, 4.8, 3.7, 2.4, 4.5, 4.2, 4.9, 5.2, 4.7, 4.4, 4.5},
                      0.006, 0.008, 2e-3);
}

// Issue 10: on this case FVSysID's det R rule stops at iteration 12 while the
// parameters still creep (R relaxes slowly); by default the run goes on until a step
// moves every parameter by less than 0.01 σ, and ends nearer a run with det R settled
// to 1e-9 than FVSysID's stop does (measured and printed).
TEST(FilterError, ReferenceCase1Hfb320DefaultRuleGoesOn) {
  REQUIRE_DATA();
  const EstimationSummary by_default = RunReferenceCase1(FilterErrorOptions());
  const EstimationSummary fvsysid = RunReferenceCase1(FvsysidStoppingRule());
  FilterErrorOptions tight;
  tight.noise_determinant_tolerance = 1e-9;
  tight.sigma_step_tolerance = 1e-4;
  tight.max_iterations = 200;
  const EstimationSummary full = RunReferenceCase1(tight);
  ASSERT_TRUE(by_default.converged()) << by_default.message;
  ASSERT_TRUE(full.converged()) << full.message;
  ASSERT_EQ(by_default.parameters.size(), 15u);
  EXPECT_EQ(by_default.message,
            "relative change of det R below tolerance, and every step below 0.01 σ");
  EXPECT_GT(by_default.iterations, fvsysid.iterations);
  double d_default = 0.0, d_fvsysid = 0.0;
  for (size_t j = 0; j < 15; ++j) {
    const double sigma = full.parameters[j].cramer_rao_sigma;
    d_default = std::max(
        d_default, std::abs(by_default.parameters[j].value - full.parameters[j].value) / sigma);
    d_fvsysid = std::max(d_fvsysid,
                         std::abs(fvsysid.parameters[j].value - full.parameters[j].value) / sigma);
  }
  std::printf(
      "from det R settled to 1e-9 (%d iterations): default rule %.3f σ after %d "
      "iterations, FVSysID's rule %.3f σ after %d\n",
      full.iterations, d_default, by_default.iterations, d_fvsysid, fvsysid.iterations);
  EXPECT_LT(d_default, 0.5 * d_fvsysid);
}

// The KC ≤ 1 constraint is active in every iteration of this case (on one state, α):
// without it the iterates leave the published path by several σ.
TEST(FilterError, ReferenceCase1Hfb320NeedsKcConstraint) {
  REQUIRE_DATA();
  FilterErrorOptions o;
  o.constrain_gain = false;
  const EstimationSummary s = RunReferenceCase1(o);
  ASSERT_EQ(s.parameters.size(), 15u);
  double worst = 0.0;
  for (size_t j = 0; j < 15; ++j) {
    worst = std::max(
        worst, std::abs(s.parameters[j].value - kFilterError.value[j]) / kFilterError.sigma[j]);
  }
  std::printf("without the KC constraint: max |delta| / sigma = %.3g\n", worst);
  // Measured: 8.4 σ (f22), and diag(KC) of alpha ends at 1.37, which the summary flags.
  EXPECT_GT(worst, 1.0);
  bool flagged = false;
  for (const std::string& w : s.warnings)
    flagged |= w.find("diag(KC) of state 'alpha'") != std::string::npos;
  EXPECT_TRUE(flagged);
}

// Run on past FVSysID's stopping rule: how far the published 12th iterate is from the
// converged filter-error estimate.
TEST(FilterError, ReferenceCase1Hfb320FullyConverged) {
  REQUIRE_DATA();
  FilterErrorOptions o;
  o.noise_determinant_tolerance = 1e-10;
  o.max_iterations = 200;
  const EstimationSummary s = RunReferenceCase1(o);
  ASSERT_EQ(s.parameters.size(), 15u);
  double worst = 0.0;
  for (size_t j = 0; j < 15; ++j) {
    worst = std::max(
        worst, std::abs(s.parameters[j].value - kFilterError.value[j]) / kFilterError.sigma[j]);
  }
  std::printf("fully converged: max |delta| / sigma = %.3g after %d iterations\n", worst,
              s.iterations);
  // Measured: converged after 51 iterations, 0.14 σ from the table (Cmq): the published
  // values are ml_fem2's 12th iterate, not the minimum (R and F relax slowly).
  EXPECT_TRUE(s.converged()) << s.message;
  EXPECT_LT(worst, 0.16);
  EXPECT_GT(worst, 0.05);
}

// Half a unit in the last of the six significant digits the table prints.
double TableRounding(double v) {
  return 0.5 * std::pow(10.0, std::floor(std::log10(std::abs(v))) - 5.0);
}

// FVSysID's own route: forward-difference sensitivities with perturbed gains and σ from
// the last step's information. Every estimate then equals the table to the digits it
// prints (|Δ| within half a unit of the 6th significant digit, 5.4 to 9.9 digits) and
// σ to 1e-4.
TEST(FilterError, ReferenceCase1Hfb320ForwardDifferences) {
  REQUIRE_DATA();
  FilterErrorOptions o = FvsysidStoppingRule();
  o.sensitivities = FilterErrorOptions::Sensitivities::kForwardDifference;
  o.covariance_point = FilterErrorOptions::CovariancePoint::kLastStep;
  const EstimationSummary s = RunReferenceCase1(o);
  ScoreReferenceCase1(s, std::vector<double>(15, 5.3), 2e-4, 1e-4, 1.2e-3);
  for (size_t j = 0; j < 15 && s.parameters.size() == 15; ++j) {
    EXPECT_LE(std::abs(s.parameters[j].value - kFilterError.value[j]),
              TableRounding(kFilterError.value[j]))
        << kFilterError.names[j] << ": mlid " << s.parameters[j].value;
  }
}

// ../shared/data/repro/hfb320_process_noise_crash.asc: the HFB-320 flown at the published
// estimates with process and measurement noise, same columns, run through the shipped
// example case (examples/hfb320/estimate_filter_error.toml, text model) with the record
// swapped. The ml_fem2 configuration crashed on it: no trial of step 4 lowers det R, the
// retry with R set to R̂ of iteration 3's point diverges at sample 7, and that failed
// evaluation's zero information matrix was inverted (a 0 × 0 eigen-decomposition). The
// run must end at iteration 3's point, say so, and keep its σ.
TEST(FilterError, DivergingRetryEndsAtTheLastFullyEvaluatedPoint) {
  REQUIRE_DATA();
  std::ifstream in(std::string(MLID_SOURCE_DIR) + "/examples/hfb320/estimate_filter_error.toml");
  std::stringstream text;
  text << in.rdbuf();
  std::string c = text.str();
  auto swap = [&](const std::string& from, const std::string& to) {
    const size_t at = c.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    c.replace(at, from.size(), to);
  };
  swap("${MLID_SHARED_DATA}/fvsysid-flt_data/hfb320_1_10.asc",
       kData + "/../repro/hfb320_process_noise_crash.asc");
  swap("\"../models/hfb320.toml\"",
       "\"" + std::string(MLID_SOURCE_DIR) + "/examples/models/hfb320.toml\"");
  const std::string dir = testing_files::TestDirectory("filter_error_test");
  testing_files::WriteText(dir + "/case.toml", c);
  const CaseDefinition cd = LoadCaseFile(dir + "/case.toml");
  const EstimationSummary s = EstimateFilterError(
      *cd.estimation_model, cd.parameters, cd.process_noise, cd.segments, cd.filter_error_options);
  EXPECT_FALSE(s.converged());
  EXPECT_EQ(s.termination, TerminationType::kNumericalFailure) << s.message;
  EXPECT_NE(s.message.find("no trial of step 4 was accepted"), std::string::npos) << s.message;
  EXPECT_NE(s.message.find("sample 7"), std::string::npos) << s.message;
  EXPECT_EQ(s.iterations, 3);
  ASSERT_EQ(s.log.size(), 4u);
  ASSERT_EQ(s.parameters.size(), 15u);
  EXPECT_DOUBLE_EQ(s.final_cost, s.log.back().cost);
  ASSERT_EQ(s.information.rows(), 15);
  EXPECT_EQ(s.information_rank, 14);  // f11 sits at its bound 0 and has no information
  for (const ParameterEstimate& e : s.parameters) {
    EXPECT_TRUE(std::isfinite(e.value)) << e.name;
    if (e.name != "f11") {
      EXPECT_GT(e.cramer_rao_sigma, 0.0) << e.name;
    }
  }
}

// The exact route with σ from the last step: σ within 1e-4 of the table, so the 0.7 %
// of the default test is the one-step difference between the two conventions.
TEST(FilterError, ReferenceCase1Hfb320SigmaAtLastStep) {
  REQUIRE_DATA();
  FilterErrorOptions o = FvsysidStoppingRule();
  o.covariance_point = FilterErrorOptions::CovariancePoint::kLastStep;
  const EstimationSummary s = RunReferenceCase1(o);
  ScoreReferenceCase1(s,
                      {3.8, 3.6, 4.2, 3.9, 4.6, 4.8, 3.7, 2.4, 4.5, 4.2, 4.9, 5.2, 4.7, 4.4, 4.5},
                      0.006, 1e-4, 2e-3);
}

// ---------------------------------------------------------------------------------------
// Time-varying filter (FilterErrorOptions::Filter::kExtended)
// ---------------------------------------------------------------------------------------

FilterErrorOptions ExtendedOptions() {
  FilterErrorOptions o;
  o.filter = FilterErrorOptions::Filter::kExtended;
  return o;
}

// Exact ∂ν/∂p, ∂B/∂p and gradient against central differences of whole filter runs.
void CheckExtendedSensitivities(ExtendedFilterErrorProblem& problem, const Eigen::VectorXd& p,
                                double tolerance) {
  ExtendedFilterErrorEvaluation at;
  std::string message;
  ASSERT_TRUE(problem.Evaluate(p, true, &at, &message, true)) << message;
  const int n = problem.num_variables();
  for (int v = 0; v < n; ++v) {
    const double h = 1e-5 * std::max(std::abs(p[v]), 1e-3);
    Eigen::VectorXd pp = p, pm = p;
    pp[v] += h;
    pm[v] -= h;
    ExtendedFilterErrorEvaluation ep, em;
    ASSERT_TRUE(problem.Evaluate(pp, false, &ep, &message)) << message;
    ASSERT_TRUE(problem.Evaluate(pm, false, &em, &message)) << message;
    const double dcost = (ep.cost - em.cost) / (2.0 * h);
    EXPECT_NEAR(at.gradient[v], dcost, tolerance * std::max(std::abs(dcost), 1.0))
        << problem.labels()[v];
    for (size_t s = 0; s < at.innovations.size(); ++s) {
      const Eigen::MatrixXd fd = (ep.innovations[s] - em.innovations[s]) / (2.0 * h);
      const Eigen::Map<const Eigen::VectorXd> fd_column(fd.data(), fd.size());
      const Eigen::VectorXd exact = at.innovation_sensitivities[s].col(v);
      const double scale = std::max(fd_column.cwiseAbs().maxCoeff(), 1e-300);
      const double error = (exact - fd_column).cwiseAbs().maxCoeff() / scale;
      EXPECT_LT(error, tolerance) << problem.labels()[v]
                                  << ": innovations, max |exact - central| / "
                                  << "max |central| = " << error;
      double worst = 0.0, size = 0.0;
      for (size_t k = 0; k < at.innovation_covariances[s].size(); ++k) {
        const Eigen::MatrixXd fdb =
            (ep.innovation_covariances[s][k] - em.innovation_covariances[s][k]) / (2.0 * h);
        const Eigen::MatrixXd& db = at.covariance_sensitivities[s][k * n + v];
        worst = std::max(worst, (db - fdb).cwiseAbs().maxCoeff());
        size = std::max(size, fdb.cwiseAbs().maxCoeff());
      }
      EXPECT_LE(worst, tolerance * std::max(size, 1e-300))
          << problem.labels()[v] << ": innovation covariance, max |exact - central| = " << worst
          << " of max |central| = " << size;
    }
  }
}

TEST(FilterErrorExtended, SensitivitiesMatchCentralDifferencesLinearModel) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasRecord(model, 11, 2e-3);
  s.initial_state_free = {true, false};
  FilterErrorOptions o = ExtendedOptions();
  o.extended.measurement_noise_sigma = {2e-3, 3e-3};
  o.extended.initial_covariance = Eigen::Vector2d(1e-6, 4e-6).asDiagonal();
  ExtendedFilterErrorProblem problem(model, AttasStart(), ProcessNoise({0.01, 0.03}, true), {s}, o);
  ASSERT_EQ(problem.num_variables(), 8 + 2 + 2 + 1);
  EXPECT_EQ(problem.labels()[10], "ln_sigma[alpha]");
  EXPECT_EQ(problem.labels()[12], "x0[attas-synthetic].alpha");
  CheckExtendedSensitivities(problem, problem.start(), 1e-6);
}

TEST(FilterErrorExtended, SensitivitiesMatchCentralDifferencesHfb320) {
  REQUIRE_DATA();
  const AutoDiffModel<testing::Hfb320> model(testing::Hfb320::Signature());
  FilterErrorOptions o = ExtendedOptions();
  o.extended.measurement_noise_sigma = {0.13, 1e-3, 4e-4, 5e-4, 5e-3, 2e-2, 0.14};
  ParameterSet theta = Hfb320Start(model.signature());
  for (int j = 0; j < 11; ++j) theta[j].value = kFilterError.value[j];
  ExtendedFilterErrorProblem problem(model, theta,
                                     ProcessNoise({0.36, 2.4e-3, 4.5e-4, 1.7e-3}, true),
                                     {Hfb320Segment(model.signature())}, o);
  CheckExtendedSensitivities(problem, problem.start(), 1e-5);
}

// Reference case 1 with the time-varying EKF: every estimate within 0.3 σ of the table.
EstimationSummary RunReferenceCase1Extended(const Model& model, FilterErrorOptions o) {
  o.extended.optimizer.callback = [](const IterationRecord& r) {
    std::printf("iteration %2d  cost %.8g  halvings %d  lambda %.2g  decrement %.3g\n", r.iteration,
                r.cost, r.step_halvings, r.lm_lambda, r.newton_decrement);
    return true;
  };
  const EstimationSummary s = EstimateFilterError(model, Hfb320Start(model.signature()),
                                                  ProcessNoise({0.02, 0.002, 0.02, 0.02}, true),
                                                  {Hfb320Segment(model.signature())}, o);
  std::printf("%s\n", s.BriefReport().c_str());
  if (s.parameters.size() < 15u) return s;
  std::printf("%-16s %14s %14s %9s %11s %11s %8s\n", "name", "mlid", "reference", "delta/sig",
              "sigma", "sigma ref", "ratio");
  for (size_t j = 0; j < s.parameters.size(); ++j) {
    const ParameterEstimate& e = s.parameters[j];
    if (j < 15) {
      std::printf("%-16s %14.7g %14.7g %9.3f %11.5g %11.5g %8.4f\n", e.name.c_str(), e.value,
                  kFilterError.value[j], (e.value - kFilterError.value[j]) / kFilterError.sigma[j],
                  e.cramer_rao_sigma, kFilterError.sigma[j],
                  e.cramer_rao_sigma / kFilterError.sigma[j]);
    } else {
      std::printf("%-16s %14.7g %14s %9s %11.5g   R = %.5g\n", e.name.c_str(), e.value, "", "",
                  e.cramer_rao_sigma, std::exp(2.0 * e.value));
    }
  }
  for (const std::string& w : s.warnings) std::printf("warning: %s\n", w.c_str());
  return s;
}

// Reference case 1 with the time-varying EKF (R estimated as ln σ, P_0 = 0), with the
// C++ model and with the text model examples/models/hfb320.toml, which must agree. The
// table is ml_fem2's steady-state answer with its KC ≤ 1 constraint active on α; the
// EKF likelihood is a different function of (θ, F), and on this record it has at least
// two local minima. Measured: from the published start values Gauss-Newton converges
// (21 iterations) to J = −18879.21 with R_α → 1e-8, where the drag derivatives agree
// with the table within 0.17 σ but C_mq = −43.7 lies 11.4 σ off; the table itself
// (θ, F held, R re-estimated) scores J = −18916.19, lower, and started there the EKF
// estimator converges to J = −18983.60 with C_mq = −25.7 (11.5 σ the other way, close
// to the output-error answer). The 0.3 σ agreement asked of the EKF does not hold on
// either minimum; the test pins down these facts about the likelihood.
TEST(FilterErrorExtended, ReferenceCase1Hfb320) {
  REQUIRE_DATA();
  const AutoDiffModel<testing::Hfb320> model(testing::Hfb320::Signature());
  const EstimationSummary s = RunReferenceCase1Extended(model, ExtendedOptions());
  ASSERT_TRUE(s.converged()) << s.message;
  ASSERT_EQ(s.parameters.size(), 22u);
  double worst = 0.0;
  for (size_t j = 0; j < 15; ++j) {
    const double d =
        std::abs(s.parameters[j].value - kFilterError.value[j]) / kFilterError.sigma[j];
    worst = std::max(worst, d);
    if (j < 3) {
      EXPECT_LE(d, 0.3) << s.parameters[j].name << ": " << s.parameters[j].value;
    }
    if (j >= 11) {
      EXPECT_GE(s.parameters[j].value, 0.0) << s.parameters[j].name;
    }
  }
  std::printf("EKF from the published start: max |delta| / sigma = %.3g\n", worst);
  EXPECT_GT(worst, 5.0);  // a local minimum away from the table (C_mq)

  // θ and F held at the table, R estimated: the EKF's cost there.
  ParameterSet theta = Hfb320Start(model.signature());
  for (int j = 0; j < 11; ++j) {
    theta[j].value = kFilterError.value[j];
    theta[j].free = false;
  }
  const std::vector<double> f_table(kFilterError.value.begin() + 11, kFilterError.value.end());
  const EstimationSummary at_table =
      EstimateFilterError(model, theta, ProcessNoise(f_table, false),
                          {Hfb320Segment(model.signature())}, ExtendedOptions());
  ASSERT_TRUE(at_table.converged()) << at_table.message;
  // Everything free again, from the table's values.
  for (int j = 0; j < 11; ++j) theta[j].free = true;
  FilterErrorOptions from_table_options = ExtendedOptions();
  for (int i = 0; i < 7; ++i) {
    from_table_options.extended.measurement_noise_sigma.push_back(
        std::exp(at_table.parameters[15 + i].value));
  }
  const EstimationSummary from_table =
      EstimateFilterError(model, theta, ProcessNoise(f_table, true),
                          {Hfb320Segment(model.signature())}, from_table_options);
  ASSERT_TRUE(from_table.converged()) << from_table.message;
  std::printf(
      "EKF cost: from the published start %.4f, at the table %.4f, from the table %.4f "
      "(Cmq %.4g)\n",
      s.final_cost, at_table.final_cost, from_table.final_cost, from_table.parameters[9].value);
  EXPECT_LT(at_table.final_cost, s.final_cost);
  EXPECT_LT(from_table.final_cost, at_table.final_cost);
  EXPECT_GT(std::abs(from_table.parameters[9].value - kFilterError.value[9]),
            5.0 * kFilterError.sigma[9]);

  // The text model gives the same run.
  const ModelDefinition text =
      LoadModelFile(std::string(MLID_SOURCE_DIR) + "/examples/models/hfb320.toml");
  Segment seg = Hfb320Segment(model.signature());
  seg.constants = text.constants;
  FilterErrorOptions o = ExtendedOptions();
  const EstimationSummary t =
      EstimateFilterError(*text.model, Hfb320Start(text.model->signature()),
                          ProcessNoise({0.02, 0.002, 0.02, 0.02}, true), {seg}, o);
  ASSERT_TRUE(t.converged()) << t.message;
  ASSERT_EQ(t.parameters.size(), 22u);
  EXPECT_EQ(t.iterations, s.iterations);
  for (size_t j = 0; j < 22; ++j) {
    EXPECT_NEAR(t.parameters[j].value, s.parameters[j].value,
                1e-4 * s.parameters[j].cramer_rao_sigma)
        << s.parameters[j].name;
    EXPECT_NEAR(t.parameters[j].cramer_rao_sigma / s.parameters[j].cramer_rao_sigma, 1.0, 1e-4)
        << s.parameters[j].name;
  }
}

// Reference case 1 with the EKF in the configuration consistent with ml_fem2's model
// (SCIDNT's "measurement noise given"): R held at the steady-state solution's measurement
// noise R_meas = diag((I − C K) B), with B the published innovation covariance and K, C
// the steady-state gain and linearisation at the published estimate; θ and F free from
// the published start. Optionally P_0 = the steady-state predicted covariance
// P = K B C (CᵀC)⁻¹ (from K = P Cᵀ B⁻¹).
struct GivenNoise {
  std::vector<double> sigma;
  Eigen::MatrixXd p0;
};

GivenNoise SteadyStateMeasurementNoise(const Model& model) {
  ParameterSet theta = Hfb320Start(model.signature());
  for (int j = 0; j < 11; ++j) theta[j].value = kFilterError.value[j];
  const std::vector<double> f_table(kFilterError.value.begin() + 11, kFilterError.value.end());
  FilterErrorProblem problem(model, theta, ProcessNoise(f_table, true),
                             {Hfb320Segment(model.signature())}, FilterErrorOptions());
  const Eigen::MatrixXd b = Eigen::Map<const Eigen::VectorXd>(kFilterErrorDiagR, 7).asDiagonal();
  problem.set_innovation_covariance(b);
  FilterErrorEvaluation e;
  std::string message;
  const Eigen::VectorXd p = Eigen::Map<const Eigen::VectorXd>(kFilterError.value.data(), 15);
  GivenNoise out;
  EXPECT_TRUE(problem.Evaluate(p, false, &e, &message)) << message;
  if (e.gains.empty()) return out;
  const Eigen::MatrixXd& k = e.gains[0];
  const Eigen::MatrixXd& c = e.output_matrices[0];
  const Eigen::MatrixXd r_meas = (Eigen::MatrixXd::Identity(7, 7) - c * k) * b;
  for (int i = 0; i < 7; ++i) {
    std::printf("R_meas(%d) = %.6g  (B %.6g, (CK)_ii %.4f)\n", i, r_meas(i, i), b(i, i),
                (c * k)(i, i));
    out.sigma.push_back(std::sqrt(r_meas(i, i)));
  }
  const Eigen::MatrixXd pp = k * b * c * (c.transpose() * c).inverse();
  out.p0 = 0.5 * (pp + pp.transpose());
  std::printf("diag(KC) = %s\n",
              [&] {
                std::string t;
                for (int i = 0; i < 4; ++i) t += std::to_string((k * c)(i, i)) + " ";
                return t;
              }()
                  .c_str());
  return out;
}

double WorstOfTable(const EstimationSummary& s) {
  double worst = 0.0;
  for (size_t j = 0; j < 15 && j < s.parameters.size(); ++j) {
    worst = std::max(
        worst, std::abs(s.parameters[j].value - kFilterError.value[j]) / kFilterError.sigma[j]);
  }
  return worst;
}

// Measured: R_meas = (2.85e-3, 5.02e-7, 1.30e-7, 4.30e-8, 2.60e-5, 3.40e-4, 1.67e-2),
// 16 % to 87 % of B. Gauss-Newton converges in 12 iterations to J = −18873.94; the drag
// derivatives lie within 0.23 σ of the table, the lift derivatives within 0.45 σ and the
// f_ii within 0.91 σ, but the pitching-moment derivatives are 0.7 to 3.06 σ off (C_mq
// −37.11 against −34.71), so the 0.3 σ asked of the EKF does not hold in this
// configuration either. P_0 = P_ss moves no estimate by more than 0.015 σ (13 iterations,
// J = −18871.47). The assertions pin these figures; they are not a tolerance to loosen.
TEST(FilterErrorExtended, ReferenceCase1Hfb320WithMeasurementNoiseGiven) {
  REQUIRE_DATA();
  const AutoDiffModel<testing::Hfb320> model(testing::Hfb320::Signature());
  const GivenNoise given = SteadyStateMeasurementNoise(model);
  ASSERT_EQ(given.sigma.size(), 7u);
  for (int i = 0; i < 7; ++i) {
    ASSERT_TRUE(given.sigma[i] > 0.0) << "R_meas(" << i << ")";
    EXPECT_LT(given.sigma[i] * given.sigma[i], kFilterErrorDiagR[i]) << "R_meas(" << i << ")";
  }
  FilterErrorOptions o = ExtendedOptions();
  o.extended.measurement_noise_sigma = given.sigma;
  o.extended.measurement_noise_free.assign(7, false);
  const EstimationSummary s = RunReferenceCase1Extended(model, o);
  ASSERT_TRUE(s.converged()) << s.message;
  ASSERT_EQ(s.parameters.size(), 22u);
  EXPECT_NE(s.FullReport().find("measurement-noise covariance R"), std::string::npos);
  EXPECT_EQ(s.noise_covariance_source, NoiseCovarianceSource::kEstimatedLogSigma);
  EXPECT_EQ(s.information_size, 15);
  int worst_index = -1;
  double worst = 0.0;
  for (int j = 0; j < 15; ++j) {
    const double d =
        std::abs(s.parameters[j].value - kFilterError.value[j]) / kFilterError.sigma[j];
    if (d > worst) {
      worst = d;
      worst_index = j;
    }
    if (j < 3) {
      EXPECT_LE(d, 0.3) << s.parameters[j].name;  // C_D: 0.16 to 0.23
    }
    if (j < 6) {
      EXPECT_LE(d, 0.5) << s.parameters[j].name;  // C_L: 0.32 to 0.45
    }
    if (j >= 11) {
      EXPECT_LE(d, 1.0) << s.parameters[j].name;  // f_ii: 0.28 to 0.91
    }
  }
  for (int i = 0; i < 7; ++i) {
    EXPECT_NEAR(std::exp(s.parameters[15 + i].value) / given.sigma[i], 1.0, 1e-14);  // held
  }
  std::printf("EKF, R given, P0 = 0: max |delta| / sigma = %.3g (%s), J = %.4f, %d iterations\n",
              worst, s.parameters[worst_index].name.c_str(), s.final_cost, s.iterations);
  EXPECT_EQ(worst_index, 9);  // C_mq
  EXPECT_GT(worst, 2.5);
  EXPECT_LT(worst, 3.5);

  o.extended.initial_covariance = given.p0;
  const EstimationSummary s2 = RunReferenceCase1Extended(model, o);
  ASSERT_TRUE(s2.converged()) << s2.message;
  ASSERT_EQ(s2.parameters.size(), 22u);
  std::printf("EKF, R given, P0 = P_ss: max |delta| / sigma = %.3g, J = %.4f, %d iterations\n",
              WorstOfTable(s2), s2.final_cost, s2.iterations);
  for (int j = 0; j < 15; ++j) {
    EXPECT_LE(std::abs(s2.parameters[j].value - s.parameters[j].value),
              0.05 * kFilterError.sigma[j])
        << s.parameters[j].name;
  }
}

// With F = 0 held (and P_0 = 0) the EKF has K = 0 and B = R: the filter-error method is
// output error with R estimated, and both fully converged land on the same estimates, σ
// and R.
// Also the exact steady-state filter's limit: F = 0 gives P = 0 and K = 0.
void ExpectZeroProcessNoiseIsOutputError(FilterErrorOptions::Filter filter) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment s = AttasRecord(model, 7, 0.0);
  OutputErrorOptions oe_options;
  oe_options.optimizer.noise_determinant_tolerance = 0.0;
  oe_options.optimizer.newton_decrement_tolerance = 1e-14;
  oe_options.coloured_residual_correction = false;
  const EstimationSummary oe = EstimateOutputError(model, AttasStart(), {s}, oe_options);
  ASSERT_TRUE(oe.converged()) << oe.message;

  FilterErrorOptions o;
  o.filter = filter;
  o.extended.optimizer.newton_decrement_tolerance = 1e-14;
  const EstimationSummary fe =
      EstimateFilterError(model, AttasStart(), ProcessNoise({0.0, 0.0}, false), {s}, o);
  ASSERT_TRUE(fe.converged()) << fe.message;
  EXPECT_EQ(fe.method, EstimationKind::kFilterError);
  ASSERT_EQ(fe.parameters.size(), 12u);
  EXPECT_EQ(fe.free_labels.size(), 10u);
  for (int j = 0; j < 8; ++j) {
    EXPECT_NEAR(fe.parameters[j].value, oe.parameters[j].value,
                1e-6 * oe.parameters[j].cramer_rao_sigma)
        << oe.parameters[j].name;
    EXPECT_NEAR(fe.parameters[j].cramer_rao_sigma / oe.parameters[j].cramer_rao_sigma, 1.0, 1e-6)
        << oe.parameters[j].name;
  }
  for (int i = 0; i < 2; ++i) {
    // ln σ_i to 3e-8 (1e-6 of its σ): the two optimisers stop at different round-off.
    EXPECT_NEAR(fe.noise_covariance(i, i) / oe.noise_covariance(i, i), 1.0, 1e-6);
    // σ of ln σ_i for N samples: 1 / √(2N).
    EXPECT_NEAR(fe.parameters[10 + i].cramer_rao_sigma, 1.0 / std::sqrt(2.0 * s.num_samples()),
                1e-9);
  }
}

TEST(FilterErrorExtended, ZeroProcessNoiseIsOutputError) {
  ExpectZeroProcessNoiseIsOutputError(FilterErrorOptions::Filter::kExtended);
}

// R given and held, P_0 given: the path of ReferenceCase1Hfb320WithMeasurementNoiseGiven on
// a record that costs a hundredth of it (that test is left out of the sanitizer job).
TEST(FilterErrorExtended, MeasurementNoiseGivenAndHeld) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment s = AttasRecord(model, 11, 2e-3);
  FilterErrorOptions o = ExtendedOptions();
  o.extended.measurement_noise_sigma = {1.5e-3, 2.5e-3};
  o.extended.measurement_noise_free.assign(2, false);
  o.extended.initial_covariance = Eigen::Vector2d(1e-6, 4e-6).asDiagonal();
  const EstimationSummary e =
      EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {s}, o);
  ASSERT_TRUE(e.converged()) << e.message;
  ASSERT_EQ(e.parameters.size(), 8u + 2u + 2u);
  EXPECT_EQ(e.information_size, 10);
  EXPECT_NE(e.FullReport().find("measurement-noise covariance R"), std::string::npos);
  for (int i = 0; i < 2; ++i) {
    EXPECT_NEAR(std::exp(e.parameters[10 + i].value) / o.extended.measurement_noise_sigma[i], 1.0,
                1e-14);  // held
  }
  for (int j = 0; j < 8; ++j) {
    EXPECT_LT(std::abs(e.parameters[j].value - kAttasTruth[j]),
              5.0 * e.parameters[j].cramer_rao_sigma)
        << e.parameters[j].name;
  }
}

// Known truth, two segments: records simulated with process noise (Euler-Maruyama on 20
// sub-steps) and measurement noise, the second with a free initial state that starts off
// its true value. Every estimate (θ, F, ln σ, x0) must lie within 4 of its own
// Cramér-Rao σ of the truth.
TEST(FilterErrorExtended, RecoversTruthOnTwoSegmentsWithFreeInitialState) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const testing::AttasShortPeriod functor;
  const double f_true[2] = {0.004, 0.015};
  const double sigma_true[2] = {1.5e-3, 2.5e-3};
  std::vector<Segment> segments;
  std::mt19937 rng(2024);
  std::normal_distribution<double> noise(0.0, 1.0);
  for (int seg = 0; seg < 2; ++seg) {
    Segment s = AttasRecord(model, 3 + seg, 0.0);
    s.name = "run" + std::to_string(seg + 1);
    if (seg == 1) s.initial_state = Eigen::Vector2d(0.08, 0.01);
    const int sub = 20;
    const double h = s.sample_time_s / sub;
    Eigen::Vector2d x = s.initial_state;
    for (int k = 0; k < s.num_samples(); ++k) {
      for (int i = 0; i < 2; ++i) s.measurements(i, k) = x[i] + sigma_true[i] * noise(rng);
      if (k + 1 == s.num_samples()) break;
      for (int j = 0; j < sub; ++j) {
        const double frac = (j + 0.5) / sub;
        const double u = (1.0 - frac) * s.inputs(0, k) + frac * s.inputs(0, k + 1);
        double xdot[2];
        functor.Dynamics(0.0, x.data(), &u, kAttasTruth, nullptr, xdot);
        for (int i = 0; i < 2; ++i) x[i] += h * xdot[i] + f_true[i] * std::sqrt(h) * noise(rng);
      }
    }
    if (seg == 1) {
      s.initial_state = Eigen::Vector2d(0.07, 0.0);  // the start value, off the truth
      s.initial_state_free = {true, true};
    }
    segments.push_back(s);
  }
  FilterErrorOptions o = ExtendedOptions();
  const EstimationSummary e =
      EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), segments, o);
  std::printf("%s\n", e.BriefReport().c_str());
  ASSERT_TRUE(e.converged()) << e.message;
  ASSERT_EQ(e.parameters.size(), 12u);
  ASSERT_EQ(e.free_labels.size(), 14u);
  EXPECT_EQ(e.free_labels[12], "x0[run2].alpha");
  auto check = [](const ParameterEstimate& p, double truth) {
    ASSERT_TRUE(std::isfinite(p.cramer_rao_sigma)) << p.label();
    std::printf("%-18s truth %12.6g estimate %12.6g sigma %10.4g  (%.2f sigma)\n",
                p.label().c_str(), truth, p.value, p.cramer_rao_sigma,
                (p.value - truth) / p.cramer_rao_sigma);
    EXPECT_LT(std::abs(p.value - truth), 4.0 * p.cramer_rao_sigma)
        << p.label() << ": estimate " << p.value << ", truth " << truth;
  };
  for (int j = 0; j < 8; ++j) check(e.parameters[j], kAttasTruth[j]);
  for (int i = 0; i < 2; ++i) check(e.parameters[8 + i], f_true[i]);
  for (int i = 0; i < 2; ++i) check(e.parameters[10 + i], std::log(sigma_true[i]));
  ASSERT_EQ(e.initial_states.size(), 4u);
  EXPECT_FALSE(e.initial_states[0].free);
  check(e.initial_states[2], 0.08);
  check(e.initial_states[3], 0.01);
  EXPECT_NEAR(e.noise_covariance(1, 1), std::exp(2.0 * e.parameters[11].value), 1e-18);
}

// Bounds and priors go through the shared optimiser: a bound that cuts the optimum
// holds its variable there (no σ reported); a tight prior pulls the estimate to it.
TEST(FilterErrorExtended, BoundsAndPriors) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment s = AttasRecord(model, 11, 2e-3);
  FilterErrorOptions o = ExtendedOptions();
  ParameterSet theta = AttasStart();
  theta[6].upper = -2.2;  // Mq, whose estimate lies near -2.0
  theta[6].value = -2.3;
  GaussianPrior prior;
  prior.names = {"Ma"};
  prior.mean = Eigen::VectorXd::Constant(1, -4.5);
  prior.covariance = Eigen::MatrixXd::Constant(1, 1, 1e-8);
  theta.AddPrior(prior);
  const EstimationSummary e =
      EstimateFilterError(model, theta, ProcessNoise({0.01, 0.01}, true), {s}, o);
  ASSERT_TRUE(e.converged()) << e.message;
  EXPECT_EQ(e.parameters[6].value, -2.2);
  EXPECT_TRUE(e.parameters[6].at_bound);
  EXPECT_TRUE(std::isnan(e.parameters[6].cramer_rao_sigma));
  EXPECT_NEAR(e.parameters[5].value, -4.5, 1e-3);
  EXPECT_LT(e.parameters[5].cramer_rao_sigma, 1.01e-4);
}

// A filter that diverges at the start values ends the run with a status and a message
// naming the segment, the time and the channel, never a crash.
TEST(FilterErrorExtended, DivergenceIsReported) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasRecord(model, 11, 0.0);
  for (int k = 200; k < s.num_samples(); ++k) s.measurements(1, k) += 50.0;
  FilterErrorOptions o = ExtendedOptions();
  o.extended.measurement_noise_sigma = {1.5e-3, 2.5e-3};
  const EstimationSummary e =
      EstimateFilterError(model, AttasStart(), ProcessNoise({1e-5, 1e-5}, true), {s}, o);
  EXPECT_EQ(e.termination, TerminationType::kModelFailure);
  EXPECT_NE(e.message.find("diverged"), std::string::npos) << e.message;
  EXPECT_NE(e.message.find("channel 'q'"), std::string::npos) << e.message;
  EXPECT_NE(e.message.find("t = 8.16 s"), std::string::npos) << e.message;
}

TEST(FilterErrorExtended, OptionsRejectNonsense) {
  FilterErrorOptions o = ExtendedOptions();
  std::string error;
  EXPECT_TRUE(o.IsValid(&error));
  o.extended.curvature_step = 0.0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("extended.curvature_step"), std::string::npos) << error;
  o = ExtendedOptions();
  o.extended.measurement_noise_sigma = {1e-3, -1.0};
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("extended.measurement_noise_sigma[1]"), std::string::npos) << error;
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  o = ExtendedOptions();
  o.extended.measurement_noise_sigma = {1e-3};
  EXPECT_THROW(ExtendedFilterErrorProblem(model, AttasStart(), ProcessNoise({0.01, 0.01}, true),
                                          {AttasRecord(model, 1, 0.0)}, o),
               InputError);
}

// ---------------------------------------------------------------------------------------
// Steady-state filter of the exact DARE (Filter::kDiscreteSteadyState) and a full F
// ---------------------------------------------------------------------------------------

FilterErrorOptions DiscreteOptions() {
  FilterErrorOptions o;
  o.filter = FilterErrorOptions::Filter::kDiscreteSteadyState;
  return o;
}

// A lower-triangular F as its nx (nx + 1) / 2 elements, row by row.
ParameterSet FullProcessNoise(const Eigen::MatrixXd& f, bool free) {
  ParameterSet p;
  const int nx = static_cast<int>(f.rows());
  for (int i = 0; i < nx; ++i) {
    for (int j = 0; j <= i; ++j) {
      Parameter q;
      q.name = ProcessNoiseLayout::Full(nx).Name(i, j);
      q.value = f(i, j);
      q.free = free;
      p.Add(q);
    }
  }
  return p;
}

TEST(FilterErrorDiscrete, ProcessNoiseLayout) {
  const Eigen::VectorXd e = (Eigen::VectorXd(6) << 1, 2, 3, 4, 5, 6).finished();
  const Eigen::MatrixXd f = ProcessNoiseMatrix(e, 3);
  EXPECT_EQ(f(0, 0), 1.0);
  EXPECT_EQ(f(1, 0), 2.0);
  EXPECT_EQ(f(1, 1), 3.0);
  EXPECT_EQ(f(2, 0), 4.0);
  EXPECT_EQ(f(2, 2), 6.0);
  EXPECT_EQ(f(0, 2), 0.0);
  EXPECT_EQ(ProcessNoiseMatrix(e.head(3), 3),
            Eigen::Vector3d(1, 2, 3).asDiagonal().toDenseMatrix());
  // Element 4 of the full layout is (2, 1): ProcessNoiseMatrix places it there.
  EXPECT_EQ(ProcessNoiseLayout::Full(3).Element(4), std::make_pair(2, 1));
  EXPECT_EQ(f(2, 1), 5.0);
  EXPECT_THROW(ProcessNoiseMatrix(e.head(4), 3), InputError);
}

// The information Σ_k [∂νᵀ B⁻¹ ∂ν + ½ tr(B⁻¹ ∂_a B B⁻¹ ∂_b B)] assembled sample by sample
// from an evaluation's per-sample parts (the steady filter sums it in closed form).
Eigen::MatrixXd InformationFromParts(const ExtendedFilterErrorEvaluation& e, int n) {
  Eigen::MatrixXd m = Eigen::MatrixXd::Zero(n, n);
  for (size_t s = 0; s < e.innovations.size(); ++s) {
    const int ny = static_cast<int>(e.innovations[s].rows());
    for (int k = 0; k < e.innovations[s].cols(); ++k) {
      const Eigen::MatrixXd w = e.innovation_covariances[s][k].inverse();
      const auto dnu = e.innovation_sensitivities[s].middleRows(k * ny, ny);
      m += dnu.transpose() * w * dnu;
      for (int a = 0; a < n; ++a) {
        for (int b = 0; b < n; ++b) {
          m(a, b) += 0.5 * (w * e.covariance_sensitivities[s][k * n + a] * w *
                            e.covariance_sensitivities[s][k * n + b])
                               .trace();
        }
      }
    }
  }
  return m;
}

TEST(FilterErrorDiscrete, SensitivitiesMatchCentralDifferencesLinearModel) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasRecord(model, 11, 2e-3);
  s.initial_state_free = {true, false};
  FilterErrorOptions o = DiscreteOptions();
  o.extended.measurement_noise_sigma = {2e-3, 3e-3};
  const Eigen::Matrix2d f = (Eigen::Matrix2d() << 0.01, 0.0, 0.006, 0.03).finished();
  ExtendedFilterErrorProblem problem(model, AttasStart(), FullProcessNoise(f, true), {s}, o);
  ASSERT_EQ(problem.num_variables(), 8 + 3 + 2 + 1);
  EXPECT_EQ(problem.labels()[9], "f21");
  CheckExtendedSensitivities(problem, problem.start(), 1e-6);
  ExtendedFilterErrorEvaluation e;
  std::string message;
  ASSERT_TRUE(problem.Evaluate(problem.start(), true, &e, &message, true)) << message;
  const Eigen::MatrixXd m = InformationFromParts(e, problem.num_variables());
  EXPECT_LT((e.information - m).cwiseAbs().maxCoeff(), 1e-10 * m.cwiseAbs().maxCoeff());
}

TEST(FilterErrorDiscrete, SensitivitiesMatchCentralDifferencesHfb320) {
  REQUIRE_DATA();
  const AutoDiffModel<testing::Hfb320> model(testing::Hfb320::Signature());
  FilterErrorOptions o = DiscreteOptions();
  o.extended.measurement_noise_sigma = {0.13, 1e-3, 4e-4, 5e-4, 5e-3, 2e-2, 0.14};
  ParameterSet theta = Hfb320Start(model.signature());
  for (int j = 0; j < 11; ++j) theta[j].value = kFilterError.value[j];
  ExtendedFilterErrorProblem problem(model, theta,
                                     ProcessNoise({0.36, 2.4e-3, 4.5e-4, 1.7e-3}, true),
                                     {Hfb320Segment(model.signature())}, o);
  CheckExtendedSensitivities(problem, problem.start(), 1e-5);
}

TEST(FilterErrorExtended, FullProcessNoiseSensitivitiesMatchCentralDifferences) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasRecord(model, 11, 2e-3);
  FilterErrorOptions o = ExtendedOptions();
  o.extended.measurement_noise_sigma = {2e-3, 3e-3};
  o.extended.initial_covariance = Eigen::Vector2d(1e-6, 4e-6).asDiagonal();
  const Eigen::Matrix2d f = (Eigen::Matrix2d() << 0.01, 0.0, -0.008, 0.03).finished();
  ExtendedFilterErrorProblem problem(model, AttasStart(), FullProcessNoise(f, true), {s}, o);
  ASSERT_EQ(problem.num_variables(), 8 + 3 + 2);
  CheckExtendedSensitivities(problem, problem.start(), 1e-6);
}

// On a model linear in x the time-varying filter started at P_0 = P (the DARE's
// solution for the same Φ, C, Q and R) never leaves it: both filters are the same
// filter, sample for sample, and so are their likelihoods and derivatives.
TEST(FilterErrorDiscrete, EqualsTimeVaryingFilterStartedAtItsSteadyState) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment s = AttasRecord(model, 5, 2e-3);
  const ParameterSet theta = AttasStart();
  const Eigen::Matrix2d f = (Eigen::Matrix2d() << 0.012, 0.0, 0.005, 0.025).finished();
  const Eigen::Vector2d sigma(2e-3, 3e-3);
  // Φ of one classical RK4 step of ẋ = A x + …: I + M + M²/2 + M³/6 + M⁴/24, M = A Δt.
  Eigen::Matrix2d a;
  a << theta[1].value, 1.0 + theta[2].value, theta[5].value, theta[6].value;
  const Eigen::Matrix2d m = a * s.sample_time_s;
  const Eigen::Matrix2d phi =
      Eigen::Matrix2d::Identity() + m + m * m / 2.0 + m * m * m / 6.0 + m * m * m * m / 24.0;
  const DiscreteRiccatiSolution dare =
      SolveDiscreteRiccati(phi, Eigen::Matrix2d::Identity(), f * f.transpose() * s.sample_time_s,
                           sigma.cwiseAbs2().asDiagonal());
  ASSERT_TRUE(dare.ok()) << dare.message;

  FilterErrorOptions od = DiscreteOptions(), oe = ExtendedOptions();
  od.extended.measurement_noise_sigma = oe.extended.measurement_noise_sigma = {sigma[0], sigma[1]};
  oe.extended.initial_covariance = dare.covariance;
  // Φ is a polynomial in θ: central curvature differences (O(ε²)) for a 1e-9 comparison.
  oe.extended.curvature_difference = ExtendedFilterErrorOptions::CurvatureDifference::kCentral;
  ExtendedFilterErrorProblem discrete(model, theta, FullProcessNoise(f, true), {s}, od);
  ExtendedFilterErrorProblem extended(model, theta, FullProcessNoise(f, true), {s}, oe);
  ExtendedFilterErrorEvaluation ed, ee;
  std::string message;
  ASSERT_TRUE(discrete.Evaluate(discrete.start(), true, &ed, &message, true)) << message;
  ASSERT_TRUE(extended.Evaluate(extended.start(), true, &ee, &message, true)) << message;
  const double nu_scale = ee.innovations[0].cwiseAbs().maxCoeff();
  EXPECT_LT((ed.innovations[0] - ee.innovations[0]).cwiseAbs().maxCoeff(), 1e-12 * nu_scale);
  const int last = s.num_samples() - 1;
  EXPECT_LT((ed.innovation_covariances[0][last] - ee.innovation_covariances[0][last])
                .cwiseAbs()
                .maxCoeff(),
            1e-12 * ee.innovation_covariances[0][last].cwiseAbs().maxCoeff());
  EXPECT_NEAR(ed.cost, ee.cost, 1e-10 * std::abs(ee.cost));
  // The EKF's P_0 is given, so its ∂P_k/∂p starts at 0; along the record it settles on
  // the derivative of the DARE's P (the Stein equation's solution).
  const int n = discrete.num_variables();
  for (int v = 0; v < n; ++v) {
    const Eigen::MatrixXd& dd = ed.covariance_sensitivities[0][static_cast<size_t>(last) * n + v];
    const Eigen::MatrixXd& de = ee.covariance_sensitivities[0][static_cast<size_t>(last) * n + v];
    EXPECT_LT((dd - de).cwiseAbs().maxCoeff(), 1e-9 * std::max(de.cwiseAbs().maxCoeff(), 1e-30))
        << discrete.labels()[v];
  }
}

TEST(FilterErrorDiscrete, ZeroProcessNoiseIsOutputError) {
  ExpectZeroProcessNoiseIsOutputError(FilterErrorOptions::Filter::kDiscreteSteadyState);
}

// Known truth with correlated process noise (F lower triangular, f21 ≠ 0), 1500 samples:
// the discrete steady-state filter and the EKF estimate θ, all three elements of F and
// R; every estimate within 4 of its Cramér-Rao σ of the truth, and the two filters agree
// (the model is linear and the EKF's P_k settles on the DARE's P within a few seconds).
TEST(FilterErrorDiscrete, RecoversCorrelatedProcessNoise) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const testing::AttasShortPeriod functor;
  const Eigen::Matrix2d f_true = (Eigen::Matrix2d() << 0.004, 0.0, 0.012, 0.009).finished();
  const double sigma_true[2] = {1.5e-3, 2.5e-3};
  const int n = 1500;
  Segment s;
  s.name = "correlated";
  s.sample_time_s = 0.04;
  s.time_s.resize(n);
  s.inputs.resize(1, n);
  s.measurements.resize(2, n);
  for (int k = 0; k < n; ++k) {
    s.time_s[k] = k * s.sample_time_s;
    const double t = std::fmod(s.time_s[k], 12.0);
    double de = 0.0;
    if (t >= 1.0 && t < 2.2) de = 0.02;
    if (t >= 2.2 && t < 3.0) de = -0.02;
    if (t >= 3.0 && t < 3.4) de = 0.02;
    if (t >= 3.4 && t < 3.8) de = -0.02;
    s.inputs(0, k) = de - 0.06;
  }
  s.initial_state = Eigen::Vector2d(0.06, 0.0);
  s.initial_state_free.assign(2, false);
  std::mt19937 rng(77);
  std::normal_distribution<double> noise(0.0, 1.0);
  const int sub = 20;
  const double h = s.sample_time_s / sub;
  Eigen::Vector2d x = s.initial_state;
  for (int k = 0; k < n; ++k) {
    for (int i = 0; i < 2; ++i) s.measurements(i, k) = x[i] + sigma_true[i] * noise(rng);
    if (k + 1 == n) break;
    for (int j = 0; j < sub; ++j) {
      const double frac = (j + 0.5) / sub;
      const double u = (1.0 - frac) * s.inputs(0, k) + frac * s.inputs(0, k + 1);
      double xdot[2];
      functor.Dynamics(0.0, x.data(), &u, kAttasTruth, nullptr, xdot);
      // Drawn one by one (the order of a call's arguments is unspecified, GCC and clang
      // differ), second component first: the order GCC gave them, so the record is unchanged.
      const double xi_1 = noise(rng);
      const double xi_0 = noise(rng);
      const Eigen::Vector2d xi(xi_0, xi_1);
      x += h * Eigen::Map<Eigen::Vector2d>(xdot) + std::sqrt(h) * f_true * xi;
    }
  }
  const Eigen::Matrix2d f_start = (Eigen::Matrix2d() << 0.01, 0.0, 0.0, 0.01).finished();
  const EstimationSummary d = EstimateFilterError(
      model, AttasStart(), FullProcessNoise(f_start, true), {s}, DiscreteOptions());
  const EstimationSummary e = EstimateFilterError(
      model, AttasStart(), FullProcessNoise(f_start, true), {s}, ExtendedOptions());
  std::printf("%s\n%s\n", d.BriefReport().c_str(), e.BriefReport().c_str());
  ASSERT_TRUE(d.converged()) << d.message;
  ASSERT_TRUE(e.converged()) << e.message;
  ASSERT_EQ(d.parameters.size(), 8u + 3u + 2u);
  EXPECT_EQ(d.parameters[9].name, "f21");
  const double truth[13] = {kAttasTruth[0],         kAttasTruth[1], kAttasTruth[2],
                            kAttasTruth[3],         kAttasTruth[4], kAttasTruth[5],
                            kAttasTruth[6],         kAttasTruth[7], f_true(0, 0),
                            f_true(1, 0),           f_true(1, 1),   std::log(sigma_true[0]),
                            std::log(sigma_true[1])};
  for (int j = 0; j < 13; ++j) {
    const ParameterEstimate& p = d.parameters[j];
    ASSERT_TRUE(std::isfinite(p.cramer_rao_sigma)) << p.name;
    std::printf(
        "%-16s truth %12.6g  discrete %12.6g (%5.2f sigma)  extended %12.6g (%5.2f sigma)\n",
        p.name.c_str(), truth[j], p.value, (p.value - truth[j]) / p.cramer_rao_sigma,
        e.parameters[j].value, (e.parameters[j].value - truth[j]) / p.cramer_rao_sigma);
    EXPECT_LT(std::abs(p.value - truth[j]), 4.0 * p.cramer_rao_sigma) << p.name;
    EXPECT_LT(std::abs(e.parameters[j].value - truth[j]), 4.0 * e.parameters[j].cramer_rao_sigma)
        << p.name;
    EXPECT_LT(std::abs(p.value - e.parameters[j].value), 0.2 * p.cramer_rao_sigma) << p.name;
  }
}

// Reference case 1 with the steady-state filter of the exact DARE (R estimated as ln σ):
// the steady-state limit of the time-varying EKF maximises the same exact likelihood,
// and it finds the same two minima as the EKF (FilterErrorExtended.ReferenceCase1Hfb320),
// from the published start and from the table's values, neither of them the table.
// So the table (ml_fem2: continuous-approximation Riccati with the relaxed innovation
// covariance in place of R, KC ≤ 1 active on α) is not a stationary point of the exact
// innovations likelihood, whichever gain the filter uses. Measured: see the printout and
// docs/filter-error-ekf.md §9.
double WorstBetween(const EstimationSummary& a, const EstimationSummary& b) {
  double worst = 0.0;
  for (size_t j = 0; j < 15; ++j) {
    worst = std::max(worst, std::abs(a.parameters[j].value - b.parameters[j].value) /
                                b.parameters[j].cramer_rao_sigma);
  }
  return worst;
}

TEST(FilterErrorDiscrete, ReferenceCase1Hfb320HasTheMinimaOfTheExtendedFilter) {
  REQUIRE_DATA();
  const AutoDiffModel<testing::Hfb320> model(testing::Hfb320::Signature());
  const Segment seg = Hfb320Segment(model.signature());
  const ParameterSet published_start = Hfb320Start(model.signature());
  ParameterSet table = published_start;
  for (int j = 0; j < 11; ++j) table[j].value = kFilterError.value[j];
  const std::vector<double> f_table(kFilterError.value.begin() + 11, kFilterError.value.end());
  const std::vector<double> f_start = {0.02, 0.002, 0.02, 0.02};
  struct Start {
    const char* name;
    const ParameterSet* theta;
    const std::vector<double>* f;
  };
  const Start starts[2] = {{"published start", &published_start, &f_start},
                           {"the table", &table, &f_table}};
  double cost[2][2];
  for (int a = 0; a < 2; ++a) {
    const EstimationSummary d = EstimateFilterError(
        model, *starts[a].theta, ProcessNoise(*starts[a].f, true), {seg}, DiscreteOptions());
    const EstimationSummary e = EstimateFilterError(
        model, *starts[a].theta, ProcessNoise(*starts[a].f, true), {seg}, ExtendedOptions());
    ASSERT_TRUE(d.converged()) << d.message;
    ASSERT_TRUE(e.converged()) << e.message;
    cost[a][0] = d.final_cost;
    cost[a][1] = e.final_cost;
    std::printf(
        "from %s: discrete J %.3f (%d iterations, %.0f ms), extended J %.3f (%d, %.0f ms); "
        "C_mq %.3f / %.3f; worst of the table %.2f / %.2f sigma; discrete - extended "
        "within %.3f sigma\n",
        starts[a].name, d.final_cost, d.iterations, 1e3 * d.wall_time_s, e.final_cost, e.iterations,
        1e3 * e.wall_time_s, d.parameters[9].value, e.parameters[9].value, WorstOfTable(d),
        WorstOfTable(e), WorstBetween(d, e));
    EXPECT_LT(WorstBetween(d, e), 0.5) << starts[a].name;
    EXPECT_GT(WorstOfTable(d), 5.0) << starts[a].name;
  }
  // The minimum reached from the table's values is the lower one for both filters.
  EXPECT_LT(cost[1][0], cost[0][0] - 50.0);
  EXPECT_LT(cost[1][1], cost[0][1] - 50.0);
}

// A chosen linearisation point: at (x_0, u_0) of a record whose input is constant over
// the first interval it is the default point, for both steady-state filters; elsewhere
// it gives another gain, whose sensitivities (with a free x_0, which no longer moves the
// point) still match central differences. A point of the wrong size is refused.
TEST(FilterErrorDiscrete, ChosenLinearizationPoint) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasRecord(model, 11, 2e-3);
  ASSERT_EQ(s.inputs(0, 0), s.inputs(0, 1));
  for (const FilterErrorOptions::Filter filter :
       {FilterErrorOptions::Filter::kSteadyState,
        FilterErrorOptions::Filter::kDiscreteSteadyState}) {
    FilterErrorOptions o;
    o.filter = filter;
    o.extended.measurement_noise_sigma = {2e-3, 3e-3};
    const EstimationSummary a =
        EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.03}, true), {s}, o);
    o.linearization_state = s.initial_state;
    o.linearization_input = s.inputs.col(0);
    const EstimationSummary b =
        EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.03}, true), {s}, o);
    ASSERT_TRUE(a.converged()) << a.message;
    ASSERT_TRUE(b.converged()) << b.message;
    for (size_t j = 0; j < a.parameters.size(); ++j) {
      EXPECT_NEAR(a.parameters[j].value, b.parameters[j].value,
                  1e-9 * std::max(std::abs(a.parameters[j].value), 1e-3))
          << a.parameters[j].name;
    }
  }
  s.initial_state_free = {true, false};
  FilterErrorOptions o = DiscreteOptions();
  o.extended.measurement_noise_sigma = {2e-3, 3e-3};
  o.linearization_state = Eigen::Vector2d(0.1, 0.02);
  o.linearization_input = Eigen::VectorXd::Constant(1, -0.05);
  ExtendedFilterErrorProblem moved(model, AttasStart(), ProcessNoise({0.01, 0.03}, true), {s}, o);
  CheckExtendedSensitivities(moved, moved.start(), 1e-6);
  o.linearization_input = Eigen::Vector2d(0.0, 0.0);
  try {
    ExtendedFilterErrorProblem wrong(model, AttasStart(), ProcessNoise({0.01, 0.03}, true), {s}, o);
    ADD_FAILURE() << "a two-input linearisation point was accepted for a one-input model";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("linearization_input"), std::string::npos) << e.what();
  }
  o = DiscreteOptions();
  o.linearization_input = Eigen::VectorXd::Constant(1, 0.0);
  std::string error;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("without linearization_state"), std::string::npos) << error;
}

TEST(FilterError, FullProcessNoiseNeedsAFilterThatEstimatesR) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Eigen::Matrix2d f = (Eigen::Matrix2d() << 0.01, 0.0, 0.006, 0.03).finished();
  try {
    FilterErrorProblem problem(model, AttasStart(), FullProcessNoise(f, true),
                               {AttasRecord(model, 1, 0.0)}, FilterErrorOptions());
    ADD_FAILURE() << "a full F was accepted by the steady-state filter of ml_fem2";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("discrete-steady-state"), std::string::npos) << e.what();
  }
}

// ---- Deleted samples (failed-channel deletion, issue 12) in the three filters ----

// The ATTAS short-period model with a third output, a_z-like (Za α + Zde δe): deleting
// it at every sample must give the two-output model's answers.
struct AttasWithAz : testing::AttasShortPeriod {
  static constexpr int kNumOutputs = 3;
  static ModelSignature Signature() {
    ModelSignature s = testing::AttasShortPeriod::Signature();
    s.outputs.push_back("az");
    return s;
  }
  template <typename T>
  bool Outputs(double, const T* x, const T* u, const T* p, const double*, T* y) const {
    y[0] = x[0];
    y[1] = x[1];
    y[2] = p[1] * x[0] + p[3] * u[0];
    return true;
  }
};

// The ATTAS record of RecoversTruthWithProcessNoise (state noise f = (0.004, 0.015)).
Segment AttasProcessNoiseRecord(const Model& model, unsigned seed) {
  Segment s = AttasRecord(model, seed, 0.0);
  const testing::AttasShortPeriod functor;
  const double f_true[2] = {0.004, 0.015};
  std::mt19937 rng(seed + 2021);
  std::normal_distribution<double> noise(0.0, 1.0);
  const int sub = 20;
  const double h = s.sample_time_s / sub;
  Eigen::Vector2d x = s.initial_state;
  for (int k = 0; k < s.num_samples(); ++k) {
    s.measurements(0, k) = x[0] + 1.5e-3 * noise(rng);
    s.measurements(1, k) = x[1] + 2.5e-3 * noise(rng);
    if (k + 1 == s.num_samples()) break;
    for (int j = 0; j < sub; ++j) {
      const double frac = (j + 0.5) / sub;
      const double u = (1.0 - frac) * s.inputs(0, k) + frac * s.inputs(0, k + 1);
      double xdot[2];
      functor.Dynamics(0.0, x.data(), &u, kAttasTruth, nullptr, xdot);
      for (int i = 0; i < 2; ++i) x[i] += h * xdot[i] + f_true[i] * std::sqrt(h) * noise(rng);
    }
  }
  return s;
}

// Deletes output o of `s` for from_s ≤ t ≤ to_s (measurement 0 there, as MakeSegment does).
void DeleteWindow(Segment* s, int o, double from_s, double to_s) {
  if (s->output_used.size() == 0) {
    s->output_used = Eigen::MatrixXd::Ones(s->measurements.rows(), s->num_samples());
  }
  for (int k = 0; k < s->num_samples(); ++k) {
    if (s->time_s[k] < from_s || s->time_s[k] > to_s) continue;
    s->output_used(o, k) = 0.0;
    s->measurements(o, k) = 0.0;
  }
}

struct FilterKind {
  const char* name;
  FilterErrorOptions::Filter filter;
};
const FilterKind kFilters[] = {
    {"steady-state", FilterErrorOptions::Filter::kSteadyState},
    {"extended", FilterErrorOptions::Filter::kExtended},
    {"discrete-steady-state", FilterErrorOptions::Filter::kDiscreteSteadyState},
};

FilterErrorOptions DeletionOptions(FilterErrorOptions::Filter filter) {
  FilterErrorOptions o;
  o.filter = filter;
  o.noise_determinant_tolerance = 1e-6;
  o.max_iterations = 100;
  return o;
}

TEST(FilterErrorDeletion, AMaskOfOnesIsNoMask) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment clean = AttasProcessNoiseRecord(model, 3);
  Segment ones = clean;
  ones.output_used = Eigen::MatrixXd::Ones(2, clean.num_samples());
  for (const FilterKind& kind : kFilters) {
    SCOPED_TRACE(kind.name);
    const FilterErrorOptions o = DeletionOptions(kind.filter);
    const EstimationSummary a =
        EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {clean}, o);
    const EstimationSummary b =
        EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {ones}, o);
    ASSERT_TRUE(a.converged()) << a.message;
    ASSERT_EQ(a.parameters.size(), b.parameters.size());
    EXPECT_EQ(a.iterations, b.iterations);
    for (size_t j = 0; j < a.parameters.size(); ++j) {
      EXPECT_EQ(a.parameters[j].value, b.parameters[j].value) << a.parameters[j].name;
      EXPECT_EQ(a.parameters[j].cramer_rao_sigma, b.parameters[j].cramer_rao_sigma)
          << a.parameters[j].name;
      EXPECT_TRUE(std::isnan(b.parameters[j].sigma_without_deletion)) << a.parameters[j].name;
    }
    EXPECT_EQ(a.final_cost, b.final_cost);
    EXPECT_EQ(a.warnings, b.warnings);
  }
}

// q deleted over a quarter of the record (a dropout from 5 s to 9 s): with each of the
// three filters (ml_fem2 with its first relaxation of R kept on the likelihood, see
// steady_state_estimate.cc), every estimate stays within 1 σ of the clean record's, the σ
// of the q equation's parameters and of f22 grow, and so does the σ on average.
TEST(FilterErrorDeletion, AChannelDeletedOverAWindowCostsSigmaNotAccuracy) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment clean = AttasProcessNoiseRecord(model, 3);
  Segment deleted = clean;
  DeleteWindow(&deleted, 1, 5.0, 9.0);
  for (const FilterKind& kind : kFilters) {
    SCOPED_TRACE(kind.name);
    const FilterErrorOptions o = DeletionOptions(kind.filter);
    const EstimationSummary a =
        EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {clean}, o);
    const EstimationSummary b =
        EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {deleted}, o);
    ASSERT_TRUE(a.converged()) << a.message;
    ASSERT_TRUE(b.converged()) << b.message;
    ASSERT_EQ(a.parameters.size(), b.parameters.size());
    double ratio_sum = 0.0;
    int compared = 0;
    for (size_t j = 0; j < a.parameters.size(); ++j) {
      const ParameterEstimate& pa = a.parameters[j];
      const ParameterEstimate& pb = b.parameters[j];
      if (!pa.free) continue;
      ASSERT_TRUE(std::isfinite(pb.cramer_rao_sigma)) << pb.name;
      const double ratio = pb.cramer_rao_sigma / pa.cramer_rao_sigma;
      std::printf(
          "%-22s %-16s clean %12.6g (%9.3g)  deleted %12.6g (%9.3g)  %+.2f sigma  "
          "sigma x %.3f\n",
          kind.name, pa.name.c_str(), pa.value, pa.cramer_rao_sigma, pb.value, pb.cramer_rao_sigma,
          (pb.value - pa.value) / pa.cramer_rao_sigma, ratio);
      // Within 1 σ of the deleted record's estimate (the larger σ); the σ at the two
      // estimates (their F and R differ) may shrink a little for an α-equation term.
      EXPECT_LT(std::abs(pb.value - pa.value), pb.cramer_rao_sigma) << pa.name;
      EXPECT_GT(ratio, 0.95) << pa.name;
      // ml_fem2's σ at its two estimates: those of the q equation stay within 1 % (its
      // pattern gain takes more from α during the dropout); at the same estimate the
      // deletion's cost shows (FilterErrorDeletionCost, filter_error_deletion_test.cc).
      const bool fem2 = kind.filter == FilterErrorOptions::Filter::kSteadyState;
      if (pa.name == "f22" || (pa.name[0] == 'M' && !fem2)) {
        EXPECT_GT(ratio, 1.0) << pa.name;
      } else if (pa.name[0] == 'M') {
        EXPECT_GT(ratio, 0.99) << pa.name;
      }
      ratio_sum += ratio;
      ++compared;
    }
    EXPECT_GT(ratio_sum / compared, 1.0) << "the deletion must cost σ on average";
  }
}

// az deleted at every sample: the three-output model gives the two-output model's
// estimates and σ (its σ_az, not determined, is held).
TEST(FilterErrorDeletion, AChannelDeletedAtEverySampleIsNotMeasured) {
  const AutoDiffModel<testing::AttasShortPeriod> two(testing::AttasShortPeriod::Signature());
  const AutoDiffModel<AttasWithAz> three(AttasWithAz::Signature());
  const Segment clean = AttasProcessNoiseRecord(two, 3);
  Segment with_az = clean;
  with_az.measurements.conservativeResize(3, Eigen::NoChange);
  with_az.measurements.row(2).setZero();
  with_az.output_used = Eigen::MatrixXd::Ones(3, clean.num_samples());
  with_az.output_used.row(2).setZero();
  for (const FilterKind& kind : kFilters) {
    SCOPED_TRACE(kind.name);
    const FilterErrorOptions o = DeletionOptions(kind.filter);
    const EstimationSummary a =
        EstimateFilterError(two, AttasStart(), ProcessNoise({0.01, 0.01}, true), {clean}, o);
    const EstimationSummary b =
        EstimateFilterError(three, AttasStart(), ProcessNoise({0.01, 0.01}, true), {with_az}, o);
    ASSERT_TRUE(a.converged()) << a.message;
    ASSERT_TRUE(b.converged()) << b.message;
    for (size_t j = 0; j < a.parameters.size(); ++j) {
      const ParameterEstimate& pa = a.parameters[j];
      const ParameterEstimate& pb = b.parameters[j];
      ASSERT_EQ(pa.name, pb.name);
      EXPECT_NEAR(pb.value, pa.value, 1e-9 * std::max(std::abs(pa.value), 1e-3)) << pa.name;
      if (!pa.free) continue;
      EXPECT_NEAR(pb.cramer_rao_sigma, pa.cramer_rao_sigma, 1e-6 * pa.cramer_rao_sigma) << pa.name;
    }
    if (EstimatesMeasurementNoise(kind.filter)) {
      ASSERT_EQ(b.parameters.size(), a.parameters.size() + 1);
      EXPECT_FALSE(b.parameters.back().free) << b.parameters.back().name;
    }
  }
}

// Two manoeuvres, q deleted for the whole of the second (the gyro failed before it): all
// three filters take it (ml_fem2 too: the second segment's Riccati equation and gain
// leave q out, R_qq comes from the first alone), every σ grows, and every estimate stays
// within 3 standard deviations of its difference from the two clean manoeuvres' (f22, whose
// information is halved, moves most: 1.1–1.3 σ_cut, 2.2 of those).
TEST(FilterErrorDeletion, AnOutputDeletedForAWholeSegment) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment first = AttasProcessNoiseRecord(model, 3);
  Segment second = AttasProcessNoiseRecord(model, 4);
  first.name = "run1";
  second.name = "run2";
  Segment cut = second;
  DeleteWindow(&cut, 1, -1.0, 1e9);
  for (const FilterKind& kind : kFilters) {
    SCOPED_TRACE(kind.name);
    const FilterErrorOptions o = DeletionOptions(kind.filter);
    const EstimationSummary a = EstimateFilterError(
        model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {first, second}, o);
    const EstimationSummary b =
        EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {first, cut}, o);
    ASSERT_TRUE(a.converged()) << a.message;
    ASSERT_TRUE(b.converged()) << b.message;
    for (size_t j = 0; j < a.parameters.size(); ++j) {
      const ParameterEstimate& pa = a.parameters[j];
      const ParameterEstimate& pb = b.parameters[j];
      if (!pa.free) continue;
      ASSERT_TRUE(std::isfinite(pb.cramer_rao_sigma)) << pb.name;
      std::printf("%-22s %-16s two %12.6g (%9.3g)  q cut %12.6g (%9.3g)  %+.2f sigma_cut\n",
                  kind.name, pa.name.c_str(), pa.value, pa.cramer_rao_sigma, pb.value,
                  pb.cramer_rao_sigma, (pb.value - pa.value) / pb.cramer_rao_sigma);
      // The two estimates share the first manoeuvre: their difference has the standard
      // deviation √(σ_cut² − σ_two²) (the nested estimates' rule), here within 3 of them.
      ASSERT_GT(pb.cramer_rao_sigma, pa.cramer_rao_sigma) << pa.name;
      const double sd = std::sqrt(pb.cramer_rao_sigma * pb.cramer_rao_sigma -
                                  pa.cramer_rao_sigma * pa.cramer_rao_sigma);
      EXPECT_LT(std::abs(pb.value - pa.value), 3.0 * sd) << pa.name;
    }
  }
}

// The exact sensitivities of all three filters hold on a record with deletions: one
// output deleted over a window, the other at scattered samples (two patterns besides
// the full one, and a sample with both deleted).
TEST(FilterErrorDeletion, SensitivitiesMatchCentralDifferences) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasRecord(model, 11, 2e-3);
  DeleteWindow(&s, 1, 5.0, 9.0);
  for (int k = 7; k < s.num_samples(); k += 37) DeleteWindow(&s, 0, s.time_s[k], s.time_s[k]);
  DeleteWindow(&s, 0, 6.0, 6.0);
  {
    FilterErrorOptions o;
    o.linearization = FilterErrorOptions::Linearization::kExact;
    FilterErrorProblem problem(model, AttasStart(), ProcessNoise({0.01, 0.03}, true), {s}, o);
    problem.set_innovation_covariance(Eigen::Vector2d(4e-6, 9e-6).asDiagonal());
    CheckSensitivities(problem, problem.start(), 1e-6);
  }
  for (auto filter :
       {FilterErrorOptions::Filter::kExtended, FilterErrorOptions::Filter::kDiscreteSteadyState}) {
    Segment free = s;
    free.initial_state_free = {true, false};
    FilterErrorOptions o;
    o.filter = filter;
    o.extended.measurement_noise_sigma = {2e-3, 3e-3};
    if (filter == FilterErrorOptions::Filter::kExtended) {
      o.extended.initial_covariance = Eigen::Vector2d(1e-6, 4e-6).asDiagonal();
    }
    ExtendedFilterErrorProblem problem(model, AttasStart(), ProcessNoise({0.01, 0.03}, true),
                                       {free}, o);
    CheckExtendedSensitivities(problem, problem.start(), 1e-5);
  }
}

// The likelihood sums the present outputs only: at a sample that deletes one output the
// term is that of the filter of the other alone (the EKF's B_S = C_S P C_Sᵀ + R_S).
TEST(FilterErrorDeletion, TheLikelihoodSumsThePresentOutputs) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasRecord(model, 11, 2e-3);
  Segment cut = s;
  DeleteWindow(&cut, 1, 0.0, 100.0);
  FilterErrorOptions o;
  o.filter = FilterErrorOptions::Filter::kExtended;
  o.extended.measurement_noise_sigma = {2e-3, 3e-3};
  ExtendedFilterErrorProblem full(model, AttasStart(), ProcessNoise({0.01, 0.03}, false), {s}, o);
  ExtendedFilterErrorProblem part(model, AttasStart(), ProcessNoise({0.01, 0.03}, false), {cut}, o);
  ExtendedFilterErrorEvaluation a, b;
  std::string message;
  ASSERT_TRUE(full.Evaluate(full.start(), false, &a, &message)) << message;
  ASSERT_TRUE(part.Evaluate(part.start(), false, &b, &message)) << message;
  // Without q the filter corrects with α alone: a different, and larger per output, cost.
  EXPECT_NE(a.cost, b.cost);
  for (int k = 0; k < s.num_samples(); ++k) {
    ASSERT_EQ(b.innovations[0](1, k), 0.0);
    ASSERT_EQ(b.innovation_covariances[0][k](1, 1), 1.0);
    ASSERT_EQ(b.innovation_covariances[0][k](0, 1), 0.0);
  }
  // The q-free filter by hand: the scalar EKF on α with q predicted only.
  double cost = 0.0;
  for (int k = 0; k < s.num_samples(); ++k) {
    const double bk = b.innovation_covariances[0][k](0, 0);
    const double nu = b.innovations[0](0, k);
    cost += 0.5 * (nu * nu / bk + std::log(bk));
  }
  EXPECT_NEAR(b.cost, cost, 1e-12 * std::abs(cost));
}

// ---- The cost of deleted samples at the same estimate (deletion_cost.h) ----

// AttasWithAz's record with az measured (1e-3 noise), and with az deleted everywhere.
Segment WithAz(const Segment& clean, unsigned seed) {
  Segment s = clean;
  s.measurements.conservativeResize(3, Eigen::NoChange);
  std::mt19937 rng(seed + 77);
  std::normal_distribution<double> noise(0.0, 1.0);
  for (int k = 0; k < s.num_samples(); ++k) {
    s.measurements(2, k) = kAttasTruth[1] * clean.measurements(0, k) +
                           kAttasTruth[3] * clean.inputs(0, k) + 1e-3 * noise(rng);
  }
  return s;
}

// q deleted from 5 s to 9 s: at the deleted record's estimate the σ as if q had been
// measured there differ from the σ with the deletion by less than 1.5 % for every model
// parameter: the dropout costs little. The q equation's Zq gains in each filter
// (σ x1.009–1.010). Measured, the others lie between x0.991 (Ma, the filter of §11) and
// x1.008: the filled samples also pull the sensitivities after them in, so that below
// about 1 % the direction is not determined (docs/filter-error-ekf.md, "Deleted samples").
TEST(FilterErrorDeletionCost, AWindowCostsSigmaAtTheSameEstimate) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment clean = AttasProcessNoiseRecord(model, 3);
  Segment deleted = clean;
  DeleteWindow(&deleted, 1, 5.0, 9.0);
  for (const FilterKind& kind : kFilters) {
    SCOPED_TRACE(kind.name);
    const FilterErrorOptions o = DeletionOptions(kind.filter);
    const EstimationSummary a =
        EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {clean}, o);
    const EstimationSummary b =
        EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {deleted}, o);
    ASSERT_TRUE(b.converged()) << b.message;
    for (int j = 0; j < model.num_parameters(); ++j) {
      const ParameterEstimate& pa = a.parameters[static_cast<size_t>(j)];
      const ParameterEstimate& pb = b.parameters[static_cast<size_t>(j)];
      ASSERT_TRUE(std::isfinite(pb.sigma_without_deletion)) << pb.name;
      std::printf("%-22s %-5s clean %9.4g  deleted %9.4g  without %9.4g (x%.4f)\n", kind.name,
                  pb.name.c_str(), pa.cramer_rao_sigma, pb.cramer_rao_sigma,
                  pb.sigma_without_deletion, pb.cramer_rao_sigma / pb.sigma_without_deletion);
      EXPECT_NEAR(pb.sigma_without_deletion / pb.cramer_rao_sigma, 1.0, 0.015) << pb.name;
      if (pb.name == "Zq") {
        EXPECT_LT(pb.sigma_without_deletion, pb.cramer_rao_sigma);
      }
      // At the two estimates (their F and R differ) the σ differ by up to 11 % (the
      // filter of §11's Z terms); the deletion's own cost is the ratio printed.
      EXPECT_NEAR(pb.sigma_without_deletion / pa.cramer_rao_sigma, 1.0, 0.12) << pb.name;
    }
    // ln σ_q: its information counts the samples q keeps, so σ / σ without ≈ √(N / N_q)
    // (measured 1.145 and 1.157 against 1.155); f22's σ falls too (x1.12–1.16).
    const double n = deleted.num_samples(), n_q = deleted.output_used.row(1).sum();
    for (const ParameterEstimate& pb : b.parameters) {
      if (pb.name == "ln_sigma[q]") {
        EXPECT_NEAR(pb.cramer_rao_sigma / pb.sigma_without_deletion, std::sqrt(n / n_q), 0.02);
      }
      if (pb.name == "f22") {
        EXPECT_GT(pb.cramer_rao_sigma / pb.sigma_without_deletion, 1.1);
      }
    }
  }
}

// Two manoeuvres, q deleted for the whole of the second: the σ as if it had been measured
// are those of the two clean manoeuvres to 10 % for the model parameters (measured
// 0.92–0.99; the filled samples carry the predictions, not the clean record's
// innovations), and below the σ with the deletion.
TEST(FilterErrorDeletionCost, AWholeSegmentCostsWhatTheCleanPairSays) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment first = AttasProcessNoiseRecord(model, 3);
  Segment second = AttasProcessNoiseRecord(model, 4);
  first.name = "run1";
  second.name = "run2";
  Segment cut = second;
  DeleteWindow(&cut, 1, -1.0, 1e9);
  for (const FilterKind& kind : kFilters) {
    SCOPED_TRACE(kind.name);
    const FilterErrorOptions o = DeletionOptions(kind.filter);
    const EstimationSummary a = EstimateFilterError(
        model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {first, second}, o);
    const EstimationSummary b =
        EstimateFilterError(model, AttasStart(), ProcessNoise({0.01, 0.01}, true), {first, cut}, o);
    ASSERT_TRUE(b.converged()) << b.message;
    for (int j = 0; j < model.num_parameters(); ++j) {
      const ParameterEstimate& pa = a.parameters[j];
      const ParameterEstimate& pb = b.parameters[j];
      std::printf("%-22s %-5s two %9.4g  q cut %9.4g  without %9.4g (x%.3f of two)\n", kind.name,
                  pb.name.c_str(), pa.cramer_rao_sigma, pb.cramer_rao_sigma,
                  pb.sigma_without_deletion, pb.sigma_without_deletion / pa.cramer_rao_sigma);
      EXPECT_LT(pb.sigma_without_deletion, pb.cramer_rao_sigma) << pb.name;
      EXPECT_NEAR(pb.sigma_without_deletion / pa.cramer_rao_sigma, 0.95, 0.05) << pb.name;
    }
  }
}

// az deleted at every sample: the σ are the two-output model's
// (AChannelDeletedAtEverySampleIsNotMeasured); with az's noise given, the filters with R
// estimated say what measuring az would have given: Za and Zde (which az measures) within
// 25 % of the σ of the record with az (measured 1.18, at the other estimate) and far
// below the σ without it, with a warning naming them. ml_fem2, with no R for az, gives no
// σ without the deletion and a warning that says why.
TEST(FilterErrorDeletionCost, AChannelDeletedEverywhereAgainstTheRecordWithIt) {
  const AutoDiffModel<testing::AttasShortPeriod> two(testing::AttasShortPeriod::Signature());
  const AutoDiffModel<AttasWithAz> three(AttasWithAz::Signature());
  const Segment with_az = WithAz(AttasProcessNoiseRecord(two, 3), 3);
  Segment without_az = with_az;
  without_az.measurements.row(2).setZero();
  without_az.output_used = Eigen::MatrixXd::Ones(3, with_az.num_samples());
  without_az.output_used.row(2).setZero();
  for (const FilterKind& kind : kFilters) {
    SCOPED_TRACE(kind.name);
    FilterErrorOptions o = DeletionOptions(kind.filter);
    if (EstimatesMeasurementNoise(kind.filter))
      o.extended.measurement_noise_sigma = {1.5e-3, 2.5e-3, 1e-3};
    const EstimationSummary a =
        EstimateFilterError(three, AttasStart(), ProcessNoise({0.01, 0.01}, true), {with_az}, o);
    const EstimationSummary b =
        EstimateFilterError(three, AttasStart(), ProcessNoise({0.01, 0.01}, true), {without_az}, o);
    ASSERT_TRUE(a.converged()) << a.message;
    ASSERT_TRUE(b.converged()) << b.message;
    for (int j = 0; j < three.num_parameters(); ++j) {
      const ParameterEstimate& pa = a.parameters[j];
      const ParameterEstimate& pb = b.parameters[j];
      std::printf("%-22s %-5s with az %9.4g  deleted %9.4g  without %9.4g\n", kind.name,
                  pb.name.c_str(), pa.cramer_rao_sigma, pb.cramer_rao_sigma,
                  pb.sigma_without_deletion);
      if (!EstimatesMeasurementNoise(kind.filter)) {
        EXPECT_TRUE(std::isnan(pb.sigma_without_deletion)) << pb.name;
        continue;
      }
      EXPECT_LE(pb.sigma_without_deletion, pb.cramer_rao_sigma * (1.0 + 1e-9)) << pb.name;
      if (pb.name == "Za" || pb.name == "Zde") {
        EXPECT_NEAR(pb.sigma_without_deletion / pa.cramer_rao_sigma, 1.0, 0.25) << pb.name;
        EXPECT_LT(pb.sigma_without_deletion, 0.5 * pb.cramer_rao_sigma) << pb.name;
      }
    }
    if (!EstimatesMeasurementNoise(kind.filter)) {
      bool named = false;
      for (const std::string& w : b.warnings) {
        named = named || w.find(
                             "the cost of deleting output 'az' at every sample is not "
                             "computed: nothing gives its noise") == 0;
      }
      EXPECT_TRUE(named) << "no warning names az";
    } else {
      bool warned = false;
      for (const std::string& w : b.warnings) {
        warned = warned || (w.find("the deleted samples raised the Cramer-Rao sigma of") == 0 &&
                            w.find("Za (") != std::string::npos);
      }
      EXPECT_TRUE(warned) << "no warning names Za";
    }
  }
}

}  // namespace
}  // namespace mlid
