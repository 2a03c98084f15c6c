// SPDX-License-Identifier: Apache-2.0
// A case file whose model is the linked aircraft model of a flight file ([aircraft],
// src/case_aircraft.cc): the Navion's longitudinal derivatives estimated from a record
// the full 6-DOF model flew, the reduction taking β, p, r, φ and h from the record.
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <cmath>
#include <fstream>
#include <string>

#include "mlid/aircraft/flight_case.h"
#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/io/record_writer.h"
#include "mlid/output_error.h"

namespace mlid {
namespace {

const std::string kExamples = std::string(MLID_SOURCE_DIR) + "/examples/aircraft/";

std::string FreshDirectory(const std::string& name) {
  const std::string dir = ::testing::TempDir() + "aircraft_case_" + name;
  mkdir(dir.c_str(), 0755);
  return dir;
}

// The Navion's elevator 3-2-1-1 (examples/aircraft/flight_3211.toml), written to `dir`.
std::string FlyTheNavion(const std::string& dir) {
  const aircraft::FlightCase flight = aircraft::LoadFlightCase(kExamples + "flight_3211.toml");
  const aircraft::FlightCaseResult flown = aircraft::SimulateFlightCase(flight);
  const std::string path = dir + "/navion_3211.csv";
  WriteCsvRecord(flown.record, path);
  return path;
}

std::string CaseText(const std::string& record, const std::string& extra) {
  return "[case]\nname = \"Navion longitudinal, the aircraft model\"\n\n[aircraft]\nflight = \"" +
         kExamples + "flight_3211.toml\"\nreduction = \"longitudinal\"\n" +
         "outputs = [\"V\", \"alpha\", \"q\", \"theta\", \"ax\", \"az\"]\n" + extra +
         "\n[[records]]\nfile = \"" + record +
         "\"\ninitial_state = \"measured\"\nestimate_initial_state = true\n";
}

TEST(AircraftCase, EstimatesTheLongitudinalDerivativesOfTheSetFromAFlownRecord) {
  const std::string dir = FreshDirectory("estimate");
  const std::string record = FlyTheNavion(dir);
  const CaseDefinition c = ParseCaseText(CaseText(record, ""), dir + "/case.toml", dir);
  const ModelSignature& sig = c.estimation_model->signature();
  // The reduction: states V alpha q theta, the frozen quantities as inputs.
  EXPECT_EQ(sig.states, (std::vector<std::string>{"V", "alpha", "q", "theta"}));
  for (const char* frozen : {"beta", "p", "r", "phi", "h"}) {
    EXPECT_GE(IndexOf(sig.inputs, frozen), 0) << frozen;
  }
  // Every constant term of CD, CL and Cm is free; the lateral ones are held.
  for (const Parameter& p : c.parameters.parameters()) {
    const bool longitudinal =
        p.name.rfind("CD", 0) == 0 || p.name.rfind("CL", 0) == 0 || p.name.rfind("Cm", 0) == 0;
    EXPECT_EQ(p.free, longitudinal) << p.name;
  }
  // The result links back: the identity mapping of the set's constant terms.
  ASSERT_TRUE(c.derivative_set.has_value());
  EXPECT_EQ(c.derivative_set->terms.size(), static_cast<size_t>(sig.num_parameters()));
  // Start 20 % off the set's values; the estimates come back to them.
  ParameterSet start = c.parameters;
  for (int j = 0; j < start.size(); ++j) {
    if (start[j].free) start[j].value *= 1.2;
  }
  const EstimationSummary s =
      EstimateOutputError(*c.estimation_model, start, c.segments, c.options);
  ASSERT_TRUE(s.converged()) << s.message;
  int checked = 0;
  for (size_t j = 0; j < s.parameters.size(); ++j) {
    const ParameterEstimate& e = s.parameters[j];
    if (!e.free || !std::isfinite(e.cramer_rao_sigma)) continue;
    SCOPED_TRACE(e.name);
    EXPECT_LT(std::abs(e.value - c.parameters[j].value), 4.0 * e.cramer_rao_sigma);
    ++checked;
  }
  EXPECT_GE(checked, 6);
}

TEST(AircraftCase, TheTermsToEstimateCanBeNamed) {
  const std::string dir = FreshDirectory("named");
  const std::string record = FlyTheNavion(dir);
  const CaseDefinition c =
      ParseCaseText(CaseText(record, "estimate = [\"CLalpha\", \"Cmalpha\", \"Cmq\", \"Cmde\"]\n"),
                    dir + "/case.toml", dir);
  int free = 0;
  for (const Parameter& p : c.parameters.parameters()) free += p.free ? 1 : 0;
  EXPECT_EQ(free, 4);
}

TEST(AircraftCase, ErrorsNameTheKey) {
  const std::string dir = FreshDirectory("errors");
  const std::string record = dir + "/missing.csv";
  const auto message = [&](const std::string& text) {
    try {
      ParseCaseText(text, dir + "/case.toml", dir);
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message(CaseText(record, "estimate = [\"Cmalfa\"]\n"))
                .find("aircraft.estimate: 'Cmalfa' is not a constant term of the derivative set"),
            std::string::npos);
  EXPECT_NE(message(CaseText(record, "frozen_from = \"sideways\"\n"))
                .find("aircraft.frozen_from = \"sideways\" is not one of"),
            std::string::npos);
  EXPECT_NE(message(CaseText(record, "with_altitude = 1\n")).find("aircraft.with_altitude"),
            std::string::npos);
  EXPECT_NE(message(CaseText(record, "with_heading = true\n"))
                .find("aircraft.with_heading applies to reduction = \"lateral-directional\""),
            std::string::npos);
  const std::string both = "[case]\nmodel = \"m.toml\"\n[aircraft]\nflight = \"" + kExamples +
                           "flight_3211.toml\"\n[[records]]\nfile = \"x.csv\"\n";
  EXPECT_NE(message(both).find("[case] model and [aircraft] both name the model"),
            std::string::npos)
      << message(both);
}

}  // namespace
}  // namespace mlid
