// SPDX-License-Identifier: Apache-2.0
// The aero effects of the aircraft model (aircraft/aero_effects.h): the ramp against the
// hinge it smooths, the loads each effect adds against its equation, the model unchanged
// when they are off, and the exact Jacobians against central differences.
#include "mlid/aircraft/aero_effects.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include "aircraft_test_sets.h"
#include "mlid/aircraft/aircraft_model.h"
#include "mlid/aircraft/derivative_set_model.h"
#include "mlid/error.h"

namespace mlid::aircraft {
namespace {

using F = testing::NavionFacts;
constexpr double kMaxThrust = 3000.0;
constexpr double kDeg = M_PI / 180.0;

AircraftModelOptions Options(std::vector<AeroEffect> effects) {
  AircraftModelOptions options;
  options.engine.max_thrust_n = kMaxThrust;
  options.engine.position_m << 0.5, 0.0, 0.2;
  options.aero_effects = std::move(effects);
  return options;
}

std::shared_ptr<const DerivativeSetModel> Aero() {
  return std::make_shared<DerivativeSetModel>(testing::NavionSet());
}

AeroEffect Effect(AeroEffect::Kind kind) {
  AeroEffect e;
  e.kind = kind;
  return e;
}

// A state at α ≈ 6°, rolling and pitching, with thrust.
Eigen::VectorXd State() {
  Eigen::VectorXd x = Eigen::VectorXd::Zero(13);
  x[AircraftModel::kU] = F::kSpeedMps * std::cos(6.0 * kDeg);
  x[AircraftModel::kW] = F::kSpeedMps * std::sin(6.0 * kDeg);
  x[AircraftModel::kV] = 1.0;
  x[AircraftModel::kP] = 0.3;
  x[AircraftModel::kQ] = 0.05;
  x[AircraftModel::kR] = -0.04;
  x[AircraftModel::kPhi] = 0.2;
  x[AircraftModel::kTheta] = 0.1;
  x[AircraftModel::kH] = 300.0;
  x[AircraftModel::kThrust] = 1400.0;
  return x;
}

struct Evaluation {
  Eigen::VectorXd xdot, y;
  Eigen::MatrixXd a, b, e, c, d;
};

Evaluation Evaluate(const Model& model, const Eigen::VectorXd& x, const Eigen::VectorXd& u,
                    const Eigen::VectorXd& theta) {
  Evaluation r;
  const int nx = model.num_states(), ny = model.num_outputs(), nu = model.num_inputs(),
            np = model.num_parameters();
  r.xdot.resize(nx);
  r.y.resize(ny);
  r.a.resize(nx, nx);
  r.b.resize(nx, nu);
  r.e.resize(nx, np);
  r.c.resize(ny, nx);
  r.d.resize(ny, np);
  auto evaluator = model.NewEvaluator();
  ModelPoint point;
  point.state = x.data();
  point.input = u.data();
  point.parameters = theta.data();
  ModelJacobians f;
  f.wrt_state = r.a.data();
  f.wrt_input = r.b.data();
  f.wrt_parameters = r.e.data();
  EXPECT_TRUE(evaluator->Dynamics(point, r.xdot.data(), f));
  ModelJacobians h;
  h.wrt_state = r.c.data();
  h.wrt_parameters = r.d.data();
  EXPECT_TRUE(evaluator->Outputs(point, r.y.data(), h));
  return r;
}

TEST(AeroEffects, SoftplusRampIsTheHingeWithinItsStatedError) {
  const double w = kDeg;
  EXPECT_NEAR(SoftplusRamp(0.0, w), w * std::log(2.0), 1e-15);
  for (double x : {3.0 * w, 5.0 * w, 30.0 * w, 800.0 * w}) {
    EXPECT_LT(SoftplusRamp(x, w) - x, 0.049 * w) << x;
    EXPECT_GE(SoftplusRamp(x, w) - x, 0.0) << x;
    EXPECT_LT(SoftplusRamp(-x, w), 0.049 * w) << x;
    EXPECT_GE(SoftplusRamp(-x, w), 0.0) << x;
    EXPECT_TRUE(std::isfinite(SoftplusRamp(x, w))) << x;  // no overflow
  }
  // Its slope is the logistic function: ½ at the onset (a Jet against the formula).
  const ceres::Jet<double, 1> x(0.4 * w, 0);
  const ceres::Jet<double, 1> r = SoftplusRamp(x, w);
  EXPECT_NEAR(r.v[0], 1.0 / (1.0 + std::exp(-0.4)), 1e-14);
}

TEST(AeroEffects, NamesAndOffValues) {
  EXPECT_EQ(AeroEffectParameterNames(Effect(AeroEffect::Kind::kStall)),
            (std::vector<std::string>{"stall.k", "stall.alpha0"}));
  EXPECT_EQ(AeroEffectParameterNames(Effect(AeroEffect::Kind::kWingRock)),
            (std::vector<std::string>{"wing_rock.k", "wing_rock.alpha0"}));
  EXPECT_EQ(AeroEffectParameterNames(Effect(AeroEffect::Kind::kRamDrag)),
            (std::vector<std::string>{"ram_drag.c"}));
  AeroEffect::Kind kind;
  EXPECT_TRUE(ParseAeroEffectKind("wing_rock", &kind));
  EXPECT_EQ(kind, AeroEffect::Kind::kWingRock);
  EXPECT_FALSE(ParseAeroEffectKind("buffet", &kind));
  const std::vector<Parameter> p = AeroEffectParameters(Effect(AeroEffect::Kind::kStall), 0.1);
  ASSERT_EQ(p.size(), 2u);
  EXPECT_EQ(p[0].value, 0.0);
  EXPECT_EQ(p[1].value, 0.1);
}

TEST(AeroEffects, OffTheModelIsTheModelWithout) {
  const Eigen::VectorXd x = State();
  Eigen::VectorXd u(4);
  u << -0.02, 0.01, 0.005, 0.5;
  for (AircraftReduction reduction : {AircraftReduction::kFull, AircraftReduction::kLongitudinal}) {
    AircraftModelOptions plain = Options({});
    AircraftModelOptions with =
        Options({Effect(AeroEffect::Kind::kStall), Effect(AeroEffect::Kind::kWingRock),
                 Effect(AeroEffect::Kind::kRamDrag)});
    plain.reduction = with.reduction = reduction;
    plain.reference_state = with.reference_state = x;
    const AircraftModel a(Aero(), plain), b(Aero(), with);
    ASSERT_EQ(b.num_parameters(), a.num_parameters() + 5);
    EXPECT_EQ(b.first_effect_parameter(), a.num_parameters());
    EXPECT_EQ(b.signature().parameters.back(), "ram_drag.c");
    const Eigen::VectorXd xr = a.ReduceState(x);
    const Evaluation ea = Evaluate(a, xr, u, a.nominal_parameters());
    const Evaluation eb = Evaluate(b, xr, u, b.nominal_parameters());
    EXPECT_EQ(ea.xdot, eb.xdot);
    EXPECT_EQ(ea.y, eb.y);
    EXPECT_EQ(ea.a, eb.a);
  }
}

TEST(AeroEffects, LoadsFollowTheirEquations) {
  const Eigen::VectorXd x = State();
  Eigen::VectorXd u(4);
  u << 0.0, 0.0, 0.0, 0.5;
  const AircraftModel plain(Aero(), Options({}));
  const AircraftModel with(
      Aero(), Options({Effect(AeroEffect::Kind::kStall), Effect(AeroEffect::Kind::kWingRock),
                       Effect(AeroEffect::Kind::kRamDrag)}));
  const int n = plain.num_parameters();
  const Eigen::VectorXd theta0 = with.nominal_parameters();
  const Evaluation base = Evaluate(with, x, u, theta0);
  EXPECT_EQ(base.xdot, Evaluate(plain, x, u, plain.nominal_parameters()).xdot);
  const double alpha = std::atan2(x[AircraftModel::kW], x[AircraftModel::kU]);
  const double speed = x.segment(0, 3).norm();
  AtmosphereSample<double> air;
  ASSERT_TRUE(IsaAtmosphere(300.0, &air));
  const double qs = 0.5 * air.density_kg_m3 * speed * speed * F::kAreaM2;
  {  // stall: the lift lost, −q̄S ΔC_L along the stability z axis
    Eigen::VectorXd theta = theta0;
    theta[n] = 2.0;                     // k [1/rad]
    theta[n + 1] = alpha - 2.0 * kDeg;  // α₀: 2° below
    const Evaluation s = Evaluate(with, x, u, theta);
    const double d_cl = -2.0 * SoftplusRamp(2.0 * kDeg, kDeg);
    EXPECT_NEAR(s.y[9] - base.y[9], qs * d_cl * std::sin(alpha) / F::kMassKg, 1e-9);  // ax
    EXPECT_NEAR(s.y[11] - base.y[11], -qs * d_cl * std::cos(alpha) / F::kMassKg, 1e-9);
    // q̇: no C_m break by default; the lost lift moves α̇, which C_mα̇ turns into q̇.
    const double u0 = x[AircraftModel::kU], w0 = x[AircraftModel::kW];
    const Eigen::VectorXd dx = s.xdot - base.xdot;
    const double d_alpha_dot =
        (u0 * dx[AircraftModel::kW] - w0 * dx[AircraftModel::kU]) / (u0 * u0 + w0 * w0);
    const double d_m = qs * F::kChordM * -4.36 * F::kChordM / (2.0 * speed) * d_alpha_dot;
    EXPECT_NEAR(s.y[14] - base.y[14], d_m / F::kIyy, 1e-9);
  }
  {  // wing rock: ΔL = q̄S b k r_w(α − α₀) p̂ through the inertia matrix
    Eigen::VectorXd theta = theta0;
    theta[n + 2] = 0.3;
    theta[n + 3] = alpha;
    const Evaluation s = Evaluate(with, x, u, theta);
    const double p_hat = x[AircraftModel::kP] * F::kSpanM / (2.0 * speed);
    const double d_l = qs * F::kSpanM * 0.3 * SoftplusRamp(0.0, kDeg) * p_hat;
    Eigen::Matrix3d inertia;
    inertia << F::kIxx, 0.0, -F::kIxz, 0.0, F::kIyy, 0.0, -F::kIxz, 0.0, F::kIzz;
    const Eigen::Vector3d dw = inertia.inverse() * Eigen::Vector3d(d_l, 0.0, 0.0);
    EXPECT_NEAR(s.y[13] - base.y[13], dw[0], 1e-9);  // ṗ
    EXPECT_NEAR(s.y[15] - base.y[15], dw[2], 1e-9);  // ṙ
    EXPECT_NEAR(s.y[9] - base.y[9], 0.0, 1e-12);
  }
  {  // ram drag: −c_r (T/T_max) v_a at the engine, T the engine-lag state
    Eigen::VectorXd theta = theta0;
    theta[n + 4] = 8.0;  // [kg/s]
    const Evaluation s = Evaluate(with, x, u, theta);
    const double scale = 8.0 * x[AircraftModel::kThrust] / kMaxThrust / F::kMassKg;
    for (int i = 0; i < 3; ++i) {
      EXPECT_NEAR(s.y[9 + i] - base.y[9 + i], -scale * x[i], 1e-9) << i;
    }
  }
}

TEST(AeroEffects, JacobiansMatchCentralDifferences) {
  const Eigen::VectorXd x = State();
  Eigen::VectorXd u(4);
  u << -0.03, 0.01, -0.02, 0.6;
  for (AircraftReduction reduction : {AircraftReduction::kFull, AircraftReduction::kLongitudinal}) {
    AircraftModelOptions options =
        Options({Effect(AeroEffect::Kind::kStall), Effect(AeroEffect::Kind::kWingRock),
                 Effect(AeroEffect::Kind::kRamDrag)});
    options.aero_effects[0].pitch_per_lift = -0.2;
    options.reduction = reduction;
    options.reference_state = x;
    const AircraftModel ad(Aero(), options);
    options.central_differences = true;
    const AircraftModel cd(Aero(), options);
    Eigen::VectorXd theta = ad.nominal_parameters();
    const int n = ad.first_effect_parameter();
    theta.segment(n, 5) << 1.5, 5.5 * kDeg, 0.4, 5.0 * kDeg, 6.0;
    const Eigen::VectorXd xr = ad.ReduceState(x);
    const Evaluation e1 = Evaluate(ad, xr, u, theta);
    const Evaluation e2 = Evaluate(cd, xr, u, theta);
    auto compare = [](const Eigen::MatrixXd& exact, const Eigen::MatrixXd& fd, const char* what) {
      for (int i = 0; i < exact.rows(); ++i) {
        for (int j = 0; j < exact.cols(); ++j) {
          EXPECT_NEAR(exact(i, j), fd(i, j), 2e-5 * (1.0 + std::abs(exact(i, j))))
              << what << "(" << i << ", " << j << ")";
        }
      }
    };
    compare(e1.a, e2.a, "df/dx");
    compare(e1.e, e2.e, "df/dtheta");
    compare(e1.d, e2.d, "dh/dtheta");
    // The effects' columns are not zero: the sensitivities Gauss-Newton needs exist.
    // (Wing rock's are zero in the longitudinal reduction, where p = 0.)
    for (int j = n; j < n + 5; ++j) {
      const bool roll = j == n + 2 || j == n + 3;
      if (reduction == AircraftReduction::kFull || !roll) {
        EXPECT_GT(e1.e.col(j).norm(), 1e-6) << j;
      }
    }
  }
}

TEST(AeroEffects, BadOptionsNameTheField) {
  AircraftModelOptions options = Options({Effect(AeroEffect::Kind::kRamDrag)});
  options.engine.max_thrust_n = 0.0;
  try {
    AircraftModel model(Aero(), options);
    FAIL() << "no error";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("ram_drag needs an engine"), std::string::npos)
        << e.what();
  }
  options = Options({Effect(AeroEffect::Kind::kStall), Effect(AeroEffect::Kind::kStall)});
  EXPECT_THROW(AircraftModel(Aero(), options), InputError);
  options = Options({Effect(AeroEffect::Kind::kStall)});
  options.aero_effects[0].width_rad = 0.0;
  EXPECT_THROW(AircraftModel(Aero(), options), InputError);
  options = Options({Effect(AeroEffect::Kind::kWingRock)});
  options.mass = testing::NavionSet().mass;
  try {
    AircraftModel model(nullptr, options);
    FAIL() << "no error";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("needs a derivative set"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace mlid::aircraft
