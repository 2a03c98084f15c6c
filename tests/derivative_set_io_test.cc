// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/derivative_set_io.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/output_error.h"
#include "mlid/result_json.h"

namespace mlid::aircraft {
namespace {

namespace fs = std::filesystem;
constexpr double kPi = 3.14159265358979323846;

fs::path TestDir() {
  const ::testing::TestInfo* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const fs::path dir =
      fs::path(::testing::TempDir()) / "mlid_derivative_set_io_test" / info->name();
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

// Σ value(variables) × Π regressors of a build-up, with every variable from `at`.
double EvaluateCoefficient(const DerivativeSet& set, Coefficient c,
                           const std::map<std::string, double>& at) {
  const CoefficientBuildup* b = set.FindCoefficient(c);
  if (b == nullptr) return 0.0;
  double sum = 0.0;
  for (const AeroTerm& t : b->terms) {
    std::vector<double> x;
    for (const std::string& v : t.value.variables()) x.push_back(at.at(v));
    double term = t.value.Evaluate(x);
    for (const std::string& r : t.regressor) term *= at.at(r);
    sum += term;
  }
  return sum;
}

DerivativeSet TableSet() {
  DerivativeSet s;
  s.name = "test \"set\" M0.5";
  s.provenance = "hand-made\nfor the test";
  s.conventions.reference_area_m2 = 30.097;
  s.conventions.span_m = 14.45;
  s.conventions.chord_m = 2.43;
  s.conventions.moment_reference_m = Eigen::Vector3d(0.1, 0.0, -0.05);
  s.conventions.rate_normalization = RateNormalization::kTrueAirspeed;
  s.conventions.angle_unit = AngleUnit::kRadian;
  s.conventions.force_axes = ForceAxes::kStability;
  s.condition = {{"alpha", 0.05}, {"altitude_m", 6000.0}};
  MassProperties m;
  m.mass_kg = 7472.0;
  m.cg_m = Eigen::Vector3d(0.3, 0.0, 0.01);
  m.ixx_kgm2 = 4.9e4;
  m.iyy_kgm2 = 9.1389e4;
  m.izz_kgm2 = 1.35e5;
  m.ixz_kgm2 = 2.1e3;
  s.mass = m;
  s.input_names = {"de", "flaps"};
  AeroTerm cl0{"CL0", {}, GriddedTable(0.1 / 3.0), GriddedTable(1e-3 / 7.0)};
  AeroTerm cla{"CLalpha",
               {"alpha"},
               GriddedTable({"mach", "flaps"}, {{0.3, 0.5, 0.7}, {0.0, 0.3}},
                            {5.1, 5.2, 5.3, 5.45, 5.6, 5.8}, "CLalpha"),
               GriddedTable({"mach", "flaps"}, {{0.3, 0.5, 0.7}, {0.0, 0.3}},
                            {0.01, 0.02, 0.03, 0.04, 0.05, 0.06}, "s")};
  AeroTerm cd0{"CD0", {}, GriddedTable(0.0217), GriddedTable(0.0)};
  AeroTerm cma{"Cmalpha", {"alpha"}, GriddedTable(-1.002411), GriddedTable(0.011)};
  AeroTerm cmq{"Cmq", {"qhat"}, GriddedTable(-27.05704), GriddedTable(0.34)};
  AeroTerm cmde{"Cmde", {"de"}, GriddedTable(-1.437065), GriddedTable(0.02)};
  s.coefficients = {{Coefficient::kCD, {cd0}},
                    {Coefficient::kCL, {cl0, cla}},
                    {Coefficient::kCm, {cma, cmq, cmde}}};
  return s;
}

void ExpectTablesEqual(const GriddedTable& a, const GriddedTable& b, const std::string& what) {
  EXPECT_EQ(a.variables(), b.variables()) << what;
  EXPECT_EQ(a.breakpoints(), b.breakpoints()) << what;
  ASSERT_EQ(a.values().size(), b.values().size()) << what;
  for (size_t i = 0; i < a.values().size(); ++i) EXPECT_EQ(a.values()[i], b.values()[i]) << what;
}

void ExpectSetsEqual(const DerivativeSet& a, const DerivativeSet& b) {
  EXPECT_EQ(a.name, b.name);
  EXPECT_EQ(a.provenance, b.provenance);
  EXPECT_EQ(a.input_names, b.input_names);
  EXPECT_EQ(a.condition, b.condition);
  EXPECT_EQ(a.conventions.reference_area_m2, b.conventions.reference_area_m2);
  EXPECT_EQ(a.conventions.moment_reference_m, b.conventions.moment_reference_m);
  EXPECT_EQ(a.conventions.rate_normalization, b.conventions.rate_normalization);
  EXPECT_EQ(a.conventions.reference_speed_mps, b.conventions.reference_speed_mps);
  ASSERT_EQ(a.mass.has_value(), b.mass.has_value());
  if (a.mass) {
    EXPECT_EQ(a.mass->mass_kg, b.mass->mass_kg);
    EXPECT_EQ(a.mass->cg_m, b.mass->cg_m);
    EXPECT_EQ(a.mass->ixz_kgm2, b.mass->ixz_kgm2);
  }
  ASSERT_EQ(a.coefficients.size(), b.coefficients.size());
  for (size_t c = 0; c < a.coefficients.size(); ++c) {
    ASSERT_EQ(a.coefficients[c].coefficient, b.coefficients[c].coefficient);
    ASSERT_EQ(a.coefficients[c].terms.size(), b.coefficients[c].terms.size());
    for (size_t t = 0; t < a.coefficients[c].terms.size(); ++t) {
      const AeroTerm& x = a.coefficients[c].terms[t];
      const AeroTerm& y = b.coefficients[c].terms[t];
      EXPECT_EQ(x.derivative, y.derivative);
      EXPECT_EQ(x.regressor, y.regressor);
      ExpectTablesEqual(x.value, y.value, x.derivative);
      ExpectTablesEqual(x.sigma, y.sigma, x.derivative + " sigma");
    }
  }
}

TEST(DerivativeSetFile, RoundTripsEveryDouble) {
  const DerivativeSet s = TableSet();
  const fs::path path = TestDir() / "set.toml";
  WriteDerivativeSetFile(path.string(), s);
  const DerivativeSet back = LoadDerivativeSetFile(path.string());
  ExpectSetsEqual(s, back);
  // And once more: the written text is a fixed point.
  EXPECT_EQ(DerivativeSetToToml(back), DerivativeSetToToml(s));
}

constexpr char kMinimal[] = R"([derivative_set]
name = "minimal"
inputs = ["de"]

[conventions]
reference_area_m2 = 30.0
span_m = 14.0
chord_m = 2.4
rate_normalization = "true_airspeed"
angle_unit = "rad"
force_axes = "stability"

[[coefficients.Cm]]
derivative = "Cmalpha"
regressor = ["alpha"]
value = -1.0
sigma = 0.01
)";

// Replaces the first occurrence of `from` in kMinimal by `to`.
std::string Edited(const std::string& from, const std::string& to) {
  std::string s = kMinimal;
  const size_t at = s.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  return s.replace(at, from.size(), to);
}

void ExpectError(const std::string& text, const std::string& fragment) {
  try {
    ParseDerivativeSetText(text, "set.toml");
    ADD_FAILURE() << "no error; expected '" << fragment << "'";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
  }
}

TEST(DerivativeSetFile, MinimalReads) {
  const DerivativeSet s = ParseDerivativeSetText(kMinimal, "set.toml");
  ASSERT_NE(s.FindTerm("Cmalpha"), nullptr);
  EXPECT_EQ(s.FindTerm("Cmalpha")->value.at(0), -1.0);
  EXPECT_EQ(s.FindTerm("Cmalpha")->sigma.at(0), 0.01);
}

TEST(DerivativeSetFile, BadInputIsLocated) {
  ExpectError(Edited("span_m", "spam_m"),
              "set.toml:7:1: unknown key 'spam_m' in [conventions] (did you mean 'span_m'?");
  ExpectError(Edited("regressor = [\"alpha\"]", "regressor = [\"alfa\"]"),
              "set.toml:15:13: term 'Cmalpha' of Cm: unknown regressor variable 'alfa'");
  ExpectError(Edited("coefficients.Cm", "coefficients.CM"), "unknown coefficient 'CM'");
  ExpectError(Edited("angle_unit = \"rad\"", "angle_unit = \"grad\""),
              "conventions.angle_unit = \"grad\" is not one of");
  ExpectError(Edited("chord_m = 2.4", "chord_m = -2.4"), "chord_m must be positive");
  ExpectError(Edited("value = -1.0", "value = nan"),
              "set.toml:16:9: term 'Cmalpha' of Cm value is NaN");
  ExpectError(Edited("sigma = 0.01", "sigma = -0.01"), "sigma must not be negative");
  ExpectError(Edited("value = -1.0", "parameter = \"Cma\""), "this is a mapping file");
  ExpectError(Edited("[conventions]", "[convention]"), "unknown key 'convention'");
  ExpectError(std::string(kMinimal) + "[[coefficients.CL]]\nderivative = \"Cmalpha\"\nvalue = 1\n",
              "derivative 'Cmalpha' appears twice");
  ExpectError(std::string(kMinimal) +
                  "[[coefficients.CL]]\nderivative = \"CLa\"\nvalue = [1.0, 2.0]\n"
                  "variables = [\"mach\"]\nbreakpoints = [[0.5, 0.4]]\n",
              "breakpoints of 'mach' must increase strictly");
  ExpectError(std::string(kMinimal) +
                  "[[coefficients.CL]]\nderivative = \"CLa\"\nvalue = [1.0, 2.0]\n"
                  "variables = [\"mach\"]\nbreakpoints = [[0.4, 0.5, 0.6]]\n",
              "2 values for a grid of 3 points");
  ExpectError("[conventions\n", "set.toml:1:");
  ExpectError("[conventions\n", "invalid TOML");
}

TEST(DerivativeSetFile, ForceCoefficientMustMatchAxes) {
  std::string body = Edited("force_axes = \"stability\"", "force_axes = \"body\"");
  body += "[[coefficients.CL]]\nderivative = \"CL0\"\nvalue = 0.2\n";
  ExpectError(body, "coefficient CL does not belong to the body force axes");
}

// --- the estimate → derivative-set link on the HFB-320 example ----------------------------

constexpr char kHfb320Mapping[] =
    R"(# HFB-320 model (examples/models/hfb320.toml): C = C0 + CV V/V0 + Ca alpha (+ Cmq q cbar/(2 V0) + Cmde de)
[derivative_set]
name = "HFB-320 example"
inputs = ["de"]

[conventions]
reference_area_m2 = 30.0972   # S/m x m = 4.0280e-3 x 7472
span_m = 14.45
chord_m = 2.43                # 2 x cbar_2
rate_normalization = "reference_speed"
reference_speed_mps = 104.67  # V0
angle_unit = "rad"
force_axes = "stability"

[condition]
tas_mps = 106.0
alpha = 0.11
altitude_m = 6000.0

[[coefficients.CD]]
derivative = "CD0"
parameter = "CD0"
[[coefficients.CD]]
derivative = "CDtas"
parameter = "CDV"
regressor = ["tas_mps"]
scale = 0.0095538358651
[[coefficients.CD]]
derivative = "CDalpha"
parameter = "CDa"
regressor = ["alpha"]

[[coefficients.CL]]
derivative = "CL0"
parameter = "CL0"
[[coefficients.CL]]
derivative = "CLtas"
parameter = "CLV"
regressor = ["tas_mps"]
scale = 0.0095538358651
[[coefficients.CL]]
derivative = "CLalpha"
parameter = "CLa"
regressor = ["alpha"]

[[coefficients.Cm]]
derivative = "Cm0"
parameter = "Cm0"
[[coefficients.Cm]]
derivative = "Cmtas"
parameter = "CmV"
regressor = ["tas_mps"]
scale = 0.0095538358651
[[coefficients.Cm]]
derivative = "Cmalpha"
parameter = "Cma"
regressor = ["alpha"]
[[coefficients.Cm]]
derivative = "Cmq"
parameter = "Cmq"
regressor = ["qhat"]
[[coefficients.Cm]]
derivative = "Cmde"
parameter = "Cmde"
regressor = ["de"]
)";

// Estimates the shipped HFB-320 example once and writes its result JSON.
struct Hfb320Result {
  std::string path;
  EstimationSummary summary;
};

const Hfb320Result& Hfb320() {
  static const Hfb320Result result = [] {
    Hfb320Result r;
    const fs::path dir = fs::path(::testing::TempDir()) / "mlid_derivative_set_io_test";
    fs::create_directories(dir);
    r.path = (dir / "hfb320_result.json").string();
    CaseDefinition c =
        LoadCaseFile(std::string(MLID_SOURCE_DIR) + "/examples/hfb320/estimate.toml");
    r.summary = EstimateOutputError(*c.estimation_model, c.parameters, c.segments, c.options);
    Provenance p;
    p.command = "derivative_set_io_test";
    WriteResultJson(r.path, r.summary, c.options, p);
    return r;
  }();
  return result;
}

const ParameterEstimate& Estimate(const std::string& name) {
  for (const ParameterEstimate& e : Hfb320().summary.parameters) {
    if (e.name == name) return e;
  }
  throw std::runtime_error("no parameter " + name);
}

TEST(EstimateLink, LoadsTheHfb320ResultByParameterName) {
  ASSERT_TRUE(Hfb320().summary.converged());
  const DerivativeSetMapping mapping = ParseDerivativeSetMappingText(kHfb320Mapping, "map.toml");
  std::vector<std::string> warnings;
  const DerivativeSet set = LoadEstimateResult(Hfb320().path, &mapping, {}, &warnings);
  EXPECT_TRUE(warnings.empty());
  EXPECT_EQ(set.conventions.rate_normalization, RateNormalization::kReferenceSpeed);
  EXPECT_EQ(set.conventions.reference_speed_mps, 104.67);
  EXPECT_NE(set.provenance.find("sha256 "), std::string::npos);
  const double inv_v0 = 0.0095538358651;
  struct Expect {
    const char* derivative;
    const char* parameter;
    double scale;
  };
  for (const Expect& e :
       {Expect{"CD0", "CD0", 1.0}, Expect{"CDtas", "CDV", inv_v0}, Expect{"CLalpha", "CLa", 1.0},
        Expect{"Cmtas", "CmV", inv_v0}, Expect{"Cmq", "Cmq", 1.0}, Expect{"Cmde", "Cmde", 1.0}}) {
    const AeroTerm* t = set.FindTerm(e.derivative);
    ASSERT_NE(t, nullptr) << e.derivative;
    // The JSON's 17 digits read back to the same double.
    EXPECT_EQ(t->value.at(0), e.scale * Estimate(e.parameter).value) << e.derivative;
    EXPECT_EQ(t->sigma.at(0), e.scale * Estimate(e.parameter).cramer_rao_sigma) << e.derivative;
  }
  // The model's C_m at a state equals the set's build-up at the same state, with
  // q̂ = q c̄/(2 V0) as the model writes it and the regressor tas_mps = V.
  const double V = 101.3, alpha = 0.09, q = 0.04, de = -0.02;
  const double model_cm = Estimate("Cm0").value + Estimate("CmV").value * V / 104.67 +
                          Estimate("Cma").value * alpha +
                          Estimate("Cmq").value * q * 1.215 / 104.67 + Estimate("Cmde").value * de;
  const double set_cm = EvaluateCoefficient(
      set, Coefficient::kCm,
      {{"tas_mps", V}, {"alpha", alpha}, {"qhat", q * 2.43 / (2 * 104.67)}, {"de", de}});
  EXPECT_NEAR(set_cm, model_cm, 1e-14);

  // Corrected σ on request.
  EstimateLinkOptions corrected;
  corrected.use_corrected_sigma = true;
  const DerivativeSet c = LoadEstimateResult(Hfb320().path, &mapping, corrected);
  EXPECT_EQ(c.FindTerm("Cmq")->sigma.at(0), Estimate("Cmq").corrected_sigma);
}

TEST(EstimateLink, RefusesAResultWithoutConventions) {
  // No mapping at all: the result JSON carries no conventions.
  try {
    LoadEstimateResult(Hfb320().path, nullptr);
    ADD_FAILURE() << "loaded without conventions";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("carries no conventions"), std::string::npos) << e.what();
  }
  // A mapping without [conventions].
  std::string text = kHfb320Mapping;
  const size_t from = text.find("[conventions]");
  const size_t to = text.find("[condition]");
  text.erase(from, to - from);
  const DerivativeSetMapping bare = ParseDerivativeSetMappingText(text, "bare.toml");
  EXPECT_FALSE(bare.conventions.has_value());
  try {
    LoadEstimateResult(Hfb320().path, &bare);
    ADD_FAILURE() << "loaded without conventions";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("gives conventions"), std::string::npos) << e.what();
  }
  // A parameter the result does not have.
  std::string typo = kHfb320Mapping;
  typo.replace(typo.find("parameter = \"Cmq\""), 17, "parameter = \"Cmqq\"");
  const DerivativeSetMapping bad = ParseDerivativeSetMappingText(typo, "typo.toml");
  try {
    LoadEstimateResult(Hfb320().path, &bad);
    ADD_FAILURE() << "loaded a missing parameter";
  } catch (const InputError& e) {
    EXPECT_NE(
        std::string(e.what()).find("maps parameter 'Cmqq', which the estimation does not have"),
        std::string::npos)
        << e.what();
  }
}

TEST(EstimateLink, UsesTheConventionsTheResultCarries) {
  // A result with a "derivative_set" object (as a case file's [derivative_set] table
  // would give it) loads without a mapping file.
  nlohmann::json j;
  std::ifstream(Hfb320().path) >> j;
  j["derivative_set"] = {{"name", "carried"},
                         {"inputs", {"de"}},
                         {"conventions",
                          {{"reference_area_m2", 30.0972},
                           {"span_m", 14.45},
                           {"chord_m", 2.43},
                           {"rate_normalization", "reference_speed"},
                           {"reference_speed_mps", 104.67},
                           {"angle_unit", "rad"},
                           {"force_axes", "stability"}}},
                         {"condition", {{"tas_mps", 106.0}}},
                         {"terms",
                          {{{"parameter", "Cma"},
                            {"coefficient", "Cm"},
                            {"derivative", "Cmalpha"},
                            {"regressor", {"alpha"}}},
                           {{"parameter", "Cmq"},
                            {"coefficient", "Cm"},
                            {"derivative", "Cmq"},
                            {"regressor", {"qhat"}}}}}};
  const fs::path path = TestDir() / "carried.json";
  std::ofstream(path) << j.dump();
  const DerivativeSet set = LoadEstimateResult(path.string(), nullptr);
  EXPECT_EQ(set.name, "carried");
  EXPECT_EQ(set.FindTerm("Cmq")->value.at(0), Estimate("Cmq").value);
  // A malformed carried object is an input error naming the file.
  nlohmann::json broken = j;
  broken["derivative_set"]["terms"][0]["parameter"] = 3;
  const fs::path broken_path = path.parent_path() / "broken.json";
  std::ofstream(broken_path) << broken.dump();
  try {
    LoadEstimateResult(broken_path.string(), nullptr);
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("malformed \"derivative_set\""), std::string::npos)
        << e.what();
  }
  // A mapping whose conventions differ from the carried ones is refused.
  DerivativeSetMapping other = ParseDerivativeSetMappingText(kHfb320Mapping, "map.toml");
  other.conventions->chord_m = 2.5;
  try {
    LoadEstimateResult(path.string(), &other);
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("differ from those"), std::string::npos) << e.what();
  }
}

TEST(EstimateLink, RefusesANonConvergedResult) {
  nlohmann::json j;
  std::ifstream(Hfb320().path) >> j;
  j["converged"] = false;
  j["termination"] = "iteration limit reached";
  const fs::path path = TestDir() / "unconverged.json";
  std::ofstream(path) << j.dump();
  const DerivativeSetMapping mapping = ParseDerivativeSetMappingText(kHfb320Mapping, "map.toml");
  EXPECT_THROW(LoadEstimateResult(path.string(), &mapping), InputError);
  EstimateLinkOptions lenient;
  lenient.require_converged = false;
  EXPECT_NO_THROW(LoadEstimateResult(path.string(), &mapping, lenient));
}

// --- conversions -----------------------------------------------------------------------

DerivativeSet Hfb320Set() {
  const DerivativeSetMapping mapping = ParseDerivativeSetMappingText(kHfb320Mapping, "map.toml");
  return LoadEstimateResult(Hfb320().path, &mapping);
}

TEST(ConvertConventions, ReferenceSpeedToTrueAirspeedAtTheConditionSpeed) {
  const DerivativeSet set = Hfb320Set();
  AeroConventions target = set.conventions;
  target.rate_normalization = RateNormalization::kTrueAirspeed;
  target.reference_speed_mps = 0.0;
  const DerivativeSet v = ConvertConventions(set, target);
  // Cmq per q c̄/(2V) = Cmq per q c̄/(2V0) × V/V0 at V = the condition's 106 m/s.
  EXPECT_DOUBLE_EQ(v.FindTerm("Cmq")->value.at(0), Estimate("Cmq").value * 106.0 / 104.67);
  EXPECT_DOUBLE_EQ(v.FindTerm("Cmq")->sigma.at(0),
                   Estimate("Cmq").cramer_rao_sigma * 106.0 / 104.67);
  EXPECT_EQ(v.FindTerm("Cmalpha")->value.at(0), Estimate("Cma").value);  // not a rate term
  // The moment is the same at the condition speed.
  const double q = 0.05;
  EXPECT_NEAR(EvaluateCoefficient(
                  set, Coefficient::kCm,
                  {{"tas_mps", 106.0}, {"alpha", 0.1}, {"qhat", q * 1.215 / 104.67}, {"de", 0}}),
              EvaluateCoefficient(
                  v, Coefficient::kCm,
                  {{"tas_mps", 106.0}, {"alpha", 0.1}, {"qhat", q * 1.215 / 106.0}, {"de", 0}}),
              1e-15);
  // And back.
  const DerivativeSet back = ConvertConventions(v, set.conventions);
  EXPECT_NEAR(back.FindTerm("Cmq")->value.at(0), set.FindTerm("Cmq")->value.at(0), 1e-13);
  // Without a condition speed the conversion is refused.
  DerivativeSet no_speed = set;
  no_speed.condition = {{"alpha", 0.11}};
  EXPECT_THROW(ConvertConventions(no_speed, target), InputError);
  // Mach and ISA altitude give the speed: a(6000 m geometric, 5994.3 m geopotential) =
  // 316.452 m/s (U.S. Standard Atmosphere 1976 tables: 316.45).
  EXPECT_NEAR(IsaSpeedOfSound(6000.0), 316.452, 1e-3);
  EXPECT_NEAR(IsaSpeedOfSound(0.0), 340.294, 1e-3);
  EXPECT_THROW(IsaSpeedOfSound(50000.0), InputError);
  no_speed.condition = {{"alpha", 0.11}, {"altitude_m", 6000.0}, {"mach", 0.335}};
  const DerivativeSet m = ConvertConventions(no_speed, target);
  EXPECT_DOUBLE_EQ(m.FindTerm("Cmq")->value.at(0),
                   Estimate("Cmq").value * 0.335 * IsaSpeedOfSound(6000.0) / 104.67);
}

TEST(ConvertConventions, RadiansToDegreesAndBack) {
  const DerivativeSet set = TableSet();
  AeroConventions deg = set.conventions;
  deg.angle_unit = AngleUnit::kDegree;
  const DerivativeSet d = ConvertConventions(set, deg);
  EXPECT_DOUBLE_EQ(d.FindTerm("Cmalpha")->value.at(0), -1.002411 * kPi / 180.0);
  EXPECT_DOUBLE_EQ(d.FindTerm("Cmde")->value.at(0), -1.437065 * kPi / 180.0);  // an input
  EXPECT_EQ(d.FindTerm("Cmq")->value.at(0), -27.05704);  // normalised rate: not an angle
  // The flaps breakpoints of the CLalpha table are angles too.
  EXPECT_DOUBLE_EQ(d.FindTerm("CLalpha")->value.breakpoints()[1][1], 0.3 * 180.0 / kPi);
  EXPECT_DOUBLE_EQ(d.condition[0].second, 0.05 * 180.0 / kPi);  // alpha
  // The lift at a state is unchanged.
  const double alpha = 0.07, mach = 0.41, flaps = 0.12;
  EXPECT_NEAR(EvaluateCoefficient(set, Coefficient::kCL,
                                  {{"alpha", alpha}, {"mach", mach}, {"flaps", flaps}}),
              EvaluateCoefficient(
                  d, Coefficient::kCL,
                  {{"alpha", alpha * 180 / kPi}, {"mach", mach}, {"flaps", flaps * 180 / kPi}}),
              1e-14);
  // An input that is not an angle (gear 0/1) is never rescaled.
  DerivativeSet geared = set;
  geared.input_names.push_back("gear");
  geared.coefficients[0].terms.push_back(
      {"CDgear", {"gear"}, GriddedTable(0.015), GriddedTable(0.001)});
  const DerivativeSet g = ConvertConventions(geared, deg);
  EXPECT_EQ(g.FindTerm("CDgear")->value.at(0), 0.015);
  EXPECT_DOUBLE_EQ(ConvertConventions(geared, deg, {}).FindTerm("CDgear")->value.at(0),
                   0.015 * kPi / 180.0);
  const DerivativeSet back = ConvertConventions(d, set.conventions);
  for (const char* name : {"Cmalpha", "Cmde", "CLalpha"}) {
    const GriddedTable& a = set.FindTerm(name)->value;
    const GriddedTable& b = back.FindTerm(name)->value;
    for (int i = 0; i < a.size(); ++i)
      EXPECT_NEAR(b.at(i), a.at(i), 1e-12 * std::abs(a.at(i))) << name;
  }
}

TEST(ConvertConventions, MomentReferenceTransferInBodyAxesIsExact) {
  DerivativeSet s;
  s.name = "body";
  s.conventions.reference_area_m2 = 20.0;
  s.conventions.span_m = 10.0;
  s.conventions.chord_m = 2.0;
  s.conventions.force_axes = ForceAxes::kBody;
  s.input_names = {"da"};
  s.coefficients = {
      {Coefficient::kCX, {{"CX0", {}, GriddedTable(-0.03), GriddedTable(0.001)}}},
      {Coefficient::kCY, {{"CYbeta", {"beta"}, GriddedTable(-0.6), GriddedTable(0.01)}}},
      {Coefficient::kCZ,
       {{"CZ0", {}, GriddedTable(-0.3), GriddedTable(0.002)},
        {"CZalpha", {"alpha"}, GriddedTable(-5.0), GriddedTable(0.05)}}},
      {Coefficient::kCl, {{"Clbeta", {"beta"}, GriddedTable(-0.08), GriddedTable(0.003)}}},
      {Coefficient::kCm, {{"Cmalpha", {"alpha"}, GriddedTable(-0.9), GriddedTable(0.02)}}},
  };
  AeroConventions target = s.conventions;
  target.moment_reference_m = Eigen::Vector3d(0.25, 0.0, 0.1);  // aft 0.25 m, down 0.1 m
  const DerivativeSet t = ConvertConventions(s, target);
  const Eigen::Vector3d d = s.conventions.moment_reference_m - target.moment_reference_m;
  const std::map<std::string, double> at = {{"alpha", 0.13}, {"beta", -0.04}, {"da", 0.0}};
  const double cx = EvaluateCoefficient(s, Coefficient::kCX, at);
  const double cy = EvaluateCoefficient(s, Coefficient::kCY, at);
  const double cz = EvaluateCoefficient(s, Coefficient::kCZ, at);
  EXPECT_NEAR(EvaluateCoefficient(t, Coefficient::kCm, at),
              EvaluateCoefficient(s, Coefficient::kCm, at) + (d.z() * cx - d.x() * cz) / 2.0,
              1e-15);
  EXPECT_NEAR(EvaluateCoefficient(t, Coefficient::kCl, at),
              EvaluateCoefficient(s, Coefficient::kCl, at) + (d.y() * cz - d.z() * cy) / 10.0,
              1e-15);
  EXPECT_NEAR(EvaluateCoefficient(t, Coefficient::kCn, at), (d.x() * cy - d.y() * cx) / 10.0,
              1e-15);
  // Cm' = Cm + CZ Δx / c̄ for Cmalpha: -0.9 + (-5.0)(0.25)/2; σ in quadrature.
  EXPECT_DOUBLE_EQ(t.FindTerm("Cmalpha")->value.at(0), -0.9 - 5.0 * 0.25 / 2.0);
  EXPECT_DOUBLE_EQ(t.FindTerm("Cmalpha")->sigma.at(0), std::hypot(0.02, 0.05 * 0.25 / 2.0));
  // A force term without a moment partner becomes its own moment term.
  EXPECT_NE(t.FindTerm("Cm_CX0"), nullptr);  // CX0 and CZ0 (both constant) in one term
  EXPECT_NE(t.FindTerm("Cn_CYbeta"), nullptr);
  // Forward and back again.
  const DerivativeSet back = ConvertConventions(t, s.conventions);
  EXPECT_NEAR(EvaluateCoefficient(back, Coefficient::kCm, at),
              EvaluateCoefficient(s, Coefficient::kCm, at), 1e-15);
}

TEST(ConvertConventions, MomentReferenceTransferInStabilityAxesAtTheConditionAlpha) {
  const DerivativeSet set = Hfb320Set();  // condition alpha = 0.11
  AeroConventions target = set.conventions;
  target.moment_reference_m = Eigen::Vector3d(0.3, 0.0, 0.0);
  const DerivativeSet t = ConvertConventions(set, target);
  const double a0 = 0.11;
  const std::map<std::string, double> at = {
      {"tas_mps", 104.0}, {"alpha", a0}, {"qhat", 0.001}, {"de", -0.01}};
  const double cl = EvaluateCoefficient(set, Coefficient::kCL, at);
  const double cd = EvaluateCoefficient(set, Coefficient::kCD, at);
  const double cz = -cl * std::cos(a0) - cd * std::sin(a0);
  EXPECT_NEAR(EvaluateCoefficient(t, Coefficient::kCm, at),
              EvaluateCoefficient(set, Coefficient::kCm, at) + cz * 0.3 / 2.43, 1e-14);
  DerivativeSet no_alpha = set;
  no_alpha.condition = {{"tas_mps", 106.0}};
  try {
    ConvertConventions(no_alpha, target);
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("needs the condition's alpha"), std::string::npos)
        << e.what();
  }
  // Geometry is never silently rescaled.
  AeroConventions bigger = set.conventions;
  bigger.reference_area_m2 *= 2;
  EXPECT_THROW(ConvertConventions(set, bigger), InputError);
}

// --- MappingToJson and the mapping the shipped example's result carries -------------------

void ExpectSameMapping(const DerivativeSetMapping& a, const DerivativeSetMapping& b) {
  EXPECT_EQ(a.name, b.name);
  EXPECT_EQ(a.input_names, b.input_names);
  ASSERT_EQ(a.conventions.has_value(), b.conventions.has_value());
  if (a.conventions) {
    EXPECT_EQ(a.conventions->reference_area_m2, b.conventions->reference_area_m2);
    EXPECT_EQ(a.conventions->span_m, b.conventions->span_m);
    EXPECT_EQ(a.conventions->chord_m, b.conventions->chord_m);
    EXPECT_EQ(a.conventions->moment_reference_m, b.conventions->moment_reference_m);
    EXPECT_EQ(a.conventions->rate_normalization, b.conventions->rate_normalization);
    EXPECT_EQ(a.conventions->reference_speed_mps, b.conventions->reference_speed_mps);
    EXPECT_EQ(a.conventions->angle_unit, b.conventions->angle_unit);
    EXPECT_EQ(a.conventions->force_axes, b.conventions->force_axes);
  }
  EXPECT_EQ(a.condition, b.condition);
  ASSERT_EQ(a.mass.has_value(), b.mass.has_value());
  if (a.mass) {
    EXPECT_EQ(a.mass->mass_kg, b.mass->mass_kg);
    EXPECT_EQ(a.mass->cg_m, b.mass->cg_m);
    EXPECT_EQ(a.mass->ixx_kgm2, b.mass->ixx_kgm2);
    EXPECT_EQ(a.mass->iyy_kgm2, b.mass->iyy_kgm2);
    EXPECT_EQ(a.mass->izz_kgm2, b.mass->izz_kgm2);
    EXPECT_EQ(a.mass->ixz_kgm2, b.mass->ixz_kgm2);
  }
  ASSERT_EQ(a.terms.size(), b.terms.size());
  for (size_t i = 0; i < a.terms.size(); ++i) {
    EXPECT_EQ(a.terms[i].parameter, b.terms[i].parameter) << i;
    EXPECT_EQ(a.terms[i].coefficient, b.terms[i].coefficient) << i;
    EXPECT_EQ(a.terms[i].derivative, b.terms[i].derivative) << i;
    EXPECT_EQ(a.terms[i].regressor, b.terms[i].regressor) << i;
    EXPECT_EQ(a.terms[i].scale, b.terms[i].scale) << i;
  }
}

TEST(MappingJson, RoundTripsEveryField) {
  DerivativeSetMapping m = ParseDerivativeSetMappingText(kHfb320Mapping, "map.toml");
  // Numbers that need all 17 digits, a moment reference point and mass properties.
  m.conventions->moment_reference_m = Eigen::Vector3d(0.1 / 3.0, -1e-300, 2.0 / 7.0);
  m.conventions->reference_area_m2 = 30.0972 + 1e-13;
  MassProperties mass;
  mass.mass_kg = 7472.0;
  mass.cg_m = Eigen::Vector3d(1.0 / 3.0, 0.0, -0.2);
  mass.ixx_kgm2 = 4.5e4;
  mass.iyy_kgm2 = 30.0972 * 2.43 / 8.0027e-4;
  mass.izz_kgm2 = 1.2e5;
  mass.ixz_kgm2 = -1.5e3;
  m.mass = mass;
  m.terms[1].scale = 1.0 / 104.67;
  const std::string text = MappingToJson(m);
  const DerivativeSetMapping back = ParseDerivativeSetMappingJson(text, "r.json");
  ExpectSameMapping(back, m);
  EXPECT_EQ(back.source, "r.json");
  EXPECT_EQ(MappingToJson(back), text);
  // A mapping without conventions, condition or mass stays without them.
  DerivativeSetMapping bare = m;
  bare.conventions.reset();
  bare.mass.reset();
  bare.condition.clear();
  ExpectSameMapping(ParseDerivativeSetMappingJson(MappingToJson(bare), "b.json"), bare);
}

TEST(MappingJson, MalformedObjectsNameTheSource) {
  auto error = [](const std::string& text) -> std::string {
    try {
      ParseDerivativeSetMappingJson(text, "r.json");
    } catch (const InputError& e) {
      return e.what();
    }
    ADD_FAILURE() << "accepted " << text;
    return "";
  };
  EXPECT_NE(error("{").find("r.json: malformed"), std::string::npos);
  EXPECT_NE(error("[1]").find("r.json: derivative_set must be an object"), std::string::npos);
  nlohmann::json j =
      nlohmann::json::parse(MappingToJson(ParseDerivativeSetMappingText(kHfb320Mapping, "m")));
  j["conventions"]["angle_unit"] = "grad";
  EXPECT_NE(error(j.dump()).find("angle_unit is not"), std::string::npos);
  j = nlohmann::json::parse(MappingToJson(ParseDerivativeSetMappingText(kHfb320Mapping, "m")));
  j["terms"][0]["coefficient"] = "CQ";
  EXPECT_NE(error(j.dump()).find("unknown coefficient of 'CD0'"), std::string::npos);
  j["terms"][0].erase("parameter");
  EXPECT_NE(error(j.dump()).find("need parameter"), std::string::npos);
}

TEST(EstimateLink, TheShippedExampleResultCarriesItsMapping) {
  const std::string case_path = std::string(MLID_SOURCE_DIR) + "/examples/hfb320/estimate.toml";
  const CaseDefinition c = LoadCaseFile(case_path);
  ASSERT_TRUE(c.derivative_set.has_value());
  EXPECT_EQ(c.derivative_set_path,
            std::string(MLID_SOURCE_DIR) + "/examples/hfb320/hfb320_mapping.toml");
  // The shipped mapping is the one documented in docs/derivative-set.md § 3 (the test's).
  DerivativeSetMapping documented = ParseDerivativeSetMappingText(kHfb320Mapping, "m");
  EXPECT_EQ(c.derivative_set->conventions->reference_area_m2, 30.0972);
  EXPECT_EQ(c.derivative_set->conventions->chord_m, 2 * 1.215);
  EXPECT_EQ(c.derivative_set->conventions->reference_speed_mps, 104.67);
  ASSERT_EQ(c.derivative_set->terms.size(), documented.terms.size());
  for (size_t i = 0; i < documented.terms.size(); ++i) {
    EXPECT_EQ(c.derivative_set->terms[i].parameter, documented.terms[i].parameter);
    EXPECT_EQ(c.derivative_set->terms[i].derivative, documented.terms[i].derivative);
    EXPECT_EQ(c.derivative_set->terms[i].regressor, documented.terms[i].regressor);
    EXPECT_EQ(c.derivative_set->terms[i].scale, documented.terms[i].scale);
  }
  // As `mlid estimate` writes it: the provenance carries the mapping the case reader loaded.
  Provenance p;
  p.command = "mlid estimate examples/hfb320/estimate.toml --out r.json";
  p.case_file = case_path;
  p.derivative_set = c.derivative_set;
  p.derivative_set_path = c.derivative_set_path;
  const fs::path path = TestDir() / "carried_by_the_case.json";
  WriteResultJson(path.string(), Hfb320().summary, c.options, p);
  std::vector<std::string> warnings;
  const DerivativeSet set = LoadEstimateResult(path.string(), nullptr, {}, &warnings);
  EXPECT_TRUE(warnings.empty());
  EXPECT_EQ(set.conventions.rate_normalization, RateNormalization::kReferenceSpeed);
  int checked = 0;
  for (const ParameterMapping& t : c.derivative_set->terms) {
    const AeroTerm* term = set.FindTerm(t.derivative);
    ASSERT_NE(term, nullptr) << t.derivative;
    EXPECT_EQ(term->value.at(0), t.scale * Estimate(t.parameter).value) << t.derivative;
    EXPECT_EQ(term->sigma.at(0), std::abs(t.scale) * Estimate(t.parameter).cramer_rao_sigma)
        << t.derivative;
    ++checked;
  }
  EXPECT_EQ(checked, 11);
  // The same set as with the mapping file given explicitly.
  const DerivativeSet explicit_set = LoadEstimateResult(Hfb320().path, &*c.derivative_set);
  for (const ParameterMapping& t : c.derivative_set->terms) {
    EXPECT_EQ(explicit_set.FindTerm(t.derivative)->value.at(0),
              set.FindTerm(t.derivative)->value.at(0));
  }
}

}  // namespace
}  // namespace mlid::aircraft
