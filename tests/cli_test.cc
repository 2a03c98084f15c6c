// SPDX-License-Identifier: Apache-2.0
// Runs the mlid command-line tool as a user would and checks exit codes, what it
// prints and the files it writes.
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <sys/wait.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <random>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include "mlid/autodiff_model.h"
#include "mlid/case_file.h"
#include "mlid/filter_error.h"
#include "mlid/gauss_newton.h"
#include "mlid/io/csv_reader.h"
#include "mlid/io/hash.h"
#include "mlid/io/record_writer.h"
#include "mlid/process_noise_shaping.h"
#include "mlid/record.h"
#include "mlid/result_json.h"
#include "mlid/simulation.h"
#include "mlid/version.h"
#include "reference_models.h"
#include "test_files.h"

namespace mlid {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

const std::string kSource = MLID_SOURCE_DIR;
const std::string kEstimateCase = kSource + "/examples/hfb320/estimate.toml";

std::string TestDirectory() { return testing_files::TestDirectory("mlid_cli_test"); }
using testing_files::WriteText;

std::string ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return "";
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::string Quote(const std::string& s) {
  std::string out = "'";
  for (char c : s) out += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return out + "'";
}

struct CliRun {
  int exit_code = -1;
  bool signalled = false;
  std::string out, err, command;
  // For failure messages.
  std::string Describe() const {
    return "command: " + command + "\nexit code: " + std::to_string(exit_code) +
           (signalled ? " (killed by a signal)" : "") + "\n--- stdout:\n" + out +
           "\n--- stderr:\n" + err;
  }
};

// Runs `mlid <args>` in `dir` through popen: stdout through the pipe, stderr to a file.
// `exec` replaces the shell, so a crash shows as a signal, not as a shell exit code.
CliRun Mlid(const std::vector<std::string>& args, const std::string& dir) {
  CliRun r;
  const std::string err_path = dir + "/stderr.txt";
  r.command = "cd " + Quote(dir) + " && exec " + Quote(MLID_CLI_PATH);
  for (const std::string& a : args) r.command += " " + Quote(a);
  const std::string shell = r.command + " 2>" + Quote(err_path);
  FILE* pipe = popen(shell.c_str(), "r");
  if (pipe == nullptr) {
    ADD_FAILURE() << "popen failed for " << shell;
    return r;
  }
  char buffer[4096];
  size_t n;
  while ((n = fread(buffer, 1, sizeof(buffer), pipe)) > 0) r.out.append(buffer, n);
  const int status = pclose(pipe);
  if (WIFSIGNALED(status)) {
    r.signalled = true;
    r.exit_code = 128 + WTERMSIG(status);
  } else if (WIFEXITED(status)) {
    r.exit_code = WEXITSTATUS(status);
  }
  r.err = ReadText(err_path);
  return r;
}

// Never a crash: a signal, or the shell's 128 + signal, is a failure.
void ExpectNoCrash(const CliRun& r) {
  EXPECT_FALSE(r.signalled) << r.Describe();
  EXPECT_LT(r.exit_code, 128) << r.Describe();
  EXPECT_EQ(r.err.find("internal error"), std::string::npos) << r.Describe();
}

void ExpectContains(const std::string& text, const std::string& part, const CliRun& r) {
  EXPECT_NE(text.find(part), std::string::npos) << "expected '" << part << "'\n" << r.Describe();
}

int LineOf(const std::string& text, const std::string& marker) {
  std::istringstream in(text);
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    if (line.find(marker) != std::string::npos) return n;
  }
  ADD_FAILURE() << "marker '" << marker << "' not in:\n" << text;
  return -1;
}

// The true parameters of the shipped record, from its "# true <name>: value" lines.
std::map<std::string, double> TrueParameters(const std::string& record) {
  std::map<std::string, double> truth;
  const Record r = ReadCsvRecord(record);
  for (const auto& [key, value] : r.metadata()) {
    if (key.rfind("true ", 0) == 0) truth[key.substr(5)] = std::stod(value);
  }
  return truth;
}

TEST(Cli, Version) {
  const CliRun r = Mlid({"--version"}, TestDirectory());
  ExpectNoCrash(r);
  EXPECT_EQ(r.exit_code, 0) << r.Describe();
  ExpectContains(r.out, std::string("mlid ") + MLID_VERSION_STRING, r);
}

TEST(Cli, EstimateTheHfb320Example) {
  const std::string dir = TestDirectory();
  const CliRun r =
      Mlid({"estimate", kEstimateCase, "--out", "result.json", "--time-histories", "histories.csv"},
           dir);
  ExpectNoCrash(r);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  // The iteration log, as it runs, then the brief report and the estimate table.
  ExpectContains(r.out, "HFB-320 example", r);
  ExpectContains(r.out, " iter            cost", r);
  ExpectContains(r.out, "converged", r);
  ExpectContains(r.out, "sigma", r);
  for (const char* name : {"CD0", "CLa", "Cmq", "Cmde"}) ExpectContains(r.out, name, r);
  ExpectContains(r.out, "result written to result.json", r);
  ExpectContains(r.out, "time histories written to histories.csv", r);
  EXPECT_TRUE(r.err.empty()) << r.Describe();

  const json j = json::parse(ReadText(dir + "/result.json"));
  EXPECT_EQ(j.at("converged"), true);
  EXPECT_EQ(j.at("schema"), "mlid-result/1");
  EXPECT_EQ(j.at("provenance").at("mlid_version"), MLID_VERSION_STRING);
  ExpectContains(j.at("provenance").at("command").get<std::string>(), "estimate", r);
  // Case, model and record, each with its hash.
  const json& files = j.at("provenance").at("input_files");
  ASSERT_EQ(files.size(), 3u) << files.dump(2);
  EXPECT_EQ(files[0].at("path"), kEstimateCase);
  EXPECT_EQ(files[0].at("sha256"), Sha256OfFile(kEstimateCase));
  const std::string record = files[2].at("path");
  EXPECT_EQ(files[2].at("sha256"), Sha256OfFile(record));
  // The estimates agree with the truth of the simulated record within their bounds.
  const std::map<std::string, double> truth = TrueParameters(record);
  ASSERT_EQ(truth.size(), 11u);
  ASSERT_EQ(j.at("parameters").size(), 11u);
  for (const json& p : j.at("parameters")) {
    const std::string name = p.at("name");
    ASSERT_TRUE(p.at("std_dev").is_number()) << p.dump();
    const double value = p.at("value"), sigma = p.at("std_dev"), t = truth.at(name);
    EXPECT_LT(std::abs(value - t), 5.0 * sigma)
        << name << ": estimate " << value << ", truth " << t << ", sigma " << sigma;
  }

  // Time histories: header and one row per sample of the record.
  std::istringstream h(ReadText(dir + "/histories.csv"));
  std::string line;
  ASSERT_TRUE(std::getline(h, line));
  // The model's declared units: hfb320.toml gives V in m/s and alpha in rad.
  EXPECT_EQ(line.rfind("segment,time [s],V measured [m/s],V model [m/s],V residual [m/s],"
                       "alpha measured [rad]",
                       0),
            0u)
      << line;
  int rows = 0;
  while (std::getline(h, line)) ++rows;
  EXPECT_EQ(rows, ReadCsvRecord(record).num_samples());
}

TEST(Cli, QuietPrintsNothing) {
  const std::string dir = TestDirectory();
  const CliRun r = Mlid({"estimate", "--quiet", kEstimateCase, "--out", "r.json"}, dir);
  ExpectNoCrash(r);
  EXPECT_EQ(r.exit_code, 0) << r.Describe();
  EXPECT_TRUE(r.out.empty()) << r.Describe();
  // Every subcommand takes -q.
  for (const std::vector<std::string>& args : std::vector<std::vector<std::string>>{
           {"predict", "-q", kEstimateCase, "--parameters", "r.json"},
           {"simulate", "-q", kEstimateCase, "--parameters", "r.json", "--out", "sim"}}) {
    const CliRun q = Mlid(args, dir);
    ExpectNoCrash(q);
    EXPECT_EQ(q.exit_code, 0) << q.Describe();
    EXPECT_TRUE(q.out.empty()) << q.Describe();
  }
  for (const char* sub : {"estimate", "predict", "simulate", "smooth", "aerodb", "export"}) {
    const CliRun h = Mlid({sub, "--help"}, dir);
    ExpectContains(h.out, "--quiet", h);
  }
}

TEST(Cli, HelpGivesTheExitCodesAndABadSubcommandIsNamed) {
  const std::string dir = TestDirectory();
  const CliRun h = Mlid({"--help"}, dir);
  EXPECT_EQ(h.exit_code, 0) << h.Describe();
  ExpectContains(h.out, "Exit status: 0", h);
  ExpectContains(h.out, "3 the estimate did not converge", h);
  const CliRun r = Mlid({"frobnicate"}, dir);
  EXPECT_EQ(r.exit_code, 1) << r.Describe();
  ExpectContains(r.err, "unknown subcommand 'frobnicate'", r);
  ExpectContains(r.err, "estimate, predict, simulate", r);
  EXPECT_EQ(r.err.find("did you mean"), std::string::npos) << r.Describe();
  // A near miss is named; `mlid help [SUBCOMMAND]` is `mlid [SUBCOMMAND] --help`.
  const CliRun typo = Mlid({"estimat", "case.toml"}, dir);
  EXPECT_EQ(typo.exit_code, 1) << typo.Describe();
  ExpectContains(typo.err, "unknown subcommand 'estimat' (did you mean 'estimate'?", typo);
  const CliRun help = Mlid({"help"}, dir);
  EXPECT_EQ(help.exit_code, 0) << help.Describe();
  EXPECT_EQ(help.out, h.out) << help.Describe();
  const CliRun sub_help = Mlid({"help", "smooth"}, dir);
  EXPECT_EQ(sub_help.exit_code, 0) << sub_help.Describe();
  EXPECT_EQ(sub_help.out, Mlid({"smooth", "--help"}, dir).out) << sub_help.Describe();
  ExpectContains(sub_help.out, "--parameters", sub_help);
}

// Issue 10: simulate CASE --parameters RESULT started from the case's x0 (the noisy first
// sample) while the estimate had moved it; it now starts from the result's initial state.
TEST(Cli, SimulateWithAResultStartsFromItsInitialState) {
  const std::string dir = TestDirectory();
  const CliRun e = Mlid({"estimate", "-q", kEstimateCase, "--out", "result.json"}, dir);
  ASSERT_EQ(e.exit_code, 0) << e.Describe();
  const CliRun r =
      Mlid({"simulate", kEstimateCase, "--parameters", "result.json", "--out", "sim.csv"}, dir);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  const ResultFile result = ReadResultFile(dir + "/result.json");
  const Record sim = ReadCsvRecord(dir + "/sim.csv");
  const Record measured = ReadCsvRecord(kSource + "/examples/hfb320/hfb320_3211.csv");
  int checked = 0;
  for (const ResultFile::InitialState& x : result.initial_states) {
    if (x.state != "V" && x.state != "alpha") continue;
    const double first = sim.channel(x.state).values[0];
    EXPECT_NEAR(first, x.value, 1e-9 * std::max(1.0, std::abs(x.value))) << x.state;
    EXPECT_NE(first, measured.channel(x.state).values[0]) << x.state;
    ++checked;
  }
  EXPECT_EQ(checked, 2);
}

// Issue 10: a time column in milliseconds under [s] (dt = 100 s) and a dead channel were
// blamed on the model or went unsaid; the run now names them.
TEST(Cli, ImplausibleRecordsAreNamed) {
  const std::string dir = TestDirectory();
  std::ifstream in(kSource + "/examples/hfb320/hfb320_3211.csv");
  std::string line, text;
  bool header = false;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#' || !header) {
      header = header || (!line.empty() && line[0] != '#');
      text += line + "\n";
      continue;
    }
    const size_t comma = line.find(',');
    const double t = std::stod(line.substr(0, comma));
    std::ostringstream row;
    row.precision(17);
    row << 1000.0 * t << line.substr(comma);
    text += row.str() + "\n";
  }
  WriteText(dir + "/ms.csv", text);
  WriteText(dir + "/case.toml", "[case]\nmodel = \"" + kSource +
                                    "/examples/models/hfb320.toml\"\n[[records]]\nfile = "
                                    "\"ms.csv\"\ninitial_state = \"measured\"\n");
  const CliRun r = Mlid({"estimate", "case.toml"}, dir);
  ExpectNoCrash(r);
  EXPECT_NE(r.exit_code, 0) << r.Describe();
  ExpectContains(r.out + r.err, "the time step is 100 s, implausible for a flight record", r);
}

// Issue 15: a fit with no more data than free variables (2 samples × 7 outputs for 11
// derivatives and 4 initial states) ended "converged" with σ of 1e-13; it is a false
// convergence that says why.
TEST(Cli, FewerDataThanUnknownsIsAFalseConvergence) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/case.toml", "[case]\nmodel = \"" + kSource +
                                    "/examples/models/hfb320.toml\"\n[options]\nstart_search = "
                                    "\"off\"\n[[records]]\nfile = \"" +
                                    kSource +
                                    "/examples/hfb320/hfb320_3211.csv\"\nnum_samples = 2\n"
                                    "initial_state = \"measured\"\nestimate_initial_state = "
                                    "true\n");
  const CliRun r = Mlid({"estimate", "case.toml", "--out", "r.json"}, dir);
  ExpectNoCrash(r);
  EXPECT_EQ(r.exit_code, 3) << r.Describe();
  ExpectContains(r.out + r.err, "14 data (samples × outputs) for 15 free variables", r);
}

TEST(Cli, PredictWithParametersFromAResult) {
  const std::string dir = TestDirectory();
  const CliRun e = Mlid({"estimate", "-q", kEstimateCase, "--out", "result.json"}, dir);
  ASSERT_EQ(e.exit_code, 0) << e.Describe();
  const CliRun r = Mlid({"predict", kEstimateCase, "--parameters", "result.json", "--out",
                         "prediction.json", "--time-histories", "prediction.csv"},
                        dir);
  ExpectNoCrash(r);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  ExpectContains(r.out, "prediction of", r);
  ExpectContains(r.out, "with parameters from result.json", r);
  // The parameters are held at the result's values, bit for bit.
  const std::vector<std::pair<std::string, double>> estimated =
      ReadResultParameters(dir + "/result.json");
  const std::vector<std::pair<std::string, double>> held =
      ReadResultParameters(dir + "/prediction.json");
  EXPECT_EQ(held, estimated);
  EXPECT_TRUE(fs::exists(dir + "/prediction.csv"));
  // The per-record table after the fit per output, in units of the result's R; the
  // estimation record predicted by its own estimate flags nothing.
  const size_t fit = r.out.find("fit per output:");
  const size_t table = r.out.find("fit per segment and output");
  ASSERT_NE(fit, std::string::npos) << r.Describe();
  ASSERT_NE(table, std::string::npos) << r.Describe();
  EXPECT_LT(fit, table) << r.Describe();
  ExpectContains(r.out, "sigma is the noise of the identification", r);
  ExpectContains(r.out, "rms/sigma mean/sigma       r1", r);
  const std::regex row(
      R"(\n  hfb320_3211\.csv  V +[0-9]+ +[-0-9.e+]+ m/s +[0-9.]+ +[-0-9.]+ +[-0-9.]+\n)");
  EXPECT_TRUE(std::regex_search(r.out, row)) << r.Describe();
  ExpectContains(r.out,
                 "flagged (rms/sigma > 1.5 or r1 > 0.9, where the model misses the "
                 "record): none",
                 r);
  const json prediction = json::parse(ReadText(dir + "/prediction.json"));
  ASSERT_EQ(prediction.at("segment_fit").size(), 7u) << prediction.at("segment_fit").dump();
  EXPECT_EQ(prediction.at("segment_fit")[0].at("noise_reference"), "identification");
  EXPECT_EQ(prediction.at("segment_fit")[0].at("unit"), "m/s");
  // Without --parameters sigma is the prediction's own, and the table says so.
  const CliRun own = Mlid({"predict", kEstimateCase}, dir);
  ExpectNoCrash(own);
  ExpectContains(own.out, "sigma is this run's own R, estimated from these residuals", own);
  // A result with the R of another record: the gap is flagged. Halve every sigma (R / 4):
  // RMS/sigma about 2 in every cell.
  json quarter = json::parse(ReadText(dir + "/result.json"));
  for (json& row_values : quarter.at("noise_covariance")) {
    for (json& v : row_values) v = v.get<double>() / 4.0;
  }
  WriteText(dir + "/quarter.json", quarter.dump());
  const CliRun flagged = Mlid({"predict", kEstimateCase, "--parameters", "quarter.json"}, dir);
  ExpectNoCrash(flagged);
  ExpectContains(flagged.out, "): hfb320_3211.csv V, hfb320_3211.csv alpha", flagged);
  ExpectContains(flagged.out, "  <-\n", flagged);
  // A result without noise_covariance: the note says sigma is the run's own.
  json bare = json::parse(ReadText(dir + "/result.json"));
  bare.erase("noise_covariance");
  WriteText(dir + "/bare.json", bare.dump());
  const CliRun no_r = Mlid({"predict", kEstimateCase, "--parameters", "bare.json"}, dir);
  ExpectNoCrash(no_r);
  ExpectContains(no_r.out, "note: bare.json records no noise_covariance: sigma is this run's own",
                 no_r);
  // A result file that is not JSON: an input error naming it.
  WriteText(dir + "/broken.json", "{ not json");
  const CliRun bad = Mlid({"predict", kEstimateCase, "--parameters", "broken.json"}, dir);
  ExpectNoCrash(bad);
  EXPECT_EQ(bad.exit_code, 1) << bad.Describe();
  ExpectContains(bad.err, "broken.json", bad);
}

// A tiny model, simulated with known parameters, estimated back from the start values.
constexpr char kModel[] = R"([model]
name = "tiny short period"

[parameters]
Za = -0.6
Ma = -3.0
Mq = -1.0
Mde = -4.0

[states]
alpha = 0.0
q = 0.0

[inputs]
de = { channel = "elevator" }

[dynamics]
alpha = "Za * alpha + q"
q = "Ma * alpha + Mq * q + Mde * de"

[outputs]
alpha = "alpha"
q = "q"
)";

constexpr char kSimulation[] = R"([simulation]
name = "tiny"
model = "model.toml"
output = "tiny.csv"
seed = 5
sample_time_s = 0.02
duration_s = 12.0

[parameters]
Za = -1.0
Ma = -4.0
Mq = -2.0
Mde = -5.0

[inputs.de]
shape = "3211"
amplitude = 0.05
start_s = 1.0
pulse_s = 0.5

[noise]
alpha = 0.001
q = 0.002
)";

constexpr char kCase[] = R"([case]
name = "tiny round trip"
model = "model.toml"

[options]
max_iterations = 30

[[records]]
file = "tiny.csv"
)";

TEST(Cli, SimulateThenEstimateRoundTrip) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/model.toml", kModel);
  WriteText(dir + "/sim.toml", kSimulation);
  WriteText(dir + "/case.toml", kCase);
  const CliRun s = Mlid({"simulate", "sim.toml"}, dir);
  ExpectNoCrash(s);
  ASSERT_EQ(s.exit_code, 0) << s.Describe();
  ExpectContains(s.out, "tiny.csv: 601 samples", s);
  const Record record = ReadCsvRecord(dir + "/tiny.csv");
  EXPECT_EQ(record.num_samples(), 601);
  EXPECT_TRUE(record.HasChannel("elevator"));
  EXPECT_EQ(record.metadata().at("noise_seed"), "5");
  EXPECT_EQ(record.metadata().at("true Mq"), "-2");

  const CliRun e = Mlid({"estimate", "case.toml", "-o", "result.json"}, dir);
  ExpectNoCrash(e);
  ASSERT_EQ(e.exit_code, 0) << e.Describe();
  const json j = json::parse(ReadText(dir + "/result.json"));
  const std::map<std::string, double> truth = {
      {"Za", -1.0}, {"Ma", -4.0}, {"Mq", -2.0}, {"Mde", -5.0}};
  ASSERT_EQ(j.at("parameters").size(), 4u);
  for (const json& p : j.at("parameters")) {
    const std::string name = p.at("name");
    const double value = p.at("value"), sigma = p.at("std_dev");
    EXPECT_LT(std::abs(value - truth.at(name)), 4.0 * sigma)
        << name << ": estimate " << value << ", truth " << truth.at(name) << ", sigma " << sigma;
  }
  const double r_alpha = j.at("noise_covariance")[0][0];
  EXPECT_NEAR(std::sqrt(r_alpha), 0.001, 1e-4);

  // Simulating again from the result, with the same seed, into another file.
  const CliRun again =
      Mlid({"simulate", "sim.toml", "--parameters", "result.json", "--out", "again.csv"}, dir);
  ExpectNoCrash(again);
  ASSERT_EQ(again.exit_code, 0) << again.Describe();
  const Record from_result = ReadCsvRecord(dir + "/again.csv");
  EXPECT_EQ(from_result.metadata().at("true Mq"), [&] {
    std::ostringstream v;
    v.precision(17);
    v << j.at("parameters")[2].at("value").get<double>();
    return v.str();
  }());
  // --seed overrides the file's seed; the same seed gives the same record.
  ASSERT_EQ(Mlid({"simulate", "sim.toml", "--seed", "5", "-o", "seed5.csv"}, dir).exit_code, 0);
  ASSERT_EQ(Mlid({"simulate", "sim.toml", "--seed", "6", "-o", "seed6.csv"}, dir).exit_code, 0);
  EXPECT_EQ(ReadCsvRecord(dir + "/seed5.csv").values("alpha"), record.values("alpha"));
  EXPECT_NE(ReadCsvRecord(dir + "/seed6.csv").values("alpha"), record.values("alpha"));
}

TEST(Cli, SimulateACaseFileOnItsRecordedInputs) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/model.toml", kModel);
  WriteText(dir + "/sim.toml", kSimulation);
  WriteText(dir + "/case.toml", kCase);
  ASSERT_EQ(Mlid({"simulate", "sim.toml"}, dir).exit_code, 0);
  const CliRun r = Mlid({"simulate", "case.toml", "--out", "model_outputs.csv"}, dir);
  ExpectNoCrash(r);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  const Record out = ReadCsvRecord(dir + "/model_outputs.csv");
  EXPECT_EQ(out.num_samples(), 601);
  EXPECT_EQ(out.values("elevator"), ReadCsvRecord(dir + "/tiny.csv").values("elevator"));
  // Without --out it is an input error.
  const CliRun no_out = Mlid({"simulate", "case.toml"}, dir);
  ExpectNoCrash(no_out);
  EXPECT_EQ(no_out.exit_code, 1) << no_out.Describe();
  ExpectContains(no_out.err, "--out", no_out);
}

TEST(Cli, ANonexistentCaseFile) {
  const std::string dir = TestDirectory();
  const CliRun r = Mlid({"estimate", "no_such_case.toml"}, dir);
  ExpectNoCrash(r);
  EXPECT_EQ(r.exit_code, 1) << r.Describe();
  ExpectContains(r.err, "no_such_case.toml", r);
  EXPECT_FALSE(fs::exists(dir + "/result.json"));
}

TEST(Cli, ACaseFileWithATypoKey) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/model.toml", kModel);
  WriteText(dir + "/sim.toml", kSimulation);
  ASSERT_EQ(Mlid({"simulate", "sim.toml"}, dir).exit_code, 0);
  std::string text = kCase;
  text.replace(text.find("max_iterations"), 14, "max_iteration");
  WriteText(dir + "/case.toml", text);
  const CliRun r = Mlid({"estimate", "case.toml", "--out", "result.json"}, dir);
  ExpectNoCrash(r);
  EXPECT_EQ(r.exit_code, 1) << r.Describe();
  const std::string where = "case.toml:" + std::to_string(LineOf(text, "max_iteration")) + ":";
  std::smatch m;
  EXPECT_TRUE(std::regex_search(r.err, m, std::regex(where + R"(\d+: )"))) << r.Describe();
  ExpectContains(r.err, "'max_iteration'", r);
  EXPECT_FALSE(fs::exists(dir + "/result.json")) << "a result was written for a bad case";
}

TEST(Cli, AModelFileWithAnExpressionTypo) {
  const std::string dir = TestDirectory();
  std::string model = kModel;
  const std::string from = "\"Za * alpha + q\"";
  model.replace(model.find(from), from.size(), "\"Za * sinn(alpha) + q\"");
  WriteText(dir + "/model.toml", model);
  WriteText(dir + "/case.toml", kCase);
  WriteText(dir + "/tiny.csv", "time,elevator,alpha,q\n0,0,0,0\n0.1,0,0,0\n");
  const CliRun r = Mlid({"estimate", "case.toml"}, dir);
  ExpectNoCrash(r);
  EXPECT_EQ(r.exit_code, 1) << r.Describe();
  const std::string where = "model.toml:" + std::to_string(LineOf(model, "sinn")) + ":";
  EXPECT_TRUE(std::regex_search(r.err, std::regex(where + R"(\d+: )"))) << r.Describe();
  ExpectContains(r.err, "sinn", r);
  // The simulate route reports it the same way.
  WriteText(dir + "/sim.toml", kSimulation);
  const CliRun s = Mlid({"simulate", "sim.toml"}, dir);
  ExpectNoCrash(s);
  EXPECT_EQ(s.exit_code, 1) << s.Describe();
  ExpectContains(s.err, "sinn", s);
}

TEST(Cli, ANonConvergingRunExitsWithThree) {
  const std::string dir = TestDirectory();
  const std::string text = "[case]\nmodel = \"" + kSource +
                           "/examples/models/hfb320.toml\"\n[options]\nmax_iterations = 1\n"
                           "[[records]]\nfile = \"" +
                           kSource +
                           "/examples/hfb320/hfb320_3211.csv\"\ninitial_state = \"measured\"\n";
  WriteText(dir + "/case.toml", text);
  const CliRun r = Mlid({"estimate", "case.toml", "--out", "result.json"}, dir);
  ExpectNoCrash(r);
  EXPECT_EQ(r.exit_code, 3) << r.Describe();
  ExpectContains(r.err, "did not converge", r);
  ExpectContains(r.err, ToString(TerminationType::kMaxIterations), r);
  // The result is still written, and says so.
  const json j = json::parse(ReadText(dir + "/result.json"));
  EXPECT_EQ(j.at("converged"), false);
  EXPECT_EQ(j.at("iterations"), 1);
}

// An --out or --time-histories path that cannot be written is refused before the run
// (a typo in a folder used to lose the whole run's result), and a result is written whole:
// no temporary file is left beside it.
TEST(Cli, UnwritableOutputsAreRefusedBeforeTheRun) {
  const std::string dir = TestDirectory();
  for (const std::vector<std::string>& args :
       {std::vector<std::string>{"estimate", kEstimateCase, "--out", "missing/result.json"},
        std::vector<std::string>{"estimate", kEstimateCase, "--time-histories", "missing/h.csv"},
        std::vector<std::string>{"estimate", kEstimateCase, "--out", "."}}) {
    const CliRun r = Mlid(args, dir);
    ExpectNoCrash(r);
    EXPECT_EQ(r.exit_code, 1) << r.Describe();
    EXPECT_EQ(r.out.find(" iter "), std::string::npos) << "estimated first:\n" << r.Describe();
    ExpectContains(r.err, args.back(), r);
  }
  const CliRun r = Mlid({"estimate", kEstimateCase, "--out", "result.json", "-q"}, dir);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  EXPECT_TRUE(std::filesystem::exists(dir + "/result.json"));
  for (const auto& entry : std::filesystem::directory_iterator(dir)) {
    EXPECT_EQ(entry.path().filename().string().find(".tmp-"), std::string::npos) << entry.path();
  }
}

TEST(Cli, BadCommandLinesAreRefusedWithoutACrash) {
  const std::string dir = TestDirectory();
  for (const std::vector<std::string>& args : std::vector<std::vector<std::string>>{
           {},
           {"estimate"},
           {"frobnicate"},
           {"estimate", kEstimateCase, "--no-such-flag"},
           {"simulate", "absent.toml"},
           {"predict", kEstimateCase, "--parameters", "absent.json"},
       }) {
    const CliRun r = Mlid(args, dir);
    ExpectNoCrash(r);
    EXPECT_NE(r.exit_code, 0) << r.Describe();
    EXPECT_FALSE(r.err.empty() && r.out.empty()) << "no message\n" << r.Describe();
  }
}

// ---------------------------------------------------------------------------------
// Filter error through the CLI.

const std::string kData = MLID_SHARED_DATA_DIR;

bool HaveReferenceData() {
  struct stat st;
  return stat((kData + "/fvsysid-flt_data/hfb320_1_10.asc").c_str(), &st) == 0;
}

#define REQUIRE_REFERENCE_DATA()                                                      \
  do {                                                                                \
    if (!HaveReferenceData()) {                                                       \
      if (MLID_REQUIRE_REFERENCE_DATA) FAIL() << "reference data missing: " << kData; \
      GTEST_SKIP() << "reference data missing: " << kData;                            \
    }                                                                                 \
    setenv("MLID_SHARED_DATA", kData.c_str(), 1);                                     \
  } while (0)

// The published filter-error estimates of reference case 1 (HFB-320, FVSysID ml_fem2,
// 12 iterations): /work/shared/data/real/README.md, "Filter-error estimates".
struct Published {
  const char* name;
  double value, sigma;
};
const Published kFilterErrorTable[15] = {
    {"CD0", 0.122688, 3.0116e-3},   {"CDV", -0.0644969, 2.5476e-3}, {"CDa", 0.320055, 7.2315e-3},
    {"CL0", -0.0929113, 1.9521e-2}, {"CLV", 0.148726, 1.6515e-2},   {"CLa", 4.32785, 4.6744e-2},
    {"Cm0", 0.111905, 3.6600e-3},   {"CmV", 0.00395154, 3.2446e-3}, {"Cma", -0.967854, 1.0858e-2},
    {"Cmq", -34.7098, 0.78633},     {"Cmde", -1.52913, 1.9412e-2},  {"f11", 0.358553, 1.6837e-2},
    {"f22", 2.42099e-3, 7.4349e-5}, {"f33", 4.47607e-4, 4.6632e-5}, {"f44", 1.73778e-3, 9.9789e-5}};
const char* kStates[4] = {"V", "alpha", "theta", "q"};

// Five significant digits: within half a unit of the fifth digit of the table value.
void ExpectFiveDigits(double value, double reference, const std::string& name) {
  const double half_unit = 0.5 * std::pow(10.0, std::floor(std::log10(std::abs(reference))) - 4.0);
  EXPECT_LE(std::abs(value - reference), half_unit)
      << name << ": mlid " << value << " vs published " << reference;
}

// Reference case 1 through the text model examples/models/hfb320.toml, the case file
// tests/data/hfb320_filter_error.toml (FVSysID's configuration) and the CLI: the 11
// derivatives and f11 ... f44 to 5 significant digits, σ within 2 %.
TEST(CliFilterError, ReferenceCase1Hfb320) {
  REQUIRE_REFERENCE_DATA();
  const std::string dir = TestDirectory();
  const std::string case_file = kSource + "/tests/data/hfb320_filter_error.toml";
  const CliRun r = Mlid(
      {"estimate", case_file, "--out", "result.json", "--time-histories", "histories.csv"}, dir);
  ExpectNoCrash(r);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  ExpectContains(r.out, " iter            cost", r);
  ExpectContains(r.out, "filter error", r);
  for (const char* name : {"Cmq", "f11", "f44"}) ExpectContains(r.out, name, r);

  const json j = json::parse(ReadText(dir + "/result.json"));
  EXPECT_EQ(j.at("schema"), "mlid-result/1");
  EXPECT_EQ(j.at("method"), "filter error");
  EXPECT_EQ(j.at("converged"), true);
  EXPECT_EQ(j.at("iterations"), 12);
  EXPECT_EQ(j.at("options").at("sensitivities"), "forward-difference");
  EXPECT_EQ(j.at("options").at("covariance_point"), "last-step");
  EXPECT_EQ(j.at("options").at("filter"), "steady-state");
  const json& parameters = j.at("parameters");
  const json& process_noise = j.at("process_noise");
  ASSERT_EQ(parameters.size(), 11u) << parameters.dump(1);
  ASSERT_EQ(process_noise.size(), 4u) << process_noise.dump(1);
  for (int k = 0; k < 15; ++k) {
    const json& e = k < 11 ? parameters[k] : process_noise[k - 11];
    const Published& ref = kFilterErrorTable[k];
    EXPECT_EQ(e.at("name"), ref.name);
    if (k >= 11) {
      EXPECT_EQ(e.at("state"), kStates[k - 11]);
    }
    ASSERT_TRUE(e.at("std_dev").is_number()) << e.dump();
    const double value = e.at("value"), sigma = e.at("std_dev");
    std::printf("%-5s %14.7g %14.7g   sigma %11.5g %11.5g\n", ref.name, value, ref.value, sigma,
                ref.sigma);
    ExpectFiveDigits(value, ref.value, ref.name);
    EXPECT_NEAR(sigma / ref.sigma, 1.0, 0.02) << ref.name << ": sigma " << sigma;
  }
  // R is the innovation covariance: diag R of the README within 0.2 %.
  const double r_diag[7] = {0.01758669, 9.9021e-7,  1.9774e-7, 3.3836e-7,
                            3.16841e-5, 4.19098e-4, 0.0202031};
  for (int i = 0; i < 7; ++i) {
    EXPECT_NEAR(j.at("noise_covariance")[i][i].get<double>() / r_diag[i], 1.0, 2e-3) << i;
  }
  // Time histories: predicted outputs and innovations, one row per sample.
  std::istringstream h(ReadText(dir + "/histories.csv"));
  std::string line;
  ASSERT_TRUE(std::getline(h, line));
  EXPECT_EQ(line.rfind("segment,time [s],V measured [m/s],V predicted [m/s],V innovation [m/s],"
                       "alpha measured [rad]",
                       0),
            0u)
      << line;
  int rows = 0;
  while (std::getline(h, line)) ++rows;
  EXPECT_EQ(rows, 601);
}

// The same case through the C++ route: LoadCaseFile (text model) and EstimateFilterError.
TEST(CliFilterError, ReferenceCase1Hfb320ThroughTheLibrary) {
  REQUIRE_REFERENCE_DATA();
  const CaseDefinition c = LoadCaseFile(kSource + "/tests/data/hfb320_filter_error.toml");
  ASSERT_EQ(c.method, EstimationMethod::kFilterError);
  const EstimationSummary s = EstimateFilterError(
      *c.estimation_model, c.parameters, c.process_noise, c.segments, c.filter_error_options);
  ASSERT_TRUE(s.converged()) << s.message;
  ASSERT_EQ(s.parameters.size(), 15u);
  for (int k = 0; k < 15; ++k) {
    EXPECT_EQ(s.parameters[k].name, kFilterErrorTable[k].name);
    ExpectFiveDigits(s.parameters[k].value, kFilterErrorTable[k].value, kFilterErrorTable[k].name);
    EXPECT_NEAR(s.parameters[k].cramer_rao_sigma / kFilterErrorTable[k].sigma, 1.0, 0.02)
        << kFilterErrorTable[k].name;
  }
}

// A short-period model whose angle of attack is not measured: only q and q̇ are.
constexpr char kUnmeasuredModel[] = R"([model]
name = "short period, alpha unmeasured"

[parameters]
Za = -1.0
Ma = -4.0
Mq = -2.0
Mde = -5.0

[states]
alpha = { initial = 0.0, free = false }
q = { initial = 0.0, free = false }

[inputs]
de = { channel = "elevator" }

[dynamics]
alpha = "Za * alpha + q"
q = "Ma * alpha + Mq * q + Mde * de"

[outputs]
q = "q"
qdot = { equation = "Ma * alpha + Mq * q + Mde * de", channel = "qdot" }
)";

// Truth of the simulated record.
constexpr double kZa = -1.0, kMa = -4.0, kMq = -2.0, kMde = -5.0;
constexpr double kF[2] = {0.01, 0.02};                // process noise [rad/√s, rad/s/√s]
constexpr double kNoiseQ = 0.002, kNoiseQdot = 0.01;  // measurement noise std

// Writes a record simulated with process noise (Euler-Maruyama, 20 substeps per sample)
// and measurement noise, seeded; "alpha_true" holds the true angle of attack, which
// the model does not read.
void WriteTurbulentRecord(const std::string& path) {
  const int n = 601;
  const double dt = 0.02;
  std::mt19937 rng(31);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::ostringstream text;
  text.precision(17);
  text << "time [s],elevator [rad],q [rad/s],qdot [rad/s^2],alpha_true [rad]\n";
  double alpha = 0.0, q = 0.0;
  auto elevator = [](double t) {
    // 3-2-1-1 of 0.5 s pulses from 1 s, amplitude 0.05 rad.
    if (t >= 1.0 && t < 2.5) return 0.05;
    if (t >= 2.5 && t < 3.5) return -0.05;
    if (t >= 3.5 && t < 4.0) return 0.05;
    if (t >= 4.0 && t < 4.5) return -0.05;
    return 0.0;
  };
  const int sub = 20;
  const double h = dt / sub;
  for (int k = 0; k < n; ++k) {
    const double t = k * dt, de = elevator(t);
    const double qdot = kMa * alpha + kMq * q + kMde * de;
    text << t << "," << de << "," << q + kNoiseQ * normal(rng) << ","
         << qdot + kNoiseQdot * normal(rng) << "," << alpha << "\n";
    for (int j = 0; j < sub; ++j) {
      const double u = elevator(t + j * h);
      const double a_dot = kZa * alpha + q, q_dot = kMa * alpha + kMq * q + kMde * u;
      alpha += h * a_dot + kF[0] * std::sqrt(h) * normal(rng);
      q += h * q_dot + kF[1] * std::sqrt(h) * normal(rng);
    }
  }
  WriteText(path, text.str());
}

constexpr char kFilterCase[] = R"([case]
name = "alpha unmeasured, filter error"
model = "model.toml"
method = "filter-error"

[options]
max_iterations = 50
noise_determinant_tolerance = 1e-7

[process_noise]
alpha = 0.005
q = 0.01

[[records]]
file = "turbulent.csv"
)";

// Estimates by filter error (`filter_kind` in [options]), then smooths: the
// reconstructed angle of attack, which no channel measures, must follow the truth
// within its own σ. Returns the result JSON.
// With `true_parameters` the result's θ are replaced by the truth before smoothing (F and
// R stay as estimated): the smoother's σ is conditional on θ, so this separates its check
// from the parameters' own error.
// With `full_f` F is lower triangular, its element (q, alpha) free from 0.
json EstimateAndSmooth(const std::string& filter_kind, bool true_parameters = false,
                       bool full_f = false) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/model.toml", kUnmeasuredModel);
  std::string text = kFilterCase;
  text.replace(text.find("[options]\n"), 10, "[options]\nfilter = \"" + filter_kind + "\"\n");
  if (full_f) text.replace(text.find("q = 0.01\n"), 9, "q = 0.01\n\"q,alpha\" = 0.0\n");
  if (filter_kind != "steady-state") {
    // The EKF's optimiser stops on the Newton decrement, not on det R.
    const std::string from = "noise_determinant_tolerance = 1e-7\n";
    text.erase(text.find(from), from.size());
  }
  WriteText(dir + "/case.toml", text);
  WriteTurbulentRecord(dir + "/turbulent.csv");
  const CliRun e = Mlid({"estimate", "case.toml", "--out", "result.json"}, dir);
  ExpectNoCrash(e);
  EXPECT_EQ(e.exit_code, 0) << e.Describe();
  if (e.exit_code != 0) return json();
  const json j = json::parse(ReadText(dir + "/result.json"));
  EXPECT_EQ(j.at("options").at("filter"), filter_kind);
  EXPECT_EQ(j.at("process_noise").size(), full_f ? 3u : 2u);
  int diagonal = 0;
  for (const json& f : j.at("process_noise")) {
    const bool off = f.contains("column");
    std::printf("%s (%s%s): %.5g (truth %.5g) sigma %.3g\n",
                f.at("name").get<std::string>().c_str(), f.at("state").get<std::string>().c_str(),
                off ? (", " + f.at("column").get<std::string>()).c_str() : "",
                f.at("value").get<double>(), off ? 0.0 : kF[std::min(diagonal, 1)],
                f.at("std_dev").get<double>());
    if (!off) ++diagonal;
  }
  EXPECT_EQ(diagonal, 2);

  if (true_parameters) {
    json edited = j;
    const std::map<std::string, double> truth = {
        {"Za", kZa}, {"Ma", kMa}, {"Mq", kMq}, {"Mde", kMde}};
    for (json& p : edited.at("parameters")) p["value"] = truth.at(p.at("name").get<std::string>());
    WriteText(dir + "/result.json", edited.dump(2));
  }
  const CliRun s =
      Mlid({"smooth", "case.toml", "--parameters", "result.json", "--out", "states.csv"}, dir);
  ExpectNoCrash(s);
  EXPECT_EQ(s.exit_code, 0) << s.Describe();
  if (s.exit_code != 0) return j;
  ExpectContains(s.out, "wrote states.csv: 601 samples", s);
  // The record format mlid estimate reads, with units in the header.
  const std::string header = ReadText(dir + "/states.csv");
  ExpectContains(header, "time [s],elevator [rad],q [rad/s],qdot [rad/s^2],state:alpha,", s);
  ExpectContains(header, "state:q [rad/s],state_sigma:q [rad/s]", s);
  const Record smoothed = ReadCsvRecord(dir + "/states.csv");
  const Record truth = ReadCsvRecord(dir + "/turbulent.csv");
  EXPECT_EQ(smoothed.num_samples(), 601);
  if (smoothed.num_samples() != 601) return j;
  const Eigen::VectorXd& alpha = smoothed.values("state:alpha");
  const Eigen::VectorXd& sigma = smoothed.values("state_sigma:alpha");
  const Eigen::VectorXd& alpha_true = truth.values("alpha_true");
  // Normalised errors: RMS near 1 for a consistent smoother, none beyond 4.5 σ; and
  // the reconstruction beats a zero guess by far.
  double sum_sq = 0.0, worst = 0.0, error_sq = 0.0, truth_sq = 0.0;
  int counted = 0;
  for (int k = 1; k < 601; ++k) {
    EXPECT_GT(sigma[k], 0.0) << "k = " << k;
    const double z = (alpha[k] - alpha_true[k]) / sigma[k];
    sum_sq += z * z;
    worst = std::max(worst, std::abs(z));
    error_sq += std::pow(alpha[k] - alpha_true[k], 2);
    truth_sq += alpha_true[k] * alpha_true[k];
    ++counted;
  }
  const double rms_z = std::sqrt(sum_sq / counted);
  const double relative_error = std::sqrt(error_sq / truth_sq);
  std::printf("alpha (%s): rms of error/sigma %.3f, worst %.2f sigma, rms error / rms alpha %.4f\n",
              filter_kind.c_str(), rms_z, worst, relative_error);
  EXPECT_GT(rms_z, 0.5);
  EXPECT_LT(rms_z, 1.6);
  EXPECT_LT(worst, 4.5);
  EXPECT_LT(relative_error, 0.1);
  return j;
}

// Measured: rms of error/σ 1.02, worst 3.3 σ, rms error 8.4 % of rms α.
TEST(CliSmooth, ReconstructsAnUnmeasuredState) { EstimateAndSmooth("steady-state"); }

// The same with the time-varying EKF, whose result holds the measurement noise itself
// (ln σ_i estimated with the rest): σ_q and σ_q̇ within 4 of their σ of the truth. Its
// θ land further from the truth on this record (Za −0.63 ± 0.22, Ma −3.62 ± 0.34), and the
// α smoothed with them is 16 % off (rms error/σ 2.0, worst 8 σ) because the smoother's σ
// is conditional on θ; so the smoother is checked with the true θ and the estimated F, R.
// Measured: rms of error/σ 0.98, worst 2.95 σ.
TEST(CliSmooth, ReconstructsAnUnmeasuredStateWithTheExtendedFilter) {
  const json j = EstimateAndSmooth("extended", true);
  ASSERT_TRUE(j.contains("measurement_noise")) << j.dump(1);
  const json& noise = j.at("measurement_noise");
  ASSERT_EQ(noise.size(), 2u);
  const double truth[2] = {kNoiseQ, kNoiseQdot};
  const char* outputs[2] = {"q", "qdot"};
  for (int i = 0; i < 2; ++i) {
    EXPECT_EQ(noise[i].at("output"), outputs[i]);
    const double ln_sigma = noise[i].at("value"), sd = noise[i].at("std_dev");
    std::printf("sigma of %s: %.4g (truth %.4g)\n", outputs[i], std::exp(ln_sigma), truth[i]);
    EXPECT_LT(std::abs(ln_sigma - std::log(truth[i])), 4.0 * sd) << outputs[i];
    EXPECT_NEAR(j.at("noise_covariance")[i][i].get<double>(), std::exp(2.0 * ln_sigma),
                1e-12 * std::exp(2.0 * ln_sigma));
  }
}

// The steady-state filter of the exact DARE with a full F (its (q, alpha) element free,
// truth 0): the result lists the off-diagonal element with its row and column states and
// holds the measurement noise R; mlid smooth runs the EKF on it. The smoother is checked
// with the true θ, as for the extended filter above.
TEST(CliSmooth, ReconstructsAnUnmeasuredStateWithTheDiscreteFilterAndAFullF) {
  const json j = EstimateAndSmooth("discrete-steady-state", true, true);
  ASSERT_TRUE(j.contains("measurement_noise")) << j.dump(1);
  ASSERT_EQ(j.at("process_noise").size(), 3u);
  const json& off = j.at("process_noise")[1];
  EXPECT_EQ(off.at("name"), "f21");
  EXPECT_EQ(off.at("state"), "q");
  EXPECT_EQ(off.at("column"), "alpha");
  EXPECT_LT(std::abs(off.at("value").get<double>()), 4.0 * off.at("std_dev").get<double>());
}

TEST(CliSmooth, RefusesAnOutputErrorResult) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/model.toml", kModel);
  WriteText(dir + "/sim.toml", kSimulation);
  WriteText(dir + "/case.toml", kCase);
  ASSERT_EQ(Mlid({"simulate", "sim.toml"}, dir).exit_code, 0);
  ASSERT_EQ(Mlid({"estimate", "-q", "case.toml", "--out", "oe.json"}, dir).exit_code, 0);
  const CliRun r = Mlid({"smooth", "case.toml", "--parameters", "oe.json", "--out", "s.csv"}, dir);
  ExpectNoCrash(r);
  EXPECT_EQ(r.exit_code, 1) << r.Describe();
  ExpectContains(r.err, "oe.json", r);
  ExpectContains(r.err, "no process noise", r);
  ExpectContains(r.err, "filter-error", r);
  EXPECT_FALSE(fs::exists(dir + "/s.csv"));
  // Without --parameters: a usage error.
  const CliRun u = Mlid({"smooth", "case.toml", "--out", "s.csv"}, dir);
  ExpectNoCrash(u);
  EXPECT_EQ(u.exit_code, 1) << u.Describe();
}

TEST(CliFilterError, BadFilterCasesNameFileLineAndKey) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/model.toml", kUnmeasuredModel);
  WriteTurbulentRecord(dir + "/turbulent.csv");
  struct Bad {
    std::string from, to, marker, part;
  };
  for (const Bad& b : std::vector<Bad>{
           {"method = \"filter-error\"", "method = \"kalman\"", "method", "\"kalman\""},
           {"alpha = 0.005", "alpha = -0.005", "alpha = -", "negative"},
           {"alpha = 0.005", "beta = 0.005", "beta", "'beta' is not a state"},
       }) {
    std::string text = kFilterCase;
    text.replace(text.find(b.from), b.from.size(), b.to);
    WriteText(dir + "/bad.toml", text);
    const CliRun r = Mlid({"estimate", "bad.toml", "--out", "bad.json"}, dir);
    ExpectNoCrash(r);
    EXPECT_EQ(r.exit_code, 1) << r.Describe();
    const std::string where = "bad.toml:" + std::to_string(LineOf(text, b.marker)) + ":";
    EXPECT_TRUE(std::regex_search(r.err, std::regex(where + R"(\d+: )"))) << r.Describe();
    ExpectContains(r.err, b.part, r);
    EXPECT_FALSE(fs::exists(dir + "/bad.json"));
  }
}

// ---------------------------------------------------------------------------------------
// mlid simulate FLIGHT.toml (the 6-DOF aircraft model) and mlid aerodb
// ---------------------------------------------------------------------------------------

const std::string kAircraftDir = kSource + "/examples/aircraft";

// A Navion flight file in `dir`, flying `inputs` (TOML tables) from level trim.
std::string FlightFile(const std::string& dir, const std::string& inputs,
                       const std::string& extra = "") {
  const std::string path = dir + "/flight.toml";
  WriteText(path, "[aircraft]\naero = " + json(kAircraftDir + "/navion.toml").dump() +
                      "\n\n[aircraft.engine]\nmax_thrust_n = 3000.0\ntime_constant_s = 0.5\n\n"
                      "[trim]\nairspeed_mps = 53.6448\naltitude_m = 300.0\n\n"
                      "[simulation]\nsample_time_s = 0.02\nduration_s = 6.0\n\n" +
                      inputs + extra);
  return path;
}

TEST(CliSimulateAircraft, FliesATrimmedThreeTwoOneOneAndWritesARecordEstimateReads) {
  const std::string dir = TestDirectory();
  FlightFile(dir,
             "[inputs.de]\nshape = \"3211\"\namplitude = 0.02\nstart_s = 1.0\npulse_s = 0.5\n");
  const CliRun r = Mlid({"simulate", "flight.toml", "--out", "rec.csv"}, dir);
  ExpectNoCrash(r);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  ExpectContains(r.out, "trim converged", r);
  ExpectContains(r.out, "wrote rec.csv: 301 samples", r);
  const Record rec = ReadCsvRecord(dir + "/rec.csv");
  ASSERT_EQ(rec.num_samples(), 301);
  for (const char* c : {"de", "throttle", "V", "alpha", "q", "theta", "ax", "az", "h"}) {
    ASSERT_TRUE(rec.HasChannel(c)) << c;
  }
  EXPECT_EQ(rec.channel("V").si_unit, "m/s");
  EXPECT_EQ(rec.channel("q").si_unit, "rad/s");
  EXPECT_EQ(rec.channel("az").si_unit, "m/s^2");
  const Eigen::VectorXd& de = rec.values("de");
  const Eigen::VectorXd& q = rec.values("q");
  const Eigen::VectorXd& v = rec.values("V");
  const Eigen::VectorXd& az = rec.values("az");
  // Before the input (t < 1 s) the trim holds still: no pitch rate, constant speed, and
  // the accelerometer at the CG reads the specific force −g cos θ along body z.
  for (int k = 0; k < 50; ++k) {
    EXPECT_NEAR(q[k], 0.0, 1e-7) << k;
    EXPECT_NEAR(v[k], 53.6448, 1e-6) << k;
    EXPECT_NEAR(az[k], -9.80665 * std::cos(rec.values("theta")[k]), 1e-7) << k;
    EXPECT_DOUBLE_EQ(de[k], de[0]);
  }
  // The 3-2-1-1 about the trimmed elevator: +A for 3Δ from 1 s, then −A for 2Δ.
  EXPECT_NEAR(de[60] - de[0], 0.02, 1e-12);    // t = 1.2 s
  EXPECT_NEAR(de[130] - de[0], -0.02, 1e-12);  // t = 2.6 s
  EXPECT_NEAR(de[295] - de[0], 0.0, 1e-12);    // after it
  // The elevator moves the aircraft: Cmde < 0, so +δe pitches the nose down.
  EXPECT_LT(q.segment(50, 60).minCoeff(), -0.01);
  // The trim is in the record's metadata.
  const std::string trim = rec.metadata().at("trim");
  EXPECT_NE(trim.find("throttle="), std::string::npos);
  EXPECT_EQ(trim.find("throttle="), trim.rfind("throttle=")) << "throttle twice: " << trim;
}

TEST(CliSimulateAircraft, ExamplesFlyTheBankToBankProgrammeWithTurbulence) {
  const std::string dir = TestDirectory();
  const CliRun r =
      Mlid({"simulate", kAircraftDir + "/flight_bank_to_bank.toml", "--out", "b2b.csv"}, dir);
  ExpectNoCrash(r);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  const Record rec = ReadCsvRecord(dir + "/b2b.csv");
  ASSERT_TRUE(rec.HasChannel("vg"));
  // Bank to the right and to the left (±0.05 rad aileron pulses).
  EXPECT_GT(rec.values("phi").maxCoeff(), 0.1);
  EXPECT_LT(rec.values("phi").minCoeff(), -0.1);
  // The same seed gives the same record; another seed another noise.
  const CliRun again =
      Mlid({"simulate", kAircraftDir + "/flight_bank_to_bank.toml", "--out", "b2b_again.csv"}, dir);
  ASSERT_EQ(again.exit_code, 0) << again.Describe();
  EXPECT_EQ(ReadText(dir + "/b2b.csv"), ReadText(dir + "/b2b_again.csv"));
  const CliRun other = Mlid({"simulate", kAircraftDir + "/flight_bank_to_bank.toml", "--out",
                             "b2b_seed.csv", "--seed", "99"},
                            dir);
  ASSERT_EQ(other.exit_code, 0) << other.Describe();
  EXPECT_NE(ReadCsvRecord(dir + "/b2b_seed.csv").values("p")[0], rec.values("p")[0]);
}

TEST(CliSimulateAircraft, BadFlightFilesNameFileLineAndKey) {
  const std::string dir = TestDirectory();
  struct Bad {
    std::string inputs, marker, message;
  };
  const std::vector<Bad> cases = {
      {"[inputs.de]\nshape = \"3211\"\namplitud = 0.02\n", "amplitud",
       "unknown key 'amplitud' in [inputs.de] (did you mean 'amplitude'? allowed: shape, "
       "amplitude"},
      {"[inputs.elevator]\nshape = \"step\"\n", "[inputs.elevator]",
       "'elevator' is not an input of the aircraft (inputs: de, da, dr, throttle)"},
      {"[inputs.de]\nshape = \"3212\"\n", "3212", "inputs.de.shape must be one of"},
      {"[inputs.de]\nshape = \"step\"\namplitude = nan\n", "nan", "inputs.de.amplitude is NaN"},
      {"[noise]\nalfa = 0.001\n", "alfa", "'alfa' is not an output (outputs: V, alpha"},
      {"[programme]\nname = \"barrel-roll\"\n", "barrel-roll", "programme.name must be"},
  };
  for (const Bad& b : cases) {
    const std::string path = FlightFile(dir, b.inputs);
    const CliRun r = Mlid({"simulate", "flight.toml", "--out", "x.csv"}, dir);
    ExpectNoCrash(r);
    EXPECT_EQ(r.exit_code, 1) << r.Describe();
    const int line = LineOf(ReadText(path), b.marker);
    ExpectContains(r.err, "flight.toml:" + std::to_string(line) + ":", r);
    ExpectContains(r.err, b.message, r);
    EXPECT_FALSE(fs::exists(dir + "/x.csv"));
  }
  // A trim that does not exist (far too slow for this wing) is refused, not flown.
  WriteText(dir + "/slow.toml",
            "[aircraft]\naero = " + json(kAircraftDir + "/navion.toml").dump() +
                "\n[aircraft.engine]\nmax_thrust_n = 3000.0\n[trim]\nairspeed_mps = 8.0\n"
                "altitude_m = 300.0\n");
  const CliRun slow = Mlid({"simulate", "slow.toml", "--out", "x.csv"}, dir);
  ExpectNoCrash(slow);
  EXPECT_EQ(slow.exit_code, 1) << slow.Describe();
  ExpectContains(slow.err, "[trim]: no trim", slow);
}

// A short-period text model of one aero-database cell, its simulation file and case file.
void AeroDbCell(const std::string& dir, const std::string& tag, double v, double qbar, double cma,
                int seed) {
  std::ostringstream model;
  model.precision(17);
  model
      << "[model]\nname = \"cell\"\n[constants]\nV = " << v << "\nqbar = " << qbar
      << "\nS = 30.0\nm = 7000.0\ncbar = 2.4\nIy = 90000.0\n[parameters]\nCLa = 4.6\n"
      << "Cma = " << cma << "\nCmq = -18.0\nCmde = -1.2\n"
      << "[states]\nalpha = { initial = 0.0, free = false }\nq = { initial = 0.0, free = false }\n"
      << "[inputs]\nde = { channel = \"de\" }\n[variables]\nCL = \"CLa * alpha\"\n"
      << "Cm = \"Cma * alpha + Cmq * q * cbar / (2 * V) + Cmde * de\"\n"
      << "[dynamics]\nalpha = \"q - qbar * S / (m * V) * CL\"\nq = \"qbar * S * cbar / Iy * Cm\"\n"
      << "[outputs]\nalpha = \"alpha\"\nq = \"q\"\naz = { equation = \"-qbar * S / m * CL\", "
      << "channel = \"az\" }\n";
  WriteText(dir + "/model_" + tag + ".toml", model.str());
  WriteText(dir + "/sim_" + tag + ".toml",
            "[simulation]\nmodel = \"model_" + tag + ".toml\"\noutput = \"record_" + tag +
                ".csv\"\nsample_time_s = 0.05\nduration_s = 15.0\nseed = " + std::to_string(seed) +
                "\n[inputs.de]\nshape = \"3211\"\namplitude = 0.02\npulse_s = 0.7\n"
                "[noise]\nalpha = 0.001\nq = 0.002\naz = 0.05\n");
  const CliRun r = Mlid({"simulate", "sim_" + tag + ".toml"}, dir);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  WriteText(dir + "/case_" + tag + ".toml",
            "[case]\nmodel = \"model_" + tag +
                ".toml\"\n[options]\nnoise = \"estimated-diagonal\"\nmax_iterations = 30\n"
                "[[records]]\nfile = \"record_" +
                tag + ".csv\"\n");
}

// A 2 × 2 manifest (Mach × altitude); the (1, 1) cell has no record and is filled.
std::string AeroDbManifest(const std::string& dir, const std::string& extra = "") {
  const double mach[] = {0.3, 0.5}, altitude[] = {2000.0, 6000.0};
  std::ostringstream m;
  m << "[aerodb]\nname = \"cli test\"\nmapping = \"mapping.toml\"\n"
    << extra << "\n[[grid]]\nvariable = \"mach\"\nbreakpoints = [0.3, 0.5]\n"
    << "[[grid]]\nvariable = \"altitude_m\"\nbreakpoints = [2000.0, 6000.0]\n";
  for (int i = 0; i < 2; ++i) {
    for (int j = 0; j < 2; ++j) {
      const std::string tag = std::to_string(i) + std::to_string(j);
      const double t = 288.15 - 0.0065 * altitude[j];
      const double v = mach[i] * std::sqrt(1.4 * 287.05287 * t);
      const double rho = 1.225 * std::pow(t / 288.15, 4.255876);
      if (i + j < 2 && !fs::exists(dir + "/case_" + tag + ".toml"))
        AeroDbCell(dir, tag, v, 0.5 * rho * v * v, -0.8 - 0.01 * i, 10 + 2 * i + j);
      m << "[[cells]]\ncondition = { mach = " << mach[i] << ", altitude_m = " << altitude[j]
        << " }\n";
      if (i + j < 2) m << "case = \"case_" << tag << ".toml\"\n";
    }
  }
  WriteText(dir + "/mapping.toml",
            "[derivative_set]\nname = \"short period\"\ninputs = [\"de\"]\n[conventions]\n"
            "reference_area_m2 = 30.0\nspan_m = 14.0\nchord_m = 2.4\nrate_normalization = "
            "\"true_airspeed\"\nangle_unit = \"rad\"\nforce_axes = \"stability\"\n"
            "[mass]\nmass_kg = 7000.0\nixx_kgm2 = 30000.0\niyy_kgm2 = 90000.0\n"
            "izz_kgm2 = 110000.0\n"
            "[[coefficients.CL]]\nderivative = \"CLalpha\"\nparameter = \"CLa\"\nregressor = "
            "[\"alpha\"]\n[[coefficients.Cm]]\nderivative = \"Cmalpha\"\nparameter = \"Cma\"\n"
            "regressor = [\"alpha\"]\n[[coefficients.Cm]]\nderivative = \"Cmq\"\nparameter = "
            "\"Cmq\"\nregressor = [\"qhat\"]\n[[coefficients.Cm]]\nderivative = \"Cmde\"\n"
            "parameter = \"Cmde\"\nregressor = [\"de\"]\n");
  WriteText(dir + "/db.toml", m.str());
  return dir + "/db.toml";
}

TEST(CliAeroDb, BuildsTheDatabaseAndWritesExportsIdenticalForAnyThreadCount) {
  const std::string dir = TestDirectory();
  AeroDbManifest(dir);
  const CliRun one = Mlid({"aerodb", "db.toml", "--threads", "1", "--csv", "one.csv", "--jsbsim",
                           "db.xml", "--daveml", "db.dml"},
                          dir);
  ExpectNoCrash(one);
  ASSERT_EQ(one.exit_code, 0) << one.Describe();
  ExpectContains(one.out, "wrote db.xml", one);
  ExpectContains(one.out, "wrote db.dml", one);
  ExpectContains(one.out, "filled", one);
  const CliRun two = Mlid({"aerodb", "db.toml", "--threads", "2", "--csv", "two.csv", "-q"}, dir);
  ASSERT_EQ(two.exit_code, 0) << two.Describe();
  EXPECT_EQ(two.out, "");
  const std::string csv = ReadText(dir + "/one.csv");
  ASSERT_FALSE(csv.empty());
  EXPECT_EQ(csv, ReadText(dir + "/two.csv"));
  EXPECT_NE(csv.find("Cmalpha sigma"), std::string::npos);
  // Both exports validate against the schemas when they are there (required with
  // MLID_REQUIRE_REFERENCE_DATA); that they fly is checked below.
  EXPECT_NE(ReadText(dir + "/db.xml").find("<aerodynamics>"), std::string::npos);
  EXPECT_NE(ReadText(dir + "/db.dml").find("griddedTableDef"), std::string::npos);
  const std::string schemas = kSource + "/../shared/schemas";
  const bool can_validate = fs::exists(schemas + "/jsbsim/JSBSim.xsd") &&
                            std::system("xmllint --version >/dev/null 2>&1") == 0;
  if (MLID_REQUIRE_REFERENCE_DATA) {
    EXPECT_TRUE(can_validate) << schemas << " or xmllint missing";
  }
  if (can_validate) {
    EXPECT_EQ(
        std::system(("xmllint --noout --nonet --schema " + Quote(schemas + "/jsbsim/JSBSim.xsd") +
                     " " + Quote(dir + "/db.xml") + " 2>/dev/null")
                        .c_str()),
        0);
    EXPECT_EQ(
        std::system(("XML_CATALOG_FILES=" + Quote(schemas + "/daveml/catalog.xml") +
                     " xmllint --noout --nonet --valid " + Quote(dir + "/db.dml") + " 2>/dev/null")
                        .c_str()),
        0);
  }
}

// The example database (examples/aircraft/aerodb): records flown by `mlid simulate`,
// estimated by `mlid aerodb`, exported to JSBSim and DAVE-ML; both exports then fly in
// `mlid simulate` and give the same flight.
TEST(CliAeroDb, ExampleDatabaseExportsFlyTheSameInJsbsimAndDaveMl) {
  const std::string dir = TestDirectory();
  const std::string src = kAircraftDir + "/aerodb";
  for (const auto& e : fs::directory_iterator(src)) {
    const std::string name = e.path().filename().string();
    if (name.rfind("flight_", 0) == 0) {
      const std::string cell = name.substr(7, 2);
      const CliRun r =
          Mlid({"simulate", e.path().string(), "--out", "record_" + cell + ".csv"}, dir);
      ASSERT_EQ(r.exit_code, 0) << r.Describe();
    } else if (name.rfind("record_", 0) != 0) {
      // record_*.csv in the source tree are a user's own run of the example (the README
      // flies them there); this test flies its own.
      fs::copy_file(e.path(), dir + "/" + name);
    }
  }
  const CliRun db =
      Mlid({"aerodb", "manifest.toml", "--jsbsim", "db.xml", "--daveml", "db.dml"}, dir);
  ExpectNoCrash(db);
  ASSERT_EQ(db.exit_code, 0) << db.Describe();
  ExpectContains(db.out, "9 estimated", db);
  std::vector<Record> flown;
  for (const std::string file : {"db.xml", "db.dml"}) {
    WriteText(dir + "/fly.toml",
              "[aircraft]\naero = \"" + file + "\"\ninputs = { de = \"" +
                  (file == "db.xml" ? "fcs/elevator-pos-rad" : "de") +
                  "\" }\nmass_kg = 1247.379018\nixx_kgm2 = 1420.897\niyy_kgm2 = 4067.453845\n"
                  "izz_kgm2 = 4786.037\n[aircraft.engine]\nmax_thrust_n = 3000.0\n"
                  "[trim]\nairspeed_mps = 50.0\naltitude_m = 1500.0\naileron = \"\"\n"
                  "rudder = \"\"\n[simulation]\nduration_s = 5.0\n"
                  "[inputs.de]\nshape = \"doublet\"\namplitude = 0.02\n");
    const CliRun r = Mlid({"simulate", "fly.toml", "--out", file + ".csv"}, dir);
    ExpectNoCrash(r);
    ASSERT_EQ(r.exit_code, 0) << r.Describe();
    flown.push_back(ReadCsvRecord(dir + "/" + file + ".csv"));
  }
  for (const char* c : {"de", "throttle", "V", "alpha", "q", "theta", "az"}) {
    const Eigen::VectorXd& a = flown[0].values(c);
    const Eigen::VectorXd& b = flown[1].values(c);
    ASSERT_EQ(a.size(), b.size());
    EXPECT_LT((a - b).cwiseAbs().maxCoeff(), 1e-7 * std::max(1.0, a.cwiseAbs().maxCoeff())) << c;
  }
  // The doublet moves the aircraft (the two are not trivially equal).
  EXPECT_GT(flown[0].values("q").cwiseAbs().maxCoeff(), 0.01);
}

// mlid export: a derivative-set file, a flight file (with its engine) and an estimate
// result to JSBSim and DAVE-ML; what JSBSim's loader needs is in the file, the release is
// selectable, and a result without mass is refused for JSBSim by name.
TEST(CliExport, WritesJsbsimAndDaveMlFromASetAFlightAndAResult) {
  const std::string dir = TestDirectory();
  const CliRun set = Mlid({"export", kAircraftDir + "/navion.toml", "--jsbsim", "navion.xml",
                           "--daveml", "navion.dml", "--release", "production"},
                          dir);
  ExpectNoCrash(set);
  ASSERT_EQ(set.exit_code, 0) << set.Describe();
  ExpectContains(set.out, "wrote navion.xml (JSBSim aircraft, release PRODUCTION)", set);
  ExpectContains(set.out, "wrote navion.dml", set);
  const std::string xml = ReadText(dir + "/navion.xml");
  for (const char* part :
       {"release=\"PRODUCTION\"", "<ground_reactions/>", "negated_crossproduct_inertia=\"false\"",
        "<flight_control", "<input>fcs/pitch-trim-cmd-norm</input>", "<emptywt unit=\"LBS\">"}) {
    EXPECT_NE(xml.find(part), std::string::npos) << part;
  }
  EXPECT_EQ(xml.find("<propulsion>"), std::string::npos);  // a set has no engine
  EXPECT_NE(ReadText(dir + "/navion.dml").find("DAVEfunc"), std::string::npos);

  // A flight file: its set, mass and engine; the engine files beside the aircraft file.
  fs::create_directories(dir + "/aircraft/navion");
  const CliRun flight = Mlid({"export", kAircraftDir + "/flight_3211.toml", "--jsbsim",
                              "aircraft/navion/navion.xml", "-q"},
                             dir);
  ASSERT_EQ(flight.exit_code, 0) << flight.Describe();
  EXPECT_EQ(flight.out, "");
  EXPECT_NE(ReadText(dir + "/aircraft/navion/navion.xml").find("<engine file=\"mlid_thrust\">"),
            std::string::npos);
  EXPECT_NE(ReadText(dir + "/aircraft/navion/Engines/mlid_thrust.xml").find("electric_engine"),
            std::string::npos);
  EXPECT_TRUE(fs::exists(dir + "/aircraft/navion/Engines/mlid_direct.xml"));

  // An estimate result carrying its mapping (HFB-320, no [mass]): DAVE-ML is written,
  // JSBSim is refused with the reason and exit 1.
  const CliRun e = Mlid({"estimate", "-q", kEstimateCase, "--out", "result.json"}, dir);
  ASSERT_EQ(e.exit_code, 0) << e.Describe();
  const CliRun dml = Mlid({"export", "result.json", "--daveml", "hfb.dml"}, dir);
  ASSERT_EQ(dml.exit_code, 0) << dml.Describe();
  EXPECT_NE(ReadText(dir + "/hfb.dml").find("CD0"), std::string::npos);
  const CliRun refused = Mlid({"export", "result.json", "--jsbsim", "hfb.xml"}, dir);
  ExpectNoCrash(refused);
  EXPECT_EQ(refused.exit_code, 1) << refused.Describe();
  ExpectContains(refused.err, "no mass properties", refused);
  EXPECT_FALSE(fs::exists(dir + "/hfb.xml"));

  const CliRun nothing = Mlid({"export", kAircraftDir + "/navion.toml"}, dir);
  EXPECT_EQ(nothing.exit_code, 1) << nothing.Describe();
  ExpectContains(nothing.err, "nothing to write", nothing);
  const CliRun release = Mlid(
      {"export", kAircraftDir + "/navion.toml", "--jsbsim", "x.xml", "--release", "final"}, dir);
  EXPECT_EQ(release.exit_code, 1) << release.Describe();
  ExpectContains(release.err, "--release", release);
  const CliRun help = Mlid({"export", "--help"}, dir);
  EXPECT_EQ(help.exit_code, 0) << help.Describe();
  ExpectContains(help.out, "--release", help);
}

TEST(CliAeroDb, BadManifestsAndOptionsExitOne) {
  const std::string dir = TestDirectory();
  AeroDbManifest(dir, "jump_sigma = 3.0\n");
  const CliRun r = Mlid({"aerodb", "db.toml"}, dir);
  ExpectNoCrash(r);
  EXPECT_EQ(r.exit_code, 1) << r.Describe();
  ExpectContains(r.err, "db.toml:4:", r);
  ExpectContains(r.err, "unknown key 'jump_sigma'", r);
  const CliRun missing = Mlid({"aerodb", "none.toml"}, dir);
  EXPECT_EQ(missing.exit_code, 1) << missing.Describe();
  ExpectContains(missing.err, "none.toml", missing);
  AeroDbManifest(dir);
  const CliRun threads = Mlid({"aerodb", "db.toml", "--threads", "-2"}, dir);
  EXPECT_EQ(threads.exit_code, 1) << threads.Describe();
  ExpectContains(threads.err, "--threads", threads);
  // --jsbsim needs the mapping's [mass] (JSBSim divides by the weight): refused before
  // any cell is estimated.
  std::string mapping = ReadText(dir + "/mapping.toml");
  const size_t mass = mapping.find("[mass]");
  ASSERT_NE(mass, std::string::npos);
  mapping.erase(mass, mapping.find("[[coefficients", mass) - mass);
  WriteText(dir + "/mapping.toml", mapping);
  const CliRun no_mass = Mlid({"aerodb", "db.toml", "--jsbsim", "db.xml"}, dir);
  EXPECT_EQ(no_mass.exit_code, 1) << no_mass.Describe();
  ExpectContains(no_mass.err, "[mass]", no_mass);
  EXPECT_EQ(no_mass.out, "") << "estimated before refusing";
}

// ---------------------------------------------------------------------------------------
// Coloured process noise and the equation-error start through the CLI, on the ATTAS
// short-period model (Jategaonkar 2015, §4.21) with records simulated here.

constexpr char kAttasModel[] = R"toml([model]
name = "ATTAS short period"
[parameters]
Z0 = -8.0e-3
Za = -0.53
Zq = 0.094
Zde = 0.74
M0 = 0.43
Ma = -5.4
Mq = -1.8
Mde = -7.9
[states]
alpha = { initial = 0.06, free = false }
q = { initial = 0.0, free = false }
[inputs]
de = {}
[dynamics]
alpha = "Z0 + Za * alpha + (1 + Zq) * q + Zde * de"
q = "M0 + Ma * alpha + Mq * q + Mde * de"
[outputs]
alpha = "alpha"
q = "q"
)toml";

const std::vector<std::string> kAttasNames = {"Z0", "Za", "Zq", "Zde", "M0", "Ma", "Mq", "Mde"};
const double kAttasTruth[8] = {-8.98779e-3, -0.483362, 0.104198, 0.676322,
                               0.475234,    -4.92651,  -2.00573, -7.20806};

// A segment of `n` samples at 0.02 s with x0 = (0.06, 0) and `extra` zero states.
Segment AttasSegment(int n, int extra, bool multistep) {
  const double dt = 0.02;
  Segment s;
  s.name = "attas";
  s.sample_time_s = dt;
  s.time_s = Eigen::VectorXd::LinSpaced(n, 0.0, dt * (n - 1));
  s.inputs.resize(1, n);
  for (int k = 0; k < n; ++k) {
    const double t = dt * k, r = std::fmod(t, 10.0);
    double de = 0.0;
    if (multistep) {  // a 3-2-1-1 every 10 s
      if (r >= 1.0 && r < 2.2) de = 0.02;
      if (r >= 2.2 && r < 3.0) de = -0.02;
      if (r >= 3.0 && r < 3.4) de = 0.02;
      if (r >= 3.4 && r < 3.8) de = -0.02;
    } else {  // two sines (smooth, for the numerical derivatives of equation error)
      de = 0.02 * std::sin(1.1 * t) + 0.01 * std::sin(3.7 * t + 0.5);
    }
    s.inputs(0, k) = de - 0.06;
  }
  s.initial_state = Eigen::VectorXd::Zero(2 + extra);
  s.initial_state[0] = 0.06;
  s.initial_state_free.assign(2 + extra, false);
  return s;
}

void WriteAttasRecord(const Segment& s, const std::string& path) {
  Record record("attas");
  record.set_time_s(s.time_s);
  record.AddChannel({"de", "rad", "rad", s.inputs.row(0).transpose()});
  record.AddChannel({"alpha", "rad", "rad", s.measurements.row(0).transpose()});
  record.AddChannel({"q", "rad/s", "rad/s", s.measurements.row(1).transpose()});
  WriteCsvRecord(record, path);
}

constexpr char kGustCase[] = R"([case]
name = "ATTAS with an alpha gust"
model = "attas.toml"
method = "filter-error"

[options]
noise_determinant_tolerance = 1e-6
max_iterations = 100

[process_noise.gusts.alpha_gust]
target = "alpha"
break_frequency = { value = 1.0, lower = 0.05 }
intensity = 0.01

[[records]]
file = "gust.csv"
)";

// An α gust with ω = 2 rad/s, σ_g = 4e-3 rad simulated in continuous time: mlid
// estimate identifies ω, the result carries the gust's f_g under its state name, mlid
// smooth reconstructs the gust state (which no channel measures) within its σ, and mlid
// simulate flies the augmented model.
TEST(CliGusts, EstimateAndSmoothACaseWithAGust) {
  const std::string dir = TestDirectory();
  auto base = std::make_shared<AutoDiffModel<testing::AttasShortPeriod>>(
      testing::AttasShortPeriod::Signature());
  const ShapedProcessNoiseModel model(base, {{"alpha_gust", "alpha", true}});
  const double omega = 2.0, f_g = 4e-3 * std::sqrt(2.0 * omega);
  Eigen::VectorXd truth(9);
  for (int j = 0; j < 8; ++j) truth[j] = kAttasTruth[j];
  truth[8] = omega;
  Segment s = AttasSegment(2000, 1, true);
  ProcessNoise process;
  process.spectral_density_sqrt = Eigen::Vector3d(0.0, 0.0, f_g);
  process.seed = 301;
  MeasurementNoise measurement;
  measurement.std_dev = Eigen::Vector2d(1e-3, 2e-3);
  measurement.seed = 901;
  Eigen::MatrixXd states;
  std::string message;
  ASSERT_TRUE(SimulateWithProcessNoise(model, truth, s, process, measurement, &s.measurements,
                                       &states, &message))
      << message;
  WriteAttasRecord(s, dir + "/gust.csv");
  WriteText(dir + "/attas.toml", kAttasModel);
  WriteText(dir + "/case.toml", kGustCase);

  const CliRun e = Mlid({"estimate", "case.toml", "--out", "result.json"}, dir);
  ExpectNoCrash(e);
  ASSERT_EQ(e.exit_code, 0) << e.Describe();
  ExpectContains(e.out, "(3 states, 9 parameters", e);
  ExpectContains(e.out, "omega_alpha_gust", e);
  const json j = json::parse(ReadText(dir + "/result.json"));
  EXPECT_EQ(j.at("start").at("method"), "given");
  ASSERT_EQ(j.at("parameters").size(), 9u);
  const json& w = j.at("parameters")[8];
  EXPECT_EQ(w.at("name"), "omega_alpha_gust");
  EXPECT_EQ(w.at("start_value"), 1.0);
  EXPECT_EQ(w.at("lower"), 0.05);
  const double w_value = w.at("value").get<double>(), w_sigma = w.at("std_dev").get<double>();
  std::printf("omega_alpha_gust %.4f +- %.4f (truth %.1f)\n", w_value, w_sigma, omega);
  EXPECT_LT(std::abs(w_value - omega), 3.0 * w_sigma);
  ASSERT_EQ(j.at("process_noise").size(), 3u);
  const json& fg = j.at("process_noise")[2];
  EXPECT_EQ(fg.at("state"), "alpha_gust");
  EXPECT_EQ(fg.at("name"), "f33");
  EXPECT_LT(std::abs(fg.at("value").get<double>() - f_g), 3.0 * fg.at("std_dev").get<double>());

  const CliRun sm =
      Mlid({"smooth", "case.toml", "--parameters", "result.json", "--out", "states.csv"}, dir);
  ExpectNoCrash(sm);
  ASSERT_EQ(sm.exit_code, 0) << sm.Describe();
  const Record smoothed = ReadCsvRecord(dir + "/states.csv");
  ASSERT_TRUE(smoothed.HasChannel("state:alpha_gust"));
  ASSERT_TRUE(smoothed.HasChannel("state_sigma:alpha_gust"));
  const Eigen::VectorXd& g = smoothed.values("state:alpha_gust");
  const Eigen::VectorXd& g_sigma = smoothed.values("state_sigma:alpha_gust");
  double sum_z = 0.0, error_sq = 0.0, truth_sq = 0.0;
  for (int k = 0; k < g.size(); ++k) {
    const double error = g[k] - states(2, k);
    if (k > 0) sum_z += std::pow(error / g_sigma[k], 2);
    error_sq += error * error;
    truth_sq += states(2, k) * states(2, k);
  }
  const double rms_z = std::sqrt(sum_z / (g.size() - 1));
  const double relative = std::sqrt(error_sq / truth_sq);
  std::printf("gust state: rms of error/sigma %.3f, rms error / rms gust %.3f\n", rms_z, relative);
  EXPECT_GT(rms_z, 0.5);
  EXPECT_LT(rms_z, 1.6);
  EXPECT_LT(relative, 0.4);

  // mlid simulate flies the augmented model (the gust stays 0 without process noise).
  const CliRun sim = Mlid({"simulate", "case.toml", "--out", "sim.csv", "--states"}, dir);
  ExpectNoCrash(sim);
  EXPECT_EQ(sim.exit_code, 0) << sim.Describe();

  // Gusts with output error: the CLI names the file, line and table.
  std::string oe = kGustCase;
  oe.replace(oe.find("method = \"filter-error\"\n"), 24, "");
  WriteText(dir + "/oe.toml", oe);
  const CliRun bad = Mlid({"estimate", "oe.toml"}, dir);
  ExpectNoCrash(bad);
  EXPECT_EQ(bad.exit_code, 1) << bad.Describe();
  ExpectContains(bad.err, "oe.toml:" + std::to_string(LineOf(oe, "[process_noise.gusts")) + ":",
                 bad);
  ExpectContains(bad.err, "filter-error", bad);
}

// Start values with every sign wrong: output error from them ends at a far local
// minimum, while with start = "equation-error" the regression's start converges to the
// estimate from the true values. The CLI prints the regression's table before the
// iteration log and the result records where the start came from.
TEST(CliStart, TheEquationErrorStartRescuesAPoorStart) {
  const std::string dir = TestDirectory();
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasSegment(500, 0, false);
  Simulator simulator(model, IntegratorOptions{});
  ASSERT_TRUE(simulator
                  .Simulate(s, Eigen::Map<const Eigen::VectorXd>(kAttasTruth, 8), s.initial_state,
                            &s.measurements)
                  .ok);
  std::mt19937_64 rng(17);
  std::normal_distribution<double> normal;
  for (int k = 0; k < s.num_samples(); ++k) {
    s.measurements(0, k) += 1e-3 * normal(rng);
    s.measurements(1, k) += 2e-3 * normal(rng);
  }
  WriteAttasRecord(s, dir + "/smooth.csv");
  WriteText(dir + "/attas.toml", kAttasModel);
  auto write_case = [&](const std::string& name, double sign, const std::string& options) {
    std::ostringstream text;
    text.precision(17);
    text << "[case]\nmodel = \"attas.toml\"\n\n[options]\nstart_search = \"off\"\n"
         << options << "\n[parameters]\n";
    for (int j = 0; j < 8; ++j) text << kAttasNames[j] << " = " << sign * kAttasTruth[j] << "\n";
    text << "\n[[records]]\nfile = \"smooth.csv\"\n";
    WriteText(dir + "/" + name, text.str());
  };
  write_case("good.toml", 1.0, "");
  write_case("poor.toml", -1.0, "");
  write_case("rescued.toml", -1.0,
             "start = \"equation-error\"\n\n[options.equation_error]\nsmoothing_half_width = 4\n");
  auto run = [&](const std::string& name) {
    const CliRun r = Mlid({"estimate", name, "--out", name + ".json"}, dir);
    ExpectNoCrash(r);
    EXPECT_TRUE(r.exit_code == 0 || r.exit_code == 3) << r.Describe();
    return std::make_pair(r, json::parse(ReadText(dir + "/" + name + ".json")));
  };
  const auto [good_run, good] = run("good.toml");
  const auto [poor_run, poor] = run("poor.toml");
  const auto [rescued_run, rescued] = run("rescued.toml");
  ASSERT_TRUE(good.at("converged").get<bool>()) << good_run.Describe();
  ASSERT_TRUE(rescued.at("converged").get<bool>()) << rescued_run.Describe();
  double worst_poor = 0.0, worst_rescued = 0.0;
  for (int j = 0; j < 8; ++j) {
    const double reference = good.at("parameters")[j].at("value").get<double>();
    const double sigma = good.at("parameters")[j].at("std_dev").get<double>();
    worst_poor =
        std::max(worst_poor,
                 std::abs(poor.at("parameters")[j].at("value").get<double>() - reference) / sigma);
    worst_rescued = std::max(
        worst_rescued,
        std::abs(rescued.at("parameters")[j].at("value").get<double>() - reference) / sigma);
  }
  std::printf(
      "from the wrong-sign start: %s, worst %.3g sigma from the estimate from the truth; "
      "from its equation-error start: worst %.3g sigma\n",
      poor.at("termination").get<std::string>().c_str(), worst_poor, worst_rescued);
  EXPECT_TRUE(!poor.at("converged").get<bool>() || worst_poor > 10.0);
  EXPECT_LT(worst_rescued, 0.01);
  EXPECT_EQ(poor.at("start").at("method"), "given");
  EXPECT_FALSE(poor.at("start").contains("parameters"));

  // The report: the regression's table, then the iteration log.
  const size_t table = rescued_run.out.find("start values from the equation-error regression");
  const size_t log = rescued_run.out.find("iter");
  ASSERT_NE(table, std::string::npos) << rescued_run.Describe();
  ASSERT_NE(log, std::string::npos) << rescued_run.Describe();
  EXPECT_LT(table, log);
  ExpectContains(rescued_run.out, "d(alpha)/dt", rescued_run);
  // The result: where the start came from, and the start each parameter began at.
  const json& start = rescued.at("start");
  EXPECT_EQ(start.at("method"), "equation-error");
  EXPECT_TRUE(start.at("formed").get<bool>());
  EXPECT_EQ(start.at("equations").size(), 2u);
  EXPECT_TRUE(start.at("undetermined").empty());
  ASSERT_EQ(start.at("parameters").size(), 8u);
  for (int j = 0; j < 8; ++j) {
    const json& p = start.at("parameters")[j];
    EXPECT_EQ(p.at("name"), kAttasNames[j]);
    EXPECT_DOUBLE_EQ(p.at("given").get<double>(), -kAttasTruth[j]);
    EXPECT_EQ(p.at("start").get<double>(),
              rescued.at("parameters")[j].at("start_value").get<double>());
    // The regression puts every start on the right side of zero.
    EXPECT_GT(p.at("start").get<double>() * kAttasTruth[j], 0.0) << kAttasNames[j];
  }
}

// Reference case 1 by filter error from start values 50 % off (every other derivative
// halved, the rest times 1.5, of the published output-error table): from them the filter's
// state equations give a non-finite value at t = 31.55 s and the run exits with 3 (its
// result still written); with start = "equation-error" it converges. It stops at a point
// with a lower det R than the published one's but not the same (measured: Cmq −32.2
// against −34.7, 3 σ; f44 5 σ): the check is that it finds the filter-error answer (Cmq
// nearer the filter-error value than the output-error −27.06), not that it reproduces it.
TEST(CliStart, Hfb320FilterErrorFromFiftyPercentOff) {
  REQUIRE_REFERENCE_DATA();
  const std::string dir = TestDirectory();
  std::string text = ReadText(kSource + "/tests/data/hfb320_filter_error.toml");
  text.replace(text.find("../../examples/models/hfb320.toml"), 33,
               kSource + "/examples/models/hfb320.toml");
  const char* names[11] = {"CD0", "CDV", "CDa", "CL0", "CLV", "CLa",
                           "Cm0", "CmV", "Cma", "Cmq", "Cmde"};
  const double oe[11] = {0.1177579, -0.05174591, 0.2348460, -0.2047104, 0.3635490, 3.212322,
                         0.1344130, -0.01390447, -1.002411, -27.05704,  -1.437065};
  std::ostringstream far;
  far.precision(17);
  far << "[parameters]\n";
  for (int j = 0; j < 11; ++j) far << names[j] << " = " << oe[j] * (j % 2 ? 1.5 : 0.5) << "\n";
  text.replace(text.find("[process_noise]"), 0, far.str() + "\n");
  WriteText(dir + "/far.toml", text);
  text.replace(text.find("[options]\n"), 10, "[options]\nstart = \"equation-error\"\n");
  WriteText(dir + "/rescued.toml", text);

  const CliRun given = Mlid({"estimate", "far.toml", "--out", "far.json"}, dir);
  ExpectNoCrash(given);
  EXPECT_EQ(given.exit_code, 3) << given.Describe();
  ExpectContains(given.err, "model failure", given);
  const json g = json::parse(ReadText(dir + "/far.json"));
  EXPECT_EQ(g.at("converged"), false);
  EXPECT_EQ(g.at("start").at("method"), "given");

  const CliRun r = Mlid({"estimate", "rescued.toml", "--out", "rescued.json"}, dir);
  ExpectNoCrash(r);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  const json j = json::parse(ReadText(dir + "/rescued.json"));
  EXPECT_EQ(j.at("start").at("method"), "equation-error");
  EXPECT_TRUE(j.at("start").at("formed").get<bool>());
  EXPECT_TRUE(j.at("start").at("undetermined").empty());
  ASSERT_EQ(j.at("parameters").size(), 11u);
  for (int k = 0; k < 11; ++k) {
    const Published& ref = kFilterErrorTable[k];
    const double value = j.at("parameters")[k].at("value");
    std::printf("%-5s %14.7g  published %14.7g  (%+.2f sigma)\n", ref.name, value, ref.value,
                (value - ref.value) / ref.sigma);
  }
  const double cmq = j.at("parameters")[9].at("value");
  EXPECT_LT(std::abs(cmq - kFilterErrorTable[9].value), std::abs(cmq - oe[9]));
  std::printf("det R %.6g (published start: 3.1255e-31)\n",
              j.at("noise_determinant").get<double>());
}

}  // namespace
}  // namespace mlid

namespace mlid {
namespace {

// mlid gap on three seeded flights of the shipped Navion 3-2-1-1 (two identify, one proof),
// the simulator being the same flight file: nothing is missing, so the verdict is "none",
// exit status 0, and gap.json holds the ranked candidates and the proof figures. A role
// that is neither identify nor proof is an input error naming the gap file's line.
TEST(CliGap, TheShippedNavionAgainstItselfHasNoGap) {
  const std::string dir = TestDirectory() + "/gap";
  fs::create_directories(dir);
  for (const char* f : {"flight_3211.toml", "navion.toml"}) {
    fs::copy_file(kSource + "/examples/aircraft/" + f, dir + "/" + f,
                  fs::copy_options::overwrite_existing);
  }
  std::string records;
  for (int seed = 1; seed <= 3; ++seed) {
    const std::string csv = "navion_" + std::to_string(seed) + ".csv";
    const CliRun sim =
        Mlid({"simulate", "flight_3211.toml", "--out", csv, "--seed", std::to_string(seed)}, dir);
    ASSERT_EQ(sim.exit_code, 0) << sim.Describe();
    records += "[[records]]\nfile = \"" + csv + "\"\ninitial_state = \"measured\"\n";
  }
  WriteText(dir + "/simulator.toml",
            "[case]\nname = \"Navion simulator\"\n[aircraft]\nflight = \"flight_3211.toml\"\n"
            "reduction = \"longitudinal\"\n"
            "outputs = [\"V\", \"alpha\", \"q\", \"theta\", \"ax\", \"az\"]\n"
            "estimate = [\"CLalpha\", \"Cmalpha\", \"Cmq\", \"Cmde\"]\n" +
                records);
  WriteText(dir + "/gap.toml",
            "[gap]\ncase = \"simulator.toml\"\nroles = [\"identify\", \"identify\", \"proof\"]\n");
  const CliRun r = Mlid({"gap", "gap.toml", "--out", "gap.json", "--corrected", "fixed"}, dir);
  ExpectNoCrash(r);
  ASSERT_EQ(r.exit_code, 0) << r.Describe();
  EXPECT_NE(r.out.find("verdict none"), std::string::npos) << r.Describe();
  // Nothing accepted: the corrected simulator is the simulator, its set marked as checked.
  EXPECT_NE(
      ReadText(dir + "/fixed/derivative_set.toml").find("corrected by mlid gap (verdict none)"),
      std::string::npos);
  EXPECT_NE(ReadText(dir + "/fixed/fixes.toml").find("# verdict: none"), std::string::npos);
  const json j = json::parse(ReadText(dir + "/gap.json"));
  EXPECT_EQ(j.at("verdict"), "none");
  EXPECT_TRUE(j.at("accepted").empty());
  ASSERT_FALSE(j.at("candidates").empty());
  double previous = -1e300;
  for (const json& c : j.at("candidates")) {
    EXPECT_FALSE(c.at("accepted").get<bool>());
    EXPECT_TRUE(c.contains("parameters") && c.contains("delta_bic") && c.contains("score"));
    if (c.at("delta_bic").is_number()) {
      EXPECT_GE(c.at("delta_bic").get<double>(), previous);  // ranked
      previous = c.at("delta_bic").get<double>();
    }
  }
  EXPECT_EQ(j.at("gap").at("before").at("cells").size(), 6u);  // one proof record, 6 channels
  EXPECT_LT(std::abs(j.at("gap").at("before").at("value").get<double>()),
            j.at("gap").at("limit").get<double>());

  WriteText(dir + "/bad.toml",
            "[gap]\ncase = \"simulator.toml\"\nroles = [\"identify\", \"fit\", \"proof\"]\n");
  const CliRun bad = Mlid({"gap", "bad.toml"}, dir);
  EXPECT_EQ(bad.exit_code, 1) << bad.Describe();
  EXPECT_NE(bad.err.find("bad.toml:3"), std::string::npos) << bad.Describe();
}

}  // namespace
}  // namespace mlid
