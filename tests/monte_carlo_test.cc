// SPDX-License-Identifier: Apache-2.0
// Seeded Monte Carlo runs of the output-error estimator on the nonlinear HFB-320 model
// with known truth: the scatter of the estimates must match the Cramér-Rao bounds the
// estimator reports for white measurement noise, and the Morelli-Klein corrected bounds
// for first-order coloured noise (for which the conventional bounds are too small).
#include "mlid/monte_carlo.h"

#include <gtest/gtest.h>

#include <Eigen/Core>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <iostream>
#include <memory>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "mlid/autodiff_model.h"
#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/estimation.h"
#include "mlid/manoeuvre.h"
#include "mlid/output_error.h"
#include "mlid/parameters.h"
#include "mlid/record.h"
#include "mlid/result_json.h"
#include "mlid/segment.h"
#include "mlid/simulation.h"
#include "reference_models.h"

namespace mlid {
namespace {

using Hfb320Model = AutoDiffModel<testing::Hfb320>;

constexpr int kNumParameters = testing::Hfb320::kNumParameters;
// 400 runs: s/σ is then known to about ±3.5 % (one standard error).
constexpr int kNumRuns = 400;
constexpr std::uint64_t kFirstSeed = 1000;
constexpr double kSampleTimeS = 0.1;
constexpr int kNumSamples = 601;

// Truth: the output-error estimates of reference case 1 (../shared/data/real/README.md).
Eigen::VectorXd TrueParameters() {
  Eigen::VectorXd p(kNumParameters);
  p << 0.1177579, -0.05174591, 0.2348460, -0.2047104, 0.3635490, 3.212322, 0.1344130, -0.01390447,
      -1.002411, -27.05704, -1.437065;
  return p;
}

// The README's start values of the same case, a few σ to many σ away from the truth.
Eigen::VectorXd StartParameters() {
  Eigen::VectorXd p(kNumParameters);
  p << 5.67516e-3, 7.72612e-3, 0.674256, -0.318267, 0.260317, 5.37576, 4.98218e-2, 1.89182e-2,
      -0.498586, -25.8439, -0.990687;
  return p;
}

// Measurement-noise σ: the square root of the reference case's diag R.
Eigen::VectorXd NoiseStdDev() {
  Eigen::VectorXd r(testing::Hfb320::kNumOutputs);
  r << 0.32596, 5.1762e-6, 1.4510e-4, 6.9339e-6, 6.2407e-5, 6.0382e-4, 4.7152e-2;
  return r.cwiseSqrt();
}

// Sum of signals about one trim value: the trim of the first, the deviations of all.
Eigen::VectorXd Compose(const std::vector<InputSignal>& signals, const Eigen::VectorXd& time_s) {
  Eigen::VectorXd u = Eigen::VectorXd::Constant(time_s.size(), signals.front().trim);
  for (const InputSignal& s : signals) {
    u += GenerateSignal(s, time_s) - Eigen::VectorXd::Constant(time_s.size(), s.trim);
  }
  return u;
}

InputSignal Signal(InputSignal::Shape shape, double trim, double amplitude, double start_s,
                   double pulse_s) {
  InputSignal s;
  s.shape = shape;
  s.trim = trim;
  s.amplitude = amplitude;
  s.start_s = start_s;
  s.pulse_s = pulse_s;
  return s;
}

// A generated manoeuvre (not the flight record) from the reference initial state:
// elevator 3211 and doublets about trim for the short period, thrust steps for the
// speed derivatives, and 60 s for the phugoid.
Segment Manoeuvre() {
  Segment segment;
  segment.name = "hfb320_monte_carlo";
  segment.sample_time_s = kSampleTimeS;
  segment.time_s = Eigen::VectorXd::LinSpaced(kNumSamples, 0.0, kSampleTimeS * (kNumSamples - 1));
  constexpr double kElevatorTrim = -0.0098;  // rad, q̇ ≈ 0 at x0 with the true parameters
  // N, V̇ ≈ 0 at x0 with the true parameters (the flight record flies 11.5-11.7 kN; its
  // ≈ 4.5 kPa column is the dynamic pressure, not the thrust).
  constexpr double kThrustTrim = 11900.0;
  using Shape = InputSignal::Shape;
  const Eigen::VectorXd elevator =
      Compose({Signal(Shape::k3211, kElevatorTrim, 0.025, 2.0, 1.0),
               Signal(Shape::kDoublet, kElevatorTrim, -0.025, 20.0, 1.5),
               Signal(Shape::k3211, kElevatorTrim, -0.02, 40.0, 0.8)},
              segment.time_s);
  const Eigen::VectorXd thrust = Compose({Signal(Shape::kStep, kThrustTrim, 1000.0, 12.0, 1.0),
                                          Signal(Shape::kStep, kThrustTrim, -2000.0, 30.0, 1.0),
                                          Signal(Shape::kStep, kThrustTrim, 1000.0, 48.0, 1.0)},
                                         segment.time_s);
  segment.inputs.resize(2, kNumSamples);
  segment.inputs.row(0) = elevator.transpose();
  segment.inputs.row(1) = thrust.transpose();
  segment.measurements = Eigen::MatrixXd::Zero(testing::Hfb320::kNumOutputs, kNumSamples);
  segment.initial_state.resize(4);
  segment.initial_state << 106.023, 0.111685, 0.104887, -0.00332659;
  segment.initial_state_free.assign(4, false);
  return segment;
}

OutputErrorOptions FullyConvergedOptions() {
  OutputErrorOptions options;
  options.noise = NoiseCovariance::kEstimatedDiagonal;
  options.optimizer.noise_determinant_tolerance = 0.0;
  // gᵀ M⁺ g ≈ Σ (distance to the minimum / σ)²: 1e-8 puts the iterate within 1e-4 σ.
  options.optimizer.newton_decrement_tolerance = 1e-8;
  options.optimizer.max_iterations = 100;
  return options;
}

ParameterSet StartSet(const ModelSignature& signature) {
  ParameterSet set;
  const Eigen::VectorXd start = StartParameters();
  for (int j = 0; j < kNumParameters; ++j) {
    Parameter p;
    p.name = signature.parameters[j];
    p.value = start[j];
    set.Add(p);
  }
  return set;
}

struct RunResult {
  std::uint64_t seed = 0;
  bool ok = false;
  std::string message;
  Eigen::VectorXd value, cramer_rao_sigma, corrected_sigma;
  // M⁻¹ [Σ_i Σ_j S_iᵀ R̂⁻¹ E(n_i n_jᵀ) R̂⁻¹ S_j] M⁻¹ with the true noise autocorrelation
  // E(n_i n_jᵀ) = diag(σ²) a^|i−j| in place of the residuals' (the Morelli-Klein sandwich
  // with the one quantity it must estimate known).
  Eigen::VectorXd true_noise_sigma;
};

// Σ_j a^|i−j| x_j for every i (columns of x are independent), by a forward and a
// backward first-order recursion.
Eigen::MatrixXd ExponentialToeplitzProduct(double a, const Eigen::MatrixXd& x) {
  Eigen::MatrixXd forward = x, backward = x;
  for (Eigen::Index i = 1; i < x.rows(); ++i) forward.row(i) += a * forward.row(i - 1);
  for (Eigen::Index i = x.rows() - 2; i >= 0; --i) backward.row(i) += a * backward.row(i + 1);
  return forward + backward - x;
}

Eigen::VectorXd TrueNoiseSigma(const Model& model, const Segment& segment,
                               const EstimationSummary& summary, double noise_time_constant_s) {
  const ModelSignature& sig = model.signature();
  const int ny = sig.num_outputs(), n = segment.num_samples();
  Eigen::VectorXd theta(kNumParameters);
  SensitivityPattern pattern;
  for (int j = 0; j < kNumParameters; ++j) {
    theta[j] = summary.parameters[j].value;
    pattern.parameters.push_back(j);
  }
  Simulator simulator(model, IntegratorOptions());
  Eigen::MatrixXd y, sensitivities;
  const SimulationStatus status =
      simulator.Simulate(segment, theta, segment.initial_state, &y, &pattern, &sensitivities);
  if (!status.ok) throw std::runtime_error("sensitivities at the estimate: " + status.message);
  const double a =
      noise_time_constant_s > 0.0 ? std::exp(-segment.sample_time_s / noise_time_constant_s) : 0.0;
  const Eigen::VectorXd sigma = NoiseStdDev();
  Eigen::MatrixXd middle = Eigen::MatrixXd::Zero(kNumParameters, kNumParameters);
  for (int m = 0; m < ny; ++m) {
    Eigen::MatrixXd g(n, kNumParameters);  // ∂y_m/∂θ, one row per sample
    for (int k = 0; k < n; ++k) g.row(k) = sensitivities.row(static_cast<Eigen::Index>(k) * ny + m);
    const double w = 1.0 / summary.noise_covariance(m, m);
    middle += w * w * sigma[m] * sigma[m] * g.transpose() * ExponentialToeplitzProduct(a, g);
  }
  const Eigen::MatrixXd covariance = summary.covariance * middle * summary.covariance;
  return covariance.diagonal().cwiseSqrt();
}

// The study of this file as a MonteCarloProblem (monte_carlo.h); `model` must outlive it.
MonteCarloProblem Problem(const Model& model, const Segment& manoeuvre,
                          double noise_time_constant_s) {
  MonteCarloProblem p;
  p.name = "HFB-320 Monte Carlo";
  p.model = std::shared_ptr<const Model>(std::shared_ptr<const Model>(), &model);
  p.start = StartSet(model.signature());
  p.truth = TrueParameters();
  p.segments = {manoeuvre};
  p.noise_std_dev = NoiseStdDev();
  p.noise_time_constant_s = noise_time_constant_s;
  p.options = FullyConvergedOptions();
  return p;
}

// Simulates the truth with seeded noise and estimates from the start values
// (EstimateMonteCarloSeed), then adds the σ of the sandwich with the true noise.
RunResult EstimateOnce(const Model& model, const Segment& manoeuvre, double noise_time_constant_s,
                       std::uint64_t seed) {
  RunResult run;
  run.seed = seed;
  try {
    std::vector<Segment> noisy;
    const EstimationSummary summary =
        EstimateMonteCarloSeed(Problem(model, manoeuvre, noise_time_constant_s), seed, &noisy);
    const Segment& segment = noisy.at(0);
    run.message = summary.message;
    if (!summary.converged()) return run;
    if (summary.free_labels.size() != static_cast<size_t>(kNumParameters)) {
      run.message = "expected 11 free variables, got " + std::to_string(summary.free_labels.size());
      return run;
    }
    run.value.resize(kNumParameters);
    run.cramer_rao_sigma.resize(kNumParameters);
    run.corrected_sigma.resize(kNumParameters);
    for (int j = 0; j < kNumParameters; ++j) {
      run.value[j] = summary.parameters[j].value;
      run.cramer_rao_sigma[j] = summary.parameters[j].cramer_rao_sigma;
      run.corrected_sigma[j] = summary.parameters[j].corrected_sigma;
    }
    run.true_noise_sigma = TrueNoiseSigma(model, segment, summary, noise_time_constant_s);
    run.ok = run.value.allFinite() && run.cramer_rao_sigma.allFinite() &&
             run.corrected_sigma.allFinite() && run.true_noise_sigma.allFinite();
    if (!run.ok) run.message += " (a non-finite estimate or σ)";
  } catch (const std::exception& e) {
    run.message = std::string("exception: ") + e.what();
  }
  return run;
}

// Runs seeds kFirstSeed .. kFirstSeed + runs − 1 on two threads (each its own estimator
// call; the model is shared).
std::vector<RunResult> MonteCarlo(const Model& model, const Segment& manoeuvre,
                                  double noise_time_constant_s, int runs) {
  std::vector<RunResult> results(runs);
  constexpr int kThreads = 2;
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      for (int i = t; i < runs; i += kThreads) {
        results[i] = EstimateOnce(model, manoeuvre, noise_time_constant_s, kFirstSeed + i);
      }
    });
  }
  for (std::thread& t : threads) t.join();
  return results;
}

struct Statistics {
  Eigen::VectorXd mean, sample_std_dev, mean_cramer_rao, mean_corrected, mean_true_noise;
  // (mean − truth) / (s/√N), and s over the mean of each σ.
  Eigen::VectorXd bias_score, cramer_rao_ratio, corrected_ratio, true_noise_ratio;
  std::string table;
};

Statistics Summarise(const std::vector<RunResult>& runs, const std::vector<std::string>& names) {
  const int n = static_cast<int>(runs.size());
  const Eigen::VectorXd truth = TrueParameters();
  Statistics s;
  s.mean = s.mean_cramer_rao = s.mean_corrected = s.mean_true_noise =
      Eigen::VectorXd::Zero(kNumParameters);
  for (const RunResult& r : runs) {
    s.mean += r.value / n;
    s.mean_cramer_rao += r.cramer_rao_sigma / n;
    s.mean_corrected += r.corrected_sigma / n;
    s.mean_true_noise += r.true_noise_sigma / n;
  }
  Eigen::VectorXd sum_squares = Eigen::VectorXd::Zero(kNumParameters);
  for (const RunResult& r : runs) sum_squares += (r.value - s.mean).cwiseAbs2();
  s.sample_std_dev = (sum_squares / (n - 1)).cwiseSqrt();
  s.bias_score = (s.mean - truth).cwiseQuotient(s.sample_std_dev) * std::sqrt(double(n));
  s.cramer_rao_ratio = s.sample_std_dev.cwiseQuotient(s.mean_cramer_rao);
  s.corrected_ratio = s.sample_std_dev.cwiseQuotient(s.mean_corrected);
  s.true_noise_ratio = s.sample_std_dev.cwiseQuotient(s.mean_true_noise);
  char line[256];
  std::snprintf(line, sizeof(line), "%-5s %11s %11s %10s %10s %10s %10s %7s %6s %6s %6s\n", "",
                "truth", "mean", "s", "σ_CR", "σ_corr", "σ_true", "bias", "s/CR", "s/corr",
                "s/true");
  s.table = std::string(line);
  for (int j = 0; j < kNumParameters; ++j) {
    std::snprintf(line, sizeof(line),
                  "%-5s %11.5g %11.5g %10.4g %10.4g %10.4g %10.4g %7.2f %6.3f %6.3f %6.3f\n",
                  names[j].c_str(), truth[j], s.mean[j], s.sample_std_dev[j], s.mean_cramer_rao[j],
                  s.mean_corrected[j], s.mean_true_noise[j], s.bias_score[j], s.cramer_rao_ratio[j],
                  s.corrected_ratio[j], s.true_noise_ratio[j]);
    s.table += line;
  }
  s.table +=
      "(σ columns: means over the runs; σ_true: the sandwich with the true noise "
      "autocorrelation; bias: (mean − truth)/(s/√N))\n";
  return s;
}

class MonteCarloTest : public ::testing::Test {
 protected:
  MonteCarloTest() : model_(testing::Hfb320::Signature()), manoeuvre_(Manoeuvre()) {}

  // Every run must converge; returns the statistics of the runs and prints their table.
  Statistics RunAll(double noise_time_constant_s) {
    const auto started = std::chrono::steady_clock::now();
    const std::vector<RunResult> runs =
        MonteCarlo(model_, manoeuvre_, noise_time_constant_s, kNumRuns);
    const double elapsed =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    bool all_ok = true;
    for (const RunResult& r : runs) {
      EXPECT_TRUE(r.ok) << "seed " << r.seed << " (noise τ = " << noise_time_constant_s
                        << " s): " << r.message;
      all_ok = all_ok && r.ok;
    }
    if (!all_ok) return {};
    Statistics stats = Summarise(runs, model_.signature().parameters);
    std::cout << kNumRuns << " runs (seeds " << kFirstSeed << "…" << kFirstSeed + kNumRuns - 1
              << "), noise τ = " << noise_time_constant_s << " s, " << elapsed << " s:\n"
              << stats.table;
    return stats;
  }

  Hfb320Model model_;
  Segment manoeuvre_;
};

TEST_F(MonteCarloTest, ManoeuvreStaysNearTrimAndExcitesEveryParameter) {
  Simulator simulator(model_, IntegratorOptions());
  Eigen::MatrixXd y, x;
  const SimulationStatus status = simulator.Simulate(
      manoeuvre_, TrueParameters(), manoeuvre_.initial_state, &y, nullptr, nullptr, &x);
  ASSERT_TRUE(status.ok) << status.message;
  const double v_min = x.row(0).minCoeff(), v_max = x.row(0).maxCoeff();
  const double alpha_min = x.row(1).minCoeff(), alpha_max = x.row(1).maxCoeff();
  const double q_max = x.row(3).cwiseAbs().maxCoeff();
  std::cout << "V in [" << v_min << ", " << v_max << "] m/s, alpha in [" << alpha_min << ", "
            << alpha_max << "] rad, |q| <= " << q_max << " rad/s\n";
  EXPECT_GT(v_min, 90.0);
  EXPECT_LT(v_max, 120.0);
  EXPECT_GT(alpha_min, 0.0);
  EXPECT_LT(alpha_max, 0.25);
  EXPECT_GT(q_max, 0.02) << "the elevator inputs barely excite the short period";

  // One noisy run: every σ reported, none far above the flight record's.
  const RunResult run = EstimateOnce(model_, manoeuvre_, 0.0, kFirstSeed);
  ASSERT_TRUE(run.ok) << run.message;
  Eigen::VectorXd record_sigma(kNumParameters);
  record_sigma << 3.227e-3, 2.800e-3, 6.385e-3, 1.962e-2, 1.724e-2, 3.941e-2, 5.114e-3, 4.724e-3,
      8.670e-3, 0.6812, 1.743e-2;
  for (int j = 0; j < kNumParameters; ++j) {
    EXPECT_LT(run.cramer_rao_sigma[j], 3.0 * record_sigma[j])
        << model_.signature().parameters[j] << ": σ_CR " << run.cramer_rao_sigma[j]
        << ", flight record " << record_sigma[j];
  }
}

// White noise with the reference R: the estimates are unbiased and scatter as the
// Cramér-Rao bounds say.
TEST_F(MonteCarloTest, WhiteNoiseScatterMatchesTheCramerRaoBounds) {
  const Statistics s = RunAll(0.0);
  ASSERT_FALSE(HasFailure()) << "every run must converge";
  const std::vector<std::string>& names = model_.signature().parameters;
  for (int j = 0; j < kNumParameters; ++j) {
    EXPECT_LE(std::abs(s.bias_score[j]), 3.0)
        << names[j] << ": mean " << s.mean[j] << ", truth " << TrueParameters()[j] << ", s/√N "
        << s.sample_std_dev[j] / std::sqrt(double(kNumRuns));
    EXPECT_GE(s.cramer_rao_ratio[j], 0.7)
        << names[j] << ": s " << s.sample_std_dev[j] << ", mean σ_CR " << s.mean_cramer_rao[j];
    EXPECT_LE(s.cramer_rao_ratio[j], 1.4)
        << names[j] << ": s " << s.sample_std_dev[j] << ", mean σ_CR " << s.mean_cramer_rao[j];
    // On white residuals the correction must not spoil the bounds either.
    EXPECT_GE(s.corrected_ratio[j], 0.7) << names[j] << ": s " << s.sample_std_dev[j]
                                         << ", mean corrected σ " << s.mean_corrected[j];
    EXPECT_LE(s.corrected_ratio[j], 1.4) << names[j] << ": s " << s.sample_std_dev[j]
                                         << ", mean corrected σ " << s.mean_corrected[j];
  }
}

// First-order coloured noise of the same variance: the conventional bounds are several
// times too small and the Morelli-Klein corrected bounds account for the scatter.
//
// Known limitation, measured here with 400 seeds: the corrected σ of the parameters whose
// sensitivities are slow (C_D0, C_DV, C_L0, C_LV, C_m0, C_mV: bias-like, V ≈ V0) is
// 25-40 % too small for white and coloured noise alike (s/σ_corr 1.25-1.39), while the
// same sandwich with the true noise autocorrelation is right (s/σ_true 0.95-1.06). The
// residual autocorrelations that stand in for the noise's lack exactly the low-frequency
// content the fit absorbed. s/σ_corr ≤ 1.4 therefore holds with little margin; a change
// that moves it past 1.4 is a real regression of the correction, not bad luck.
TEST_F(MonteCarloTest, ColouredNoiseNeedsTheCorrectedBounds) {
  constexpr double kTimeConstantS = 0.5;
  const Statistics s = RunAll(kTimeConstantS);
  ASSERT_FALSE(HasFailure()) << "every run must converge";
  const std::vector<std::string>& names = model_.signature().parameters;
  for (int j = 0; j < kNumParameters; ++j) {
    EXPECT_LE(std::abs(s.bias_score[j]), 3.0)
        << names[j] << ": mean " << s.mean[j] << ", truth " << TrueParameters()[j] << ", s/√N "
        << s.sample_std_dev[j] / std::sqrt(double(kNumRuns));
    EXPECT_GT(s.cramer_rao_ratio[j], 1.5)
        << names[j] << ": s " << s.sample_std_dev[j] << ", mean σ_CR " << s.mean_cramer_rao[j]
        << ": the coloured noise should make the conventional bound clearly too small";
    EXPECT_GE(s.corrected_ratio[j], 0.7) << names[j] << ": s " << s.sample_std_dev[j]
                                         << ", mean corrected σ " << s.mean_corrected[j];
    EXPECT_LE(s.corrected_ratio[j], 1.4) << names[j] << ": s " << s.sample_std_dev[j]
                                         << ", mean corrected σ " << s.mean_corrected[j];
    // The sandwich itself (estimator's M⁻¹ and sensitivities, true noise) is exact to
    // sampling error: ±0.15 is about 4 standard errors of s/σ with 400 runs.
    EXPECT_NEAR(s.true_noise_ratio[j], 1.0, 0.15)
        << names[j] << ": s " << s.sample_std_dev[j] << ", mean σ with the true noise "
        << s.mean_true_noise[j];
  }
}

// RunMonteCarlo (monte_carlo.h), the study `mlid montecarlo` runs: each run is the seed's
// own estimate, the statistics are those of this file's Summarise, and the JSON is the
// same for any thread count.
TEST_F(MonteCarloTest, RunMonteCarloGivesEachSeedsEstimateAndItsStatistics) {
  const MonteCarloProblem problem = Problem(model_, manoeuvre_, 0.0);
  MonteCarloOptions options;
  options.num_seeds = 6;
  options.first_seed = kFirstSeed;
  options.num_threads = 1;
  const MonteCarloSummary one = RunMonteCarlo(problem, options);
  options.num_threads = 3;
  const MonteCarloSummary three = RunMonteCarlo(problem, options);
  EXPECT_EQ(MonteCarloJson(one), MonteCarloJson(three));
  ASSERT_EQ(one.runs.size(), 6u);
  EXPECT_EQ(one.num_converged, 6);
  EXPECT_EQ(one.num_failed, 0);
  ASSERT_EQ(one.parameters.size(), static_cast<size_t>(kNumParameters));

  std::vector<RunResult> runs;
  for (const MonteCarloRun& r : one.runs) {
    const RunResult own = EstimateOnce(model_, manoeuvre_, 0.0, r.seed);
    ASSERT_TRUE(own.ok) << own.message;
    for (int j = 0; j < kNumParameters; ++j) {
      EXPECT_EQ(r.value[j], own.value[j]) << "seed " << r.seed << ", " << one.parameters[j].name;
      EXPECT_EQ(r.cramer_rao_sigma[j], own.cramer_rao_sigma[j]);
    }
    runs.push_back(own);
  }
  const Statistics s = Summarise(runs, model_.signature().parameters);
  const Eigen::VectorXd truth = TrueParameters();
  for (int j = 0; j < kNumParameters; ++j) {
    const MonteCarloParameter& m = one.parameters[j];
    EXPECT_EQ(m.name, model_.signature().parameters[j]);
    EXPECT_EQ(m.truth, truth[j]);
    EXPECT_NEAR(m.mean, s.mean[j], 1e-12 * std::abs(s.mean[j]));
    EXPECT_NEAR(m.std_dev, s.sample_std_dev[j], 1e-9 * s.sample_std_dev[j]);
    EXPECT_NEAR(m.mean_sigma, s.mean_cramer_rao[j], 1e-12 * s.mean_cramer_rao[j]);
    EXPECT_NEAR(m.bias_score, s.bias_score[j], 1e-6);
    EXPECT_NEAR(m.ratio, s.cramer_rao_ratio[j], 1e-9);
    int covered = 0;
    for (const RunResult& r : runs) {
      covered += std::abs(r.value[j] - truth[j]) <= 2.0 * r.cramer_rao_sigma[j] ? 1 : 0;
    }
    EXPECT_EQ(m.coverage, covered / 6.0) << m.name;
  }
  EXPECT_NE(one.FullReport().find("6 converged, 0 not"), std::string::npos) << one.FullReport();
}

// Seeds that do not converge are counted and listed, never averaged in.
TEST_F(MonteCarloTest, RunMonteCarloReportsSeedsThatDoNotConverge) {
  MonteCarloProblem problem = Problem(model_, manoeuvre_, 0.0);
  problem.options.optimizer.max_iterations = 1;
  MonteCarloOptions options;
  options.num_seeds = 3;
  options.first_seed = 7;
  const MonteCarloSummary s = RunMonteCarlo(problem, options);
  EXPECT_EQ(s.num_converged, 0);
  EXPECT_EQ(s.num_failed, 3);
  for (const MonteCarloParameter& m : s.parameters) EXPECT_TRUE(std::isnan(m.mean)) << m.name;
  const std::string report = s.FullReport();
  EXPECT_NE(report.find("not converged (left out of the statistics)"), std::string::npos) << report;
  EXPECT_NE(report.find("seed 9: "), std::string::npos) << report;
  EXPECT_NE(MonteCarloJson(s).find("\"num_failed\": 3"), std::string::npos);
  options.num_seeds = 1;
  EXPECT_THROW(RunMonteCarlo(problem, options), InputError);
}

// The problem of a case file: with a result, its estimates are the truth and √diag R the
// noise; without, the case's start values and the RMS of its records about them.
TEST(MonteCarloCase, TruthAndNoiseComeFromTheResultOrTheCase) {
  const std::string example = std::string(MLID_SOURCE_DIR) + "/examples/hfb320";
  CaseDefinition c = LoadCaseFile(example + "/estimate.toml");
  const MonteCarloProblem plain = MonteCarloProblemFromCase(c);
  EXPECT_EQ(plain.truth, c.parameters.values());
  const ModelSignature& sig = c.estimation_model->signature();
  Simulator simulator(*c.estimation_model, c.options.integrator);
  Eigen::MatrixXd y;
  ASSERT_TRUE(simulator.Simulate(c.segments[0], plain.truth, c.segments[0].initial_state, &y).ok);
  ASSERT_EQ(c.segments.size(), 1u);
  for (int i = 0; i < sig.num_outputs(); ++i) {
    const double rms = std::sqrt((c.segments[0].measurements.row(i) - y.row(i)).squaredNorm() /
                                 c.segments[0].num_samples());
    EXPECT_NEAR(plain.noise_std_dev[i], rms, 1e-12 * rms) << sig.outputs[i];
  }

  const EstimationSummary fit =
      EstimateOutputError(*c.estimation_model, c.parameters, c.segments, c.options);
  ASSERT_TRUE(fit.converged()) << fit.message;
  const std::string dir = ::testing::TempDir() + "/monte_carlo_case";
  std::filesystem::create_directories(dir);
  WriteResultJson(dir + "/fit.json", fit, c.options, Provenance());
  const MonteCarloProblem fitted = MonteCarloProblemFromCase(c, dir + "/fit.json");
  for (int j = 0; j < sig.num_parameters(); ++j) {
    EXPECT_EQ(fitted.truth[j], fit.parameters[j].value) << sig.parameters[j];
  }
  for (int i = 0; i < sig.num_outputs(); ++i) {
    EXPECT_NEAR(fitted.noise_std_dev[i], std::sqrt(fit.noise_covariance(i, i)),
                1e-12 * std::sqrt(fit.noise_covariance(i, i)));
  }
  EXPECT_NE(fitted.noise_source.find("fit.json"), std::string::npos);

  CaseDefinition fe = c;
  fe.method = EstimationMethod::kFilterError;
  try {
    MonteCarloProblemFromCase(fe);
    ADD_FAILURE() << "a filter-error case was accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("output-error"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace mlid
