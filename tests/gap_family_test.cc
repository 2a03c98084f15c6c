// SPDX-License-Identifier: Apache-2.0
// The withheld-effect family of mlid gap (issue 13, docs/gap.md "The withheld-effect
// family"): "airplane" records flown by the Navion WITH one catalogue effect, two
// magnitudes each, plus seeded noise; the simulator is the same model WITHOUT it. The
// diagnosis is told nothing and never fits the proof record. Required over the family:
// the withheld effect ranked first and accepted in at least 90 % of the cases, its
// magnitude within 2 σ (or 5 % where σ is smaller) in at least 90 %, the proof gap shrunk
// by at least 80 % in every accepted case, and no effect accepted in the null cases.
#define MLID_GAP_TEST_NAME "gap_family_test"
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "gap_test_support.h"
#include "mlid/aircraft/control_effects.h"
#include "mlid/gap.h"
#include "mlid/instruments.h"

namespace mlid {
namespace {

using Kind = aircraft::ControlEffect::Kind;

// One member of the family: the effect, its magnitude, and how the airplane flies it.
struct Member {
  std::string effect, target;
  // The parameter of the withheld effect the diagnosis must recover, and its true value.
  std::string parameter;
  double truth = 0.0;
  std::function<CaseDefinition(std::uint64_t)> airplane;
};

// The largest |de| over the identify records (the control_shaping candidate's c_r).
double ElevatorAmplitude() {
  const CaseDefinition& sim = Simulator();
  const std::vector<std::string>& inputs = sim.estimation_model->signature().inputs;
  const auto j = std::find(inputs.begin(), inputs.end(), "de") - inputs.begin();
  double a = 0.0;
  for (size_t s = 0; s < kRoles.size(); ++s) {
    if (kRoles[s] == GapRole::kIdentify) {
      a = std::max(a, sim.segments[s].inputs.row(j).cwiseAbs().maxCoeff());
    }
  }
  return a;
}

Member Control(const std::string& effect, Kind kind, const std::string& parameter, double value,
               double lag = 0.0) {
  Member m;
  m.effect = effect;
  m.target = "de";
  m.parameter = "de." + parameter;
  m.truth = value;
  m.airplane = [=](std::uint64_t seed) {
    const CaseDefinition& sim = Simulator();
    aircraft::ControlEffect e;
    e.kind = kind;
    e.input = "de";
    if (kind == Kind::kShaping) e.reference = ElevatorAmplitude();
    if (kind == Kind::kDeadzone) e.smoothing = ElevatorAmplitude() / 50.0;
    auto truth = std::make_shared<aircraft::ControlEffectsModel>(
        sim.estimation_model, std::vector<aircraft::ControlEffect>{e});
    ParameterSet theta = sim.parameters;
    for (Parameter p : truth->EffectParameters()) {
      if (p.name == "de." + parameter) p.value = value;
      if (p.name == "de.lag" && lag > 0.0) p.value = lag;
      theta.Add(p);
    }
    return Airplane(*truth, theta, seed, true, kind == Kind::kTimeDelay ? 4 : 1);
  };
  return m;
}

Member Sensor(const std::string& effect, InstrumentTerm::Kind kind, const std::string& output,
              double value) {
  Member m;
  m.effect = effect;
  m.target = output;
  m.truth = value;
  const std::vector<std::string>& outputs = Simulator().estimation_model->signature().outputs;
  const int i =
      static_cast<int>(std::find(outputs.begin(), outputs.end(), output) - outputs.begin());
  InstrumentTerm t;
  t.kind = kind;
  t.output = i;
  m.parameter = InstrumentedModel(Simulator().estimation_model, {t}).signature().parameters.back();
  m.airplane = [=](std::uint64_t seed) {
    const CaseDefinition& sim = Simulator();
    const InstrumentedModel truth(sim.estimation_model, {t});
    ParameterSet theta = sim.parameters;
    Parameter p;
    p.name = truth.signature().parameters.back();
    p.value = value;
    theta.Add(p);
    return Airplane(truth, theta, seed, false);
  };
  return m;
}

// The airplane's derivative differs: `factor` times the simulator's, or `value` for a
// term the simulator holds at zero (`simulator_zero`: the downwash lag).
Member Derivative(const std::string& effect, const std::string& name, double factor,
                  bool simulator_zero = false) {
  Member m;
  m.effect = effect;
  m.target = name;
  m.parameter = name;
  const ParameterSet& p = Simulator().parameters;
  m.truth = factor * p[p.IndexOrThrow(name)].value;
  const double truth = m.truth;
  m.airplane = [=](std::uint64_t seed) {
    const CaseDefinition& sim = Simulator();
    ParameterSet theta = sim.parameters;
    theta.SetValue(name, truth);
    CaseDefinition c = Airplane(*sim.estimation_model, theta, seed, false);
    if (simulator_zero) c.parameters.SetValue(name, 0.0);
    return c;
  };
  return m;
}

std::vector<Member> Family() {
  using S = InstrumentTerm::Kind;
  return {
      Control("time_delay", Kind::kTimeDelay, "time_delay", 0.05),
      Control("time_delay", Kind::kTimeDelay, "time_delay", 0.12),
      Control("actuator_lag", Kind::kActuatorLag, "lag", 0.05),
      Control("actuator_lag", Kind::kActuatorLag, "lag", 0.12),
      Control("rate_limit", Kind::kRateLimitedLag, "rate_limit", 0.15, 0.03),
      Control("rate_limit", Kind::kRateLimitedLag, "rate_limit", 0.3, 0.03),
      Control("deadzone", Kind::kDeadzone, "deadzone", 0.003),
      Control("deadzone", Kind::kDeadzone, "deadzone", 0.006),
      Control("control_shaping", Kind::kShaping, "gearing_exponent", 1.5),
      Control("control_shaping", Kind::kShaping, "gearing_exponent", 2.0),
      Sensor("sensor_bias", S::kBias, "alpha", 0.005),
      Sensor("sensor_bias", S::kBias, "q", 0.003),
      Sensor("sensor_scale", S::kScale, "q", 0.1),
      Sensor("sensor_scale", S::kScale, "alpha", 0.3),
      Sensor("sensor_delay", S::kDelay, "q", 0.04),
      Sensor("sensor_delay", S::kDelay, "az", 0.08),
      Derivative("derivative", "Cmq", 1.3),
      Derivative("derivative", "Cmde", 0.8),
      Derivative("downwash_lag", "Cmalphadot", 1.0, true),
      Derivative("downwash_lag", "Cmalphadot", 2.0, true),
  };
}

TEST(GapFamily, EveryWithheldEffectIsFoundAndMeasured) {
  const std::vector<Member> family = Family();
  int first = 0, measured = 0, shrunk = 0;
  std::printf("%-16s %-10s %10s | %-16s %-10s %-8s %22s %9s %9s\n", "withheld", "target", "truth",
              "ranked first", "target", "accepted", "estimate", "G before", "G after");
  // MLID_GAP_MEMBER=i runs member i alone with the full report (a diagnosis aid).
  const char* only = std::getenv("MLID_GAP_MEMBER");
  for (size_t m = 0; m < family.size(); ++m) {
    if (only != nullptr && std::to_string(m) != only) continue;
    const Member& w = family[m];
    const GapSummary g = DiagnoseGap(w.airplane(1000 + m), kRoles);
    if (only != nullptr) std::printf("%s", g.FullReport().c_str());
    ASSERT_FALSE(g.candidates.empty());
    const GapCandidate& best = g.candidates.front();
    const bool right = best.effect == w.effect && best.target == w.target && best.accepted;
    double value = std::nan(""), sigma = std::nan("");
    for (const GapParameter& p : best.parameters) {
      if (p.name == w.parameter) value = p.value, sigma = p.std_dev;
    }
    const bool close =
        right && std::abs(value - w.truth) <= std::max(2.0 * sigma, 0.05 * std::abs(w.truth));
    const bool shrinks = right && g.gap_after <= 0.2 * g.gap_before;
    first += right;
    measured += close;
    shrunk += shrinks;
    std::printf("%-16s %-10s %10.4g | %-16s %-10s %-8s %11.5g ± %8.2g %9.3f %9.3f %s\n",
                w.effect.c_str(), w.target.c_str(), w.truth, best.effect.c_str(),
                best.target.c_str(), best.accepted ? "yes" : "no", value, sigma, g.gap_before,
                g.gap_after, g.verdict.c_str());
    EXPECT_TRUE(g.gap_significant) << w.effect << " " << w.target << ": the effect is too small";
  }
  if (only != nullptr) return;
  const double n = static_cast<double>(family.size());
  std::printf(
      "ranked first and accepted %d/%zu, magnitude within 2σ or 5 %% %d/%zu, proof gap "
      "shrunk ≥ 80 %% %d/%zu\n",
      first, family.size(), measured, family.size(), shrunk, family.size());
  EXPECT_GE(first / n, 0.9);
  EXPECT_GE(measured / n, 0.9);
  EXPECT_EQ(shrunk, first) << "every correct attribution must shrink the proof gap by 80 %";
}

TEST(GapFamily, NullCasesAcceptNothing) {
  const CaseDefinition& sim = Simulator();
  for (std::uint64_t seed : {2001u, 2002u, 2003u}) {
    const GapSummary g =
        DiagnoseGap(Airplane(*sim.estimation_model, sim.parameters, seed, false), kRoles);
    std::printf("null seed %llu: verdict %s, G %.3f (limit %.3f), best %s %s ΔBIC %.1f\n",
                static_cast<unsigned long long>(seed), g.verdict.c_str(), g.gap_before, g.gap_limit,
                g.candidates.front().effect.c_str(), g.candidates.front().target.c_str(),
                g.candidates.front().delta_bic);
    EXPECT_EQ(g.verdict, "none") << "seed " << seed;
    EXPECT_TRUE(g.accepted.empty()) << "seed " << seed;
  }
}

}  // namespace
}  // namespace mlid
