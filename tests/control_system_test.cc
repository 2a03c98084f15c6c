// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/control_system.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <string>

#include "mlid/error.h"

namespace mlid {
namespace aircraft {
namespace {

constexpr double kDt = 0.01;

Eigen::VectorXd Time(int n, double dt = kDt) {
  return Eigen::VectorXd::LinSpaced(n, 0.0, dt * (n - 1));
}

Eigen::VectorXd Sine(const Eigen::VectorXd& t, double amplitude, double hz) {
  return (amplitude * (2.0 * M_PI * hz * t.array()).sin()).matrix();
}

// A triangle wave between -a and +a with period p, starting at 0 and rising.
Eigen::VectorXd Triangle(const Eigen::VectorXd& t, double a, double p) {
  Eigen::VectorXd u(t.size());
  for (int k = 0; k < t.size(); ++k) {
    const double phase = std::fmod(t[k] / p + 0.25, 1.0);  // 0.25 → value 0, rising
    u[k] = a * (phase < 0.5 ? 4.0 * phase - 1.0 : 3.0 - 4.0 * phase);
  }
  return u;
}

TEST(ControlChannel, DefaultIsTheIdentity) {
  std::mt19937 rng(7);
  std::normal_distribution<double> normal(0.0, 3.0);
  const Eigen::VectorXd t = Time(500);
  Eigen::VectorXd u(t.size());
  for (int k = 0; k < u.size(); ++k) u[k] = normal(rng);
  const Eigen::VectorXd s = ApplyControlChannel(ControlChannelOptions(), t, u);
  for (int k = 0; k < u.size(); ++k) ASSERT_EQ(s[k], u[k]) << "sample " << k;
}

TEST(ControlChannel, GearingAndOffset) {
  ControlChannelOptions o;
  o.gearing = -0.02;  // rad per N
  o.surface_offset = 0.05;
  const Eigen::VectorXd t = Time(100);
  const Eigen::VectorXd u = Sine(t, 40.0, 1.3);
  const Eigen::VectorXd s = ApplyControlChannel(o, t, u);
  for (int k = 0; k < u.size(); ++k) EXPECT_NEAR(s[k], 0.05 - 0.02 * u[k], 1e-15);
}

TEST(ControlChannel, DeadzoneSwallowsSmallInputsAndShiftsLargeOnes) {
  ControlChannelOptions o;
  o.deadzone = 0.5;
  const Eigen::VectorXd t = Time(400);
  const Eigen::VectorXd small = Sine(t, 0.49, 0.7);
  EXPECT_EQ(ApplyControlChannel(o, t, small).cwiseAbs().maxCoeff(), 0.0);
  const Eigen::VectorXd large = Sine(t, 2.0, 0.7);
  const Eigen::VectorXd s = ApplyControlChannel(o, t, large);
  for (int k = 0; k < t.size(); ++k) {
    const double expected =
        std::abs(large[k]) <= 0.5 ? 0.0 : large[k] - std::copysign(0.5, large[k]);
    EXPECT_NEAR(s[k], expected, 1e-15) << "t = " << t[k];
  }
  // The peak loses exactly the deadzone.
  EXPECT_NEAR(s.maxCoeff(), large.maxCoeff() - 0.5, 1e-15);
}

TEST(ControlChannel, NoOutputUntilTheForceExceedsTheBreakout) {
  ControlChannelOptions o;
  o.breakout = 8.0;  // N
  o.gearing = 0.01;
  // A force ramp 0 → 20 N over 2 s: the surface leaves zero when the force passes 8 N.
  const Eigen::VectorXd t = Time(201);
  const Eigen::VectorXd force = 10.0 * t;
  const Eigen::VectorXd s = ApplyControlChannel(o, t, force);
  for (int k = 0; k < t.size(); ++k) {
    if (force[k] <= 8.0) {
      EXPECT_EQ(s[k], 0.0) << "force " << force[k];
    } else {
      EXPECT_NEAR(s[k], 0.01 * (force[k] - 8.0), 1e-15) << "force " << force[k];
    }
  }
  // Symmetric for pull and push.
  EXPECT_NEAR(ApplyControlChannel(o, t, -force)[200], -0.12, 1e-15);
}

TEST(ControlChannel, CoulombFrictionIsAPlayOfTwiceTheFrictionForce) {
  ControlChannelOptions o;
  o.friction = 2.0;  // N
  const Eigen::VectorXd t = Time(2001);
  const Eigen::VectorXd force = Triangle(t, 10.0, 8.0);  // ±10 N, 8 s period
  const Eigen::VectorXd x = ApplyControlChannel(o, t, force);
  // The force moves at 5 N/s, peaks at t = 2 s (+10 N) and bottoms at t = 6 s (-10 N).
  // After each reversal the stick stays put until the force has moved 2 F_c (0.8 s);
  // then it trails a rising force by F_c and leads a falling one by F_c.
  int sliding = 0, held = 0;
  for (int k = 1; k < t.size(); ++k) {
    const double tau = std::fmod(t[k] + 1e-9, 8.0);
    if ((tau > 0.45 && tau < 1.95) || tau > 6.85) {
      EXPECT_NEAR(x[k], force[k] - 2.0, 1e-12) << "rising, t = " << t[k];
      ++sliding;
    } else if (tau > 2.85 && tau < 5.95) {
      EXPECT_NEAR(x[k], force[k] + 2.0, 1e-12) << "falling, t = " << t[k];
      ++sliding;
    } else if (tau > 2.0 && tau < 2.79) {
      EXPECT_NEAR(x[k], 8.0, 1e-12) << "held after the peak, t = " << t[k];
      ++held;
    } else if (tau > 6.0 && tau < 6.79) {
      EXPECT_NEAR(x[k], -8.0, 1e-12) << "held after the trough, t = " << t[k];
      ++held;
    }
  }
  EXPECT_GT(sliding, 1300);
  EXPECT_GT(held, 300);
  // A small oscillation inside the friction band never moves the stick.
  const Eigen::VectorXd small = Sine(t, 1.9, 0.5);
  EXPECT_EQ(ApplyControlChannel(o, t, small).cwiseAbs().maxCoeff(), 0.0);
  // Loop width: the stick at zero force on the way down minus on the way up = 2 F_c.
  EXPECT_NEAR(x[400], 2.0, 1e-12);       // t = 4 s: the force is back at 0, falling
  EXPECT_NEAR(x[800 + 0], -2.0, 1e-12);  // t = 8 s: 0 N, rising
}

TEST(ControlChannel, StictionBreaksAwayAboveTheStaticForceThenSlidesWithCoulomb) {
  ControlChannelOptions o;
  o.friction = 1.0;
  o.stiction = 3.0;
  // Ramp at 1 N/s: the stick breaks away when the force passes 3 N, jumps to
  // F − F_c, and then trails the force by F_c.
  const Eigen::VectorXd t = Time(1001);
  Eigen::VectorXd force = t;
  Eigen::VectorXd x = ApplyControlChannel(o, t, force);
  for (int k = 0; k < t.size(); ++k) {
    if (force[k] <= 3.0) {
      EXPECT_EQ(x[k], 0.0) << "force " << force[k];
    } else {
      EXPECT_NEAR(x[k], force[k] - 1.0, 1e-12) << "force " << force[k];
    }
  }
  // A pause sticks the stick again: after the ramp stops at 6 N and resumes, the
  // stick waits until the force is 3 N past it (x = 5 N, so until 8 N).
  for (int k = 0; k < t.size(); ++k) {
    force[k] = t[k] < 6.0 ? t[k] : (t[k] < 7.0 ? 6.0 : 6.0 + (t[k] - 7.0));
  }
  x = ApplyControlChannel(o, t, force);
  for (int k = 0; k < t.size(); ++k) {
    if (t[k] >= 6.0 && force[k] <= 8.0 - 1e-9) {
      EXPECT_NEAR(x[k], 5.0, 1e-12) << "t = " << t[k];
    }
    if (force[k] > 8.0 + 1e-9) {
      EXPECT_NEAR(x[k], force[k] - 1.0, 1e-12) << "t = " << t[k];
    }
  }
  // Stiction below the Coulomb force is refused.
  o.stiction = 0.5;
  std::string error;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("stiction"), std::string::npos) << error;
}

TEST(ControlChannel, DelayOfWholeStepsShiftsTheResponseExactly) {
  ControlChannelOptions o;
  o.time_delay_s = 0.13;  // 13 steps of 0.01 s
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  const Eigen::VectorXd t = Time(600);
  Eigen::VectorXd u(t.size());
  for (int k = 0; k < u.size(); ++k) u[k] = uniform(rng);
  const Eigen::VectorXd s = ApplyControlChannel(o, t, u);
  for (int k = 0; k < u.size(); ++k) {
    ASSERT_EQ(s[k], u[std::max(0, k - 13)]) << "sample " << k;
  }
}

TEST(ControlChannel, DelayBetweenSamplesInterpolates) {
  ControlChannelOptions o;
  o.time_delay_s = 0.0437;
  // A ramp is delayed exactly by linear interpolation, on a uniform and on a jittered axis.
  Eigen::VectorXd t = Time(300);
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> jitter(-0.003, 0.003);
  Eigen::VectorXd t_jitter = t;
  for (int k = 1; k < t.size(); ++k) t_jitter[k] = t[k] + jitter(rng);
  for (const Eigen::VectorXd& axis : {t, t_jitter}) {
    const Eigen::VectorXd ramp = 2.5 * axis;
    const Eigen::VectorXd s = ApplyControlChannel(o, axis, ramp);
    for (int k = 0; k < axis.size(); ++k) {
      const double expected = 2.5 * std::max(0.0, axis[k] - 0.0437);
      EXPECT_NEAR(s[k], expected, 1e-12) << "t = " << axis[k];
    }
  }
  // A 1 Hz sine at 100 Hz sampling: the delayed output is the shifted sine to within
  // the interpolation error (Δt²/8 · ω² A = 5e-4 A).
  const Eigen::VectorXd sine = Sine(t, 1.0, 1.0);
  const Eigen::VectorXd s = ApplyControlChannel(o, t, sine);
  for (int k = 10; k < t.size(); ++k) {
    EXPECT_NEAR(s[k], std::sin(2.0 * M_PI * (t[k] - 0.0437)), 5e-4) << "t = " << t[k];
  }
}

TEST(ControlChannel, FirstOrderActuatorFollowsTheClosedForm) {
  ControlChannelOptions o;
  o.actuator_time_constant_s = 0.1;
  const double T = 0.1;
  // Ramp c = r t: s = r (t − T + T e^{−t/T}), exact for a command linear over each step.
  const Eigen::VectorXd t = Time(200);
  const Eigen::VectorXd ramp = 3.0 * t;
  Eigen::VectorXd s = ApplyControlChannel(o, t, ramp);
  for (int k = 0; k < t.size(); ++k) {
    EXPECT_NEAR(s[k], 3.0 * (t[k] - T + T * std::exp(-t[k] / T)), 1e-12) << "t = " << t[k];
  }
  // A step at sample 1 (the command rises linearly over the first step, then holds):
  // s(t) = 1 − (T/Δt)(e^{Δt/T} − 1) e^{−t/T} for t ≥ Δt.
  Eigen::VectorXd step = Eigen::VectorXd::Ones(t.size());
  step[0] = 0.0;
  s = ApplyControlChannel(o, t, step);
  for (int k = 1; k < t.size(); ++k) {
    const double expected = 1.0 - T / kDt * (std::exp(kDt / T) - 1.0) * std::exp(-t[k] / T);
    EXPECT_NEAR(s[k], expected, 1e-12) << "t = " << t[k];
  }
  // The 63 % point lies one time constant after the mean time of the command's rise
  // (half a step), between samples 10 and 11.
  EXPECT_LT(s[10], 1.0 - std::exp(-1.0));
  EXPECT_GT(s[11], 1.0 - std::exp(-1.0));
}

TEST(ControlChannel, RateLimitTurnsAStepIntoARamp) {
  ControlChannelOptions o;
  o.rate_limit = 0.5;  // rad/s
  const Eigen::VectorXd t = Time(300);
  Eigen::VectorXd step = Eigen::VectorXd::Constant(t.size(), 0.4);
  step[0] = 0.0;
  ControlChannel channel(o);
  channel.Reset(0.0);
  for (int k = 1; k < t.size(); ++k) {
    const double s = channel.Step(step[k], kDt);
    const double expected = std::min(0.4, 0.5 * t[k]);
    EXPECT_NEAR(s, expected, 1e-12) << "t = " << t[k];
    EXPECT_EQ(channel.rate_limited(), 0.5 * t[k] < 0.4 - 1e-9) << "t = " << t[k];
  }
}

TEST(ControlChannel, PositionLimitsClampTheSurface) {
  ControlChannelOptions o;
  o.position_min = -0.2;
  o.position_max = 0.3;
  o.actuator_time_constant_s = 0.05;
  const Eigen::VectorXd t = Time(1000);
  const Eigen::VectorXd u = Sine(t, 1.0, 0.25);
  ControlChannel channel(o);
  channel.Reset(u[0]);
  double lowest = 0.0, highest = 0.0;
  int limited = 0;
  for (int k = 1; k < t.size(); ++k) {
    const double s = channel.Step(u[k], kDt);
    lowest = std::min(lowest, s);
    highest = std::max(highest, s);
    limited += channel.position_limited();
  }
  EXPECT_EQ(highest, 0.3);
  EXPECT_EQ(lowest, -0.2);
  EXPECT_GT(limited, 100);
  // A limited actuator leaves the limit as soon as the command comes back.
  ControlChannel c2(o);
  c2.Reset(1.0);
  EXPECT_EQ(c2.surface(), 0.3);
  EXPECT_TRUE(c2.position_limited());
  // The first step still commands more than the limit (the command ramps down from 1
  // over the step); from then on the surface decays from the limit, s = 0.3 e^{-(k-1)Δt/T}.
  EXPECT_EQ(c2.Step(0.0, kDt), 0.3);
  for (int k = 2; k < 20; ++k) {
    EXPECT_NEAR(c2.Step(0.0, kDt), 0.3 * std::exp(-(k - 1) * kDt / 0.05), 1e-14) << "step " << k;
    EXPECT_FALSE(c2.position_limited());
  }
}

TEST(ControlChannel, ResetStartsInEquilibrium) {
  ControlChannelOptions o;
  o.breakout = 1.0;
  o.friction = 0.5;
  o.deadzone = 0.2;
  o.gearing = 0.1;
  o.time_delay_s = 0.05;
  o.actuator_time_constant_s = 0.08;
  o.rate_limit = 1.0;
  ControlChannel channel(o);
  const double s0 = channel.Reset(5.0);
  EXPECT_NEAR(s0, 0.1 * (5.0 - 1.0 - 0.2), 1e-15);
  for (int k = 0; k < 50; ++k) EXPECT_NEAR(channel.Step(5.0, kDt), s0, 1e-15);
  EXPECT_NEAR(channel.time_s(), 0.5, 1e-12);
}

TEST(ControlChannelOptions, IsValidNamesTheChannelAndTheField) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  auto expect_invalid = [](ControlChannelOptions o, const std::string& field) {
    o.name = "elevator";
    std::string error;
    EXPECT_FALSE(o.IsValid(&error)) << field;
    EXPECT_FALSE(o.IsValid(nullptr));
    EXPECT_NE(error.find(field), std::string::npos) << error;
    EXPECT_NE(error.find("elevator"), std::string::npos) << error;
    EXPECT_THROW(ControlChannel{o}, InputError);
  };
  EXPECT_TRUE(ControlChannelOptions().IsValid(nullptr));
  ControlChannelOptions o;
  o.breakout = -1.0;
  expect_invalid(o, "breakout");
  o = {};
  o.friction = nan;
  expect_invalid(o, "friction");
  o = {};
  o.deadzone = inf;
  expect_invalid(o, "deadzone");
  o = {};
  o.gearing = 0.0;
  expect_invalid(o, "gearing");
  o = {};
  o.surface_offset = nan;
  expect_invalid(o, "surface_offset");
  o = {};
  o.time_delay_s = -0.1;
  expect_invalid(o, "time_delay_s");
  o = {};
  o.actuator_time_constant_s = nan;
  expect_invalid(o, "actuator_time_constant_s");
  o = {};
  o.rate_limit = 0.0;
  expect_invalid(o, "rate_limit");
  o = {};
  o.rate_limit = nan;
  expect_invalid(o, "rate_limit");
  o = {};
  o.position_min = 0.3;
  o.position_max = 0.3;
  expect_invalid(o, "position_min");
}

TEST(ControlChannel, BadSamplesAreNamed) {
  ControlChannelOptions o;
  o.name = "aileron";
  ControlChannel channel(o);
  EXPECT_THROW(channel.Reset(std::numeric_limits<double>::quiet_NaN()), InputError);
  channel.Reset(0.0);
  try {
    channel.Step(std::numeric_limits<double>::quiet_NaN(), kDt);
    FAIL() << "no throw";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("aileron"), std::string::npos) << e.what();
  }
  EXPECT_THROW(channel.Step(0.0, 0.0), InputError);
  EXPECT_THROW(channel.Step(0.0, -kDt), InputError);

  Eigen::VectorXd t = Time(10), u = Eigen::VectorXd::Zero(10);
  u[6] = std::numeric_limits<double>::infinity();
  try {
    ApplyControlChannel(o, t, u);
    FAIL() << "no throw";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("sample 7"), std::string::npos) << e.what();
  }
  u[6] = 0.0;
  t[4] = t[3];
  try {
    ApplyControlChannel(o, t, u);
    FAIL() << "no throw";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("sample 5"), std::string::npos) << e.what();
  }
  EXPECT_THROW(ApplyControlChannel(o, Time(9), u), InputError);
}

Record PilotRecord() {
  Record r("flight_12.csv");
  const Eigen::VectorXd t = Time(200);
  r.set_time_s(t);
  r.AddChannel({"Fes", "N", "N", Sine(t, 30.0, 0.5)});
  r.AddChannel({"Fas", "N", "N", Sine(t, 10.0, 0.8)});
  return r;
}

TEST(ApplyControlSystem, AddsOneSurfacePerChannel) {
  ControlSystemOptions cs;
  ControlChannelOptions elevator;
  elevator.name = "elevator";
  elevator.pilot_channel = "Fes";
  elevator.surface_channel = "de";
  elevator.gearing = -0.01;
  elevator.time_delay_s = 0.05;
  ControlChannelOptions aileron;
  aileron.name = "aileron";
  aileron.pilot_channel = "Fas";
  aileron.surface_channel = "da";
  aileron.deadzone = 2.0;
  aileron.gearing = 0.02;
  cs.channels = {elevator, aileron};
  const Record pilot = PilotRecord();
  const Record out = ApplyControlSystem(cs, pilot);
  ASSERT_TRUE(out.HasChannel("de"));
  ASSERT_TRUE(out.HasChannel("da"));
  EXPECT_EQ(out.channel("de").si_unit, "rad");
  const Eigen::VectorXd de = ApplyControlChannel(elevator, pilot.time_s(), pilot.values("Fes"));
  EXPECT_EQ((out.values("de") - de).cwiseAbs().maxCoeff(), 0.0);
  EXPECT_NEAR(out.values("de")[105], -0.01 * pilot.values("Fes")[100], 1e-15);
  EXPECT_TRUE(out.HasChannel("Fes"));
}

TEST(ApplyControlSystem, MessagesNameRecordAndChannel) {
  ControlSystemOptions cs;
  ControlChannelOptions c;
  c.name = "rudder";
  c.pilot_channel = "Frp";  // a typo for a channel the record does not have
  c.surface_channel = "dr";
  cs.channels = {c};
  try {
    ApplyControlSystem(cs, PilotRecord());
    FAIL() << "no throw";
  } catch (const InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("flight_12.csv"), std::string::npos) << m;
    EXPECT_NE(m.find("Frp"), std::string::npos) << m;
    EXPECT_NE(m.find("rudder"), std::string::npos) << m;
  }
  cs.channels[0].pilot_channel = "Fes";
  cs.channels[0].surface_channel = "Fas";  // exists
  EXPECT_THROW(ApplyControlSystem(cs, PilotRecord()), InputError);
  cs.channels[0].surface_channel = "dr";
  cs.channels.push_back(cs.channels[0]);  // two channels write dr
  std::string error;
  EXPECT_FALSE(cs.IsValid(&error));
  EXPECT_NE(error.find("dr"), std::string::npos) << error;
  EXPECT_THROW(ApplyControlSystem(cs, PilotRecord()), InputError);
  Record bad = PilotRecord();
  Eigen::VectorXd v = bad.values("Fas");
  v[17] = std::numeric_limits<double>::quiet_NaN();
  Record bad2("flight_13.csv");
  bad2.set_time_s(bad.time_s());
  bad2.AddChannel({"Fas", "N", "N", v});
  cs.channels = {c};
  cs.channels[0].pilot_channel = "Fas";
  try {
    ApplyControlSystem(cs, bad2);
    FAIL() << "no throw";
  } catch (const InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("flight_13.csv"), std::string::npos) << m;
    EXPECT_NE(m.find("sample 18"), std::string::npos) << m;
    EXPECT_NE(m.find("Fas"), std::string::npos) << m;
  }
}

}  // namespace
}  // namespace aircraft
}  // namespace mlid
