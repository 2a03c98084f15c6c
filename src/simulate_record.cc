// SPDX-License-Identifier: Apache-2.0
// SimulateRecord: a simulation written as a record, with seeded measurement noise.
#include <cmath>
#include <random>
#include <set>

#include "mlid/error.h"
#include "mlid/simulation.h"

namespace mlid {

Record SimulateRecord(const Model& model, const Eigen::VectorXd& parameters, const Segment& segment,
                      const std::vector<std::string>& input_channels,
                      const std::vector<std::string>& output_channels,
                      const IntegratorOptions& integrator, const MeasurementNoise& noise,
                      bool with_states) {
  const ModelSignature& sig = model.signature();
  CheckSegment(segment, sig);
  std::set<std::string> names = {"time"};
  auto claim = [&](const std::string& n) {
    if (!names.insert(n).second) {
      throw InputError("simulate: channel name '" + n +
                       "' is used twice (an input and an output map to the same channel?)");
    }
  };
  for (const std::string& n : input_channels) claim(n);
  for (const std::string& n : output_channels) claim(n);
  if (noise.std_dev.size() != 0 && noise.std_dev.size() != sig.num_outputs()) {
    throw InputError("simulate: noise has " + std::to_string(noise.std_dev.size()) +
                     " standard deviations for " + std::to_string(sig.num_outputs()) + " outputs");
  }
  if (!(noise.time_constant_s >= 0.0)) {
    throw InputError("simulate: noise time constant must be >= 0");
  }
  Simulator simulator(model, integrator);
  Eigen::MatrixXd y, x;
  const SimulationStatus status =
      simulator.Simulate(segment, parameters, segment.initial_state, &y, nullptr, nullptr, &x);
  if (!status.ok) throw InputError("simulate: " + status.message);
  const int n = segment.num_samples();
  if (noise.std_dev.size() > 0) {
    std::mt19937_64 rng(noise.seed);
    std::normal_distribution<double> normal(0.0, 1.0);
    const double a = noise.time_constant_s > 0.0
                         ? std::exp(-segment.sample_time_s / noise.time_constant_s)
                         : 0.0;
    const double b = std::sqrt(1.0 - a * a);
    for (int i = 0; i < sig.num_outputs(); ++i) {
      double state = normal(rng);
      for (int k = 0; k < n; ++k) {
        if (k > 0) state = a * state + b * normal(rng);
        y(i, k) += noise.std_dev[i] * (a > 0.0 ? state : normal(rng));
      }
    }
  }
  Record record(segment.name);
  record.set_time_s(segment.time_s);
  for (int i = 0; i < sig.num_inputs(); ++i) {
    Channel c;
    c.name = input_channels[i];
    c.values = segment.inputs.row(i).transpose();
    record.AddChannel(c);
  }
  for (int i = 0; i < sig.num_outputs(); ++i) {
    Channel c;
    c.name = output_channels[i];
    c.values = y.row(i).transpose();
    record.AddChannel(c);
  }
  if (with_states) {
    for (int i = 0; i < sig.num_states(); ++i) {
      Channel c;
      c.name = "state:" + sig.states[i];
      c.values = x.row(i).transpose();
      record.AddChannel(c);
    }
  }
  return record;
}

}  // namespace mlid
