// SPDX-License-Identifier: Apache-2.0
#include "summary_builder.h"

#include <cctype>
#include <cmath>
#include <cstdio>
#include <limits>

#include "mlid/sparse_solve.h"
#include "mlid/statistics.h"

namespace mlid {

void AppendParameterRows(const ParameterSet& set, const Eigen::VectorXd& values,
                         std::vector<ParameterEstimate>* rows) {
  for (int j = 0; j < set.size(); ++j) {
    ParameterEstimate pe;
    pe.kind = ParameterEstimate::Kind::kParameter;
    pe.name = set[j].name;
    pe.start_value = set[j].value;
    pe.value = values[j];
    pe.free = set[j].free;
    pe.lower = set[j].lower;
    pe.upper = set[j].upper;
    pe.unit = set[j].unit;
    pe.instrument = set[j].instrument;
    rows->push_back(pe);
  }
}

void RecordOptimizerRun(const GaussNewtonSummary& run, EstimationSummary* out) {
  out->termination = run.termination;
  out->message = run.message;
  out->iterations = run.iterations;
  out->initial_cost = run.initial_cost;
  out->final_cost = run.final_cost;
  out->log = run.log;
}

bool AddCramerRaoBounds(const CramerRaoInputs& in, EstimationSummary* out) {
  const Eigen::MatrixXd& information = *in.information;
  const Eigen::VectorXd& solution = *in.solution;
  const std::vector<bool>& at_bound = *in.at_bound;
  const std::vector<std::string>& labels = *in.labels;
  const int n = static_cast<int>(solution.size());
  std::vector<int> live;
  for (int v = 0; v < n; ++v) {
    if (!at_bound[v]) {
      live.push_back(v);
    } else {
      in.estimate_for(v).at_bound = true;
      out->warnings.push_back("'" + labels[v] + "' is held at its " +
                              (solution[v] <= (*in.lower)[v] ? "lower" : "upper") + " bound " +
                              std::to_string(solution[v]) + "; its σ is not reported");
    }
  }
  const int m = static_cast<int>(live.size());
  out->information_size = m;
  Eigen::MatrixXd reduced(m, m);
  for (int a = 0; a < m; ++a) {
    for (int b = 0; b < m; ++b) reduced(a, b) = information(live[a], live[b]);
  }
  InformationInverse inverse;
  if (in.sparse_threshold <= 0 || m < in.sparse_threshold ||
      !SparseInformationInverse(reduced, in.rank_threshold, &inverse, nullptr)) {
    inverse = InvertInformation(reduced, in.rank_threshold);
  }
  out->covariance = Eigen::MatrixXd::Zero(n, n);
  std::vector<std::string> live_labels;
  for (int v : live) live_labels.push_back(labels[v]);
  if (!inverse.ok) {
    out->warnings.push_back("information matrix could not be inverted: " + inverse.message);
  } else {
    for (int a = 0; a < m; ++a) {
      for (int b = 0; b < m; ++b) out->covariance(live[a], live[b]) = inverse.covariance(a, b);
    }
    out->information_rank = inverse.rank;
    std::vector<bool> unidentifiable(n, false);
    for (const Eigen::VectorXd& d : inverse.dropped_directions) {
      const std::string text = DescribeDirection(d, live_labels);
      out->dropped_directions.push_back(text);
      std::string warning = "the data cannot determine the direction " + text;
      if (in.rank_in_direction_warning) {
        warning += " (information matrix rank " + std::to_string(inverse.rank) + " of " +
                   std::to_string(m) + ")";
      }
      out->warnings.push_back(warning);
      for (int a = 0; a < m; ++a) {
        if (std::abs(d[a]) >= 0.1) unidentifiable[live[a]] = true;
      }
    }
    for (int v : live) {
      ParameterEstimate& e = in.estimate_for(v);
      if (unidentifiable[v]) {
        e.unidentifiable = true;
      } else {
        e.cramer_rao_sigma = std::sqrt(out->covariance(v, v));
      }
    }
  }
  for (int v = 0; v < n; ++v) {
    if (at_bound[v] || in.estimate_for(v).unidentifiable) {
      out->covariance.row(v).setZero();
      out->covariance.col(v).setZero();
    }
  }
  out->correlation = CorrelationFromCovariance(out->covariance);
  for (int a = 0; a < n; ++a) {
    for (int b = a + 1; b < n; ++b) {
      const double rho = out->correlation(a, b);
      if (std::isfinite(rho) && std::abs(rho) > in.correlation_warning) {
        in.estimate_for(a).highly_correlated = true;
        in.estimate_for(b).highly_correlated = true;
        char buffer[32];
        std::snprintf(buffer, sizeof(buffer), "%.3f", rho);
        out->high_correlations.push_back(labels[a] + " / " + labels[b] + ": " + buffer);
      }
    }
  }
  return inverse.ok;
}

void AddOutputFit(const std::vector<Segment>& segments, const std::vector<Eigen::MatrixXd>& outputs,
                  const std::vector<std::string>& output_names, int max_lag,
                  EstimationSummary* out) {
  for (size_t i = 0; i < output_names.size(); ++i) {
    const Eigen::Index row = static_cast<Eigen::Index>(i);
    std::vector<Eigen::VectorXd> measured, modelled;
    for (size_t s = 0; s < segments.size(); ++s) {
      const Eigen::MatrixXd& used = segments[s].output_used;
      if (used.size() == 0) {
        measured.push_back(segments[s].measurements.row(row).transpose());
        modelled.push_back(outputs[s].row(row).transpose());
        continue;
      }
      // Deleted samples are left out: the figures are over what the estimator used.
      const int kept = static_cast<int>(used.row(row).sum());
      Eigen::VectorXd z(kept), y(kept);
      for (int k = 0, m = 0; k < segments[s].num_samples(); ++k) {
        if (used(row, k) == 0.0) continue;
        z[m] = segments[s].measurements(row, k);
        y[m++] = outputs[s](row, k);
      }
      measured.push_back(z);
      modelled.push_back(y);
    }
    out->fit.push_back(ComputeOutputFit(output_names[i], measured, modelled, max_lag));
  }
  const FitNoiseReference reference = out->noise_covariance_source == NoiseCovarianceSource::kGiven
                                          ? FitNoiseReference::kGiven
                                          : FitNoiseReference::kOwnEstimate;
  const Eigen::Index ny = static_cast<Eigen::Index>(output_names.size());
  const bool have_noise = out->noise_covariance.rows() == ny && out->noise_covariance.cols() == ny;
  for (size_t s = 0; s < segments.size(); ++s) {
    const Eigen::MatrixXd residuals = segments[s].measurements - outputs[s];
    const Eigen::MatrixXd& used = segments[s].output_used;
    for (Eigen::Index i = 0; i < ny; ++i) {
      const double variance =
          have_noise ? out->noise_covariance(i, i) : std::numeric_limits<double>::quiet_NaN();
      out->segment_fit.push_back(ComputeSegmentFit(
          segments[s].name, output_names[i], residuals.row(i),
          used.size() == 0 ? Eigen::RowVectorXd() : Eigen::RowVectorXd(used.row(i)),
          variance > 0.0 ? std::sqrt(variance) : std::numeric_limits<double>::quiet_NaN(),
          reference));
    }
  }
}

namespace {

bool IsAngleOfFlow(const std::string& name) {
  std::string lower;
  for (char c : name) lower += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return lower == "alpha" || lower == "beta" || lower == "aoa" || lower == "aos";
}

// Warnings on one channel of a segment: constant to the last digit, or an angle of flow
// above 1 rad throughout.
void CheckChannel(const Segment& seg, const std::string& kind, const std::string& name,
                  const Eigen::RowVectorXd& values, std::vector<std::string>* warnings) {
  if (values.size() < 2 || !values.allFinite()) return;
  if (values.maxCoeff() == values.minCoeff()) {
    warnings->push_back("segment '" + seg.name + "': " + kind + " '" + name +
                        "' is constant to the last digit over the whole segment (a dead "
                        "channel?)");
  }
  if (IsAngleOfFlow(name) && values.cwiseAbs().minCoeff() > 1.0) {
    char buffer[64];
    std::snprintf(buffer, sizeof(buffer), "%.3g", values.cwiseAbs().minCoeff());
    warnings->push_back("segment '" + seg.name + "': " + kind + " '" + name +
                        "' exceeds 1 rad in magnitude over the whole segment (at least " + buffer +
                        " rad): degrees labelled as radians?");
  }
}

}  // namespace

void AddRecordPlausibilityWarnings(const std::vector<Segment>& segments,
                                   const ModelSignature& signature, EstimationSummary* out) {
  for (const Segment& seg : segments) {
    out->warnings.insert(out->warnings.end(), seg.warnings.begin(), seg.warnings.end());
    const int n = seg.num_samples();
    if (n >= 2) {
      const double dt = (seg.time_s[n - 1] - seg.time_s[0]) / (n - 1);
      if (dt > 10.0 || dt < 1e-5) {
        char buffer[64];
        std::snprintf(buffer, sizeof(buffer), "%.4g s", dt);
        out->warnings.push_back("segment '" + seg.name + "': the time step is " +
                                std::string(buffer) +
                                ", implausible for a flight record (a time column in "
                                "milliseconds read as seconds, or the reverse?)");
      }
    }
    for (const DeletedSamples& d : seg.deleted) out->deletions.push_back({seg.name, d});
    // Wild points one line per channel (they are many and short); the rest per stretch.
    std::vector<std::string> wild_channels;
    for (const DeletedSamples& d : seg.deleted) {
      if (d.reason != "wild" || IndexOf(wild_channels, d.channel) >= 0) continue;
      wild_channels.push_back(d.channel);
      int count = 0;
      std::string times;
      for (const DeletedSamples& e : seg.deleted) {
        if (e.reason != "wild" || e.channel != d.channel) continue;
        count += e.samples;
        char t[40];
        std::snprintf(t, sizeof(t), "%s%.6g", times.empty() ? "" : ", ", e.begin_s);
        if (times.size() < 120) times += t;
      }
      out->warnings.push_back("segment '" + seg.name + "': " + std::to_string(count) +
                              " wild point" + (count == 1 ? "" : "s") + " of channel '" +
                              d.channel + "' deleted (at t = " + times +
                              (times.size() >= 120 ? ", ..." : "") + " s)");
    }
    for (const DeletedSamples& d : seg.deleted) {
      if (d.reason == "wild") continue;
      char buffer[200];
      std::snprintf(buffer, sizeof(buffer), "%d sample%s from %.6g s to %.6g s", d.samples,
                    d.samples == 1 ? "" : "s", d.begin_s, d.end_s);
      const std::string output =
          d.output >= 0 && d.output < signature.num_outputs() ? signature.outputs[d.output] : "";
      out->warnings.push_back(
          "segment '" + seg.name + "': channel '" + d.channel + "'" +
          (output.empty() || output == d.channel ? "" : " (output '" + output + "')") +
          " deleted (" + d.reason + "): " + buffer);
    }
    for (int i = 0; i < seg.measurements.rows() && i < signature.num_outputs(); ++i) {
      if (seg.output_used.size() != 0 && seg.output_used.row(i).minCoeff() == 0.0) continue;
      CheckChannel(seg, "output", signature.outputs[i], seg.measurements.row(i), &out->warnings);
    }
    for (int j = 0; j < seg.inputs.rows() && j < signature.num_inputs(); ++j) {
      if (IsAngleOfFlow(signature.inputs[j])) {
        CheckChannel(seg, "input", signature.inputs[j], seg.inputs.row(j), &out->warnings);
      }
    }
  }
}

void AddColouredResidualWarnings(EstimationSummary* out) {
  constexpr double kColoured = 0.9;  // lag-1 autocorrelation: 0 white, 1 a random walk
  constexpr double kRatio = 2.0;     // corrected σ over Cramér-Rao σ
  std::string outputs;
  char buffer[160];
  for (const OutputFit& f : out->fit) {
    if (!(f.autocorrelation_lag1 > kColoured)) continue;
    std::snprintf(buffer, sizeof(buffer), "%s%s (%.3f)", outputs.empty() ? "" : ", ",
                  f.name.c_str(), f.autocorrelation_lag1);
    outputs += buffer;
  }
  if (!outputs.empty()) {
    out->warnings.push_back(
        "the residuals are strongly coloured, lag-1 autocorrelation " + outputs +
        ": the model misses dynamics the record holds (turbulence, an unstable mode, an "
        "unmodelled effect), so the Cramer-Rao sigma are too small; filter error (method = "
        "\"filter-error\") fits such a record" +
        std::string(out->method == EstimationKind::kStabilisedOutputError
                        ? ""
                        : ", and stabilised output error (a small [stabilisation] gain in the "
                          "case file) an unstable model without turbulence"));
  }
  double worst = 0.0;
  std::string worst_name;
  for (const ParameterEstimate& e : out->parameters) {
    if (!(e.cramer_rao_sigma > 0.0) || !std::isfinite(e.corrected_sigma)) continue;
    const double ratio = e.corrected_sigma / e.cramer_rao_sigma;
    if (ratio > worst) {
      worst = ratio;
      worst_name = e.name;
    }
  }
  if (worst > kRatio) {
    std::snprintf(buffer, sizeof(buffer), "%.3g", worst);
    out->warnings.push_back(
        "the corrected sigma (Morelli-Klein, for coloured residuals) is up to " +
        std::string(buffer) + " times the Cramer-Rao sigma (" + worst_name +
        "): quote the corrected sigma; the Cramer-Rao sigma assume white residuals");
  }
}

std::string FalseConvergenceReason(int rank, int n, double cost, double noise_determinant) {
  if (!std::isfinite(cost)) return "the cost is not finite";
  if (std::isinf(noise_determinant)) return "det R is not finite";
  if (n > 0 && rank < n && 2 * rank <= n) {
    return "the information matrix has rank " + std::to_string(rank) + " of " + std::to_string(n) +
           ": the data determine almost nothing at this point";
  }
  return "";
}

void JudgeConvergence(EstimationSummary* out) {
  if (!out->converged()) return;
  std::string why;
  const long long data =
      static_cast<long long>(out->num_samples) * static_cast<long long>(out->output_names.size());
  if (out->num_samples > 0 && data <= out->information_size) {
    why = "there are " + std::to_string(data) + " data (samples × outputs) for " +
          std::to_string(out->information_size) + " free variables";
  } else {
    why = FalseConvergenceReason(out->information_rank, out->information_size, out->final_cost,
                                 out->noise_determinant);
  }
  if (why.empty() && !out->fit.empty()) {
    bool none_fitted = true;
    for (const OutputFit& f : out->fit)
      none_fitted = none_fitted && f.coefficient_of_determination < 0.0;
    if (none_fitted) why = "no output is fitted better than by its mean (R^2 < 0 on every output)";
  }
  if (why.empty()) return;
  out->termination = TerminationType::kFalseConvergence;
  out->message = out->message + ", but " + why +
                 "; try start = \"equation-error\" or start_search = \"always\" from other "
                 "start values, or, if the aircraft is unstable, stabilised output error (a "
                 "small [stabilisation] gain) or filter error";
}

void ReportDeletionCost(const Eigen::MatrixXd& present, double rank_threshold,
                        const std::function<ParameterEstimate&(int v)>& estimate_for,
                        EstimationSummary* out) {
  const InformationInverse inverse = InvertInformation(present, rank_threshold);
  if (!inverse.ok) return;
  std::string grew, lost;
  char buffer[160];
  for (Eigen::Index v = 0; v < present.rows(); ++v) {
    ParameterEstimate& e = estimate_for(static_cast<int>(v));
    if (e.at_bound || inverse.covariance(v, v) < 0.0) continue;
    e.sigma_without_deletion = std::sqrt(inverse.covariance(v, v));
    if (e.unidentifiable || !std::isfinite(e.cramer_rao_sigma)) {
      lost += (lost.empty() ? "" : ", ") + e.label();
    } else if (e.cramer_rao_sigma > 1.5 * e.sigma_without_deletion) {
      std::snprintf(buffer, sizeof(buffer), "%s%s (%.3g -> %.3g, x%.2f)", grew.empty() ? "" : ", ",
                    e.label().c_str(), e.sigma_without_deletion, e.cramer_rao_sigma,
                    e.cramer_rao_sigma / e.sigma_without_deletion);
      grew += buffer;
    }
  }
  if (!grew.empty()) {
    out->warnings.push_back("the deleted samples raised the Cramer-Rao sigma of " + grew);
  }
  if (!lost.empty()) {
    out->warnings.push_back("the deleted samples left unidentifiable: " + lost);
  }
}

}  // namespace mlid
