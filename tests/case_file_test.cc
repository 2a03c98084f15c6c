// SPDX-License-Identifier: Apache-2.0
#include "mlid/case_file.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>
#include <vector>

#include "mlid/autodiff_model.h"
#include "mlid/error.h"
#include "mlid/filter_error.h"
#include "mlid/io/record_writer.h"
#include "mlid/output_error.h"
#include "mlid/process_noise_shaping.h"
#include "reference_models.h"
#include "test_files.h"

namespace mlid {
namespace {

namespace fs = std::filesystem;

// A two-state short-period model: every section a case file can refer to is present
// (a constant, free and fixed parameters, two states, an input, two outputs).
constexpr char kModel[] = R"toml(# tiny short period
[model]
name = "tiny short period"

[constants]
c1 = 1.0

[parameters]
Za = -1.0
Zq = { value = 1.0, free = false }
Ma = -4.0
Mq = { value = -2.0, upper = 0.0 }
Mde = -5.0

[states]
alpha = 0.01
q = { initial = 0.02, free = true }

[inputs]
de = {}

[dynamics]
alpha = "Za * alpha + Zq * q"
q = "c1 * (Ma * alpha + Mq * q + Mde * de)"

[outputs]
alpha = "alpha"
q = "q"
)toml";

// Sample values of the hand-written records.
double De(int k) { return 0.01 * std::sin(0.3 * k); }
double Alpha(int k) { return 0.1 + 0.001 * k; }
double Q(int k) { return -0.02 + 0.002 * k; }

// How near a value read back must be to Alpha(k) or Q(k) to be sample k. The record holds
// 17 digits and reads back exactly, but the compiler may round the expected value
// differently from the written one (clang contracts 0.1 + 0.001 * 23 into a fused
// multiply-add: 0.12300000000000001): 1e-12 is far above that rounding and a billion times
// below the step between samples (0.001 in alpha, 0.002 in q), so it still tells which
// sample a window or an initial state took.
constexpr double kSameSample = 1e-12;

// A fresh directory per test under ::testing::TempDir().
std::string TestDirectory() { return testing_files::TestDirectory("mlid_case_file_test"); }
using testing_files::WriteText;

// A CSV record of `n` samples at 0.1 s, with a 5 s gap after sample `jump_after`
// (none when negative). `names` are the header names of de, alpha, q.
void WriteRecord(const std::string& path, int n, int jump_after = -1,
                 const std::vector<std::string>& names = {"de", "alpha", "q"}) {
  std::ostringstream text;
  text.precision(17);
  text << "# made by case_file_test\n";
  text << "time [s]," << names[0] << " [rad]," << names[1] << " [rad]," << names[2] << " [rad/s]\n";
  for (int k = 0; k < n; ++k) {
    const double t = 0.1 * k + (jump_after >= 0 && k > jump_after ? 5.0 : 0.0);
    text << t << "," << De(k) << "," << Alpha(k) << "," << Q(k) << "\n";
  }
  WriteText(path, text.str());
}

// 1-based line of the first line of `text` containing `marker`; fails the test when absent.
int LineOf(const std::string& text, const std::string& marker) {
  std::istringstream in(text);
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    if (line.find(marker) != std::string::npos) return n;
  }
  ADD_FAILURE() << "marker '" << marker << "' not in:\n" << text;
  return -1;
}

// A model, a 50-sample record and the case file in one directory.
struct CaseFiles {
  std::string dir, model, record, case_file;
};

CaseFiles WriteCase(const std::string& case_text, int samples = 50) {
  CaseFiles f;
  f.dir = TestDirectory();
  f.model = f.dir + "/model.toml";
  f.record = f.dir + "/record.csv";
  f.case_file = f.dir + "/case.toml";
  WriteText(f.model, kModel);
  WriteRecord(f.record, samples);
  WriteText(f.case_file, case_text);
  return f;
}

const std::string kHead = R"([case]
name = "test case"
model = "model.toml"
)";

const std::string kRecord = R"(
[[records]]
file = "record.csv"
)";

// Loads a case that must fail; returns the message.
std::string LoadError(const std::string& path) {
  try {
    LoadCaseFile(path);
  } catch (const InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "LoadCaseFile(" << path << ") did not throw InputError";
  return "";
}

// The message must start "<file>:<line>:" and contain every one of `parts`.
void ExpectLocatedError(const CaseFiles& f, const std::string& case_text,
                        const std::string& line_marker, const std::vector<std::string>& parts) {
  const std::string message = LoadError(f.case_file);
  const int line = LineOf(case_text, line_marker);
  const std::string where = f.case_file + ":" + std::to_string(line) + ":";
  EXPECT_EQ(message.rfind(where, 0), 0u)
      << "expected the message to start with '" << where << "'\n  message: " << message;
  for (const std::string& part : parts) {
    EXPECT_NE(message.find(part), std::string::npos)
        << "expected '" << part << "' in the message\n  message: " << message;
  }
}

void ExpectCaseError(const std::string& case_text, const std::string& line_marker,
                     const std::vector<std::string>& parts) {
  const CaseFiles f = WriteCase(case_text);
  ExpectLocatedError(f, case_text, line_marker, parts);
}

TEST(CaseFile, MinimalCaseTakesTheModelDefaults) {
  const CaseFiles f = WriteCase(kHead + kRecord);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  EXPECT_EQ(c.path, f.case_file);
  EXPECT_EQ(c.name, "test case");
  EXPECT_EQ(c.model_path, f.dir + "/model.toml");
  EXPECT_EQ(c.estimation_model, c.model.model);
  ASSERT_EQ(c.records.size(), 1u);
  EXPECT_EQ(c.records[0].file, "record.csv");
  EXPECT_EQ(c.records[0].path, f.dir + "/record.csv");
  ASSERT_EQ(c.segments.size(), 1u);
  const Segment& s = c.segments[0];
  ASSERT_EQ(s.num_samples(), 50);
  EXPECT_DOUBLE_EQ(s.sample_time_s, 0.1);
  for (int k : {0, 17, 49}) {
    EXPECT_DOUBLE_EQ(s.inputs(0, k), De(k)) << "k = " << k;
    EXPECT_DOUBLE_EQ(s.measurements(0, k), Alpha(k)) << "k = " << k;
    EXPECT_DOUBLE_EQ(s.measurements(1, k), Q(k)) << "k = " << k;
  }
  ASSERT_EQ(s.initial_state.size(), 2);
  EXPECT_EQ(s.initial_state[0], 0.01);
  EXPECT_EQ(s.initial_state[1], 0.02);
  EXPECT_EQ(s.initial_state_free, (std::vector<bool>{false, true}));
  ASSERT_EQ(s.constants.size(), 1);
  EXPECT_EQ(s.constants[0], 1.0);
  ASSERT_EQ(c.parameters.size(), 5);
  EXPECT_EQ(c.parameters.names(), c.model.parameters.names());
  EXPECT_EQ(c.parameters[1].free, false);
  EXPECT_EQ(c.parameters[3].upper, 0.0);
  EXPECT_TRUE(c.parameters.priors().empty());
  // Options: the library defaults.
  const OutputErrorOptions defaults;
  EXPECT_EQ(c.options.noise, defaults.noise);
  EXPECT_EQ(c.options.optimizer.max_iterations, defaults.optimizer.max_iterations);
  EXPECT_EQ(c.options.integrator.substeps, defaults.integrator.substeps);
}

TEST(CaseFile, EveryOptionMapsToItsField) {
  const std::string text = kHead + R"(
[options]
noise = "estimated-full"
integrator = "heun"
substeps = 4
input_interpolation = "zero-order-hold"
optimizer = "levenberg-marquardt"
levenberg_marquardt_fallback = false
max_iterations = 17
max_step_halvings = 7
noise_determinant_tolerance = 2.5e-5
relative_cost_tolerance = 1e-9
newton_decrement_tolerance = 1e-6
step_tolerance = 1e-7
rank_threshold = 1e-8
coloured_residual_correction = false
correlation_warning = 0.95
fit_max_lag = 12
jacobians = "central-difference"
central_difference_step = 1e-5
)" + kRecord;
  const CaseFiles f = WriteCase(text);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const OutputErrorOptions& o = c.options;
  EXPECT_EQ(o.noise, NoiseCovariance::kEstimatedFull);
  EXPECT_EQ(o.integrator.method, IntegratorOptions::Method::kHeun);
  EXPECT_EQ(o.integrator.substeps, 4);
  EXPECT_EQ(o.integrator.input_interpolation,
            IntegratorOptions::InputInterpolation::kZeroOrderHold);
  EXPECT_EQ(o.optimizer.method, GaussNewtonOptions::Method::kLevenbergMarquardt);
  EXPECT_FALSE(o.optimizer.levenberg_marquardt_fallback);
  EXPECT_EQ(o.optimizer.max_iterations, 17);
  EXPECT_EQ(o.optimizer.max_step_halvings, 7);
  EXPECT_EQ(o.optimizer.noise_determinant_tolerance, 2.5e-5);
  EXPECT_EQ(o.optimizer.relative_cost_tolerance, 1e-9);
  EXPECT_EQ(o.optimizer.newton_decrement_tolerance, 1e-6);
  EXPECT_EQ(o.optimizer.step_tolerance, 1e-7);
  EXPECT_EQ(o.optimizer.rank_threshold, 1e-8);
  EXPECT_FALSE(o.coloured_residual_correction);
  EXPECT_EQ(o.correlation_warning, 0.95);
  EXPECT_EQ(o.fit_max_lag, 12);
  // Central differences: the estimator gets a wrapper, not the exact model.
  ASSERT_NE(c.estimation_model, nullptr);
  EXPECT_NE(c.estimation_model, c.model.model);
  EXPECT_NE(c.estimation_model->jacobian_method(), c.model.model->jacobian_method());
}

TEST(CaseFile, EachChoiceValueIsAccepted) {
  struct Choice {
    std::string line;
    std::function<bool(const OutputErrorOptions&)> check;
  };
  const std::vector<Choice> choices = {
      {"noise = \"estimated-diagonal\"",
       [](const OutputErrorOptions& o) { return o.noise == NoiseCovariance::kEstimatedDiagonal; }},
      {"integrator = \"rk4\"",
       [](const OutputErrorOptions& o) {
         return o.integrator.method == IntegratorOptions::Method::kRungeKutta4;
       }},
      {"integrator = \"euler\"",
       [](const OutputErrorOptions& o) {
         return o.integrator.method == IntegratorOptions::Method::kEuler;
       }},
      {"input_interpolation = \"linear\"",
       [](const OutputErrorOptions& o) {
         return o.integrator.input_interpolation == IntegratorOptions::InputInterpolation::kLinear;
       }},
      {"optimizer = \"gauss-newton\"",
       [](const OutputErrorOptions& o) {
         return o.optimizer.method == GaussNewtonOptions::Method::kGaussNewton;
       }},
  };
  for (const Choice& choice : choices) {
    const CaseFiles f = WriteCase(kHead + "\n[options]\n" + choice.line + "\n" + kRecord);
    EXPECT_TRUE(choice.check(LoadCaseFile(f.case_file).options)) << choice.line;
  }
}

TEST(CaseFile, NoiseStdGivesADiagonalGivenCovariance) {
  const CaseFiles f = WriteCase(kHead + R"(
[options]
noise = "given"
noise_std = { q = 0.5, alpha = 0.25 }
)" + kRecord);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  EXPECT_EQ(c.options.noise, NoiseCovariance::kGiven);
  Eigen::MatrixXd expected(2, 2);
  expected << 0.0625, 0.0, 0.0, 0.25;  // in output order alpha, q
  EXPECT_EQ(c.options.noise_covariance, expected) << c.options.noise_covariance;
}

TEST(CaseFile, NoiseCovarianceIsReadAsAFullMatrix) {
  const CaseFiles f = WriteCase(kHead + R"(
[options]
noise = "given"
noise_covariance = [[4.0, 1.0], [1.0, 9.0]]
)" + kRecord);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  Eigen::MatrixXd expected(2, 2);
  expected << 4.0, 1.0, 1.0, 9.0;
  EXPECT_EQ(c.options.noise_covariance, expected) << c.options.noise_covariance;
}

TEST(CaseFile, ChannelsMapModelNamesToRecordChannels) {
  CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "renamed.csv"
channels = { de = "elevator", q = "q_meas", alpha = "aoa" }
)");
  WriteRecord(f.dir + "/renamed.csv", 30, -1, {"elevator", "aoa", "q_meas"});
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.segments.size(), 1u);
  const Segment& s = c.segments[0];
  ASSERT_EQ(s.num_samples(), 30);
  EXPECT_DOUBLE_EQ(s.inputs(0, 5), De(5));
  EXPECT_DOUBLE_EQ(s.measurements(0, 5), Alpha(5));
  EXPECT_DOUBLE_EQ(s.measurements(1, 5), Q(5));
}

TEST(CaseFile, ConstantsArePerRecord) {
  CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "record.csv"
constants = { c1 = 0.5 }

[[records]]
file = "record.csv"
)");
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.segments.size(), 2u);
  EXPECT_EQ(c.segments[0].constants[0], 0.5);
  EXPECT_EQ(c.segments[1].constants[0], 1.0);  // the model's default
}

TEST(CaseFile, InitialStateMeasuredTakesTheFirstSample) {
  const CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "record.csv"
first_sample = 11
initial_state = "measured"
)");
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const Eigen::VectorXd& x0 = c.segments[0].initial_state;
  // Sample 11 (1-based) is k = 10.
  EXPECT_NEAR(x0[0], Alpha(10), kSameSample) << x0.transpose();
  EXPECT_NEAR(x0[1], Q(10), kSameSample) << x0.transpose();
}

TEST(CaseFile, InitialStateTableMixesNumbersAndMeasured) {
  const CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "record.csv"
initial_state = { alpha = 0.3, q = "measured" }

[[records]]
file = "record.csv"
initial_state = { q = -0.5 }
)");
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.segments.size(), 2u);
  EXPECT_EQ(c.segments[0].initial_state[0], 0.3);
  EXPECT_NEAR(c.segments[0].initial_state[1], Q(0), kSameSample);
  EXPECT_EQ(c.segments[1].initial_state[0], 0.01);  // the model's default
  EXPECT_EQ(c.segments[1].initial_state[1], -0.5);
}

TEST(CaseFile, InitialStateFromAnEarlierSegment) {
  const CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "record.csv"

[[records]]
file = "record.csv"
first_sample = 21
initial_state_from = 1
)");
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.segments.size(), 2u);
  EXPECT_NEAR(c.segments[1].measurements(0, 0), Alpha(20), kSameSample);
  // The second segment starts from the first measured sample of the first.
  EXPECT_NEAR(c.segments[1].initial_state[0], Alpha(0), kSameSample);
  EXPECT_NEAR(c.segments[1].initial_state[1], Q(0), kSameSample);
}

TEST(CaseFile, EstimateInitialStateTrueFalseOrAList) {
  const CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "record.csv"
estimate_initial_state = true

[[records]]
file = "record.csv"
estimate_initial_state = false

[[records]]
file = "record.csv"
estimate_initial_state = ["alpha"]

[[records]]
file = "record.csv"
)");
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.segments.size(), 4u);
  EXPECT_EQ(c.segments[0].initial_state_free, (std::vector<bool>{true, true}));
  EXPECT_EQ(c.segments[1].initial_state_free, (std::vector<bool>{false, false}));
  EXPECT_EQ(c.segments[2].initial_state_free, (std::vector<bool>{true, false}));
  EXPECT_EQ(c.segments[3].initial_state_free, (std::vector<bool>{false, true}));  // model's
}

TEST(CaseFile, FirstSampleAndNumSamplesSelectAWindow) {
  const CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "record.csv"
first_sample = 5
num_samples = 20

[[records]]
file = "record.csv"
first_sample = 41

[[records]]
file = "record.csv"
num_samples = 3
)");
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.segments.size(), 3u);
  EXPECT_EQ(c.segments[0].num_samples(), 20);
  EXPECT_DOUBLE_EQ(c.segments[0].time_s[0], 0.4);
  EXPECT_NEAR(c.segments[0].measurements(0, 0), Alpha(4), kSameSample);
  EXPECT_NEAR(c.segments[0].measurements(0, 19), Alpha(23), kSameSample);
  EXPECT_EQ(c.segments[1].num_samples(), 10);  // 41..50
  EXPECT_NEAR(c.segments[1].measurements(1, 9), Q(49), kSameSample);
  EXPECT_EQ(c.segments[2].num_samples(), 3);
  EXPECT_NEAR(c.segments[2].measurements(1, 2), Q(2), kSameSample);
}

TEST(CaseFile, SplitAtTimeJumpsGivesOneSegmentPerPiece) {
  CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "jump.csv"
name = "two manoeuvres"
split_at_time_jumps = true
initial_state = "measured"
)");
  WriteRecord(f.dir + "/jump.csv", 40, 14);  // samples 0..14, then 15..39 after a gap
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.records.size(), 1u);
  EXPECT_EQ(c.records[0].records.size(), 2u);
  ASSERT_EQ(c.segments.size(), 2u);
  EXPECT_EQ(c.segments[0].num_samples(), 15);
  EXPECT_EQ(c.segments[1].num_samples(), 25);
  EXPECT_EQ(c.segments[0].name, "two manoeuvres#1");
  EXPECT_EQ(c.segments[1].name, "two manoeuvres#2");
  EXPECT_DOUBLE_EQ(c.segments[1].time_s[0], 0.1 * 15 + 5.0);
  // "measured" is per piece.
  EXPECT_NEAR(c.segments[0].initial_state[0], Alpha(0), kSameSample);
  EXPECT_NEAR(c.segments[1].initial_state[0], Alpha(15), kSameSample);
}

// Issue 10: two manoeuvres stored back to back, read as one segment on a regenerated
// uniform time axis (Jategaonkar's treatment of the lateral ATTAS records); the
// estimators' summaries say that the axis was regenerated.
TEST(CaseFile, RegenerateTimeAxisJoinsThePiecesAsOneSegment) {
  CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "jump.csv"
name = "two manoeuvres"
regenerate_time_axis = true
initial_state = "measured"
)");
  WriteRecord(f.dir + "/jump.csv", 40, 14);  // samples 0..14, then 15..39 after a gap
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.segments.size(), 1u);
  const Segment& s = c.segments[0];
  EXPECT_EQ(s.name, "two manoeuvres");
  ASSERT_EQ(s.num_samples(), 40);
  for (int k = 0; k < 40; ++k) EXPECT_DOUBLE_EQ(s.time_s[k], s.time_s[0] + 0.1 * k) << k;
  EXPECT_NEAR(s.measurements(0, 15), Alpha(15), kSameSample);  // the data are not moved
  ASSERT_EQ(s.warnings.size(), 1u);
  EXPECT_NE(s.warnings[0].find("time axis regenerated as 40 samples of 0.1 s"), std::string::npos)
      << s.warnings[0];
  EXPECT_NE(s.warnings[0].find("1 time jump(s) removed (t = 1.4 s to 6.5 s)"), std::string::npos)
      << s.warnings[0];

  OutputErrorOptions o = c.options;
  o.optimizer.max_iterations = 0;
  const EstimationSummary e = EstimateOutputError(*c.estimation_model, c.parameters, c.segments, o);
  bool said = false;
  for (const std::string& w : e.warnings) {
    said = said || w.find("segment 'two manoeuvres': time axis regenerated") != std::string::npos;
  }
  EXPECT_TRUE(said) << e.FullReport();
}

TEST(CaseFile, RegenerateTimeAxisAndSplitExcludeEachOther) {
  CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "jump.csv"
split_at_time_jumps = true
regenerate_time_axis = true
)");
  WriteRecord(f.dir + "/jump.csv", 40, 14);
  const std::string message = LoadError(f.case_file);
  EXPECT_NE(message.find("regenerate_time_axis"), std::string::npos) << message;
  EXPECT_NE(message.find("exclude each other"), std::string::npos) << message;
}

TEST(CaseFile, WithoutSplittingATimeJumpIsRefused) {
  CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "jump.csv"
)");
  WriteRecord(f.dir + "/jump.csv", 40, 14);
  const std::string message = LoadError(f.case_file);
  EXPECT_NE(message.find("jump.csv"), std::string::npos) << message;
}

TEST(CaseFile, EnvironmentVariablesAreExpandedInPaths) {
  CaseFiles f = WriteCase("");
  WriteRecord(f.dir + "/data/env_record.csv", 20);
  ASSERT_EQ(setenv("MLID_CASE_TEST_DATA", (f.dir + "/data").c_str(), 1), 0);
  const std::string text = kHead + R"(
[[records]]
file = "${MLID_CASE_TEST_DATA}/env_record.csv"
)";
  WriteText(f.case_file, text);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  EXPECT_EQ(c.records[0].file, "${MLID_CASE_TEST_DATA}/env_record.csv");
  EXPECT_EQ(c.records[0].path, f.dir + "/data/env_record.csv");
  EXPECT_EQ(c.segments[0].num_samples(), 20);
  unsetenv("MLID_CASE_TEST_DATA");
}

TEST(CaseFile, AnUnsetEnvironmentVariableIsAnError) {
  unsetenv("MLID_CASE_TEST_SURELY_UNSET");
  const std::string text = kHead + R"(
[[records]]
file = "${MLID_CASE_TEST_SURELY_UNSET}/record.csv"
)";
  ExpectCaseError(text, "file =", {"MLID_CASE_TEST_SURELY_UNSET", "not set"});
}

TEST(CaseFile, RelativePathsAreRelativeToTheCaseFile) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/models/m.toml", kModel);
  WriteRecord(dir + "/data/r.csv", 25);
  WriteText(dir + "/cases/nested/case.toml", R"([case]
model = "../../models/m.toml"

[[records]]
file = "../../data/r.csv"
)");
  // Loaded from elsewhere: the working directory plays no part.
  const CaseDefinition c = LoadCaseFile(dir + "/cases/nested/case.toml");
  EXPECT_EQ(c.model_path, dir + "/cases/nested/../../models/m.toml");
  EXPECT_EQ(c.records[0].path, dir + "/cases/nested/../../data/r.csv");
  EXPECT_EQ(c.segments[0].num_samples(), 25);
  // An absolute path is taken as it is.
  WriteText(dir + "/cases/abs.toml", "[case]\nmodel = \"" + dir + "/models/m.toml\"\n" +
                                         "[[records]]\nfile = \"" + dir + "/data/r.csv\"\n");
  const CaseDefinition a = LoadCaseFile(dir + "/cases/abs.toml");
  EXPECT_EQ(a.model_path, dir + "/models/m.toml");
  EXPECT_EQ(a.records[0].path, dir + "/data/r.csv");
}

TEST(CaseFile, ParseCaseTextResolvesAgainstTheBaseDirectory) {
  const CaseFiles f = WriteCase("");
  const CaseDefinition c = ParseCaseText(kHead + kRecord, "inline case", f.dir);
  EXPECT_EQ(c.path, "inline case");
  EXPECT_EQ(c.model_path, f.dir + "/model.toml");
  EXPECT_EQ(c.segments.size(), 1u);
}

TEST(CaseFile, ParameterOverridesWithBoundsAndPrior) {
  const CaseFiles f = WriteCase(kHead + R"(
[parameters]
Za = -1.5
Zq = { free = true }
Ma = { value = -3.0, lower = -10.0, upper = -1.0, free = false }
Mq = { value = -2.5, prior = { mean = -2.0, sigma = 0.5 } }
)" + kRecord);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const ParameterSet& p = c.parameters;
  ASSERT_EQ(p.size(), 5);
  EXPECT_EQ(p[0].name, "Za");
  EXPECT_EQ(p[0].value, -1.5);
  EXPECT_TRUE(p[0].free);
  EXPECT_EQ(p[1].value, 1.0);  // the model's value, now free
  EXPECT_TRUE(p[1].free);
  EXPECT_EQ(p[2].value, -3.0);
  EXPECT_FALSE(p[2].free);
  EXPECT_EQ(p[2].lower, -10.0);
  EXPECT_EQ(p[2].upper, -1.0);
  EXPECT_EQ(p[3].value, -2.5);
  EXPECT_EQ(p[3].upper, 0.0);   // the model's bound is kept
  EXPECT_EQ(p[4].value, -5.0);  // untouched
  ASSERT_EQ(p.priors().size(), 1u);
  const GaussianPrior& prior = p.priors()[0];
  EXPECT_EQ(prior.names, std::vector<std::string>{"Mq"});
  EXPECT_EQ(prior.mean[0], -2.0);
  EXPECT_EQ(prior.covariance(0, 0), 0.25);
  // The model definition keeps its own values.
  EXPECT_EQ(c.model.parameters[0].value, -1.0);
}

TEST(CaseFile, PriorsWithCovarianceAndWithSigma) {
  const CaseFiles f = WriteCase(kHead + R"(
[[priors]]
names = ["Ma", "Mq"]
mean = [-4.5, -1.5]
covariance = [[0.04, 0.01], [0.01, 0.09]]

[[priors]]
names = ["Za", "Mde"]
mean = [-0.9, -6.0]
sigma = [0.1, 2.0]
)" + kRecord);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const std::vector<GaussianPrior>& priors = c.parameters.priors();
  ASSERT_EQ(priors.size(), 2u);
  EXPECT_EQ(priors[0].names, (std::vector<std::string>{"Ma", "Mq"}));
  EXPECT_EQ(priors[0].mean, Eigen::Vector2d(-4.5, -1.5));
  Eigen::MatrixXd c0(2, 2);
  c0 << 0.04, 0.01, 0.01, 0.09;
  EXPECT_EQ(priors[0].covariance, c0) << priors[0].covariance;
  EXPECT_EQ(priors[1].names, (std::vector<std::string>{"Za", "Mde"}));
  EXPECT_EQ(priors[1].mean, Eigen::Vector2d(-0.9, -6.0));
  Eigen::MatrixXd c1(2, 2);
  c1 << 0.1 * 0.1, 0.0, 0.0, 4.0;
  EXPECT_EQ(priors[1].covariance, c1) << priors[1].covariance;
}

TEST(CaseFile, ACasePriorReplacesTheModelPrior) {
  CaseFiles f = WriteCase(kHead + R"(
[parameters]
Mq = { prior = { mean = -3.0, sigma = 1.0 } }
)" + kRecord);
  std::string model = kModel;
  const std::string from = "Mq = { value = -2.0, upper = 0.0 }";
  model.replace(model.find(from), from.size(),
                "Mq = { value = -2.0, prior = { mean = -2.0, sigma = 0.5 } }");
  WriteText(f.model, model);
  ASSERT_EQ(LoadModelFile(f.model).parameters.priors().size(), 1u);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.parameters.priors().size(), 1u);
  EXPECT_EQ(c.parameters.priors()[0].mean[0], -3.0);
  EXPECT_EQ(c.parameters.priors()[0].covariance(0, 0), 1.0);
}

// ---------------------------------------------------------------------------------
// Bad input: InputError naming file, line and the offending key or name.

std::string ReadText(const std::string& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

// kModel with units declared: alpha in `alpha_unit`, q in `q_unit`, de in `de_unit`.
std::string ModelWithUnits(const std::string& alpha_unit, const std::string& q_unit,
                           const std::string& de_unit) {
  std::string model = kModel;
  auto replace = [&model](const std::string& from, const std::string& to) {
    const size_t at = model.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    model.replace(at, from.size(), to);
  };
  replace("alpha = 0.01\n", "alpha = { initial = 0.01, unit = \"" + alpha_unit + "\" }\n");
  replace("q = { initial = 0.02, free = true }",
          "q = { initial = 0.02, free = true, unit = \"" + q_unit + "\" }");
  replace("de = {}", "de = { unit = \"" + de_unit + "\" }");
  return model;
}

TEST(CaseFileUnits, AChannelOfAnotherDimensionIsRefusedByName) {
  const CaseFiles f = WriteCase(kHead + kRecord);
  WriteText(f.model, ModelWithUnits("rad", "rad/s", "rad"));
  WriteRecord(f.record, 20, -1, {"de", "alpha", "q"});
  std::string text = ReadText(f.record);
  text.replace(text.find("alpha [rad]"), 11, "alpha [m/s]");
  WriteText(f.record, text);
  const std::string message = LoadError(f.case_file);
  EXPECT_NE(message.find(f.record + ": channel 'alpha' is in m/s, but the model's output 'alpha' "
                                    "is an angle (rad)"),
            std::string::npos)
      << message;
}

TEST(CaseFileUnits, ADegreeModelGetsItsChannelsInDegrees) {
  const CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "record.csv"
initial_state = "measured"
)");
  WriteText(f.model, ModelWithUnits("deg", "dps", "deg"));
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const Segment& s = c.segments[0];
  const double deg = 180.0 / 3.14159265358979323846;
  for (int k : {0, 7, 19}) {
    EXPECT_NEAR(s.inputs(0, k), De(k) * deg, 1e-12) << k;
    EXPECT_NEAR(s.measurements(0, k), Alpha(k) * deg, 1e-12) << k;
    EXPECT_NEAR(s.measurements(1, k), Q(k) * deg, 1e-12) << k;
  }
  EXPECT_NEAR(s.initial_state[0], Alpha(0) * deg, 1e-12);  // "measured", in degrees too
  EXPECT_TRUE(s.warnings.empty());
}

TEST(CaseFileUnits, SiUnitsLeaveTheSamplesBitForBit) {
  const CaseFiles f = WriteCase(kHead + kRecord);
  const CaseDefinition plain = LoadCaseFile(f.case_file);
  WriteText(f.model, ModelWithUnits("rad", "rad/s", "rad"));
  const CaseDefinition declared = LoadCaseFile(f.case_file);
  EXPECT_EQ(plain.segments[0].measurements, declared.segments[0].measurements);
  EXPECT_EQ(plain.segments[0].inputs, declared.segments[0].inputs);
}

TEST(CaseFileUnits, AChannelWithoutAUnitIsTakenInTheModelsUnitWithAWarning) {
  const CaseFiles f = WriteCase(kHead + kRecord);
  WriteText(f.model, ModelWithUnits("rad", "rad/s", "rad"));
  std::string text = ReadText(f.record);
  text.replace(text.find("alpha [rad]"), 11, "alpha");
  WriteText(f.record, text);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.segments[0].warnings.size(), 1u);
  EXPECT_EQ(c.segments[0].warnings[0],
            f.record +
                ": channel 'alpha' has no unit; its numbers are taken to be in the unit of the "
                "model's output 'alpha' (rad)");
  EXPECT_DOUBLE_EQ(c.segments[0].measurements(0, 3), Alpha(3));
  // The estimator's summary carries it among its warnings.
  OutputErrorOptions options;
  options.optimizer.max_iterations = 1;
  const EstimationSummary s =
      EstimateOutputError(*c.estimation_model, c.parameters, c.segments, options);
  EXPECT_NE(std::find(s.warnings.begin(), s.warnings.end(), c.segments[0].warnings[0]),
            s.warnings.end());
  // Without units in the model, the same record gives no such warning.
  WriteText(f.model, kModel);
  EXPECT_TRUE(LoadCaseFile(f.case_file).segments[0].warnings.empty());
}

// --- failed-channel deletion: missing_samples, delete_channels, screen -----------------

// The case's record with samples of its own: `edit(k, &alpha, &q)` may change sample k
// (text fields, so that "" and "nan" can be written) before it is written.
void WriteEditedRecord(
    const std::string& path, int n,
    const std::function<void(int, std::string*, std::string*, std::string*)>& edit) {
  std::ostringstream text;
  text.precision(17);
  text << "time [s],de [rad],alpha [rad],q [rad/s]\n";
  for (int k = 0; k < n; ++k) {
    std::ostringstream de, alpha, q;
    de.precision(17);
    alpha.precision(17);
    q.precision(17);
    de << De(k);
    alpha << Alpha(k);
    q << Q(k);
    std::string de_text = de.str(), alpha_text = alpha.str(), q_text = q.str();
    edit(k, &de_text, &alpha_text, &q_text);
    text << 0.1 * k << "," << de_text << "," << alpha_text << "," << q_text << "\n";
  }
  WriteText(path, text.str());
}

// The samples of output `o` that output_used deletes.
int DeletedCount(const Segment& s, int o) {
  if (s.output_used.size() == 0) return 0;
  return static_cast<int>((s.output_used.row(o).array() == 0.0).count());
}

TEST(CaseFileDeletion, DeleteChannelsDeletesAWindowOrAWholeChannel) {
  const CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "record.csv"
delete_channels = [{ channel = "q" }, { channel = "alpha", from = 1.0, to = 1.5 }]
)");
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const Segment& s = c.segments.at(0);
  ASSERT_EQ(s.deleted.size(), 2u);
  EXPECT_EQ(s.deleted[0].channel, "alpha");
  EXPECT_EQ(s.deleted[0].output, 0);
  EXPECT_EQ(s.deleted[0].reason, "deleted by the case file");
  EXPECT_DOUBLE_EQ(s.deleted[0].begin_s, 1.0);
  EXPECT_DOUBLE_EQ(s.deleted[0].end_s, 1.5);
  EXPECT_EQ(s.deleted[0].samples, 6);
  EXPECT_EQ(s.deleted[1].channel, "q");
  EXPECT_EQ(s.deleted[1].samples, 50);
  EXPECT_DOUBLE_EQ(s.deleted[1].end_s, 4.9);
  EXPECT_EQ(DeletedCount(s, 0), 6);
  EXPECT_EQ(DeletedCount(s, 1), 50);
  EXPECT_EQ(s.measurements(0, 10), 0.0);
  EXPECT_NEAR(s.measurements(0, 9), Alpha(9), kSameSample);
  EXPECT_NEAR(s.measurements(0, 16), Alpha(16), kSameSample);
  ASSERT_EQ(s.warnings.size(), 1u);
  EXPECT_NE(s.warnings[0].find("'q'"), std::string::npos) << s.warnings[0];
}

TEST(CaseFileDeletion, AChannelIsNamedByItsRecordChannelOrItsModelOutput) {
  const CaseFiles f = WriteCase(kHead + R"(
[[records]]
file = "record.csv"
channels = { alpha = "alpha_vane" }
delete_channels = [{ channel = "alpha_vane", from = 0.0, to = 0.2 },
                   { channel = "alpha", from = 4.0 }]
)");
  WriteRecord(f.record, 50, -1, {"de", "alpha_vane", "q"});
  const Segment s = LoadCaseFile(f.case_file).segments.at(0);
  ASSERT_EQ(s.deleted.size(), 2u);
  EXPECT_EQ(s.deleted[0].channel, "alpha_vane");
  EXPECT_EQ(s.deleted[0].samples, 3);
  EXPECT_EQ(s.deleted[1].channel, "alpha_vane");
  EXPECT_EQ(s.deleted[1].samples, 10);  // 4.0 ... 4.9 s
}

TEST(CaseFileDeletion, MissingSamplesAreAnErrorOrDeleted) {
  const std::string text = kHead + kRecord;
  CaseFiles f = WriteCase(text);
  WriteEditedRecord(f.record, 50, [](int k, std::string*, std::string* alpha, std::string* q) {
    if (k == 20) *alpha = "";
    if (k == 21) *alpha = "nan";
    if (k == 30) *q = "NaN";
  });
  // The default: the record reader refuses, and says how to delete instead.
  const std::string message = LoadError(f.case_file);
  for (const char* part : {"record.csv:22:", "'alpha'", "empty", "missing_samples = \"delete\""}) {
    EXPECT_NE(message.find(part), std::string::npos) << part << " not in: " << message;
  }
  WriteText(f.case_file, text + "missing_samples = \"delete\"\n");
  const Segment s = LoadCaseFile(f.case_file).segments.at(0);
  ASSERT_EQ(s.deleted.size(), 2u);
  EXPECT_EQ(s.deleted[0].reason, "missing");
  EXPECT_EQ(s.deleted[0].channel, "alpha");
  EXPECT_DOUBLE_EQ(s.deleted[0].begin_s, 2.0);
  EXPECT_DOUBLE_EQ(s.deleted[0].end_s, 2.1);
  EXPECT_EQ(s.deleted[0].samples, 2);
  EXPECT_EQ(s.deleted[1].channel, "q");
  EXPECT_EQ(s.deleted[1].samples, 1);
  EXPECT_EQ(s.measurements(0, 21), 0.0);
  EXPECT_EQ(DeletedCount(s, 0), 2);
  EXPECT_EQ(DeletedCount(s, 1), 1);

  // An input's missing sample cannot be deleted; a missing time is never read.
  WriteEditedRecord(f.record, 50, [](int k, std::string* de, std::string*, std::string*) {
    if (k == 7) *de = "nan";
  });
  const std::string input = LoadError(f.case_file);
  for (const char* part : {"[[records]] #1", "'de'", "input", "sample 8", "cannot be deleted"}) {
    EXPECT_NE(input.find(part), std::string::npos) << part << " not in: " << input;
  }
  WriteText(f.record, "time [s],de [rad],alpha [rad],q [rad/s]\n0,0,0,0\n,0,0,0\n0.2,0,0,0\n");
  const std::string time = LoadError(f.case_file);
  for (const char* part : {"record.csv:3:", "'time'", "the time is missing"}) {
    EXPECT_NE(time.find(part), std::string::npos) << part << " not in: " << time;
  }
}

TEST(CaseFileDeletion, ScreeningFindsAStuckChannelAndGivenSaturationLimits) {
  const std::string text = kHead + kRecord + "screen = true\n";
  CaseFiles f = WriteCase(text);
  // q freezes at its value of sample 19 for samples 20..34 (16 equal samples in all). The
  // frozen value is written for sample 19 too, from the same expression: clang may contract
  // Q(19) into a fused multiply-add in one place and not in the other (kSameSample).
  WriteEditedRecord(f.record, 50, [](int k, std::string*, std::string*, std::string* q) {
    if (k >= 19 && k <= 34) {
      std::ostringstream frozen;
      frozen.precision(17);
      frozen << Q(19);
      *q = frozen.str();
    }
  });
  Segment s = LoadCaseFile(f.case_file).segments.at(0);
  ASSERT_EQ(s.deleted.size(), 1u);
  EXPECT_EQ(s.deleted[0].channel, "q");
  EXPECT_EQ(s.deleted[0].reason, "stuck");
  EXPECT_DOUBLE_EQ(s.deleted[0].begin_s, 1.9);
  EXPECT_DOUBLE_EQ(s.deleted[0].end_s, 3.4);
  EXPECT_EQ(s.deleted[0].samples, 16);

  // A longer stuck_samples keeps it; saturation limits delete alpha from 0.1205 rad on
  // (samples 21..49), and a case-file window comes first.
  WriteText(f.case_file, text + R"(stuck_samples = 17
saturation_limits = { alpha = [-1.0, 0.1205] }
delete_channels = [{ channel = "alpha", from = 4.5 }]
)");
  s = LoadCaseFile(f.case_file).segments.at(0);
  ASSERT_EQ(s.deleted.size(), 2u);
  EXPECT_EQ(s.deleted[0].reason, "saturated");
  EXPECT_DOUBLE_EQ(s.deleted[0].begin_s, 2.1);
  EXPECT_DOUBLE_EQ(s.deleted[0].end_s, 4.4);
  EXPECT_EQ(s.deleted[0].samples, 24);
  EXPECT_EQ(s.deleted[1].reason, "deleted by the case file");
  EXPECT_EQ(s.deleted[1].samples, 5);
  EXPECT_EQ(DeletedCount(s, 0), 29);
  EXPECT_EQ(DeletedCount(s, 1), 0);

  // Without screen, the clean record is left whole.
  WriteText(f.case_file, text);
  WriteRecord(f.record, 50);
  EXPECT_TRUE(LoadCaseFile(f.case_file).segments.at(0).deleted.empty());
}

TEST(CaseFileDeletion, ErrorsNameTheKeyAndLine) {
  const std::string r = kHead + kRecord;
  ExpectCaseError(r + "delete_channels = [{ channel = \"alhpa\" }]\n", "alhpa",
                  {"[[records]] #1.delete_channels[1].channel", "'alhpa'",
                   "not a measured output channel", "did you mean 'alpha'?", "outputs: alpha, q"});
  ExpectCaseError(r + "delete_channels = [{ channel = \"alpha\", from = 3.0, to = 2.0 }]\n",
                  "from = 3.0", {"delete_channels[1]", "from = 3 s is after to = 2 s"});
  ExpectCaseError(r + "delete_channels = [{ channel = \"alpha\", form = 3.0 }]\n", "form",
                  {"unknown key 'form'", "did you mean 'from'"});
  ExpectCaseError(r + "delete_channels = [{ from = 3.0 }]\n", "from = 3.0",
                  {"delete_channels[1] needs channel"});
  ExpectCaseError(
      r + "delete_channels = [{ channel = \"alpha\", from = 100.0, to = 120.0 }]\n", "from = 100.0",
      {"delete_channels[1]", "no sample of the record lies in 100 .. 120 s", "0 to 4.9 s"});
  ExpectCaseError(r + "delete_channels = \"alpha\"\n", "delete_channels",
                  {"delete_channels", "array"});
  ExpectCaseError(r + "missing_samples = \"drop\"\n", "missing_samples",
                  {"[[records]] #1.missing_samples", "\"drop\"", "\"error\", \"delete\""});
  ExpectCaseError(r + "screen = true\nstuck_samples = 1\n", "stuck_samples",
                  {"[[records]] #1.stuck_samples must lie in [2, 1000000], got 1"});
  ExpectCaseError(r + "screen = true\nstuck_tolerance = -0.5\n", "stuck_tolerance",
                  {"[[records]] #1.stuck_tolerance", ">= 0"});
  ExpectCaseError(r + "stuck_samples = 12\n", "stuck_samples",
                  {"[[records]] #1.stuck_samples applies to screened records", "screen = true"});
  ExpectCaseError(r + "screen = true\nsaturation_limits = { alpha = [1.0, -1.0] }\n",
                  "saturation_limits", {"saturation_limits.alpha must be [lower, upper]"});
  ExpectCaseError(r + "screen = true\nsaturation_limits = { alph = [-1.0, 1.0] }\n",
                  "saturation_limits", {"saturation_limits", "'alph'", "did you mean 'alpha'?"});
}

TEST(CaseFileDeletion, AMeasuredInitialStateNeedsItsFirstSample) {
  const std::string text =
      kHead + kRecord + "missing_samples = \"delete\"\ninitial_state = \"measured\"\n";
  CaseFiles f = WriteCase(text);
  WriteEditedRecord(f.record, 50, [](int k, std::string*, std::string* alpha, std::string*) {
    if (k == 0) *alpha = "nan";
  });
  ExpectLocatedError(f, text, "initial_state",
                     {"initial state 'alpha'", "first sample", "missing"});
}

TEST(CaseFileErrors, UnknownKeyInOptions) {
  const std::string text = kHead + "\n[options]\nmax_iteration = 10\n" + kRecord;
  ExpectCaseError(text, "max_iteration", {"unknown key 'max_iteration'", "max_iterations"});
}

TEST(CaseFileErrors, UnknownKeyInRecordsAndCaseAndTop) {
  ExpectCaseError(kHead + kRecord + "fist_sample = 3\n", "fist_sample",
                  {"unknown key 'fist_sample'", "[[records]] #1"});
  ExpectCaseError("[case]\nmodel = \"model.toml\"\nmodle = \"x\"\n" + kRecord, "modle",
                  {"unknown key 'modle'", "[case]"});
  ExpectCaseError(kHead + kRecord + "\n[option]\nnoise = \"given\"\n", "[option]",
                  {"unknown key 'option'"});
}

TEST(CaseFileErrors, WrongTypes) {
  ExpectCaseError(kHead + "\n[options]\nmax_iterations = \"fifty\"\n" + kRecord, "max_iterations",
                  {"options.max_iterations", "integer"});
  ExpectCaseError(kHead + "\n[options]\nmax_iterations = 2.5\n" + kRecord, "max_iterations",
                  {"options.max_iterations", "integer"});
  ExpectCaseError(kHead + "\n[options]\nrank_threshold = \"small\"\n" + kRecord, "rank_threshold",
                  {"options.rank_threshold", "number"});
  ExpectCaseError(kHead + "\n[options]\ncoloured_residual_correction = 1\n" + kRecord,
                  "coloured_residual_correction",
                  {"options.coloured_residual_correction", "true or false"});
  ExpectCaseError(kHead + "\n[options]\nnoise = \"estimated\"\n" + kRecord,
                  "noise =", {"options.noise", "\"estimated\"", "estimated-diagonal"});
  ExpectCaseError(kHead + kRecord + "first_sample = \"3\"\n", "first_sample",
                  {"first_sample", "integer"});
  ExpectCaseError("[case]\nmodel = 3\n" + kRecord, "model = 3", {"case.model", "string"});
  ExpectCaseError(kHead + "\n[parameters]\nMa = \"-4\"\n" + kRecord, "Ma =",
                  {"parameters.Ma", "number"});  // A scalar override must lie within the model's
                                                 // bounds (Mq <= 0), and a table's within
  // its own.
  ExpectCaseError(kHead + "\n[parameters]\nMq = 1.0\n" + kRecord,
                  "Mq =", {"parameters.Mq", "outside"});
  ExpectCaseError(kHead + "\n[parameters]\nMa = { value = 1.0, upper = 0.5 }\n" + kRecord,
                  "Ma =", {"parameters.Ma", "outside"});
  // Numbers as they were written (not "-0.000000"), and crossed bounds said outright.
  ExpectCaseError(
      kHead + "\n[parameters]\nMa = { value = 1.0, lower = -1e-7, upper = 1e-7 }\n" + kRecord,
      "Ma =", {"value 1 lies outside [-1e-07, 1e-07]"});
  ExpectCaseError(
      kHead + "\n[parameters]\nMa = { value = 0.0, lower = 1e-7, upper = -1e-7 }\n" + kRecord,
      "Ma =", {"the lower bound 1e-07 is above the upper bound -1e-07"});
}

TEST(CaseFileErrors, OutOfRangeOptionsNameTheirKey) {
  ExpectCaseError(kHead + "\n[options]\nmax_iterations = 10\nrank_threshold = 2\n" + kRecord,
                  "rank_threshold", {"rank_threshold"});
  ExpectCaseError(kHead + "\n[options]\nmax_iterations = 10\nsubsteps = 0\n" + kRecord, "substeps",
                  {"substeps"});
  ExpectCaseError(kHead + "\n[options]\nsubsteps = 1\nmax_iterations = -1\n" + kRecord,
                  "max_iterations", {"max_iterations"});
  ExpectCaseError(kHead + "\n[options]\nmax_iterations = 4294967297\n" + kRecord, "max_iterations",
                  {"max_iterations", "4294967297", "[0, 10000]"});
  ExpectCaseError(kHead + "\n[options]\ncorrelation_warning = 1.5\n" + kRecord,
                  "correlation_warning", {"correlation_warning"});
  ExpectCaseError(kHead + "\n[options]\ncentral_difference_step = 0.5\n" + kRecord,
                  "central_difference_step", {"central_difference_step"});
  ExpectCaseError(
      kHead + "\n[options]\nnoise = \"given\"\nnoise_std = { alpha = 0.1, q = 0 }\n" + kRecord,
      "noise_std", {"noise_std.q", "> 0"});
  ExpectCaseError(kHead + kRecord + "num_samples = 100\n", "num_samples",
                  {"1..50", "ends after the record's last sample"});
  ExpectCaseError(kHead + kRecord + "num_samples = 1\n", "num_samples",
                  {"samples 1..1", "at least 2 samples are needed"});
  ExpectCaseError(kHead + kRecord + "first_sample = 0\n", "first_sample",
                  {"first_sample must be at least 1"});
  // first_sample - 1 + num_samples overflowed an int: UBSan's signed overflow, then the
  // CLI's "internal error".
  ExpectCaseError(kHead + kRecord + "first_sample = 2\nnum_samples = 2147483647\n", "first_sample",
                  {"samples 2..2147483648", "1..50", "ends after"});
  ExpectCaseError(kHead + kRecord + "first_sample = -2147483648\n", "first_sample",
                  {"first_sample must be at least 1"});
}

TEST(CaseFileErrors, UnknownNames) {
  ExpectCaseError(kHead + "\n[parameters]\nMalpha = -4.0\n" + kRecord, "Malpha",
                  {"'Malpha'", "not a parameter", "Za, Zq, Ma, Mq, Mde"});
  ExpectCaseError(kHead + kRecord + "initial_state = { theta = 0.1 }\n", "initial_state",
                  {"'theta'", "not a state"});
  ExpectCaseError(kHead + kRecord + "estimate_initial_state = [\"alpha\", \"beta\"]\n",
                  "estimate_initial_state", {"'beta'", "not a state"});
  ExpectCaseError(kHead + kRecord + "channels = { elevator = \"de\" }\n", "channels",
                  {"'elevator'", "neither an input nor an output"});
  ExpectCaseError(kHead + kRecord + "constants = { mass = 7000.0 }\n", "constants",
                  {"'mass'", "not a constant"});
  ExpectCaseError(
      kHead + "\n[options]\nnoise = \"given\"\nnoise_std = { alpha = 0.1, r = 0.1 }\n" + kRecord,
      "noise_std", {"'r'", "not a model output"});
  ExpectCaseError(kHead + "\n[[priors]]\nnames = [\"Ma\", \"Nr\"]\nmean = [0.0, 0.0]\n" +
                      "sigma = [1.0, 1.0]\n" + kRecord,
                  "names =", {"'Nr'"});
}

TEST(CaseFileErrors, MissingCaseOrModel) {
  {
    const CaseFiles f = WriteCase(kRecord);
    const std::string message = LoadError(f.case_file);
    EXPECT_EQ(message.rfind(f.case_file + ":", 0), 0u) << message;
    EXPECT_NE(message.find("[case]"), std::string::npos) << message;
  }
  ExpectCaseError("[case]\nname = \"no model\"\n" + kRecord, "[case]", {"model ="});
  // No records at all.
  const CaseFiles f = WriteCase(kHead);
  const std::string message = LoadError(f.case_file);
  EXPECT_EQ(message.rfind(f.case_file + ":", 0), 0u) << message;
  EXPECT_NE(message.find("[[records]]"), std::string::npos) << message;
}

TEST(CaseFileErrors, GivenNoiseNeedsItsCovariance) {
  ExpectCaseError(kHead + "\n[options]\nnoise = \"given\"\n" + kRecord,
                  "noise =", {"noise_std", "noise_covariance"});
  ExpectCaseError(kHead + "\n[options]\nnoise = \"given\"\nnoise_std = { alpha = 0.1 }\n" + kRecord,
                  "noise_std", {"no entry for output 'q'"});
  ExpectCaseError(kHead + "\n[options]\nnoise = \"given\"\nnoise_covariance = [[1.0]]\n" + kRecord,
                  "noise_covariance", {"noise_covariance", "2 rows"});
}

TEST(CaseFileErrors, MissingRecordFile) {
  const std::string text = kHead + "\n[[records]]\nfile = \"no_such_record.csv\"\n";
  ExpectCaseError(text, "no_such_record", {"no_such_record.csv"});
}

TEST(CaseFileErrors, RecordLacksAChannelTheModelNeeds) {
  const std::string text = kHead + "\n[[records]]\nfile = \"renamed.csv\"\n";
  CaseFiles f = WriteCase(text);
  WriteRecord(f.dir + "/renamed.csv", 30, -1, {"de", "alpha", "pitch_rate"});
  ExpectLocatedError(f, text, "renamed.csv", {"renamed.csv", "'q'", "pitch_rate"});
}

TEST(CaseFileErrors, ChannelsOverrideToAMissingChannel) {
  const std::string text = kHead + kRecord + "channels = { q = \"q_body\" }\n";
  const CaseFiles f = WriteCase(text);
  const std::string message = LoadError(f.case_file);
  EXPECT_NE(message.find("'q_body'"), std::string::npos) << message;
  EXPECT_NE(message.find(f.case_file + ":"), std::string::npos) << message;
}

TEST(CaseFileErrors, InvalidTomlNamesLineAndColumn) {
  const std::string text = kHead + "\n[options]\nmax_iterations = = 3\n" + kRecord;
  ExpectCaseError(text, "= = 3", {"invalid TOML"});
}

TEST(CaseFileErrors, AModelFileErrorNamesTheModelFile) {
  CaseFiles f = WriteCase(kHead + kRecord);
  std::string model = kModel;
  const std::string from = "\"Za * alpha + Zq * q\"";
  model.replace(model.find(from), from.size(), "\"Za * sinn(alpha) + Zq * q\"");
  WriteText(f.model, model);
  const std::string message = LoadError(f.case_file);
  const int line = LineOf(model, "sinn");
  EXPECT_NE(message.find(f.model + ":" + std::to_string(line) + ":"), std::string::npos) << message;
  EXPECT_NE(message.find("sinn"), std::string::npos) << message;
}

TEST(CaseFileErrors, CannotOpenTheCaseFile) {
  const std::string dir = TestDirectory();
  const std::string message = LoadError(dir + "/absent.toml");
  EXPECT_NE(message.find(dir + "/absent.toml"), std::string::npos) << message;
}

// ---------------------------------------------------------------------------------
// method = "filter-error": process noise and the filter's options.

const std::string kFilterHead = R"([case]
name = "filter case"
model = "model.toml"
method = "filter-error"
)";

// The tiny model frees q(0); the filter-error estimator holds initial states fixed.
const std::string kFixedRecord = R"(
[[records]]
file = "record.csv"
estimate_initial_state = false
)";

TEST(CaseFileFilterError, ProcessNoiseFreeGivenAndAbsent) {
  const std::string text = kFilterHead + R"(
[process_noise]
alpha = 0.02                                          # identified (SCIDNT option 5)
q = { value = 0.5, free = false, upper = 2.0 }        # given, in the filter (option 6)
)" + kFixedRecord;
  const CaseFiles f = WriteCase(text);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  EXPECT_EQ(c.method, EstimationMethod::kFilterError);
  EXPECT_STREQ(ToString(c.method), "filter-error");
  ASSERT_EQ(c.process_noise.size(), 2);
  EXPECT_EQ(c.process_noise[0].name, "f11");
  EXPECT_EQ(c.process_noise[0].value, 0.02);
  EXPECT_TRUE(c.process_noise[0].free);
  EXPECT_EQ(c.process_noise[0].lower, 0.0);
  EXPECT_TRUE(std::isinf(c.process_noise[0].upper));
  EXPECT_EQ(c.process_noise[1].name, "f22");
  EXPECT_EQ(c.process_noise[1].value, 0.5);
  EXPECT_FALSE(c.process_noise[1].free);
  EXPECT_EQ(c.process_noise[1].upper, 2.0);
  EXPECT_EQ(c.segments[0].initial_state_free, (std::vector<bool>{false, false}));
  // The filter options keep the FVSysID defaults when not given.
  const FilterErrorOptions defaults;
  EXPECT_EQ(c.filter_error_options.max_iterations, defaults.max_iterations);
  EXPECT_EQ(c.filter_error_options.sensitivity_step, defaults.sensitivity_step);
  EXPECT_EQ(c.filter_error_options.compensation_start_iteration, 3);

  // A state not listed has f_ii = 0, held.
  const CaseFiles g = WriteCase(kFilterHead + "\n[process_noise]\nq = 0.1\n" + kFixedRecord);
  const CaseDefinition d = LoadCaseFile(g.case_file);
  ASSERT_EQ(d.process_noise.size(), 2);
  EXPECT_EQ(d.process_noise[0].value, 0.0);
  EXPECT_FALSE(d.process_noise[0].free);
  EXPECT_EQ(d.process_noise[1].value, 0.1);
  EXPECT_TRUE(d.process_noise[1].free);
}

TEST(CaseFileFilterError, EveryFilterOptionMapsToItsField) {
  const std::string text = kFilterHead + R"(
[options]
integrator = "heun"
substeps = 2
input_interpolation = "zero-order-hold"
max_iterations = 21
max_step_halvings = 7
noise_determinant_tolerance = 2e-5
rank_threshold = 1e-9
correlation_warning = 0.95
fit_max_lag = 12
sensitivities = "forward-difference"
sensitivity_step = 3e-4
linearization = "exact"
linearization_step = 2e-4
gain_derivative = "central-difference"
gain_derivative_step = 3e-6
compensation_start_iteration = 0
constrain_gain = false
covariance_point = "last-step"

[process_noise]
alpha = 0.01
)" + kFixedRecord;
  const CaseFiles f = WriteCase(text);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const FilterErrorOptions& o = c.filter_error_options;
  EXPECT_EQ(o.integrator.method, IntegratorOptions::Method::kHeun);
  EXPECT_EQ(o.integrator.substeps, 2);
  EXPECT_EQ(o.integrator.input_interpolation,
            IntegratorOptions::InputInterpolation::kZeroOrderHold);
  EXPECT_EQ(o.max_iterations, 21);
  EXPECT_EQ(o.max_step_halvings, 7);
  EXPECT_EQ(o.noise_determinant_tolerance, 2e-5);
  EXPECT_EQ(o.rank_threshold, 1e-9);
  EXPECT_EQ(o.correlation_warning, 0.95);
  EXPECT_EQ(o.fit_max_lag, 12);
  EXPECT_EQ(o.sensitivities, FilterErrorOptions::Sensitivities::kForwardDifference);
  EXPECT_EQ(o.sensitivity_step, 3e-4);
  EXPECT_EQ(o.linearization, FilterErrorOptions::Linearization::kExact);
  EXPECT_EQ(o.linearization_step, 2e-4);
  EXPECT_EQ(o.gain_derivative, FilterErrorOptions::GainDerivative::kCentralDifference);
  EXPECT_EQ(o.gain_derivative_step, 3e-6);
  EXPECT_EQ(o.compensation_start_iteration, 0);
  EXPECT_FALSE(o.constrain_gain);
  EXPECT_EQ(o.covariance_point, FilterErrorOptions::CovariancePoint::kLastStep);
  // The other spelling of the methods is accepted.
  std::string underscored = text;
  underscored.replace(underscored.find("filter-error"), 12, "filter_error");
  const CaseFiles g = WriteCase(underscored);
  EXPECT_EQ(LoadCaseFile(g.case_file).method, EstimationMethod::kFilterError);
}

TEST(CaseFileFilterErrorErrors, UnknownMethod) {
  ExpectCaseError("[case]\nmodel = \"model.toml\"\nmethod = \"filter-eror\"\n" + kRecord, "method",
                  {"case.method", "\"filter-eror\"", "\"output-error\"", "\"filter-error\""});
}

TEST(CaseFileFilterErrorErrors, NegativeProcessNoise) {
  ExpectCaseError(kFilterHead + "\n[process_noise]\nalpha = -0.02\n" + kFixedRecord,
                  "alpha =", {"process_noise.alpha", "negative"});
  ExpectCaseError(
      kFilterHead + "\n[process_noise]\nq = { value = -1.0, free = false }\n" + kFixedRecord,
      "q =", {"process_noise.q", "negative"});
  ExpectCaseError(
      kFilterHead + "\n[process_noise]\nq = { value = 0.1, lower = -1.0 }\n" + kFixedRecord,
      "q =", {"process_noise.q.lower", ">= 0"});
  ExpectCaseError(
      kFilterHead + "\n[process_noise]\nq = { value = 3.0, upper = 1.0 }\n" + kFixedRecord,
      "q =", {"process_noise.q", "outside"});
  ExpectCaseError(kFilterHead + "\n[process_noise]\nq = nan\n" + kFixedRecord,
                  "q =", {"process_noise.q", "NaN"});
}

TEST(CaseFileFilterErrorErrors, ProcessNoiseOfAStateThatDoesNotExist) {
  ExpectCaseError(kFilterHead + "\n[process_noise]\nalpha = 0.1\ntheta = 0.1\n" + kFixedRecord,
                  "theta =", {"[process_noise]", "'theta'", "not a state", "alpha, q"});
  ExpectCaseError(
      kFilterHead + "\n[process_noise]\nq = { value = 0.1, fre = true }\n" + kFixedRecord, "fre",
      {"unknown key 'fre'", "value, free, lower, upper"});
}

TEST(CaseFileFilterErrorErrors, KeysOfTheOtherMethodAreRefused) {
  ExpectCaseError(kFilterHead + "\n[options]\ncoloured_residual_correction = true\n" + kFixedRecord,
                  "coloured_residual_correction",
                  {"options.coloured_residual_correction", "output-error"});
  ExpectCaseError(kFilterHead + "\n[options]\nnoise = \"given\"\n" + kFixedRecord,
                  "noise =", {"options.noise", "output-error"});
  ExpectCaseError(kHead + "\n[options]\nconstrain_gain = true\n" + kRecord, "constrain_gain",
                  {"options.constrain_gain", "filter-error"});
  ExpectCaseError(kHead + "\n[process_noise]\nalpha = 0.1\n" + kRecord, "[process_noise]",
                  {"[process_noise]", "filter-error"});
}

TEST(CaseFileFilterErrorErrors, FilterOptionsOutOfRange) {
  ExpectCaseError(kFilterHead + "\n[options]\nlinearization_step = 0.0\n" + kFixedRecord,
                  "linearization_step", {"linearization_step", "(0, 1]"});
  ExpectCaseError(kFilterHead + "\n[options]\ncompensation_start_iteration = -2\n" + kFixedRecord,
                  "compensation_start_iteration", {"compensation_start_iteration"});
  ExpectCaseError(kFilterHead + "\n[options]\ncovariance_point = \"end\"\n" + kFixedRecord,
                  "covariance_point", {"options.covariance_point", "\"last-step\""});
  ExpectCaseError(kFilterHead + "\n[options]\nlinearization = \"exactly\"\n" + kFixedRecord,
                  "linearization", {"options.linearization", "\"central-difference\""});
}

TEST(CaseFileFilterErrorErrors, FreeInitialStatesAndPriorsAreRefused) {
  // The tiny model's q(0) is free unless the record fixes it.
  ExpectCaseError(kFilterHead + "\n[process_noise]\nalpha = 0.1\n" + kRecord, "[[records]]",
                  {"[[records]] #1", "initial state 'q'", "fixed"});
  ExpectCaseError(kFilterHead + kRecord + "estimate_initial_state = [\"alpha\"]\n",
                  "estimate_initial_state", {"initial state 'alpha'", "fixed"});
  ExpectCaseError(kFilterHead +
                      "\n[parameters]\nMa = { value = -4.0, prior = { mean = -4.0, "
                      "sigma = 1.0 } }\n" +
                      kFixedRecord,
                  "Ma =", {"parameters.Ma.prior", "no priors"});
  ExpectCaseError(
      kFilterHead + "\n[[priors]]\nnames = [\"Ma\"]\nmean = [0.0]\nsigma = [1.0]\n" + kFixedRecord,
      "[[priors]]", {"[[priors]]", "no priors"});
}
TEST(CaseFileFilterError, ExtendedFilterOptionsMapToTheirFields) {
  const std::string text = kFilterHead + R"(
[options]
filter = "extended"
optimizer = "levenberg-marquardt"
levenberg_marquardt_fallback = false
max_iterations = 40
max_step_halvings = 6
newton_decrement_tolerance = 1e-7
relative_cost_tolerance = 1e-9
step_tolerance = 1e-8
rank_threshold = 1e-9
sensitivities = "central-difference"
sensitivity_step = 2e-6
curvature_step = 3e-6
divergence_ratio = 1e5
divergence_samples = 8
start_relaxation_passes = 4
curvature_difference = "central"
forward_curvature_step = 2e-7
measurement_noise_std = { alpha = 0.002, q = 0.003 }
measurement_noise_free = ["q"]
initial_state_std = { alpha = 0.01 }

[parameters]
Ma = { value = -4.0, prior = { mean = -4.0, sigma = 1.0 } }

[process_noise]
alpha = 0.01
)" + kRecord;  // q(0) stays free: the EKF estimates initial states
  const CaseFiles f = WriteCase(text);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const FilterErrorOptions& o = c.filter_error_options;
  EXPECT_EQ(o.filter, FilterErrorOptions::Filter::kExtended);
  const ExtendedFilterErrorOptions& x = o.extended;
  EXPECT_EQ(x.optimizer.method, GaussNewtonOptions::Method::kLevenbergMarquardt);
  EXPECT_FALSE(x.optimizer.levenberg_marquardt_fallback);
  EXPECT_EQ(x.optimizer.max_iterations, 40);
  EXPECT_EQ(x.optimizer.max_step_halvings, 6);
  EXPECT_EQ(x.optimizer.newton_decrement_tolerance, 1e-7);
  EXPECT_EQ(x.optimizer.relative_cost_tolerance, 1e-9);
  EXPECT_EQ(x.optimizer.step_tolerance, 1e-8);
  EXPECT_EQ(x.optimizer.rank_threshold, 1e-9);
  EXPECT_EQ(x.sensitivities, ExtendedFilterErrorOptions::Sensitivities::kCentralDifference);
  EXPECT_EQ(x.difference_step, 2e-6);
  EXPECT_EQ(x.curvature_step, 3e-6);
  EXPECT_EQ(x.divergence_ratio, 1e5);
  EXPECT_EQ(x.divergence_samples, 8);
  EXPECT_EQ(x.start_relaxation_passes, 4);
  EXPECT_EQ(x.curvature_difference, ExtendedFilterErrorOptions::CurvatureDifference::kCentral);
  EXPECT_EQ(x.forward_curvature_step, 2e-7);
  EXPECT_EQ(x.measurement_noise_sigma, (std::vector<double>{0.002, 0.003}));
  EXPECT_EQ(x.measurement_noise_free, (std::vector<bool>{false, true}));
  ASSERT_EQ(x.initial_covariance.rows(), 2);
  EXPECT_DOUBLE_EQ(x.initial_covariance(0, 0), 1e-4);
  EXPECT_EQ(x.initial_covariance(1, 1), 0.0);
  // Priors and free initial states are accepted with the EKF.
  EXPECT_EQ(c.parameters.priors().size(), 1u);
  EXPECT_EQ(c.segments[0].initial_state_free, (std::vector<bool>{false, true}));
}

TEST(CaseFileFilterErrorErrors, KeysOfTheOtherFilterAreRefused) {
  ExpectCaseError(
      kFilterHead + "\n[options]\nfilter = \"extended\"\nconstrain_gain = true\n" + kRecord,
      "constrain_gain", {"options.constrain_gain", "steady-state", "\"extended\""});
  ExpectCaseError(kFilterHead + "\n[options]\ncurvature_step = 1e-6\n" + kFixedRecord,
                  "curvature_step", {"options.curvature_step", "\"extended\""});
  ExpectCaseError(kFilterHead + "\n[options]\nfilter = \"ekf\"\n" + kFixedRecord,
                  "filter =", {"options.filter", "\"steady-state\", \"extended\""});
  ExpectCaseError(kHead + "\n[options]\nfilter = \"extended\"\n" + kRecord,
                  "filter =", {"options.filter", "filter-error"});
  ExpectCaseError(kFilterHead + "\n[options]\nfilter = \"extended\"\n" +
                      "measurement_noise_std = { alpha = 0.002 }\n" + kRecord,
                  "measurement_noise_std", {"no entry for output 'q'"});
  ExpectCaseError(kFilterHead + "\n[options]\nfilter = \"extended\"\n" +
                      "measurement_noise_std = { alpha = 0.002, q = -1.0 }\n" + kRecord,
                  "measurement_noise_std", {"measurement_noise_std.q", "> 0"});
  ExpectCaseError(kFilterHead + "\n[options]\nfilter = \"extended\"\n" +
                      "initial_state_std = { theta = 0.1 }\n" + kRecord,
                  "initial_state_std", {"'theta'", "not a state"});
  ExpectCaseError(
      kFilterHead + "\n[options]\nfilter = \"extended\"\ncurvature_step = 0.5\n" + kRecord,
      "curvature_step", {"curvature_step", "(0, 0.01]"});
}

// The key an Options message is about is the key its IsValid names (or the key read
// out of its declared range): the EKF's sensitivity_step is the C++ field
// extended.difference_step, and with several keys given the line is that of the key that
// made the options invalid.
TEST(CaseFileFilterErrorErrors, AnInvalidOptionIsLocatedAtItsKeyWhateverItsFieldName) {
  ExpectCaseError(kFilterHead + "\n[options]\nfilter = \"extended\"\nmax_iterations = 20\n" +
                      "sensitivity_step = 0.5\ndivergence_samples = 3\n" + kRecord,
                  "sensitivity_step", {"[options]: ", "difference_step", "(0, 0.01]"});
  ExpectCaseError(kFilterHead + "\n[options]\nfilter = \"extended\"\ndivergence_samples = 0\n" +
                      "sensitivity_step = 1e-5\n" + kRecord,
                  "divergence_samples", {"options.divergence_samples", "[1, 1000000]"});
  // "noise" is part of "noise_determinant_tolerance": the latter's line.
  ExpectCaseError(kHead + "\n[options]\nnoise = \"estimated-full\"\n" +
                      "noise_determinant_tolerance = 2.0\n" + kRecord,
                  "noise_determinant_tolerance", {"noise_determinant_tolerance"});
}

// filter = "discrete-steady-state": the steady-state filter of the exact DARE, with the
// options of the filters that estimate R, priors and free initial states; P_0 is not one
// of its options. A linearisation point names every state and input.
TEST(CaseFileFilterError, DiscreteSteadyStateFilterAndLinearizationPoint) {
  const std::string text = kFilterHead + R"(
[options]
filter = "discrete-steady-state"
max_iterations = 40
measurement_noise_std = { alpha = 0.002, q = 0.003 }
linearization_point = { alpha = 0.05, q = 0.0, de = -0.01 }

[process_noise]
q = 0.1
)" + kRecord;
  const CaseFiles f = WriteCase(text);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const FilterErrorOptions& o = c.filter_error_options;
  EXPECT_EQ(o.filter, FilterErrorOptions::Filter::kDiscreteSteadyState);
  EXPECT_EQ(o.extended.optimizer.max_iterations, 40);
  EXPECT_EQ(o.extended.measurement_noise_sigma, (std::vector<double>{0.002, 0.003}));
  EXPECT_EQ(o.linearization_state, Eigen::Vector2d(0.05, 0.0));
  EXPECT_EQ(o.linearization_input, Eigen::VectorXd::Constant(1, -0.01));
  EXPECT_EQ(c.segments[0].initial_state_free, (std::vector<bool>{false, true}));

  ExpectCaseError(kFilterHead + "\n[options]\nfilter = \"discrete-steady-state\"\n" +
                      "initial_state_std = { alpha = 0.1 }\n" + kRecord,
                  "initial_state_std",
                  {"options.initial_state_std", "\"extended\"", "\"discrete-steady-state\""});
  ExpectCaseError(kFilterHead + "\n[options]\nfilter = \"extended\"\n" +
                      "linearization_point = { alpha = 0.05, q = 0.0, de = 0.0 }\n" + kRecord,
                  "linearization_point", {"options.linearization_point", "\"extended\""});
  ExpectCaseError(
      kFilterHead + "\n[options]\nlinearization_point = { alpha = 0.05, q = 0.0 }\n" + kFixedRecord,
      "linearization_point", {"no value for input 'de'"});
  ExpectCaseError(
      kFilterHead + "\n[options]\nlinearization_point = { alpha = 0.05, r = 0.0 }\n" + kFixedRecord,
      "r = 0.0", {"linearization_point.r", "not a state or input"});
}

// A full (lower-triangular) F: an off-diagonal element is "row_state,column_state"; the
// elements not given are 0, fixed; named f11, f21, f22 in the lower triangle's order.
TEST(CaseFileFilterError, FullProcessNoise) {
  const std::string text = kFilterHead + R"(
[options]
filter = "extended"

[process_noise]
alpha = 0.02
q = 0.1
"q,alpha" = { value = -0.01, lower = -1.0, upper = 1.0 }
)" + kRecord;
  const CaseFiles f = WriteCase(text);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.process_noise.size(), 3);
  EXPECT_EQ(c.process_noise[0].name, "f11");
  EXPECT_EQ(c.process_noise[1].name, "f21");
  EXPECT_EQ(c.process_noise[1].value, -0.01);
  EXPECT_TRUE(c.process_noise[1].free);
  EXPECT_EQ(c.process_noise[1].lower, -1.0);
  EXPECT_EQ(c.process_noise[2].name, "f22");
  EXPECT_EQ(c.process_noise[2].value, 0.1);
  const Eigen::MatrixXd fm = ProcessNoiseMatrix(c.process_noise.values(), 2);
  EXPECT_EQ(fm(1, 0), -0.01);
  EXPECT_EQ(fm(0, 1), 0.0);

  const std::string ekf = kFilterHead + "\n[options]\nfilter = \"extended\"\n[process_noise]\n";
  ExpectCaseError(ekf + "\"alpha,q\" = 0.01\n" + kRecord, "\"alpha,q\"",
                  {"lower triangular", "\"q,alpha\""});
  ExpectCaseError(ekf + "\"q,beta\" = 0.01\n" + kRecord, "\"q,beta\"", {"'beta' is not a state"});
  ExpectCaseError(ekf + "\"q,q\" = 0.01\n" + kRecord, "\"q,q\"", {"diagonal element"});
  ExpectCaseError(kFilterHead + "\n[process_noise]\n\"q,alpha\" = 0.01\n" + kFixedRecord,
                  "\"q,alpha\"", {"filter = \"extended\" or \"discrete-steady-state\"", "ml_fem2"});
}

// --- [case] derivative_set: the estimate -> derivative-set mapping ---------------------

// A mapping of the tiny model's pitch derivatives; `extra` is appended (more terms).
std::string TinyMapping(const std::string& extra = "") {
  return R"([derivative_set]
name = "tiny"
inputs = ["de"]

[conventions]
reference_area_m2 = 2.0
span_m = 3.0
chord_m = 0.5
rate_normalization = "true_airspeed"
angle_unit = "rad"
force_axes = "stability"

[condition]
tas_mps = 50.0

[[coefficients.Cm]]
derivative = "Cmalpha"
parameter = "Ma"
regressor = ["alpha"]
scale = 0.25
[[coefficients.Cm]]
derivative = "Cmde"
parameter = "Mde"
regressor = ["de"]
)" + extra;
}

const std::string kMappedHead = R"([case]
name = "mapped"
model = "model.toml"
derivative_set = "maps/tiny.toml"
)";

TEST(CaseFileDerivativeSet, LoadsTheMappingRelativeToTheCaseFile) {
  const CaseFiles f = WriteCase(kMappedHead + kRecord);
  WriteText(f.dir + "/maps/tiny.toml", TinyMapping());
  const CaseDefinition c = LoadCaseFile(f.case_file);
  EXPECT_EQ(c.derivative_set_path, f.dir + "/maps/tiny.toml");
  ASSERT_TRUE(c.derivative_set.has_value());
  ASSERT_TRUE(c.derivative_set->conventions.has_value());
  EXPECT_EQ(c.derivative_set->conventions->reference_area_m2, 2.0);
  ASSERT_EQ(c.derivative_set->terms.size(), 2u);
  EXPECT_EQ(c.derivative_set->terms[0].parameter, "Ma");
  EXPECT_EQ(c.derivative_set->terms[0].scale, 0.25);
  EXPECT_EQ(c.derivative_set->terms[1].derivative, "Cmde");
  EXPECT_EQ(CaseDerivativeSetPath(f.case_file), f.dir + "/maps/tiny.toml");

  // Without the key: none.
  const CaseFiles g = WriteCase(kHead + kRecord);
  const CaseDefinition plain = LoadCaseFile(g.case_file);
  EXPECT_FALSE(plain.derivative_set.has_value());
  EXPECT_TRUE(plain.derivative_set_path.empty());
  EXPECT_EQ(CaseDerivativeSetPath(g.case_file), "");
}

TEST(CaseFileDerivativeSet, AParameterTheModelLacksIsNamedWithTheCaseFileLine) {
  const std::string text = kMappedHead + kRecord;
  const CaseFiles f = WriteCase(text);
  WriteText(f.dir + "/maps/tiny.toml",
            TinyMapping("[[coefficients.Cm]]\nderivative = \"Cmq\"\nparameter = \"Mqq\"\n"
                        "regressor = [\"qhat\"]\n"));
  ExpectLocatedError(
      f, text, "derivative_set =",
      {"maps parameter 'Mqq'", "derivative 'Cmq'", "does not have", "Za, Zq, Ma, Mq, Mde"});
}

TEST(CaseFileDerivativeSet, TheMappingFilesOwnLineIsInTheMessage) {
  const std::string text = kMappedHead + kRecord;
  const CaseFiles f = WriteCase(text);
  // A typo'd key in the mapping file.
  const std::string mapping = TinyMapping(
      "[[coefficients.Cm]]\nderivative = \"Cmq\"\nparameter = \"Mq\"\nregresor = [\"qhat\"]\n");
  WriteText(f.dir + "/maps/tiny.toml", mapping);
  const std::string message = LoadError(f.case_file);
  const std::string inner =
      f.dir + "/maps/tiny.toml:" + std::to_string(LineOf(mapping, "regresor =")) + ":";
  EXPECT_NE(message.find(inner), std::string::npos) << message;
  EXPECT_NE(message.find("unknown key 'regresor'"), std::string::npos) << message;
  ExpectLocatedError(f, text, "derivative_set =", {"case.derivative_set"});
}

TEST(CaseFileDerivativeSet, AMissingMappingOrOneWithoutConventionsIsRefused) {
  const std::string text = kMappedHead + kRecord;
  const CaseFiles f = WriteCase(text);
  ExpectLocatedError(f, text, "derivative_set =", {"case.derivative_set", "maps/tiny.toml"});
  std::string bare = TinyMapping();
  bare.erase(bare.find("[conventions]"), bare.find("[condition]") - bare.find("[conventions]"));
  WriteText(f.dir + "/maps/tiny.toml", bare);
  ExpectLocatedError(f, text, "derivative_set =", {"has no [conventions]"});
  // A non-string value.
  const std::string number = R"([case]
model = "model.toml"
derivative_set = 3
)" + kRecord;
  ExpectCaseError(number, "derivative_set = 3", {"case.derivative_set must be a string"});
}

// ---------------------------------------------------------------------------------------
// Coloured process noise: [process_noise.gusts.<name>].

TEST(CaseFileGusts, GustsAugmentTheModelParametersProcessNoiseAndSegments) {
  const std::string text = kFilterHead + R"(
[process_noise]
q = 0.1

[process_noise.gusts.alpha_gust]
target = "alpha"
break_frequency = 1.5
intensity = 0.01

[process_noise.gusts.de_gust]
target = "de"
enters_outputs = false
break_frequency = { value = 4.0, free = false, lower = 0.5, upper = 20.0 }
intensity = { value = 0.002, upper = 0.1 }
)" + kFixedRecord;
  const CaseFiles f = WriteCase(text);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.gusts.size(), 2u);
  EXPECT_EQ(c.gusts[0].name, "alpha_gust");
  EXPECT_EQ(c.gusts[0].target, "alpha");
  EXPECT_TRUE(c.gusts[0].enters_outputs);
  EXPECT_EQ(c.gusts[1].name, "de_gust");
  EXPECT_EQ(c.gusts[1].target, "de");
  EXPECT_FALSE(c.gusts[1].enters_outputs);
  // The estimation model is the augmented one: states alpha, q, then the gusts.
  const ModelSignature& sig = c.estimation_model->signature();
  EXPECT_EQ(sig.states, (std::vector<std::string>{"alpha", "q", "alpha_gust", "de_gust"}));
  EXPECT_NE(dynamic_cast<const ShapedProcessNoiseModel*>(c.estimation_model.get()), nullptr);
  EXPECT_EQ(sig.parameters, c.parameters.names());
  // Parameters: the model's five, then the break frequencies.
  ASSERT_EQ(c.parameters.size(), 7);
  EXPECT_EQ(c.parameters[5].name, "omega_alpha_gust");
  EXPECT_EQ(c.parameters[5].value, 1.5);
  EXPECT_TRUE(c.parameters[5].free);
  EXPECT_EQ(c.parameters[5].lower, 1e-3);
  EXPECT_TRUE(std::isinf(c.parameters[5].upper));
  EXPECT_EQ(c.parameters[6].name, "omega_de_gust");
  EXPECT_EQ(c.parameters[6].value, 4.0);
  EXPECT_FALSE(c.parameters[6].free);
  EXPECT_EQ(c.parameters[6].lower, 0.5);
  EXPECT_EQ(c.parameters[6].upper, 20.0);
  // F: f11 (alpha, held at 0), f22 (q), then the gusts' intensities f33, f44.
  ASSERT_EQ(c.process_noise.size(), 4);
  EXPECT_EQ(c.process_noise.names(), (std::vector<std::string>{"f11", "f22", "f33", "f44"}));
  EXPECT_FALSE(c.process_noise[0].free);
  EXPECT_EQ(c.process_noise[1].value, 0.1);
  EXPECT_EQ(c.process_noise[2].value, 0.01);
  EXPECT_TRUE(c.process_noise[2].free);
  EXPECT_EQ(c.process_noise[2].lower, 0.0);
  EXPECT_EQ(c.process_noise[3].value, 0.002);
  EXPECT_EQ(c.process_noise[3].upper, 0.1);
  // Segments: the model's x0, then zeros, held.
  ASSERT_EQ(c.segments.size(), 1u);
  ASSERT_EQ(c.segments[0].initial_state.size(), 4);
  EXPECT_EQ(c.segments[0].initial_state[0], 0.01);
  EXPECT_EQ(c.segments[0].initial_state[1], 0.02);
  EXPECT_EQ(c.segments[0].initial_state[2], 0.0);
  EXPECT_EQ(c.segments[0].initial_state[3], 0.0);
  EXPECT_EQ(c.segments[0].initial_state_free, (std::vector<bool>(4, false)));
  CheckSegment(c.segments[0], sig);
}

TEST(CaseFileGusts, TenStatesWithTheGustsNameFTheWayPastTheNinth) {
  std::string gusts;
  for (int g = 1; g <= 8; ++g) {
    gusts += "\n[process_noise.gusts.g" + std::to_string(g) +
             "]\ntarget = \"alpha\"\nbreak_frequency = 1.0\nintensity = 0.0\n";
  }
  const CaseFiles f = WriteCase(kFilterHead + gusts + kFixedRecord);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  ASSERT_EQ(c.process_noise.size(), 10);
  EXPECT_EQ(c.process_noise[0].name, "f1_1");
  EXPECT_EQ(c.process_noise[9].name, "f10_10");
  EXPECT_EQ(c.estimation_model->num_states(), 10);
}

TEST(CaseFileGustsErrors, BadGustsAreNamedWithTheirLine) {
  auto gust = [](const std::string& body) {
    return kFilterHead + "\n[process_noise.gusts.alpha_gust]\n" + body + kFixedRecord;
  };
  ExpectCaseError(gust("target = \"beta\"\nbreak_frequency = 1.0\nintensity = 0.01\n"), "target =",
                  {"process_noise.gusts.alpha_gust.target", "'beta'",
                   "neither a state nor an input", "alpha, q, de"});
  ExpectCaseError(gust("target = \"alpha\"\nbreak_frequency = 1.0\nintensity = -0.01\n"),
                  "intensity =", {"process_noise.gusts.alpha_gust.intensity", "negative"});
  ExpectCaseError(
      gust("target = \"alpha\"\nbreak_frequency = 0.0\nintensity = 0.01\n"),
      "break_frequency =", {"process_noise.gusts.alpha_gust.break_frequency", "must be > 0"});
  ExpectCaseError(gust("target = \"alpha\"\nbreak_frequency = -2.0\nintensity = 0.01\n"),
                  "break_frequency =", {"break_frequency", "must be > 0"});
  ExpectCaseError(gust("target = \"alpha\"\nbreak_frequency = { value = 1.0, lower = 0.0 }\n"
                       "intensity = 0.01\n"),
                  "break_frequency =", {"break_frequency.lower", "> 0"});
  ExpectCaseError(gust("target = \"alpha\"\nbreak_frequency = 1e-4\nintensity = 0.01\n"),
                  "break_frequency =", {"outside", "smaller lower bound"});
  ExpectCaseError(gust("target = \"alpha\"\nbreak_frequency = nan\nintensity = 0.01\n"),
                  "break_frequency =", {"break_frequency", "NaN"});
  ExpectCaseError(gust("target = \"alpha\"\nbreak_frequncy = 1.0\nintensity = 0.01\n"),
                  "break_frequncy", {"unknown key 'break_frequncy'", "break_frequency"});
  ExpectCaseError(gust("break_frequency = 1.0\nintensity = 0.01\n"), "[process_noise.gusts",
                  {"needs target"});
  ExpectCaseError(gust("target = \"alpha\"\nintensity = 0.01\n"), "[process_noise.gusts",
                  {"needs break_frequency"});
  ExpectCaseError(gust("target = \"alpha\"\nbreak_frequency = 1.0\n"), "[process_noise.gusts",
                  {"needs intensity"});
  ExpectCaseError(
      gust("target = \"alpha\"\nbreak_frequency = 1.0\nintensity = 0.01\nenters_outputs = 1\n"),
      "enters_outputs", {"enters_outputs must be true or false"});
  // The gust state's f_g belongs in its table, not among the states.
  ExpectCaseError(kFilterHead + "\n[process_noise]\nalpha_gust = 0.1\n" +
                      "\n[process_noise.gusts.alpha_gust]\ntarget = \"alpha\"\n" +
                      "break_frequency = 1.0\nintensity = 0.01\n" + kFixedRecord,
                  "alpha_gust = 0.1", {"'alpha_gust' is a gust state", "intensity"});
}

TEST(CaseFileGustsErrors, NamesThatCollideAreRefused) {
  auto named = [](const std::string& name) {
    return kFilterHead + "\n[process_noise.gusts." + name +
           "]\ntarget = \"alpha\"\nbreak_frequency = 1.0\nintensity = 0.01\n" + kFixedRecord;
  };
  ExpectCaseError(named("q"), "[process_noise.gusts", {"'q' is already a state"});
  ExpectCaseError(named("de"), "[process_noise.gusts", {"'de' is already an input"});
  ExpectCaseError(named("Ma"), "[process_noise.gusts", {"'Ma' is already a parameter"});
  // A model parameter with the name of the break frequency.
  const std::string text = kFilterHead +
                           "\n[process_noise.gusts.a]\ntarget = \"alpha\"\n"
                           "break_frequency = 1.0\nintensity = 0.01\n" +
                           kFixedRecord;
  CaseFiles f = WriteCase(text);
  std::string model = kModel;
  model.replace(model.find("Za = -1.0"), 9, "omega_a = -1.0");
  model.replace(model.find("Za * alpha"), 10, "omega_a * alpha");
  WriteText(f.model, model);
  ExpectLocatedError(f, text, "[process_noise.gusts", {"'omega_a'", "break frequency"});
}

TEST(CaseFileGustsErrors, GustsNeedTheFilterErrorMethod) {
  ExpectCaseError(kHead +
                      "\n[process_noise.gusts.alpha_gust]\ntarget = \"alpha\"\n"
                      "break_frequency = 1.0\nintensity = 0.01\n" +
                      kRecord,
                  "[process_noise.gusts",
                  {"coloured process noise", "filter-error", "output-error"});
  ExpectCaseError(kFilterHead + "\n[process_noise.gusts]\n" + kFixedRecord, "[process_noise.gusts]",
                  {"names no gust"});
  ExpectCaseError(kFilterHead + "\n[process_noise.gusts]\nalpha_gust = 3\n" + kFixedRecord,
                  "alpha_gust = 3", {"must be a table"});
}

// ---------------------------------------------------------------------------------------
// [options] start and [options.equation_error].

TEST(CaseFileStart, StartAndEquationErrorOptionsMapToTheirFields) {
  const CaseFiles plain = WriteCase(kHead + kRecord);
  EXPECT_EQ(LoadCaseFile(plain.case_file).start, StartMethod::kGiven);
  EXPECT_STREQ(ToString(StartMethod::kGiven), "given");
  EXPECT_STREQ(ToString(StartMethod::kEquationError), "equation-error");

  const std::string text = kHead + R"(
[options]
start = "equation-error"

[options.equation_error]
state_outputs = { q = "" }
smoothing_half_width = 5
max_iterations = 3
step_tolerance = 1e-6
rank_threshold = 1e-8
)" + kRecord;
  const CaseFiles f = WriteCase(text);
  const CaseDefinition c = LoadCaseFile(f.case_file);
  EXPECT_EQ(c.start, StartMethod::kEquationError);
  const EquationErrorOptions& e = c.equation_error_options;
  // alpha keeps its output of the same name; q is declared unmeasured.
  EXPECT_EQ(e.state_outputs, (std::vector<std::string>{"alpha", ""}));
  EXPECT_EQ(e.smoothing_half_width, 5);
  EXPECT_EQ(e.max_iterations, 3);
  EXPECT_EQ(e.step_tolerance, 1e-6);
  EXPECT_EQ(e.rank_threshold, 1e-8);

  // Both methods; with gusts state_outputs covers the gust states with "".
  const CaseFiles g = WriteCase(kFilterHead + R"(
[options]
start = "equation-error"
[options.equation_error]
state_outputs = { alpha = "q" }
[process_noise.gusts.w]
target = "alpha"
break_frequency = 1.0
intensity = 0.01
)" + kFixedRecord);
  const CaseDefinition d = LoadCaseFile(g.case_file);
  EXPECT_EQ(d.start, StartMethod::kEquationError);
  EXPECT_EQ(d.equation_error_options.state_outputs, (std::vector<std::string>{"q", "q", ""}));
}

TEST(CaseFileStartErrors, BadStartOptionsAreNamed) {
  ExpectCaseError(kHead + "\n[options]\nstart = \"regression\"\n" + kRecord, "start =",
                  {"options.start", "\"regression\"", "\"given\"", "\"equation-error\""});
  ExpectCaseError(kHead + "\n[options.equation_error]\nmax_iterations = 3\n" + kRecord,
                  "[options.equation_error]", {"applies to start = \"equation-error\""});
  const std::string start = kHead + "\n[options]\nstart = \"equation-error\"\n";
  ExpectCaseError(start + "[options.equation_error]\nsmoothing_width = 3\n" + kRecord,
                  "smoothing_width", {"unknown key 'smoothing_width'", "smoothing_half_width"});
  ExpectCaseError(start + "[options.equation_error]\nsmoothing_half_width = 0\n" + kRecord,
                  "smoothing_half_width", {"smoothing_half_width", "[1, 100]"});
  ExpectCaseError(start + "[options.equation_error]\nrank_threshold = 1.5\n" + kRecord,
                  "rank_threshold", {"rank_threshold", "(0, 1)"});
  ExpectCaseError(start + "[options.equation_error]\nstate_outputs = { theta = \"q\" }\n" + kRecord,
                  "state_outputs", {"'theta'", "not a state"});
  ExpectCaseError(start + "[options.equation_error]\nstate_outputs = { q = \"qq\" }\n" + kRecord,
                  "state_outputs", {"state_outputs.q", "\"qq\"", "not an output"});
}

// ---------------------------------------------------------------------------------------
// An estimation through the case-file route: an α gust (ω = 2 rad/s, σ_g = 4e-3 rad)
// simulated in continuous time on the ATTAS short-period model, written as a CSV record,
// read by a case file with [process_noise.gusts.alpha_gust], and estimated by the
// filter-error method from ω = 1 rad/s.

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

Eigen::VectorXd AttasTruth() {
  Eigen::VectorXd p(8);
  p << -8.98779e-3, -0.483362, 0.104198, 0.676322, 0.475234, -4.92651, -2.00573, -7.20806;
  return p;
}

// 40 s at 0.02 s, a 3-2-1-1 elevator every 10 s about −0.06 rad, x0 = (0.06, 0, 0).
Segment AttasGustSegment() {
  const int n = 2000;
  const double dt = 0.02;
  Segment s;
  s.name = "gust";
  s.sample_time_s = dt;
  s.time_s = Eigen::VectorXd::LinSpaced(n, 0.0, dt * (n - 1));
  s.inputs.resize(1, n);
  for (int k = 0; k < n; ++k) {
    const double t = std::fmod(dt * k, 10.0);
    double de = 0.0;
    if (t >= 1.0 && t < 2.2) de = 0.02;
    if (t >= 2.2 && t < 3.0) de = -0.02;
    if (t >= 3.0 && t < 3.4) de = 0.02;
    if (t >= 3.4 && t < 3.8) de = -0.02;
    s.inputs(0, k) = de - 0.06;
  }
  s.constants.resize(0);
  s.initial_state = Eigen::Vector3d(0.06, 0.0, 0.0);
  s.initial_state_free.assign(3, false);
  return s;
}

TEST(CaseFileGusts, TheCaseFileRouteIdentifiesTheBreakFrequency) {
  auto base = std::make_shared<AutoDiffModel<testing::AttasShortPeriod>>(
      testing::AttasShortPeriod::Signature());
  const ShapedProcessNoiseModel truth_model(base, {{"alpha_gust", "alpha", true}});
  const double omega = 2.0, sigma_g = 4e-3, f_g = sigma_g * std::sqrt(2.0 * omega);
  Eigen::VectorXd truth(9);
  truth << AttasTruth(), omega;
  Segment s = AttasGustSegment();
  ProcessNoise process;
  process.spectral_density_sqrt = Eigen::Vector3d(0.0, 0.0, f_g);
  process.seed = 300;
  MeasurementNoise measurement;
  measurement.std_dev = Eigen::Vector2d(1e-3, 2e-3);
  measurement.seed = 900;
  std::string message;
  ASSERT_TRUE(SimulateWithProcessNoise(truth_model, truth, s, process, measurement, &s.measurements,
                                       nullptr, &message))
      << message;
  const std::string dir = TestDirectory();
  Record record("gust");
  record.set_time_s(s.time_s);
  record.AddChannel({"de", "rad", "rad", s.inputs.row(0).transpose()});
  record.AddChannel({"alpha", "rad", "rad", s.measurements.row(0).transpose()});
  record.AddChannel({"q", "rad/s", "rad/s", s.measurements.row(1).transpose()});
  WriteCsvRecord(record, dir + "/gust.csv");
  WriteText(dir + "/attas.toml", kAttasModel);
  const std::string text = R"([case]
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
  WriteText(dir + "/case.toml", text);
  const CaseDefinition c = LoadCaseFile(dir + "/case.toml");
  ASSERT_EQ(c.parameters.size(), 9);
  ASSERT_EQ(c.process_noise.size(), 3);
  const EstimationSummary e = EstimateFilterError(
      *c.estimation_model, c.parameters, c.process_noise, c.segments, c.filter_error_options);
  std::printf("%s\n%s", e.BriefReport().c_str(), e.EstimateTable().c_str());
  ASSERT_TRUE(e.converged() ||
              (e.termination == TerminationType::kNoDescent && e.log.back().relative_change < 1e-3))
      << e.message;
  ASSERT_EQ(e.parameters.size(), 12u);
  const ParameterEstimate& w = e.parameters[8];
  EXPECT_EQ(w.name, "omega_alpha_gust");
  ASSERT_TRUE(std::isfinite(w.cramer_rao_sigma));
  EXPECT_LT(std::abs(w.value - omega), 3.0 * w.cramer_rao_sigma)
      << "omega " << w.value << " +- " << w.cramer_rao_sigma;
  const ParameterEstimate& fg = e.parameters[11];
  EXPECT_EQ(fg.name, "f33");
  EXPECT_LT(std::abs(fg.value - f_g), 3.0 * fg.cramer_rao_sigma)
      << "f_g " << fg.value << " +- " << fg.cramer_rao_sigma << " (truth " << f_g << ")";

  // The same numbers as the library route on the segment before it was written.
  ParameterSet theta, f;
  for (int j = 0; j < 9; ++j) theta.Add(c.parameters[j]);
  for (int i = 0; i < 3; ++i) f.Add(c.process_noise[i]);
  const EstimationSummary direct =
      EstimateFilterError(truth_model, theta, f, {s}, c.filter_error_options);
  ASSERT_EQ(direct.parameters.size(), e.parameters.size());
  for (size_t j = 0; j < e.parameters.size(); ++j) {
    EXPECT_NEAR(direct.parameters[j].value, e.parameters[j].value,
                1e-9 * std::max(1.0, std::abs(e.parameters[j].value)))
        << e.parameters[j].name;
  }
}

// ---------------------------------------------------------------------------------
// [stabilisation]: the output-feedback gain of stabilised output error.

TEST(CaseFileStabilisation, TheGainIsReadByStateAndOutputName) {
  const std::string text = kHead + R"(
[stabilisation]
gain = { alpha = { alpha = 0.2 }, q = { q = 0.3, alpha = -0.05 } }
)" + kRecord;
  const CaseDefinition c = LoadCaseFile(WriteCase(text).case_file);
  Eigen::MatrixXd expected(2, 2);
  expected << 0.2, 0.0, -0.05, 0.3;  // rows: states (alpha, q); columns: outputs (alpha, q)
  EXPECT_EQ(c.options.stabilisation_gain, expected);
  EXPECT_TRUE(c.options.stabilised());

  // The same as sub-tables; an all-zero gain is plain output error.
  const std::string tables = kHead + R"(
[stabilisation.gain.q]
q = 0
)" + kRecord;
  const CaseDefinition zero = LoadCaseFile(WriteCase(tables).case_file);
  EXPECT_EQ(zero.options.stabilisation_gain, Eigen::MatrixXd::Zero(2, 2));
  EXPECT_FALSE(zero.options.stabilised());
  // Without the section there is no gain.
  EXPECT_EQ(LoadCaseFile(WriteCase(kHead + kRecord).case_file).options.stabilisation_gain.size(),
            0);
}

TEST(CaseFileStabilisation, UnknownNamesAreRefusedWithTheNearestSpelling) {
  ExpectCaseError(kHead + "\n[stabilisation]\ngain = { alfa = { alpha = 0.2 } }\n" + kRecord,
                  "alfa",
                  {"stabilisation.gain: 'alfa' is not a state of the model",
                   "did you mean 'alpha'?", "states: alpha, q"});
  ExpectCaseError(kHead + "\n[stabilisation]\ngain = { q = { alpah = 0.2 } }\n" + kRecord, "alpah",
                  {"stabilisation.gain.q: 'alpah' is not an output of the model",
                   "did you mean 'alpha'?", "outputs: alpha, q"});
  ExpectCaseError(kHead + "\n[stabilisation]\ngian = { q = { q = 0.2 } }\n" + kRecord, "gian",
                  {"unknown key 'gian' in [stabilisation]", "did you mean 'gain'?"});
  ExpectCaseError(kHead + "\n[stabilisation]\ngain = { q = 0.2 }\n" + kRecord, "gain",
                  {"stabilisation.gain.q must be a table output = gain"});
  ExpectCaseError(kHead + "\n[stabilisation]\ngain = { q = { q = \"big\" } }\n" + kRecord, "gain",
                  {"stabilisation.gain.q.q"});
  ExpectCaseError(kHead + "\n[stabilisation]\ngain = { q = { q = nan } }\n" + kRecord, "gain",
                  {"stabilisation.gain.q.q"});
  ExpectCaseError(kHead + "\n[stabilisaton]\n" + kRecord, "stabilisaton",
                  {"unknown key 'stabilisaton'", "did you mean 'stabilisation'?"});
}

TEST(CaseFileStabilisation, FilterErrorRefusesTheSection) {
  ExpectCaseError(kFilterHead +
                      "\n[process_noise]\nalpha = 0.02\n\n[stabilisation]\n"
                      "gain = { q = { q = 0.2 } }\n" +
                      kFixedRecord,
                  "[stabilisation]", {"applies to method = \"output-error\""});
}

}  // namespace
}  // namespace mlid
