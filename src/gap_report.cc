// SPDX-License-Identifier: Apache-2.0
// The report of `mlid gap` (docs/gap.md, "The report"): the memo's staged programme —
// the airplane's records, the same records flown in the simulator, the plan (the ranked,
// accepted fixes with their evidence), and the simulator after the fixes — as a report
// document (report.h), written as one self-contained HTML file and its Markdown twin.
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "mlid/gap.h"
#include "mlid/report.h"

namespace mlid {
namespace {

using report::Cell;
using report::Emphasis;
using report::Paragraph;
using report::Plot;
using report::Series;
using report::Table;

Cell Text(const std::string& text, Cell::Mark mark = Cell::Mark::kNone) {
  Cell c;
  c.text = text;
  c.mark = mark;
  return c;
}

Series Line(const std::string& name, std::vector<double> y) {
  Series s;
  s.name = name;
  s.y = std::move(y);
  return s;
}

Paragraph Para(const std::string& text, Emphasis emphasis = Emphasis::kNormal) {
  Paragraph p;
  p.text = text;
  p.emphasis = emphasis;
  return p;
}

std::string Format(const char* format, double value) {
  char text[64];
  std::snprintf(text, sizeof text, format, value);
  return text;
}

std::vector<double> Row(const Eigen::MatrixXd& m, int i) {
  std::vector<double> out(static_cast<size_t>(m.cols()));
  for (Eigen::Index k = 0; k < m.cols(); ++k) out[static_cast<size_t>(k)] = m(i, k);
  return out;
}

Table CellTable(const std::string& caption, const std::vector<SegmentFit>& fits) {
  Table t;
  t.caption = caption;
  t.columns = {{"record", ""},
               {"channel", ""},
               {"samples", ""},
               {"RMS/σ", "-"},
               {"mean/σ", "-"},
               {"r1", "-"},
               {"excess (RMS/σ)² − 1", "-"},
               {"flagged", ""}};
  for (const SegmentFit& f : fits) {
    const Cell::Mark mark = f.flagged() ? Cell::Mark::kWarning : Cell::Mark::kNone;
    t.rows.push_back({Text(f.segment), Text(f.output), Text(std::to_string(f.num_samples)),
                      Text(report::TableNumber(f.rms_over_noise), mark),
                      Text(report::TableNumber(f.mean_residual_over_noise)),
                      Text(report::TableNumber(f.autocorrelation_lag1), mark),
                      Text(report::TableNumber(f.rms_over_noise * f.rms_over_noise - 1.0)),
                      Text(f.flagged() ? "yes" : "")});
  }
  return t;
}

std::string Parameters(const GapCandidate& k) {
  std::string out;
  for (const GapParameter& p : k.parameters) {
    char text[160];
    std::snprintf(text, sizeof text, "%s%s = %.5g ± %.2g", out.empty() ? "" : ", ", p.name.c_str(),
                  p.value, p.std_dev);
    out += text;
  }
  return out;
}

Table CandidateTable(const GapSummary& g, const std::string& caption, bool accepted_only) {
  Table t;
  t.caption = caption;
  t.columns = {{"step", ""},      {"effect", ""}, {"target", ""},   {"estimate", ""},
               {"ΔBIC", "-"},     {"score", "-"}, {"proof G", "-"}, {"residual r1", "-"},
               {"input xc", "-"}, {"status", ""}};
  for (const GapCandidate& k : g.candidates) {
    if (accepted_only && !k.accepted) continue;
    std::string status = k.accepted ? "accepted" : "";
    if (!k.ambiguous_with.empty()) {
      status = "ambiguous with";
      for (const std::string& a : k.ambiguous_with) status += " " + a;
    }
    if (!k.converged) status += (status.empty() ? "" : "; ") + std::string("not converged");
    const Cell::Mark mark = k.accepted                  ? Cell::Mark::kQuoted
                            : !k.ambiguous_with.empty() ? Cell::Mark::kWarning
                                                        : Cell::Mark::kNone;
    t.rows.push_back({Text(std::to_string(k.step)), Text(k.effect, mark), Text(k.target, mark),
                      Text(Parameters(k)), Text(report::TableNumber(k.delta_bic, 6), mark),
                      Text(report::TableNumber(k.score, 6)), Text(report::TableNumber(k.proof_gap)),
                      Text(report::TableNumber(k.residual_r1, 2)),
                      Text(report::TableNumber(k.input_cross_correlation, 2)), Text(status)});
  }
  return t;
}

// Per record and channel: the airplane, the simulator and the simulator with the fixes,
// and the residual of each in a strip with the ±2σ band.
void RecordPlots(const GapSummary& g, const GapHistory& h, report::Section* section) {
  const std::vector<double> t(h.time_s.data(), h.time_s.data() + h.time_s.size());
  const bool corrected = h.corrected.rows() == h.measured.rows() && h.corrected.cols() > 0;
  const bool flown = h.simulator.rows() == h.measured.rows() && h.simulator.cols() > 0;
  for (int i = 0; i < h.measured.rows(); ++i) {
    const std::string& name = g.output_names[static_cast<size_t>(i)];
    Plot overlay;
    overlay.id = "record-" + h.record + "-" + name;
    overlay.title = name + ", " + h.record + " (" + ToString(h.role) + ")";
    overlay.x_label = "t [s]";
    overlay.y_label = name + " [SI]";
    overlay.x = t;
    overlay.series.push_back(Line("airplane", Row(h.measured, i)));
    if (flown) overlay.series.push_back(Line("simulator", Row(h.simulator, i)));
    if (corrected) overlay.series.push_back(Line("simulator + fixes", Row(h.corrected, i)));
    overlay.caption =
        "The airplane's record against the simulator flown from the record's "
        "initial state through its commands" +
        std::string(corrected ? ", and with the accepted terms." : ".");
    section->Add(overlay);
    if (!flown) continue;
    Plot strip;
    strip.id = "residual-" + h.record + "-" + name;
    strip.title = "residual " + name + ", " + h.record;
    strip.x_label = "t [s]";
    strip.y_label = name + " residual [SI]";
    strip.x = t;
    strip.height_px = 160;
    strip.series.push_back(Line("airplane − simulator", Row(h.measured - h.simulator, i)));
    if (corrected) {
      strip.series.push_back(
          Line("airplane − (simulator + fixes)", Row(h.measured - h.corrected, i)));
    }
    const double sigma = i < g.noise_sigma.size() ? g.noise_sigma[i] : std::nan("");
    if (std::isfinite(sigma)) strip.series.push_back(Series::Band("±2σ noise", 0.0, 2.0 * sigma));
    strip.caption = "Residuals; the band is twice the noise σ (" + Format("%.3g", sigma) +
                    "): a residual inside it is noise.";
    section->Add(strip);
  }
  if (h.inputs.rows() > 0) {
    Plot inputs;
    inputs.id = "inputs-" + h.record;
    inputs.title = "commands, " + h.record;
    inputs.x_label = "t [s]";
    inputs.y_label = "command [SI]";
    inputs.x = t;
    inputs.height_px = 160;
    for (int j = 0; j < h.inputs.rows(); ++j) {
      const Eigen::RowVectorXd u = h.inputs.row(j);
      if (u.maxCoeff() > u.minCoeff()) {
        inputs.series.push_back(Line(g.input_names[static_cast<size_t>(j)], Row(h.inputs, j)));
      }
    }
    if (!inputs.series.empty()) section->Add(inputs);
  }
}

// "4.00–5.96 s: 3.01 σ (alpha −1.5 to 1.4 deg)".
std::string WindowText(const GapLocation& l) {
  if (l.worst_window < 0) return "-";
  const GapLocation::Window& w = l.windows[static_cast<size_t>(l.worst_window)];
  std::string text = Format("%.2f", w.start_s) + "–" + Format("%.2f", w.end_s) +
                     " s: " + Format("%.3g", w.rms_over_noise) + " σ";
  for (size_t r = 0; r < w.regime.size(); ++r) {
    const bool angle = w.regime[r] == "alpha" || w.regime[r] == "beta";
    const double to = angle ? 180.0 / M_PI : 1.0;
    text += (r == 0 ? " (" : ", ") + w.regime[r] + " " +
            Format("%.3g", to * w.regime_min[static_cast<Eigen::Index>(r)]) + " to " +
            Format("%.3g", to * w.regime_max[static_cast<Eigen::Index>(r)]) + (angle ? " deg" : "");
  }
  return text + (w.regime.empty() ? "" : ")");
}

std::string BandText(const GapLocation& l) {
  if (l.worst_band < 0) return "-";
  const GapLocation::Band& b = l.bands[static_cast<size_t>(l.worst_band)];
  return Format("%.3g", b.low_hz) + "–" + Format("%.3g", b.high_hz) +
         " Hz: " + Format("%.3g", b.power_over_noise) + " × noise";
}

// Where the residuals of the given cells live: the worst window (with its regime) and the
// worst band of each.
Table LocationTable(const std::string& caption, const std::vector<GapLocation>& cells,
                    const std::vector<int>& which) {
  Table t;
  t.caption = caption;
  t.columns = {{"record", ""}, {"channel", ""}, {"worst window: RMS/σ", ""}, {"worst band", ""}};
  for (int k : which) {
    const GapLocation& l = cells[static_cast<size_t>(k)];
    t.rows.push_back({Text(l.record), Text(l.output), Text(WindowText(l), Cell::Mark::kWarning),
                      Text(BandText(l), Cell::Mark::kWarning)});
  }
  return t;
}

// Per record: each channel's residual power per octave band, over the noise's.
void BandPlot(const GapSummary& g, const std::string& record, report::Section* section) {
  Plot plot;
  plot.id = "bands-" + record;
  plot.title = "residual power per octave band, " + record;
  plot.x_label = "band centre [Hz]";
  plot.y_label = "power / σ² [-]";
  plot.log_y = true;
  plot.draw_points = true;
  plot.height_px = 180;
  for (const GapLocation& l : g.simulator_location) {
    if (l.record != record || l.bands.empty()) continue;
    if (plot.x.empty()) {
      for (const GapLocation::Band& b : l.bands) {
        plot.x.push_back(b.low_hz > 0.0 ? std::sqrt(b.low_hz * b.high_hz) : 0.5 * b.high_hz);
      }
    }
    if (l.bands.size() != plot.x.size()) continue;
    std::vector<double> y;
    for (const GapLocation::Band& b : l.bands) y.push_back(b.power_over_noise);
    plot.series.push_back(Line(l.output, y));
  }
  if (plot.series.empty()) return;
  plot.caption =
      "The simulator's residual: its periodogram averaged over each octave band, in units of "
      "the noise variance; white noise at the noise level reads 1 in every band.";
  section->Add(plot);
}

}  // namespace

void WriteGapReport(const GapSummary& g, const std::string& html_path,
                    const std::vector<std::string>& lines) {
  report::Document doc;
  doc.title = "mlid gap: where the simulator misses the airplane, and why";
  doc.lines = lines;
  char head[300];
  std::snprintf(head, sizeof head,
                "Verdict: %s. Proof gap G = %.3f before, %.3f after (significant above %.3f).",
                g.verdict.c_str(), g.gap_before, g.gap_after, g.gap_limit);
  const bool trouble = g.verdict == "unexplained" || g.verdict == "ambiguous";
  doc.status.push_back(Para(head, trouble ? Emphasis::kWarning : Emphasis::kNote));
  if (g.verdict == "unexplained" && !g.accepted.empty()) {
    doc.status.push_back(Para("The accepted terms explain " +
                                  Format("%.0f", 100.0 * g.explained_fraction) +
                                  " % of the proof gap; what remains is significant: see the "
                                  "proof records after the fixes.",
                              Emphasis::kWarning));
  }
  for (const GapAmbiguity& a : g.ambiguities) {
    for (size_t r = 0; r < a.suggestions.size(); ++r) {
      const GapCandidate& x = g.candidates[static_cast<size_t>(a.candidates[0])];
      const GapCandidate& y = g.candidates[static_cast<size_t>(a.candidates[r + 1])];
      doc.status.push_back(Para("Ambiguous at step " + std::to_string(a.step) + ": " + x.effect +
                                    " " + x.target + " and " + y.effect + " " + y.target +
                                    " explain the identify records equally well. To separate "
                                    "them, fly " +
                                    a.suggestions[r] + ".",
                                Emphasis::kWarning));
    }
  }
  if (g.turbulent()) {
    const GapCandidate& t = *g.turbulence;
    std::string f;
    for (const GapParameter& p : t.parameters) {
      f += (f.empty() ? "" : ", ") + p.name + " = " + Format("%.3g", p.value) + " ± " +
           Format("%.2g", p.std_dev);
    }
    doc.status.push_back(
        Para("The records are turbulent (process noise on " + t.target + ": " + f + ", ΔBIC " +
                 Format("%.1f", t.delta_bic) +
                 "): every candidate was fitted by the filter-error method, and the proof "
                 "figures after are the filter's innovations over their predicted spread. "
                 "Turbulence is the air the records were flown in, not a fault of the "
                 "simulator.",
             Emphasis::kNote));
  }
  if (!g.derivative_fit_converged) {
    doc.status.push_back(
        Para("The derivative fit on the identify records did not converge: its derivatives "
             "below are not estimates.",
             Emphasis::kError));
  }

  // 1. The airplane's records.
  report::Section& baseline = doc.AddSection("1. Baseline: the airplane's records");
  Table records;
  records.caption =
      "Records and their roles: identify records find and fit the effects; "
      "proof records are never fitted and only show whether the gap shrinks.";
  records.columns = {{"record", ""}, {"role", ""}, {"samples", ""}, {"trim check", ""}};
  for (size_t s = 0; s < g.histories.size(); ++s) {
    std::string trim = "-";
    if (s < g.trim.size() && !g.trim[s].states.empty()) {
      trim = "x0 from a line over the " + std::to_string(g.trim[s].lead_samples) +
             " samples before the inputs move:";
      for (const GapTrim::State& x : g.trim[s].states) {
        trim += " " + x.name + " " + Format("%.6g", x.first_sample) + " → " +
                Format("%.6g", x.lead_fit);
      }
    }
    records.rows.push_back({Text(g.histories[s].record), Text(ToString(g.histories[s].role)),
                            Text(std::to_string(g.histories[s].time_s.size())), Text(trim)});
  }
  baseline.Add(records);
  Table sigma;
  sigma.caption =
      "The noise level σ of each channel, the unit of every ratio in this "
      "report: the smaller of the measurements' third-difference level and the "
      "fits' √R̂_ii on the identify records.";
  sigma.columns = {{"channel", ""}, {"σ", "SI"}, {"third differences", "SI"}};
  for (int i = 0; i < g.noise_sigma.size(); ++i) {
    const double d =
        i < g.noise_sigma_differences.size() ? g.noise_sigma_differences[i] : std::nan("");
    sigma.rows.push_back({Text(g.output_names[static_cast<size_t>(i)]),
                          Text(report::TableNumber(g.noise_sigma[i])),
                          Text(report::TableNumber(d))});
  }
  baseline.Add(sigma);

  // 2. The same records flown in the simulator.
  report::Section& flown = doc.AddSection("2. The same records flown in the simulator");
  flown.Add(CellTable("Per record and channel, in noise σ: flagged where RMS/σ > 1.5 or r1 > 0.9.",
                      g.simulator_fit));
  Table derivatives;
  derivatives.caption =
      "The simulator's derivatives against those identified on the identify "
      "records (Cramér-Rao σ); |z| above the limit differs. An unmodelled "
      "effect moves derivatives too: the plan below says why.";
  derivatives.columns = {{"derivative", ""}, {"simulator", ""}, {"identified", ""},
                         {"σ", ""},          {"z", "-"},        {"differs", ""}};
  for (const GapDerivative& d : g.derivatives) {
    const Cell::Mark mark = d.differs ? Cell::Mark::kWarning : Cell::Mark::kNone;
    derivatives.rows.push_back(
        {Text(d.name, mark), Text(report::TableNumber(d.simulator, 5)),
         Text(report::TableNumber(d.identified, 5)), Text(report::TableNumber(d.sigma, 3)),
         Text(report::TableNumber(d.z, 3), mark), Text(d.differs ? "yes" : "")});
  }
  flown.Add(derivatives);
  {
    std::vector<int> flagged;
    for (size_t k = 0; k < g.simulator_fit.size() && k < g.simulator_location.size(); ++k) {
      if (g.simulator_fit[k].flagged()) flagged.push_back(static_cast<int>(k));
    }
    if (!flagged.empty()) {
      flown.Add(LocationTable(
          "Where the simulator misses: the flagged cells' worst time window (with the flight "
          "regime over it) and worst octave band.",
          g.simulator_location, flagged));
    }
  }
  for (const GapHistory& h : g.histories) {
    report::Section& record =
        flown.AddSection("Record " + h.record + " (" + ToString(h.role) + ")");
    RecordPlots(g, h, &record);
    BandPlot(g, h.record, &record);
  }

  // 3. The plan.
  report::Section& plan = doc.AddSection("3. The plan: the fixes and their evidence");
  plan.Add(
      Para("Each candidate is one term added to the simulator and fitted on the identify records; "
           "ΔBIC < −margin favours it, and it is accepted only if the proof records' gap G also "
           "shrinks by half its significance level. Forward selection repeats on top of the "
           "accepted terms (docs/gap.md)."));
  if (g.accepted.empty()) {
    plan.Add(Para("Nothing was accepted.", Emphasis::kNote));
  } else {
    plan.Add(CandidateTable(g, "The accepted terms, in the order selection took them.", true));
  }
  plan.Add(CandidateTable(g, "Every candidate fitted, by step, ranked by ΔBIC.", false));

  // 4. The simulator after the fixes.
  report::Section& after = doc.AddSection("4. The simulator after the fixes (proof records)");
  after.Add(Para("G = mean over proof cells of (RMS/σ)² − 1: " + Format("%.3f", g.gap_before) +
                 " before, " + Format("%.3f", g.gap_after) + " after; significant above " +
                 Format("%.3f", g.gap_limit) + "."));
  after.Add(CellTable("Proof records before.", g.proof_before));
  after.Add(CellTable("Proof records after the accepted terms.", g.proof_after));
  for (const GapQualification& q : g.qualification) {
    if (q.rows.empty()) continue;
    Table t;
    t.caption = "Qualification figures of " + q.record +
                ": margin = |simulator − airplane| / tolerance (Part 60; 1 or less passes).";
    t.columns = {{"figure", ""},    {"unit", ""},    {"airplane", ""},       {"noise scatter", ""},
                 {"simulator", ""}, {"margin", "-"}, {"with the fixes", ""}, {"margin after", "-"},
                 {"tolerance", ""}, {"status", ""},  {"source", ""}};
    for (const GapQualification::Row& r : q.rows) {
      const auto mark = [&](double m) {
        return r.resolved && m > 1.0 ? Cell::Mark::kWarning : Cell::Mark::kNone;
      };
      const std::string status = !r.resolved             ? "the record cannot resolve the tolerance"
                                 : r.margin_after > 1.0  ? "fails"
                                 : r.margin_before > 1.0 ? "fails before, passes after"
                                                         : "passes";
      t.rows.push_back({Text(r.name), Text(r.unit), Text(report::TableNumber(r.airplane, 4)),
                        Text("±" + report::TableNumber(r.noise_scatter, 2)),
                        Text(report::TableNumber(r.simulator, 4)),
                        Text(report::TableNumber(r.margin_before, 3), mark(r.margin_before)),
                        Text(report::TableNumber(r.corrected, 4)),
                        Text(report::TableNumber(r.margin_after, 3), mark(r.margin_after)),
                        Text("±" + report::TableNumber(r.allowed, 3)), Text(status),
                        Text(r.source)});
    }
    after.Add(t);
  }
  if (!g.unexplained_cells.empty()) {
    after.Add(LocationTable(
        "What is left lives here: the proof cells with the largest RMS/σ after the fixes.",
        g.AfterLocation(), g.unexplained_cells));
  }
  report::WriteReport(doc, html_path);
}

}  // namespace mlid
