// SPDX-License-Identifier: Apache-2.0
// mlid gap on one case of the withheld-effect family (docs/gap.md): eight 12 s, 25 Hz
// elevator 3-2-1-1 manoeuvres of the Navion (six identify, two proof) flown with a 0.1 s
// elevator delay plus noise, diagnosed with the full catalogue (32 candidates at step 1),
// at 1 and 2 threads. Results in docs/performance.md.
#include <benchmark/benchmark.h>

#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "mlid/aircraft/control_effects.h"
#include "mlid/aircraft/flight_case.h"
#include "mlid/case_file.h"
#include "mlid/gap.h"
#include "mlid/io/record_writer.h"
#include "mlid/output_error.h"

namespace {

const std::string kDir = std::string(MLID_SOURCE_DIR) + "/examples/aircraft";

double NoiseStd(const std::string& output) {
  if (output == "V") return 0.1;
  if (output == "ax") return 0.02;
  if (output == "az") return 0.05;
  return 0.001;
}

// The simulator case on eight clean records, and the airplane's noisy records of the same
// manoeuvres flown with the delay.
struct Case {
  mlid::CaseDefinition airplane;
  std::vector<mlid::GapRole> roles;
};

const Case& TheCase() {
  static const Case c = [] {
    const std::string dir = std::filesystem::temp_directory_path().string() + "/mlid_gap_benchmark";
    std::filesystem::create_directories(dir);
    std::string records;
    for (int r = 0; r < 8; ++r) {
      mlid::aircraft::FlightCase flight =
          mlid::aircraft::LoadFlightCase(kDir + "/flight_3211.toml");
      flight.noise.clear();
      flight.sample_time_s = 0.04;
      flight.duration_s = 12.0;
      for (auto& [name, signal] : flight.signals) {
        if (name != "de") continue;
        signal.amplitude = (r % 2 ? -1.0 : 1.0) * (0.015 + 0.003 * r);
        signal.pulse_s = 0.35 + 0.05 * r;
      }
      const std::string file = "record_" + std::to_string(r) + ".csv";
      mlid::WriteCsvRecord(mlid::aircraft::SimulateFlightCase(flight).record, dir + "/" + file);
      records += "[[records]]\nfile = \"" + file + "\"\ninitial_state = \"measured\"\n";
    }
    std::ofstream out(dir + "/simulator.toml");
    out << "[case]\nname = \"Navion simulator, eight manoeuvres\"\n[aircraft]\nflight = \"" << kDir
        << "/flight_3211.toml\"\nreduction = \"longitudinal\"\n"
        << "outputs = [\"V\", \"alpha\", \"q\", \"theta\", \"ax\", \"az\"]\n"
        << "estimate = [\"CD0\", \"CLalpha\", \"Cmalpha\", \"Cmq\", \"Cmde\"]\n"
        << records;
    out.close();
    Case k;
    k.airplane = mlid::LoadCaseFile(dir + "/simulator.toml");
    mlid::aircraft::ControlEffect delay;
    delay.kind = mlid::aircraft::ControlEffect::Kind::kTimeDelay;
    delay.input = "de";
    const mlid::aircraft::ControlEffectsModel truth(k.airplane.estimation_model, {delay});
    mlid::ParameterSet theta = k.airplane.parameters;
    for (mlid::Parameter p : truth.EffectParameters()) {
      p.value = 0.1;
      theta.Add(p);
    }
    std::vector<mlid::Segment> flown = k.airplane.segments;
    for (mlid::Segment& s : flown) {
      s.initial_state = truth.InitialState(s.initial_state, s.inputs.col(0), theta.values());
      s.initial_state_free.assign(static_cast<size_t>(truth.num_states()), false);
    }
    const mlid::EstimationSummary p = mlid::PredictOutputError(truth, theta, flown);
    std::mt19937_64 rng(42);
    std::normal_distribution<double> noise(0.0, 1.0);
    const auto& outputs = truth.signature().outputs;
    for (size_t s = 0; s < flown.size(); ++s) {
      Eigen::MatrixXd z = p.model_outputs[s];
      for (int j = 0; j < z.cols(); ++j) {
        for (int i = 0; i < z.rows(); ++i) z(i, j) += NoiseStd(outputs[i]) * noise(rng);
      }
      k.airplane.segments[s].measurements = z;
      k.roles.push_back(s < 6 ? mlid::GapRole::kIdentify : mlid::GapRole::kProof);
    }
    return k;
  }();
  return c;
}

void BM_GapFullCatalogueEightManoeuvres(benchmark::State& state) {
  const Case& c = TheCase();
  mlid::GapOptions options;
  options.threads = static_cast<int>(state.range(0));
  std::string verdict;
  for (auto _ : state) {
    const mlid::GapSummary g = mlid::DiagnoseGap(c.airplane, c.roles, options);
    verdict = g.verdict + " (" + g.candidates.front().effect + " " + g.candidates.front().target +
              ", " + std::to_string(g.candidates.size()) + " fits)";
    benchmark::DoNotOptimize(g.gap_after);
  }
  state.SetLabel(verdict);
}
BENCHMARK(BM_GapFullCatalogueEightManoeuvres)
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kSecond)
    ->Iterations(1)
    ->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
