// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/handling_qualities.h"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <iostream>
#include <limits>
#include <random>
#include <string>
#include <unsupported/Eigen/MatrixFunctions>
#include <vector>

#include "mlid/aircraft/control_system.h"
#include "mlid/error.h"
#include "mlid/manoeuvre.h"

namespace mlid {
namespace aircraft {
namespace {

constexpr double kDeg = M_PI / 180.0;

// x' = A x + B u, y = C x, sampled exactly with the input held over each interval
// (the zero-order-hold discretisation through the matrix exponential of [A B; 0 0]).
Eigen::MatrixXd SimulateLti(const Eigen::MatrixXd& A, const Eigen::VectorXd& B,
                            const Eigen::MatrixXd& C, const Eigen::VectorXd& u, double dt) {
  const int n = static_cast<int>(A.rows());
  Eigen::MatrixXd M = Eigen::MatrixXd::Zero(n + 1, n + 1);
  M.topLeftCorner(n, n) = A * dt;
  M.topRightCorner(n, 1) = B * dt;
  const Eigen::MatrixXd E = M.exp();
  const Eigen::MatrixXd Phi = E.topLeftCorner(n, n);
  const Eigen::VectorXd Gamma = E.topRightCorner(n, 1);
  Eigen::MatrixXd y(C.rows(), u.size());
  Eigen::VectorXd x = Eigen::VectorXd::Zero(n);
  for (int k = 0; k < u.size(); ++k) {
    y.col(k) = C * x;
    x = Phi * x + Gamma * u[k];
  }
  return y;
}

// A real 2×2 block with eigenvalues −ζω ± iω√(1−ζ²).
Eigen::Matrix2d ModeBlock(double omega_n, double zeta) {
  const double sigma = zeta * omega_n, omega_d = omega_n * std::sqrt(1.0 - zeta * zeta);
  Eigen::Matrix2d m;
  m << -sigma, omega_d, -omega_d, -sigma;
  return m;
}

// A model with the given modes, mixed by a fixed non-orthogonal similarity so that
// every state sees every mode.
Eigen::MatrixXd Mixed(const Eigen::MatrixXd& blocks) {
  const int n = static_cast<int>(blocks.rows());
  Eigen::MatrixXd T(n, n);
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) T(i, j) = (i == j ? 2.0 : 0.0) + 0.3 * std::sin(1.0 + i + 2 * j);
  }
  return T * blocks * T.inverse();
}

Eigen::VectorXd Time(int n, double dt) { return Eigen::VectorXd::LinSpaced(n, 0.0, dt * (n - 1)); }

Eigen::VectorXd Doublet(const Eigen::VectorXd& t, double start, double width, double amp) {
  InputSignal s;
  s.shape = InputSignal::Shape::kDoublet;
  s.start_s = start;
  s.pulse_s = width;
  s.amplitude = amp;
  return GenerateSignal(s, t);
}

TEST(FitDampedOscillation, RecoversTheShortPeriodOfALinearModel) {
  const double dt = 0.02, omega_n = 3.2, zeta = 0.45;
  const Eigen::MatrixXd A = Mixed(ModeBlock(omega_n, zeta));
  const Eigen::Vector2d B(1.5, -4.0);
  const Eigen::RowVector2d C(0.3, 1.0);  // "pitch rate"
  const Eigen::VectorXd t = Time(400, dt);
  const Eigen::VectorXd u = Doublet(t, 1.0, 0.5, 0.05);
  const Eigen::VectorXd q = SimulateLti(A, B, C, u, dt).row(0).transpose();
  OscillationFitOptions o;
  o.window.start_s = 2.0 + 1e-9;  // the free response after the doublet
  const OscillationFit fit = FitDampedOscillation(t, q, o);
  ASSERT_TRUE(fit.ok()) << fit.message;
  EXPECT_EQ(fit.method, "damped-sinusoid least squares");
  EXPECT_NEAR(fit.natural_frequency_rad_s, omega_n, 1e-8 * omega_n);
  EXPECT_NEAR(fit.damping_ratio, zeta, 1e-8);
  EXPECT_NEAR(fit.period_s, 2.0 * M_PI / (omega_n * std::sqrt(1.0 - zeta * zeta)), 1e-8);
  EXPECT_NEAR(fit.time_to_half_s, std::log(2.0) / (zeta * omega_n), 1e-8);
  EXPECT_NEAR(fit.offset, 0.0, 1e-9);
  EXPECT_LT(fit.rms_residual, 1e-10 * fit.amplitude);
  // The log decrement agrees to the accuracy of parabolic peak interpolation.
  // ζ = 0.45 leaves few extrema: a low noise threshold keeps four.
  const OscillationFit log_dec = LogDecrement(t, q, o.window, 0.002);
  ASSERT_TRUE(log_dec.ok()) << log_dec.message;
  std::cout << "short period: least squares zeta " << fit.damping_ratio << " omega_n "
            << fit.natural_frequency_rad_s << "; log decrement zeta " << log_dec.damping_ratio
            << " omega_n " << log_dec.natural_frequency_rad_s << "\n";
  EXPECT_NEAR(log_dec.damping_ratio, zeta, 2e-3);
  EXPECT_NEAR(log_dec.natural_frequency_rad_s, omega_n, 2e-3 * omega_n);
}

TEST(FitDampedOscillation, RecoversThePhugoidAfterTheShortPeriodHasDied) {
  // Four states: short period (ω_n 2.8 rad/s, ζ 0.6) and phugoid (ω_n 0.16 rad/s,
  // ζ 0.07, period ≈ 39 s). An elevator pulse excites both; from 12 s on the short
  // period has decayed by e^{−20}.
  const double dt = 0.05;
  Eigen::MatrixXd blocks = Eigen::MatrixXd::Zero(4, 4);
  blocks.topLeftCorner(2, 2) = ModeBlock(2.8, 0.6);
  blocks.bottomRightCorner(2, 2) = ModeBlock(0.16, 0.07);
  const Eigen::MatrixXd A = Mixed(blocks);
  Eigen::Vector4d B(0.5, -2.0, 0.8, 0.3);
  Eigen::MatrixXd C(2, 4);
  C << 1.0, 0.2, -0.4, 0.6,                  // speed-like
      0.1, 1.0, 0.0, 0.3;                    // pitch-rate-like
  const Eigen::VectorXd t = Time(4001, dt);  // 200 s
  InputSignal pulse;
  pulse.shape = InputSignal::Shape::kPulse;
  pulse.start_s = 1.0;
  pulse.pulse_s = 1.0;
  pulse.amplitude = 0.05;
  const Eigen::MatrixXd y = SimulateLti(A, B, C, GenerateSignal(pulse, t), dt);
  OscillationFitOptions o;
  o.window.start_s = 12.0;
  for (int row = 0; row < 2; ++row) {
    const OscillationFit fit = FitDampedOscillation(t, y.row(row).transpose(), o);
    ASSERT_TRUE(fit.ok()) << fit.message;
    EXPECT_NEAR(fit.natural_frequency_rad_s, 0.16, 1e-6 * 0.16) << "output " << row;
    EXPECT_NEAR(fit.damping_ratio, 0.07, 1e-6) << "output " << row;
    const OscillationFit log_dec = LogDecrement(t, y.row(row).transpose(), o.window);
    ASSERT_TRUE(log_dec.ok()) << log_dec.message;
    EXPECT_NEAR(log_dec.period_s, fit.period_s, 1e-3 * fit.period_s) << "output " << row;
    EXPECT_NEAR(log_dec.damping_ratio, 0.07, 1e-3) << "output " << row;
  }
  // The short period itself, from the first seconds of the pitch-rate-like output
  // after the pulse, where the phugoid is a slow drift: a window of 2.2 s holds
  // about one short-period cycle, and the fit treats the drift as part of the offset.
  OscillationFitOptions sp;
  sp.window = {2.0 + 1e-9, 4.2};
  sp.fit_linear_drift = true;
  const OscillationFit fit = FitDampedOscillation(t, y.row(1).transpose(), sp);
  ASSERT_TRUE(fit.ok()) << fit.message;
  std::cout << "short period beside the phugoid: omega_n " << fit.natural_frequency_rad_s
            << " zeta " << fit.damping_ratio << "\n";
  EXPECT_NEAR(fit.natural_frequency_rad_s, 2.8, 0.05 * 2.8);
  EXPECT_NEAR(fit.damping_ratio, 0.6, 0.05);
}

TEST(FitDampedOscillation, DutchRollWithMeasurementNoise) {
  // Dutch roll ω_n 1.9 rad/s, ζ 0.12, yaw rate with 2 % white noise; 20 seeded records.
  // The estimates scatter about the truth: mean within 3 standard errors, and each
  // within a band that Part 60's ±0.02 on ζ and ±10 % on the period leave ample room for.
  const double dt = 0.02, omega_n = 1.9, zeta = 0.12;
  const Eigen::MatrixXd A = Mixed(ModeBlock(omega_n, zeta));
  const Eigen::VectorXd t = Time(1500, dt);
  const Eigen::VectorXd u = Doublet(t, 1.0, 1.0, 0.05);
  const Eigen::VectorXd r =
      SimulateLti(A, Eigen::Vector2d(1.0, -2.0), Eigen::RowVector2d(0.0, 1.0), u, dt)
          .row(0)
          .transpose();
  const double sigma_noise = 0.02 * r.cwiseAbs().maxCoeff();
  std::mt19937 rng(20261212);
  std::normal_distribution<double> noise(0.0, sigma_noise);
  std::vector<double> zetas, omegas, zetas_ld;
  OscillationFitOptions o;
  o.window.start_s = 3.0 + 1e-9;
  for (int run = 0; run < 20; ++run) {
    Eigen::VectorXd noisy = r;
    for (int k = 0; k < noisy.size(); ++k) noisy[k] += noise(rng);
    const OscillationFit fit = FitDampedOscillation(t, noisy, o);
    ASSERT_TRUE(fit.ok()) << fit.message;
    EXPECT_NEAR(fit.damping_ratio, zeta, 0.01) << "run " << run;
    EXPECT_NEAR(fit.natural_frequency_rad_s, omega_n, 0.01 * omega_n) << "run " << run;
    EXPECT_NEAR(fit.rms_residual, sigma_noise, 0.1 * sigma_noise) << "run " << run;
    zetas.push_back(fit.damping_ratio);
    omegas.push_back(fit.natural_frequency_rad_s);
    const OscillationFit log_dec = LogDecrement(t, noisy, o.window, 0.1);
    if (log_dec.ok()) zetas_ld.push_back(log_dec.damping_ratio);
  }
  auto mean_and_error = [](const std::vector<double>& v) {
    double m = 0.0, s = 0.0;
    for (double x : v) m += x / v.size();
    for (double x : v) s += (x - m) * (x - m) / (v.size() - 1);
    return std::make_pair(m, std::sqrt(s / v.size()));
  };
  const auto [zeta_mean, zeta_error] = mean_and_error(zetas);
  const auto [omega_mean, omega_error] = mean_and_error(omegas);
  std::cout << "Dutch roll with noise: zeta " << zeta_mean << " ± " << zeta_error << ", omega_n "
            << omega_mean << " ± " << omega_error << "\n";
  EXPECT_NEAR(zeta_mean, zeta, 3.0 * zeta_error + 1e-4);
  EXPECT_NEAR(omega_mean, omega_n, 3.0 * omega_error + 1e-4);
  ASSERT_GE(zetas_ld.size(), 15u);
  const auto [zeta_ld, zeta_ld_error] = mean_and_error(zetas_ld);
  std::cout << "Dutch roll with noise, log decrement: zeta " << zeta_ld << " ± " << zeta_ld_error
            << " (" << zetas_ld.size() << " of 20 records)\n";
  EXPECT_NEAR(zeta_ld, zeta, 0.01);  // the cross-check, coarser than least squares
}

TEST(FitDampedOscillation, UnstableModeHasNegativeDampingAndTimeToDouble) {
  const double dt = 0.05;
  const Eigen::MatrixXd A = Mixed(ModeBlock(0.5, -0.05));
  const Eigen::VectorXd t = Time(600, dt);
  const Eigen::VectorXd u = Doublet(t, 1.0, 2.0, 0.1);
  const Eigen::VectorXd y =
      SimulateLti(A, Eigen::Vector2d(1.0, 0.5), Eigen::RowVector2d(1.0, 0.0), u, dt)
          .row(0)
          .transpose();
  OscillationFitOptions o;
  o.window.start_s = 5.0 + 1e-9;
  const OscillationFit fit = FitDampedOscillation(t, y, o);
  ASSERT_TRUE(fit.ok()) << fit.message;
  EXPECT_NEAR(fit.damping_ratio, -0.05, 1e-8);
  EXPECT_NEAR(fit.time_to_half_s, std::log(2.0) / (-0.05 * 0.5), 1e-6);
  EXPECT_LT(fit.time_to_half_s, 0.0);
}

TEST(FitDampedOscillation, ReportsWhatItCannotFit) {
  const Eigen::VectorXd t = Time(200, 0.05);
  // A first-order decay is no oscillation.
  const Eigen::VectorXd decay = (-t.array() / 0.7).exp();
  OscillationFit fit = FitDampedOscillation(t, decay);
  EXPECT_EQ(fit.status, FitStatus::kNoOscillation) << fit.message;
  EXPECT_FALSE(fit.ok());
  EXPECT_EQ(LogDecrement(t, decay).status, FitStatus::kNoOscillation);
  // Too few samples.
  OscillationFitOptions o;
  o.window = {0.0, 0.2};
  fit = FitDampedOscillation(t, decay, o);
  EXPECT_EQ(fit.status, FitStatus::kTooFewSamples);
  EXPECT_NE(fit.message.find("5 samples"), std::string::npos) << fit.message;
  // Bad input throws, naming it.
  o.window = {20.0, 30.0};
  EXPECT_THROW(FitDampedOscillation(t, decay, o), InputError);
  Eigen::VectorXd bad = decay;
  bad[33] = std::numeric_limits<double>::quiet_NaN();
  try {
    FitDampedOscillation(t, bad);
    FAIL() << "no throw";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("sample 34"), std::string::npos) << e.what();
  }
  EXPECT_THROW(FitDampedOscillation(t, decay.head(10)), InputError);
  o = {};
  o.max_iterations = 0;
  std::string error;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("max_iterations"), std::string::npos) << error;
}

Record LateralRecord(const Eigen::VectorXd& t, const Eigen::VectorXd& p,
                     const Eigen::VectorXd& da) {
  Record r("roll_test.csv");
  r.set_time_s(t);
  r.AddChannel({"p", "deg/s", "rad/s", p});
  r.AddChannel({"da", "deg", "rad", da});
  return r;
}

TEST(FitFirstOrderStep, RecoversTheRollModeTimeConstant) {
  // ṗ = −p/τ_R + L_δa δa with τ_R = 0.45 s; aileron step of 5° at t = 1 s.
  const double dt = 0.01, tau_r = 0.45, l_da = -8.0;
  const Eigen::VectorXd t = Time(600, dt);
  InputSignal step;
  step.shape = InputSignal::Shape::kStep;
  step.start_s = 1.0;
  step.amplitude = 5.0 * kDeg;
  const Eigen::VectorXd da = GenerateSignal(step, t);
  Eigen::MatrixXd A(1, 1);
  A << -1.0 / tau_r;
  Eigen::VectorXd B(1);
  B << l_da;
  const Eigen::VectorXd p =
      SimulateLti(A, B, Eigen::MatrixXd::Ones(1, 1), da, dt).row(0).transpose();
  const Record record = LateralRecord(t, p, da);
  const double start = InputStartTime(t, da);
  EXPECT_NEAR(start, 1.0, 1e-12);
  const FirstOrderFit fit = FitFirstOrderStep(record, "p", start);
  ASSERT_TRUE(fit.ok()) << fit.message;
  EXPECT_NEAR(fit.time_constant_s, tau_r, 1e-9);
  EXPECT_NEAR(fit.steady_state, l_da * tau_r * 5.0 * kDeg, 1e-9);
  EXPECT_NEAR(fit.initial, 0.0, 1e-12);
  // The 63 % rise interpolates the sampled exponential linearly: within Δt²/τ.
  EXPECT_NEAR(fit.rise_63_time_constant_s, tau_r, dt * dt / tau_r);
  FigureSet figures;
  figures.AddRollMode(fit);
  ASSERT_NE(figures.Find("roll_mode.time_constant"), nullptr);
  EXPECT_EQ(figures.Find("roll_mode.time_constant")->value, fit.time_constant_s);
  EXPECT_EQ(figures.Find("roll_mode.steady_roll_rate")->unit, "rad/s");
  // A missing channel is named with the record's.
  try {
    FitFirstOrderStep(record, "roll_rate", start);
    FAIL() << "no throw";
  } catch (const InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("roll_rate"), std::string::npos) << m;
    EXPECT_NE(m.find("roll_test.csv"), std::string::npos) << m;
  }
  EXPECT_THROW(FitFirstOrderStep(record, "p", 99.0), InputError);
  EXPECT_TRUE(std::isnan(InputStartTime(t, Eigen::VectorXd::Zero(t.size()))));
}

TEST(FitFirstOrderStep, RecoversTheRollModeBehindAControlSystemDelay) {
  // The aileron step passes a control channel with a 0.1 s delay (10 samples) before
  // the roll mode: the fit with a delay recovers θ and τ_R; without, τ_R absorbs it.
  const double dt = 0.01, tau_r = 0.45;
  const Eigen::VectorXd t = Time(600, dt);
  InputSignal step;
  step.shape = InputSignal::Shape::kStep;
  step.amplitude = 5.0 * kDeg;
  const Eigen::VectorXd stick = GenerateSignal(step, t);
  ControlChannelOptions channel;
  channel.time_delay_s = 0.1;
  const Eigen::VectorXd da = ApplyControlChannel(channel, t, stick);
  Eigen::MatrixXd A(1, 1);
  A << -1.0 / tau_r;
  const Eigen::VectorXd p =
      SimulateLti(A, Eigen::VectorXd::Constant(1, -8.0), Eigen::MatrixXd::Ones(1, 1), da, dt)
          .row(0)
          .transpose();
  FirstOrderFitOptions o;
  o.fit_time_delay = true;
  const double start = InputStartTime(t, stick);
  const FirstOrderFit fit = FitFirstOrderStep(t, p, start, o);
  ASSERT_TRUE(fit.ok()) << fit.message;
  EXPECT_NEAR(fit.time_delay_s, 0.1, 1e-6);
  EXPECT_NEAR(fit.time_constant_s, tau_r, 1e-6);
  EXPECT_NEAR(fit.rise_63_time_constant_s, tau_r, dt * dt / tau_r);
  FigureSet figures;
  figures.AddRollMode(fit);
  ASSERT_NE(figures.Find("roll_mode.time_delay"), nullptr);
  const FirstOrderFit no_delay = FitFirstOrderStep(t, p, start);
  ASSERT_TRUE(no_delay.ok()) << no_delay.message;
  EXPECT_GT(no_delay.time_constant_s, tau_r + 0.02);
  EXPECT_EQ(no_delay.time_delay_s, 0.0);
  // With 3 % noise on the roll rate over 20 seeds: each fit within 5 %, and the mean
  // within 3 standard errors of the truth.
  std::mt19937 rng(42);
  double sum = 0.0, sum_sq = 0.0;
  std::normal_distribution<double> noise(0.0, 0.03 * p.cwiseAbs().maxCoeff());
  for (int run = 0; run < 20; ++run) {
    Eigen::VectorXd noisy = p;
    for (int k = 0; k < noisy.size(); ++k) noisy[k] += noise(rng);
    const FirstOrderFit f = FitFirstOrderStep(t, noisy, start, o);
    ASSERT_TRUE(f.ok()) << f.message;
    EXPECT_NEAR(f.time_constant_s, tau_r, 0.05 * tau_r) << "run " << run;
    EXPECT_NEAR(f.time_delay_s, 0.1, 0.02) << "run " << run;
    sum += f.time_constant_s;
    sum_sq += f.time_constant_s * f.time_constant_s;
  }
  const double mean = sum / 20.0;
  const double standard_error = std::sqrt((sum_sq / 20.0 - mean * mean) * 20.0 / 19.0 / 20.0);
  std::cout << "roll mode behind a delay, 3 % noise: tau_R " << mean << " ± " << standard_error
            << "\n";
  EXPECT_NEAR(mean, tau_r, 3.0 * standard_error);
}

// Flies a stick step through a control channel into a roll mode (τ_R 0.5 s,
// L_δa 8 1/s²) and returns the times to bank 30° and 90°.
std::vector<TimeToBank> FlyRoll(const ControlChannelOptions& channel, double stick) {
  const double dt = 0.01;
  const Eigen::VectorXd t = Time(800, dt);
  InputSignal step;
  step.shape = InputSignal::Shape::kStep;
  step.amplitude = stick;
  const Eigen::VectorXd da = ApplyControlChannel(channel, t, GenerateSignal(step, t));
  Eigen::MatrixXd A(1, 1);
  A << -2.0;
  const Eigen::VectorXd p =
      SimulateLti(A, Eigen::VectorXd::Constant(1, 8.0), Eigen::MatrixXd::Ones(1, 1), da, dt)
          .row(0)
          .transpose();
  return TimeToBankFromRollRate(t, p, 1.0, {30.0 * kDeg, 90.0 * kDeg});
}

TEST(TimeToBank, ShowsEachControlSystemEffect) {
  const ControlChannelOptions plain;
  const std::vector<TimeToBank> base = FlyRoll(plain, 0.1);
  ASSERT_EQ(base[1].status, FitStatus::kOk);
  // A delay of whole steps shifts the times to bank by exactly the delay.
  ControlChannelOptions delayed;
  delayed.time_delay_s = 0.15;
  const std::vector<TimeToBank> late = FlyRoll(delayed, 0.1);
  for (int i = 0; i < 2; ++i) EXPECT_NEAR(late[i].time_s - base[i].time_s, 0.15, 1e-9);
  // A deadzone larger than the input: no roll at all.
  ControlChannelOptions dead;
  dead.deadzone = 0.12;
  EXPECT_EQ(FlyRoll(dead, 0.1)[0].status, FitStatus::kNotReached);
  // A rate limit slows the surface: a ramp of 0.1/0.25 s lags the step by about half
  // the ramp time once the roll is established.
  ControlChannelOptions slow;
  slow.rate_limit = 0.4;
  const std::vector<TimeToBank> limited = FlyRoll(slow, 0.1);
  EXPECT_NEAR(limited[1].time_s - base[1].time_s, 0.125, 0.01);
  EXPECT_GT(limited[0].time_s, base[0].time_s);
}

TEST(TimeToBank, MatchesTheClosedFormOfARollModeResponse) {
  // p = p_ss (1 − e^{−τ/τ_R}) from the step: φ = p_ss (τ − τ_R (1 − e^{−τ/τ_R})).
  const double dt = 0.01, tau_r = 0.5, p_ss = 40.0 * kDeg, start = 1.0;
  const Eigen::VectorXd t = Time(1200, dt);
  Eigen::VectorXd p(t.size()), phi(t.size());
  auto bank = [&](double tau) { return p_ss * (tau - tau_r * (1.0 - std::exp(-tau / tau_r))); };
  for (int k = 0; k < t.size(); ++k) {
    const double tau = std::max(0.0, t[k] - start);
    p[k] = p_ss * (1.0 - std::exp(-tau / tau_r));
    phi[k] = 0.1 + bank(tau);  // a bank angle channel starting at 0.1 rad
  }
  const std::vector<TimeToBank> from_rate = TimeToBankFromRollRate(t, p, start);
  const std::vector<TimeToBank> from_angle = TimeToBankFromBankAngle(t, phi, start);
  ASSERT_EQ(from_rate.size(), 3u);
  for (int i = 0; i < 3; ++i) {
    const double change = from_rate[i].bank_change_rad;
    // Solve bank(τ) = change by Newton's method.
    double tau = change / p_ss + tau_r;
    for (int it = 0; it < 50; ++it) {
      tau -= (bank(tau) - change) / (p_ss * (1.0 - std::exp(-tau / tau_r)));
    }
    ASSERT_EQ(from_rate[i].status, FitStatus::kOk);
    EXPECT_NEAR(from_rate[i].time_s, tau, 2e-4) << change / kDeg << " deg from p";
    EXPECT_NEAR(from_angle[i].time_s, tau, 1e-5) << change / kDeg << " deg from phi";
  }
  EXPECT_NEAR(from_rate[0].bank_change_rad, 30.0 * kDeg, 1e-15);
  EXPECT_NEAR(from_rate[2].bank_change_rad, M_PI, 1e-15);
  // 20 rad is not reached in the record (φ reaches about 6.3 rad by its end).
  Record record("roll_rate.csv");
  record.set_time_s(t);
  record.AddChannel({"p", "rad/s", "rad/s", p});
  const std::vector<TimeToBank> far = TimeToBankFromRollRate(record, "p", start, {20.0});
  EXPECT_EQ(far[0].status, FitStatus::kNotReached);
  EXPECT_TRUE(std::isnan(far[0].time_s));
  FigureSet figures;
  figures.AddTimeToBank(from_rate);
  figures.AddTimeToBank(far);
  ASSERT_NE(figures.Find("time_to_bank_30"), nullptr);
  ASSERT_NE(figures.Find("time_to_bank_90"), nullptr);
  ASSERT_NE(figures.Find("time_to_bank_180"), nullptr);
  EXPECT_EQ(figures.figures().size(), 3u);
  EXPECT_THROW(TimeToBankFromRollRate(t, p, start, {-1.0}), InputError);
  EXPECT_THROW(TimeToBankFromRollRate(record, "phi_dot", start), InputError);
}

TEST(FitGradient, ClosedFormsAndStickPerG) {
  // Exact line.
  Eigen::VectorXd x(5), y(5);
  x << 1, 2, 3, 4, 5;
  y = (2.0 - 0.5 * x.array()).matrix();
  Gradient g = FitGradient(x, y);
  ASSERT_TRUE(g.ok());
  EXPECT_NEAR(g.slope, -0.5, 1e-15);
  EXPECT_NEAR(g.intercept, 2.0, 1e-14);
  EXPECT_NEAR(g.r_squared, 1.0, 1e-15);
  EXPECT_NEAR(g.slope_sigma, 0.0, 1e-14);
  // By hand: y = 1, 3, 2, 5 at x = 0…3: slope 1.1, intercept 1.1, residuals
  // −0.1, 0.8, −1.3, 0.6: s² = 2.7/2, σ_slope = √(1.35/5); Σ(y − ȳ)² = 8.75.
  Eigen::VectorXd x4(4), y4(4);
  x4 << 0, 1, 2, 3;
  y4 << 1, 3, 2, 5;
  g = FitGradient(x4, y4);
  EXPECT_NEAR(g.slope, 1.1, 1e-14);
  EXPECT_NEAR(g.intercept, 1.1, 1e-14);
  EXPECT_NEAR(g.slope_sigma, std::sqrt(1.35 / 5.0), 1e-14);
  EXPECT_NEAR(g.r_squared, 1.0 - 2.7 / 8.75, 1e-14);
  // Stick per g in a wind-up turn: n from 1 to 2.5 g, stick −0.021 m/g with noise.
  const int n = 300;
  const Eigen::VectorXd t = Time(n, 0.1);
  std::mt19937 rng(5);
  std::normal_distribution<double> noise(0.0, 0.002);
  Eigen::VectorXd nz(n), stick(n);
  for (int k = 0; k < n; ++k) {
    nz[k] = 1.0 + 1.5 * k / (n - 1.0);
    stick[k] = 0.01 - 0.021 * (nz[k] - 1.0) + noise(rng);
  }
  Record r("windup_turn.csv");
  r.set_time_s(t);
  r.AddChannel({"xe", "m", "m", stick});
  r.AddChannel({"nz", "g", "1", nz});
  g = StickPerG(r, "xe", "nz");
  ASSERT_TRUE(g.ok()) << g.message;
  EXPECT_NEAR(g.slope, -0.021, 4.0 * g.slope_sigma);
  // σ_slope = σ_noise / √Σ(n − n̄)² to within the scatter of the residual variance.
  const double expected_sigma = 0.002 / std::sqrt((nz.array() - nz.mean()).square().sum());
  EXPECT_NEAR(g.slope_sigma, expected_sigma, 0.15 * expected_sigma);
  FigureSet figures;
  figures.AddGradient("stick_per_g", g, "m/g");
  ASSERT_NE(figures.Find("stick_per_g"), nullptr);
  EXPECT_EQ(figures.Find("stick_per_g")->value, g.slope);
  EXPECT_EQ(figures.Find("stick_per_g")->method, "linear regression");
  // A window of the turn.
  const Gradient half = StickPerG(r, "xe", "nz", {0.0, 14.95});
  EXPECT_EQ(half.num_points, 150);
  EXPECT_THROW(StickPerG(r, "stick", "nz"), InputError);
  // Static stability over trim points: elevator trim against speed.
  Eigen::VectorXd speed(6), de_trim(6);
  speed << 60, 70, 80, 90, 100, 110;
  de_trim << -0.080, -0.052, -0.031, -0.016, -0.005, 0.004;
  g = FitGradient(speed, de_trim);
  EXPECT_GT(g.slope, 0.0);  // stable: more nose-down elevator trim as speed rises
  EXPECT_GT(g.r_squared, 0.9);
  // Degenerate and bad input.
  EXPECT_EQ(FitGradient(x.head(2), y.head(2)).status, FitStatus::kTooFewSamples);
  EXPECT_EQ(FitGradient(Eigen::VectorXd::Ones(4), y4).status, FitStatus::kTooFewSamples);
  y4[2] = std::numeric_limits<double>::infinity();
  try {
    FitGradient(x4, y4);
    FAIL() << "no throw";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("point 3"), std::string::npos) << e.what();
  }
}

FigureSet FiguresOfModel(double dutch_omega, double dutch_zeta, double tau_r) {
  const double dt = 0.02;
  const Eigen::VectorXd t = Time(1000, dt);
  FigureSet set;
  {
    const Eigen::MatrixXd A = Mixed(ModeBlock(dutch_omega, dutch_zeta));
    const Eigen::VectorXd u = Doublet(t, 1.0, 1.0, 0.05);
    const Eigen::VectorXd r =
        SimulateLti(A, Eigen::Vector2d(1.0, -2.0), Eigen::RowVector2d(0.0, 1.0), u, dt)
            .row(0)
            .transpose();
    OscillationFitOptions o;
    o.window.start_s = 3.0 + 1e-9;
    set.AddOscillation("dutch_roll", FitDampedOscillation(t, r, o));
  }
  {
    InputSignal step;
    step.shape = InputSignal::Shape::kStep;
    step.amplitude = 0.1;
    const Eigen::VectorXd da = GenerateSignal(step, t);
    Eigen::MatrixXd A(1, 1);
    A << -1.0 / tau_r;
    const Eigen::VectorXd p =
        SimulateLti(A, Eigen::VectorXd::Constant(1, 6.0), Eigen::MatrixXd::Ones(1, 1), da, dt)
            .row(0)
            .transpose();
    set.AddRollMode(FitFirstOrderStep(t, p, InputStartTime(t, da)));
  }
  return set;
}

TEST(CompareFigures, PassesWithinPart60TolerancesAndFailsOutside) {
  const FigureSet airplane = FiguresOfModel(1.9, 0.12, 0.45);
  // Period 5 % long (passes ±10 %), ζ 0.03 higher (fails ±0.02), τ_R 20 % long (fails),
  // steady roll rate 6·0.1·τ_R: 20 % more, 0.054 rad/s = 3.1 °/s more (fails ±2 °/s).
  const FigureSet simulator = FiguresOfModel(1.9 / 1.05, 0.15, 0.54);
  std::vector<FigureTolerance> tolerances;
  for (const FigureTolerance& tol : Part60Tolerances()) {
    if (tol.name.rfind("dutch_roll", 0) == 0 || tol.name.rfind("roll_mode", 0) == 0) {
      tolerances.push_back(tol);
    }
  }
  tolerances.push_back({"stick_per_g", 0.0, 0.1, "test"});  // in neither set
  const FigureComparisonSummary summary = CompareFigures(airplane, simulator, tolerances);
  std::cout << summary.Report();
  auto row = [&](const std::string& name) -> const FigureComparison& {
    for (const auto& r : summary.rows) {
      if (r.name == name) return r;
    }
    ADD_FAILURE() << "no row " << name;
    return summary.rows.front();
  };
  const FigureComparison& period = row("dutch_roll.period");
  ASSERT_TRUE(period.compared);
  const double period_airplane = 2.0 * M_PI / (1.9 * std::sqrt(1.0 - 0.12 * 0.12));
  const double period_sim = 2.0 * M_PI / (1.9 / 1.05 * std::sqrt(1.0 - 0.15 * 0.15));
  EXPECT_NEAR(period.airplane, period_airplane, 1e-8);
  EXPECT_NEAR(period.difference, period_sim - period_airplane, 1e-8);
  EXPECT_NEAR(period.allowed, std::max(0.5, 0.1 * period_airplane), 1e-8);
  EXPECT_TRUE(period.pass);
  EXPECT_NEAR(row("dutch_roll.damping_ratio").difference, 0.03, 1e-8);
  EXPECT_FALSE(row("dutch_roll.damping_ratio").pass);
  EXPECT_FALSE(row("roll_mode.time_constant").pass);
  EXPECT_NEAR(row("roll_mode.steady_roll_rate").allowed, 2.0 * kDeg, 1e-12);  // > 10 %
  EXPECT_FALSE(row("roll_mode.steady_roll_rate").pass);
  EXPECT_FALSE(row("stick_per_g").compared);
  EXPECT_EQ(summary.missing, 1);
  EXPECT_FALSE(summary.AllPass());
  EXPECT_NE(summary.Report().find("MISSING"), std::string::npos);
  // The airplane against itself passes everything it holds.
  tolerances.pop_back();
  const FigureComparisonSummary same = CompareFigures(airplane, airplane, tolerances);
  EXPECT_TRUE(same.AllPass()) << same.Report();
  EXPECT_EQ(same.passed, static_cast<int>(tolerances.size()));
  // A tolerance with nothing allowed is refused, naming the figure.
  try {
    CompareFigures(airplane, airplane, {{"phugoid.period", 0.0, 0.0, ""}});
    FAIL() << "no throw";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("phugoid.period"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace aircraft
}  // namespace mlid
