// SPDX-License-Identifier: Apache-2.0
#include "mlid/report/run_reports.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <stdexcept>

namespace mlid {
namespace report {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string Num(double v, int digits = 4) { return TableNumber(v, digits); }

std::string WithUnit(const std::string& name, const std::string& unit) {
  return unit.empty() ? name : name + " [" + unit + "]";
}

std::string At(const std::vector<std::string>& v, size_t i) {
  return i < v.size() ? v[i] : std::string();
}

std::vector<double> Row(const Eigen::MatrixXd& m, Eigen::Index i) {
  std::vector<double> out(static_cast<size_t>(m.cols()));
  for (Eigen::Index k = 0; k < m.cols(); ++k) out[static_cast<size_t>(k)] = m(i, k);
  return out;
}

std::vector<double> Vec(const Eigen::VectorXd& v) {
  return std::vector<double>(v.data(), v.data() + v.size());
}

std::vector<double> Lags(int n) {
  std::vector<double> x(static_cast<size_t>(n + 1));
  for (int k = 0; k <= n; ++k) x[static_cast<size_t>(k)] = k;
  return x;
}

// The ±1.96/√N band of white residuals around an autocorrelation.
Plot AutocorrelationPlot(const std::string& id, const std::string& title,
                         const std::vector<double>& residuals) {
  int used = 0;
  for (double v : residuals) used += std::isfinite(v) ? 1 : 0;
  const int lags = AutocorrelationLags(used);
  Plot p;
  p.id = id;
  p.title = title;
  p.x_label = "lag [samples]";
  p.y_label = "r(k)/r(0) [-]";
  p.x = Lags(lags);
  p.series.push_back({"autocorrelation", Autocorrelation(residuals, lags), {}, {}, {}, false});
  p.series.push_back(
      Series::Band("±1.96/√N", 0.0, used > 0 ? 1.96 / std::sqrt(static_cast<double>(used)) : kNaN));
  p.draw_points = lags <= 20;
  p.caption = "White residuals stay inside the band at about 95 % of the lags; N = " +
              std::to_string(used) + " samples used.";
  return p;
}

Paragraph Text(const std::string& text, Emphasis e = Emphasis::kNormal) { return {text, e, false}; }

}  // namespace

int AutocorrelationLags(int num_samples) {
  return std::max(0, std::min(kMaxAutocorrelationLag, num_samples - 1));
}

std::vector<double> Autocorrelation(const std::vector<double>& residuals, int max_lag) {
  const size_t n = residuals.size();
  double sum = 0.0;
  int used = 0;
  for (double v : residuals) {
    if (std::isfinite(v)) {
      sum += v;
      ++used;
    }
  }
  std::vector<double> r(static_cast<size_t>(std::max(max_lag, 0) + 1), kNaN);
  if (used == 0) return r;
  const double mean = sum / used;
  std::vector<double> v(n);
  for (size_t t = 0; t < n; ++t) v[t] = residuals[t] - mean;  // NaN stays NaN
  double r0 = 0.0;
  for (size_t t = 0; t < n; ++t) {
    if (std::isfinite(v[t])) r0 += v[t] * v[t];
  }
  if (!(r0 > 0.0)) return r;
  for (size_t k = 0; k < r.size(); ++k) {
    double s = 0.0;
    for (size_t t = 0; t + k < n; ++t) {
      if (std::isfinite(v[t]) && std::isfinite(v[t + k])) s += v[t] * v[t + k];
    }
    r[k] = s / r0;
  }
  return r;
}

bool QuoteCorrectedSigma(const EstimationSummary& summary) {
  for (const std::string& w : summary.warnings) {
    if (w.find("quote the corrected sigma") != std::string::npos) return true;
  }
  return false;
}

std::vector<Paragraph> EstimationStatus(const EstimationSummary& s, const RunInfo& info) {
  std::vector<Paragraph> out;
  const bool prediction = s.method == EstimationKind::kPrediction;
  if (!s.converged()) {
    out.push_back(Text(std::string(prediction ? "The prediction's fit of the free initial states"
                                              : "The estimation") +
                           " did NOT converge: " + ToString(s.termination) + " (" + s.message +
                           ") after " + std::to_string(s.iterations) +
                           " iterations. The numbers below are where the run stopped, not a "
                           "maximum-likelihood estimate; their σ do not describe it.",
                       Emphasis::kError));
  } else if (prediction) {
    out.push_back(Text("A prediction: every model parameter held at its given value; " +
                           (s.iterations > 0 ? "the free initial states converged after " +
                                                   std::to_string(s.iterations) + " iterations (" +
                                                   s.message + ")."
                                             : std::string("nothing estimated.")),
                       Emphasis::kNote));
  } else {
    out.push_back(
        Text("Converged after " + std::to_string(s.iterations) + " iterations (" + s.message + ").",
             Emphasis::kNote));
  }
  for (const std::string& w : s.warnings) out.push_back(Text(w, Emphasis::kWarning));
  if (!s.deletions.empty()) {
    int samples = 0;
    for (const auto& d : s.deletions) samples += d.samples.samples;
    out.push_back(Text(std::to_string(s.deletions.size()) + " stretch(es) of measured samples (" +
                           std::to_string(samples) +
                           " samples) were deleted and not used; see \"Deleted samples\".",
                       Emphasis::kWarning));
  }
  std::string flagged;
  for (const SegmentFit& f : s.segment_fit) {
    if (f.flagged()) flagged += (flagged.empty() ? "" : ", ") + f.segment + " / " + f.output;
  }
  if (!flagged.empty()) {
    out.push_back(Text("Flagged record/output cells (RMS/σ > " + Num(kSegmentFitRmsLimit, 3) +
                           " or lag-1 autocorrelation > " + Num(kSegmentFitLag1Limit, 3) +
                           "): " + flagged + ".",
                       Emphasis::kWarning));
  }
  if (!s.dropped_directions.empty()) {
    out.push_back(Text("The information matrix has rank " + std::to_string(s.information_rank) +
                           " of " + std::to_string(s.information_size) + ": " +
                           std::to_string(s.dropped_directions.size()) +
                           " direction(s) are not identifiable from these data (see Estimates).",
                       Emphasis::kWarning));
  }
  for (const std::string& n : info.notes) out.push_back(Text(n, Emphasis::kNote));
  return out;
}

namespace {

std::string Flags(const ParameterEstimate& e) {
  std::string f;
  if (!e.free) f += "fixed ";
  if (e.at_bound) f += "at bound ";
  if (e.unidentifiable) f += "unidentifiable ";
  if (e.highly_correlated) f += "correlated ";
  if (e.instrument) f += "instrument ";
  if (!f.empty()) f.pop_back();
  return f;
}

Table EstimateTable(const std::vector<ParameterEstimate>& rows, bool quote_corrected,
                    bool with_deletion, const std::string& caption) {
  Table t;
  t.caption = caption;
  t.columns = {{"name", ""},         {"value", ""},       {"unit", ""},      {"start", ""},
               {"Cramér-Rao σ", ""}, {"corrected σ", ""}, {"σ quoted", "%"}, {"flags", ""}};
  if (with_deletion) t.columns.insert(t.columns.end() - 1, {"σ without deletion", ""});
  for (const ParameterEstimate& e : rows) {
    const double quoted = quote_corrected && std::isfinite(e.corrected_sigma) ? e.corrected_sigma
                                                                              : e.cramer_rao_sigma;
    const bool corrected_is_quoted = quote_corrected && std::isfinite(e.corrected_sigma);
    const double percent = std::abs(e.value) > 0.0 ? 100.0 * quoted / std::abs(e.value) : kNaN;
    std::vector<Cell> row;
    row.push_back({e.label(), Cell::Mark::kNone, std::nullopt});
    row.push_back({Num(e.value, 7), Cell::Mark::kNone, std::nullopt});
    row.push_back({e.unit.empty() ? "-" : e.unit, Cell::Mark::kNone, std::nullopt});
    row.push_back({Num(e.start_value, 7), Cell::Mark::kNone, std::nullopt});
    const bool any = std::isfinite(quoted);
    row.push_back({Num(e.cramer_rao_sigma),
                   any && !corrected_is_quoted ? Cell::Mark::kQuoted : Cell::Mark::kNone,
                   std::nullopt});
    row.push_back({Num(e.corrected_sigma),
                   any && corrected_is_quoted ? Cell::Mark::kQuoted : Cell::Mark::kNone,
                   std::nullopt});
    row.push_back({Num(percent, 3), Cell::Mark::kNone, std::nullopt});
    if (with_deletion) row.push_back({Num(e.sigma_without_deletion), Cell::Mark::kNone, {}});
    const std::string flags = Flags(e);
    const bool bad = e.at_bound || e.unidentifiable;
    row.push_back({flags,
                   bad ? Cell::Mark::kError
                       : (e.highly_correlated ? Cell::Mark::kWarning : Cell::Mark::kNone),
                   std::nullopt});
    t.rows.push_back(std::move(row));
  }
  return t;
}

}  // namespace

Section EstimateSection(const EstimationSummary& s) {
  Section sec;
  sec.title = "Estimates";
  const bool corrected = QuoteCorrectedSigma(s);
  bool with_deletion = false;
  for (const auto* list : {&s.parameters, &s.initial_states}) {
    for (const ParameterEstimate& e : *list) {
      with_deletion = with_deletion || std::isfinite(e.sigma_without_deletion);
    }
  }
  if (s.method == EstimationKind::kPrediction) {
    sec.Add(
        Text("A prediction holds every model parameter at its given value (no σ); only "
             "free initial states are estimated, with their Cramér-Rao σ."));
  } else if (corrected) {
    sec.Add(Text(
        "σ quoted: the corrected σ (Morelli & Klein, for coloured residuals), marked in bold. The "
        "summary asks for it because some corrected σ exceeds twice its Cramér-Rao σ: the "
        "residuals are coloured, and the Cramér-Rao σ, which assume white residuals, are too "
        "small.",
        Emphasis::kWarning));
  } else {
    bool any_corrected = false;
    for (const ParameterEstimate& e : s.parameters) {
      any_corrected = any_corrected || std::isfinite(e.corrected_sigma);
    }
    sec.Add(Text(std::string("σ quoted: the Cramér-Rao σ = √(M⁻¹)_jj, marked in bold. ") +
                 (any_corrected
                      ? "The summary quotes the corrected σ (Morelli & Klein) instead only when "
                        "one exceeds twice its Cramér-Rao σ (coloured residuals); here none does."
                      : "The corrected σ (Morelli & Klein, for coloured residuals) was not "
                        "computed for this run.")));
  }
  sec.Add(EstimateTable(s.parameters, corrected, with_deletion, "Model parameters"));
  if (!s.initial_states.empty()) {
    sec.Add(EstimateTable(s.initial_states, corrected, with_deletion, "Initial states"));
  }
  // Correlation heat map of the free variables.
  const Eigen::Index n = s.correlation.rows();
  if (n > 0 && n == s.correlation.cols() && static_cast<size_t>(n) == s.free_labels.size()) {
    Table t;
    t.caption =
        "Correlation matrix of the free variables (blue −1, white 0, red +1; |ρ| > 0.9 "
        "marked)";
    t.columns.push_back({"", ""});
    for (const std::string& l : s.free_labels) t.columns.push_back({l, ""});
    for (Eigen::Index i = 0; i < n; ++i) {
      std::vector<Cell> row{{s.free_labels[static_cast<size_t>(i)], Cell::Mark::kNone, {}}};
      for (Eigen::Index j = 0; j < n; ++j) {
        const double r = s.correlation(i, j);
        const bool high = i != j && std::abs(r) > 0.9;
        row.push_back({Num(r, 2), high ? Cell::Mark::kWarning : Cell::Mark::kNone,
                       std::isfinite(r) ? std::optional<double>(r) : std::nullopt});
      }
      t.rows.push_back(std::move(row));
    }
    sec.Add(t);
  }
  if (!s.high_correlations.empty()) {
    std::string pairs;
    for (const std::string& h : s.high_correlations) pairs += (pairs.empty() ? "" : "; ") + h;
    sec.Add(Text("Highly correlated pairs: " + pairs + ".", Emphasis::kWarning));
  }
  if (s.dropped_directions.empty()) {
    if (s.method != EstimationKind::kPrediction) {
      sec.Add(Text("Identifiability: the information matrix has full rank (" +
                   std::to_string(s.information_rank) + " of " +
                   std::to_string(s.information_size) + "); no direction was dropped."));
    }
  } else {
    Table t;
    t.caption = "Unidentifiable (dropped) directions of the information matrix: rank " +
                std::to_string(s.information_rank) + " of " + std::to_string(s.information_size);
    t.columns = {{"#", ""}, {"direction (combination of the free variables)", ""}};
    for (size_t i = 0; i < s.dropped_directions.size(); ++i) {
      t.rows.push_back({{std::to_string(i + 1), Cell::Mark::kNone, {}},
                        {s.dropped_directions[i], Cell::Mark::kError, {}}});
    }
    sec.Add(t);
  }
  // Noise covariance.
  const Eigen::Index ny = s.noise_covariance.rows();
  if (ny > 0 && ny == s.noise_covariance.cols()) {
    Table t;
    const bool innovation = s.noise_covariance_source == NoiseCovarianceSource::kRelaxedInnovation;
    t.caption = std::string(innovation ? "Innovation covariance (steady-state filter)"
                                       : "Measurement-noise covariance R") +
                ", det = " + Num(s.noise_determinant, 6);
    t.columns = {{"output", ""}, {"unit", ""}, {"σ_i = √R_ii", ""}};
    for (Eigen::Index j = 0; j < ny; ++j)
      t.columns.push_back({"R[·, " + At(s.output_names, static_cast<size_t>(j)) + "]", ""});
    for (Eigen::Index i = 0; i < ny; ++i) {
      std::vector<std::string> row{At(s.output_names, static_cast<size_t>(i)),
                                   At(s.output_units, static_cast<size_t>(i)),
                                   Num(std::sqrt(s.noise_covariance(i, i)), 5)};
      for (Eigen::Index j = 0; j < ny; ++j) row.push_back(Num(s.noise_covariance(i, j), 5));
      t.AddRow(row);
    }
    sec.Add(t);
  }
  return sec;
}

Section FitSection(const EstimationSummary& s) {
  Section sec;
  sec.title = "Fit";
  if (!s.fit.empty()) {
    Table t;
    t.caption = "Fit per output, over all records";
    t.columns = {
        {"output", ""},   {"unit", ""}, {"N", ""},        {"residual RMS", ""},
        {"Theil U", "-"}, {"R²", "-"},  {"lag-1 r", "-"}, {"outside ±1.96/√N", "fraction"}};
    for (size_t i = 0; i < s.fit.size(); ++i) {
      const OutputFit& f = s.fit[i];
      std::vector<Cell> row;
      row.push_back({f.name, Cell::Mark::kNone, {}});
      row.push_back({At(s.output_units, i), Cell::Mark::kNone, {}});
      row.push_back({std::to_string(f.num_samples), Cell::Mark::kNone, {}});
      row.push_back({Num(f.residual_rms, 4), Cell::Mark::kNone, {}});
      row.push_back({Num(f.theil_inequality, 3),
                     f.theil_inequality > 0.3 ? Cell::Mark::kWarning : Cell::Mark::kNone,
                     {}});
      row.push_back({Num(f.coefficient_of_determination, 4), Cell::Mark::kNone, {}});
      row.push_back(
          {Num(f.autocorrelation_lag1, 3),
           f.autocorrelation_lag1 > kSegmentFitLag1Limit ? Cell::Mark::kWarning : Cell::Mark::kNone,
           {}});
      row.push_back({Num(f.autocorrelation_outside_band, 3) + " of " + std::to_string(f.max_lag),
                     Cell::Mark::kNone,
                     {}});
      t.rows.push_back(std::move(row));
    }
    sec.Add(t);
  }
  if (!s.segment_fit.empty()) {
    Table t;
    std::string reference;
    switch (s.segment_fit.front().noise_reference) {
      case FitNoiseReference::kOwnEstimate:
        reference =
            "σ is this run's own estimate, so RMS/σ is relative (1 pooled by "
            "construction)";
        break;
      case FitNoiseReference::kGiven:
        reference = "σ is the given noise";
        break;
      case FitNoiseReference::kIdentification:
        reference = "σ is the identification's noise, so RMS/σ is absolute";
        break;
    }
    t.caption =
        "Fit per record and output in noise-σ units (" + reference + "); flagged cells marked";
    t.columns = {{"record", ""}, {"output", ""},  {"N", ""},        {"RMS", ""},    {"σ", ""},
                 {"RMS/σ", "-"}, {"mean/σ", "-"}, {"lag-1 r", "-"}, {"flagged", ""}};
    for (const SegmentFit& f : s.segment_fit) {
      const Cell::Mark m = f.flagged() ? Cell::Mark::kWarning : Cell::Mark::kNone;
      t.rows.push_back({{f.segment, Cell::Mark::kNone, {}},
                        {f.output, Cell::Mark::kNone, {}},
                        {std::to_string(f.num_samples), Cell::Mark::kNone, {}},
                        {Num(f.residual_rms), Cell::Mark::kNone, {}},
                        {Num(f.noise_sigma), Cell::Mark::kNone, {}},
                        {Num(f.rms_over_noise, 3),
                         f.rms_over_noise > kSegmentFitRmsLimit ? m : Cell::Mark::kNone,
                         {}},
                        {Num(f.mean_residual_over_noise, 3), Cell::Mark::kNone, {}},
                        {Num(f.autocorrelation_lag1, 3),
                         f.autocorrelation_lag1 > kSegmentFitLag1Limit ? m : Cell::Mark::kNone,
                         {}},
                        {f.flagged() ? "yes" : "", m, {}}});
    }
    sec.Add(t);
  }
  return sec;
}

Section IterationSection(const EstimationSummary& s) {
  Section sec;
  sec.title = "Iterations";
  if (s.log.empty()) {
    sec.Add(Text(s.method == EstimationKind::kPrediction
                     ? "No iterations: the prediction has no free initial state to fit."
                     : "The run recorded no iterations."));
    return sec;
  }
  Table t;
  t.caption = "Iteration history (iteration 0 is the start point)";
  t.columns = {{"iteration", ""},       {"cost J", ""},   {"det R", ""},
               {"relative change", ""}, {"halvings", ""}, {"LM λ", ""},
               {"relative step", ""},   {"step/σ", ""},   {"active bounds", ""}};
  std::vector<double> it, cost, detr, step, halvings;
  bool any_detr = false;
  for (const IterationRecord& r : s.log) {
    t.rows.push_back({{std::to_string(r.iteration), Cell::Mark::kNone, {}},
                      {Num(r.cost, 8), Cell::Mark::kNone, {}},
                      {Num(r.noise_determinant, 6), Cell::Mark::kNone, {}},
                      {Num(r.relative_change, 3), Cell::Mark::kNone, {}},
                      {std::to_string(r.step_halvings),
                       r.step_halvings > 0 ? Cell::Mark::kWarning : Cell::Mark::kNone,
                       {}},
                      {r.lm_lambda > 0 ? Num(r.lm_lambda, 2) : "-", Cell::Mark::kNone, {}},
                      {r.iteration > 0 ? Num(r.relative_step, 3) : "-", Cell::Mark::kNone, {}},
                      {Num(r.sigma_step, 3), Cell::Mark::kNone, {}},
                      {std::to_string(r.active_bounds.size()), Cell::Mark::kNone, {}}});
    it.push_back(r.iteration);
    cost.push_back(r.cost);
    detr.push_back(r.noise_determinant);
    any_detr = any_detr || (std::isfinite(r.noise_determinant) && r.noise_determinant > 0.0);
    step.push_back(r.iteration > 0 ? r.relative_step : kNaN);
    halvings.push_back(r.step_halvings);
  }
  sec.Add(t);
  Plot pc;
  pc.id = "iter-cost";
  pc.title = "Cost J against iteration";
  pc.x_label = "iteration";
  pc.y_label = "J [-]";
  pc.x = it;
  pc.series.push_back({"cost", cost, {}, {}, {}, false});
  pc.draw_points = true;
  sec.Add(pc);
  if (any_detr) {
    Plot pd = pc;
    pd.id = "iter-detr";
    pd.title = "det R against iteration (log scale)";
    pd.y_label = "det R";
    pd.series = {{"det R", detr, {}, {}, {}, false}};
    pd.log_y = true;
    sec.Add(pd);
  }
  Plot ps = pc;
  ps.id = "iter-step";
  ps.title = "Relative step max|Δp_j|/max(|p_j|, 1e-6) (log scale)";
  ps.y_label = "relative step [-]";
  ps.series = {{"relative step", step, {}, {}, {}, false}};
  ps.log_y = true;
  sec.Add(ps);
  Plot ph = pc;
  ph.id = "iter-halvings";
  ph.title = "Step halvings before each accepted step";
  ph.y_label = "halvings";
  ph.series = {{"halvings", halvings, {}, {}, {}, false}};
  sec.Add(ph);
  return sec;
}

Section DeletionSection(const EstimationSummary& s) {
  Section sec;
  sec.title = "Deleted samples";
  if (s.deletions.empty()) {
    sec.Add(Text("None: every measured sample was used."));
    return sec;
  }
  Table t;
  t.caption = "Samples the estimator did not use (failed-channel deletion)";
  t.columns = {{"record", ""}, {"channel", ""}, {"output", ""}, {"reason", ""},
               {"from", "s"},  {"to", "s"},     {"samples", ""}};
  for (const auto& d : s.deletions) {
    t.rows.push_back({{d.segment, Cell::Mark::kNone, {}},
                      {d.samples.channel, Cell::Mark::kNone, {}},
                      {At(s.output_names, static_cast<size_t>(std::max(d.samples.output, 0))),
                       Cell::Mark::kNone,
                       {}},
                      {d.samples.reason, Cell::Mark::kWarning, {}},
                      {Num(d.samples.begin_s, 6), Cell::Mark::kNone, {}},
                      {Num(d.samples.end_s, 6), Cell::Mark::kNone, {}},
                      {std::to_string(d.samples.samples), Cell::Mark::kNone, {}}});
  }
  sec.Add(t);
  return sec;
}

Section RecordSection(const EstimationSummary& s, const Segment& seg, int si, const RunInfo& info) {
  const size_t su = static_cast<size_t>(si);
  if (su >= s.model_outputs.size() || s.model_outputs[su].cols() != seg.num_samples() ||
      s.model_outputs[su].rows() != seg.measurements.rows()) {
    throw std::invalid_argument("report: segment '" + seg.name +
                                "' and the summary's model outputs disagree in size");
  }
  Section sec;
  sec.title = "Record " + seg.name;
  const int n = seg.num_samples();
  const std::vector<double> t = Vec(seg.time_s);
  const bool filter = s.method == EstimationKind::kFilterError;
  const bool innovation_cov =
      s.noise_covariance_source == NoiseCovarianceSource::kRelaxedInnovation;
  // The initial state the model ran from.
  std::string x0;
  for (const ParameterEstimate& e : s.initial_states) {
    if (e.segment != seg.name) continue;
    x0 += (x0.empty() ? "" : ", ") + e.name + " = " + Num(e.value, 6) +
          (e.unit.empty() ? "" : " " + e.unit) + (e.free ? " (estimated)" : "");
  }
  sec.Add(Text(std::to_string(n) + " samples, Δt = " + Num(seg.sample_time_s, 4) + " s, t = " +
               Num(n ? seg.time_s[0] : kNaN, 6) + " … " + Num(n ? seg.time_s[n - 1] : kNaN, 6) +
               " s. " + (filter ? "Model: the filter's predicted outputs. " : "") +
               (x0.empty() ? "" : "Initial state: " + x0 + ".")));
  for (const std::string& w : seg.warnings) sec.Add(Text(w, Emphasis::kWarning));
  const Eigen::MatrixXd& y = s.model_outputs[su];
  for (Eigen::Index i = 0; i < seg.measurements.rows(); ++i) {
    const std::string name = At(s.output_names, static_cast<size_t>(i));
    const std::string unit = At(s.output_units, static_cast<size_t>(i));
    const std::string id = "seg" + std::to_string(si) + "-out" + std::to_string(i);
    Section& out = sec.AddSection(name.empty() ? "output " + std::to_string(i) : name);
    std::vector<double> z(static_cast<size_t>(n)), model(static_cast<size_t>(n)),
        v(static_cast<size_t>(n));
    int deleted = 0;
    for (int k = 0; k < n; ++k) {
      const bool used = seg.output_used.size() == 0 || seg.output_used(i, k) != 0.0;
      deleted += used ? 0 : 1;
      z[static_cast<size_t>(k)] = used ? seg.measurements(i, k) : kNaN;
      model[static_cast<size_t>(k)] = y(i, k);
      v[static_cast<size_t>(k)] = used ? seg.measurements(i, k) - y(i, k) : kNaN;
    }
    const double sigma = i < s.noise_covariance.rows() && s.noise_covariance(i, i) > 0.0
                             ? std::sqrt(s.noise_covariance(i, i))
                             : kNaN;
    Plot fit;
    fit.id = id + "-fit";
    fit.title = name + ": measured and model";
    fit.x_label = "t [s]";
    fit.y_label = WithUnit(name, unit);
    fit.x = t;
    fit.series.push_back({"measured", z, {}, {}, {}, false});
    fit.series.push_back({filter ? "predicted" : "model", model, {}, {}, {}, false});
    if (deleted > 0) {
      fit.caption = std::to_string(deleted) + " deleted samples are left out of the measured line.";
    }
    out.Add(fit);
    Plot res;
    res.id = id + "-residual";
    res.title = name + (filter ? ": innovation" : ": residual") + " with ±2σ";
    res.x_label = "t [s]";
    res.y_label = WithUnit(filter ? "ν" : "z − y", unit);
    res.x = t;
    res.series.push_back({filter ? "innovation" : "residual", v, {}, {}, {}, false});
    res.series.push_back(Series::Band("±2σ", 0.0, 2.0 * sigma));
    res.caption = "σ = √R_ii = " + Num(sigma, 4) + (unit.empty() ? "" : " " + unit) +
                  (innovation_cov ? " (the innovation covariance)" : "") + ".";
    out.Add(res);
    out.Add(AutocorrelationPlot(
        id + "-acf", name + ": " + (filter ? "innovation" : "residual") + " autocorrelation", v));
    if (filter && innovation_cov && std::isfinite(sigma)) {
      Plot norm;
      norm.id = id + "-normalised";
      norm.title = name + ": normalised innovation ν/√B_ii";
      norm.x_label = "t [s]";
      norm.y_label = "ν/√B_ii [-]";
      norm.x = t;
      std::vector<double> nv = v;
      for (double& e : nv) e /= sigma;
      norm.series.push_back({"normalised innovation", nv, {}, {}, {}, false});
      norm.series.push_back(Series::Band("±2", 0.0, 2.0));
      norm.caption = "B = the steady-state innovation covariance; N(0, 1) for a consistent filter.";
      out.Add(norm);
    }
  }
  if (filter && !innovation_cov) {
    sec.Add(
        Text("Normalised innovations need the filter's innovation covariance, which this "
             "filter's summary does not keep (its R is the measurement noise); the report "
             "of `mlid smooth` with this result plots them per sample.",
             Emphasis::kNote));
  }
  if (seg.inputs.rows() > 0) {
    Section& in = sec.AddSection("Inputs");
    for (Eigen::Index j = 0; j < seg.inputs.rows(); ++j) {
      std::string name = At(info.input_names, static_cast<size_t>(j));
      if (name.empty()) name = "input " + std::to_string(j);
      const std::string unit = At(info.input_units, static_cast<size_t>(j));
      Plot p;
      p.id = "seg" + std::to_string(si) + "-in" + std::to_string(j);
      p.title = "input " + name;
      p.x_label = "t [s]";
      p.y_label = WithUnit(name, unit);
      p.x = t;
      p.series.push_back({name, Row(seg.inputs, j), {}, {}, {}, false});
      p.height_px = 160;
      in.Add(p);
    }
  }
  return sec;
}

Document EstimationReport(const EstimationSummary& s, const std::vector<Segment>& segments,
                          const RunInfo& info) {
  Document d;
  d.title = info.title.empty() ? std::string("mlid: ") + ToString(s.method) : info.title;
  d.lines = info.lines;
  d.lines.push_back(std::string("method: ") + ToString(s.method) + "; " +
                    std::to_string(segments.size()) + " record(s), " +
                    std::to_string(s.num_samples) + " samples; wall time " + Num(s.wall_time_s, 3) +
                    " s");
  d.status = EstimationStatus(s, info);
  Section& brief = d.AddSection("Summary");
  brief.Add(Paragraph{s.BriefReport(), Emphasis::kNormal, true});
  d.sections.push_back(EstimateSection(s));
  d.sections.push_back(FitSection(s));
  d.sections.push_back(IterationSection(s));
  d.sections.push_back(DeletionSection(s));
  for (size_t k = 0; k < segments.size(); ++k) {
    d.sections.push_back(RecordSection(s, segments[k], static_cast<int>(k), info));
  }
  return d;
}

Document SmootherReport(const std::vector<Segment>& segments,
                        const std::vector<ExtendedKalmanResult>& results,
                        const SmootherNames& names, const RunInfo& info) {
  if (segments.size() != results.size()) {
    throw std::invalid_argument("report: SmootherReport needs one filter result per segment");
  }
  Document d;
  d.title = info.title.empty() ? "mlid smooth" : info.title;
  d.lines = info.lines;
  int failed = 0;
  for (size_t s = 0; s < segments.size(); ++s) {
    if (!results[s].ok() || !results[s].smoothed) {
      ++failed;
      d.status.push_back(Text("Segment '" + segments[s].name + "': the filter failed (" +
                                  ToString(results[s].status) + ": " + results[s].message +
                                  "); nothing of it is smoothed.",
                              Emphasis::kError));
    }
  }
  if (failed == 0) {
    d.status.push_back(Text("Every segment filtered and smoothed.", Emphasis::kNote));
  }
  for (const std::string& n : info.notes) d.status.push_back(Text(n, Emphasis::kNote));
  for (size_t s = 0; s < segments.size(); ++s) {
    const Segment& seg = segments[s];
    const ExtendedKalmanResult& r = results[s];
    Section& sec = d.AddSection("Record " + seg.name);
    sec.Add(Paragraph{r.BriefReport(), r.ok() ? Emphasis::kNormal : Emphasis::kError, true});
    if (!r.ok() || !r.smoothed) continue;
    const int n = seg.num_samples();
    const std::vector<double> t = Vec(seg.time_s);
    const std::string sid = "seg" + std::to_string(s);
    Section& states = sec.AddSection("Smoothed states");
    for (Eigen::Index j = 0; j < r.smoothed_states.rows(); ++j) {
      const std::string name = At(names.states, static_cast<size_t>(j));
      Plot p;
      p.id = sid + "-state" + std::to_string(j);
      p.title = name + ": smoothed x̂(k|N) ± σ";
      p.x_label = "t [s]";
      p.y_label = WithUnit(name, At(names.state_units, static_cast<size_t>(j)));
      p.x = t;
      Series x{name, Row(r.smoothed_states, j), {}, {}, {}, false};
      x.band.resize(static_cast<size_t>(n));
      for (int k = 0; k < n; ++k) {
        x.band[static_cast<size_t>(k)] =
            static_cast<size_t>(k) < r.smoothed_covariances.size()
                ? std::sqrt(std::max(r.smoothed_covariances[static_cast<size_t>(k)](j, j), 0.0))
                : kNaN;
      }
      p.series.push_back(std::move(x));
      p.caption = "The band is ±σ, σ = √P(k|N)_jj.";
      states.Add(p);
    }
    Section& innov = sec.AddSection("Innovations");
    for (Eigen::Index i = 0; i < r.innovations.rows(); ++i) {
      const std::string name = At(names.outputs, static_cast<size_t>(i));
      const std::string unit = At(names.output_units, static_cast<size_t>(i));
      Plot p;
      p.id = sid + "-out" + std::to_string(i) + "-innovation";
      p.title = name + ": innovation ν with ±2√B_ii";
      p.x_label = "t [s]";
      p.y_label = WithUnit("ν " + name, unit);
      p.x = t;
      p.series.push_back({"innovation", Row(r.innovations, i), {}, {}, {}, false});
      Series band;
      band.name = "±2√B_ii";
      band.constant = 0.0;
      band.band.resize(static_cast<size_t>(n));
      for (int k = 0; k < n; ++k) {
        const size_t ku = static_cast<size_t>(k);
        band.band[ku] = ku < r.innovation_covariances.size()
                            ? 2.0 * std::sqrt(std::max(r.innovation_covariances[ku](i, i), 0.0))
                            : kNaN;
      }
      p.series.push_back(std::move(band));
      innov.Add(p);
      Plot q;
      q.id = sid + "-out" + std::to_string(i) + "-normalised";
      q.title = name + ": normalised innovation ν/√B_ii";
      q.x_label = "t [s]";
      q.y_label = "ν/√B_ii [-]";
      q.x = t;
      q.series.push_back(
          {"normalised innovation", Row(r.normalised_innovations, i), {}, {}, {}, false});
      q.series.push_back(Series::Band("±2", 0.0, 2.0));
      if (static_cast<size_t>(i) < r.innovation_ratio_exceedances.size()) {
        q.caption = std::to_string(r.innovation_ratio_exceedances[static_cast<size_t>(i)]) +
                    " samples beyond the 3σ test ratio.";
      }
      innov.Add(q);
    }
    Plot nis;
    nis.id = sid + "-nis";
    nis.title = "Normalised innovation squared νᵀB⁻¹ν";
    nis.x_label = "t [s]";
    nis.y_label = "NIS [-]";
    nis.x = t;
    nis.series.push_back({"NIS", Vec(r.normalised_innovation_squared), {}, {}, {}, false});
    Series mean;
    mean.name = "mean";
    mean.constant = r.mean_normalised_innovation_squared;
    nis.series.push_back(mean);
    nis.caption = "χ²(" + std::to_string(r.innovations.rows()) +
                  ") for a consistent filter: mean ≈ " + std::to_string(r.innovations.rows()) +
                  "; here " + Num(r.mean_normalised_innovation_squared, 4) + ".";
    innov.Add(nis);
  }
  return d;
}

Document AeroDatabaseReport(const AeroDatabaseSummary& s, const RunInfo& info) {
  Document d;
  d.title = info.title.empty() ? "mlid aerodb" : info.title;
  d.lines = info.lines;
  int filled = 0, jumps = 0;
  for (const AeroDatabaseFlag& f : s.flags) {
    (f.kind == AeroDatabaseFlag::Kind::kFilled ? filled : jumps) += 1;
  }
  int failed_unfilled = 0;
  for (const AeroDatabaseCell& c : s.cells) {
    for (size_t k = 0; k < c.values.size(); ++k) {
      if (!std::isfinite(c.values[k]) || !std::isfinite(c.sigmas[k])) {
        ++failed_unfilled;
        break;
      }
    }
  }
  if (failed_unfilled > 0) {
    d.status.push_back(Text(std::to_string(failed_unfilled) +
                                " cell(s) have no value and could not be filled; the database "
                                "is not exportable.",
                            Emphasis::kError));
  }
  if (filled > 0) {
    d.status.push_back(Text(std::to_string(filled) +
                                " cell(s) were filled from their neighbours, not estimated "
                                "(marked \"filled\" in the plots and the cell table).",
                            Emphasis::kWarning));
  }
  if (jumps > 0) {
    d.status.push_back(Text(std::to_string(jumps) +
                                " jump flag(s): neighbouring estimates differ by more than k√(σ₁² "
                                "+ σ₂²) (marked \"jump\" in the plots).",
                            Emphasis::kWarning));
  }
  if (filled == 0 && jumps == 0 && failed_unfilled == 0) {
    d.status.push_back(Text("Every cell estimated; no jump flagged.", Emphasis::kNote));
  }
  for (const std::string& n : info.notes) d.status.push_back(Text(n, Emphasis::kNote));
  Section& brief = d.AddSection("Summary");
  brief.Add(Paragraph{s.BriefReport(), Emphasis::kNormal, true});
  if (!s.flags.empty()) {
    Table t;
    t.caption = "Flags";
    t.columns = {{"kind", ""},       {"derivative", ""}, {"cell", ""},   {"other cell", ""},
                 {"difference", ""}, {"bound", ""},      {"message", ""}};
    for (const AeroDatabaseFlag& f : s.flags) {
      const bool jump = f.kind == AeroDatabaseFlag::Kind::kJump;
      t.rows.push_back({{jump ? "jump" : "filled", Cell::Mark::kWarning, {}},
                        {f.derivative, Cell::Mark::kNone, {}},
                        {std::to_string(f.cell), Cell::Mark::kNone, {}},
                        {f.other_cell >= 0 ? std::to_string(f.other_cell) : "", {}, {}},
                        {jump ? Num(f.difference) : "", Cell::Mark::kNone, {}},
                        {jump ? Num(f.bound) : "", Cell::Mark::kNone, {}},
                        {f.message, Cell::Mark::kNone, {}}});
    }
    brief.Add(t);
  }
  {
    Table t;
    t.caption = "Cells";
    t.columns.push_back({"cell", ""});
    for (const GridVariable& g : s.grid) t.columns.push_back({g.name, ""});
    t.columns.push_back({"status", ""});
    t.columns.push_back({"iterations", ""});
    for (const std::string& der : s.derivatives) t.columns.push_back({der, ""});
    t.columns.push_back({"failure", ""});
    for (size_t c = 0; c < s.cells.size(); ++c) {
      const AeroDatabaseCell& cell = s.cells[c];
      const bool is_filled = cell.status == CellStatus::kFilled;
      std::vector<Cell> row{{std::to_string(c), Cell::Mark::kNone, {}}};
      for (double v : cell.condition) row.push_back({Num(v, 6), Cell::Mark::kNone, {}});
      row.push_back(
          {ToString(cell.status), is_filled ? Cell::Mark::kWarning : Cell::Mark::kNone, {}});
      row.push_back({std::to_string(cell.iterations), Cell::Mark::kNone, {}});
      for (size_t k = 0; k < s.derivatives.size(); ++k) {
        const double v = k < cell.values.size() ? cell.values[k] : kNaN;
        const double sg = k < cell.sigmas.size() ? cell.sigmas[k] : kNaN;
        row.push_back({Num(v, 5) + " ± " + Num(sg, 3),
                       std::isfinite(v) ? Cell::Mark::kNone : Cell::Mark::kError,
                       {}});
      }
      row.push_back({cell.failure, Cell::Mark::kNone, {}});
      t.rows.push_back(std::move(row));
    }
    brief.Add(t);
  }
  // Strides of the flat cell index (last grid variable fastest).
  const size_t nv = s.grid.size();
  std::vector<size_t> stride(nv, 1);
  for (size_t v = nv; v-- > 1;) stride[v - 1] = stride[v] * s.grid[v].breakpoints.size();
  auto index_of = [&](const std::vector<size_t>& at) {
    size_t c = 0;
    for (size_t v = 0; v < nv; ++v) c += at[v] * stride[v];
    return c;
  };
  for (size_t k = 0; k < s.derivatives.size(); ++k) {
    const std::string& der = s.derivatives[k];
    Section& sec = d.AddSection("Derivative " + der);
    std::vector<bool> jump_cell(s.cells.size(), false);
    bool any_jump = false;
    for (const AeroDatabaseFlag& f : s.flags) {
      if (f.kind != AeroDatabaseFlag::Kind::kJump || f.derivative != der) continue;
      for (int c : {f.cell, f.other_cell}) {
        if (c >= 0 && static_cast<size_t>(c) < jump_cell.size()) {
          jump_cell[static_cast<size_t>(c)] = true;
          any_jump = true;
        }
      }
    }
    bool any_filled = false;
    for (const AeroDatabaseCell& c : s.cells)
      any_filled = any_filled || c.status == CellStatus::kFilled;
    for (size_t v = 0; v < nv; ++v) {
      const std::vector<double>& bp = s.grid[v].breakpoints;
      if (bp.size() < 2) continue;
      Plot p;
      p.kind = Plot::Kind::kErrorBars;
      p.id = "der" + std::to_string(k) + "-var" + std::to_string(v);
      p.title = der + " against " + s.grid[v].name;
      p.x_label = s.grid[v].name;
      p.y_label = der;
      p.x = bp;
      p.draw_points = true;
      Series filled_marks{"filled", std::vector<double>(bp.size(), kNaN), {}, {}, {}, true};
      filled_marks.band.assign(bp.size(), kNaN);
      Series jump_marks{"jump", std::vector<double>(bp.size(), kNaN), {}, {}, {}, true};
      jump_marks.band.assign(bp.size(), kNaN);
      // One series per combination of the other variables' breakpoints.
      size_t combos = 1;
      for (size_t w = 0; w < nv; ++w) combos *= w == v ? 1 : s.grid[w].breakpoints.size();
      for (size_t m = 0; m < combos; ++m) {
        std::vector<size_t> at(nv, 0);
        size_t rest = m;
        std::string label;
        for (size_t w = nv; w-- > 0;) {
          if (w == v) continue;
          const size_t nb = s.grid[w].breakpoints.size();
          at[w] = rest % nb;
          rest /= nb;
        }
        for (size_t w = 0; w < nv; ++w) {
          if (w == v) continue;
          label += (label.empty() ? "" : ", ") + s.grid[w].name + " = " +
                   Num(s.grid[w].breakpoints[at[w]], 6);
        }
        Series line{label.empty() ? der : label, {}, {}, {}, {}, false};
        for (size_t b = 0; b < bp.size(); ++b) {
          at[v] = b;
          const size_t c = index_of(at);
          const AeroDatabaseCell* cell = c < s.cells.size() ? &s.cells[c] : nullptr;
          const double val = cell && k < cell->values.size() ? cell->values[k] : kNaN;
          const double sg = cell && k < cell->sigmas.size() ? cell->sigmas[k] : kNaN;
          line.y.push_back(val);
          line.band.push_back(sg);
          if (cell && cell->status == CellStatus::kFilled && combos == 1) {
            filled_marks.y[b] = val;
            filled_marks.band[b] = sg;
          }
          if (c < jump_cell.size() && jump_cell[c] && combos == 1) {
            jump_marks.y[b] = val;
            jump_marks.band[b] = sg;
          }
        }
        p.series.push_back(std::move(line));
      }
      // With several lines a marker at one x cannot tell which line it belongs to; the
      // markers then mark the x at which some cell is filled / jumps, at that cell's value.
      if (combos > 1) {
        for (size_t b = 0; b < bp.size(); ++b) {
          for (size_t m = 0; m < combos; ++m) {
            std::vector<size_t> at(nv, 0);
            size_t rest = m;
            for (size_t w = nv; w-- > 0;) {
              if (w == v) continue;
              const size_t nb = s.grid[w].breakpoints.size();
              at[w] = rest % nb;
              rest /= nb;
            }
            at[v] = b;
            const size_t c = index_of(at);
            if (c >= s.cells.size() || k >= s.cells[c].values.size()) continue;
            if (s.cells[c].status == CellStatus::kFilled && !std::isfinite(filled_marks.y[b])) {
              filled_marks.y[b] = s.cells[c].values[k];
              filled_marks.band[b] = s.cells[c].sigmas[k];
            }
            if (jump_cell[c] && !std::isfinite(jump_marks.y[b])) {
              jump_marks.y[b] = s.cells[c].values[k];
              jump_marks.band[b] = s.cells[c].sigmas[k];
            }
          }
        }
      }
      if (any_filled) p.series.push_back(std::move(filled_marks));
      if (any_jump) p.series.push_back(std::move(jump_marks));
      p.caption =
          "Bars are ±σ. Marker series: \"filled\" at filled cells, \"jump\" at cells in a "
          "jump flag of this derivative (with several lines, at the first such cell of "
          "each grid value).";
      sec.Add(p);
    }
  }
  return d;
}

}  // namespace report
}  // namespace mlid
