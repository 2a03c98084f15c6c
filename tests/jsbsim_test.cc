// SPDX-License-Identifier: Apache-2.0
#include "mlid/aerodb/jsbsim.h"

#include <gtest/gtest.h>
#include <pthread.h>

#include <cmath>
#include <functional>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "aircraft_test_sets.h"
#include "mlid/aerodb/xml.h"
#include "mlid/aircraft/aircraft_model.h"
#include "mlid/aircraft/derivative_set_model.h"
#include "mlid/aircraft/trim.h"
#include "mlid/error.h"
#include "shared_schemas.h"

namespace mlid {
namespace {

using aircraft::AeroLoads;
using aircraft::AeroState;

const std::string kJsbsim = std::string(MLID_SOURCE_DIR) + "/../shared/schemas/jsbsim";
constexpr double kPi = 3.14159265358979323846;
constexpr double kFt = 0.3048, kLbf = 4.4482216152605;
constexpr double kPsf = kLbf / (kFt * kFt);

JsbsimReadOptions C172Options() {
  JsbsimReadOptions options;
  options.inputs = {{"de", "fcs/elevator-pos-rad", 1.0},
                    {"da", "fcs/effective-aileron-pos", 1.0},
                    {"dr", "fcs/rudder-pos-rad", 1.0},
                    {"flap", "fcs/flap-pos-deg", 180.0 / kPi}};
  options.constants = {{"aero/stall-hyst-norm", 0.0}};
  return options;
}

struct C172State {
  double alpha, beta, p, q, r, alphadot, v_mps, qbar_pa, h_agl_m, de, da, dr, flap_rad;
};

AeroState<double> ToState(const C172State& c) {
  AeroState<double> s;
  s.alpha_rad = c.alpha;
  s.beta_rad = c.beta;
  s.p_rad_s = c.p;
  s.q_rad_s = c.q;
  s.r_rad_s = c.r;
  s.alpha_dot_rad_s = c.alphadot;
  s.true_airspeed_mps = c.v_mps;
  s.dynamic_pressure_pa = c.qbar_pa;
  s.height_above_ground_m = c.h_agl_m;
  s.inputs.resize(4);
  s.inputs << c.de, c.da, c.dr, c.flap_rad;
  return s;
}

double Lerp(double x, double x0, double x1, double y0, double y1) {
  return y0 + (y1 - y0) * (x - x0) / (x1 - x0);
}

// The stock c172x aerodynamics at two states, against the loads computed here by hand from
// the numbers printed in the file's tables (S = 174 ft², b = 36 ft, c̄ = 4.9 ft).
TEST(JsbsimReader, StockC172xByHand) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  auto model = JsbsimAeroModel::ReadFile(kJsbsim + "/example-c172x.xml", C172Options());
  EXPECT_NEAR(model->reference_area_m2(), 174.0 * kFt * kFt, 1e-12);
  // AERORP (43.2, 0, 59.4) in: body axes x = −43.2 in, z = −59.4 in.
  EXPECT_NEAR(model->moment_reference_m().x(), -43.2 * 0.0254, 1e-15);
  EXPECT_NEAR(model->moment_reference_m().z(), -59.4 * 0.0254, 1e-15);

  const double S = 174.0, b = 36.0, c = 4.9;
  const C172State states[2] = {
      // Clean, wings level, out of ground effect (h/b > 1.1).
      {0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 1500.0, 100.0, 0.0, 0.0, 0.0, 0.0},
      // Flap 10°, sideslip, rates, controls, in ground effect at h/b = 0.5.
      {0.12, 0.1, 0.2, 0.05, -0.1, 0.02, 40.0, 1000.0, 0.5 * 36.0 * kFt, 0.05, 0.03, -0.02,
       10.0 * kPi / 180.0},
  };
  for (int k = 0; k < 2; ++k) {
    SCOPED_TRACE(k);
    const C172State& st = states[k];
    const double qs = st.qbar_pa / kPsf * S;  // aero/qbar-area [lbf]
    const double v_fps = st.v_mps / kFt;
    const double ci = c / (2 * v_fps), bi = b / (2 * v_fps);
    const double a = st.alpha, beta = st.beta, adeg = a * 180 / kPi, bdeg = beta * 180 / kPi;
    double ge_lift, ge_drag, clwbh, cldf, cdwbh, cddf, clalpha_table, cmdf, clr_table;
    if (k == 0) {
      ge_lift = 1.0;
      ge_drag = 1.0;
      clwbh = Lerp(a, 0.0, 0.09, 0.25, 0.73);
      cldf = 0.0;
      cddf = 0.0;
      cdwbh = Lerp(a, 0.0349066, 0.0523599, 0.0162201, 0.0240308);
      // flap 0 subtable, beta column 0, alpha rows 2 and 3 deg.
      clalpha_table = Lerp(adeg, 2.0, 3.0, 4.604497, 4.573182);
      cmdf = 0.0;
      clr_table = Lerp(a, 0.0, 0.094, 0.08, 0.19);
    } else {
      ge_lift = 1.019;  // h/b = 0.5 rows of the ground-effect tables
      ge_drag = 0.928;
      clwbh = 0.92;  // alpha 0.12 row, hysteresis column 0
      cldf = 0.25;
      cddf = 0.007;
      cdwbh = Lerp(a, 0.10472, 0.122173, 0.0873971, 0.104517);  // flap column 10
      // flap 10 subtable: alpha rows 6 and 7 deg, beta columns 5 and 10 deg.
      const double row6 = Lerp(bdeg, 5.0, 10.0, 4.384321, 4.287594);
      const double row7 = Lerp(bdeg, 5.0, 10.0, 4.338569, 4.242893);
      clalpha_table = Lerp(adeg, 6.0, 7.0, row6, row7);
      cmdf = -0.03;
      clr_table = 0.19;  // alpha above the last breakpoint 0.094: held
    }
    const double lift = qs * (ge_lift * (clwbh + cldf) + 0.347 * st.de + 1.7 * st.alphadot * ci +
                              3.9 * st.q * ci + a * clalpha_table);
    const double drag =
        qs * (0.032 + ge_drag * (cddf + cdwbh) + 0.06 * std::fabs(st.de) + 0.17 * std::fabs(beta));
    const double side = qs * (Lerp(beta, 0.0, 0.349, 0.0, -0.108) - 0.05 * st.da + 0.098 * st.dr -
                              0.037 * bi * st.p + 0.21 * bi * st.r);
    const double roll = qs * b *
                        (Lerp(beta, 0.0, 0.349, 0.0, -0.0311) - 0.47 * bi * st.p +
                         clr_table * bi * st.r + 0.23 * st.da + 0.0147 * st.dr);
    const double pitch =
        qs * c * (-1.8 * a + cmdf - 12.4 * ci * st.q - 5.2 * ci * st.alphadot + 0.1 - 1.28 * st.de);
    const double yaw = qs * b *
                       (Lerp(beta, 0.0, 0.349, 0.0, 0.0227) - 0.03 * bi * st.p - 0.099 * bi * st.r +
                        0.0053 * st.da - 0.043 * st.dr);
    // Wind axes (−D, S, −L) to body axes.
    const double ca = std::cos(a), sa = std::sin(a), cb = std::cos(beta), sb = std::sin(beta);
    const double fx = -drag * ca * cb - side * ca * sb + lift * sa;
    const double fy = -drag * sb + side * cb;
    const double fz = -drag * sa * cb - side * sa * sb - lift * ca;

    AeroLoads<double> loads;
    std::string message;
    ASSERT_TRUE(model->Evaluate(ToState(st), &loads, &message)) << message;
    const double tol_n = 1e-9 * qs * kLbf;
    EXPECT_NEAR(loads.force_body_n.x(), fx * kLbf, tol_n);
    EXPECT_NEAR(loads.force_body_n.y(), fy * kLbf, tol_n);
    EXPECT_NEAR(loads.force_body_n.z(), fz * kLbf, tol_n);
    const double tol_nm = tol_n * b * kFt;
    EXPECT_NEAR(loads.moment_body_nm.x(), roll * kLbf * kFt, tol_nm);
    EXPECT_NEAR(loads.moment_body_nm.y(), pitch * kLbf * kFt, tol_nm);
    EXPECT_NEAR(loads.moment_body_nm.z(), yaw * kLbf * kFt, tol_nm);
    // One coefficient by itself, in JSBSim units.
    double clwbh_lbf = 0.0;
    ASSERT_TRUE(
        model->EvaluateProperty(ToState(st), "aero/coefficient/CLwbh", &clwbh_lbf, &message))
        << message;
    EXPECT_NEAR(clwbh_lbf, ge_lift * qs * clwbh, 1e-9 * qs);
  }
}

const char* kHead =
    "<?xml version=\"1.0\"?>\n<fdm_config name=\"t\">\n<metrics><wingarea unit=\"FT2\">10"
    "</wingarea><wingspan unit=\"FT\">5</wingspan><chord unit=\"FT\">2</chord></metrics>\n"
    "<aerodynamics>\n";

std::string ExpectInputError(const std::string& text) {
  try {
    JsbsimAeroModel::ReadString(text, "bad.xml", JsbsimReadOptions());
  } catch (const InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no InputError for:\n" << text;
  return {};
}

TEST(JsbsimReader, BadInputNamesFileAndLine) {
  std::string m = ExpectInputError(std::string(kHead) + "<axis name=\"LIFT\">");
  EXPECT_NE(m.find("bad.xml:"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<axis name=\"LIFT\">\n<function name=\"a/b\"><product>"
                       "<property>aero/qbar-area</property>\n<frobnicate/></product></function>"
                       "</axis></aerodynamics></fdm_config>");
  EXPECT_NE(m.find("bad.xml:7"), std::string::npos) << m;
  EXPECT_NE(m.find("frobnicate"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<axis name=\"LIFT\">\n<function name=\"a/b\"><product>\n"
                       "<property>aero/qbar-aera</property><value>1</value></product>"
                       "</function></axis></aerodynamics></fdm_config>");
  EXPECT_NE(m.find("bad.xml:7"), std::string::npos) << m;
  EXPECT_NE(m.find("aero/qbar-aera"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<axis name=\"LIFT\">\n<function name=\"a/b\"><table>\n"
                       "<independentVar>aero/alpha-rad</independentVar><tableData>\n"
                       "0.0 1.0\n0.2 2.0\n0.1 3.0\n</tableData></table>"
                       "</function></axis></aerodynamics></fdm_config>");
  EXPECT_NE(m.find("strictly increasing"), std::string::npos) << m;
  EXPECT_NE(m.find("bad.xml:10"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<axis name=\"LIFT\">\n<function name=\"a/b\"><table>\n"
                       "<independentVar lookup=\"row\">aero/alpha-rad</independentVar>"
                       "<independentVar lookup=\"column\">aero/beta-rad</independentVar>"
                       "<tableData>\n   0.0 1.0\n0.0 1.0 2.0\n0.1 3.0\n</tableData></table>"
                       "</function></axis></aerodynamics></fdm_config>");
  EXPECT_NE(m.find("bad.xml:10"), std::string::npos) << m;
  EXPECT_NE(m.find("found 2 numbers"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<function name=\"x\"><property>y</property></function>\n"
                       "<function name=\"y\"><property>x</property></function>\n"
                       "<axis name=\"LIFT\"/></aerodynamics></fdm_config>");
  EXPECT_NE(m.find("depends on itself"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<axis name=\"PITCH\" frame=\"WIND\"/></aerodynamics></fdm_config>");
  EXPECT_NE(m.find("bad.xml:5"), std::string::npos) << m;
  EXPECT_NE(m.find("frame"), std::string::npos) << m;
}

TEST(JsbsimReader, FunctionLanguageAndStabilityFrame) {
  // A force of 1 lbf on X and 2 lbf on Z in the stability frame (X aft, Z up) and the
  // function elements (quotient, pow, abs, sum, difference, sin, cos) against closed form.
  const std::string text =
      std::string(kHead) +
      "<function name=\"aero/t/u\"><sum><pow><value>2</value><value>3</value></pow>"
      "<quotient><abs><value>-1</value></abs><value>4</value></quotient>"
      "<difference><sin><value>0.3</value></sin><cos><value>0.3</value></cos></difference>"
      "</sum></function>\n"
      "<axis name=\"X\" frame=\"STABILITY\"><function name=\"aero/x\"><value>1</value>"
      "</function></axis>\n"
      "<axis name=\"Z\" frame=\"STABILITY\"><function name=\"aero/z\"><value>2</value>"
      "</function></axis></aerodynamics></fdm_config>";
  auto model = JsbsimAeroModel::ReadString(text, "t.xml", JsbsimReadOptions());
  AeroState<double> s;
  s.alpha_rad = 0.2;
  double u = 0.0;
  std::string message;
  ASSERT_TRUE(model->EvaluateProperty(s, "aero/t/u", &u, &message)) << message;
  EXPECT_DOUBLE_EQ(u, 8.0 + 0.25 + std::sin(0.3) - std::cos(0.3));
  AeroLoads<double> loads;
  ASSERT_TRUE(model->Evaluate(s, &loads, &message)) << message;
  // Drag-like X = 1 (aft) and lift-like Z = 2 (up) rotated by α into body axes.
  EXPECT_NEAR(loads.force_body_n.x(), (-1.0 * std::cos(0.2) + 2.0 * std::sin(0.2)) * kLbf, 1e-12);
  EXPECT_NEAR(loads.force_body_n.z(), (-1.0 * std::sin(0.2) - 2.0 * std::cos(0.2)) * kLbf, 1e-12);
}

// A hand-built derivative set on a 3 × 3 flight-condition grid (Mach × α, and Mach ×
// altitude), with 1-D, 2-D and 3-D tables, constants, every normalised rate, an input that
// is not an angle, and σ per grid point.
aircraft::DerivativeSet MakeSet(aircraft::AngleUnit unit, aircraft::ForceAxes axes,
                                aircraft::RateNormalization rates) {
  using aircraft::AeroTerm;
  using aircraft::Coefficient;
  const bool deg = unit == aircraft::AngleUnit::kDegree;
  const double a = deg ? 180.0 / 3.14159265358979323846 : 1.0;  // per rad → set unit
  aircraft::DerivativeSet set;
  set.name = "round-trip 3x3";
  set.provenance = "hand-built in the test";
  set.conventions.reference_area_m2 = 30.0;
  set.conventions.span_m = 15.0;
  set.conventions.chord_m = 2.2;
  set.conventions.moment_reference_m = Eigen::Vector3d(0.5, 0.0, 0.1);
  set.conventions.rate_normalization = rates;
  set.conventions.reference_speed_mps = 80.0;
  set.conventions.angle_unit = unit;
  set.conventions.force_axes = axes;
  set.condition = {{"mach", 0.5}, {"altitude_m", 3000.0}};
  set.input_names = {"de", "da", "dr", "gear"};
  const std::vector<double> mach = {0.3, 0.5, 0.7};
  const std::vector<double> alpha = {-0.05 * a, 0.05 * a, 0.15 * a};
  const std::vector<double> altitude = {1000.0, 3000.0, 5000.0};
  const std::vector<double> tas = {50.0, 100.0, 150.0};
  auto table = [](std::vector<std::string> vars, std::vector<std::vector<double>> bps, double base,
                  double slope) {
    size_t n = 1;
    for (const auto& b : bps) n *= b.size();
    std::vector<double> v(n);
    for (size_t i = 0; i < n; ++i) v[i] = base + slope * std::sin(1.0 + 0.7 * i);
    return GriddedTable(vars, bps, v);
  };
  auto sigma_of = [](const GriddedTable& value) {
    if (value.is_constant()) return GriddedTable(0.01 * std::fabs(value.at(0)) + 1e-4);
    GriddedTable s = value;
    for (int i = 0; i < s.size(); ++i) s.set(i, 0.05 * std::fabs(value.at(i)) + 1e-4);
    return s;
  };
  auto term = [&](std::string name, std::vector<std::string> reg, GriddedTable value) {
    AeroTerm t;
    t.derivative = std::move(name);
    t.regressor = std::move(reg);
    t.sigma = sigma_of(value);
    t.value = std::move(value);
    return t;
  };
  const bool stab = axes == aircraft::ForceAxes::kStability;
  aircraft::CoefficientBuildup drag{stab ? Coefficient::kCD : Coefficient::kCX, {}};
  drag.terms = {
      term("D0", {}, table({"mach"}, {mach}, stab ? 0.03 : -0.03, 0.005)),
      term("Dalpha2", {"alpha", "alpha"}, table({"mach"}, {mach}, 0.4 / (a * a), 0.1 / (a * a))),
      term("Dgear", {"gear"}, GriddedTable(0.015))};
  aircraft::CoefficientBuildup side{Coefficient::kCY, {}};
  side.terms = {term("CYbeta", {"beta"}, table({"mach"}, {mach}, -0.6 / a, 0.05 / a)),
                term("CYdr", {"dr"}, GriddedTable(0.12 / a)),
                term("CYp", {"phat"}, GriddedTable(-0.05))};
  aircraft::CoefficientBuildup lift{stab ? Coefficient::kCL : Coefficient::kCZ, {}};
  const double s = stab ? 1.0 : -1.0;
  lift.terms = {
      term("L0", {}, table({"mach"}, {mach}, s * 0.2, 0.02)),
      term("Lalpha", {"alpha"}, table({"mach", "alpha"}, {mach, alpha}, s * 5.0 / a, 0.3 / a)),
      term("Lq", {"qhat"}, GriddedTable(s * 6.0)),
      term("Lalphadot", {"alphadot_hat"}, GriddedTable(s * 1.5)),
      term("Lde", {"de"}, table({"mach", "altitude_m"}, {mach, altitude}, s * 0.4 / a, 0.05 / a))};
  aircraft::CoefficientBuildup roll{Coefficient::kCl, {}};
  roll.terms = {term("Clbeta", {"beta"}, GriddedTable(-0.08 / a)),
                term("Clp", {"phat"}, GriddedTable(-0.45)),
                term("Clr", {"rhat"}, table({"alpha"}, {alpha}, 0.1, 0.05)),
                term("Clda", {"da"}, GriddedTable(0.2 / a)),
                term("Clbetadot", {"betadot_hat"}, GriddedTable(0.01))};
  aircraft::CoefficientBuildup pitch{Coefficient::kCm, {}};
  pitch.terms = {
      term("Cm0", {}, table({"mach", "alpha", "altitude_m"}, {mach, alpha, altitude}, 0.05, 0.02)),
      term("Cmalpha", {"alpha"}, table({"mach"}, {mach}, -0.9 / a, 0.1 / a)),
      term("Cmq", {"qhat"}, GriddedTable(-14.0)), term("Cmde", {"de"}, GriddedTable(-1.3 / a))};
  aircraft::CoefficientBuildup yaw{Coefficient::kCn, {}};
  yaw.terms = {term("Cnbeta", {"beta"}, table({"tas_mps"}, {tas}, 0.1 / a, 0.01 / a)),
               term("Cnr", {"rhat"}, GriddedTable(-0.15)),
               term("Cndr", {"dr"}, GriddedTable(-0.07 / a)),
               term("Cnqbar", {"qbar_pa"}, GriddedTable(1e-7))};
  set.coefficients = {drag, side, lift, roll, pitch, yaw};
  std::string error;
  EXPECT_TRUE(set.IsValid(&error)) << error;
  return set;
}

// States at grid points, between them, and outside the grid on both sides (clamped).
std::vector<aircraft::AeroState<double>> RoundTripStates() {
  struct S {
    double mach, alpha, altitude, tas;
  };
  const S conditions[] = {{0.5, 0.05, 3000.0, 100.0},  // at breakpoints
                          {0.3, -0.05, 1000.0, 50.0},  // first grid point
                          {0.42, 0.01, 2200.0, 75.0},  // between
                          {0.9, 0.3, 8000.0, 200.0},   // above the grid
                          {0.1, -0.2, 0.0, 20.0}};     // below the grid
  std::vector<aircraft::AeroState<double>> states;
  for (const S& c : conditions) {
    aircraft::AeroState<double> s;
    s.mach = c.mach;
    s.alpha_rad = c.alpha;
    s.beta_rad = 0.04;
    s.altitude_m = c.altitude;
    s.true_airspeed_mps = c.tas;
    s.dynamic_pressure_pa = 0.5 * 0.9 * c.tas * c.tas;
    s.density_kg_m3 = 0.9;
    s.p_rad_s = 0.3;
    s.q_rad_s = -0.1;
    s.r_rad_s = 0.05;
    s.alpha_dot_rad_s = 0.04;
    s.beta_dot_rad_s = -0.03;
    s.inputs.resize(4);
    s.inputs << 0.02, -0.03, 0.01, 1.0;
    states.push_back(s);
  }
  return states;
}

void ExpectSameLoads(const aircraft::AeroLoads<double>& got,
                     const aircraft::AeroLoads<double>& want) {
  const double f = want.force_body_n.norm(), m = want.moment_body_nm.norm();
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(got.force_body_n[k], want.force_body_n[k], 1e-9 * f) << "force " << k;
    EXPECT_NEAR(got.moment_body_nm[k], want.moment_body_nm[k], 1e-9 * m) << "moment " << k;
  }
}

// Write a 3 × 3 set (1-, 2- and 3-D tables), validate it against JSBSim.xsd, read it back:
// its loads equal DerivativeSetModel's to 1e-9 at, between and outside the breakpoints,
// for a radian stability-axis set and a degree body-axis set with c̄/2V0 rates.
TEST(JsbsimWriter, RoundTripReproducesTheSet) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  struct Config {
    aircraft::AngleUnit unit;
    aircraft::ForceAxes axes;
    aircraft::RateNormalization rates;
  };
  const Config configs[] = {
      {aircraft::AngleUnit::kRadian, aircraft::ForceAxes::kStability,
       aircraft::RateNormalization::kTrueAirspeed},
      {aircraft::AngleUnit::kDegree, aircraft::ForceAxes::kBody,
       aircraft::RateNormalization::kReferenceSpeed},
  };
  for (const Config& c : configs) {
    SCOPED_TRACE(aircraft::ToString(c.unit));
    aircraft::DerivativeSet set = MakeSet(c.unit, c.axes, c.rates);
    set.mass = aircraft::MassProperties{
        5000.0, Eigen::Vector3d(0.4, 0.0, 0.05), 20000.0, 40000.0, 55000.0, 1500.0};
    const std::string text = JsbsimText(set);
    const xml::ValidationResult valid =
        xml::ValidateSchema(text, kJsbsim + "/JSBSim.xsd", true, "written.xml");
    EXPECT_TRUE(valid.valid) << valid.Message();
    EXPECT_NE(text.find("<axis name=\"ROLL\">"), std::string::npos);
    if (c.axes == aircraft::ForceAxes::kStability) {
      EXPECT_NE(text.find("<axis name=\"Z\" frame=\"STABILITY\">"), std::string::npos);
    }
    EXPECT_NE(text.find("breakPoint="), std::string::npos);  // the 3-D Cm0 table
    JsbsimReadOptions options;
    options.inputs = JsbsimInputBindings(set);
    auto read = JsbsimAeroModel::ReadString(text, "written.xml", options);
    EXPECT_NEAR((read->moment_reference_m() - set.conventions.moment_reference_m).norm(), 0.0,
                1e-15);
    EXPECT_NEAR(read->reference_area_m2(), set.conventions.reference_area_m2, 1e-12);
    const aircraft::DerivativeSetModel reference(set);
    for (const AeroState<double>& s : RoundTripStates()) {
      AeroLoads<double> got, want;
      std::string message;
      ASSERT_TRUE(reference.Evaluate(s, &want, &message)) << message;
      ASSERT_TRUE(read->Evaluate(s, &got, &message)) << message;
      ExpectSameLoads(got, want);
    }
  }
}

TEST(JsbsimWriter, RefusesTablesOverFourVariables) {
  aircraft::DerivativeSet set =
      MakeSet(aircraft::AngleUnit::kRadian, aircraft::ForceAxes::kStability,
              aircraft::RateNormalization::kTrueAirspeed);
  set.coefficients[4].terms[0].value = GriddedTable(
      {"mach", "alpha", "altitude_m", "beta"}, {{0.3, 0.5}, {0.0, 0.1}, {0.0, 1000.0}, {-0.1, 0.1}},
      std::vector<double>(16, 0.01));
  set.coefficients[4].terms[0].sigma = GriddedTable(0.0);
  set.mass = aircraft::testing::NavionSet().mass;
  try {
    JsbsimText(set);
    ADD_FAILURE() << "a 4-D table was written";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("Cm0"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("at most three"), std::string::npos) << e.what();
  }
}

// ------------------------------------------------------------------ loadable in JSBSim

// The Navion with its mass, as the examples fly it.
aircraft::DerivativeSet Navion() { return aircraft::testing::NavionSet(); }

xml::Node OnlyChild(const xml::Node& parent, const char* name) {
  const std::vector<xml::Node> c = parent.Children(name);
  EXPECT_EQ(c.size(), 1u) << "<" << name << "> under <" << parent.name() << ">";
  return c.empty() ? xml::Node() : c[0];
}

double NumberOf(const xml::Node& n) { return std::stod(n.Text()); }

// JSBSim's loader stops on a missing <ground_reactions> ("No ground_reactions element was
// found"), on a zero weight (SIGFPE) and warns on release="BETA"; the written file has the
// element, a positive weight and inertia, and the release asked for.
TEST(JsbsimWriter, WritesWhatJsbsimsLoaderRequires) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  const aircraft::DerivativeSet set = Navion();
  for (JsbsimRelease release : {JsbsimRelease::kBeta, JsbsimRelease::kProduction}) {
    JsbsimWriteOptions options;
    options.release = release;
    const std::string text = JsbsimText(set, options);
    const xml::ValidationResult valid =
        xml::ValidateSchema(text, kJsbsim + "/JSBSim.xsd", true, "navion.xml");
    EXPECT_TRUE(valid.valid) << valid.Message();
    const xml::Document doc = xml::Document::ParseString(text, "navion.xml");
    EXPECT_EQ(doc.root().AttributeOr("release", ""), ToString(release));
    EXPECT_TRUE(OnlyChild(doc.root(), "ground_reactions"));
    const xml::Node mb = OnlyChild(doc.root(), "mass_balance");
    EXPECT_NEAR(NumberOf(OnlyChild(mb, "emptywt")), set.mass->mass_kg / 0.45359237, 1e-9);
    for (const char* i : {"ixx", "iyy", "izz"}) EXPECT_GT(NumberOf(OnlyChild(mb, i)), 0.0) << i;
    EXPECT_TRUE(OnlyChild(doc.root(), "flight_control"));
  }
  JsbsimRelease parsed = JsbsimRelease::kBeta;
  EXPECT_TRUE(ParseJsbsimRelease("Production", &parsed));
  EXPECT_EQ(parsed, JsbsimRelease::kProduction);
  EXPECT_FALSE(ParseJsbsimRelease("gamma", &parsed));
}

TEST(JsbsimWriter, RefusesASetWithoutMass) {
  aircraft::DerivativeSet set = Navion();
  set.mass.reset();
  try {
    JsbsimText(set);
    ADD_FAILURE() << "a set without mass was written";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("no mass properties"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(set.name), std::string::npos) << e.what();
  }
  // The options' mass stands in for the set's.
  JsbsimWriteOptions options;
  options.mass = Navion().mass;
  EXPECT_NE(JsbsimText(set, options).find("<emptywt unit=\"LBS\">"), std::string::npos);
}

// JSBSim builds its tensor with +ixz unless negated_crossproduct_inertia="false"
// (FGMassBalance): the writer says "false" and writes ∫xz dm, and the reader applies the
// same rule, so Ixz survives the round trip with its sign; a file without the attribute
// means the opposite sign.
TEST(JsbsimMassBalance, IxzSignRoundTripsUnderJsbsimsRule) {
  aircraft::DerivativeSet set = Navion();
  set.mass->ixz_kgm2 = 200.0;
  set.mass->cg_m = Eigen::Vector3d(0.3, 0.0, -0.1);
  const std::string text = JsbsimText(set);
  const xml::Document doc = xml::Document::ParseString(text, "navion.xml");
  EXPECT_EQ(doc.root().Child("mass_balance").AttributeOr("negated_crossproduct_inertia", ""),
            "false");
  const aircraft::MassProperties back = ReadJsbsimMassBalanceString(text, "navion.xml");
  EXPECT_NEAR(back.ixz_kgm2, 200.0, 1e-9);
  EXPECT_NEAR(back.ixx_kgm2, set.mass->ixx_kgm2, 1e-9);
  EXPECT_NEAR(back.iyy_kgm2, set.mass->iyy_kgm2, 1e-9);
  EXPECT_NEAR(back.izz_kgm2, set.mass->izz_kgm2, 1e-9);
  EXPECT_NEAR(back.mass_kg, set.mass->mass_kg, 1e-9);
  EXPECT_NEAR((back.cg_m - set.mass->cg_m).norm(), 0.0, 1e-12);

  const std::string head = "<?xml version=\"1.0\"?>\n<fdm_config name=\"t\">\n<mass_balance";
  const std::string body =
      ">\n<ixx unit=\"SLUG*FT2\">1000</ixx><iyy unit=\"SLUG*FT2\">3000</iyy>\n"
      "<izz unit=\"SLUG*FT2\">3500</izz><ixz unit=\"SLUG*FT2\">100</ixz>\n"
      "<emptywt unit=\"LBS\">2750</emptywt></mass_balance></fdm_config>\n";
  const double slug_ft2 = 14.59390293720636 * 0.3048 * 0.3048;
  EXPECT_NEAR(ReadJsbsimMassBalanceString(head + body, "a.xml").ixz_kgm2, -100.0 * slug_ft2, 1e-9);
  EXPECT_NEAR(
      ReadJsbsimMassBalanceString(head + " negated_crossproduct_inertia=\"true\"" + body, "a.xml")
          .ixz_kgm2,
      -100.0 * slug_ft2, 1e-9);
  EXPECT_NEAR(
      ReadJsbsimMassBalanceString(head + " negated_crossproduct_inertia=\"false\"" + body, "a.xml")
          .ixz_kgm2,
      100.0 * slug_ft2, 1e-9);
}

TEST(JsbsimMassBalance, BadInputNamesFileAndLine) {
  auto error = [](const std::string& text) -> std::string {
    try {
      ReadJsbsimMassBalanceString(text, "m.xml");
    } catch (const InputError& e) {
      return e.what();
    }
    ADD_FAILURE() << "no InputError for:\n" << text;
    return {};
  };
  std::string m = error("<fdm_config name=\"t\">\n<metrics/></fdm_config>");
  EXPECT_NE(m.find("m.xml:1"), std::string::npos) << m;
  EXPECT_NE(m.find("no <mass_balance>"), std::string::npos) << m;
  m = error(
      "<fdm_config name=\"t\">\n<mass_balance negated_crossproduct_inertia=\"0\">"
      "</mass_balance></fdm_config>");
  EXPECT_NE(m.find("m.xml:2"), std::string::npos) << m;
  m = error(
      "<fdm_config name=\"t\">\n<mass_balance>\n<ixx>1</ixx><iyy>1</iyy><izz>1</izz>\n"
      "<emptywt>0</emptywt></mass_balance></fdm_config>");
  EXPECT_NE(m.find("m.xml:2"), std::string::npos) << m;
  EXPECT_NE(m.find("mass_kg"), std::string::npos) << m;
  MLID_REQUIRE_SHARED_SCHEMAS();
  try {
    ReadJsbsimMassBalanceFile(kJsbsim + "/example-c172x.xml");
    ADD_FAILURE() << "the c172x's point masses were left out silently";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("example-c172x.xml:"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("pointmass"), std::string::npos) << e.what();
  }
}

// The value JSBSim's FCS gives a channel written by the writer: summer (sum of inputs,
// clipped), then aerosurface_scale (zero-centred, domain ±1) with its gain.
struct ChannelOut {
  std::vector<std::string> summed;
  double min = 0.0, max = 0.0, gain = 1.0;
  std::string output;
  double Value(double sum) const {
    sum = std::max(-1.0, std::min(1.0, sum));
    return gain * (sum > 0 ? sum * max : -sum * min);
  }
};

ChannelOut ReadChannel(const xml::Node& fcs, const std::string& input) {
  ChannelOut out;
  for (const xml::Node& ch : fcs.Children("channel")) {
    if (ch.AttributeOr("name", "") != input) continue;
    const xml::Node sum = OnlyChild(ch, "summer");
    for (const xml::Node& i : sum.Children("input")) out.summed.push_back(xml::TrimSpace(i.Text()));
    const xml::Node clip = OnlyChild(sum, "clipto");
    EXPECT_EQ(NumberOf(OnlyChild(clip, "min")), -1.0);
    EXPECT_EQ(NumberOf(OnlyChild(clip, "max")), 1.0);
    const xml::Node scale = OnlyChild(ch, "aerosurface_scale");
    EXPECT_EQ(xml::TrimSpace(OnlyChild(scale, "input").Text()), sum.AttributeOr("name", "?"));
    const xml::Node range = OnlyChild(scale, "range");
    out.min = NumberOf(OnlyChild(range, "min"));
    out.max = NumberOf(OnlyChild(range, "max"));
    if (xml::Node g = scale.Child("gain")) out.gain = NumberOf(g);
    out.output = xml::TrimSpace(OnlyChild(scale, "output").Text());
    return out;
  }
  ADD_FAILURE() << "no channel " << input;
  return out;
}

// JSBSim trims by moving fcs/pitch-trim-cmd-norm (and the aileron, rudder and throttle
// commands); the written channels carry them to the surfaces the aerodynamics read with
// the gearing asked for. Flown by the project's own models: the JSBSim file's
// aerodynamics trim at the same point as the derivative set, and the command JSBSim's
// trim would have to find maps back to mlid's trimmed elevator through the chain.
TEST(JsbsimWriter, FlightControlTrimsWhereMlidTrims) {
  const aircraft::DerivativeSet set = Navion();
  JsbsimWriteOptions options;
  options.surfaces = {{"de", -25.0 * kPi / 180, 20.0 * kPi / 180, 1.0}, {"da", -0.3, 0.3, -1.0}};
  const std::string text = JsbsimText(set, options);
  const xml::Document doc = xml::Document::ParseString(text, "navion.xml");
  const xml::Node fcs = OnlyChild(doc.root(), "flight_control");
  const ChannelOut de = ReadChannel(fcs, "de"), da = ReadChannel(fcs, "da"),
                   dr = ReadChannel(fcs, "dr");
  EXPECT_EQ(de.summed,
            (std::vector<std::string>{"fcs/elevator-cmd-norm", "fcs/pitch-trim-cmd-norm"}));
  EXPECT_EQ(da.summed,
            (std::vector<std::string>{"fcs/aileron-cmd-norm", "fcs/roll-trim-cmd-norm"}));
  EXPECT_EQ(dr.summed, (std::vector<std::string>{"fcs/rudder-cmd-norm", "fcs/yaw-trim-cmd-norm"}));
  const std::vector<JsbsimInputBinding> bindings = JsbsimInputBindings(set);
  EXPECT_EQ(de.output, bindings[0].property);
  EXPECT_EQ(da.output, bindings[1].property);
  EXPECT_EQ(dr.output, bindings[2].property);
  EXPECT_NEAR(de.min, -25.0 * kPi / 180, 1e-15);
  EXPECT_NEAR(de.max, 20.0 * kPi / 180, 1e-15);
  EXPECT_EQ(da.gain, -1.0);
  EXPECT_NEAR(dr.max, 30.0 * kPi / 180, 1e-15);  // the default gearing
  EXPECT_NEAR(da.Value(0.5), -0.15, 1e-15);
  EXPECT_NEAR(de.Value(-0.5), -12.5 * kPi / 180, 1e-15);
  EXPECT_NEAR(de.Value(3.0), 20.0 * kPi / 180, 1e-15);  // clipped at +1

  aircraft::AircraftModelOptions model_options;
  model_options.engine.max_thrust_n = 3000.0;
  aircraft::TrimTarget target;
  target.airspeed_mps = aircraft::testing::NavionFacts::kSpeedMps;
  const aircraft::AircraftModel mlid_model(std::make_shared<aircraft::DerivativeSetModel>(set),
                                           model_options);
  const aircraft::TrimSummary mlid = aircraft::Trim(mlid_model, target);
  ASSERT_EQ(mlid.status, aircraft::TrimStatus::kConverged) << mlid.message;
  JsbsimReadOptions read;
  read.inputs = bindings;
  model_options.mass = set.mass;
  const aircraft::AircraftModel jsbsim_model(JsbsimAeroModel::ReadString(text, "navion.xml", read),
                                             model_options);
  const aircraft::TrimSummary jsbsim = aircraft::Trim(jsbsim_model, target);
  ASSERT_EQ(jsbsim.status, aircraft::TrimStatus::kConverged) << jsbsim.message;
  EXPECT_NEAR(jsbsim.alpha_rad, mlid.alpha_rad, 1e-8);
  EXPECT_NEAR(jsbsim.throttle, mlid.throttle, 1e-8);
  EXPECT_NEAR(jsbsim.inputs[0], mlid.inputs[0], 1e-8);
  // The pitch-trim command that gives mlid's elevator, inside JSBSim's ±1.
  const double e = mlid.inputs[0];
  const double command = e > 0 ? e / de.max : -e / de.min;
  EXPECT_LT(std::abs(command), 1.0);
  EXPECT_NEAR(de.Value(0.0 + command), e, 1e-15);
}

// With an engine, <propulsion> names an electric engine with a direct thruster whose
// thrust at full throttle is T_max, and the density lapse is the throttle channel.
TEST(JsbsimWriter, WritesPropulsionFromTheEngine) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  const aircraft::DerivativeSet set = Navion();
  JsbsimWriteOptions options;
  EXPECT_TRUE(JsbsimEngineFiles(set, options).empty());
  EXPECT_EQ(JsbsimText(set, options).find("<propulsion>"), std::string::npos);
  aircraft::EngineOptions engine;
  engine.max_thrust_n = 3000.0;
  engine.density_exponent = 0.7;
  engine.position_m = Eigen::Vector3d(1.5, 0.0, 0.2);
  engine.direction_body = Eigen::Vector3d(std::cos(0.05), 0.0, -std::sin(0.05));
  options.engine = engine;
  const std::string text = JsbsimText(set, options);
  const xml::ValidationResult valid =
      xml::ValidateSchema(text, kJsbsim + "/JSBSim.xsd", true, "navion.xml");
  EXPECT_TRUE(valid.valid) << valid.Message();
  const xml::Document doc = xml::Document::ParseString(text, "navion.xml");
  const xml::Node e = OnlyChild(OnlyChild(doc.root(), "propulsion"), "engine");
  EXPECT_EQ(e.AttributeOr("file", ""), "mlid_thrust");
  const xml::Node thruster = OnlyChild(e, "thruster");
  EXPECT_EQ(thruster.AttributeOr("file", ""), "mlid_direct");
  EXPECT_NEAR(NumberOf(OnlyChild(OnlyChild(thruster, "location"), "x")), -1.5 / 0.0254, 1e-9);
  EXPECT_NEAR(NumberOf(OnlyChild(OnlyChild(thruster, "location"), "z")), -0.2 / 0.0254, 1e-9);
  EXPECT_NEAR(NumberOf(OnlyChild(OnlyChild(thruster, "orient"), "pitch")), 0.05 * 180 / kPi, 1e-9);
  const auto files = JsbsimEngineFiles(set, options);
  ASSERT_EQ(files.size(), 2u);
  EXPECT_EQ(files[0].first, "Engines/mlid_thrust.xml");
  const xml::Document engine_doc = xml::Document::ParseString(files[0].second, "engine.xml");
  EXPECT_EQ(engine_doc.root().name(), "electric_engine");
  // JSBSim: HP = P · throttle / 745.7, thrust = HP · 550 lbf.
  const double watts = NumberOf(OnlyChild(engine_doc.root(), "power"));
  EXPECT_NEAR(watts / 745.7 * 550.0 * kLbf, 3000.0, 1e-9);
  EXPECT_EQ(xml::Document::ParseString(files[1].second, "t.xml").root().name(), "direct");
  EXPECT_NE(text.find("<output>fcs/throttle-pos-norm</output>"), std::string::npos);
  EXPECT_NE(text.find("<value>0.7</value>"), std::string::npos);
  options.surfaces = {{"de", 0.1, 0.3, 1.0}};
  EXPECT_THROW(JsbsimText(set, options), InputError);
}

// Runs `body` on a thread with a stack of `bytes` (POSIX), as a reader may run on a worker
// thread: 512 KB is the default of secondary threads on macOS, 128 KB on musl.
void RunOnStack(size_t bytes, const std::function<void()>& body) {
  pthread_attr_t attr;
  ASSERT_EQ(pthread_attr_init(&attr), 0);
  ASSERT_EQ(pthread_attr_setstacksize(&attr, bytes), 0);
  pthread_t thread;
  auto run = [](void* f) -> void* {
    (*static_cast<const std::function<void()>*>(f))();
    return nullptr;
  };
  ASSERT_EQ(pthread_create(&thread, &attr, run, const_cast<std::function<void()>*>(&body)), 0);
  pthread_join(thread, nullptr);
  pthread_attr_destroy(&attr);
}

// A chain of 10,000 functions, each the one before plus 1, read, checked for cycles and
// evaluated on a 512 KB stack: without recursion from one function to the next (the
// recursive walk needed between 4 and 8 MB for it and overflowed the stack, a SIGSEGV,
// on anything smaller), and the same chain closed into a cycle is refused by name.
TEST(JsbsimReader, LongFunctionChainsDoNotOverflowTheStack) {
  const int n = 10000;
  auto chain = [&](bool cycle) {
    std::ostringstream t;
    t << kHead;
    for (int i = n - 1; i >= 0; --i) {  // last first: order does not matter
      t << "<function name=\"c/f" << i << "\"><sum><value>1</value><property>"
        << (i == 0 ? (cycle ? "c/f" + std::to_string(n - 1) : std::string("aero/alpha-rad"))
                   : "c/f" + std::to_string(i - 1))
        << "</property></sum></function>\n";
    }
    t << "<axis name=\"LIFT\"><function name=\"c/lift\"><product><property>c/f" << n - 1
      << "</property><value>2</value></product></function></axis>\n"
      << "</aerodynamics></fdm_config>\n";
    return t.str();
  };
  const std::string open = chain(false), closed = chain(true);
  double value = 0.0, lift_z = 0.0;
  bool evaluated = false;
  std::string message, cycle_message;
  RunOnStack(512 * 1024, [&] {
    auto model = JsbsimAeroModel::ReadString(open, "chain.xml", JsbsimReadOptions());
    AeroState<double> s;
    s.alpha_rad = 0.25;
    s.true_airspeed_mps = 50.0;
    AeroLoads<double> loads;
    evaluated = model->EvaluateProperty(s, "c/f9999", &value, &message) &&
                model->Evaluate(s, &loads, &message);
    lift_z = loads.force_body_n.z();
    try {
      JsbsimAeroModel::ReadString(closed, "cycle.xml", JsbsimReadOptions());
    } catch (const InputError& e) {
      cycle_message = e.what();
    }
  });
  ASSERT_TRUE(evaluated) << message;
  EXPECT_EQ(value, 0.25 + n);
  EXPECT_NEAR(lift_z, -2.0 * (0.25 + n) * std::cos(0.25) * kLbf, 1e-6);
  EXPECT_NE(cycle_message.find("depends on itself"), std::string::npos) << cycle_message;
  EXPECT_NE(cycle_message.find("cycle.xml:"), std::string::npos) << cycle_message;
}

}  // namespace
}  // namespace mlid
