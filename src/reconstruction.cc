// SPDX-License-Identifier: Apache-2.0
#include "mlid/reconstruction.h"

#include <algorithm>
#include <cmath>
#include <iomanip>
#include <sstream>

#include "mlid/error.h"
#include "mlid/instruments.h"
#include "mlid/segment.h"
#include "mlid/units.h"

namespace mlid {
namespace {

int Find(const std::vector<std::string>& names, const std::string& name) {
  const auto at = std::find(names.begin(), names.end(), name);
  return at == names.end() ? -1 : static_cast<int>(at - names.begin());
}

// The records of the case in segment order (a split record gives several).
std::vector<const Record*> SegmentRecords(const CaseDefinition& c) {
  std::vector<const Record*> records;
  for (const CaseRecord& cr : c.records) {
    for (const Record& r : cr.records) records.push_back(&r);
  }
  if (records.size() != c.segments.size()) {
    throw InputError("case " + c.path + ": " + std::to_string(records.size()) + " records for " +
                     std::to_string(c.segments.size()) + " segments");
  }
  return records;
}

SensorError FromEstimate(SensorError::Kind kind, const std::string& sensor, int index,
                         const ParameterEstimate& p) {
  SensorError e;
  e.kind = kind;
  e.sensor = sensor;
  e.index = index;
  e.parameter = p.label();
  e.value = p.value;
  e.cramer_rao_sigma = p.cramer_rao_sigma;
  e.corrected_sigma = p.corrected_sigma;
  e.free = p.free;
  e.unit = p.unit;
  return e;
}

// z at the fractional sample position `at` (0 = the first sample) by the Catmull-Rom
// cubic through the four samples around it, the interpolant output error delays its
// simulated outputs with; held at the first and last sample outside the record.
double CatmullRom(const Eigen::VectorXd& z, double at) {
  const int n = static_cast<int>(z.size());
  if (n < 2 || at <= 0.0) return z[0];
  if (at >= n - 1) return z[n - 1];
  const int m = std::min(static_cast<int>(std::floor(at)), n - 2);
  const double f = at - m, f2 = f * f, f3 = f2 * f;
  const double z0 = z[std::max(m - 1, 0)], z1 = z[m], z2 = z[m + 1], z3 = z[std::min(m + 2, n - 1)];
  return (-0.5 * f + f2 - 0.5 * f3) * z0 + (1.0 - 2.5 * f2 + 1.5 * f3) * z1 +
         (0.5 * f + 2.0 * f2 - 1.5 * f3) * z2 + (-0.5 * f2 + 0.5 * f3) * z3;
}

std::string Number(double v) {
  std::ostringstream out;
  out << std::setprecision(6) << v;
  return out.str();
}

// "bias 0.0502 m/s^2 (sigma 0.0004)".
std::string Describe(const SensorError& e) {
  std::string text =
      std::string(e.kind == SensorError::Kind::kInputBias ? "bias" : ToString(e.kind)) + " " +
      Number(e.value);
  if (!e.unit.empty() && e.unit != "-" && e.unit != "1") text += " " + e.unit;
  text += e.free ? " (sigma " + Number(e.cramer_rao_sigma) + ")" : " (fixed)";
  return text;
}

// The channel's samples in the model's unit, checked against the segment's.
Eigen::VectorXd ModelUnitSamples(const Record& record, const std::string& channel,
                                 const std::string& unit, const std::string& role,
                                 const Eigen::RowVectorXd& segment_row,
                                 const Eigen::RowVectorXd* used) {
  if (!record.HasChannel(channel)) {
    throw InputError(record.source() + ": no channel '" + channel + "' for the model's " + role +
                     "; the corrected record is made from the model file's channels (a "
                     "per-record `channels` mapping is not followed)");
  }
  std::string warning;
  Eigen::VectorXd z = ChannelInModelUnit(record, channel, unit, role, &warning);
  if (z.size() != segment_row.size()) {
    throw InputError(record.source() + ": channel '" + channel + "' has " +
                     std::to_string(z.size()) + " samples, its segment " +
                     std::to_string(segment_row.size()));
  }
  for (Eigen::Index k = 0; k < z.size(); ++k) {
    if (used != nullptr && (*used)[k] == 0.0) continue;
    const double scale = std::max(std::abs(segment_row[k]), 1.0);
    if (!(std::abs(z[k] - segment_row[k]) <= 1e-12 * scale)) {
      throw InputError(record.source() + ": channel '" + channel +
                       "' does not hold the samples the case gave the model's " + role +
                       " (a per-record `channels` mapping?); the corrected record is made "
                       "from the model file's channels");
    }
  }
  return z;
}

// Writes model-unit samples back into a copy of the channel, in SI.
Channel InSi(const Channel& original, const std::string& unit, const Eigen::VectorXd& values) {
  Channel ch = original;
  // A channel without a unit is taken in the model's unit as it stands (segment.h).
  if (unit.empty() || original.si_unit.empty()) {
    ch.values = values;
  } else {
    const UnitConversion conversion = UnitOrThrow(unit, "channel '" + original.name + "'");
    ch.values.resize(values.size());
    for (Eigen::Index k = 0; k < values.size(); ++k) ch.values[k] = conversion.ToSi(values[k]);
  }
  return ch;
}

}  // namespace

const char* ToString(SensorError::Kind kind) {
  switch (kind) {
    case SensorError::Kind::kInputBias:
      return "input bias";
    case SensorError::Kind::kOutputBias:
      return "bias";
    case SensorError::Kind::kScale:
      return "scale";
    case SensorError::Kind::kDelay:
      return "delay";
  }
  return "?";
}

std::vector<SensorError> SensorErrors(const EstimationSummary& summary, const CaseDefinition& c,
                                      const ReconstructionOptions& options) {
  const ModelSignature& sig = c.estimation_model->signature();
  if (static_cast<int>(summary.parameters.size()) != sig.num_parameters()) {
    throw InputError("reconstruction: the summary has " +
                     std::to_string(summary.parameters.size()) + " parameters, the model of " +
                     c.path + " " + std::to_string(sig.num_parameters()));
  }
  for (int j = 0; j < sig.num_parameters(); ++j) {
    if (summary.parameters[j].name != sig.parameters[j]) {
      throw InputError("reconstruction: parameter " + std::to_string(j + 1) +
                       " of the summary is '" + summary.parameters[j].name + "', of the model of " +
                       c.path + " '" + sig.parameters[j] + "'");
    }
  }
  for (const auto& [input, parameter] : options.input_bias_parameters) {
    if (Find(sig.inputs, input) < 0)
      throw InputError("reconstruction: input_bias_parameters names '" + input +
                       "', which is not an input of the model " + c.model_path);
    if (Find(sig.parameters, parameter) < 0)
      throw InputError("reconstruction: input_bias_parameters gives input '" + input +
                       "' the bias '" + parameter + "', which is not a parameter of the model " +
                       c.model_path);
  }
  std::vector<SensorError> errors;
  for (int i = 0; i < sig.num_inputs(); ++i) {
    const auto named = options.input_bias_parameters.find(sig.inputs[i]);
    const std::string parameter = named != options.input_bias_parameters.end()
                                      ? named->second
                                      : options.input_bias_prefix + sig.inputs[i];
    const int j = Find(sig.parameters, parameter);
    if (j < 0) continue;
    errors.push_back(
        FromEstimate(SensorError::Kind::kInputBias, sig.inputs[i], i, summary.parameters[j]));
    // A bias is in its input's unit, whatever the equations let the inference say.
    if (errors.back().unit.empty() && i < static_cast<int>(c.model.input_units.size())) {
      errors.back().unit = c.model.input_units[i];
    }
  }
  const auto* instrumented = dynamic_cast<const InstrumentedModel*>(c.estimation_model.get());
  if (instrumented == nullptr) return errors;
  for (size_t t = 0; t < instrumented->terms().size(); ++t) {
    const InstrumentTerm& term = instrumented->terms()[t];
    if (term.kind == InstrumentTerm::Kind::kPositionX ||
        term.kind == InstrumentTerm::Kind::kPositionY ||
        term.kind == InstrumentTerm::Kind::kPositionZ) {
      throw InputError("reconstruction: the sensor position of output '" +
                       sig.outputs[term.output] + "' (" +
                       sig.parameters[instrumented->parameter_of(static_cast<int>(t))] +
                       ") is not corrected in a record yet (the correction needs the rates at "
                       "every sample); estimate it with mlid estimate, or give [instruments] "
                       "bias, scale and delay only");
    }
    SensorError::Kind kind = SensorError::Kind::kOutputBias;
    if (term.kind == InstrumentTerm::Kind::kScale) kind = SensorError::Kind::kScale;
    if (term.kind == InstrumentTerm::Kind::kDelay) kind = SensorError::Kind::kDelay;
    SensorError e =
        FromEstimate(kind, sig.outputs[term.output], term.output,
                     summary.parameters[instrumented->parameter_of(static_cast<int>(t))]);
    e.segment = term.segment;
    if (term.segment >= 0 && term.segment < static_cast<int>(c.segments.size())) {
      e.segment_name = c.segments[term.segment].name;
    }
    if (e.unit.empty()) {
      if (kind == SensorError::Kind::kDelay) e.unit = "s";
      if (kind == SensorError::Kind::kScale) e.unit = "-";
    }
    errors.push_back(e);
  }
  return errors;
}

std::string SensorErrorReport(const std::vector<SensorError>& errors) {
  if (errors.empty()) return "no sensor errors (no input bias parameters, no [instruments])\n";
  std::ostringstream out;
  out << "sensor errors (input: measured = true + b; output: z(t) = (1 + s) y(t - tau) + b):\n"
      << std::left << std::setw(10) << "  sensor" << std::setw(12) << "error" << std::setw(16)
      << "segment" << std::right << std::setw(15) << "value"
      << "  " << std::left << std::setw(8) << "unit" << std::right << std::setw(13) << "sigma"
      << std::setw(13) << "corr. sigma" << std::setw(15) << "|value|/sigma"
      << "\n";
  for (const SensorError& e : errors) {
    out << "  " << std::left << std::setw(8) << e.sensor << std::setw(12) << ToString(e.kind)
        << std::setw(16) << (e.segment < 0 ? "all" : e.segment_name) << std::right << std::setw(15)
        << std::setprecision(7) << e.value << "  " << std::left << std::setw(8)
        << (e.unit.empty() ? "-" : e.unit) << std::right << std::setprecision(4);
    const bool sigma = e.free && std::isfinite(e.cramer_rao_sigma);
    if (sigma) {
      out << std::setw(13) << e.cramer_rao_sigma;
      if (std::isfinite(e.corrected_sigma))
        out << std::setw(13) << e.corrected_sigma;
      else
        out << std::setw(13) << "-";
      out << std::setw(15) << std::setprecision(3) << std::fixed
          << std::abs(e.value) / e.cramer_rao_sigma << std::defaultfloat;
    } else {
      out << std::setw(13) << "-" << std::setw(13) << "-" << std::setw(15)
          << (e.free ? "-" : "fixed");
    }
    out << "\n";
  }
  return out.str();
}

Record CorrectRecord(const EstimationSummary& summary, const CaseDefinition& c, int segment,
                     const ReconstructionOptions& options) {
  if (segment < 0 || segment >= static_cast<int>(c.segments.size())) {
    throw InputError("reconstruction: segment " + std::to_string(segment) + " of " +
                     std::to_string(c.segments.size()) + " in " + c.path);
  }
  const std::vector<const Record*> records = SegmentRecords(c);
  const Record& source = *records[segment];
  const Segment& seg = c.segments[segment];
  const std::vector<SensorError> errors = SensorErrors(summary, c, options);
  const ModelSignature& sig = c.estimation_model->signature();
  const int base_inputs = static_cast<int>(c.model.input_channels.size());
  const int base_outputs = static_cast<int>(c.model.output_channels.size());
  if (base_inputs != sig.num_inputs() || base_outputs > sig.num_outputs()) {
    throw InputError("reconstruction: the model file " + c.model_path +
                     " does not name the channels of the estimation model's inputs and outputs");
  }

  std::map<std::string, Channel> corrected;  // record channel -> corrected copy
  std::map<std::string, std::string> notes;  // record channel -> what was removed
  for (int i = 0; i < sig.num_inputs(); ++i) {
    double bias = 0.0;
    std::string note;
    for (const SensorError& e : errors) {
      if (e.kind != SensorError::Kind::kInputBias || e.index != i) continue;
      bias += e.value;
      note = Describe(e);
    }
    if (note.empty()) continue;
    const std::string& channel = c.model.input_channels[i];
    const std::string unit =
        i < static_cast<int>(c.model.input_units.size()) ? c.model.input_units[i] : "";
    Eigen::VectorXd u = ModelUnitSamples(source, channel, unit, "input '" + sig.inputs[i] + "'",
                                         seg.inputs.row(i), nullptr);
    u.array() -= bias;
    corrected[channel] = InSi(source.channel(channel), unit, u);
    notes[channel] = note;
  }
  for (int o = 0; o < base_outputs; ++o) {
    double bias = 0.0, scale = 0.0, delay = 0.0;
    std::string note;
    for (const SensorError& e : errors) {
      if (e.kind == SensorError::Kind::kInputBias || e.index != o) continue;
      if (e.segment >= 0 && e.segment != segment) continue;
      if (e.kind == SensorError::Kind::kOutputBias) bias += e.value;
      if (e.kind == SensorError::Kind::kScale) scale += e.value;
      if (e.kind == SensorError::Kind::kDelay) delay += e.value;
      note += (note.empty() ? "" : ", ") + Describe(e);
    }
    if (note.empty()) continue;
    if (!(1.0 + scale > 0.0)) {
      throw InputError("reconstruction: the scale factor of output '" + sig.outputs[o] + "' is " +
                       Number(scale) + "; 1 + s must be positive to correct it");
    }
    const std::string& channel = c.model.output_channels[o];
    const std::string unit =
        o < static_cast<int>(c.model.output_units.size()) ? c.model.output_units[o] : "";
    const Eigen::RowVectorXd used_row =
        seg.output_used.size() ? Eigen::RowVectorXd(seg.output_used.row(o)) : Eigen::RowVectorXd();
    const Eigen::VectorXd z =
        ModelUnitSamples(source, channel, unit, "output '" + sig.outputs[o] + "'",
                         seg.measurements.row(o), seg.output_used.size() ? &used_row : nullptr);
    // (2): the sample the sensor took τ after t_k saw y(t_k).
    const double shift = seg.sample_time_s > 0.0 ? delay / seg.sample_time_s : 0.0;
    Eigen::VectorXd y(z.size());
    for (Eigen::Index k = 0; k < z.size(); ++k) {
      const double zk = shift == 0.0 ? z[k] : CatmullRom(z, static_cast<double>(k) + shift);
      y[k] = (zk - bias) / (1.0 + scale);
    }
    corrected[channel] = InSi(source.channel(channel), unit, y);
    notes[channel] = note;
  }

  Record out(source.source());
  out.set_time_s(source.time_s());
  for (const Channel& ch : source.channels()) {
    const auto at = corrected.find(ch.name);
    out.AddChannel(at == corrected.end() ? ch : at->second);
  }
  for (const auto& [key, value] : source.metadata()) out.SetMetadata(key, value);
  for (const auto& [channel, note] : notes)
    out.SetMetadata("corrected " + channel, note + " removed");
  out.SetMetadata("reconstruction", "sensor errors estimated by output error on " + c.path +
                                        " (segment " + seg.name + ")");
  return out;
}

std::vector<Record> CorrectRecords(const EstimationSummary& summary, const CaseDefinition& c,
                                   const ReconstructionOptions& options) {
  std::vector<Record> out;
  for (size_t s = 0; s < c.segments.size(); ++s) {
    out.push_back(CorrectRecord(summary, c, static_cast<int>(s), options));
  }
  return out;
}

}  // namespace mlid
