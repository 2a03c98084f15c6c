// SPDX-License-Identifier: Apache-2.0
// Simulation speed of the 6-DOF aircraft model (aircraft_model.h) on the Navion derivative
// set of the tests: samples per second of a plain RK4 flight (one step per sample), of the
// same flight with the output sensitivities of five derivatives (the work of one
// output-error iteration on the longitudinal reduction), and the cost of one full Jacobian
// (A, B, C, D by chunked AD). Figures: docs/aircraft-model.md and docs/performance.md.
#include <benchmark/benchmark.h>

#include <memory>

#include "aircraft_test_sets.h"
#include "mlid/aircraft/aircraft_model.h"
#include "mlid/aircraft/trim.h"
#include "mlid/simulation.h"

namespace {

using mlid::aircraft::AircraftModel;
using mlid::aircraft::AircraftModelOptions;
using mlid::aircraft::AircraftReduction;
using mlid::aircraft::DerivativeSetModel;
using mlid::aircraft::testing::NavionSet;

struct Flight {
  std::unique_ptr<AircraftModel> model;
  mlid::Segment segment;
};

Flight MakeFlight(AircraftReduction reduction, int samples) {
  AircraftModelOptions options;
  options.engine.max_thrust_n = 3000.0;
  auto aero = std::make_shared<DerivativeSetModel>(NavionSet());
  const AircraftModel full(aero, options);
  mlid::aircraft::TrimTarget target;
  target.airspeed_mps = mlid::aircraft::testing::NavionFacts::kSpeedMps;
  const mlid::aircraft::TrimSummary trim = mlid::aircraft::Trim(full, target);
  options.reduction = reduction;
  options.reference_state = trim.state;
  Flight flight;
  flight.model = std::make_unique<AircraftModel>(aero, options);
  mlid::Segment& s = flight.segment;
  s.name = "benchmark";
  s.sample_time_s = 0.01;
  s.time_s = Eigen::VectorXd::LinSpaced(samples, 0.0, 0.01 * (samples - 1));
  s.inputs = trim.inputs.replicate(1, samples);
  for (int k = 0; k < samples; ++k) {
    const double t = s.time_s[k];
    s.inputs(0, k) += (t > 1.0 && t < 2.0) ? 0.02 : (t > 2.0 && t < 3.0 ? -0.02 : 0.0);
    s.inputs(1, k) += (t > 4.0 && t < 5.0) ? 0.03 : 0.0;
  }
  s.measurements = Eigen::MatrixXd::Zero(flight.model->num_outputs(), samples);
  s.initial_state = flight.model->ReduceState(trim.state);
  return flight;
}

void BM_FullModelSimulation(benchmark::State& state) {
  const int samples = 10000;
  const Flight flight = MakeFlight(AircraftReduction::kFull, samples);
  mlid::Simulator simulator(*flight.model, mlid::IntegratorOptions());
  const Eigen::VectorXd theta = flight.model->nominal_parameters();
  Eigen::MatrixXd y;
  for (auto _ : state) {
    const mlid::SimulationStatus status =
        simulator.Simulate(flight.segment, theta, flight.segment.initial_state, &y);
    if (!status.ok) state.SkipWithError(status.message.c_str());
    benchmark::DoNotOptimize(y.data());
  }
  state.counters["samples/s"] = benchmark::Counter(static_cast<double>(samples),
                                                   benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_FullModelSimulation)->Unit(benchmark::kMillisecond);

void BM_LongitudinalWithSensitivities(benchmark::State& state) {
  const int samples = 2000;
  const Flight flight = MakeFlight(AircraftReduction::kLongitudinal, samples);
  mlid::Simulator simulator(*flight.model, mlid::IntegratorOptions());
  const Eigen::VectorXd theta = flight.model->nominal_parameters();
  mlid::SensitivityPattern pattern;
  for (const char* name : {"CLalpha", "CLde", "Cmalpha", "Cmq", "Cmde"}) {
    pattern.parameters.push_back(mlid::IndexOf(flight.model->signature().parameters, name));
  }
  Eigen::MatrixXd y, sensitivities;
  for (auto _ : state) {
    const mlid::SimulationStatus status = simulator.Simulate(
        flight.segment, theta, flight.segment.initial_state, &y, &pattern, &sensitivities);
    if (!status.ok) state.SkipWithError(status.message.c_str());
    benchmark::DoNotOptimize(sensitivities.data());
  }
  state.counters["samples/s"] = benchmark::Counter(static_cast<double>(samples),
                                                   benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_LongitudinalWithSensitivities)->Unit(benchmark::kMillisecond);

void BM_FullModelJacobian(benchmark::State& state) {
  const Flight flight = MakeFlight(AircraftReduction::kFull, 2);
  const Eigen::VectorXd theta = flight.model->nominal_parameters();
  const Eigen::VectorXd u = flight.segment.inputs.col(0);
  for (auto _ : state) {
    mlid::aircraft::LinearModel linear =
        mlid::aircraft::Linearize(*flight.model, flight.segment.initial_state, u, theta);
    benchmark::DoNotOptimize(linear.a.data());
  }
}
BENCHMARK(BM_FullModelJacobian)->Unit(benchmark::kMicrosecond);

}  // namespace

BENCHMARK_MAIN();
