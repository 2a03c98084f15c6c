// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/derivative_set_model.h"

#include <ceres/jet.h>
#include <gtest/gtest.h>

#include <cmath>

#include "aircraft_test_sets.h"
#include "mlid/error.h"

namespace mlid::aircraft {
namespace {

using testing::NavionSet;
using testing::Term;

AeroState<double> SomeState() {
  AeroState<double> s;
  s.alpha_rad = 0.1;
  s.beta_rad = -0.05;
  s.alpha_dot_rad_s = 0.2;
  s.beta_dot_rad_s = -0.1;
  s.p_rad_s = 0.3;
  s.q_rad_s = -0.1;
  s.r_rad_s = 0.05;
  s.true_airspeed_mps = 60.0;
  s.density_kg_m3 = 1.1;
  s.dynamic_pressure_pa = 0.5 * 1.1 * 60.0 * 60.0;
  s.mach = 0.18;
  s.altitude_m = 1000.0;
  s.inputs.resize(3);
  s.inputs << -0.05, 0.02, 0.03;
  return s;
}

// A small stability-axis set whose loads are written out by hand below.
DerivativeSet SmallSet() {
  DerivativeSet set;
  set.name = "small";
  set.conventions.reference_area_m2 = 20.0;
  set.conventions.span_m = 10.0;
  set.conventions.chord_m = 2.0;
  set.input_names = {"de", "da", "dr"};
  set.coefficients = {
      {Coefficient::kCD, {Term("CD0", {}, 0.03), Term("CDa2", {"alpha", "alpha"}, 1.2)}},
      {Coefficient::kCL,
       {Term("CL0", {}, 0.2), Term("CLa", {"alpha"}, 5.0), Term("CLq", {"qhat"}, 4.0),
        Term("CLad", {"alphadot_hat"}, 1.5), Term("CLde", {"de"}, 0.4)}},
      {Coefficient::kCY, {Term("CYb", {"beta"}, -0.6), Term("CYbd", {"betadot_hat"}, 0.1)}},
      {Coefficient::kCl, {Term("Clb", {"beta"}, -0.08), Term("Clp", {"phat"}, -0.45)}},
      {Coefficient::kCm,
       {Term("Cm0", {}, 0.02), Term("Cma", {"alpha"}, -0.7), Term("Cmad", {"alphadot_hat"}, -4.0),
        Term("Cmde", {"de"}, -1.1)}},
      {Coefficient::kCn, {Term("Cnb", {"beta"}, 0.07), Term("Cnr", {"rhat"}, -0.12)}},
  };
  return set;
}

TEST(DerivativeSetModel, LoadsEqualTheHandBuildUp) {
  const DerivativeSetModel model(SmallSet());
  const AeroState<double> s = SomeState();
  AeroLoads<double> loads;
  std::string message;
  ASSERT_TRUE(model.Evaluate(s, &loads, &message)) << message;

  const double a = 0.1, b = -0.05, v = 60.0, c = 2.0, span = 10.0, area = 20.0;
  const double qbar = 0.5 * 1.1 * 60.0 * 60.0;
  const double qhat = -0.1 * c / (2 * v), phat = 0.3 * span / (2 * v), rhat = 0.05 * span / (2 * v);
  const double adhat = 0.2 * c / (2 * v), bdhat = -0.1 * span / (2 * v);
  const double cd = 0.03 + 1.2 * a * a;
  const double cl = 0.2 + 5.0 * a + 4.0 * qhat + 1.5 * adhat + 0.4 * -0.05;
  const double cy = -0.6 * b + 0.1 * bdhat;
  const double croll = -0.08 * b - 0.45 * phat;
  const double cm = 0.02 - 0.7 * a - 4.0 * adhat - 1.1 * -0.05;
  const double cn = 0.07 * b - 0.12 * rhat;
  const double drag = qbar * area * cd, lift = qbar * area * cl;
  // Drag along −V and lift perpendicular to it, in body axes.
  EXPECT_NEAR(loads.force_body_n[0], -drag * std::cos(a) + lift * std::sin(a), 1e-9);
  EXPECT_NEAR(loads.force_body_n[1], qbar * area * cy, 1e-9);
  EXPECT_NEAR(loads.force_body_n[2], -drag * std::sin(a) - lift * std::cos(a), 1e-9);
  EXPECT_NEAR(loads.moment_body_nm[0], qbar * area * span * croll, 1e-9);
  EXPECT_NEAR(loads.moment_body_nm[1], qbar * area * c * cm, 1e-9);
  EXPECT_NEAR(loads.moment_body_nm[2], qbar * area * span * cn, 1e-9);
}

TEST(DerivativeSetModel, AffineSplitRebuildsTheLoads) {
  const DerivativeSetModel model(SmallSet());
  EXPECT_TRUE(model.has_flow_angle_rate_terms());
  EXPECT_TRUE(model.force_depends_on_flow_angle_rates());
  const AeroState<double> s = SomeState();
  AeroLoads<double> loads, base, pa, pb;
  ASSERT_TRUE(model.Loads<double>(s, nullptr, &loads));
  ASSERT_TRUE(model.AffineLoads<double>(s, nullptr, &base, &pa, &pb));
  const Eigen::Vector3d f =
      base.force_body_n + pa.force_body_n * s.alpha_dot_rad_s + pb.force_body_n * s.beta_dot_rad_s;
  EXPECT_LT((f - loads.force_body_n).norm(), 1e-9);
  // Only α̇ and β̇ terms are in the rate parts: C_mα̇ per rad/s.
  const double qbar = s.dynamic_pressure_pa;
  EXPECT_NEAR(pa.moment_body_nm[1], qbar * 20.0 * 2.0 * -4.0 * 2.0 / (2 * 60.0), 1e-9);
  EXPECT_NEAR(pb.moment_body_nm[1], 0.0, 0.0);
}

TEST(DerivativeSetModel, DegreeSetEqualsTheRadianSet) {
  DerivativeSet rad = SmallSet();
  DerivativeSet deg = rad;
  deg.conventions.angle_unit = AngleUnit::kDegree;
  const double k = M_PI / 180.0;
  // Per-degree derivatives: divide by 57.3 once per angle in the regressor.
  for (CoefficientBuildup& c : deg.coefficients) {
    for (AeroTerm& t : c.terms) {
      for (const std::string& v : t.regressor) {
        if (v == "alpha" || v == "beta" || v == "de" || v == "da" || v == "dr") {
          t.value = GriddedTable(t.value.at(0) * k);
        }
      }
    }
  }
  AeroLoads<double> a, b;
  std::string message;
  ASSERT_TRUE(DerivativeSetModel(rad).Evaluate(SomeState(), &a, &message));
  ASSERT_TRUE(DerivativeSetModel(deg).Evaluate(SomeState(), &b, &message));
  EXPECT_LT((a.force_body_n - b.force_body_n).norm(), 1e-9 * a.force_body_n.norm());
  EXPECT_LT((a.moment_body_nm - b.moment_body_nm).norm(), 1e-9 * a.moment_body_nm.norm());
}

TEST(DerivativeSetModel, ReferenceSpeedNormalisesRateTerms) {
  DerivativeSet set = SmallSet();
  set.conventions.rate_normalization = RateNormalization::kReferenceSpeed;
  set.conventions.reference_speed_mps = 100.0;
  const DerivativeSetModel model(set);
  AeroState<double> s = SomeState();
  s.alpha_rad = 0.0;
  s.beta_rad = 0.0;
  s.alpha_dot_rad_s = 0.0;
  s.beta_dot_rad_s = 0.0;
  s.inputs.setZero();
  AeroLoads<double> loads;
  ASSERT_TRUE(model.Loads<double>(s, nullptr, &loads));
  // Rolling moment is C_lp p b / (2 V0) only.
  EXPECT_NEAR(loads.moment_body_nm[0],
              s.dynamic_pressure_pa * 20.0 * 10.0 * -0.45 * 0.3 * 10.0 / 200.0, 1e-9);
}

TEST(DerivativeSetModel, BodyAxesAndTableTerms) {
  DerivativeSet set;
  set.name = "body";
  set.conventions.reference_area_m2 = 10.0;
  set.conventions.span_m = 8.0;
  set.conventions.chord_m = 1.5;
  set.conventions.force_axes = ForceAxes::kBody;
  set.input_names = {"de"};
  AeroTerm cza;
  cza.derivative = "CZalpha";
  cza.regressor = {"alpha"};
  // C_Zα over Mach (2 points) and α (3 points), last variable fastest.
  cza.value = GriddedTable({"mach", "alpha"}, {{0.2, 0.6}, {-0.1, 0.0, 0.2}},
                           {-4.0, -4.5, -5.0, -5.0, -5.5, -6.0}, "CZalpha");
  set.coefficients = {{Coefficient::kCX, {Term("CX0", {}, -0.02)}}, {Coefficient::kCZ, {cza}}};
  const DerivativeSetModel model(set);
  ASSERT_EQ(model.parameter_names().size(), 1u);  // the table term is not a parameter
  EXPECT_EQ(model.parameter_names()[0], "CX0");
  AeroState<double> s = SomeState();
  s.inputs.resize(1);
  s.inputs << 0.0;
  s.mach = 0.4;
  s.alpha_rad = 0.1;
  AeroLoads<double> loads;
  ASSERT_TRUE(model.Loads<double>(s, nullptr, &loads));
  // Bilinear: at mach 0.4 the α-row is the mean of both rows, at α = 0.1 halfway 0 → 0.2.
  const double czalpha = 0.5 * (0.5 * (-4.5 - 5.0) + 0.5 * (-5.5 - 6.0));
  const double qs = s.dynamic_pressure_pa * 10.0;
  EXPECT_NEAR(loads.force_body_n[0], qs * -0.02, 1e-9);
  EXPECT_NEAR(loads.force_body_n[2], qs * czalpha * 0.1, 1e-9);
}

TEST(DerivativeSetModel, JetDerivativesMatchCentralDifferences) {
  const DerivativeSetModel model(NavionSet());
  using Jet = ceres::Jet<double, 8>;
  const AeroState<double> s = SomeState();
  const Eigen::VectorXd theta = model.parameter_values();
  const int np = static_cast<int>(theta.size());
  // Directions: α, β, p, q, V (with q̄ following it), α̇, de, and the parameter Cmq.
  const int cmq = static_cast<int>(
      std::find(model.parameter_names().begin(), model.parameter_names().end(), "Cmq") -
      model.parameter_names().begin());
  ASSERT_LT(cmq, np);
  // The state with perturbations d of α, β, p, q, V, α̇ and de.
  auto build = [&](const double* d) {
    AeroState<double> p = s;
    p.alpha_rad += d[0];
    p.beta_rad += d[1];
    p.p_rad_s += d[2];
    p.q_rad_s += d[3];
    p.true_airspeed_mps += d[4];
    p.dynamic_pressure_pa = 0.5 * s.density_kg_m3 * p.true_airspeed_mps * p.true_airspeed_mps;
    p.alpha_dot_rad_s += d[5];
    p.inputs[0] += d[6];
    return p;
  };
  // The same state seeded with one jet direction per perturbed variable.
  AeroState<Jet> js;
  js.alpha_rad = Jet(s.alpha_rad, 0);
  js.beta_rad = Jet(s.beta_rad, 1);
  js.p_rad_s = Jet(s.p_rad_s, 2);
  js.q_rad_s = Jet(s.q_rad_s, 3);
  js.r_rad_s = Jet(s.r_rad_s);
  js.true_airspeed_mps = Jet(s.true_airspeed_mps, 4);
  js.dynamic_pressure_pa = 0.5 * s.density_kg_m3 * js.true_airspeed_mps * js.true_airspeed_mps;
  js.alpha_dot_rad_s = Jet(s.alpha_dot_rad_s, 5);
  js.beta_dot_rad_s = Jet(s.beta_dot_rad_s);
  js.mach = Jet(s.mach);
  js.altitude_m = Jet(s.altitude_m);
  js.inputs.resize(3);
  js.inputs << Jet(s.inputs[0], 6), Jet(s.inputs[1]), Jet(s.inputs[2]);
  std::vector<Jet> jtheta(np);
  for (int j = 0; j < np; ++j) jtheta[j] = Jet(theta[j]);
  jtheta[cmq].v[7] = 1.0;
  AeroLoads<Jet> jl;
  ASSERT_TRUE(model.Loads<Jet>(js, jtheta.data(), &jl));
  for (int dir = 0; dir < 8; ++dir) {
    const double h = 1e-6;
    double plus[8] = {0}, minus[8] = {0};
    Eigen::VectorXd tp = theta, tm = theta;
    if (dir < 7) {
      plus[dir] = h;
      minus[dir] = -h;
    } else {
      tp[cmq] += h;
      tm[cmq] -= h;
    }
    AeroLoads<double> lp, lm;
    ASSERT_TRUE(model.Loads<double>(build(plus), tp.data(), &lp));
    ASSERT_TRUE(model.Loads<double>(build(minus), tm.data(), &lm));
    for (int k = 0; k < 3; ++k) {
      const double fd_f = (lp.force_body_n[k] - lm.force_body_n[k]) / (2 * h);
      const double fd_m = (lp.moment_body_nm[k] - lm.moment_body_nm[k]) / (2 * h);
      EXPECT_NEAR(jl.force_body_n[k].v[dir], fd_f, 1e-6 * (1.0 + std::abs(fd_f)))
          << "force " << k << " direction " << dir;
      EXPECT_NEAR(jl.moment_body_nm[k].v[dir], fd_m, 1e-6 * (1.0 + std::abs(fd_m)))
          << "moment " << k << " direction " << dir;
    }
  }
}

TEST(DerivativeSetModel, RefusesFlowAngleRatesOtherThanLinear) {
  DerivativeSet set = SmallSet();
  set.coefficients[1].terms.push_back(Term("CLadad", {"alphadot_hat", "alphadot_hat"}, 1.0));
  try {
    DerivativeSetModel model(set);
    FAIL() << "accepted a quadratic alphadot_hat term";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("CLadad"), std::string::npos) << e.what();
  }
  DerivativeSet table = SmallSet();
  AeroTerm t;
  t.derivative = "CLtab";
  t.value = GriddedTable({"alphadot_hat"}, {{-1.0, 1.0}}, {0.0, 1.0}, "CLtab");
  table.coefficients[1].terms.push_back(t);
  EXPECT_THROW(DerivativeSetModel model(table), InputError);
  DerivativeSet invalid = SmallSet();
  invalid.conventions.span_m = 0.0;
  try {
    DerivativeSetModel model(invalid);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("span_m"), std::string::npos) << e.what();
  }
}

TEST(DerivativeSetModel, ReportsNonFiniteStates) {
  const DerivativeSetModel model(SmallSet());
  AeroState<double> s = SomeState();
  s.alpha_rad = std::nan("");
  AeroLoads<double> loads;
  std::string message;
  EXPECT_FALSE(model.Evaluate(s, &loads, &message));
  EXPECT_NE(message.find("small"), std::string::npos) << message;
  s = SomeState();
  s.inputs.resize(2);
  EXPECT_FALSE(model.Evaluate(s, &loads, &message));
  EXPECT_NE(message.find("3 expected"), std::string::npos) << message;
}

}  // namespace
}  // namespace mlid::aircraft
