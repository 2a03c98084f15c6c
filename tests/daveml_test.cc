// SPDX-License-Identifier: Apache-2.0
#include "mlid/aerodb/daveml.h"

#include <dirent.h>
#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "mlid/aerodb/xml.h"
#include "mlid/aircraft/derivative_set_model.h"
#include "mlid/error.h"
#include "shared_schemas.h"

namespace mlid {
namespace {

const std::string kSchemas = std::string(MLID_SOURCE_DIR) + "/../shared/schemas/daveml";

std::vector<std::string> Examples() {
  std::vector<std::string> files;
  const std::string dir = kSchemas + "/examples";
  if (DIR* d = opendir(dir.c_str())) {
    while (dirent* e = readdir(d)) {
      const std::string name = e->d_name;
      if (name.size() > 4 && name.substr(name.size() - 4) == ".dml")
        files.push_back(dir + "/" + name);
    }
    closedir(d);
  }
  std::sort(files.begin(), files.end());
  return files;
}

std::string ExpectInputError(const std::string& text) {
  try {
    DaveModel::ReadString(text, "bad.dml");
  } catch (const InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no InputError for:\n" << text;
  return {};
}

const char* kHead =
    "<?xml version=\"1.0\"?>\n<DAVEfunc xmlns=\"http://daveml.org/2010/DAVEML\">\n"
    "<fileHeader><author name=\"t\" org=\"t\"/><creationDate date=\"2026-01-01\"/></fileHeader>\n";

// Every published example with checkData passes it; the others load.
TEST(DaveMlReader, PublishedExamplesPassTheirCheckData) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  const std::vector<std::string> files = Examples();
  ASSERT_GE(files.size(), 20u) << "examples missing under " << kSchemas;
  int with_checks = 0, shots = 0, signals = 0;
  for (const std::string& file : files) {
    SCOPED_TRACE(file);
    if (file.find("uncertain_correl_variables.dml") != std::string::npos) {
      // The published file holds 9 values for 8 breakpoints: refused, with its line.
      try {
        DaveModel::ReadFile(file);
        ADD_FAILURE() << "the 9-for-8 table was accepted";
      } catch (const InputError& e) {
        EXPECT_NE(std::string(e.what()).find("uncertain_correl_variables.dml:46:"),
                  std::string::npos)
            << e.what();
        EXPECT_NE(std::string(e.what()).find("expected 8 values"), std::string::npos) << e.what();
      }
      continue;
    }
    DaveModel model = DaveModel::ReadFile(file);
    if (model.check_shot_count() == 0) continue;
    ++with_checks;
    const DaveCheckSummary summary = model.RunCheckData();
    EXPECT_TRUE(summary.passed()) << summary.Report();
    EXPECT_GT(summary.signals, 0);
    shots += summary.shots;
    signals += summary.signals;
  }
  EXPECT_EQ(with_checks, 12);
  EXPECT_EQ(shots, 113);  // every staticShot of the twelve files
  EXPECT_GT(signals, 200);
}

// A hand-computed value of a table example, independently of its checkData.
TEST(DaveMlReader, GriddedTableByHand) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  DaveModel model = DaveModel::ReadFile(kSchemas + "/examples/aero_cm.dml");
  // MACH 0.6 (between 0.5 and 0.7), alpha 7.5 (between 5 and 10):
  // row 0.5: -0.043944 + 0.5(-0.112497 + 0.043944); row 0.7 likewise; then average.
  const double r05 = -0.043944 + 0.5 * (-0.112497 + 0.043944);
  const double r07 = -0.060939 + 0.5 * (-0.119414 + 0.060939);
  EXPECT_NEAR(model.Evaluate({{"MACH", 0.6}, {"ALPHA_TOT_D", 7.5}}, "CLM_sym"), 0.5 * (r05 + r07),
              1e-15);
  // Outside the grid the table holds its edge value (extrapolate="neither").
  EXPECT_NEAR(model.Evaluate({{"MACH", 2.0}, {"ALPHA_TOT_D", 50.0}}, "CLM_sym"), -0.466272, 1e-15);
  // The simplest form (independentVarPts): CL at alpha = 2 deg.
  DaveModel simple = DaveModel::ReadFile(kSchemas + "/examples/simplest_aero.dml");
  EXPECT_NEAR(simple.Evaluate({{"alpdeg", 2.0}}, "cl"), 0.3, 1e-15);
}

TEST(DaveMlReader, BadInputNamesFileAndLine) {
  std::string m = ExpectInputError(std::string(kHead) + "<variableDef name=\"a\" varID=\"a\"");
  EXPECT_NE(m.find("bad.dml:"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<variableDef name=\"x\" varID=\"x\" units=\"\"/>\n"
                       "<variableDef name=\"y\" varID=\"y\" units=\"\">\n"
                       "<calculation><math><apply><sinh/><ci>x</ci></apply></math></calculation>"
                       "</variableDef></DAVEfunc>");
  EXPECT_NE(m.find("bad.dml:6"), std::string::npos) << m;
  EXPECT_NE(m.find("sinh"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<variableDef name=\"y\" varID=\"y\" units=\"\">\n"
                       "<calculation><math><apply><plus/><ci>nosuch</ci><cn>1</cn></apply></math>"
                       "</calculation></variableDef></DAVEfunc>");
  EXPECT_NE(m.find("nosuch"), std::string::npos) << m;
  EXPECT_NE(m.find("bad.dml:5"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<breakpointDef bpID=\"B\">\n<bpVals>0, 2, 1</bpVals></breakpointDef>"
                       "</DAVEfunc>");
  EXPECT_NE(m.find("strictly increasing"), std::string::npos) << m;
  EXPECT_NE(m.find("bad.dml:5"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<variableDef name=\"a\" varID=\"a\" units=\"\">\n"
                       "<calculation><math><ci>b</ci></math></calculation></variableDef>\n"
                       "<variableDef name=\"b\" varID=\"b\" units=\"\">\n"
                       "<calculation><math><ci>a</ci></math></calculation></variableDef>"
                       "</DAVEfunc>");
  EXPECT_NE(m.find("depends on itself"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<variableDef name=\"x\" varID=\"x\" units=\"\"/>"
                       "<variableDef name=\"y\" varID=\"y\" units=\"\"/>"
                       "<breakpointDef bpID=\"B\"><bpVals>0 1</bpVals></breakpointDef>\n"
                       "<griddedTableDef gtID=\"T\"><breakpointRefs><bpRef bpID=\"B\"/>"
                       "</breakpointRefs>\n<dataTable>1 2 3</dataTable></griddedTableDef>"
                       "</DAVEfunc>");
  EXPECT_NE(m.find("expected 2 values"), std::string::npos) << m;
  EXPECT_NE(m.find("bad.dml:6"), std::string::npos) << m;
}

// 50,000 variable definitions, each using the one defined after it: the dependency walk
// is as deep as the file is long. It overflowed the stack when it recursed.
TEST(DaveMlReader, LongChainInReverseOrderLoads) {
  const int n = 50000;
  std::string text = kHead;
  for (int i = 0; i + 1 < n; ++i) {
    const std::string v = "v" + std::to_string(i), next = "v" + std::to_string(i + 1);
    text += "<variableDef name=\"" + v + "\" varID=\"" + v +
            "\" units=\"\"><calculation><math><apply><plus/><ci>" + next +
            "</ci><cn>1</cn></apply></math></calculation></variableDef>\n";
  }
  text += "<variableDef name=\"v" + std::to_string(n - 1) + "\" varID=\"v" + std::to_string(n - 1) +
          "\" units=\"\"/>\n</DAVEfunc>";
  const DaveModel model = DaveModel::ReadString(text, "chain.dml");
  EXPECT_EQ(model.Evaluate({{"v" + std::to_string(n - 1), 0.5}}, "v0"), n - 1 + 0.5);
}

// An input left unset is reported, never silently used.
TEST(DaveMlReader, UnsetInputIsReported) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  DaveModel model = DaveModel::ReadFile(kSchemas + "/examples/aero_cm.dml");
  std::vector<double> values = model.InitialValues();
  values[model.Find("MACH")] = 0.6;
  std::string message;
  EXPECT_FALSE(model.Evaluate(&values, &message));
  EXPECT_NE(message.find("ALPHA_TOT_D"), std::string::npos) << message;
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

struct Config {
  aircraft::AngleUnit unit;
  aircraft::ForceAxes axes;
  aircraft::RateNormalization rates;
};
const Config kConfigs[] = {
    {aircraft::AngleUnit::kRadian, aircraft::ForceAxes::kStability,
     aircraft::RateNormalization::kTrueAirspeed},
    {aircraft::AngleUnit::kDegree, aircraft::ForceAxes::kBody,
     aircraft::RateNormalization::kReferenceSpeed},
};

// Write a 3 × 3 set, validate it against DAVEfunc.dtd, read it back: its own checkData
// passes, and its loads equal DerivativeSetModel's to 1e-9 at, between and outside the
// breakpoints.
TEST(DaveMlWriter, RoundTripReproducesTheSet) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  for (const Config& c : kConfigs) {
    SCOPED_TRACE(aircraft::ToString(c.unit));
    const aircraft::DerivativeSet set = MakeSet(c.unit, c.axes, c.rates);
    DaveMlWriteOptions options;
    options.date = "2026-12-12";
    const std::string text = DaveMlText(set, options);
    const xml::ValidationResult valid = xml::ValidateDtd(
        text, kSchemas + "/DAVEfunc.dtd", kSchemas + "/catalog.xml", true, "written.dml");
    EXPECT_TRUE(valid.valid) << valid.Message();
    EXPECT_NE(text.find("<normalPDF numSigmas=\"1\">"), std::string::npos);
    EXPECT_NE(text.find("extrapolate=\"neither\""), std::string::npos);
    auto model = std::make_shared<DaveModel>(DaveModel::ReadString(text, "written.dml"));
    const DaveCheckSummary check = model->RunCheckData();
    EXPECT_EQ(check.shots, 3);
    EXPECT_EQ(check.signals, 18);
    EXPECT_TRUE(check.passed()) << check.Report();
    // Every table comes back with its σ, number for number.
    int tables = 0;
    for (const aircraft::CoefficientBuildup& b : set.coefficients) {
      for (const aircraft::AeroTerm& t : b.terms) {
        if (t.value.is_constant()) continue;
        ++tables;
        const std::optional<GriddedTable> value = model->Table(t.derivative);
        const std::optional<GriddedTable> sigma = model->SigmaTable(t.derivative);
        ASSERT_TRUE(value && sigma) << t.derivative;
        EXPECT_EQ(value->breakpoints(), t.value.breakpoints()) << t.derivative;
        EXPECT_EQ(value->values(), t.value.values()) << t.derivative;
        EXPECT_EQ(sigma->values(), t.sigma.values()) << t.derivative;
      }
    }
    EXPECT_EQ(tables, 10);
    DaveAeroOptions aero_options;
    aero_options.input_names = set.input_names;
    const DaveAeroModel read(model, aero_options);
    const aircraft::DerivativeSetModel reference(set);
    EXPECT_EQ(read.moment_reference_m(), set.conventions.moment_reference_m);
    for (const aircraft::AeroState<double>& s : RoundTripStates()) {
      aircraft::AeroLoads<double> got, want;
      std::string message;
      ASSERT_TRUE(reference.Evaluate(s, &want, &message)) << message;
      ASSERT_TRUE(read.Evaluate(s, &got, &message)) << message;
      ExpectSameLoads(got, want);
    }
  }
}

// A corrupted export is caught by the DTD, with a line number.
TEST(DaveMlWriter, ValidationCatchesAnInvalidDocument) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  const aircraft::DerivativeSet set =
      MakeSet(aircraft::AngleUnit::kRadian, aircraft::ForceAxes::kStability,
              aircraft::RateNormalization::kTrueAirspeed);
  std::string text = DaveMlText(set);
  const size_t at = text.find("<isInput/>");
  ASSERT_NE(at, std::string::npos);
  text.replace(at, 10, "<isInputs/>");
  const xml::ValidationResult valid = xml::ValidateDtd(
      text, kSchemas + "/DAVEfunc.dtd", kSchemas + "/catalog.xml", true, "corrupt.dml");
  EXPECT_FALSE(valid.valid);
  EXPECT_NE(valid.Message().find("corrupt.dml:"), std::string::npos) << valid.Message();
}

// The CSV holds every grid point with 17 significant digits: numbers read back exactly.
TEST(DaveMlWriter, CsvTablesAreExact) {
  const aircraft::DerivativeSet set =
      MakeSet(aircraft::AngleUnit::kDegree, aircraft::ForceAxes::kStability,
              aircraft::RateNormalization::kTrueAirspeed);
  std::istringstream in(DerivativeTablesCsv(set));
  std::string line;
  const aircraft::AeroTerm* term = nullptr;
  int row = 0, rows_checked = 0;
  while (std::getline(in, line)) {
    if (line.rfind("# ", 0) == 0) {
      const std::string name = line.substr(2, line.find(',') - 2);
      term = set.FindTerm(name);
      row = -1;  // the header follows
      continue;
    }
    if (term == nullptr) continue;
    if (row++ < 0) continue;
    std::vector<double> numbers;
    std::stringstream cells(line);
    std::string cell;
    while (std::getline(cells, cell, ',')) numbers.push_back(std::strtod(cell.c_str(), nullptr));
    const int i = row - 1;
    ASSERT_EQ(static_cast<int>(numbers.size()), term->value.dimensions() + 2) << line;
    const std::vector<int> index = term->value.GridIndex(i);
    for (int d = 0; d < term->value.dimensions(); ++d) {
      EXPECT_EQ(numbers[d], term->value.breakpoints()[d][index[d]]);
    }
    EXPECT_EQ(numbers[term->value.dimensions()], term->value.at(i));
    EXPECT_EQ(numbers.back(), term->sigma.is_constant() ? term->sigma.at(0) : term->sigma.at(i));
    ++rows_checked;
  }
  // Grid points per coefficient: drag 3+3+1, side 3+1+1, lift 3+9+1+1+9, roll 1+1+3+1+1,
  // pitch 27+3+1+1, yaw 3+1+1+1.
  EXPECT_EQ(rows_checked, 7 + 5 + 23 + 7 + 32 + 6);
}

// A file written by others, with its own names and units, flown through the overrides.
TEST(DaveAeroModel, FliesAForeignFileThroughBindings) {
  const std::string text =
      std::string(kHead) +
      "<variableDef name=\"alpha\" varID=\"ALPHA_D\" units=\"deg\"/>\n"
      "<variableDef name=\"q\" varID=\"QB\" units=\"rad_s\"/>\n"
      "<variableDef name=\"V\" varID=\"VT_FPS\" units=\"ft_s\"/>\n"
      "<variableDef name=\"de\" varID=\"DE_D\" units=\"deg\"/>\n"
      "<variableDef name=\"CX\" varID=\"CX\" units=\"nd\"><calculation><math><apply><times/>"
      "<cn>0.01</cn><ci>ALPHA_D</ci></apply></math></calculation></variableDef>\n"
      "<variableDef name=\"CY\" varID=\"CY\" units=\"nd\" initialValue=\"-0.02\"/>\n"
      "<variableDef name=\"CZ\" varID=\"CZ\" units=\"nd\"><calculation><math><apply><plus/>"
      "<apply><times/><cn>-0.08</cn><ci>ALPHA_D</ci></apply><apply><times/><cn>-0.5</cn>"
      "<ci>DE_D</ci></apply></apply></math></calculation></variableDef>\n"
      "<variableDef name=\"CL\" varID=\"CLL\" units=\"nd\" initialValue=\"0.001\"/>\n"
      "<variableDef name=\"CM\" varID=\"CM\" units=\"nd\"><calculation><math><apply><minus/>"
      "<apply><times/><cn>-0.02</cn><ci>ALPHA_D</ci></apply><apply><divide/><apply><times/>"
      "<cn>3</cn><ci>QB</ci></apply><ci>VT_FPS</ci></apply></apply></math></calculation>"
      "</variableDef>\n"
      "<variableDef name=\"CN\" varID=\"CN\" units=\"nd\" initialValue=\"0.002\"/>\n"
      "</DAVEfunc>\n";
  auto model = std::make_shared<DaveModel>(DaveModel::ReadString(text, "foreign.dml"));
  DaveAeroOptions options;
  options.input_var_ids = {{"de", "DE_D"}};
  options.state_bindings = {{"ALPHA_D", "alpha", 180.0 / 3.14159265358979323846},
                            {"QB", "q", 1.0},
                            {"VT_FPS", "tas", 1.0 / 0.3048}};
  options.output_var_ids = {"CX", "CY", "CZ", "CLL", "CM", "CN"};
  options.body_forces = true;
  options.reference_area_m2 = 10.0;
  options.span_m = 8.0;
  options.chord_m = 1.5;
  options.moment_reference_m = Eigen::Vector3d(0.2, 0.0, 0.0);
  const DaveAeroModel aero(model, options);
  EXPECT_EQ(aero.input_names(), std::vector<std::string>{"de"});
  aircraft::AeroState<double> s;
  s.alpha_rad = 0.1;
  s.q_rad_s = 0.2;
  s.true_airspeed_mps = 60.0;
  s.dynamic_pressure_pa = 2000.0;
  s.inputs.resize(1);
  s.inputs << 0.05;
  aircraft::AeroLoads<double> loads;
  std::string message;
  ASSERT_TRUE(aero.Evaluate(s, &loads, &message)) << message;
  const double d = 180.0 / 3.14159265358979323846, qs = 2000.0 * 10.0;
  const double alpha_d = 0.1 * d, de_d = 0.05 * d, v_fps = 60.0 / 0.3048;
  EXPECT_NEAR(loads.force_body_n.x(), qs * 0.01 * alpha_d, 1e-9);
  EXPECT_NEAR(loads.force_body_n.y(), qs * -0.02, 1e-9);
  EXPECT_NEAR(loads.force_body_n.z(), qs * (-0.08 * alpha_d - 0.5 * de_d), 1e-9);
  EXPECT_NEAR(loads.moment_body_nm.x(), qs * 8.0 * 0.001, 1e-9);
  EXPECT_NEAR(loads.moment_body_nm.y(), qs * 1.5 * (-0.02 * alpha_d - 3.0 * 0.2 / v_fps), 1e-9);
  EXPECT_NEAR(loads.moment_body_nm.z(), qs * 8.0 * 0.002, 1e-9);
  EXPECT_EQ(aero.moment_reference_m(), Eigen::Vector3d(0.2, 0.0, 0.0));
  // Without the geometry the file's missing constants are named.
  try {
    DaveAeroOptions bare = options;
    bare.reference_area_m2 = 0.0;
    DaveAeroModel failing(model, bare);
    ADD_FAILURE() << "no geometry accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("referenceWingArea_m2"), std::string::npos) << e.what();
  }
}

// Ungridded 3-D data: linear on the Delaunay simplex reproduces every data point, and the
// table by reference and the same table inline agree in between.
TEST(DaveMlReader, ThreeDimensionalUngriddedTable) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  DaveModel model = DaveModel::ReadFile(kSchemas + "/examples/threeD_ungridded.dml");
  // First data points of the file, exactly.
  EXPECT_NEAR(model.Evaluate({{"angleOfAttack", -1.8330592},
                              {"angleOfSideslip", -5.3490387},
                              {"yawControlDeflection", -4.7258599}},
                             "aeroBodyYawMomentCoefficient_1"),
              -0.00350641, 1e-12);
  EXPECT_NEAR(model.Evaluate({{"angleOfAttack", -1.9302179},
                              {"angleOfSideslip", -4.9698462},
                              {"yawControlDeflection", 0.2798654}},
                             "aeroBodyYawMomentCoefficient_1"),
              -0.0120538, 1e-12);
  for (double alpha : {-2.5, 0.37, 4.0}) {
    const std::vector<std::pair<std::string, double>> in = {
        {"angleOfAttack", alpha}, {"angleOfSideslip", 2.3}, {"yawControlDeflection", -1.7}};
    EXPECT_NEAR(model.Evaluate(in, "aeroBodyYawMomentCoefficient_1"),
                model.Evaluate(in, "aeroBodyYawMomentCoefficient_2"), 1e-15);
  }
}

}  // namespace
}  // namespace mlid
