// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/trim.h"

#include <gtest/gtest.h>

#include <Eigen/LU>
#include <cmath>
#include <memory>

#include "aircraft_test_sets.h"
#include "mlid/error.h"

namespace mlid::aircraft {
namespace {

using testing::NavionFacts;
using testing::NavionSet;
using testing::Term;
using F = NavionFacts;

constexpr double kMaxThrust = 3000.0;
constexpr double kDeg = M_PI / 180.0;

AircraftModel NavionModel(DerivativeSet set = NavionSet()) {
  AircraftModelOptions options;
  options.engine.max_thrust_n = kMaxThrust;
  options.engine.time_constant_s = 1.0;
  return AircraftModel(std::make_shared<DerivativeSetModel>(std::move(set)), options);
}

TrimTarget Level() {
  TrimTarget target;
  target.airspeed_mps = F::kSpeedMps;
  target.altitude_m = 0.0;
  return target;
}

// Flies the trimmed state for `seconds` with the trim inputs and returns the record.
Record Fly(const AircraftModel& model, const TrimSummary& trim, double seconds) {
  const int n = static_cast<int>(seconds * 50.0) + 1;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, seconds);
  FlightSimulationOptions options;
  options.with_states = true;
  return SimulateFlight(model, trim.state, time, trim.inputs.replicate(1, n), options);
}

double Spread(const Eigen::VectorXd& v) { return v.maxCoeff() - v.minCoeff(); }

TEST(Trim, LevelFlightFindsTheTrimTheSetWasBuiltFor) {
  const AircraftModel model = NavionModel();
  const TrimSummary trim = Trim(model, Level());
  ASSERT_TRUE(trim.converged()) << trim.BriefReport();
  // C_L0 was chosen for α = 0, δe = 0 and C_m0 = 0; thrust equals drag q̄ S C_D0.
  // The residual tolerance (1e-9 m/s²) bounds the error of each unknown to about 1e-9.
  EXPECT_NEAR(trim.alpha_rad, 0.0, 1e-9);
  EXPECT_NEAR(trim.inputs[0], 0.0, 1e-9);
  EXPECT_NEAR(trim.throttle, F::Qbar() * F::kAreaM2 * 0.05 / kMaxThrust, 1e-9);
  EXPECT_NEAR(trim.phi_rad, 0.0, 1e-9);
  EXPECT_LT(trim.residual_norm, 1e-9);
  std::cout << trim.BriefReport() << "\n";
}

TEST(Trim, ClimbHoldsItsFlightPathAngle) {
  const AircraftModel model = NavionModel();
  TrimTarget target = Level();
  target.flight_path_angle_rad = 3.0 * kDeg;
  target.altitude_m = 1500.0;
  const TrimSummary trim = Trim(model, target);
  ASSERT_TRUE(trim.converged()) << trim.BriefReport();
  EXPECT_NEAR(trim.theta_rad - trim.alpha_rad, 3.0 * kDeg, 1e-9);  // wings level, no wind
  // Over one second (the density changes by 0.03 % in the 2.8 m climbed) it holds the path;
  // over longer times the falling density excites the phugoid.
  const Record record = Fly(model, trim, 1.0);
  const Eigen::VectorXd& h = record.values("h");
  EXPECT_NEAR(h[h.size() - 1] - h[0], F::kSpeedMps * std::sin(3.0 * kDeg), 1e-3);
  // α follows the density: the quasi-steady shift is C_L (Δρ/ρ) / C_Lα ≈ 2.5e-5 rad.
  EXPECT_LT(Spread(record.values("alpha")), 3e-5);
}

TEST(Trim, SteadyTurnAtALoadFactor) {
  const AircraftModel model = NavionModel();
  TrimTarget target = Level();
  target.manoeuvre = TrimManoeuvre::kTurn;
  target.load_factor = 1.5;
  target.altitude_m = 1000.0;
  const TrimSummary trim = Trim(model, target);
  ASSERT_TRUE(trim.converged()) << trim.BriefReport();
  std::cout << trim.BriefReport() << "\n";
  // Coordinated level turn: Ω ≈ g √(n² − 1) / V and cos φ ≈ 1/n (exact when the whole
  // specific force lies along body z; the thrust and the α of the turn tilt it slightly).
  const double omega = F::kGravity * std::sqrt(1.5 * 1.5 - 1.0) / F::kSpeedMps;
  EXPECT_NEAR(trim.turn_rate_rad_s / omega, 1.0, 0.02);
  EXPECT_NEAR(std::cos(trim.phi_rad), 1.0 / 1.5, 0.02);
  EXPECT_LT(std::abs(trim.inputs[2]), 0.1);  // some rudder for the yaw rate
  // It keeps turning: ψ advances at Ω while V, α, φ, θ, h hold.
  const Record record = Fly(model, trim, 10.0);
  const Eigen::VectorXd& psi = record.values("psi");
  EXPECT_NEAR(psi[psi.size() - 1] - psi[0], trim.turn_rate_rad_s * 10.0, 1e-6);
  for (const char* channel : {"V", "alpha", "beta", "phi", "theta", "h", "p", "q", "r"}) {
    EXPECT_LT(Spread(record.values(channel)), 1e-6) << channel;
  }
  EXPECT_NEAR(record.values("az")[0], -1.5 * F::kGravity, 1e-7);  // accelerometer at the CG
}

TEST(Trim, PullUpGivesThePerGElevatorGradient) {
  const AircraftModel model = NavionModel();
  const TrimSummary level = Trim(model, Level());
  ASSERT_TRUE(level.converged());
  TrimTarget target = Level();
  target.manoeuvre = TrimManoeuvre::kPullUp;
  target.load_factor = 2.0;
  const TrimSummary pull = Trim(model, target);
  ASSERT_TRUE(pull.converged()) << pull.BriefReport();
  EXPECT_NEAR(pull.state[AircraftModel::kQ], F::kGravity * (2.0 - 1.0) / F::kSpeedMps, 1e-12);
  // Per-g elevator: trailing edge up, and by hand from the linear set,
  //   Δα = (n−1) W/(q̄S) − C_Lq q̂ − C_Lδe Δδe over C_Lα, 0 = C_mα Δα + C_mq q̂ + C_mδe Δδe.
  const double cl_w = F::TrimLift();
  const double qhat = pull.state[AircraftModel::kQ] * F::kChordM / (2.0 * F::kSpeedMps);
  Eigen::Matrix2d m;
  m << 4.44, 0.355, -0.683, -0.923;
  Eigen::Vector2d rhs(cl_w * (2.0 - 1.0) - 3.8 * qhat, 9.96 * qhat);
  const Eigen::Vector2d delta = m.inverse() * rhs;
  // The thrust and drag change a little with α; agreement to a few per cent.
  EXPECT_NEAR(pull.alpha_rad - level.alpha_rad, delta[0], 0.03 * std::abs(delta[0]));
  EXPECT_NEAR(pull.inputs[0] - level.inputs[0], delta[1], 0.03 * std::abs(delta[1]));
  EXPECT_LT(pull.inputs[0], level.inputs[0]);
  std::cout << "elevator per g " << (pull.inputs[0] - level.inputs[0]) / kDeg << " deg/g\n";
}

TEST(Trim, SteadyHeadingSideslip) {
  const AircraftModel model = NavionModel();
  TrimTarget target = Level();
  target.sideslip_rad = 5.0 * kDeg;
  const TrimSummary trim = Trim(model, target);
  ASSERT_TRUE(trim.converged()) << trim.BriefReport();
  std::cout << trim.BriefReport() << "\n";
  // With C_nβ > 0 and C_nδr < 0 the yawing moment of β = +5° is balanced by
  // δr ≈ −C_nβ β / C_nδr > 0 (plus the small C_nδa δa); the side force is held by bank.
  EXPECT_GT(trim.inputs[2], 0.0);
  EXPECT_NE(trim.phi_rad, 0.0);
  const Record record = Fly(model, trim, 10.0);
  for (const char* channel : {"beta", "phi", "psi", "V", "alpha", "r"}) {
    EXPECT_LT(Spread(record.values(channel)), 1e-7) << channel;
  }
  EXPECT_NEAR(record.values("beta")[0], 5.0 * kDeg, 1e-12);
}

TEST(Trim, ConfigurationInputsAreHeldFixed) {
  DerivativeSet set = NavionSet();
  set.input_names.push_back("flap");
  set.coefficients[2].terms.push_back(Term("CLflap", {"flap"}, 0.8));
  set.coefficients[4].terms.push_back(Term("Cmflap", {"flap"}, -0.1));
  const AircraftModel model = NavionModel(set);
  TrimTarget target = Level();
  target.fixed_inputs = {{"flap", 0.3}};
  const TrimSummary trim = Trim(model, target);
  ASSERT_TRUE(trim.converged()) << trim.BriefReport();
  EXPECT_EQ(trim.inputs[3], 0.3);
  EXPECT_LT(trim.alpha_rad, -0.01);  // flaps give the lift at a lower α
  target.fixed_inputs = {{"flaps", 0.3}};
  try {
    Trim(model, target);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("'flaps'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("flap"), std::string::npos) << e.what();
  }
}

TEST(Trim, LongitudinalSetWithoutLateralControls) {
  DerivativeSet set = NavionSet();
  set.input_names = {"de"};
  set.coefficients = {set.coefficients[0], set.coefficients[2], set.coefficients[4]};
  const AircraftModel model = NavionModel(set);
  const TrimSummary trim = Trim(model, Level());
  ASSERT_TRUE(trim.converged()) << trim.BriefReport();
  EXPECT_NEAR(trim.alpha_rad, 0.0, 1e-10);
}

TEST(Trim, ReportsWhenNoTrimExists) {
  const AircraftModel model = NavionModel();
  TrimTarget steep = Level();
  steep.flight_path_angle_rad = 30.0 * kDeg;  // needs more than the engine has
  const TrimSummary climb = Trim(model, steep);
  EXPECT_EQ(climb.status, TrimStatus::kNoTrim) << climb.BriefReport();
  EXPECT_NE(climb.message.find("throttle"), std::string::npos) << climb.message;
  TrimTarget slow = Level();
  slow.airspeed_mps = 15.0;  // far below the speed the wing can carry at α ≤ 0.5 rad
  const TrimSummary stall = Trim(model, slow);
  EXPECT_EQ(stall.status, TrimStatus::kNoTrim) << stall.BriefReport();
  EXPECT_FALSE(stall.message.empty());
  // A set with no elevator cannot balance C_m0 ≠ 0: the residual is reported.
  DerivativeSet set = NavionSet();
  set.coefficients[4].terms[0].value = GriddedTable(0.05);
  set.input_names = {"de", "da", "dr"};
  TrimOptions no_elevator;
  no_elevator.elevator = "";
  const TrimSummary unbalanced = Trim(NavionModel(set), Level(), no_elevator);
  EXPECT_EQ(unbalanced.status, TrimStatus::kNoTrim) << unbalanced.BriefReport();
  EXPECT_NE(unbalanced.message.find("residual"), std::string::npos) << unbalanced.message;
  EXPECT_GT(unbalanced.residual_norm, 1e-3);
}

TEST(Trim, RefusesInvalidTargetsAndReducedModels) {
  const AircraftModel model = NavionModel();
  TrimTarget target = Level();
  target.airspeed_mps = -3.0;
  try {
    Trim(model, target);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("airspeed_mps"), std::string::npos) << e.what();
  }
  target = Level();
  target.manoeuvre = TrimManoeuvre::kTurn;
  target.load_factor = 0.8;
  EXPECT_THROW(Trim(model, target), InputError);
  TrimOptions options;
  options.max_iterations = 0;
  EXPECT_THROW(Trim(model, Level(), options), InputError);
  AircraftModelOptions lon;
  lon.engine.max_thrust_n = kMaxThrust;
  lon.reduction = AircraftReduction::kLongitudinal;
  lon.reference_state = Trim(model, Level()).state;
  const AircraftModel reduced(std::make_shared<DerivativeSetModel>(NavionSet()), lon);
  try {
    Trim(reduced, Level());
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("longitudinal"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace mlid::aircraft
