// SPDX-License-Identifier: Apache-2.0
// The report room: the document's HTML and Markdown renderings (escaping, NaN in the data,
// empty sections, the errors) and the run-report builders on hand-made results.
#include "mlid/report.h"

#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>
#include <utility>

#include "mlid/error.h"
#include "mlid/report/run_reports.h"

namespace mlid {
namespace report {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

std::string TempPath(const std::string& name) {
  return ::testing::TempDir() + "mlid_report_test_" + name;
}

// A stand-in for dygraphs, so that the renderer is tested without the Debian package.
HtmlOptions FakeDygraphs() {
  HtmlOptions o;
  o.dygraphs_js = TempPath("dygraph.js");
  o.dygraphs_css = TempPath("dygraph.css");
  std::ofstream(o.dygraphs_js) << "var Dygraph=function(){};/* FAKE-DYGRAPHS-JS */\n"
                                  "//# sourceMappingURL=dygraph.min.js.map\n";
  std::ofstream(o.dygraphs_css) << ".dygraph-legend{} /* FAKE-DYGRAPHS-CSS */\n";
  return o;
}

std::string ReadAll(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// The JSON text of the page's data block.
std::string DataBlock(const std::string& html) {
  const std::string open = "<script type=\"application/json\" id=\"mlid-data\">";
  const size_t a = html.find(open);
  EXPECT_NE(a, std::string::npos);
  const size_t b = html.find("</script>", a);
  return html.substr(a + open.size(), b - a - open.size());
}

TEST(Report, EscapesHtmlAndJson) {
  EXPECT_EQ(EscapeHtml("a<b & \"c\" 'd'>"), "a&lt;b &amp; &quot;c&quot; &#39;d&#39;&gt;");
  EXPECT_EQ(JsonString("x\"</script>\\\n"), "\"x\\\"\\u003c/script\\u003e\\\\\\n\"");
  EXPECT_EQ(JsonNumber(kNaN), "null");
  EXPECT_EQ(JsonNumber(kInf), "null");
  EXPECT_EQ(JsonNumber(-kInf), "null");
  EXPECT_EQ(JsonNumber(1.0 / 3.0), "0.3333333");
  EXPECT_EQ(JsonNumber(1.0 / 3.0, 3), "0.333");
  EXPECT_EQ(TableNumber(kNaN), "-");
  EXPECT_EQ(TableNumber(2.0 / 3.0), "0.6667");
}

TEST(Report, NamesWithMarkupAreEscapedEverywhere) {
  Document d;
  d.title = "fit of <b>&\"x\"";
  d.status.push_back({"R < 0 & \"worse\"", Emphasis::kError, false});
  Section& s = d.AddSection("section <1>");
  Table t;
  t.caption = "caption <&>";
  t.columns = {{"name<", "m/s & \"more\""}};
  t.AddRow({"<script>alert(1)</script>"});
  s.Add(t);
  Plot p;
  p.id = "p1";
  p.title = "<i>plot</i>";
  p.x_label = "t [s]";
  p.y_label = "a<b";
  p.x = {0.0, 1.0};
  p.series.push_back({"</script><b>\"&", {1.0, 2.0}, {}, {}, {}, false});
  s.Add(p);
  const std::string html = RenderHtml(d, FakeDygraphs());
  for (const char* raw : {"<b>&\"x\"", "R < 0", "<1>", "<&>", "name<", "<script>alert",
                          "<i>plot</i>", "a<b", "</script><b>"}) {
    EXPECT_EQ(html.find(raw), std::string::npos) << "unescaped: " << raw;
  }
  EXPECT_NE(html.find("fit of &lt;b&gt;&amp;&quot;x&quot;"), std::string::npos);
  EXPECT_NE(html.find("&lt;script&gt;alert(1)&lt;/script&gt;"), std::string::npos);
  // In the data block the name is a JSON string that cannot close the script.
  EXPECT_NE(DataBlock(html).find("\"n\":\"\\u003c/script\\u003e\\u003cb\\u003e\\\"\\u0026\""),
            std::string::npos)
      << DataBlock(html);
  // The fake dygraphs are embedded, without their source-map comment.
  EXPECT_NE(html.find("FAKE-DYGRAPHS-JS"), std::string::npos);
  EXPECT_NE(html.find("FAKE-DYGRAPHS-CSS"), std::string::npos);
  EXPECT_EQ(html.find("sourceMappingURL"), std::string::npos);
  EXPECT_NE(html.find("<pre id=\"mlid-selfcheck\">"), std::string::npos);
}

TEST(Report, NonFiniteDataAreNullAndNumbersHaveSevenDigits) {
  Document d;
  Section& s = d.AddSection("data");
  Plot p;
  p.id = "p";
  p.x_label = "t [s]";
  p.x = {0.0, 0.1, 0.2, 0.3, 0.4};
  p.series.push_back({"z", {1.0, kNaN, kInf, -kInf, 3.14159265358979}, {}, {}, {}, false});
  p.series.push_back(Series::Band("±2σ", 0.0, 2.0 / 3.0));
  Series banded{"x", {1.0, 2.0, 3.0, 4.0, 5.0}, {}, {0.1, kNaN, 0.3, 0.4, 0.5}, {}, false};
  p.series.push_back(banded);
  s.Add(p);
  const std::string data = DataBlock(RenderHtml(d, FakeDygraphs()));
  EXPECT_NE(data.find("\"y\":[1,null,null,null,3.141593]"), std::string::npos) << data;
  EXPECT_NE(data.find("\"c\":0,\"bc\":0.6666667"), std::string::npos) << data;
  EXPECT_NE(data.find("\"b\":[0.1,null,0.3,0.4,0.5]"), std::string::npos) << data;
  EXPECT_EQ(data.find("nan"), std::string::npos);
  EXPECT_EQ(data.find("inf"), std::string::npos);
}

TEST(Report, EmptyDocumentAndEmptySectionsRender) {
  const std::string empty = RenderHtml(Document{}, FakeDygraphs());
  EXPECT_NE(empty.find("{\"plots\":[]}"), std::string::npos);
  EXPECT_NE(RenderMarkdown(Document{}).find("# "), std::string::npos);
  Document d;
  d.title = "t";
  d.AddSection("first").AddSection("nested, empty");
  d.AddSection("second");
  const std::string html = RenderHtml(d, FakeDygraphs());
  EXPECT_NE(html.find("<h2 id=\"s1\">first</h2>"), std::string::npos);
  EXPECT_NE(html.find("<h3 id=\"s1-1\">nested, empty</h3>"), std::string::npos);
  EXPECT_NE(html.find("<h2 id=\"s2\">second</h2>"), std::string::npos);
  EXPECT_NE(html.find("href=\"#s2\""), std::string::npos);  // the contents
  const std::string md = RenderMarkdown(d);
  EXPECT_NE(md.find("## first\n"), std::string::npos);
  EXPECT_NE(md.find("### nested, empty\n"), std::string::npos);
}

TEST(Report, PlotIdsAreAssignedAndBadPlotsAreRefused) {
  Document d;
  Section& s = d.AddSection("s");
  Plot p;
  p.x_label = "t";
  p.x = {0.0, 1.0};
  p.series.push_back({"a", {1.0, 2.0}, {}, {}, {}, false});
  s.Add(p);
  s.Add(p);
  const std::string html = RenderHtml(d, FakeDygraphs());
  EXPECT_NE(html.find("id=\"plot-1\""), std::string::npos);
  EXPECT_NE(html.find("id=\"plot-2\""), std::string::npos);

  Document dup = d;
  for (Block& b : dup.sections[0].blocks) std::get<Plot>(b).id = "same";
  EXPECT_THROW(RenderHtml(dup, FakeDygraphs()), std::invalid_argument);
  Document shortseries = d;
  std::get<Plot>(shortseries.sections[0].blocks[0]).series[0].y = {1.0};
  EXPECT_THROW(RenderHtml(shortseries, FakeDygraphs()), std::invalid_argument);
  EXPECT_THROW(RenderMarkdown(shortseries), std::invalid_argument);
  Document twice = d;
  std::get<Plot>(twice.sections[0].blocks[0])
      .series.push_back({"a", {1.0, 2.0}, {}, {}, {}, false});
  EXPECT_THROW(RenderHtml(twice, FakeDygraphs()), std::invalid_argument);
  Document wide;
  Table t;
  t.columns = {{"one", ""}};
  t.AddRow({"1", "2"});
  wide.AddSection("w").Add(t);
  EXPECT_THROW(RenderHtml(wide, FakeDygraphs()), std::invalid_argument);
}

TEST(Report, MissingDygraphsIsAClearError) {
  HtmlOptions o;
  o.dygraphs_js = TempPath("no-such-dir/dygraph.min.js");
  o.dygraphs_css = TempPath("no-such-dir/dygraph.min.css");
  try {
    RenderHtml(Document{}, o);
    FAIL() << "no error";
  } catch (const InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("no-such-dir/dygraph.min.js"), std::string::npos) << m;
    EXPECT_NE(m.find("libjs-dygraphs"), std::string::npos) << m;
  }
  // A file that would close its <script> is refused rather than embedded.
  HtmlOptions bad = FakeDygraphs();
  std::ofstream(bad.dygraphs_js) << "var s='</script>';";
  EXPECT_THROW(RenderHtml(Document{}, bad), InputError);
}

TEST(Report, MarkdownTwinHasTablesWithUnitsStatusAndPlotLines) {
  Document d;
  d.title = "HFB | fit";
  d.lines = {"command: mlid estimate x.toml"};
  d.status.push_back({"did not converge", Emphasis::kError, false});
  d.status.push_back({"coloured residuals", Emphasis::kWarning, false});
  Section& s = d.AddSection("Estimates");
  s.Add(Paragraph{"plain text with *stars*", Emphasis::kNormal, false});
  s.Add(Paragraph{"line 1\nline 2", Emphasis::kNormal, true});
  Table t;
  t.caption = "Model parameters";
  t.columns = {{"name", ""}, {"value", "1/s"}, {"σ", "1/s"}};
  t.rows.push_back({{"CL|alpha", Cell::Mark::kNone, {}},
                    {"4.5", Cell::Mark::kNone, {}},
                    {"0.1", Cell::Mark::kQuoted, {}}});
  t.rows.push_back({{"Cm0", Cell::Mark::kNone, {}}, {"-0.1", Cell::Mark::kWarning, {}}});
  s.Add(t);
  Plot p;
  p.title = "q: measured and model";
  p.x_label = "t [s]";
  p.y_label = "q [rad/s]";
  p.x = {0.0, 0.1, 0.2};
  p.series.push_back({"measured", {1, 2, 3}, {}, {}, {}, false});
  p.series.push_back({"model", {1, 2, 3}, {}, {}, {}, false});
  p.caption = "three samples";
  s.Add(p);
  const std::string md = RenderMarkdown(d);
  EXPECT_NE(md.find("# HFB | fit\n"), std::string::npos) << md;
  EXPECT_NE(md.find("> **Error:** did not converge"), std::string::npos) << md;
  EXPECT_NE(md.find("> **Warning:** coloured residuals"), std::string::npos) << md;
  EXPECT_NE(md.find("plain text with \\*stars\\*"), std::string::npos) << md;
  EXPECT_NE(md.find("```\nline 1\nline 2\n```"), std::string::npos) << md;
  EXPECT_NE(md.find("| name | value [1/s] | σ [1/s] |\n| :--- | ---: | ---: |\n"),
            std::string::npos)
      << md;
  EXPECT_NE(md.find("| CL\\|alpha | 4.5 | **0.1** |"), std::string::npos) << md;
  EXPECT_NE(md.find("| Cm0 | -0.1 (!) |  |"), std::string::npos) << md;
  EXPECT_NE(md.find("- plot (in the HTML): *q: measured and model* — q [rad/s] against t [s], 3 "
                    "points; measured, model. three samples"),
            std::string::npos)
      << md;
  EXPECT_EQ(md.find("<"), std::string::npos);

  EXPECT_EQ(MarkdownPath("out/fit.html"), "out/fit.md");
  EXPECT_EQ(MarkdownPath("fit.HTM"), "fit.md");
  EXPECT_EQ(MarkdownPath("a.b/fit"), "a.b/fit.md");
  const std::string html_path = TempPath("twin.html");
  WriteReport(d, html_path, FakeDygraphs());
  EXPECT_EQ(ReadAll(TempPath("twin.md")), md);
  EXPECT_EQ(ReadAll(html_path), RenderHtml(d, FakeDygraphs()));
  EXPECT_THROW(WriteReport(d, TempPath("no-such-dir/r.html"), FakeDygraphs()), InputError);
}

TEST(RunReports, AutocorrelationOfAKnownSequence) {
  EXPECT_EQ(AutocorrelationLags(601), kMaxAutocorrelationLag);
  EXPECT_EQ(AutocorrelationLags(10), 9);
  EXPECT_EQ(AutocorrelationLags(0), 0);
  // v = (1, −1, 1, −1): mean 0, r0 = 4, r1 = −3, r2 = 2, r3 = −1.
  const std::vector<double> r = Autocorrelation({1.0, -1.0, 1.0, -1.0}, 3);
  ASSERT_EQ(r.size(), 4u);
  EXPECT_DOUBLE_EQ(r[0], 1.0);
  EXPECT_DOUBLE_EQ(r[1], -0.75);
  EXPECT_DOUBLE_EQ(r[2], 0.5);
  EXPECT_DOUBLE_EQ(r[3], -0.25);
  // A deleted sample (NaN) takes out its pairs: (2, NaN, 2, 0) has mean 4/3.
  const std::vector<double> g = Autocorrelation({2.0, kNaN, 2.0, 0.0}, 2);
  const double a = 2.0 / 3.0, c = -4.0 / 3.0;
  EXPECT_NEAR(g[1], (a * c) / (2 * a * a + c * c), 1e-15);
  EXPECT_NEAR(g[2], (a * a) / (2 * a * a + c * c), 1e-15);
  for (double x : Autocorrelation({0.0, 0.0}, 1)) EXPECT_TRUE(std::isnan(x));
}

EstimationSummary SmallSummary() {
  EstimationSummary s;
  s.method = EstimationKind::kOutputError;
  s.termination = TerminationType::kConverged;
  s.message = "done";
  s.iterations = 2;
  ParameterEstimate a;
  a.name = "Z<alpha>";
  a.value = -1.5;
  a.start_value = -1.0;
  a.free = true;
  a.cramer_rao_sigma = 0.01;
  a.corrected_sigma = 0.05;
  a.unit = "1/s";
  ParameterEstimate b = a;
  b.name = "M_q";
  b.corrected_sigma = 0.011;
  s.parameters = {a, b};
  ParameterEstimate x;
  x.kind = ParameterEstimate::Kind::kInitialState;
  x.name = "q";
  x.segment = "rec";
  x.value = 0.01;
  x.free = true;
  x.cramer_rao_sigma = 0.001;
  s.initial_states = {x};
  s.free_labels = {"Z<alpha>", "M_q", "x0[rec].q"};
  s.correlation = Eigen::MatrixXd::Identity(3, 3);
  s.correlation(0, 1) = s.correlation(1, 0) = -0.95;
  s.information_rank = 3;
  s.information_size = 3;
  s.output_names = {"q"};
  s.output_units = {"rad/s"};
  s.noise_covariance = Eigen::MatrixXd::Constant(1, 1, 0.04);
  s.noise_determinant = 0.04;
  s.segment_names = {"rec"};
  for (int i = 0; i <= 2; ++i) {
    IterationRecord r;
    r.iteration = i;
    r.cost = 10.0 - i;
    r.noise_determinant = 0.1 / (i + 1);
    r.relative_step = 0.1;
    s.log.push_back(r);
  }
  Eigen::MatrixXd y(1, 5);
  y << 0.0, 0.1, 0.2, 0.3, 0.4;
  s.model_outputs = {y};
  s.num_samples = 5;
  return s;
}

Segment SmallSegment() {
  Segment seg;
  seg.name = "rec";
  seg.sample_time_s = 0.1;
  seg.time_s = Eigen::VectorXd::LinSpaced(5, 0.0, 0.4);
  seg.inputs = Eigen::MatrixXd::Ones(2, 5);
  seg.measurements = Eigen::MatrixXd(1, 5);
  seg.measurements << 0.05, 0.05, 0.25, 0.0, 0.5;
  seg.output_used = Eigen::MatrixXd::Ones(1, 5);
  seg.output_used(0, 3) = 0.0;  // a deleted sample
  return seg;
}

const Table* FindTable(const Section& s, const std::string& caption) {
  for (const Block& b : s.blocks) {
    if (const Table* t = std::get_if<Table>(&b); t && t->caption == caption) return t;
  }
  return nullptr;
}

std::map<std::string, const Plot*> Plots(const std::vector<Section>& sections,
                                         std::map<std::string, const Plot*> out = {}) {
  for (const Section& s : sections) {
    for (const Block& b : s.blocks) {
      if (const Plot* p = std::get_if<Plot>(&b)) out[p->id] = p;
    }
    out = Plots(s.subsections, out);
  }
  return out;
}

TEST(RunReports, TheQuotedSigmaIsTheOneTheSummaryAsksFor) {
  EstimationSummary s = SmallSummary();
  EXPECT_FALSE(QuoteCorrectedSigma(s));
  const Section white = EstimateSection(s);
  const Table* t = FindTable(white, "Model parameters");
  ASSERT_NE(t, nullptr);
  EXPECT_EQ(t->columns[4].name, "Cramér-Rao σ");
  EXPECT_EQ(t->rows[0][4].mark, Cell::Mark::kQuoted);
  EXPECT_EQ(t->rows[0][5].mark, Cell::Mark::kNone);
  EXPECT_EQ(t->rows[0][6].text, "0.667");  // 100 × 0.01 / 1.5 %

  s.warnings.push_back(
      "the corrected sigma (Morelli-Klein, for coloured residuals) is up to 5 times the "
      "Cramer-Rao sigma (Z<alpha>): quote the corrected sigma; the Cramer-Rao sigma assume white "
      "residuals");
  EXPECT_TRUE(QuoteCorrectedSigma(s));
  const Section sec = EstimateSection(s);
  t = FindTable(sec, "Model parameters");
  ASSERT_NE(t, nullptr);
  EXPECT_EQ(t->rows[0][4].mark, Cell::Mark::kNone);
  EXPECT_EQ(t->rows[0][5].mark, Cell::Mark::kQuoted);
  EXPECT_EQ(t->rows[0][6].text, "3.33");  // 100 × 0.05 / 1.5 %
  const Paragraph& why = std::get<Paragraph>(sec.blocks[0]);
  EXPECT_EQ(why.emphasis, Emphasis::kWarning);
  EXPECT_NE(why.text.find("corrected σ"), std::string::npos);
  // The heat map marks |ρ| > 0.9 and colours by ρ.
  const Table* heat = nullptr;
  for (const Block& b : sec.blocks) {
    if (const Table* x = std::get_if<Table>(&b); x && x->caption.rfind("Correlation", 0) == 0) {
      heat = x;
    }
  }
  ASSERT_NE(heat, nullptr);
  EXPECT_EQ(heat->rows[0][2].mark, Cell::Mark::kWarning);
  ASSERT_TRUE(heat->rows[0][2].heat.has_value());
  EXPECT_DOUBLE_EQ(*heat->rows[0][2].heat, -0.95);
}

TEST(RunReports, ANonConvergedFitIsStatedFirst) {
  EstimationSummary s = SmallSummary();
  s.termination = TerminationType::kMaxIterations;
  s.message = "50 iterations";
  s.warnings = {"a bound is held"};
  s.dropped_directions = {"0.7 CL0 + 0.7 CL_V"};
  s.information_rank = 2;
  EstimationSummary::Deletion del;
  del.segment = "rec";
  del.samples.channel = "q_meas";
  del.samples.output = 0;
  del.samples.reason = "wild";
  del.samples.samples = 1;
  s.deletions = {del};
  const std::vector<Paragraph> status = EstimationStatus(s, RunInfo{});
  ASSERT_GE(status.size(), 4u);
  EXPECT_EQ(status[0].emphasis, Emphasis::kError);
  EXPECT_NE(status[0].text.find("did NOT converge"), std::string::npos);
  EXPECT_NE(status[0].text.find("50 iterations"), std::string::npos);
  EXPECT_EQ(status[1].text, "a bound is held");
  EXPECT_NE(status[2].text.find("deleted"), std::string::npos);
  EXPECT_NE(status[3].text.find("rank 2 of 3"), std::string::npos);
  const std::string md = RenderMarkdown(EstimationReport(s, {SmallSegment()}, RunInfo{}));
  EXPECT_LT(md.find("did NOT converge"), md.find("## Summary"));
  EXPECT_NE(md.find("| rec | q_meas | q | wild (!) |"), std::string::npos) << md;
}

TEST(RunReports, EstimationReportPlotsEveryOutputResidualAndInput) {
  const EstimationSummary s = SmallSummary();
  RunInfo info;
  info.input_names = {"de", "thrust"};
  info.input_units = {"rad", "N"};
  const Document d = EstimationReport(s, {SmallSegment()}, info);
  const auto plots = Plots(d.sections);
  for (const char* id : {"iter-cost", "iter-detr", "iter-step", "iter-halvings", "seg0-out0-fit",
                         "seg0-out0-residual", "seg0-out0-acf", "seg0-in0", "seg0-in1"}) {
    EXPECT_EQ(plots.count(id), 1u) << id;
  }
  EXPECT_EQ(plots.size(), 9u);
  const Plot& fit = *plots.at("seg0-out0-fit");
  EXPECT_EQ(fit.y_label, "q [rad/s]");
  EXPECT_TRUE(std::isnan(fit.series[0].y[3]));  // the deleted sample is no point
  const Plot& res = *plots.at("seg0-out0-residual");
  EXPECT_NEAR(res.series[0].y[2], 0.05, 1e-15);
  ASSERT_TRUE(res.series[1].band_constant.has_value());
  EXPECT_DOUBLE_EQ(*res.series[1].band_constant, 2.0 * 0.2);  // 2σ, σ = √0.04
  const Plot& acf = *plots.at("seg0-out0-acf");
  EXPECT_EQ(acf.x.size(), 4u);  // 4 samples used: lags 0 … 3
  EXPECT_DOUBLE_EQ(*acf.series[1].band_constant, 1.96 / 2.0);
  EXPECT_EQ(plots.at("seg0-in1")->y_label, "thrust [N]");
  EXPECT_EQ(plots.at("iter-cost")->x.size(), 3u);
  // It renders.
  EXPECT_NO_THROW(RenderHtml(d, FakeDygraphs()));

  Segment wrong = SmallSegment();
  wrong.time_s.resize(4);
  EXPECT_THROW(RecordSection(s, wrong, 0, info), std::invalid_argument);
}

TEST(RunReports, AeroDatabaseReportDrawsEachDerivativeAgainstEachGridVariable) {
  AeroDatabaseSummary s;
  s.grid = {{"mach", {0.3, 0.5}}, {"altitude_m", {0.0, 1000.0, 2000.0}}};
  s.derivatives = {"CL_alpha"};
  for (int c = 0; c < 6; ++c) {
    AeroDatabaseCell cell;
    cell.condition = {s.grid[0].breakpoints[c / 3], s.grid[1].breakpoints[c % 3]};
    cell.values = {5.0 + 0.1 * c};
    cell.sigmas = {0.01};
    cell.status = c == 4 ? CellStatus::kFilled : CellStatus::kEstimated;
    s.cells.push_back(cell);
  }
  AeroDatabaseFlag filled;
  filled.kind = AeroDatabaseFlag::Kind::kFilled;
  filled.derivative = "CL_alpha";
  filled.cell = 4;
  filled.message = "cell 4 filled";
  s.flags = {filled};
  const Document d = AeroDatabaseReport(s, RunInfo{});
  ASSERT_FALSE(d.status.empty());
  EXPECT_EQ(d.status[0].emphasis, Emphasis::kWarning);
  const auto plots = Plots(d.sections);
  ASSERT_EQ(plots.size(), 2u);
  const Plot& by_mach = *plots.at("der0-var0");
  EXPECT_EQ(by_mach.kind, Plot::Kind::kErrorBars);
  EXPECT_EQ(by_mach.x.size(), 2u);
  ASSERT_EQ(by_mach.series.size(), 4u);  // three altitudes and the "filled" markers
  EXPECT_EQ(by_mach.series[1].name, "altitude_m = 1000");
  EXPECT_DOUBLE_EQ(by_mach.series[1].y[1], 5.4);  // cell 4: mach 0.5, 1000 m
  EXPECT_EQ(by_mach.series[3].name, "filled");
  EXPECT_DOUBLE_EQ(by_mach.series[3].y[1], 5.4);
  EXPECT_TRUE(std::isnan(by_mach.series[3].y[0]));
  const Plot& by_altitude = *plots.at("der0-var1");
  EXPECT_EQ(by_altitude.x.size(), 3u);
  EXPECT_EQ(by_altitude.series.size(), 3u);  // two Mach numbers and the markers
  EXPECT_DOUBLE_EQ(by_altitude.series[0].band[2], 0.01);
  EXPECT_NO_THROW(RenderHtml(d, FakeDygraphs()));
}

// `mlid CMD` with stderr captured: exit status and what it said.
std::pair<int, std::string> Cli(const std::string& args) {
  const std::string err = TempPath("cli.err");
  const int rc = std::system((std::string(MLID_CLI_PATH) + " " + args + " 2> " + err).c_str());
  return {WIFEXITED(rc) ? WEXITSTATUS(rc) : -1, ReadAll(err)};
}

TEST(ReportCli, ABadReportPathOrMissingDygraphsIsRefusedBeforeTheRun) {
  const std::string case_path = std::string(MLID_SOURCE_DIR) + "/examples/hfb320/estimate.toml";
  const std::string result = TempPath("never.json");
  std::remove(result.c_str());
  auto [rc, err] = Cli("estimate " + case_path + " -q --out " + result + " --report " +
                       TempPath("no-such-dir/fit.html"));
  EXPECT_EQ(rc, 1) << err;
  EXPECT_NE(err.find("cannot write report"), std::string::npos) << err;
  EXPECT_NE(err.find("no-such-dir"), std::string::npos) << err;
  EXPECT_FALSE(std::ifstream(result).good()) << "the run went ahead";
  const std::string missing = "MLID_DYGRAPHS_DIR=" + TempPath("no-dygraphs") + " ";
  const int status =
      std::system((missing + MLID_CLI_PATH + " estimate " + case_path + " -q --out " + result +
                   " --report " + TempPath("fit.html") + " 2> " + TempPath("cli.err"))
                      .c_str());
  err = ReadAll(TempPath("cli.err"));
  EXPECT_EQ(WIFEXITED(status) ? WEXITSTATUS(status) : -1, 1) << err;
  EXPECT_NE(err.find("no-dygraphs/dygraph.min.js"), std::string::npos) << err;
  EXPECT_NE(err.find("libjs-dygraphs"), std::string::npos) << err;
  EXPECT_FALSE(std::ifstream(result).good()) << "the run went ahead";
}

void Replace(std::string* text, const std::string& from, const std::string& to) {
  const size_t at = text->find(from);
  ASSERT_NE(at, std::string::npos) << from;
  text->replace(at, from.size(), to);
}

TEST(ReportCli, ARunThatDidNotConvergeSaysSoFirst) {
  // The HFB-320 example stopped after two iterations.
  const std::string dir = std::string(MLID_SOURCE_DIR) + "/examples/hfb320/";
  std::string text = ReadAll(dir + "estimate.toml");
  Replace(&text, "\"../models/hfb320.toml\"", "\"" + dir + "../models/hfb320.toml\"");
  Replace(&text, "\"hfb320_mapping.toml\"", "\"" + dir + "hfb320_mapping.toml\"");
  Replace(&text, "\"hfb320_3211.csv\"", "\"" + dir + "hfb320_3211.csv\"");
  Replace(&text, "max_iterations = 50", "max_iterations = 2");
  const std::string case_path = TempPath("two_iterations.toml");
  std::ofstream(case_path) << text;
  const std::string html = TempPath("two_iterations.html");
  const auto [rc, err] = Cli("estimate " + case_path + " -q --report " + html);
  EXPECT_EQ(rc, 3) << err;
  const std::string page = ReadAll(html);
  const size_t status = page.find("<div class=\"status\">");
  const size_t error =
      page.find("<p class=\"error\"><b>Error: </b>The estimation did NOT converge");
  ASSERT_NE(status, std::string::npos);
  ASSERT_NE(error, std::string::npos) << "no non-convergence error in the page";
  EXPECT_LT(status, error);
  EXPECT_LT(error, page.find("<section>"));
  const std::string md = ReadAll(TempPath("two_iterations.md"));
  EXPECT_NE(md.find("> **Error:** The estimation did NOT converge"), std::string::npos) << md;
  EXPECT_LT(md.find("did NOT converge"), md.find("## Summary"));
}

}  // namespace
}  // namespace report
}  // namespace mlid
