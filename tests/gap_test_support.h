// SPDX-License-Identifier: Apache-2.0
// The "airplane" and the simulator of the gap tests (gap_test.cc, gap_family_test.cc): three
// 12 s, 25 Hz elevator 3-2-1-1 records of the Navion of examples/aircraft/flight_3211.toml,
// the simulator case that reads them (longitudinal), and the same records flown by a model
// WITH an effect plus seeded measurement noise of flight_3211.toml's levels.
#ifndef MLID_TESTS_GAP_TEST_SUPPORT_H_
#define MLID_TESTS_GAP_TEST_SUPPORT_H_

#include <gtest/gtest.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "mlid/aircraft/control_effects.h"
#include "mlid/aircraft/flight_case.h"
#include "mlid/case_file.h"
#include "mlid/gap.h"
#include "mlid/instruments.h"
#include "mlid/io/record_writer.h"
#include "mlid/output_error.h"

// The scratch folder of the records, one per test program (they may run at once).
#ifndef MLID_GAP_TEST_NAME
#define MLID_GAP_TEST_NAME "gap_test"
#endif

namespace mlid {
namespace {

const std::string kDir = std::string(MLID_SOURCE_DIR) + "/examples/aircraft";

// Noise levels of flight_3211.toml's [noise], in the model's output order.
double NoiseStd(const std::string& output) {
  if (output == "V") return 0.1;
  if (output == "ax") return 0.02;
  if (output == "az") return 0.05;
  return 0.001;
}

// Three clean 12 s, 25 Hz elevator 3-2-1-1 records of different amplitude and pulse, and the
// simulator case that reads them (the flight file's derivative set, longitudinal).
std::string WriteRecordsAndCase(const std::string& dir) {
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
    const aircraft::FlightCaseResult result = aircraft::SimulateFlightCase(flight);
    const std::string file = "airplane_" + std::to_string(r) + ".csv";
    WriteCsvRecord(result.record, dir + "/" + file);
    records += "[[records]]\nfile = \"" + file + "\"\ninitial_state = \"measured\"\n";
  }
  const std::string path = dir + "/simulator.toml";
  std::ofstream out(path);
  out << "[case]\nname = \"Navion simulator\"\n[aircraft]\nflight = \"" << kDir
      << "/flight_3211.toml\"\nreduction = \"longitudinal\"\n"
      << "outputs = [\"V\", \"alpha\", \"q\", \"theta\", \"ax\", \"az\"]\n"
      << "estimate = [\"CD0\", \"CLalpha\", \"Cmalpha\", \"Cmq\", \"Cmde\"]\n"
      << records;
  return path;
}

const CaseDefinition& Simulator() {
  static const CaseDefinition c = [] {
    const std::string dir = testing::TempDir() + "/" MLID_GAP_TEST_NAME;
    std::filesystem::create_directories(dir);
    return LoadCaseFile(WriteRecordsAndCase(dir));
  }();
  return c;
}

// `c` with its records' measurements replaced by what `truth` (with `theta`) flies on
// `flown` (the same records, with any inputs the truth reads beside the case's), plus
// seeded white noise of NoiseStd. `control_effects`: `truth` is a ControlEffectsModel, whose
// states start in equilibrium with the first command. `substeps`: RK4 steps per sample for
// the flight (a Padé delay shorter than 1.5 sample intervals needs more than one to be
// integrated stably).
CaseDefinition FlownBy(CaseDefinition c, std::vector<Segment> flown, const Model& truth,
                       const ParameterSet& theta, std::uint64_t seed, bool control_effects,
                       int substeps = 1) {
  if (control_effects) {
    const auto& wrapped = dynamic_cast<const aircraft::ControlEffectsModel&>(truth);
    for (Segment& s : flown) {
      s.initial_state = wrapped.InitialState(s.initial_state, s.inputs.col(0), theta.values());
      s.initial_state_free.assign(static_cast<size_t>(truth.num_states()), false);
    }
  }
  OutputErrorOptions options;
  options.integrator.substeps = substeps;
  const EstimationSummary p = PredictOutputError(truth, theta, flown, options);
  EXPECT_EQ(p.model_outputs.size(), c.segments.size()) << p.message;
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> noise(0.0, 1.0);
  const std::vector<std::string>& outputs = truth.signature().outputs;
  for (size_t s = 0; s < c.segments.size() && s < p.model_outputs.size(); ++s) {
    Eigen::MatrixXd z = p.model_outputs[s];
    for (int k = 0; k < z.cols(); ++k) {
      for (int i = 0; i < z.rows(); ++i) z(i, k) += NoiseStd(outputs[i]) * noise(rng);
    }
    c.segments[s].measurements = z;
  }
  return c;
}

// The simulator case with its records replaced by what `truth` (with `theta`) flies from the
// same initial conditions, plus seeded noise.
CaseDefinition Airplane(const Model& truth, const ParameterSet& theta, std::uint64_t seed,
                        bool control_effects, int substeps = 1) {
  return FlownBy(Simulator(), Simulator().segments, truth, theta, seed, control_effects, substeps);
}

const std::vector<GapRole> kRoles = {GapRole::kIdentify, GapRole::kIdentify, GapRole::kProof};

}  // namespace
}  // namespace mlid

#endif  // MLID_TESTS_GAP_TEST_SUPPORT_H_
