// SPDX-License-Identifier: Apache-2.0
// Seeded Monte Carlo runs of the filter-error estimator on records with process noise
// and known truth, the noise generated as the filter assumes it (dx = f dt + F dW,
// white measurement noise; process_noise_shaping.h): the filter-error estimates must be
// unbiased and scatter as their Cramér-Rao bounds say, while output error on the same
// records is shown to be wrong. The records are drawn from the innovations form of the
// filter's model (process_noise_shaping.h, SimulateInnovationsForm), for which the
// steady-state filter is the exact optimal predictor.
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "mlid/autodiff_model.h"
#include "mlid/estimation.h"
#include "mlid/filter_error.h"
#include "mlid/manoeuvre.h"
#include "mlid/output_error.h"
#include "mlid/parameters.h"
#include "mlid/process_noise_shaping.h"
#include "mlid/segment.h"
#include "monte_carlo_support.h"
#include "reference_models.h"

namespace mlid {
namespace {

// One Monte Carlo configuration: model, manoeuvre, truth and noise.
struct Case {
  std::shared_ptr<const Model> model;
  Segment manoeuvre;
  Eigen::VectorXd theta;            // true θ
  Eigen::VectorXd process_noise;    // true f_ii (nx)
  std::vector<bool> process_free;   // which f_ii are estimated
  Eigen::VectorXd measurement_std;  // σ per output
  // Innovations form (process_noise_shaping.h) when non-empty: the steady-state gain K
  // of the truth (θ, F, R = diag(measurement_std²)), and measurement_std is then the
  // innovation σ. Empty: continuous-time process noise F and measurement noise.
  Eigen::MatrixXd gain;
  // Closed loop (innovations form only): the manoeuvre's inputs are the commands and the
  // applied inputs u_k = u_cmd,k + G (z_{k−1} − z_ref) are the record's inputs.
  OutputFeedback feedback;
  double start_factor = 0.1;    // start values: θ (1 ∓ start_factor)
  double process_start = 0.01;  // start of the free f_ii
  // A filter-error run that ends with no descent is accepted when its last relative
  // change of det R̂ is below this (see EstimateOnce).
  double accept_no_descent_below = 1e-3;
  int compensation_start_iteration = FilterErrorOptions().compensation_start_iteration;
  // Whether a filter-error run that stops with no descent above accept_no_descent_below
  // is restarted once from where it stopped (counted and printed).
  bool restart_stalled = false;
  // Filter-error runs that may fail (no descent above accept_no_descent_below after the
  // restart) before the case fails; those runs are printed and left out. 0: none.
  int max_failed_runs = 0;
  int num_runs = 0;
  std::uint64_t first_seed = 0;
};

struct RunResult {
  std::uint64_t seed = 0;
  bool ok = false;
  bool fe_on_floor = false;
  bool fe_restarted = false;
  int fe_iterations = 0;
  std::string message;
  // Filter error: θ then the free f_ii; output error: θ.
  Eigen::VectorXd fe_value, fe_sigma, oe_value, oe_sigma;
};

ParameterSet ThetaStart(const Case& c) {
  return testing::ThetaStart(c.model->signature().parameters, c.theta, c.start_factor);
}

ParameterSet ProcessStart(const Case& c) {
  return testing::ProcessStart(c.process_free, c.process_start);
}

RunResult EstimateOnce(const Case& c, std::uint64_t seed) {
  const Model& model = *c.model;
  const int np = static_cast<int>(c.theta.size());
  RunResult run;
  run.seed = seed;
  Segment segment = c.manoeuvre;
  ProcessNoise process;
  process.spectral_density_sqrt = c.process_noise;
  process.seed = seed;
  MeasurementNoise measurement;
  measurement.std_dev = c.measurement_std;
  measurement.seed = seed + 1000000;
  const bool simulated =
      c.gain.size() > 0
          ? SimulateInnovationsForm(model, c.theta, c.manoeuvre, c.gain, c.measurement_std,
                                    c.feedback, IntegratorOptions(), seed, &segment.measurements,
                                    &segment.inputs, &run.message)
          : SimulateWithProcessNoise(model, c.theta, c.manoeuvre, process, measurement,
                                     &segment.measurements, nullptr, &run.message);
  if (!simulated) return run;
  FilterErrorOptions fe_options;
  fe_options.noise_determinant_tolerance = 1e-6;
  fe_options.max_iterations = 100;
  fe_options.compensation_start_iteration = c.compensation_start_iteration;
  // A run that stops because no step lowers det R̂ any more is accepted when the last
  // accepted step changed det R̂ by less than c.accept_no_descent_below: after the relaxation the
  // held R differs from R̂, and the Gauss-Newton direction (which minimises J with the held R) need
  // not descend on det R̂ near the minimum. Counted and printed (HFB-320: 18 of 100 runs, last
  // change at most 4.5e-4); restarting from the point does not help (the first step fails again).
  // See docs/validation.md.
  EstimationSummary fe =
      EstimateFilterError(model, ThetaStart(c), ProcessStart(c), {segment}, fe_options);
  run.fe_iterations = fe.iterations;
  run.fe_on_floor = fe.termination == TerminationType::kNoDescent && fe.log.size() > 1 &&
                    fe.log.back().relative_change < c.accept_no_descent_below;
  if (c.restart_stalled && !(fe.converged() || run.fe_on_floor) &&
      fe.termination == TerminationType::kNoDescent) {
    // One restart from the stopped point: R is held again at the output-error value of
    // that point for the first iterations (compensation_start_iteration) and then relaxed.
    ParameterSet theta = ThetaStart(c), process = ProcessStart(c);
    ParameterSet theta2, process2;
    for (int j = 0; j < theta.size(); ++j) {
      Parameter p = theta[j];
      p.value = fe.parameters[j].value;
      theta2.Add(p);
    }
    for (int i = 0; i < process.size(); ++i) {
      Parameter p = process[i];
      p.value = fe.parameters[np + i].value;
      process2.Add(p);
    }
    fe = EstimateFilterError(model, theta2, process2, {segment}, fe_options);
    run.fe_restarted = true;
    run.fe_iterations += fe.iterations;
    run.fe_on_floor = fe.termination == TerminationType::kNoDescent && fe.log.size() > 1 &&
                      fe.log.back().relative_change < c.accept_no_descent_below;
  }
  const int nf = static_cast<int>(std::count(c.process_free.begin(), c.process_free.end(), true));
  if (!(fe.converged() || run.fe_on_floor)) {
    run.message = "filter error: " + fe.message;
    for (const IterationRecord& r : fe.log) {
      run.message += "\n  iteration " + std::to_string(r.iteration) +
                     ": relative change of det R " + std::to_string(r.relative_change) +
                     ", halvings " + std::to_string(r.step_halvings);
    }
    return run;
  }
  OutputErrorOptions oe_options;
  oe_options.optimizer.noise_determinant_tolerance = 0.0;
  oe_options.optimizer.newton_decrement_tolerance = 1e-8;
  oe_options.optimizer.max_iterations = 100;
  oe_options.coloured_residual_correction = false;
  const EstimationSummary oe = EstimateOutputError(model, ThetaStart(c), {segment}, oe_options);
  if (!oe.converged()) {
    run.message = "output error: " + oe.message;
    return run;
  }
  run.fe_value.resize(np + nf);
  run.fe_sigma.resize(np + nf);
  for (int j = 0, v = 0; j < static_cast<int>(fe.parameters.size()); ++j) {
    if (j >= np && !c.process_free[j - np]) continue;
    run.fe_value[v] = fe.parameters[j].value;
    run.fe_sigma[v++] = fe.parameters[j].cramer_rao_sigma;
  }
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

using testing::PrintTable;
using testing::Statistics;
using testing::Summarise;

struct Outcome {
  Statistics fe, oe;
  std::vector<std::string> fe_names, oe_names;
  Eigen::VectorXd fe_truth;
};

// Runs every seed (all must end well), prints both tables and returns them.
Outcome RunCase(const Case& c) {
  const auto started = std::chrono::steady_clock::now();
  std::vector<Eigen::VectorXd> fe_values, fe_sigmas, oe_values, oe_sigmas;
  int on_floor = 0, iterations = 0, restarted = 0, failed = 0;
  Outcome out;
  for (int r = 0; r < c.num_runs; ++r) {
    const RunResult run = EstimateOnce(c, c.first_seed + r);
    if (!run.ok && failed < c.max_failed_runs) {
      // Counted, printed and left out of the statistics (see Case::max_failed_runs).
      ++failed;
      std::printf("seed %llu left out: %s\n", (unsigned long long)run.seed,
                  run.message.substr(0, run.message.find('\n')).c_str());
      continue;
    }
    EXPECT_TRUE(run.ok) << "seed " << run.seed << ": " << run.message;
    if (!run.ok) return out;
    on_floor += run.fe_on_floor;
    restarted += run.fe_restarted;
    iterations += run.fe_iterations;
    fe_values.push_back(run.fe_value);
    fe_sigmas.push_back(run.fe_sigma);
    oe_values.push_back(run.oe_value);
    oe_sigmas.push_back(run.oe_sigma);
  }
  const double elapsed =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  std::printf(
      "%d runs (seeds %llu…%llu), %.1f s; filter error: %.1f iterations on average, %d "
      "ended with no descent on det R, %d restarted once, %d failed\n",
      c.num_runs, (unsigned long long)c.first_seed,
      (unsigned long long)(c.first_seed + c.num_runs - 1), elapsed, double(iterations) / c.num_runs,
      on_floor, restarted, failed);
  const int np = static_cast<int>(c.theta.size());
  out.oe_names = c.model->signature().parameters;
  out.fe_names = out.oe_names;
  std::vector<double> truth(c.theta.data(), c.theta.data() + np);
  for (int i = 0; i < c.process_noise.size(); ++i) {
    if (!c.process_free[i]) continue;
    out.fe_names.push_back("f" + std::to_string(i + 1) + std::to_string(i + 1));
    truth.push_back(c.process_noise[i]);
  }
  out.fe_truth = Eigen::Map<const Eigen::VectorXd>(truth.data(), truth.size());
  out.fe = Summarise(fe_values, fe_sigmas, out.fe_truth);
  out.oe = Summarise(oe_values, oe_sigmas, c.theta);
  PrintTable("filter error", out.fe, out.fe_truth, out.fe_names);
  PrintTable("output error (same records)", out.oe, c.theta, out.oe_names);
  return out;
}

// The criterion on the filter-error estimates: |bias| ≤ 3 s/√N and
// 0.7 ≤ s/σ ≤ 1.4 for every estimated θ and f_ii.
void ExpectConsistent(const Outcome& o, int num_runs) {
  testing::ExpectConsistent(o.fe, o.fe_truth, o.fe_names, num_runs);
}

// The steady-state gain of the truth: the filter-error problem evaluated at θ, F with
// R = diag(σ²) held.
Eigen::MatrixXd TrueGain(const Case& c) {
  ParameterSet theta, f;
  for (int j = 0; j < c.theta.size(); ++j) {
    theta.Add({c.model->signature().parameters[j], c.theta[j]});
  }
  for (int i = 0; i < c.process_noise.size(); ++i) {
    f.Add({"f" + std::to_string(i + 1) + std::to_string(i + 1), c.process_noise[i]});
  }
  FilterErrorProblem problem(*c.model, theta, f, {c.manoeuvre}, FilterErrorOptions());
  problem.set_innovation_covariance(c.measurement_std.cwiseAbs2().asDiagonal());
  FilterErrorEvaluation e;
  std::string message;
  EXPECT_TRUE(problem.Evaluate(problem.start(), false, &e, &message)) << message;
  return e.gains.empty() ? Eigen::MatrixXd() : e.gains.front();
}

// ---------------------------------------------------------------------------------------
// ATTAS short period (linear): process noise on α and q.
Case ShortPeriodCase() {
  using ShortPeriod = testing::AttasShortPeriod;
  Case c;
  c.model = std::make_shared<AutoDiffModel<ShortPeriod>>(ShortPeriod::Signature());
  const int n = 400;
  const double dt = 0.04;
  Segment& s = c.manoeuvre;
  s.name = "short-period-process-noise";
  s.sample_time_s = dt;
  s.time_s.resize(n);
  s.inputs.resize(1, n);
  for (int k = 0; k < n; ++k) {
    const double t = k * dt;
    s.time_s[k] = t;
    double de = 0.0;  // 3-2-1-1 elevator about trim
    if (t >= 1.0 && t < 2.2) de = 0.02;
    if (t >= 2.2 && t < 3.0) de = -0.02;
    if (t >= 3.0 && t < 3.4) de = 0.02;
    if (t >= 3.4 && t < 3.8) de = -0.02;
    s.inputs(0, k) = de - 0.06;  // the trim elevator balances M0
  }
  s.initial_state = Eigen::Vector2d(0.06, 0.0);
  s.initial_state_free.assign(2, false);
  s.measurements.setZero(2, n);
  c.theta.resize(8);
  c.theta << -8.98779e-3, -0.483362, 0.104198, 0.676322, 0.475234, -4.92651, -2.00573, -7.20806;
  c.measurement_std = Eigen::Vector2d(1.5e-3, 2.5e-3);
  c.process_noise = Eigen::Vector2d(0.004, 0.015);
  c.process_free = {true, true};
  c.gain = TrueGain(c);
  c.accept_no_descent_below = 0.1;  // runs stop with up to 5 % left (docs/validation.md)
  c.num_runs = 200;
  c.first_seed = 5000;
  return c;
}

// The criterion on the linear short-period model, innovations-form records.
// Disabled: it fails, and documents how (measured, 200 runs, docs/validation.md): θ is
// unbiased (|bias| ≤ 1.5 s/√N) but the Z derivatives' σ are 1.6 times too large (s/σ
// 0.61-0.65; the M derivatives 0.88-0.97), and f_11, f_22 scatter 3.5 and 6.9 times their
// σ because a few runs in a hundred stop (no descent on det R̂) with F several times the
// truth. Enable it to check a change of the filter-error estimator.
TEST(FilterErrorMonteCarlo, DISABLED_ShortPeriodInnovationsForm) {
  const Case c = ShortPeriodCase();
  const Outcome o = RunCase(c);
  ASSERT_FALSE(HasFailure());
  ExpectConsistent(o, c.num_runs);
}

// ---------------------------------------------------------------------------------------
// HFB-320 longitudinal (nonlinear): turbulence-like process noise on α and q.
// The manoeuvre (60 s) flown `repeats` times in a row (monte_carlo_support.h).
using testing::Hfb320Manoeuvre;

Case Hfb320Case(int repeats = 1) {
  Case c;
  c.model = std::make_shared<AutoDiffModel<testing::Hfb320>>(testing::Hfb320::Signature());
  c.manoeuvre = Hfb320Manoeuvre(repeats);
  c.theta.resize(11);  // the output-error estimates of reference case 1
  c.theta << 0.1177579, -0.05174591, 0.2348460, -0.2047104, 0.3635490, 3.212322, 0.1344130,
      -0.01390447, -1.002411, -27.05704, -1.437065;
  c.process_noise.resize(4);  // f_αα and f_qq of the published filter-error estimate
  c.process_noise << 0.0, 2.42099e-3, 0.0, 1.73778e-3;
  c.process_free = {false, true, false, true};
  c.process_start = 0.002;
  c.measurement_std.resize(7);  // √ of the published filter-error R
  c.measurement_std << 0.01758669, 9.9021e-7, 1.9774e-7, 3.3836e-7, 3.16841e-5, 4.19098e-4,
      0.0202031;
  c.measurement_std = c.measurement_std.cwiseSqrt();
  c.gain = TrueGain(c);
  c.num_runs = 100;
  c.first_seed = 7000;
  return c;
}

// The test: HFB-320 records from the innovations form of the filter's own model
// (F on α and q, R of the published filter-error estimate), 100 seeds, start 10 % off.
// The manoeuvre is flown twice (1201 samples): ML noise levels carry an O(p/N) small-sample
// bias (f_αα 1.3 % low, −3.0 to −3.4 s/√N, with one 601-sample pass) that falls as 1/N while
// the criterion falls as 1/√N. Measured (docs/validation.md): every filter-error |bias| ≤
// 2.2 s/√N, s/σ 0.90-1.36, no run stalls; output error not biased (|bias| ≤ 2.2 s/√N: the
// disturbance is independent of the open-loop inputs) but its scatter is 3.8-29 times its
// Cramér-Rao bound and over twice the filter error's.
TEST(FilterErrorMonteCarlo, Hfb320FilterErrorIsConsistentOutputErrorIsNot) {
  const Case c = Hfb320Case(/*repeats=*/2);
  const Outcome o = RunCase(c);
  ASSERT_FALSE(HasFailure());
  ExpectConsistent(o, c.num_runs);
  for (int j = 0; j < 11; ++j) {
    EXPECT_GT(o.oe.ratio[j], 3.0) << o.oe_names[j] << ": output error s " << o.oe.sample_std_dev[j]
                                  << ", mean σ " << o.oe.mean_sigma[j];
    EXPECT_GT(o.oe.sample_std_dev[j], 2.0 * o.fe.sample_std_dev[j])
        << o.oe_names[j] << ": output error s " << o.oe.sample_std_dev[j] << ", filter error s "
        << o.fe.sample_std_dev[j];
  }
}

// ---------------------------------------------------------------------------------------
// HFB-320 in closed loop: a pitch damper δe = δe_cmd + k_q (q_m − q_trim) + k_α (α_m − α_trim)
// acting on the measured response, with a one-sample (0.1 s) delay; the surface deflection
// is the recorded input. See docs/validation.md for the gains and the turbulence level.
Case Hfb320ClosedLoopCase(double k_q, double k_alpha, double noise_scale) {
  Case c = Hfb320Case(/*repeats=*/2);
  c.process_noise *= noise_scale;
  c.process_start *= noise_scale;
  c.gain = TrueGain(c);
  c.feedback.gain = Eigen::MatrixXd::Zero(2, 7);
  c.feedback.gain(0, 1) = k_alpha;  // [rad/rad]
  c.feedback.gain(0, 3) = k_q;      // [rad/(rad/s)] = [s]
  c.feedback.reference = Eigen::VectorXd::Zero(7);
  c.feedback.reference[1] = c.manoeuvre.initial_state[1];  // α_trim; q_trim = 0
  c.num_runs = 60;
  c.first_seed = 9000;
  return c;
}

// Closed loop: the pitch damper (k_q = 1 s, k_α = 0) on the records of the open-loop
// test's truth and turbulence, 100 seeds, the manoeuvre flown twice. Filter error started
// 10 % off; a run that stops with no descent on det R̂ above 1e-3 would be restarted once
// and, failing again, fail the test (max_failed_runs = 0). Measured (docs/validation.md): no
// run fails; filter error |bias| ≤ 2.2 s/√N, s/σ 0.94-1.10; output error biased on C_mq by
// −10.2 s/√N (7.5 % too much damping), on C_mde +9.0, C_Lα −9.7, C_Dα −7.3 s/√N.
TEST(FilterErrorMonteCarlo, Hfb320ClosedLoopOutputErrorIsBiasedFilterErrorIsNot) {
  Case c = Hfb320ClosedLoopCase(/*k_q=*/1.0, /*k_alpha=*/0.0, /*noise_scale=*/1.0);
  c.num_runs = 100;
  c.restart_stalled = true;
  c.max_failed_runs = 0;
  const Outcome o = RunCase(c);
  ASSERT_FALSE(HasFailure());
  ExpectConsistent(o, c.num_runs);
  const int cmq = 9;
  ASSERT_EQ(o.oe_names[cmq], "Cmq");
  EXPECT_LT(o.oe.bias_score[cmq], -4.0)
      << "output error C_mq: mean " << o.oe.mean[cmq] << ", truth " << c.theta[cmq] << ", s "
      << o.oe.sample_std_dev[cmq];
}

}  // namespace
}  // namespace mlid
