// SPDX-License-Identifier: Apache-2.0
// The gap diagnosis on records that measure the control surface too (issue 13: "records
// give pilot commands and, where recorded, surface positions; the diagnosis works in both
// cases"; docs/gap.md "Records with surface channels"). The simulator case reads the
// elevator's position as the output "de_surface" (`[aircraft] surfaces = ["de"]`); the
// airplane's control-system effect then shows in that channel directly, beside the
// aircraft's response. Required as for the family without surface channels: the withheld
// effect ranked first and accepted, its magnitude within 2 σ (or 5 %), the proof gap shrunk
// by 80 %; an aerodynamic fault is still named as a derivative (the surface channel does
// not draw it to a control effect), and a null case accepts nothing.
#define MLID_GAP_TEST_NAME "gap_surface_test"
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "gap_test_support.h"
#include "mlid/aircraft/control_effects.h"
#include "mlid/error.h"
#include "mlid/gap.h"

namespace mlid {
namespace {

using Kind = aircraft::ControlEffect::Kind;

const CaseDefinition& SimulatorWithSurfaces() {
  static const CaseDefinition c = [] {
    const std::string dir = testing::TempDir() + "/" MLID_GAP_TEST_NAME "_surfaces";
    std::filesystem::create_directories(dir);
    return LoadCaseFile(WriteRecordsAndCase(dir, true));
  }();
  return c;
}

TEST(GapSurface, TheCaseReadsTheSurfaceAsAnOutputThatFollowsTheEffects) {
  const CaseDefinition& sim = SimulatorWithSurfaces();
  const std::vector<std::string>& outputs = sim.estimation_model->signature().outputs;
  const int i = IndexOf(outputs, "de_surface");
  ASSERT_GE(i, 0);
  const int j = IndexOf(sim.estimation_model->signature().inputs, "de");
  const Segment& s = sim.segments.front();
  // R given: the clean record's surface channel is its command, reproduced exactly.
  OutputErrorOptions given;
  given.noise = NoiseCovariance::kGiven;
  given.noise_covariance = Eigen::MatrixXd::Identity(static_cast<Eigen::Index>(outputs.size()),
                                                     static_cast<Eigen::Index>(outputs.size()));
  // Without effects the surface output is the command; with a 0.1 s lag it trails it.
  const EstimationSummary plain =
      PredictOutputError(*sim.estimation_model, sim.parameters, {s}, given);
  ASSERT_EQ(plain.model_outputs.size(), 1u) << plain.message;
  EXPECT_LT((plain.model_outputs[0].row(i) - s.inputs.row(j)).cwiseAbs().maxCoeff(), 1e-15);
  aircraft::ControlEffect e;
  e.kind = Kind::kActuatorLag;
  e.input = "de";
  const aircraft::ControlEffectsModel lagged(sim.estimation_model, {e});
  ParameterSet theta = sim.parameters;
  for (Parameter p : lagged.EffectParameters()) {
    p.value = 0.1;
    theta.Add(p);
  }
  Segment flown = s;
  flown.initial_state = lagged.InitialState(s.initial_state, s.inputs.col(0), theta.values());
  flown.initial_state_free.assign(static_cast<size_t>(lagged.num_states()), false);
  const EstimationSummary lag = PredictOutputError(lagged, theta, {flown}, given);
  ASSERT_EQ(lag.model_outputs.size(), 1u) << lag.message;
  // A first-order lag of 0.1 s: 63 % of a step after 0.1 s; the 3-2-1-1's first step
  // starts at sample k0 (the first that moves).
  int k0 = 1;
  while (k0 < s.num_samples() && s.inputs(j, k0) == s.inputs(j, 0)) ++k0;
  ASSERT_LT(k0 + 10, s.num_samples());
  const double step = s.inputs(j, k0 + 5) - s.inputs(j, 0);
  const double reached = lag.model_outputs[0](i, k0 + 2) - s.inputs(j, 0);
  EXPECT_GT(reached / step, 0.3);
  EXPECT_LT(reached / step, 0.9);
}

TEST(GapSurface, ErrorsNameTheKey) {
  const std::string dir = testing::TempDir() + "/" MLID_GAP_TEST_NAME "_errors";
  std::filesystem::create_directories(dir);
  const std::string path = WriteRecordsAndCase(dir, true);
  std::ifstream in(path);
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  for (const auto& [bad, message] : std::vector<std::pair<std::string, std::string>>{
           {"surfaces = [\"dee\"]", "aircraft.surfaces: 'dee' is not an input of the model"},
           {"surfaces = [\"de\", \"de\"]", "aircraft.surfaces: 'de' is listed twice"},
           {"surfaces = \"de\"", "aircraft.surfaces must be an array"}}) {
    std::string t = text;
    const auto at = t.find("surfaces = [\"de\"]");
    ASSERT_NE(at, std::string::npos);
    t.replace(at, std::string("surfaces = [\"de\"]").size(), bad);
    const std::string file = dir + "/bad.toml";
    std::ofstream(file) << t;
    try {
      LoadCaseFile(file);
      ADD_FAILURE() << bad << " was accepted";
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(message), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("bad.toml:"), std::string::npos) << e.what();
    }
  }
}

// The airplane: the simulator with the control effect `kind` on `de` (`parameter` at
// `value`), flown on the records with surface channels.
CaseDefinition WithControlEffect(Kind kind, const std::string& parameter, double value,
                                 std::uint64_t seed) {
  const CaseDefinition& sim = SimulatorWithSurfaces();
  aircraft::ControlEffect e;
  e.kind = kind;
  e.input = "de";
  if (kind == Kind::kDeadzone) {
    // The candidate's smoothing: 1/50 of the identify records' largest command.
    double amplitude = 0.0;
    const int j = IndexOf(sim.estimation_model->signature().inputs, "de");
    for (size_t s = 0; s < kRoles.size(); ++s) {
      if (kRoles[s] == GapRole::kIdentify) {
        amplitude = std::max(amplitude, sim.segments[s].inputs.row(j).cwiseAbs().maxCoeff());
      }
    }
    e.smoothing = amplitude / 50.0;
  }
  auto truth = std::make_shared<aircraft::ControlEffectsModel>(
      sim.estimation_model, std::vector<aircraft::ControlEffect>{e});
  ParameterSet theta = sim.parameters;
  for (Parameter p : truth->EffectParameters()) {
    if (p.name == "de." + parameter) p.value = value;
    theta.Add(p);
  }
  return FlownBy(sim, sim.segments, *truth, theta, seed, true, kind == Kind::kTimeDelay ? 4 : 1);
}

TEST(GapSurface, ControlEffectsAreFoundFromTheSurfaceChannel) {
  struct Case {
    std::string effect;
    Kind kind;
    std::string parameter;
    double truth;
  };
  const Case cases[] = {
      {"time_delay", Kind::kTimeDelay, "time_delay", 0.05},
      {"actuator_lag", Kind::kActuatorLag, "lag", 0.05},
      {"deadzone", Kind::kDeadzone, "deadzone", 0.003},
  };
  std::printf("%-14s %8s | %-14s %-8s %22s %9s %9s %10s\n", "withheld", "truth", "ranked first",
              "accepted", "estimate", "G before", "G after", "ΔBIC");
  std::uint64_t seed = 3100;
  for (const Case& w : cases) {
    const GapSummary g =
        DiagnoseGap(WithControlEffect(w.kind, w.parameter, w.truth, ++seed), kRoles);
    ASSERT_FALSE(g.candidates.empty());
    const GapCandidate& best = g.candidates.front();
    double value = std::nan(""), sigma = std::nan("");
    for (const GapParameter& p : best.parameters) {
      if (p.name == "de." + w.parameter) value = p.value, sigma = p.std_dev;
    }
    std::printf("%-14s %8.4g | %-14s %-8s %11.5g ± %8.2g %9.3f %9.3f %10.1f %s\n", w.effect.c_str(),
                w.truth, (best.effect + " " + best.target).c_str(), best.accepted ? "yes" : "no",
                value, sigma, g.gap_before, g.gap_after, best.delta_bic, g.verdict.c_str());
    EXPECT_EQ(best.effect, w.effect);
    EXPECT_EQ(best.target, "de");
    EXPECT_TRUE(best.accepted);
    EXPECT_EQ(g.verdict, "effect");
    EXPECT_LE(std::abs(value - w.truth), std::max(2.0 * sigma, 0.05 * w.truth))
        << w.effect << ": " << value << " ± " << sigma;
    EXPECT_LE(g.gap_after, 0.2 * g.gap_before);
    // The gap lives in the surface channel too: its proof cell is flagged before the fix
    // and not after it.
    for (size_t c = 0; c < g.proof_before.size() && c < g.proof_after.size(); ++c) {
      if (g.proof_before[c].output != "de_surface") continue;
      std::printf("  de_surface on %s: RMS/σ %.2f, r1 %.2f before; %.2f, %.2f after\n",
                  g.proof_before[c].segment.c_str(), g.proof_before[c].rms_over_noise,
                  g.proof_before[c].autocorrelation_lag1, g.proof_after[c].rms_over_noise,
                  g.proof_after[c].autocorrelation_lag1);
      EXPECT_TRUE(g.proof_before[c].flagged()) << w.effect;
      EXPECT_FALSE(g.proof_after[c].flagged()) << w.effect;
    }
  }
}

TEST(GapSurface, AnAerodynamicFaultIsStillADerivative) {
  const CaseDefinition& sim = SimulatorWithSurfaces();
  ParameterSet theta = sim.parameters;
  const double truth = 1.3 * theta[theta.IndexOrThrow("Cmq")].value;
  theta.SetValue("Cmq", truth);
  const GapSummary g =
      DiagnoseGap(FlownBy(sim, sim.segments, *sim.estimation_model, theta, 3201, false), kRoles);
  ASSERT_FALSE(g.candidates.empty());
  const GapCandidate& best = g.candidates.front();
  std::printf("Cmq ×1.3: ranked first %s %s, ΔBIC %.1f, verdict %s, G %.3f → %.3f\n",
              best.effect.c_str(), best.target.c_str(), best.delta_bic, g.verdict.c_str(),
              g.gap_before, g.gap_after);
  EXPECT_EQ(best.effect, "derivative");
  EXPECT_EQ(best.target, "Cmq");
  EXPECT_EQ(g.verdict, "derivative");
}

TEST(GapSurface, ANullCaseAcceptsNothing) {
  const CaseDefinition& sim = SimulatorWithSurfaces();
  const GapSummary g = DiagnoseGap(
      FlownBy(sim, sim.segments, *sim.estimation_model, sim.parameters, 3301, false), kRoles);
  ASSERT_FALSE(g.candidates.empty());
  std::printf("null: best %s %s ΔBIC %.1f, verdict %s, G %.3f\n",
              g.candidates.front().effect.c_str(), g.candidates.front().target.c_str(),
              g.candidates.front().delta_bic, g.verdict.c_str(), g.gap_before);
  EXPECT_TRUE(g.accepted.empty());
  EXPECT_EQ(g.verdict, "none");
}

}  // namespace
}  // namespace mlid
