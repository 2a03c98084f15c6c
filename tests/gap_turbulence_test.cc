// SPDX-License-Identifier: Apache-2.0
// The gap diagnosis on turbulent records (docs/gap.md, "Turbulence"): the "airplane" flies
// the Navion's 3-2-1-1 records through Dryden turbulence, with or without an effect, and the
// simulator (the same model in still air, no effect) must find the turbulence as the noise
// model, accept nothing in the null case, and still attribute a withheld effect.
#define MLID_GAP_TEST_NAME "gap_turbulence_test"
#include <cmath>
#include <functional>
#include <iostream>
#include <sstream>

#include "gap_test_support.h"

namespace mlid {
namespace {

// Three turbulent 12 s, 25 Hz records (WriteRecordsAndCase's inputs plus Dryden gusts of
// intensity σ on every axis), the simulator case that reads them (still air) and the truth
// case (the same flight file with [turbulence]: its model reads the gusts ug vg wg).
struct Turbulent {
  CaseDefinition simulator, truth;
};

Turbulent TurbulentRecords(const std::string& dir, double sigma, std::uint64_t seed) {
  std::filesystem::create_directories(dir);
  const double amplitude[3] = {0.02, -0.025, 0.03};
  const double pulse[3] = {0.6, 0.5, 0.4};
  std::string records;
  for (int r = 0; r < 3; ++r) {
    aircraft::FlightCase flight = aircraft::LoadFlightCase(kDir + "/flight_3211.toml");
    flight.noise.clear();
    flight.sample_time_s = 0.04;
    flight.duration_s = 12.0;
    for (auto& [name, signal] : flight.signals) {
      if (name != "de") continue;
      signal.amplitude = amplitude[r];
      signal.pulse_s = pulse[r];
    }
    aircraft::DrydenOptions d;
    d.sigma_u_mps = d.sigma_v_mps = d.sigma_w_mps = sigma;
    d.seed = seed * 10 + static_cast<std::uint64_t>(r);
    flight.turbulence = d;
    flight.model_options.gust_inputs = true;
    const aircraft::FlightCaseResult result = aircraft::SimulateFlightCase(flight);
    const std::string file = "airplane_" + std::to_string(r) + ".csv";
    WriteCsvRecord(result.record, dir + "/" + file);
    records += "[[records]]\nfile = \"" + file + "\"\ninitial_state = \"measured\"\n";
  }
  // The truth's flight file: flight_3211.toml with its set's path made absolute and a
  // [turbulence] table, so that the case's model takes the gust inputs.
  std::ifstream in(kDir + "/flight_3211.toml");
  std::stringstream text;
  text << in.rdbuf();
  std::string flight = text.str();
  const std::string aero = "aero = \"navion.toml\"";
  flight.replace(flight.find(aero), aero.size(), "aero = \"" + kDir + "/navion.toml\"");
  std::ofstream(dir + "/flight_turbulent.toml")
      << flight << "\n[turbulence]\nsigma_u_mps = " << sigma << "\n";
  auto write_case = [&](const std::string& name, const std::string& flight_file) {
    const std::string path = dir + "/" + name;
    std::ofstream out(path);
    out << "[case]\nname = \"Navion " << name << "\"\n[aircraft]\nflight = \"" << flight_file
        << "\"\nreduction = \"longitudinal\"\n"
        << "outputs = [\"V\", \"alpha\", \"q\", \"theta\", \"ax\", \"az\"]\n"
        << "estimate = [\"CD0\", \"CLalpha\", \"Cmalpha\", \"Cmq\", \"Cmde\"]\n"
        << records;
    return path;
  };
  Turbulent t;
  t.simulator = LoadCaseFile(write_case("simulator.toml", kDir + "/flight_3211.toml"));
  t.truth = LoadCaseFile(write_case("truth.toml", dir + "/flight_turbulent.toml"));
  return t;
}

// The simulator case with its records replaced by what `truth` (the truth case's model,
// possibly wrapped, with `theta`) flies through the gusts, plus seeded noise.
CaseDefinition TurbulentAirplane(const Turbulent& t, const Model& truth, const ParameterSet& theta,
                                 std::uint64_t seed, bool control_effects, int substeps = 1) {
  return FlownBy(t.simulator, t.truth.segments, truth, theta, seed, control_effects, substeps);
}

std::string Dir(const std::string& name) {
  return testing::TempDir() + "/" MLID_GAP_TEST_NAME "_" + name;
}

TEST(GapTurbulence, NullCaseInTurbulenceFindsTheTurbulenceAndAcceptsNoEffect) {
  const Turbulent t = TurbulentRecords(Dir("null"), 1.0, 3);
  const CaseDefinition airplane =
      TurbulentAirplane(t, *t.truth.estimation_model, t.truth.parameters, 31, false);
  const GapSummary g = DiagnoseGap(airplane, kRoles);
  std::cout << g.BriefReport();
  ASSERT_TRUE(g.turbulent()) << "the turbulence was not found";
  const GapCandidate& k = *g.turbulence;
  EXPECT_EQ(k.effect, "turbulence");
  EXPECT_LT(k.delta_bic, -100.0);
  EXPECT_TRUE(g.accepted.empty()) << g.candidates[static_cast<size_t>(g.accepted[0])].effect;
  EXPECT_EQ(g.verdict, "none");
  // Before: the still-air simulator misses the gust response by far more than the noise;
  // after: the filter's innovations are at their predicted spread.
  EXPECT_GT(g.gap_before, 10.0 * g.gap_limit);
  EXPECT_LT(g.gap_after, g.gap_limit);
  const std::string json = GapJson(g);
  EXPECT_NE(json.find("\"noise_model\": \"filter-error\""), std::string::npos);
}

// The turbulent path with a small catalogue (the sanitizer build runs this one): the
// noise model accepted, the bias candidates fitted by the filter with a proof score, and
// the process noise written out.
TEST(GapTurbulence, ASmallCatalogueOnTurbulentRecordsIsFittedByTheFilter) {
  const Turbulent t = TurbulentRecords(Dir("small"), 1.0, 3);
  const CaseDefinition airplane =
      TurbulentAirplane(t, *t.truth.estimation_model, t.truth.parameters, 31, false);
  GapOptions options;
  options.time_delay = options.actuator_lag = options.rate_limit = false;
  options.deadzone = options.control_shaping = options.sensor_scale = false;
  options.sensor_delay = options.sensor_position = options.downwash_lag = false;
  options.derivative = false;
  options.max_effects = 1;
  const GapSummary g = DiagnoseGap(airplane, kRoles, options);
  ASSERT_TRUE(g.turbulent());
  ASSERT_EQ(g.candidates.size(), 6u);  // one bias per output
  for (const GapCandidate& k : g.candidates) {
    EXPECT_EQ(k.effect, "sensor_bias");
    EXPECT_TRUE(std::isfinite(k.proof_score)) << k.target << " " << k.message;
  }
  EXPECT_TRUE(g.accepted.empty());
  EXPECT_EQ(g.verdict, "none");
  ASSERT_EQ(g.process_noise.size(), 2u);  // the flow states the records measure
  EXPECT_EQ(g.process_noise[0].name, "V");
  EXPECT_EQ(g.process_noise[1].name, "alpha");
  EXPECT_GT(g.process_noise[1].value, 0.0);
  const std::vector<std::string> files = WriteCorrectedSimulator(g, Dir("small") + "/corrected");
  std::ifstream in(files.back());
  std::stringstream text;
  text << in.rdbuf();
  EXPECT_NE(text.str().find("[process_noise]\nV = { value = "), std::string::npos) << text.str();
}

TEST(GapTurbulence, StillAirRecordsAreNotTurbulent) {
  const CaseDefinition& sim = Simulator();
  const CaseDefinition airplane = Airplane(*sim.estimation_model, sim.parameters, 7, false);
  const GapSummary g = DiagnoseGap(airplane, kRoles);
  ASSERT_TRUE(g.turbulence.has_value());  // tried, and
  EXPECT_EQ(g.turbulence->effect, "turbulence");
  EXPECT_FALSE(g.turbulent());  // not accepted
  EXPECT_EQ(g.verdict, "none");
}

// The withheld-effect family in turbulence (docs/gap.md, "Turbulence"): each member's
// airplane flies its effect through the same Dryden field of σ = 1 m/s; required: the
// turbulence found every time, and the effect ranked first among the simulator's terms,
// accepted and measured (within 2 σ, or 5 % where σ is smaller) in at least 80 %.
struct Member {
  std::string effect, target, parameter;
  double truth = 0.0;
  std::function<CaseDefinition(const Turbulent&, std::uint64_t)> airplane;
};

Member Control(const std::string& effect, aircraft::ControlEffect::Kind kind,
               const std::string& parameter, double value) {
  Member m{effect, "de", "de." + parameter, value, {}};
  m.airplane = [=](const Turbulent& t, std::uint64_t seed) {
    aircraft::ControlEffect e;
    e.kind = kind;
    e.input = "de";
    if (kind == aircraft::ControlEffect::Kind::kDeadzone) {
      double a = 0.0;  // the gap's own smoothing: a fiftieth of the identify excursion
      const auto& inputs = t.simulator.estimation_model->signature().inputs;
      const auto j = std::find(inputs.begin(), inputs.end(), "de") - inputs.begin();
      for (size_t s = 0; s < kRoles.size(); ++s) {
        if (kRoles[s] == GapRole::kIdentify) {
          a = std::max(a, t.simulator.segments[s].inputs.row(j).cwiseAbs().maxCoeff());
        }
      }
      e.smoothing = a / 50.0;
    }
    const auto truth = std::make_shared<aircraft::ControlEffectsModel>(
        t.truth.estimation_model, std::vector<aircraft::ControlEffect>{e});
    ParameterSet theta = t.truth.parameters;
    for (Parameter p : truth->EffectParameters()) {
      if (p.name == "de." + parameter) p.value = value;
      theta.Add(p);
    }
    const bool delay = kind == aircraft::ControlEffect::Kind::kTimeDelay;
    return TurbulentAirplane(t, *truth, theta, seed, true, delay ? 4 : 1);
  };
  return m;
}

Member Bias(const std::string& output, double value) {
  Member m{"sensor_bias", output, "", value, {}};
  const auto& outputs = Simulator().estimation_model->signature().outputs;
  InstrumentTerm term;
  term.kind = InstrumentTerm::Kind::kBias;
  term.output =
      static_cast<int>(std::find(outputs.begin(), outputs.end(), output) - outputs.begin());
  m.parameter =
      InstrumentedModel(Simulator().estimation_model, {term}).signature().parameters.back();
  m.airplane = [=](const Turbulent& t, std::uint64_t seed) {
    const InstrumentedModel truth(t.truth.estimation_model, {term});
    ParameterSet theta = t.truth.parameters;
    Parameter p;
    p.name = truth.signature().parameters.back();
    p.value = value;
    theta.Add(p);
    return TurbulentAirplane(t, truth, theta, seed, false);
  };
  return m;
}

Member Derivative(const std::string& name, double factor) {
  const ParameterSet& p = Simulator().parameters;
  Member m{"derivative", name, name, factor * p[p.IndexOrThrow(name)].value, {}};
  const double truth = m.truth;
  m.airplane = [=](const Turbulent& t, std::uint64_t seed) {
    ParameterSet theta = t.truth.parameters;
    theta.SetValue(name, truth);
    return TurbulentAirplane(t, *t.truth.estimation_model, theta, seed, false);
  };
  return m;
}

TEST(GapTurbulence, WithheldEffectsAreStillFoundInTurbulence) {
  using K = aircraft::ControlEffect::Kind;
  const std::vector<Member> family = {
      Control("time_delay", K::kTimeDelay, "time_delay", 0.1),
      Control("actuator_lag", K::kActuatorLag, "lag", 0.1),
      Control("deadzone", K::kDeadzone, "deadzone", 0.006),
      Bias("alpha", 0.005),
      Derivative("Cmq", 1.3),
  };
  const Turbulent t = TurbulentRecords(Dir("family"), 1.0, 5);
  int attributed = 0;
  std::ostringstream table;
  for (size_t m = 0; m < family.size(); ++m) {
    const Member& member = family[m];
    const GapSummary g = DiagnoseGap(member.airplane(t, 50 + m), kRoles);
    ASSERT_TRUE(g.turbulence.has_value());
    const GapCandidate& noise = *g.turbulence;  // step 0: the noise model
    EXPECT_TRUE(g.turbulent()) << member.effect << ": the turbulence was not accepted (ΔBIC "
                               << noise.delta_bic << ", proof G " << noise.proof_gap << ") "
                               << noise.message;
    std::string found = "-";
    double value = 0.0, sigma = 0.0;
    bool ok = false;
    if (!g.accepted.empty()) {
      const GapCandidate& k = g.candidates[static_cast<size_t>(g.accepted[0])];
      found = k.effect + " " + k.target;
      for (const GapParameter& p : k.parameters) {
        if (p.name == member.parameter) value = p.value, sigma = p.std_dev;
      }
      const double allowed = std::max(2.0 * sigma, 0.05 * std::abs(member.truth));
      ok = k.effect == member.effect && k.target == member.target &&
           std::abs(value - member.truth) <= allowed;
    }
    attributed += ok ? 1 : 0;
    char row[300];
    std::snprintf(row, sizeof row, "| %s | %s | %.4g | %s | %.5g ± %.2g | %.3g → %.3g | %s |%s\n",
                  member.effect.c_str(), member.target.c_str(), member.truth, found.c_str(), value,
                  sigma, g.gap_before, g.gap_after, g.verdict.c_str(), ok ? "" : " *");
    table << row;
  }
  std::cout << table.str();
  EXPECT_GE(attributed, 4) << "attributed " << attributed << " of " << family.size() << "\n"
                           << table.str();
}

}  // namespace
}  // namespace mlid
