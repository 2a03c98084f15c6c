// SPDX-License-Identifier: Apache-2.0
// The reports of `mlid estimate`, `smooth`, `aerodb` and `gap` opened in a real browser
// (headless Chromium): the page must draw without script errors, and each plot must hold
// the series and points the test expects from the case, the result and the database it
// computes itself. The page writes what the Dygraph objects hold into
// <pre id="mlid-selfcheck"> (docs/report.md); the test reads it from Chromium's
// --dump-dom and keeps a screenshot under build/Testing/ as an artefact.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "mlid/aerodb/aero_database.h"
#include "mlid/case_file.h"
#include "mlid/report.h"
#include "mlid/report/run_reports.h"

namespace {

namespace fs = std::filesystem;

const std::string kCli = MLID_CLI_PATH;
const std::string kChromium = MLID_CHROMIUM_PATH;
const std::string kSource = MLID_SOURCE_DIR;
const std::string kTesting = MLID_TESTING_DIR;
const std::string kShared = MLID_SHARED_DATA_DIR;

// What one plot holds: series (columns less x) and points (rows).
struct Counts {
  int series = 0;
  int points = 0;
  bool operator==(const Counts& o) const { return series == o.series && points == o.points; }
};
std::ostream& operator<<(std::ostream& out, const Counts& c) {
  return out << c.series << " series x " << c.points << " points";
}

struct SelfCheck {
  bool drawn = false;
  std::vector<std::string> errors;
  std::map<std::string, Counts> plots;
  std::string dom;
};

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

int RunCommand(const std::string& command) {
  const int rc = std::system(command.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

std::string Quote(const std::string& s) { return "'" + s + "'"; }

std::string Unescape(std::string s) {
  for (const auto& [from, to] : {std::pair<std::string, std::string>{"&lt;", "<"},
                                 {"&gt;", ">"},
                                 {"&quot;", "\""},
                                 {"&amp;", "&"}}) {
    for (size_t at = s.find(from); at != std::string::npos; at = s.find(from, at + to.size())) {
      s.replace(at, from.size(), to);
    }
  }
  return s;
}

std::string ChromiumCommand(const std::string& profile) {
  // Root in a container: no sandbox; a profile of its own, so that parallel tests do not
  // share one.
  return Quote(kChromium) + " --headless --no-sandbox --disable-gpu --no-first-run " +
         "--disable-extensions --user-data-dir=" + Quote(profile) + " --virtual-time-budget=15000 ";
}

// Opens `html` in headless Chromium: the DOM after the scripts ran, read back, and a
// screenshot `png` of the top of the page (width 1400 px, `height` px). The two browsers
// run at once, each with its own profile: most of their time is start-up.
SelfCheck OpenInChromium(const std::string& html, const std::string& png, int height) {
  const std::string absolute = fs::absolute(html).string();
  const std::string dom_path = html + ".dom.html";
  const std::string url = Quote("file://" + absolute);
  const std::string log = Quote(html + ".chromium.log");
  fs::remove(png);
  const std::string screenshot = ChromiumCommand(html + ".chromium-shot") +
                                 "--hide-scrollbars --window-size=1400," + std::to_string(height) +
                                 " --screenshot=" + Quote(png) + " " + url + " > " +
                                 Quote(html + ".chromium-shot.log") + " 2>&1";
  const std::string dump = ChromiumCommand(html + ".chromium") + "--dump-dom " + url + " > " +
                           Quote(dom_path) + " 2> " + log;
  EXPECT_EQ(RunCommand(screenshot + " & " + dump + "; s=$?; wait; exit $s"), 0)
      << "chromium failed; see " << html << ".chromium.log";
  SelfCheck check;
  check.dom = ReadAll(dom_path);
  check.drawn = check.dom.find("data-mlid-drawn=\"1\"") != std::string::npos;
  const std::string open = "<pre id=\"mlid-selfcheck\">";
  const size_t a = check.dom.find(open);
  const size_t b = a == std::string::npos ? a : check.dom.find("</pre>", a);
  if (a == std::string::npos || b == std::string::npos) {
    ADD_FAILURE() << "no self-check element in the DOM of " << html;
    return check;
  }
  const std::string text = Unescape(check.dom.substr(a + open.size(), b - a - open.size()));
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const std::exception& e) {
    ADD_FAILURE() << "the self-check is not JSON (" << e.what() << "): '" << text << "'";
    return check;
  }
  for (const auto& e : j.at("errors")) check.errors.push_back(e.get<std::string>());
  for (const auto& p : j.at("plots")) {
    check.plots[p.at("id").get<std::string>()] = {p.at("series").get<int>(),
                                                  p.at("points").get<int>()};
  }
  return check;
}

// The drawn plots against the expected ones: the same ids, and for each the same counts.
void ExpectPlots(const SelfCheck& check, const std::map<std::string, Counts>& expected) {
  EXPECT_TRUE(check.drawn) << "the page did not finish drawing";
  EXPECT_TRUE(check.errors.empty()) << "script errors: " << ::testing::PrintToString(check.errors);
  for (const auto& [id, counts] : expected) {
    const auto it = check.plots.find(id);
    if (it == check.plots.end()) {
      ADD_FAILURE() << "plot '" << id << "' (expected " << counts << ") was not drawn";
      continue;
    }
    EXPECT_EQ(it->second, counts) << "plot '" << id << "'";
  }
  for (const auto& [id, counts] : check.plots) {
    EXPECT_EQ(expected.count(id), 1u) << "unexpected plot '" << id << "' (" << counts << ")";
  }
}

void ExpectScreenshot(const std::string& png) {
  ASSERT_TRUE(fs::exists(png)) << png;
  // A blank 1400-px page compresses to about 7 kB; plots and tables are far more.
  EXPECT_GT(fs::file_size(png), 50000u) << png << " looks blank";
}

int LagsPlusOne(int used) {
  return std::max(0, std::min(mlid::report::kMaxAutocorrelationLag, used - 1)) + 1;
}

// What the report of an estimate must draw, from the case (segments, outputs, inputs,
// deleted samples) and the result file (the iteration log, the method and filter).
std::map<std::string, Counts> ExpectedEstimatePlots(const mlid::CaseDefinition& c,
                                                    const nlohmann::json& result) {
  std::map<std::string, Counts> out;
  const int log = static_cast<int>(result.at("log").size());
  out["iter-cost"] = {1, log};
  out["iter-step"] = {1, log};
  out["iter-halvings"] = {1, log};
  bool det_r = false;
  for (const auto& r : result.at("log")) {
    det_r = det_r || (r.at("noise_determinant").is_number() &&
                      r.at("noise_determinant").get<double>() > 0.0);
  }
  if (det_r) out["iter-detr"] = {1, log};
  const bool filter = result.at("method") == "filter error";
  const bool steady_state = filter && result.at("options").value("filter", "") == "steady-state";
  for (size_t s = 0; s < c.segments.size(); ++s) {
    const mlid::Segment& seg = c.segments[s];
    const int n = seg.num_samples();
    const std::string id = "seg" + std::to_string(s);
    for (Eigen::Index i = 0; i < seg.measurements.rows(); ++i) {
      int used = n;
      if (seg.output_used.size() != 0) used = static_cast<int>(seg.output_used.row(i).sum());
      const std::string o = id + "-out" + std::to_string(i);
      out[o + "-fit"] = {2, n};
      out[o + "-residual"] = {2, n};
      out[o + "-acf"] = {2, LagsPlusOne(used)};
      if (steady_state) out[o + "-normalised"] = {2, n};
    }
    for (Eigen::Index j = 0; j < seg.inputs.rows(); ++j) {
      out[id + "-in" + std::to_string(j)] = {1, n};
    }
  }
  return out;
}

nlohmann::json ReadJson(const std::string& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

void ExpectMarkdownTwin(const std::string& html, const std::string& heading) {
  const std::string md = ReadAll(mlid::report::MarkdownPath(html));
  EXPECT_NE(md.find(heading), std::string::npos) << mlid::report::MarkdownPath(html);
  EXPECT_NE(md.find("- plot (in the HTML): "), std::string::npos);
}

TEST(ReportBrowser, Hfb320OutputErrorEstimate) {
  const std::string html = kTesting + "/report-hfb320.html";
  const std::string result = kTesting + "/report-hfb320.json";
  const std::string case_path = kSource + "/examples/hfb320/estimate.toml";
  ASSERT_EQ(RunCommand(Quote(kCli) + " estimate " + Quote(case_path) + " -q --out " +
                       Quote(result) + " --report " + Quote(html)),
            0);
  const size_t bytes = fs::file_size(html);
  // 601 samples, 7 outputs, 2 inputs: the data at 7 digits plus dygraphs (128 kB).
  EXPECT_LT(bytes, 600000u) << html;
  std::cout << html << ": " << bytes << " bytes\n";
  ExpectMarkdownTwin(html, "## Estimates");
  const mlid::CaseDefinition c = mlid::LoadCaseFile(case_path);
  const SelfCheck check = OpenInChromium(html, kTesting + "/report-hfb320.png", 4000);
  ExpectPlots(check, ExpectedEstimatePlots(c, ReadJson(result)));
  ExpectScreenshot(kTesting + "/report-hfb320.png");
  // The status comes before any section: this fit converged and says so.
  const size_t status = check.dom.find("Converged after");
  EXPECT_NE(status, std::string::npos);
  EXPECT_LT(status, check.dom.find("<section>"));
}

bool SharedRecordPresent() { return fs::exists(kShared + "/fvsysid-flt_data/hfb320_1_10.asc"); }

TEST(ReportBrowser, Hfb320FilterErrorEstimateAndSmooth) {
  if (!SharedRecordPresent()) {
    if (MLID_REQUIRE_REFERENCE_DATA) FAIL() << "missing " << kShared;
    GTEST_SKIP() << "the flight record is not in " << kShared;
  }
  setenv("MLID_SHARED_DATA", kShared.c_str(), 1);
  const std::string case_path = kSource + "/examples/hfb320/estimate_filter_error.toml";
  const std::string html = kTesting + "/report-hfb320-filter-error.html";
  const std::string result = kTesting + "/report-hfb320-filter-error.json";
  const int rc = RunCommand(Quote(kCli) + " estimate " + Quote(case_path) + " -q --out " +
                            Quote(result) + " --report " + Quote(html));
  ASSERT_TRUE(rc == 0 || rc == 4) << "exit status " << rc;
  const mlid::CaseDefinition c = mlid::LoadCaseFile(case_path);
  const nlohmann::json r = ReadJson(result);
  ASSERT_EQ(r.at("method"), "filter error");
  const SelfCheck check = OpenInChromium(html, kTesting + "/report-hfb320-filter-error.png", 3000);
  ExpectPlots(check, ExpectedEstimatePlots(c, r));
  ExpectScreenshot(kTesting + "/report-hfb320-filter-error.png");

  const std::string smooth = kTesting + "/report-hfb320-smooth.html";
  ASSERT_EQ(RunCommand(Quote(kCli) + " smooth " + Quote(case_path) + " -q --parameters " +
                       Quote(result) + " --out " + Quote(kTesting + "/report-hfb320-smoothed.csv") +
                       " --report " + Quote(smooth)),
            0);
  ExpectMarkdownTwin(smooth, "## Record ");
  std::map<std::string, Counts> expected;
  const int nx = c.estimation_model->num_states();
  for (size_t s = 0; s < c.segments.size(); ++s) {
    const int n = c.segments[s].num_samples();
    const std::string id = "seg" + std::to_string(s);
    for (int j = 0; j < nx; ++j) expected[id + "-state" + std::to_string(j)] = {1, n};
    for (Eigen::Index i = 0; i < c.segments[s].measurements.rows(); ++i) {
      expected[id + "-out" + std::to_string(i) + "-innovation"] = {2, n};
      expected[id + "-out" + std::to_string(i) + "-normalised"] = {2, n};
    }
    expected[id + "-nis"] = {2, n};
  }
  const SelfCheck smoothed = OpenInChromium(smooth, kTesting + "/report-hfb320-smooth.png", 3000);
  ExpectPlots(smoothed, expected);
  ExpectScreenshot(kTesting + "/report-hfb320-smooth.png");
}

TEST(ReportBrowser, NavionAeroDatabase) {
  // The example's layout (docs/aero-database.md): the aircraft files, and beside them the
  // database's folder with the records its cells' case files name.
  const fs::path dir = fs::path(kTesting) / "report-aerodb";
  fs::create_directories(dir / "aerodb");
  for (const fs::path& from :
       {fs::path(kSource) / "examples/aircraft", fs::path(kSource) / "examples/aircraft/aerodb"}) {
    const fs::path to = from.filename() == "aerodb" ? dir / "aerodb" : dir;
    for (const auto& e : fs::directory_iterator(from)) {
      if (e.path().extension() == ".toml") {
        fs::copy_file(e.path(), to / e.path().filename(), fs::copy_options::overwrite_existing);
      }
    }
  }
  for (const auto& e : fs::directory_iterator(dir / "aerodb")) {
    const std::string name = e.path().filename().string();
    if (name.rfind("flight_", 0) != 0) continue;
    const std::string cell = name.substr(7, name.size() - 7 - 5);
    ASSERT_EQ(
        RunCommand("cd " + Quote((fs::path(kSource) / "examples/aircraft/aerodb").string()) +
                   " && " + Quote(kCli) + " simulate " + Quote(name) + " --out " +
                   Quote((dir / "aerodb" / ("record_" + cell + ".csv")).string()) + " > /dev/null"),
        0)
        << name;
  }
  const std::string manifest = (dir / "aerodb/manifest.toml").string();
  const std::string html = kTesting + "/report-aerodb.html";
  ASSERT_EQ(RunCommand(Quote(kCli) + " aerodb " + Quote(manifest) + " -q --report " + Quote(html)),
            0);
  ExpectMarkdownTwin(html, "## Derivative ");
  // The database again, in-process: the grid, the derivatives and the flags to expect.
  const mlid::AeroDatabaseSummary s =
      mlid::BuildAeroDatabase(mlid::LoadAeroDatabaseManifest(manifest));
  bool filled = false;
  for (const mlid::AeroDatabaseCell& cell : s.cells) {
    filled = filled || cell.status == mlid::CellStatus::kFilled;
  }
  std::map<std::string, Counts> expected;
  for (size_t d = 0; d < s.derivatives.size(); ++d) {
    bool jump = false;
    for (const mlid::AeroDatabaseFlag& f : s.flags) {
      jump = jump ||
             (f.kind == mlid::AeroDatabaseFlag::Kind::kJump && f.derivative == s.derivatives[d]);
    }
    for (size_t v = 0; v < s.grid.size(); ++v) {
      if (s.grid[v].breakpoints.size() < 2) continue;
      int lines = 1;
      for (size_t w = 0; w < s.grid.size(); ++w) {
        if (w != v) lines *= static_cast<int>(s.grid[w].breakpoints.size());
      }
      expected["der" + std::to_string(d) + "-var" + std::to_string(v)] = {
          lines + (filled ? 1 : 0) + (jump ? 1 : 0),
          static_cast<int>(s.grid[v].breakpoints.size())};
    }
  }
  ASSERT_FALSE(expected.empty());
  const SelfCheck check = OpenInChromium(html, kTesting + "/report-aerodb.png", 3000);
  ExpectPlots(check, expected);
  ExpectScreenshot(kTesting + "/report-aerodb.png");
}

}  // namespace

// The report of `mlid gap` on examples/gap (docs/gap.md, "The report"): per record and
// channel the overlay of airplane, simulator and simulator with the accepted fix, and the
// residual strip with the ±2σ band; per record the commands that move.
TEST(ReportBrowser, GapDiagnosis) {
  const fs::path dir = fs::path(kTesting) / "report-gap";
  fs::create_directories(dir / "gap");
  fs::create_directories(dir / "aircraft");
  for (const char* f : {"flight_3211.toml", "navion.toml"}) {
    fs::copy_file(fs::path(kSource) / "examples/aircraft" / f, dir / "aircraft" / f,
                  fs::copy_options::overwrite_existing);
  }
  for (const char* f : {"gap.toml", "simulator.toml"}) {
    fs::copy_file(fs::path(kSource) / "examples/gap" / f, dir / "gap" / f,
                  fs::copy_options::overwrite_existing);
  }
  for (int seed = 1; seed <= 3; ++seed) {
    const std::string record =
        (dir / "gap" / ("airplane_" + std::to_string(seed) + ".csv")).string();
    ASSERT_EQ(RunCommand("cd " + Quote(kSource) + " && " + Quote(kCli) +
                         " simulate examples/gap/airplane_3211.toml --out " + Quote(record) +
                         " --seed " + std::to_string(seed) + " > /dev/null"),
              0);
  }
  const std::string html = kTesting + "/report-gap.html";
  const std::string json = kTesting + "/report-gap.json";
  ASSERT_EQ(RunCommand("cd " + Quote((dir / "gap").string()) + " && " + Quote(kCli) +
                       " gap gap.toml -q --out " + Quote(json) + " --report " + Quote(html)),
            0);
  ExpectMarkdownTwin(html, "## 3. The plan");
  const nlohmann::json g = ReadJson(json);
  const bool fixed = !g.at("accepted").empty();
  ASSERT_TRUE(fixed) << "the example's C_mq is accepted (docs/gap.md)";
  std::map<std::string, Counts> expected;
  std::map<std::string, int> samples;
  std::vector<std::string> channels;
  for (const auto& cell : g.at("simulator")) {
    samples[cell.at("record").get<std::string>()] = cell.at("samples").get<int>();
    const std::string ch = cell.at("channel").get<std::string>();
    if (std::find(channels.begin(), channels.end(), ch) == channels.end()) channels.push_back(ch);
  }
  ASSERT_EQ(samples.size(), g.at("records").size());
  for (const auto& [record, n] : samples) {
    for (const std::string& ch : channels) {
      expected["record-" + record + "-" + ch] = {fixed ? 3 : 2, n};
      expected["residual-" + record + "-" + ch] = {fixed ? 3 : 2, n};
    }
  }
  // One band plot per record: a series per channel, a point per octave band.
  for (const auto& cell : g.at("location").at("simulator")) {
    expected["bands-" + cell.at("record").get<std::string>()] = {
        static_cast<int>(channels.size()), static_cast<int>(cell.at("bands").size())};
  }
  // The commands that move on each record, from the simulator case itself.
  const mlid::CaseDefinition c = mlid::LoadCaseFile((dir / "gap/simulator.toml").string());
  for (const mlid::Segment& s : c.segments) {
    int moving = 0;
    for (Eigen::Index j = 0; j < s.inputs.rows(); ++j) {
      moving += s.inputs.row(j).maxCoeff() > s.inputs.row(j).minCoeff() ? 1 : 0;
    }
    if (moving > 0) expected["inputs-" + s.name] = {moving, s.num_samples()};
  }
  const SelfCheck check = OpenInChromium(html, kTesting + "/report-gap.png", 3000);
  ExpectPlots(check, expected);
  ExpectScreenshot(kTesting + "/report-gap.png");
  const size_t status = check.dom.find("Verdict: derivative");
  EXPECT_NE(status, std::string::npos);
  EXPECT_LT(status, check.dom.find("<section>"));
}
