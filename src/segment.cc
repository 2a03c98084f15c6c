// SPDX-License-Identifier: Apache-2.0
#include "mlid/segment.h"

#include <cmath>
#include <sstream>

#include "mlid/channel_screening.h"
#include "mlid/error.h"
#include "mlid/units.h"

namespace mlid {
namespace {

// `what_now` says how the non-finite sample could be handled, for the message; empty:
// non-finite samples are kept (and deleted by the caller).
void FillRow(const Record& record, const std::string& channel, const std::string& role,
             const std::string& unit, const std::string& what_now, Eigen::MatrixXd* matrix, int row,
             std::vector<std::string>* warnings) {
  std::string warning;
  const Eigen::VectorXd v = ChannelInModelUnit(record, channel, unit, role, &warning);
  if (!warning.empty()) warnings->push_back(warning);
  for (int k = 0; k < v.size() && !what_now.empty(); ++k) {
    if (!std::isfinite(v[k])) {
      std::ostringstream m;
      m << record.source() << ": channel '" << channel << "' (" << role
        << ") holds a non-finite value at sample " << k + 1 << " (t = " << record.time_s()[k]
        << " s); " << what_now;
      throw InputError(m.str());
    }
  }
  matrix->row(row) = v.transpose();
}

constexpr const char* kInputNotFinite =
    "an input drives the model at every sample and cannot be deleted: repair the record or "
    "leave the sample out of the window (first_sample, num_samples)";
constexpr const char* kOutputNotFinite =
    "to delete missing output samples instead, set missing_samples = \"delete\" in the case "
    "file's [[records]] entry (SegmentOptions::missing_output_samples = kDelete)";

}  // namespace

Eigen::VectorXd ChannelInModelUnit(const Record& record, const std::string& channel,
                                   const std::string& unit, const std::string& role,
                                   std::string* warning) {
  const Channel& c = record.channel(channel);  // throws naming the channel
  if (unit.empty()) return c.values;
  const UnitConversion model = UnitOrThrow(unit, "the model's " + role);
  const bool labelled = !c.source_unit.empty() || (!c.si_unit.empty() && c.si_unit != "1");
  if (!labelled) {
    if (model.si_unit != "1") {
      *warning = record.source() + ": channel '" + channel + "' has no unit; its numbers are " +
                 "taken to be in the unit of the model's " + role + " (" + unit + ")";
    }
    return c.values;
  }
  const std::string si = c.si_unit.empty() ? std::string("1") : c.si_unit;
  if (si != model.si_unit) {
    const std::string written = c.source_unit.empty() ? si : c.source_unit;
    throw InputError(record.source() + ": channel '" + channel + "' is in " + written +
                     ", but the model's " + role + " is " + DescribeDimension(model.si_unit) +
                     " (" + unit + ")");
  }
  if (model.scale == 1.0 && model.offset == 0.0) return c.values;
  return c.values.unaryExpr([&model](double v) { return model.FromSi(v); });
}

Segment MakeSegment(const Record& record, const ModelSignature& signature,
                    const std::vector<std::string>& input_channels,
                    const std::vector<std::string>& output_channels,
                    const Eigen::VectorXd& constants, const Eigen::VectorXd& initial_state,
                    const std::vector<bool>& initial_state_free,
                    const std::vector<std::string>& input_units,
                    const std::vector<std::string>& output_units, const SegmentOptions& options) {
  if (static_cast<int>(input_channels.size()) != signature.num_inputs()) {
    throw InputError(record.source() + ": " + std::to_string(input_channels.size()) +
                     " input channels given for a model with " +
                     std::to_string(signature.num_inputs()) + " inputs");
  }
  if (static_cast<int>(output_channels.size()) != signature.num_outputs()) {
    throw InputError(record.source() + ": " + std::to_string(output_channels.size()) +
                     " output channels given for a model with " +
                     std::to_string(signature.num_outputs()) + " outputs");
  }
  if (record.num_samples() < 2) {
    throw InputError(record.source() + ": a segment needs at least 2 samples, found " +
                     std::to_string(record.num_samples()));
  }
  Segment s;
  // The record's file name without its directory (and a ".mat" variable suffix kept):
  // labels such as x0[hfb320_1_10.asc].alpha stay readable.
  const std::string& source = record.source();
  const size_t slash = source.find_last_of('/');
  s.name = slash == std::string::npos ? source : source.substr(slash + 1);
  s.time_s = record.time_s();
  s.sample_time_s = record.sample_time_s();
  const auto axis = record.metadata().find("time_axis");
  if (axis != record.metadata().end()) {
    s.warnings.push_back("segment '" + s.name + "': time axis " + axis->second);
  }
  const int n = record.num_samples();
  s.inputs.resize(signature.num_inputs(), n);
  s.measurements.resize(signature.num_outputs(), n);
  auto unit = [](const std::vector<std::string>& units, int i) {
    return i < static_cast<int>(units.size()) ? units[i] : std::string();
  };
  for (int i = 0; i < signature.num_inputs(); ++i) {
    FillRow(record, input_channels[i], "input '" + signature.inputs[i] + "'", unit(input_units, i),
            kInputNotFinite, &s.inputs, i, &s.warnings);
  }
  const bool delete_missing = options.missing_output_samples == MissingOutputSamples::kDelete;
  for (int i = 0; i < signature.num_outputs(); ++i) {
    FillRow(record, output_channels[i], "output '" + signature.outputs[i] + "'",
            unit(output_units, i), delete_missing ? "" : kOutputNotFinite, &s.measurements, i,
            &s.warnings);
  }
  s.constants = constants;
  s.initial_state = initial_state;
  s.initial_state_free = initial_state_free;
  if (delete_missing && !s.measurements.allFinite()) {
    ChannelScreeningOptions only_missing;
    only_missing.detect_stuck = false;
    only_missing.detect_saturated = false;
    std::vector<SampleStretch> missing;
    for (int i = 0; i < signature.num_outputs(); ++i) {
      const std::vector<SampleStretch> found =
          ScreenChannel(s.measurements.row(i).transpose(), only_missing, {}, i);
      missing.insert(missing.end(), found.begin(), found.end());
    }
    ApplyDeletions(missing, output_channels, &s);
  }
  CheckSegment(s, signature);
  return s;
}

void CheckSegment(const Segment& s, const ModelSignature& signature) {
  const int n = s.num_samples();
  auto bad = [&](const std::string& what) {
    throw InputError("segment '" + s.name + "': " + what);
  };
  if (n < 2) bad("needs at least 2 samples, has " + std::to_string(n));
  if (!(s.sample_time_s > 0.0) || !std::isfinite(s.sample_time_s)) {
    bad("sample time must be positive, got " + std::to_string(s.sample_time_s));
  }
  if (s.inputs.rows() != signature.num_inputs() || s.inputs.cols() != n) {
    bad("inputs are " + std::to_string(s.inputs.rows()) + "x" + std::to_string(s.inputs.cols()) +
        ", expected " + std::to_string(signature.num_inputs()) + "x" + std::to_string(n));
  }
  if (s.measurements.rows() != signature.num_outputs() || s.measurements.cols() != n) {
    bad("measurements are " + std::to_string(s.measurements.rows()) + "x" +
        std::to_string(s.measurements.cols()) + ", expected " +
        std::to_string(signature.num_outputs()) + "x" + std::to_string(n));
  }
  if (s.constants.size() != signature.num_constants()) {
    bad(std::to_string(s.constants.size()) + " constants given, the model has " +
        std::to_string(signature.num_constants()));
  }
  if (s.initial_state.size() != signature.num_states()) {
    bad("initial state has " + std::to_string(s.initial_state.size()) +
        " elements, the model has " + std::to_string(signature.num_states()) + " states");
  }
  if (!s.initial_state_free.empty() &&
      static_cast<int>(s.initial_state_free.size()) != signature.num_states()) {
    bad("initial_state_free has " + std::to_string(s.initial_state_free.size()) + " flags for " +
        std::to_string(signature.num_states()) + " states");
  }
  if (!s.initial_state.allFinite()) bad("initial state is not finite");
  if (!s.constants.allFinite()) bad("a constant is not finite");
  if (!s.inputs.allFinite()) bad("an input sample is not finite");
  if (!s.measurements.allFinite()) bad("a measured sample is not finite");
  if (s.output_used.size() != 0) {
    if (s.output_used.rows() != s.measurements.rows() || s.output_used.cols() != n) {
      bad("output_used is " + std::to_string(s.output_used.rows()) + "x" +
          std::to_string(s.output_used.cols()) + ", expected " +
          std::to_string(s.measurements.rows()) + "x" + std::to_string(n) + " (or empty)");
    }
    for (int k = 0; k < n; ++k) {
      for (int o = 0; o < s.output_used.rows(); ++o) {
        const double u = s.output_used(o, k);
        if (u != 0.0 && u != 1.0) {
          bad("output_used(" + std::to_string(o) + ", " + std::to_string(k) + ") is " +
              std::to_string(u) + ", expected 0 or 1");
        }
        if (u == 0.0 && s.measurements(o, k) != 0.0) {
          bad("measurement " + std::to_string(o) + " at sample " + std::to_string(k + 1) +
              " is deleted but not 0");
        }
      }
    }
  }
}

}  // namespace mlid
