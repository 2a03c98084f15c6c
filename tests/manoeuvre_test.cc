// SPDX-License-Identifier: Apache-2.0
#include "mlid/manoeuvre.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <complex>
#include <iostream>
#include <limits>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "mlid/error.h"

namespace mlid {
namespace {

using Shape = InputSignal::Shape;

// The signal at single times (each evaluated on an axis starting at t0 = 0).
double At(const InputSignal& s, double t) {
  Eigen::VectorXd time(2);
  time << 0.0, t;
  return GenerateSignal(s, time)[1];
}

InputSignal Signal(Shape shape) {
  InputSignal s;
  s.shape = shape;
  s.trim = 0.25;
  s.amplitude = 0.5;
  s.start_s = 2.0;
  s.pulse_s = 0.75;
  return s;
}

// (time, expected value) pairs; times sit strictly inside pieces, away from the edges.
void ExpectValues(const InputSignal& s, const std::vector<std::pair<double, double>>& expected) {
  for (const auto& [t, value] : expected) {
    EXPECT_DOUBLE_EQ(At(s, t), value) << ToString(s.shape) << " at t = " << t;
  }
}

TEST(GenerateSignal, Constant) {
  const InputSignal s = Signal(Shape::kConstant);
  ExpectValues(s, {{0.0, 0.25}, {1.9, 0.25}, {2.1, 0.25}, {100.0, 0.25}});
}

TEST(GenerateSignal, Step) {
  const InputSignal s = Signal(Shape::kStep);
  ExpectValues(s, {{0.0, 0.25}, {1.99, 0.25}, {2.0, 0.75}, {2.01, 0.75}, {50.0, 0.75}});
}

TEST(GenerateSignal, Pulse) {
  const InputSignal s = Signal(Shape::kPulse);
  ExpectValues(s, {{1.9, 0.25}, {2.0, 0.75}, {2.7, 0.75}, {2.8, 0.25}, {10.0, 0.25}});
}

TEST(GenerateSignal, Doublet) {
  const InputSignal s = Signal(Shape::kDoublet);
  // +A on [2, 2.75), -A on [2.75, 3.5), trim after.
  ExpectValues(s, {{1.9, 0.25},
                   {2.1, 0.75},
                   {2.7, 0.75},
                   {2.8, -0.25},
                   {3.4, -0.25},
                   {3.6, 0.25},
                   {9.0, 0.25}});
}

TEST(GenerateSignal, ThreeTwoOneOneTiming) {
  InputSignal s = Signal(Shape::k3211);
  s.pulse_s = 1.0;
  // +A for 3Δ on [2, 5), -A for 2Δ on [5, 7), +A for Δ on [7, 8), -A for Δ on [8, 9).
  ExpectValues(s, {{1.5, 0.25},
                   {2.0, 0.75},
                   {3.5, 0.75},
                   {4.9, 0.75},
                   {5.0, -0.25},
                   {6.9, -0.25},
                   {7.0, 0.75},
                   {7.9, 0.75},
                   {8.0, -0.25},
                   {8.9, -0.25},
                   {9.0, 0.25},
                   {20.0, 0.25}});
  // The same on a sampled axis: count the samples of each level at 0.01 s.
  const int n = 1200;
  const Eigen::VectorXd t = Eigen::VectorXd::LinSpaced(n, 0.0, 0.01 * (n - 1));
  const Eigen::VectorXd u = GenerateSignal(s, t);
  int up = 0, down = 0;
  for (int k = 0; k < n; ++k) {
    if (u[k] > 0.5) ++up;
    if (u[k] < 0.0) ++down;
  }
  // 4 Δ up and 3 Δ down; a sample landing on an edge may fall either side by rounding.
  EXPECT_NEAR(up, 400, 2);
  EXPECT_NEAR(down, 300, 2);
}

TEST(GenerateSignal, TimeIsMeasuredFromTheFirstSample) {
  const InputSignal s = Signal(Shape::kStep);
  Eigen::VectorXd time(3);
  time << 100.0, 101.9, 102.1;  // the manoeuvre starts 2 s after the first sample
  const Eigen::VectorXd u = GenerateSignal(s, time);
  EXPECT_EQ(u[0], 0.25);
  EXPECT_EQ(u[1], 0.25);
  EXPECT_EQ(u[2], 0.75);
}

TEST(GenerateSignal, LinearSweepFollowsItsFrequencyLaw) {
  InputSignal s = Signal(Shape::kSweep);
  s.sweep_start_hz = 0.2;
  s.sweep_end_hz = 1.8;
  s.sweep_duration_s = 16.0;
  // φ(τ) = 2π (f0 τ + ½ (f1 − f0)/T τ²), τ = t − start.
  for (double tau : {0.0, 0.37, 3.0, 7.77, 12.5, 16.0}) {
    const double phase = 2.0 * M_PI * (0.2 * tau + 0.5 * 1.6 / 16.0 * tau * tau);
    EXPECT_NEAR(At(s, 2.0 + tau), 0.25 + 0.5 * std::sin(phase), 1e-12) << "tau = " << tau;
  }
  // Trim before and after.
  EXPECT_EQ(At(s, 1.0), 0.25);
  EXPECT_EQ(At(s, 18.5), 0.25);
  // Zero crossings count the cycles: ∫ f dτ = (f0 + f1)/2 · T = 16 cycles, two each.
  const int n = 160001;
  const Eigen::VectorXd t = Eigen::VectorXd::LinSpaced(n, 2.0, 18.0);
  Eigen::VectorXd time(n + 1);
  time << 0.0, t;
  const Eigen::VectorXd u = GenerateSignal(s, time).tail(n).array() - 0.25;
  int crossings = 0;
  for (int k = 1; k < n; ++k) crossings += (u[k - 1] < 0.0) != (u[k] < 0.0);
  EXPECT_NEAR(crossings, 32, 1);
  // Instantaneous frequency from the spacing of crossings near τ = 8 s: f0 + (f1 − f0) τ/T.
  // Crossings at φ = mπ; near τ the spacing is 1 / (2 f(τ)).
  std::vector<double> at;
  for (int k = 1; k < n; ++k) {
    if ((u[k - 1] < 0.0) != (u[k] < 0.0)) at.push_back(t[k] - 2.0);
  }
  for (size_t m = 1; m < at.size(); ++m) {
    const double mid = 0.5 * (at[m] + at[m - 1]);
    const double f = 0.5 / (at[m] - at[m - 1]);
    EXPECT_NEAR(f, 0.2 + 1.6 * mid / 16.0, 0.02)
        << "between crossings at " << at[m - 1] << " and " << at[m];
  }
}

TEST(GenerateSignal, ExponentialSweepFollowsItsFrequencyLaw) {
  InputSignal s = Signal(Shape::kSweep);
  s.sweep_start_hz = 0.1;
  s.sweep_end_hz = 2.0;
  s.sweep_duration_s = 20.0;
  s.sweep_exponential = true;
  // f(τ) = f0 exp(kτ), k = ln(f1/f0)/T, φ(τ) = 2π f0 (exp(kτ) − 1)/k.
  const double k = std::log(20.0) / 20.0;
  for (double tau : {0.0, 1.1, 9.0, 15.3, 20.0}) {
    const double phase = 2.0 * M_PI * 0.1 * (std::exp(k * tau) - 1.0) / k;
    EXPECT_NEAR(At(s, 2.0 + tau), 0.25 + 0.5 * std::sin(phase), 1e-12) << "tau = " << tau;
  }
  // Equal start and end frequency: the linear law's constant-frequency sine.
  s.sweep_end_hz = 0.1;
  EXPECT_NEAR(At(s, 2.0 + 2.5), 0.25 + 0.5 * std::sin(2.0 * M_PI * 0.1 * 2.5), 1e-12);
}

TEST(InputSignal, IsValidNamesTheField) {
  std::string error;
  InputSignal s;
  EXPECT_TRUE(s.IsValid(&error)) << error;
  EXPECT_TRUE(s.IsValid(nullptr));

  auto expect_invalid = [](const InputSignal& bad, const std::string& field) {
    std::string message;
    EXPECT_FALSE(bad.IsValid(&message)) << field;
    EXPECT_NE(message.find(field), std::string::npos)
        << "expected '" << field << "' in '" << message << "'";
    EXPECT_FALSE(bad.IsValid(nullptr));
  };
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  InputSignal bad;
  bad.pulse_s = 0.0;
  expect_invalid(bad, "pulse_s");
  bad.pulse_s = -1.0;
  expect_invalid(bad, "pulse_s");
  bad.pulse_s = nan;
  expect_invalid(bad, "pulse_s");
  bad.pulse_s = inf;
  expect_invalid(bad, "pulse_s");
  bad = InputSignal();
  bad.amplitude = nan;
  expect_invalid(bad, "amplitude");
  bad = InputSignal();
  bad.trim = inf;
  expect_invalid(bad, "trim");
  bad = InputSignal();
  bad.start_s = nan;
  expect_invalid(bad, "start_s");

  InputSignal sweep;
  sweep.shape = Shape::kSweep;
  EXPECT_TRUE(sweep.IsValid(&error)) << error;
  bad = sweep;
  bad.sweep_start_hz = 0.0;
  expect_invalid(bad, "sweep_start_hz");
  bad = sweep;
  bad.sweep_end_hz = -1.0;
  expect_invalid(bad, "sweep_end_hz");
  bad = sweep;
  bad.sweep_duration_s = 0.0;
  expect_invalid(bad, "sweep_duration_s");
  // Sweep fields are not checked for other shapes.
  bad.shape = Shape::kDoublet;
  EXPECT_TRUE(bad.IsValid(&error)) << error;
}

TEST(ParseShape, NamesRoundTrip) {
  for (Shape shape : {Shape::kConstant, Shape::kStep, Shape::kPulse, Shape::kDoublet, Shape::k3211,
                      Shape::kSweep, Shape::kSine, Shape::kRampHold}) {
    Shape parsed = Shape::kConstant;
    ASSERT_TRUE(ParseShape(ToString(shape), &parsed)) << ToString(shape);
    EXPECT_EQ(parsed, shape) << ToString(shape);
  }
  Shape parsed = Shape::kStep;
  EXPECT_TRUE(ParseShape("3-2-1-1", &parsed));
  EXPECT_EQ(parsed, Shape::k3211);
  EXPECT_TRUE(ParseShape("none", &parsed));
  EXPECT_EQ(parsed, Shape::kConstant);
  parsed = Shape::kPulse;
  EXPECT_FALSE(ParseShape("Doublet", &parsed));
  EXPECT_FALSE(ParseShape("", &parsed));
  EXPECT_FALSE(ParseShape("chirp", &parsed));
  EXPECT_EQ(parsed, Shape::kPulse);  // untouched on failure
}

TEST(GenerateSignal, StickPumpingIsWholeCyclesOfASine) {
  InputSignal s = Signal(Shape::kSine);
  s.sine_frequency_hz = 0.8;
  s.sine_cycles = 4.0;  // 5 s
  for (double tau : {0.0, 0.1, 0.31, 2.2, 4.99}) {
    EXPECT_NEAR(At(s, 2.0 + tau), 0.25 + 0.5 * std::sin(2.0 * M_PI * 0.8 * tau), 1e-12);
  }
  EXPECT_EQ(At(s, 1.99), 0.25);
  EXPECT_EQ(At(s, 7.01), 0.25);
  EXPECT_EQ(At(s, 30.0), 0.25);
  // Stick pumping parses under both names.
  Shape parsed = Shape::kStep;
  EXPECT_TRUE(ParseShape("stick-pumping", &parsed));
  EXPECT_EQ(parsed, Shape::kSine);
}

TEST(GenerateSignal, RampHoldRampsHoldsAndReturns) {
  InputSignal s = Signal(Shape::kRampHold);
  s.ramp_s = 2.0;
  s.hold_s = 3.0;
  // Up on [2, 4], held to 7, down to trim at 9.
  ExpectValues(
      s,
      {{1.9, 0.25}, {3.0, 0.5}, {4.0, 0.75}, {6.9, 0.75}, {8.0, 0.5}, {8.5, 0.375}, {9.1, 0.25}});
  s.hold_s = std::numeric_limits<double>::infinity();
  EXPECT_EQ(At(s, 1000.0), 0.75);
  s.ramp_s = 0.0;  // a step
  EXPECT_EQ(At(s, 1.99), 0.25);
  EXPECT_EQ(At(s, 2.0), 0.75);
}

TEST(InputSignal, NewShapesCheckTheirFields) {
  InputSignal s = Signal(Shape::kSine);
  std::string error;
  s.sine_frequency_hz = 0.0;
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("sine_frequency_hz"), std::string::npos) << error;
  s = Signal(Shape::kSine);
  s.sine_cycles = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("sine_cycles"), std::string::npos) << error;
  s = Signal(Shape::kRampHold);
  s.ramp_s = -1.0;
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("ramp_s"), std::string::npos) << error;
  s = Signal(Shape::kRampHold);
  s.hold_s = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(s.IsValid(&error));
  EXPECT_NE(error.find("hold_s"), std::string::npos) << error;
}

TEST(RelativePeakFactor, ClosedForms) {
  // A sinusoid over whole periods: 1. A square wave: 1/√2. A constant c: 2·0/… = 0.
  const int n = 1000;
  Eigen::VectorXd sine(n), square(n);
  for (int k = 0; k < n; ++k) {
    sine[k] = 3.0 * std::sin(2.0 * M_PI * 5.0 * k / n);  // peaks on samples
    square[k] = k % 100 < 50 ? 2.0 : -2.0;
  }
  EXPECT_NEAR(RelativePeakFactor(sine), 1.0, 1e-12);
  EXPECT_NEAR(RelativePeakFactor(square), 1.0 / std::sqrt(2.0), 1e-12);
  EXPECT_TRUE(std::isnan(RelativePeakFactor(Eigen::VectorXd::Zero(10))));
  EXPECT_TRUE(std::isnan(RelativePeakFactor(Eigen::VectorXd::Ones(1))));
}

// Samples one period of each input on a fine grid independent of the design's.
Eigen::MatrixXd OnePeriod(const MultisineDesign& d, int n) {
  Eigen::VectorXd t(n + 1);
  t[0] = 0.0;  // the first sample only sets the time origin
  for (int k = 0; k < n; ++k) t[k + 1] = d.period_s * k / n;
  return GenerateMultisine(d, t, 0.0).rightCols(n);
}

TEST(Multisine, OptimisedPeakFactorIsBelowSchroeders) {
  MultisineOptions o;
  o.period_s = 20.0;
  o.min_frequency_hz = 0.1;
  o.max_frequency_hz = 1.5;  // harmonics 2…30
  const MultisineDesign d = DesignMultisine(o);
  ASSERT_EQ(d.inputs.size(), 1u);
  const MultisineInput& in = d.inputs[0];
  EXPECT_EQ(in.harmonics.size(), 29u);
  EXPECT_EQ(in.harmonics.front(), 2);
  EXPECT_EQ(in.harmonics.back(), 30);
  // Measured on an independent 20000-sample grid.
  const Eigen::VectorXd u = OnePeriod(d, 20000).row(0).transpose();
  const double rpf = RelativePeakFactor(u);
  o.optimise_phases = false;
  const Eigen::VectorXd schroeder = OnePeriod(DesignMultisine(o), 20000).row(0).transpose();
  const double rpf_schroeder = RelativePeakFactor(schroeder);
  std::cout << "relative peak factor: Schroeder " << rpf_schroeder << ", optimised " << rpf << " ("
            << d.evaluations << " evaluations)\n";
  EXPECT_LT(rpf, rpf_schroeder - 0.05);
  EXPECT_LT(rpf, 1.15);
  EXPECT_NEAR(rpf, in.peak_factor, 0.01);
  EXPECT_NEAR(rpf_schroeder, in.schroeder_peak_factor, 0.01);
  // Peak amplitude 1 (scaled on the design grid), start and end at zero.
  EXPECT_NEAR(u.cwiseAbs().maxCoeff(), 1.0, 2e-3);
  EXPECT_NEAR(u[0], 0.0, 1e-9);
}

TEST(Multisine, InputsAreOrthogonalAndTheirSpectraSitOnTheirHarmonics) {
  MultisineOptions o;
  o.num_inputs = 3;
  o.period_s = 12.0;
  o.min_frequency_hz = 0.15;
  o.max_frequency_hz = 2.0;
  o.amplitudes = {0.05, 0.03, 0.08};
  const MultisineDesign d = DesignMultisine(o);
  ASSERT_EQ(d.inputs.size(), 3u);
  // Harmonics 2…24 dealt out in turn: disjoint, covering the band.
  std::set<int> all;
  for (const auto& in : d.inputs) {
    for (int k : in.harmonics) EXPECT_TRUE(all.insert(k).second) << "harmonic " << k << " twice";
  }
  EXPECT_EQ(all.size(), 23u);
  EXPECT_EQ(*all.begin(), 2);
  EXPECT_EQ(*all.rbegin(), 24);
  EXPECT_EQ(d.inputs[0].harmonics[1] - d.inputs[0].harmonics[0], 3);
  const int n = 1200;  // 100 Hz over one period
  const Eigen::MatrixXd u = OnePeriod(d, n);
  for (int j = 0; j < 3; ++j) {
    // DFT over the period: the energy of input j at its own harmonics is all of it.
    std::set<int> own(d.inputs[j].harmonics.begin(), d.inputs[j].harmonics.end());
    double own_energy = 0.0, other_energy = 0.0;
    for (int k = 0; k <= n / 2; ++k) {
      std::complex<double> c = 0.0;
      for (int s = 0; s < n; ++s) c += u(j, s) * std::polar(1.0, -2.0 * M_PI * k * s / n);
      (own.count(k) ? own_energy : other_energy) += std::norm(c);
    }
    EXPECT_LT(other_energy, 1e-20 * own_energy) << "input " << j;
    // Parseval: rms² = Σ a²/2.
    EXPECT_NEAR(u.row(j).squaredNorm() / n, d.inputs[j].amplitudes.squaredNorm() / 2.0,
                1e-12 * d.inputs[j].amplitudes.squaredNorm());
    EXPECT_NEAR(u.row(j).cwiseAbs().maxCoeff(), o.amplitudes[j], 3e-3 * o.amplitudes[j]);
    EXPECT_LT(d.inputs[j].peak_factor, d.inputs[j].schroeder_peak_factor) << "input " << j;
    for (int i = 0; i < j; ++i) {
      const double inner = u.row(i).dot(u.row(j)) / n;
      EXPECT_LT(std::abs(inner), 1e-14) << "inputs " << i << " and " << j;
    }
  }
  // Zero outside [start, start + cycles T].
  Eigen::VectorXd t = Eigen::VectorXd::LinSpaced(4001, 0.0, 40.0);
  const Eigen::MatrixXd two = GenerateMultisine(d, t, 5.0, 2.0);
  for (int k = 0; k < t.size(); ++k) {
    if (t[k] < 5.0 || t[k] > 29.0) {
      ASSERT_EQ(two.col(k).cwiseAbs().maxCoeff(), 0.0) << t[k];
    }
  }
  // The second cycle repeats the first.
  EXPECT_NEAR((two.col(500 + 1200) - two.col(500)).cwiseAbs().maxCoeff(), 0.0, 1e-12);
  EXPECT_THROW(GenerateMultisine(d, t, 5.0, 0.0), InputError);
  EXPECT_THROW(GenerateMultisine(d, t, std::numeric_limits<double>::quiet_NaN()), InputError);
}

TEST(MultisineOptions, IsValidNamesTheField) {
  auto expect_invalid = [](const MultisineOptions& o, const std::string& field) {
    std::string error;
    EXPECT_FALSE(o.IsValid(&error)) << field;
    EXPECT_NE(error.find(field), std::string::npos) << error;
    EXPECT_THROW(DesignMultisine(o), InputError) << field;
  };
  EXPECT_TRUE(MultisineOptions().IsValid(nullptr));
  MultisineOptions o;
  o.num_inputs = 0;
  expect_invalid(o, "num_inputs");
  o = {};
  o.period_s = -1.0;
  expect_invalid(o, "period_s");
  o = {};
  o.min_frequency_hz = 0.0;
  expect_invalid(o, "min_frequency_hz");
  o = {};
  o.max_frequency_hz = 0.05;
  expect_invalid(o, "max_frequency_hz");
  o = {};
  o.num_inputs = 40;  // 29 harmonics in 0.1…1.5 Hz at T = 20 s
  expect_invalid(o, "num_inputs");
  o = {};
  o.amplitudes = {1.0, 2.0};
  expect_invalid(o, "amplitudes");
  o = {};
  o.amplitudes = {-1.0};
  expect_invalid(o, "amplitudes");
  o = {};
  o.max_evaluations = 0;
  expect_invalid(o, "max_evaluations");
  o = {};
  o.grid_samples = 10;
  expect_invalid(o, "grid_samples");
}

TEST(Programme, BankToBankAlternatesAndEndsWingsLevel) {
  ProgrammeOptions o;
  o.programme = Programme::kBankToBank;
  o.aileron_trim_rad = 0.01;
  o.aileron_amplitude_rad = 0.1;
  o.roll_pulse_s = 2.0;
  o.bank_hold_s = 3.0;
  o.reversals = 2;
  o.start_s = 1.0;
  EXPECT_DOUBLE_EQ(ProgrammeDuration(o), 2.0 + 3 * 3.0 + 2 * 2.0);  // 15 s
  const Eigen::VectorXd t = Eigen::VectorXd::LinSpaced(2001, 0.0, 20.0);
  const Record r = GenerateProgramme(o, t);
  EXPECT_EQ(r.source(), "programme:bank-to-bank");
  const Eigen::VectorXd da = r.values("da").array() - 0.01;
  // Pulses: +A [1, 2), 0 to 5, −A [5, 7), 0 to 10, +A [10, 12), 0 to 15, −A [15, 16).
  auto at = [&](double time) { return da[static_cast<int>(std::lround(time * 100))]; };
  EXPECT_NEAR(at(1.5), 0.1, 1e-15);
  EXPECT_NEAR(at(3.0), 0.0, 1e-15);
  EXPECT_NEAR(at(6.0), -0.1, 1e-15);
  EXPECT_NEAR(at(8.0), 0.0, 1e-15);
  EXPECT_NEAR(at(11.0), 0.1, 1e-15);
  EXPECT_NEAR(at(15.5), -0.1, 1e-15);
  EXPECT_NEAR(at(16.5), 0.0, 1e-15);
  // Zero integral (rectangle rule on 0.01 s): a roll integrator ends where it began.
  EXPECT_NEAR(da.sum() * 0.01, 0.0, 1e-12);
  int sign_changes = 0;
  double last = 0.0;
  for (int k = 0; k < da.size(); ++k) {
    if (da[k] != 0.0) {
      if (last != 0.0 && (da[k] > 0) != (last > 0)) ++sign_changes;
      last = da[k];
    }
  }
  EXPECT_EQ(sign_changes, 3);
  for (const char* other : {"de", "dr"}) EXPECT_EQ(r.values(other).cwiseAbs().maxCoeff(), 0.0);
  EXPECT_EQ(r.values("throttle").minCoeff(), 0.5);
  EXPECT_EQ(r.channel("throttle").si_unit, "1");
}

TEST(Programme, SteadyHeadingSideslipCrossControls) {
  ProgrammeOptions o;
  o.programme = Programme::kSteadyHeadingSideslip;
  o.rudder_trim_rad = -0.02;
  o.aileron_trim_rad = 0.005;
  o.rudder_amplitude_rad = 0.12;
  o.aileron_per_rudder = -0.4;
  o.ramp_s = 2.0;
  o.hold_s = 6.0;
  const Eigen::VectorXd t = Eigen::VectorXd::LinSpaced(1501, 0.0, 15.0);
  const Record r = GenerateProgramme(o, t);
  const Eigen::VectorXd dr = r.values("dr").array() + 0.02;
  const Eigen::VectorXd da = r.values("da").array() - 0.005;
  EXPECT_NEAR((da + 0.4 * dr).cwiseAbs().maxCoeff(), 0.0, 1e-15);
  EXPECT_NEAR(dr[200], 0.06, 1e-15);   // half way up the ramp at t = 2 s
  EXPECT_NEAR(dr[500], 0.12, 1e-15);   // held
  EXPECT_NEAR(dr[1000], 0.06, 1e-15);  // half way back
  EXPECT_NEAR(dr[1200], 0.0, 1e-15);
  EXPECT_DOUBLE_EQ(ProgrammeDuration(o), 10.0);
}

TEST(Programme, LevelAccelerationAndDecelerationMoveOnlyTheThrottle) {
  ProgrammeOptions o;
  o.programme = Programme::kLevelAcceleration;
  o.throttle_trim = 0.4;
  o.throttle_change = 0.5;
  o.throttle_ramp_s = 2.0;
  o.elevator_trim_rad = -0.03;
  const Eigen::VectorXd t = Eigen::VectorXd::LinSpaced(601, 0.0, 60.0);
  Record r = GenerateProgramme(o, t);
  EXPECT_NEAR(r.values("throttle")[0], 0.4, 1e-15);
  EXPECT_NEAR(r.values("throttle")[20], 0.4 + 0.25, 1e-15);  // t = 2 s, half way
  EXPECT_NEAR(r.values("throttle")[600], 0.9, 1e-15);
  EXPECT_EQ(r.values("de").maxCoeff(), -0.03);
  EXPECT_EQ(r.values("de").minCoeff(), -0.03);
  o.programme = Programme::kLevelDeceleration;
  o.throttle_change = 0.3;
  r = GenerateProgramme(o, t);
  EXPECT_NEAR(r.values("throttle")[600], 0.1, 1e-15);
  o.throttle_change = 0.5;  // would go below idle
  std::string error;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("throttle_change"), std::string::npos) << error;
  EXPECT_THROW(GenerateProgramme(o, t), InputError);
}

TEST(Programme, NamesRoundTripAndBadOptionsAreNamed) {
  for (Programme p : {Programme::kLevelAcceleration, Programme::kLevelDeceleration,
                      Programme::kSteadyHeadingSideslip, Programme::kBankToBank}) {
    Programme parsed = Programme::kBankToBank;
    ASSERT_TRUE(ParseProgramme(ToString(p), &parsed)) << ToString(p);
    EXPECT_EQ(parsed, p);
  }
  Programme parsed = Programme::kLevelAcceleration;
  EXPECT_FALSE(ParseProgramme("bank to bank", &parsed));
  EXPECT_EQ(parsed, Programme::kLevelAcceleration);
  auto expect_invalid = [](const ProgrammeOptions& o, const std::string& field) {
    std::string error;
    EXPECT_FALSE(o.IsValid(&error)) << field;
    EXPECT_NE(error.find(field), std::string::npos) << error;
  };
  ProgrammeOptions o;
  o.reversals = -1;
  expect_invalid(o, "reversals");
  o = {};
  o.roll_pulse_s = 0.0;
  expect_invalid(o, "roll_pulse_s");
  o = {};
  o.aileron_amplitude_rad = std::numeric_limits<double>::quiet_NaN();
  expect_invalid(o, "aileron_amplitude_rad");
  o = {};
  o.rudder_channel = "da";
  expect_invalid(o, "'da'");
  o = {};
  o.throttle_trim = 1.5;
  expect_invalid(o, "throttle_trim");
  o = {};
  o.programme = Programme::kSteadyHeadingSideslip;
  o.hold_s = 0.0;
  expect_invalid(o, "hold_s");
  o.hold_s = 1.0;
  o.aileron_per_rudder = std::numeric_limits<double>::infinity();
  expect_invalid(o, "aileron_per_rudder");
}

}  // namespace
}  // namespace mlid
