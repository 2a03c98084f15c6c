// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_SIMULATION_CASE_H_
#define MLID_SIMULATION_CASE_H_

#include <Eigen/Core>
#include <string>
#include <vector>

#include "mlid/integrator.h"
#include "mlid/manoeuvre.h"
#include "mlid/model_file.h"
#include "mlid/record.h"
#include "mlid/segment.h"
#include "mlid/simulation.h"

namespace mlid {

/// A synthetic-manoeuvre simulation file (format: docs/cli.md, "mlid simulate"):
/// a model, its true parameters, a time axis, an input signal per model input, and
/// measurement noise.
struct SimulationCase {
  std::string path;
  std::string name;
  /// Where the record is written (relative paths resolved against the file).
  std::string output_path;
  ModelDefinition model;
  /// The parameter values simulated with (the model's, with overrides).
  Eigen::VectorXd parameters;
  /// Time axis, inputs (from the signals), constants and initial state; the
  /// measurements are zero.
  Segment segment;
  /// The signal of each input.
  std::vector<InputSignal> signals;
  IntegratorOptions integrator;
  MeasurementNoise noise;
  bool write_states = false;
};

/// Reads a simulation file; throws InputError naming file, line and key for
/// unknown keys, unknown inputs, outputs or parameters and out-of-range values.
SimulationCase LoadSimulationCase(const std::string& path);

}  // namespace mlid

#endif  // MLID_SIMULATION_CASE_H_
