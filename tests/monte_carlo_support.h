// SPDX-License-Identifier: Apache-2.0
// Helpers shared by the seeded Monte Carlo tests of the filter-error estimators
// (tests/filter_error_monte_carlo_test.cc, tests/filter_error_extended_monte_carlo_test.cc):
// the HFB-320 manoeuvre, start values, the bias and σ-ratio statistics over the runs, their
// table, and the consistency criterion. See docs/validation.md.
#ifndef MLID_TESTS_MONTE_CARLO_SUPPORT_H_
#define MLID_TESTS_MONTE_CARLO_SUPPORT_H_

#include <gtest/gtest.h>

#include <Eigen/Core>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "mlid/manoeuvre.h"
#include "mlid/monte_carlo.h"
#include "mlid/parameters.h"
#include "mlid/segment.h"

namespace mlid::testing {

/// Start values of θ: θ_j (1 − start_factor) for even j, θ_j (1 + start_factor) for odd j.
inline ParameterSet ThetaStart(const std::vector<std::string>& names, const Eigen::VectorXd& theta,
                               double start_factor) {
  ParameterSet p;
  for (int j = 0; j < theta.size(); ++j) {
    p.Add({names[j], theta[j] * (j % 2 ? 1.0 + start_factor : 1.0 - start_factor)});
  }
  return p;
}

/// The process-noise elements "f11" … "fnn": the free ones start at `start`, the others
/// are held at 0; all bounded below by 0 (F enters as F Fᵀ: the sign is not identifiable).
inline ParameterSet ProcessStart(const std::vector<bool>& free, double start) {
  ParameterSet p;
  for (int i = 0; i < static_cast<int>(free.size()); ++i) {
    Parameter f;
    f.name = "f" + std::to_string(i + 1) + std::to_string(i + 1);
    f.free = free[i];
    f.value = f.free ? start : 0.0;
    f.lower = 0.0;
    p.Add(f);
  }
  return p;
}

/// Sample statistics of N estimates of a vector with known truth.
struct Statistics {
  Eigen::VectorXd mean, sample_std_dev, mean_sigma;
  Eigen::VectorXd bias_score;  // (mean − truth) / (s / √N)
  Eigen::VectorXd ratio;       // s / mean σ
};

/// `values` and `sigmas` hold one estimate and its Cramér-Rao σ per run: the statistics of
/// SummariseMonteCarloRuns (monte_carlo.h, what `mlid montecarlo` reports).
inline Statistics Summarise(const std::vector<Eigen::VectorXd>& values,
                            const std::vector<Eigen::VectorXd>& sigmas,
                            const Eigen::VectorXd& truth) {
  std::vector<MonteCarloRun> runs(values.size());
  for (size_t r = 0; r < values.size(); ++r) {
    runs[r].converged = true;
    runs[r].value = values[r];
    runs[r].cramer_rao_sigma = sigmas[r];
  }
  const std::vector<MonteCarloParameter> p = SummariseMonteCarloRuns(
      std::vector<std::string>(static_cast<size_t>(truth.size())), truth, runs, 2.0);
  Statistics s;
  const Eigen::Index n = truth.size();
  s.mean.resize(n);
  s.sample_std_dev.resize(n);
  s.mean_sigma.resize(n);
  s.bias_score.resize(n);
  s.ratio.resize(n);
  for (Eigen::Index j = 0; j < n; ++j) {
    s.mean[j] = p[j].mean;
    s.sample_std_dev[j] = p[j].std_dev;
    s.mean_sigma[j] = p[j].mean_sigma;
    s.bias_score[j] = p[j].bias_score;
    s.ratio[j] = p[j].ratio;
  }
  return s;
}

inline void PrintTable(const char* title, const Statistics& s, const Eigen::VectorXd& truth,
                       const std::vector<std::string>& names) {
  std::printf("%s\n%-5s %12s %12s %11s %11s %8s %6s\n", title, "", "truth", "mean", "s", "mean σ",
              "bias", "s/σ");
  for (Eigen::Index j = 0; j < truth.size(); ++j) {
    std::printf("%-5s %12.6g %12.6g %11.4g %11.4g %8.2f %6.3f\n", names[j].c_str(), truth[j],
                s.mean[j], s.sample_std_dev[j], s.mean_sigma[j], s.bias_score[j], s.ratio[j]);
  }
  std::printf("(bias: (mean − truth) / (s/√N); σ: the estimator's Cramér-Rao bound)\n");
}

/// The criterion on an estimator's estimates: |bias| ≤ 3 s/√N and 0.7 ≤ s/σ ≤ 1.4
/// for every entry of `truth`.
inline void ExpectConsistent(const Statistics& s, const Eigen::VectorXd& truth,
                             const std::vector<std::string>& names, int num_runs) {
  for (Eigen::Index j = 0; j < truth.size(); ++j) {
    const std::string& name = names[j];
    EXPECT_LE(std::abs(s.bias_score[j]), 3.0)
        << name << ": mean " << s.mean[j] << ", truth " << truth[j] << ", s/√N "
        << s.sample_std_dev[j] / std::sqrt(double(num_runs));
    EXPECT_GE(s.ratio[j], 0.7) << name << ": s " << s.sample_std_dev[j] << ", mean σ "
                               << s.mean_sigma[j];
    EXPECT_LE(s.ratio[j], 1.4) << name << ": s " << s.sample_std_dev[j] << ", mean σ "
                               << s.mean_sigma[j];
  }
}

/// HFB-320 longitudinal manoeuvre (60 s at 0.1 s, 3-2-1-1s and a doublet on the elevator,
/// thrust steps) flown `repeats` times in a row: 600 · repeats + 1 samples about the trim
/// of tests/monte_carlo_test.cc, initial state (V, α, θ, q) known; zero measurements.
inline Segment Hfb320Manoeuvre(int repeats = 1) {
  Segment segment;
  const int n = 600 * repeats + 1;
  const double dt = 0.1;
  segment.name = "hfb320-process-noise";
  segment.sample_time_s = dt;
  segment.time_s = Eigen::VectorXd::LinSpaced(n, 0.0, dt * (n - 1));
  auto signal = [&](InputSignal::Shape shape, double trim, double amplitude, double start_s,
                    double pulse_s) {
    InputSignal s;
    s.shape = shape;
    s.trim = trim;
    s.amplitude = amplitude;
    s.start_s = start_s;
    s.pulse_s = pulse_s;
    return Eigen::VectorXd(GenerateSignal(s, segment.time_s).array() - trim);
  };
  using Shape = InputSignal::Shape;
  constexpr double kElevatorTrim = -0.0098, kThrustTrim = 11900.0;  // as monte_carlo_test.cc
  Eigen::VectorXd elevator = Eigen::VectorXd::Constant(n, kElevatorTrim);
  Eigen::VectorXd thrust = Eigen::VectorXd::Constant(n, kThrustTrim);
  for (int r = 0; r < repeats; ++r) {
    const double t0 = 60.0 * r;
    elevator += signal(Shape::k3211, kElevatorTrim, 0.025, t0 + 2.0, 1.0) +
                signal(Shape::kDoublet, kElevatorTrim, -0.025, t0 + 20.0, 1.5) +
                signal(Shape::k3211, kElevatorTrim, -0.02, t0 + 40.0, 0.8);
    thrust += signal(Shape::kStep, kThrustTrim, 1000.0, t0 + 12.0, 1.0) +
              signal(Shape::kStep, kThrustTrim, -2000.0, t0 + 30.0, 1.0) +
              signal(Shape::kStep, kThrustTrim, 1000.0, t0 + 48.0, 1.0);
  }
  segment.inputs.resize(2, n);
  segment.inputs.row(0) = elevator.transpose();
  segment.inputs.row(1) = thrust.transpose();
  segment.measurements = Eigen::MatrixXd::Zero(7, n);
  segment.initial_state.resize(4);
  segment.initial_state << 106.023, 0.111685, 0.104887, -0.00332659;
  segment.initial_state_free.assign(4, false);
  return segment;
}

}  // namespace mlid::testing

#endif  // MLID_TESTS_MONTE_CARLO_SUPPORT_H_
