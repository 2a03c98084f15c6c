// SPDX-License-Identifier: Apache-2.0
#include "mlid/estimation.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ostream>
#include <sstream>
#include <stdexcept>

namespace mlid {

const char* ToString(EstimationKind kind) {
  switch (kind) {
    case EstimationKind::kOutputError:
      return "output error";
    case EstimationKind::kFilterError:
      return "filter error";
    case EstimationKind::kPrediction:
      return "prediction";
    case EstimationKind::kStabilisedOutputError:
      return "stabilised output error";
  }
  return "?";
}

std::optional<EstimationKind> ParseEstimationKind(const std::string& text) {
  for (EstimationKind k : {EstimationKind::kOutputError, EstimationKind::kFilterError,
                           EstimationKind::kPrediction, EstimationKind::kStabilisedOutputError}) {
    if (text == ToString(k)) return k;
  }
  return std::nullopt;
}

std::ostream& operator<<(std::ostream& out, EstimationKind kind) { return out << ToString(kind); }

namespace {

std::string Format(const char* format, double value) {
  if (!std::isfinite(value)) return "-";
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), format, value);
  return buffer;
}

std::string Flags(const ParameterEstimate& e) {
  std::string f;
  if (!e.free) f += "fixed ";
  if (e.at_bound) f += "at-bound ";
  if (e.unidentifiable) f += "unidentifiable ";
  if (e.highly_correlated) f += "correlated ";
  if (!f.empty()) f.pop_back();
  return f;
}

// The unit column, " %-9s" when the table has one (some row's unit is known), else "".
std::string UnitColumn(bool with_units, const std::string& unit) {
  if (!with_units) return "";
  char cell[64];
  std::snprintf(cell, sizeof(cell), " %-9s", unit.empty() ? "-" : unit.c_str());
  return cell;
}

void EstimateRow(std::ostringstream& out, const ParameterEstimate& e, bool with_units,
                 bool with_deletion) {
  char line[360];
  const double percent =
      std::abs(e.value) > 0.0 ? 100.0 * e.cramer_rao_sigma / std::abs(e.value) : std::nan("");
  const std::string deletion =
      with_deletion ? " " + Format("%12.4g", e.sigma_without_deletion) : std::string();
  std::snprintf(line, sizeof(line), "%-32s %15s%s %12s %9s %12s%s  %s\n", e.label().c_str(),
                Format("%.7g", e.value).c_str(), UnitColumn(with_units, e.unit).c_str(),
                Format("%.4g", e.cramer_rao_sigma).c_str(), Format("%.2f", percent).c_str(),
                Format("%.4g", e.corrected_sigma).c_str(), deletion.c_str(), Flags(e).c_str());
  out << line;
}

}  // namespace

std::string ParameterEstimate::label() const {
  if (kind == Kind::kParameter) return name;
  return "x0[" + segment + "]." + name;
}

std::string FormatIteration(const IterationRecord& r, bool header) {
  std::ostringstream out;
  if (header) {
    out << " iter            cost        det(R)    rel.change  halvings   LM lambda  "
           "rel.step  step/sigma  active bounds\n";
  }
  char line[256];
  std::snprintf(line, sizeof(line), "%5d %15.8g %13s %13s %9d %11s %9s %11s  %zu\n", r.iteration,
                r.cost, Format("%.6e", r.noise_determinant).c_str(),
                Format("%.4e", r.relative_change).c_str(), r.step_halvings,
                r.lm_lambda > 0 ? Format("%.1e", r.lm_lambda).c_str() : "-",
                r.iteration > 0 ? Format("%.2e", r.relative_step).c_str() : "-",
                std::isfinite(r.sigma_step) ? Format("%.2e", r.sigma_step).c_str() : "-",
                r.active_bounds.size());
  out << line;
  return out.str();
}

std::string EstimationSummary::StabilisationGainText() const {
  std::string out;
  for (Eigen::Index i = 0; i < stabilisation_gain.rows(); ++i) {
    for (Eigen::Index j = 0; j < stabilisation_gain.cols(); ++j) {
      if (stabilisation_gain(i, j) == 0.0) continue;
      const bool named = i < static_cast<Eigen::Index>(stabilisation_states.size()) &&
                         j < static_cast<Eigen::Index>(output_names.size());
      std::ostringstream e;
      e << "K[" << (named ? stabilisation_states[i] : std::to_string(i)) << ", "
        << (named ? output_names[j] : std::to_string(j)) << "] = " << stabilisation_gain(i, j);
      out += (out.empty() ? "" : ", ") + e.str();
    }
  }
  return out;
}

std::string EstimationSummary::BriefReport() const {
  std::ostringstream out;
  std::string method_with_gain = ToString(method);
  if (stabilisation_gain.size() > 0) {
    method_with_gain += " (output-feedback gain " + StabilisationGainText() + ")";
  }
  out << method_with_gain << ": " << ToString(termination) << " (" << message << ") after "
      << iterations << " iterations; cost " << initial_cost << " -> " << final_cost << "; det R "
      << noise_determinant << "; information rank " << information_rank << " of "
      << information_size << "; " << num_samples << " samples in " << segment_names.size()
      << " segment(s); " << wall_time_s * 1e3 << " ms";
  return out.str();
}

std::string EstimationSummary::IterationTable() const {
  std::string out;
  for (size_t i = 0; i < log.size(); ++i) out += FormatIteration(log[i], i == 0);
  return out;
}

std::string EstimationSummary::EstimateTable() const {
  std::ostringstream out;
  bool with_units = false;
  for (const ParameterEstimate& e : parameters) with_units = with_units || !e.unit.empty();
  for (const ParameterEstimate& e : initial_states) {
    with_units = with_units || (e.free && !e.unit.empty());
  }
  bool with_deletion = false, with_instruments = false;
  for (const ParameterEstimate& e : parameters) {
    with_deletion = with_deletion || !std::isnan(e.sigma_without_deletion);
    with_instruments = with_instruments || e.instrument;
  }
  char line[360];
  std::snprintf(line, sizeof(line), "%-32s %15s%s %12s %9s %12s%s  %s\n", "name", "value",
                with_units ? " unit     " : "", "sigma", "sigma %", "corr. sigma",
                with_deletion ? " undel. sigma" : "", "flags");
  out << line;
  for (const ParameterEstimate& e : parameters) {
    if (!e.instrument) EstimateRow(out, e, with_units, with_deletion);
  }
  if (with_instruments) {
    out << "instrument model:\n";
    for (const ParameterEstimate& e : parameters) {
      if (e.instrument) EstimateRow(out, e, with_units, with_deletion);
    }
  }
  for (const ParameterEstimate& e : initial_states) {
    if (e.free) EstimateRow(out, e, with_units, with_deletion);
  }
  return out.str();
}

namespace {

// What noise_covariance holds: the steady-state filter-error estimator (filter_error.h,
// FilterErrorOptions::Filter::kSteadyState) reports the innovation covariance of its filter,
// not the measurement noise.
const char* NoiseCovarianceLabel(const EstimationSummary& s) {
  switch (s.noise_covariance_source) {
    case NoiseCovarianceSource::kRelaxed:
    case NoiseCovarianceSource::kGiven:
    case NoiseCovarianceSource::kEstimatedLogSigma:
      return "measurement-noise covariance R";
    case NoiseCovarianceSource::kRelaxedInnovation:
      return "innovation covariance R of the steady-state filter";
  }
  return "noise covariance R";
}

}  // namespace

std::string EstimationSummary::FullReport() const {
  std::ostringstream out;
  out << IterationTable() << "\n" << BriefReport() << "\n\n" << EstimateTable();
  if (noise_covariance.size() > 0) {
    out << "\n" << NoiseCovarianceLabel(*this) << ", diagonal elements:\n";
    for (size_t i = 0; i < output_names.size(); ++i) {
      char line[128];
      std::snprintf(line, sizeof(line), "  %-16s %.6e\n", output_names[i].c_str(),
                    noise_covariance(i, i));
      out << line;
    }
  }
  if (!fit.empty()) {
    out << "\nfit per output:\n";
    char line[256];
    std::snprintf(line, sizeof(line), "  %-16s %13s %8s %8s %9s %11s\n", "output", "rms", "theil",
                  "R^2", "acf(1)", "acf>band");
    out << line;
    for (const OutputFit& f : fit) {
      std::snprintf(line, sizeof(line), "  %-16s %13.5e %8.4f %8.4f %9.3f %11.3f\n", f.name.c_str(),
                    f.residual_rms, f.theil_inequality, f.coefficient_of_determination,
                    f.autocorrelation_lag1, f.autocorrelation_outside_band);
      out << line;
    }
  }
  if (!dropped_directions.empty()) {
    out << "\nundetermined directions (no sigma reported):\n";
    for (const std::string& d : dropped_directions) out << "  " << d << "\n";
  }
  if (!high_correlations.empty()) {
    out << "\nhigh correlations (flagged pairs):\n";
    for (const std::string& c : high_correlations) out << "  " << c << "\n";
  }
  if (!warnings.empty()) {
    out << "\nwarnings:\n";
    for (const std::string& w : warnings) out << "  " << w << "\n";
  }
  return out.str();
}

namespace {

// What the σ of a segment-fit table is and how to read the ratios in its units.
const char* NoiseReferenceMeaning(FitNoiseReference reference) {
  switch (reference) {
    case FitNoiseReference::kIdentification:
      return "the noise of the identification (the R of the parameters' result): rms/sigma is "
             "absolute, about 1 where the model explains the record";
    case FitNoiseReference::kGiven:
      return "the given R of the case: rms/sigma is absolute, about 1 where the model explains "
             "the record";
    case FitNoiseReference::kOwnEstimate:
      return "this run's own R, estimated from these residuals: rms/sigma pooled over the "
             "segments is 1 by construction, so the ratios only compare segments with each "
             "other (r1 is absolute)";
  }
  return "?";
}

}  // namespace

std::string EstimationSummary::SegmentFitTable() const {
  if (segment_fit.empty()) return "";
  std::ostringstream out;
  size_t segment_width = 7, output_width = 6, unit_width = 4;
  std::vector<FitNoiseReference> references;
  for (const SegmentFit& f : segment_fit) {
    segment_width = std::max(segment_width, f.segment.size());
    output_width = std::max(output_width, f.output.size());
    if (std::find(references.begin(), references.end(), f.noise_reference) == references.end()) {
      references.push_back(f.noise_reference);
    }
  }
  const auto unit_of = [this](const std::string& output) {
    for (size_t i = 0; i < output_names.size() && i < output_units.size(); ++i) {
      if (output_names[i] == output && !output_units[i].empty()) return output_units[i];
    }
    return std::string("-");
  };
  for (const std::string& u : output_units) unit_width = std::max(unit_width, u.size());
  out << "\nfit per segment and output (residual rms and mean in units of the output's noise "
         "sigma, r1 their lag-1 autocorrelation);\n";
  for (FitNoiseReference r : references) {
    out << "sigma is " << NoiseReferenceMeaning(r);
    if (references.size() > 1) {
      std::string names;
      for (const SegmentFit& f : segment_fit) {
        if (f.noise_reference != r || names.find(" " + f.output + ",") != std::string::npos) {
          continue;
        }
        names += " " + f.output + ",";
      }
      names.pop_back();
      out << " (outputs" << names << ")";
    }
    out << "\n";
  }
  const int sw = static_cast<int>(segment_width), ow = static_cast<int>(output_width),
            uw = static_cast<int>(unit_width);
  char line[512];
  std::snprintf(line, sizeof(line), "  %-*s  %-*s %7s %13s %-*s %10s %10s %8s\n", sw, "segment", ow,
                "output", "N", "rms", uw, "unit", "rms/sigma", "mean/sigma", "r1");
  out << line;
  std::string flagged;
  for (const SegmentFit& f : segment_fit) {
    std::snprintf(line, sizeof(line), "  %-*s  %-*s %7d %13.5e %-*s %10.3f %10.3f %8.3f%s\n", sw,
                  f.segment.c_str(), ow, f.output.c_str(), f.num_samples, f.residual_rms, uw,
                  unit_of(f.output).c_str(), f.rms_over_noise, f.mean_residual_over_noise,
                  f.autocorrelation_lag1, f.flagged() ? "  <-" : "");
    out << line;
    if (f.flagged()) flagged += (flagged.empty() ? "" : ", ") + f.segment + " " + f.output;
  }
  std::snprintf(line, sizeof(line), "flagged (rms/sigma > %.3g or r1 > %.3g", kSegmentFitRmsLimit,
                kSegmentFitLag1Limit);
  out << line << ", where the model misses the record): " << (flagged.empty() ? "none" : flagged)
      << "\n";
  return out.str();
}

int ReferSegmentFitToNoise(const std::vector<std::string>& output_names,
                           const Eigen::MatrixXd& noise_covariance, EstimationSummary* summary) {
  const Eigen::Index n = static_cast<Eigen::Index>(output_names.size());
  if (noise_covariance.rows() != n || noise_covariance.cols() != n) {
    throw std::invalid_argument("ReferSegmentFitToNoise: " + std::to_string(n) +
                                " output names but a noise covariance of " +
                                std::to_string(noise_covariance.rows()) + " x " +
                                std::to_string(noise_covariance.cols()));
  }
  int found = 0;
  for (const std::string& name : summary->output_names) {
    const auto at = std::find(output_names.begin(), output_names.end(), name);
    if (at == output_names.end()) continue;
    ++found;
    const Eigen::Index i = at - output_names.begin();
    const double variance = noise_covariance(i, i);
    for (SegmentFit& f : summary->segment_fit) {
      if (f.output != name) continue;
      SetSegmentFitNoise(variance > 0.0 ? std::sqrt(variance) : -1.0,
                         FitNoiseReference::kIdentification, &f);
    }
  }
  return found;
}

}  // namespace mlid
