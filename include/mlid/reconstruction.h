// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_RECONSTRUCTION_H_
#define MLID_RECONSTRUCTION_H_

#include <map>
#include <string>
#include <vector>

#include "mlid/case_file.h"
#include "mlid/estimation.h"
#include "mlid/record.h"

namespace mlid {

// Flight-path reconstruction (the data-compatibility check of a flight record): a
// kinematic model driven by the accelerometers and rate gyros, with the biases of those
// sensors as parameters, is fitted by output error to the air-data and attitude
// sensors, whose bias, scale factor and time skew the case's `[instruments]` section
// adds (Jategaonkar 2015, ch. 10; Klein & Morelli 2006, ch. 10; Mulder et al. 1999).
// The shipped model is examples/models/kinematics.toml; the theory, the conventions and
// the measured figures are in docs/reconstruction.md. This room turns the estimate
// into a sensor-error report and a corrected record; the estimate itself is an
// ordinary EstimateOutputError of the case (output_error.h).

/// One estimated error of one sensor.
struct SensorError {
  enum class Kind {
    /// b of a measured input (an accelerometer or a rate gyro): the model integrates
    /// u_measured − b, so the sensor reads the truth plus b [input unit].
    kInputBias,
    /// b of a measured output (`[instruments]` bias) [output unit].
    kOutputBias,
    /// s of a measured output (`[instruments]` scale): z = (1 + s) y + b [-].
    kScale,
    /// τ of a measured output (`[instruments]` delay): z(t) = y(t − τ) [s].
    kDelay,
  };
  Kind kind = Kind::kInputBias;
  /// The model input (kInputBias) or output it belongs to, and its index there.
  std::string sensor;
  int index = -1;
  /// The parameter's label in the summary ("b_ax", "alpha.scale", "alpha.bias[run2]").
  std::string parameter;
  /// −1: one value for every segment; otherwise the 0-based segment of a per-segment
  /// bias (zero in the others), whose name is `segment_name`.
  int segment = -1;
  std::string segment_name;
  /// The estimate, its Cramér-Rao σ and its coloured-residual corrected σ (NaN when not
  /// reported: fixed, at a bound, undetermined, or not computed), in `unit`.
  double value = 0.0;
  double cramer_rao_sigma = 0.0;
  double corrected_sigma = 0.0;
  bool free = false;
  /// The parameter's unit as the summary gives it ("" when unknown; the delay's is "s"
  /// and the scale factor's "-").
  std::string unit;
};

/// "input bias", "bias", "scale" or "delay".
const char* ToString(SensorError::Kind kind);

/// Which parameters are the biases of the measured inputs.
struct ReconstructionOptions {
  /// The bias parameter of each model input, by input name. Inputs not listed take the
  /// parameter named `input_bias_prefix` + the input's name when the model has one
  /// (kinematics.toml: "b_ax" for input "ax"); an input without a bias is not corrected.
  std::map<std::string, std::string> input_bias_parameters;
  std::string input_bias_prefix = "b_";
};

/// The sensor errors of an output-error estimate of `c` (EstimateOutputError on
/// c.estimation_model, c.parameters, c.segments): the input biases in input order, then
/// the `[instruments]` terms in the order the case gives them. Throws InputError when the
/// summary does not belong to the case (its parameters are not the estimation model's)
/// or when an `input_bias_parameters` entry names an input or parameter the model lacks.
std::vector<SensorError> SensorErrors(const EstimationSummary& summary, const CaseDefinition& c,
                                      const ReconstructionOptions& options = {});

/// The sensor-error table: sensor, error, value, unit, Cramér-Rao σ, corrected σ and
/// |value|/σ, with "fixed" where the term was held; "no sensor errors" when empty.
std::string SensorErrorReport(const std::vector<SensorError>& errors);

/// The record of segment `segment` of `c` (c.records in segment order, windowed as the
/// case reads it) with the estimated sensor errors removed from the channels that feed
/// the model's inputs and outputs:
///
///   input i:   ū_i,k = u_i,k − b_i,                                              (1)
///   output i:  ȳ_i,k = (z_i(t_k + τ_i) − b_i,s) / (1 + s_i),                      (2)
///
/// in the model's units (converted from and back to SI), where z_i(t_k + τ_i) is the
/// measured history interpolated at t_k + τ_i by the Catmull-Rom cubic that output error
/// uses for the delay (the measurement shifted back by τ; held at the first or last sample
/// where t_k + τ_i leaves the record). Every other channel, the time axis and the metadata
/// are copied; metadata "corrected <channel>" says what was removed from each channel
/// (value ± σ) and "reconstruction" names the case. The channel of each model input and
/// output is the model file's (ModelDefinition::input_channels, output_channels); a
/// record whose channel does not hold the samples of its segment (a per-record
/// `channels` mapping in the case) is refused with an InputError naming record, channel
/// and quantity, as is a segment index out of range.
Record CorrectRecord(const EstimationSummary& summary, const CaseDefinition& c, int segment,
                     const ReconstructionOptions& options = {});

/// The records of every segment of `c` (CorrectRecord for each).
std::vector<Record> CorrectRecords(const EstimationSummary& summary, const CaseDefinition& c,
                                   const ReconstructionOptions& options = {});

}  // namespace mlid

#endif  // MLID_RECONSTRUCTION_H_
