// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_FLIGHT_CASE_H_
#define MLID_AIRCRAFT_FLIGHT_CASE_H_

#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "mlid/aircraft/aircraft_model.h"
#include "mlid/aircraft/control_system.h"
#include "mlid/aircraft/trim.h"
#include "mlid/integrator.h"
#include "mlid/manoeuvre.h"
#include "mlid/record.h"

namespace mlid::aircraft {

/// Where the aerodynamics of a flight file come from.
enum class AeroSource {
  kDerivativeSet,  ///< a derivative-set TOML file (docs/derivative-set.md)
  kJsbsim,         ///< a JSBSim fdm_config file with an <aerodynamics> section
  kDaveMl,         ///< a DAVE-ML 2.0 file building the six coefficients
};
const char* ToString(AeroSource source);

/// A flight of the 6-DOF aircraft model, as `mlid simulate FLIGHT.toml` reads it from a
/// file with an [aircraft] table (docs/cli.md, "Flight files"). Everything in SI.
struct FlightCase {
  std::string path;
  std::string name;
  /// The aerodynamics file (resolved against the flight file's directory) and its kind.
  std::string aero_path;
  AeroSource aero_source = AeroSource::kDerivativeSet;
  /// The aero model loaded from aero_path (its input names are the aero inputs).
  std::shared_ptr<const AeroModel> aero;
  /// Mass (empty: the derivative set's), engine, instrument positions.
  AircraftModelOptions model_options;
  /// The trim to start from and the names of the controls trim moves.
  TrimTarget trim;
  TrimOptions trim_options;
  /// Per aero input or "throttle": a test input added to the trimmed value
  /// (InputSignal::trim is ignored: the trim supplies it).
  std::vector<std::pair<std::string, InputSignal>> signals;
  /// A named programme (manoeuvre.h) about the trim, when set; its channel names must
  /// be inputs of the model.
  std::optional<ProgrammeOptions> programme;
  /// Inputs of a recorded flight flown about the trim ([record_inputs]): the record
  /// (CSV, read when the flight file is loaded), and per aircraft input the record channel
  /// whose deviation from its first sample (or, with `record_inputs_absolute`, its value) is
  /// added to the trimmed input — how a simulator flies the airplane's recorded inputs. The
  /// channels are interpolated linearly onto the flight's time axis (time from the record's
  /// first sample) and held at their last value after the record ends.
  std::string record_inputs_path;
  std::shared_ptr<const Record> record_inputs_record;
  std::vector<std::pair<std::string, std::string>> record_inputs;
  bool record_inputs_absolute = false;
  /// An orthogonal optimised multisine (manoeuvre.h) on `multisine_inputs`, added to
  /// their trim from `multisine_start_s` for `multisine_cycles` periods, when set.
  std::optional<MultisineOptions> multisine;
  std::vector<std::string> multisine_inputs;
  double multisine_start_s = 1.0;
  double multisine_cycles = 1.0;
  /// Control-system layer per model input ([control.<input>], ControlChannelOptions keys):
  /// the test input about the trim (signal or programme, in pilot units) passes through
  /// the channel, u = u_trim + channel(u_test − u_trim); the trimmed surface itself is
  /// held (a trim tab), so surface_offset is not a key.
  std::vector<std::pair<std::string, ControlChannelOptions>> control;
  /// Dryden turbulence (gust inputs ug vg wg), when set; its airspeed is the trim's.
  std::optional<DrydenOptions> turbulence;
  /// Measurement noise σ per output name (SI); seed in `noise_seed`.
  std::vector<std::pair<std::string, double>> noise;
  std::uint64_t noise_seed = 1;
  double sample_time_s = 0.02;
  double duration_s = 10.0;
  IntegratorOptions integrator;
  bool write_states = false;
  /// Record to write (resolved), or "" (then --out is required).
  std::string output_path;
};

/// True when the TOML file at `path` has a top-level [aircraft] table (a flight file,
/// not a text-model simulation file). Throws InputError when it cannot be opened.
bool IsFlightCaseFile(const std::string& path);

/// Reads a flight file. Throws InputError "file:line:column: message" for a syntax error,
/// an unknown key (naming the allowed ones), a wrong type, NaN or an out-of-range value,
/// an input or output the model does not have; errors of the aerodynamics file carry its
/// own name and line.
FlightCase LoadFlightCase(const std::string& path);
FlightCase ParseFlightCase(const std::string& text, const std::string& source_name,
                           const std::string& base_directory);

/// What SimulateFlightCase returns.
struct FlightCaseResult {
  TrimSummary trim;
  Record record;
  /// One paragraph: the trim and the record (samples, channels).
  std::string BriefReport() const;
};

/// Trims the full aircraft model of the case, builds the input time histories (trim plus
/// signals or programme, gusts), flies SimulateFlight with the noise and returns the
/// record (channels named as the model's signature, SI units, metadata with the trim and
/// the seed). Throws InputError when the trim does not converge (with its report) or the
/// flight cannot be evaluated.
FlightCaseResult SimulateFlightCase(const FlightCase& flight);

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_FLIGHT_CASE_H_
