// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_SEGMENT_H_
#define MLID_SEGMENT_H_

#include <Eigen/Core>
#include <string>
#include <vector>

#include "mlid/model.h"
#include "mlid/record.h"

namespace mlid {

/// A stretch of one measured output that the estimators do not use (failed-channel
/// deletion): missing (NaN) samples, a stuck or saturated channel, wild points, or a
/// window the case file deletes.
struct DeletedSamples {
  /// The record's channel and the model output it feeds.
  std::string channel;
  int output = -1;
  /// "missing", "stuck", "saturated", "wild", "deleted by the case file" or "frozen state"
  /// (state deletion: the output of a state frozen to its measurement).
  std::string reason;
  /// Time of the first and the last deleted sample [s], and how many were deleted.
  double begin_s = 0.0;
  double end_s = 0.0;
  int samples = 0;
};

/// One manoeuvre as the estimators see it: a uniform time axis, the model's inputs
/// and the measured outputs on it, the segment's constants (mass, inertia, flight
/// condition) and its initial state. Several segments share the model parameters;
/// each keeps its own initial state (free or fixed per element) and constants.
///
/// Matrices hold one sample per column (column k is sample k), so the per-sample
/// loops read contiguous memory.
struct Segment {
  /// Name for reports ("hfb320_1_10.asc", "fAttasElv1.mat").
  std::string name;
  /// Sample interval Δt [s] (the mean of the time axis' steps).
  double sample_time_s = 0.0;
  /// Time of each sample [s], N entries.
  Eigen::VectorXd time_s;
  /// Inputs u_k in the model's units (SI unless the model declares others), nu × N.
  Eigen::MatrixXd inputs;
  /// Measured outputs z_k in the model's units (SI unless the model declares others),
  /// ny × N.
  Eigen::MatrixXd measurements;
  /// Per-segment constants c in the model's constant order, nc entries.
  Eigen::VectorXd constants;
  /// Initial state x(t_0), nx entries; the start value when free.
  Eigen::VectorXd initial_state;
  /// Which initial-state elements are estimated (nx entries; empty = all fixed).
  std::vector<bool> initial_state_free;
  /// What the record's way here did or lacked that a result must say (a regenerated
  /// time axis, a channel without a unit where the model declares one); the
  /// estimators' summaries report each among their warnings.
  std::vector<std::string> warnings;
  /// Which measured samples the estimators use: ny × N, 1 = used, 0 = deleted (the
  /// measurement there is then 0, never NaN). Empty: every sample is used.
  Eigen::MatrixXd output_used;
  /// The deleted stretches, for reports (each one's samples are 0 in output_used).
  std::vector<DeletedSamples> deleted;

  int num_samples() const { return static_cast<int>(time_s.size()); }
};

/// What MakeSegment does with a non-finite sample (NaN, ±inf) of a measured output.
enum class MissingOutputSamples {
  /// Throw InputError naming the record, channel, sample and time; the default.
  kError,
  /// Delete it: output_used 0, measurement 0, and a "missing" stretch in `deleted`
  /// (channel_screening.h, ApplyDeletions).
  kDelete,
};

/// How MakeSegment builds a segment.
struct SegmentOptions {
  /// Non-finite output samples: an error, or deleted ("missing"). A non-finite input
  /// sample is always an error: the inputs drive the model at every sample.
  MissingOutputSamples missing_output_samples = MissingOutputSamples::kError;
};

/// Builds a segment from a record: inputs and measurements are taken from the named
/// channels (one per model input / output, in the model's order). Throws InputError
/// naming the record and the channel when one is missing or an input holds a
/// non-finite value; a non-finite output sample is an error too unless
/// `options.missing_output_samples` is kDelete (the message says so), and is then
/// deleted. The initial state defaults to `initial_state`; constants to `constants`.
///
/// `input_units` and `output_units` (nu and ny entries, or empty) are the units the
/// model declares (ModelDefinition::input_units, output_units; "" for none): each
/// channel is converted to its unit with ChannelInModelUnit.
Segment MakeSegment(const Record& record, const ModelSignature& signature,
                    const std::vector<std::string>& input_channels,
                    const std::vector<std::string>& output_channels,
                    const Eigen::VectorXd& constants, const Eigen::VectorXd& initial_state,
                    const std::vector<bool>& initial_state_free,
                    const std::vector<std::string>& input_units = {},
                    const std::vector<std::string>& output_units = {},
                    const SegmentOptions& options = {});

/// The samples of a record's channel in the unit a model declares for it. `role` names
/// the model quantity for messages ("output 'alpha'"). With `unit` empty, or a channel
/// without a unit (its numbers are then taken to be in `unit`, and *warning says so when
/// `unit` is not dimensionless), the SI samples are returned as they are; otherwise they
/// are converted from SI to `unit` (UnitConversion::FromSi). Throws InputError
/// "flight.csv: channel 'alpha' is in m/s, but the model's output 'alpha' is an angle
/// (rad)" when the channel's dimension differs from the unit's, and for an unknown unit.
Eigen::VectorXd ChannelInModelUnit(const Record& record, const std::string& channel,
                                   const std::string& unit, const std::string& role,
                                   std::string* warning);

/// Checks a segment against a model's dimensions (and output_used: empty, or ny × N of
/// 0 and 1 with every deleted measurement 0); throws InputError naming the segment and
/// the mismatching quantity.
void CheckSegment(const Segment& segment, const ModelSignature& signature);

}  // namespace mlid

#endif  // MLID_SEGMENT_H_
