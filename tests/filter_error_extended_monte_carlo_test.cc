// SPDX-License-Identifier: Apache-2.0
// Seeded Monte Carlo runs of the time-varying filter-error estimator (the extended Kalman
// filter with R = diag(σ²) estimated as ln σ_i; FilterErrorOptions::Filter::kExtended,
// docs/filter-error-ekf.md) on HFB-320 records drawn exactly as that filter assumes them:
//
//   x_{k+1} = Φ(x_k, u_k, u_{k+1}, θ) + F √Δt ξ_k,   z_k = h(x_k, u_k, θ) + v_k,
//
// Φ the integrator's one-sample RK4 map (SimulateWithProcessNoise with one substep, whose
// increment after the step has the covariance Q = F Fᵀ Δt of eq. E3), ξ_k ~ N(0, I) and
// v_k ~ N(0, diag(σ²)) white. The estimates of θ, the free f_ii and ln σ_i must be unbiased
// and scatter as their Cramér-Rao bounds say; output error on the same records is shown
// against the same truth. See docs/validation.md.
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "mlid/autodiff_model.h"
#include "mlid/estimation.h"
#include "mlid/filter_error.h"
#include "mlid/output_error.h"
#include "mlid/parameters.h"
#include "mlid/process_noise_shaping.h"
#include "mlid/segment.h"
#include "monte_carlo_support.h"
#include "reference_models.h"

namespace mlid {
namespace {

using testing::Statistics;

// One Monte Carlo configuration: truth, noise, starts and the number of runs.
struct Case {
  std::shared_ptr<const Model> model;
  Segment manoeuvre;
  Eigen::VectorXd theta;            // true θ
  Eigen::VectorXd process_noise;    // true f_ii (nx) [state unit / √s]
  std::vector<bool> process_free;   // which f_ii are estimated
  Eigen::VectorXd measurement_std;  // true σ_i (ny) [output unit]
  // Closed loop when the gain is non-empty: the manoeuvre's inputs are the commands and
  // u_k = u_cmd,k + G (z_{k−1} − z_ref) (one-sample delay) the record's inputs.
  OutputFeedback feedback;
  double start_factor = 0.1;     // θ starts at θ (1 ∓ start_factor)
  double process_start = 0.002;  // start of the free f_ii
  // Start of σ_i.
  enum class SigmaStart {
    kEstimatorDefault,      // the RMS of the output-error residuals at the start point
    kOutputErrorResiduals,  // the RMS of the output-error residuals at its solution
                            // (seed 11000: not converged after 100 iterations)
    kTruth,
    kTenTimesTruth,
  };
  SigmaStart sigma_start = SigmaStart::kEstimatorDefault;
  // The filter-error estimator: the EKF, or the steady-state filter of the exact DARE
  // (the same variables, likelihood and optimiser, a constant gain).
  FilterErrorOptions::Filter filter = FilterErrorOptions::Filter::kExtended;
  int num_runs = 0;
  std::uint64_t first_seed = 0;
};

struct RunResult {
  bool ok = false;
  std::string message;
  int fe_iterations = 0;
  double fe_seconds = 0.0, oe_seconds = 0.0, fe_cost = 0.0;
  // Extended filter error: θ, the free f_ii, ln σ_i; output error: θ.
  Eigen::VectorXd fe_value, fe_sigma, oe_value, oe_sigma;
};

// Closed-loop record: the loop is stepped one sample at a time, each interval [t_k, t_k+1]
// by SimulateWithProcessNoise (one substep, the same Φ and increment as the open-loop
// records) once u_{k+1} = u_cmd,k+1 + G (z_k − z_ref) is known; z_k = h(x_k, u_k) + v_k.
bool SimulateClosedLoop(const Case& c, std::uint64_t seed, Segment* record, std::string* message) {
  const Model& model = *c.model;
  const int n = c.manoeuvre.num_samples(), ny = model.signature().num_outputs();
  std::unique_ptr<ModelEvaluator> evaluator = model.NewEvaluator();
  std::mt19937_64 rng(seed + 1000000);
  std::normal_distribution<double> normal(0.0, 1.0);
  record->measurements.resize(ny, n);
  record->inputs = c.manoeuvre.inputs;
  Eigen::VectorXd x = c.manoeuvre.initial_state;
  Segment interval;
  interval.name = c.manoeuvre.name;
  interval.sample_time_s = c.manoeuvre.sample_time_s;
  interval.initial_state_free = c.manoeuvre.initial_state_free;
  ProcessNoise process;
  process.spectral_density_sqrt = c.process_noise;
  process.substeps = 1;
  Eigen::MatrixXd outputs, states;
  for (int k = 0; k < n; ++k) {
    ModelPoint p;
    p.time_s = c.manoeuvre.time_s[k] - c.manoeuvre.time_s[0];
    p.state = x.data();
    p.input = record->inputs.col(k).data();
    p.parameters = c.theta.data();
    if (!evaluator->Outputs(p, record->measurements.col(k).data(), {})) {
      *message = "closed loop: the outputs cannot be evaluated at sample " + std::to_string(k);
      return false;
    }
    for (int i = 0; i < ny; ++i) record->measurements(i, k) += c.measurement_std[i] * normal(rng);
    if (k + 1 == n) break;
    record->inputs.col(k + 1) +=
        c.feedback.gain * (record->measurements.col(k) - c.feedback.reference);
    interval.time_s = c.manoeuvre.time_s.segment(k, 2);
    interval.inputs = record->inputs.middleCols(k, 2);
    interval.initial_state = x;
    process.seed = seed * 10007 + k;
    if (!SimulateWithProcessNoise(model, c.theta, interval, process, MeasurementNoise(), &outputs,
                                  &states, message)) {
      return false;
    }
    x = states.col(1);
  }
  return true;
}

RunResult EstimateOnce(const Case& c, std::uint64_t seed) {
  const Model& model = *c.model;
  const ModelSignature& sig = model.signature();
  const int np = sig.num_parameters(), nx = sig.num_states(), ny = sig.num_outputs();
  RunResult run;
  Segment segment = c.manoeuvre;
  if (c.feedback.gain.size() > 0) {
    if (!SimulateClosedLoop(c, seed, &segment, &run.message)) return run;
  } else {
    ProcessNoise process;
    process.spectral_density_sqrt = c.process_noise;
    process.substeps = 1;  // the filter's own Φ and Q = F Fᵀ Δt
    process.seed = seed;
    MeasurementNoise measurement;
    measurement.std_dev = c.measurement_std;
    measurement.seed = seed + 1000000;
    if (!SimulateWithProcessNoise(model, c.theta, c.manoeuvre, process, measurement,
                                  &segment.measurements, nullptr, &run.message)) {
      return run;
    }
  }
  const ParameterSet theta_start = testing::ThetaStart(sig.parameters, c.theta, c.start_factor);
  // Output error first: its answer is shown against the truth, and its residual RMS is the
  // EKF's start of σ_i (kOutputErrorResiduals), as a user would start the filter-error run.
  OutputErrorOptions oe_options;
  oe_options.optimizer.noise_determinant_tolerance = 0.0;
  // Closed-loop records converge linearly near the end (seed 12006: decrement 1e-6 after 86
  // iterations, J then within 5e-7 of its minimum).
  oe_options.optimizer.newton_decrement_tolerance = 1e-6;
  oe_options.optimizer.max_iterations = 300;
  oe_options.coloured_residual_correction = false;
  auto started = std::chrono::steady_clock::now();
  const EstimationSummary oe = EstimateOutputError(model, theta_start, {segment}, oe_options);
  run.oe_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  if (!oe.converged()) {
    run.message = "output error: " + oe.message;
    return run;
  }
  FilterErrorOptions fe_options;
  fe_options.filter = c.filter;
  for (int i = 0; i < ny; ++i) {
    switch (c.sigma_start) {
      case Case::SigmaStart::kEstimatorDefault:
        break;
      case Case::SigmaStart::kOutputErrorResiduals:
        fe_options.extended.measurement_noise_sigma.push_back(std::sqrt(oe.noise_covariance(i, i)));
        break;
      case Case::SigmaStart::kTruth:
        fe_options.extended.measurement_noise_sigma.push_back(c.measurement_std[i]);
        break;
      case Case::SigmaStart::kTenTimesTruth:
        fe_options.extended.measurement_noise_sigma.push_back(10.0 * c.measurement_std[i]);
        break;
    }
  }
  started = std::chrono::steady_clock::now();
  const EstimationSummary fe = EstimateFilterError(
      model, theta_start, testing::ProcessStart(c.process_free, c.process_start), {segment},
      fe_options);
  run.fe_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  run.fe_iterations = fe.iterations;
  run.fe_cost = fe.final_cost;
  if (!fe.converged()) {
    run.message = "extended filter error: " + fe.message;
    return run;
  }
  std::vector<double> value, sigma;
  for (int j = 0; j < np + nx + ny; ++j) {
    if (j >= np && j < np + nx && !c.process_free[j - np]) continue;
    value.push_back(fe.parameters[j].value);
    sigma.push_back(fe.parameters[j].cramer_rao_sigma);
  }
  run.fe_value = Eigen::Map<const Eigen::VectorXd>(value.data(), value.size());
  run.fe_sigma = Eigen::Map<const Eigen::VectorXd>(sigma.data(), sigma.size());
  run.oe_value.resize(np);
  run.oe_sigma.resize(np);
  for (int j = 0; j < np; ++j) {
    run.oe_value[j] = oe.parameters[j].value;
    run.oe_sigma[j] = oe.parameters[j].cramer_rao_sigma;
  }
  run.ok = run.fe_value.allFinite() && run.fe_sigma.allFinite() && run.oe_value.allFinite() &&
           run.oe_sigma.allFinite();
  if (!run.ok) run.message = "a non-finite estimate or σ";
  return run;
}

struct Outcome {
  Statistics fe, oe;
  std::vector<std::string> fe_names, oe_names;
  Eigen::VectorXd fe_truth;
  int num_theta = 0, num_f = 0;  // fe rows: θ, then the free f_ii, then ln σ_i
};

// Runs every seed (all must converge), prints both tables and returns them.
Outcome RunCase(const Case& c) {
  const auto started = std::chrono::steady_clock::now();
  const ModelSignature& sig = c.model->signature();
  std::vector<Eigen::VectorXd> fe_values, fe_sigmas, oe_values, oe_sigmas;
  int iterations = 0;
  double fe_seconds = 0.0, oe_seconds = 0.0;
  Outcome out;
  for (int r = 0; r < c.num_runs; ++r) {
    const RunResult run = EstimateOnce(c, c.first_seed + r);
    EXPECT_TRUE(run.ok) << "seed " << c.first_seed + r << ": " << run.message;
    if (!run.ok) return out;
    iterations += run.fe_iterations;
    fe_seconds += run.fe_seconds;
    oe_seconds += run.oe_seconds;
    fe_values.push_back(run.fe_value);
    fe_sigmas.push_back(run.fe_sigma);
    oe_values.push_back(run.oe_value);
    oe_sigmas.push_back(run.oe_sigma);
  }
  const double elapsed =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  const bool ekf = c.filter == FilterErrorOptions::Filter::kExtended;
  std::printf(
      "%d runs (seeds %llu…%llu), %.1f s (%s %.2f s, output error %.2f s per run); filter "
      "error: %.1f iterations on average\n",
      c.num_runs, (unsigned long long)c.first_seed,
      (unsigned long long)(c.first_seed + c.num_runs - 1), elapsed,
      ekf ? "EKF" : "exact steady state", fe_seconds / c.num_runs, oe_seconds / c.num_runs,
      double(iterations) / c.num_runs);
  out.oe_names = sig.parameters;
  out.fe_names = out.oe_names;
  std::vector<double> truth(c.theta.data(), c.theta.data() + c.theta.size());
  out.num_theta = static_cast<int>(c.theta.size());
  for (int i = 0; i < c.process_noise.size(); ++i) {
    if (!c.process_free[i]) continue;
    out.fe_names.push_back("f" + std::to_string(i + 1) + std::to_string(i + 1));
    truth.push_back(c.process_noise[i]);
    ++out.num_f;
  }
  for (int i = 0; i < sig.num_outputs(); ++i) {
    out.fe_names.push_back("lnσ_" + sig.outputs[i]);
    truth.push_back(std::log(c.measurement_std[i]));
  }
  out.fe_truth = Eigen::Map<const Eigen::VectorXd>(truth.data(), truth.size());
  out.fe = testing::Summarise(fe_values, fe_sigmas, out.fe_truth);
  out.oe = testing::Summarise(oe_values, oe_sigmas, c.theta);
  testing::PrintTable(ekf ? "extended filter error (EKF, R estimated)"
                          : "exact steady-state filter error (DARE, R estimated)",
                      out.fe, out.fe_truth, out.fe_names);
  testing::PrintTable("output error (same records)", out.oe, c.theta, out.oe_names);
  return out;
}

// The criterion on θ and the free f_ii (the first rows of the filter-error table).
void ExpectThetaAndProcessNoiseConsistent(const Outcome& o, int num_runs) {
  const int m = o.num_theta + o.num_f;
  Statistics head;
  head.mean = o.fe.mean.head(m);
  head.sample_std_dev = o.fe.sample_std_dev.head(m);
  head.mean_sigma = o.fe.mean_sigma.head(m);
  head.bias_score = o.fe.bias_score.head(m);
  head.ratio = o.fe.ratio.head(m);
  testing::ExpectConsistent(head, o.fe_truth.head(m),
                            std::vector<std::string>(o.fe_names.begin(), o.fe_names.begin() + m),
                            num_runs);
}

// ---------------------------------------------------------------------------------------
// HFB-320 (nonlinear): θ of the published filter-error table of reference case 1
// (../shared/data/real/README.md; FVSysID ml_fem2), process noise on α and q at the
// published f22 and f44, measurement noise at R_meas = diag((I − C K) B), the published
// steady-state solution's measurement noise (docs/filter-error-ekf.md §9).
Case Hfb320Case(int repeats) {
  Case c;
  c.model = std::make_shared<AutoDiffModel<testing::Hfb320>>(testing::Hfb320::Signature());
  c.manoeuvre = testing::Hfb320Manoeuvre(repeats);
  c.theta.resize(11);
  c.theta << 0.122688, -0.0644969, 0.320055, -0.0929113, 0.148726, 4.32785, 0.111905, 0.00395154,
      -0.967854, -34.7098, -1.52913;
  c.process_noise.resize(4);
  c.process_noise << 0.0, 2.42099e-3, 0.0, 1.73778e-3;
  c.process_free = {false, true, false, true};
  c.measurement_std.resize(7);
  c.measurement_std << 2.85e-3, 5.02e-7, 1.30e-7, 4.30e-8, 2.60e-5, 3.40e-4, 1.67e-2;
  c.measurement_std = c.measurement_std.cwiseSqrt();
  c.num_runs = 50;
  c.first_seed = 11000;
  return c;
}

// Closed loop: a pitch damper δe_k = δe_cmd,k + k_q (q_m,k−1 − q_trim) on the measured pitch
// rate, one-sample delay; the surface deflection is the recorded input.
Case Hfb320ClosedLoopCase(int repeats, double k_q) {
  Case c = Hfb320Case(repeats);
  c.feedback.gain = Eigen::MatrixXd::Zero(2, 7);
  c.feedback.gain(0, 3) = k_q;  // [rad/(rad/s)] = [s]
  c.feedback.reference = Eigen::VectorXd::Zero(7);
  c.first_seed = 12000;
  return c;
}

// The records are drawn as the EKF assumes them: with one substep, x_{k+1} − Φ(x_k) is
// F √Δt ξ_k exactly (Φ by the same routine with F = 0 on the interval), zero on V and θ, and
// white with the variance f_ii² Δt of eq. E3 on α and q.
TEST(FilterErrorExtendedMonteCarlo, RecordsHaveTheFiltersProcessNoise) {
  const Case c = Hfb320Case(1);
  const int n = c.manoeuvre.num_samples();
  ProcessNoise process;
  process.spectral_density_sqrt = c.process_noise;
  process.substeps = 1;
  process.seed = 99;
  Eigen::MatrixXd z, x, z1, x1;
  std::string message;
  ASSERT_TRUE(SimulateWithProcessNoise(*c.model, c.theta, c.manoeuvre, process, MeasurementNoise(),
                                       &z, &x, &message))
      << message;
  ProcessNoise none;
  none.substeps = 1;
  Segment interval = c.manoeuvre;
  Eigen::MatrixXd w(4, n - 1);
  for (int k = 0; k + 1 < n; ++k) {
    interval.time_s = c.manoeuvre.time_s.segment(k, 2);
    interval.inputs = c.manoeuvre.inputs.middleCols(k, 2);
    interval.measurements.resize(0, 0);
    interval.initial_state = x.col(k);
    ASSERT_TRUE(SimulateWithProcessNoise(*c.model, c.theta, interval, none, MeasurementNoise(), &z1,
                                         &x1, &message))
        << message;
    w.col(k) = x.col(k + 1) - x1.col(1);
  }
  const double dt = c.manoeuvre.sample_time_s;
  EXPECT_EQ(w.row(0).cwiseAbs().maxCoeff(), 0.0);
  EXPECT_EQ(w.row(2).cwiseAbs().maxCoeff(), 0.0);
  for (int i : {1, 3}) {
    const double mean = w.row(i).mean();
    const double s = std::sqrt((w.row(i).array() - mean).square().sum() / (n - 2));
    const double ratio = s / (c.process_noise[i] * std::sqrt(dt));
    const double lag1 =
        ((w.row(i).head(n - 2).array() - mean) * (w.row(i).tail(n - 2).array() - mean)).sum() /
        ((n - 2) * s * s);
    std::printf("state %d: s / (f √Δt) = %.4f, lag-1 correlation %.4f\n", i, ratio, lag1);
    EXPECT_NEAR(ratio, 1.0, 3.0 / std::sqrt(2.0 * (n - 1)));  // 3 σ of a sample σ
    EXPECT_LT(std::abs(lag1), 3.0 / std::sqrt(n - 1.0));
  }
}

// The closed-loop generator steps the same map: with G = 0 it reproduces the open-loop
// record (F = 0, no measurement noise) to round-off.
TEST(FilterErrorExtendedMonteCarlo, ClosedLoopGeneratorWithZeroGainIsTheOpenLoopMap) {
  Case c = Hfb320ClosedLoopCase(1, 0.0);
  c.process_noise.setZero();
  c.measurement_std.setZero();
  Segment closed = c.manoeuvre;
  std::string message;
  ASSERT_TRUE(SimulateClosedLoop(c, 1, &closed, &message)) << message;
  ProcessNoise process;
  process.substeps = 1;
  Eigen::MatrixXd z;
  ASSERT_TRUE(SimulateWithProcessNoise(*c.model, c.theta, c.manoeuvre, process, MeasurementNoise(),
                                       &z, nullptr, &message))
      << message;
  EXPECT_LT((closed.measurements - z).cwiseAbs().maxCoeff(), 1e-12 * z.cwiseAbs().maxCoeff());
  EXPECT_EQ((closed.inputs - c.manoeuvre.inputs).cwiseAbs().maxCoeff(), 0.0);
}

// Output error on the same records, against the same truth: its scatter is over twice the
// EKF's and over three times the Cramér-Rao bound it reports (which assumes white residuals).
void ExpectOutputErrorInefficient(const Outcome& o) {
  for (int j = 0; j < o.num_theta; ++j) {
    EXPECT_GT(o.oe.ratio[j], 3.0) << o.oe_names[j] << ": output error s " << o.oe.sample_std_dev[j]
                                  << ", mean σ " << o.oe.mean_sigma[j];
    EXPECT_GT(o.oe.sample_std_dev[j], 2.0 * o.fe.sample_std_dev[j])
        << o.oe_names[j] << ": output error s " << o.oe.sample_std_dev[j] << ", EKF s "
        << o.fe.sample_std_dev[j];
  }
}

// The test: 50 seeds of one 601-sample pass, θ started 10 % off, f_ii at 0.002, σ_i
// at the estimator's default (the output-error residual RMS of the start point). Measured
// (docs/validation.md): every θ and f_ii |bias| ≤ 2.4 s/√N, s/σ 0.83–1.15; ln σ_i |bias| ≤
// 1.0 s/√N, s/σ 0.80–1.16; output error unbiased but 4.6–41 times its bound and 4.0–71 times
// the EKF's scatter. 82 s (1.6 s per EKF estimate, 15.9 iterations on average).
TEST(FilterErrorExtendedMonteCarlo, Hfb320OpenLoopEkfIsConsistentOutputErrorIsNot) {
  const Case c = Hfb320Case(/*repeats=*/1);
  const Outcome o = RunCase(c);
  ASSERT_FALSE(HasFailure());
  ExpectThetaAndProcessNoiseConsistent(o, c.num_runs);
  ExpectOutputErrorInefficient(o);
}

// The same 50 records with the steady-state filter of the exact discrete Riccati equation
// (FilterErrorOptions::Filter::kDiscreteSteadyState): a constant gain from the
// linearisation at x_0, where the records' own optimal filter is the EKF from P_0 = 0, so
// it is slightly suboptimal over the first samples and along the manoeuvre; it must still
// meet the criterion. Measured (docs/validation.md): see the printout.
TEST(FilterErrorExtendedMonteCarlo, Hfb320OpenLoopExactSteadyStateIsConsistent) {
  Case c = Hfb320Case(/*repeats=*/1);
  c.filter = FilterErrorOptions::Filter::kDiscreteSteadyState;
  const Outcome o = RunCase(c);
  ASSERT_FALSE(HasFailure());
  ExpectThetaAndProcessNoiseConsistent(o, c.num_runs);
}

// Closed loop (pitch damper k_q = 1 s), 50 seeds of 601 samples. Disabled for run time
// (another 86 s); measured (docs/validation.md): EKF |bias| ≤ 2.4 s/√N, s/σ 0.84–1.16 for
// θ and f_ii, ln σ_i |bias| ≤ 2.7, s/σ 0.87–1.28; output error's bias on C_mq is not
// measurable at this size (−0.8 s/√N; its scatter is 8 times the EKF's), C_Dα −3.3 s/√N.
TEST(FilterErrorExtendedMonteCarlo, DISABLED_Hfb320ClosedLoopEkfIsConsistent) {
  const Case c = Hfb320ClosedLoopCase(/*repeats=*/1, /*k_q=*/1.0);
  const Outcome o = RunCase(c);
  ASSERT_FALSE(HasFailure());
  ExpectThetaAndProcessNoiseConsistent(o, c.num_runs);
  ExpectOutputErrorInefficient(o);
}

// The start of σ_i does not decide the answer. Started at the truth or at ten times it (θ
// still 10 % off), the estimator used to fail: Gauss-Newton on ln σ steps by
// ½(s²/σ² − 1), which from a σ below the innovations' spread (θ off) overshoots by orders
// of magnitude (seed 11000: not converged in 100 iterations), and from ten times the
// truth f22 reached its lower bound 0, where ∂J/∂f22 = 0 (Q = f² Δt) held it (J −18578.9
// against −19732.17). With the start-up relaxation of σ (ExtendedFilterErrorOptions::
// start_relaxation_passes, upwards only) and the bound 0 of a diagonal f_ii taken as the
// sign convention, every start reaches the default start's minimum. Two seeds, three
// starts each.
TEST(FilterErrorExtendedMonteCarlo, TheStartOfSigmaDoesNotDecideTheAnswer) {
  Case c = Hfb320Case(/*repeats=*/1);
  for (std::uint64_t seed = c.first_seed; seed < c.first_seed + 2; ++seed) {
    c.sigma_start = Case::SigmaStart::kEstimatorDefault;
    const RunResult base = EstimateOnce(c, seed);
    ASSERT_TRUE(base.ok) << "seed " << seed << ": " << base.message;
    for (const Case::SigmaStart start :
         {Case::SigmaStart::kTruth, Case::SigmaStart::kTenTimesTruth}) {
      c.sigma_start = start;
      const RunResult r = EstimateOnce(c, seed);
      ASSERT_TRUE(r.ok) << "seed " << seed << ": " << r.message;
      double worst = 0.0;
      for (int j = 0; j < base.fe_value.size(); ++j) {
        worst = std::max(worst, std::abs(r.fe_value[j] - base.fe_value[j]) / base.fe_sigma[j]);
      }
      std::printf(
          "seed %llu, sigma start %s: J %.4f (default start %.4f), %d iterations (%d), "
          "worst difference %.2e sigma\n",
          static_cast<unsigned long long>(seed),
          start == Case::SigmaStart::kTruth ? "truth" : "10 x truth", r.fe_cost, base.fe_cost,
          r.fe_iterations, base.fe_iterations, worst);
      EXPECT_NEAR(r.fe_cost, base.fe_cost, 1e-3) << "seed " << seed;
      EXPECT_LT(worst, 0.01) << "seed " << seed;
    }
  }
}

}  // namespace
}  // namespace mlid
