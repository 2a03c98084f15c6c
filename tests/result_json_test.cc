// SPDX-License-Identifier: Apache-2.0
#include "mlid/result_json.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>
#include <string>
#include <tuple>
#include <vector>

#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/equation_error.h"
#include "mlid/error.h"
#include "mlid/filter_error.h"
#include "mlid/io/hash.h"
#include "mlid/manoeuvre.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "mlid/simulation.h"
#include "mlid/version.h"
#include "test_files.h"

namespace mlid {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// Short period with a fixed parameter (Zq) and, in kAliasedModel, a pair of parameters
// that enter only as their sum (Mde + Mde2): the data cannot separate them.
constexpr char kModel[] = R"(
[parameters]
Za = -0.8
Zq = { value = 1.0, free = false }
Ma = -3.0
Mq = -1.5
Mde = -4.0

[states]
alpha = 0.0
q = 0.0

[inputs]
de = {}

[dynamics]
alpha = "Za * alpha + Zq * q"
q = "Ma * alpha + Mq * q + Mde * de"

[outputs]
alpha = "alpha"
q = "q"
)";

constexpr char kAliasedModel[] = R"(
[parameters]
Za = -0.8
Ma = -3.0
Mq = -1.5
Mde = -3.0
Mde2 = -1.0

[states]
alpha = 0.0
q = 0.0

[inputs]
de = {}

[dynamics]
alpha = "Za * alpha + q"
q = "Ma * alpha + Mq * q + (Mde + Mde2) * de"

[outputs]
alpha = "alpha"
q = "q"
)";

std::string TestDirectory() { return testing_files::TestDirectory("mlid_result_json_test"); }
using testing_files::WriteText;

std::string ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  EXPECT_TRUE(in) << "cannot read " << path;
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

// A simulated estimation problem: truth Za = -1, Ma = -4, Mq = -2, Mde = -5 (Mde + Mde2
// for the aliased model), a 3-2-1-1 elevator input, seeded white noise.
struct Problem {
  ModelDefinition model;
  std::vector<Segment> segments;
  EstimationSummary summary;
  OutputErrorOptions options;
};

Problem Estimate(const char* model_text, const Eigen::VectorXd& truth, int num_segments) {
  Problem p;
  p.model = ParseModelText(model_text, "result_json_test model");
  const ModelSignature& sig = p.model.model->signature();
  for (int s = 0; s < num_segments; ++s) {
    Segment seg;
    seg.name = "segment " + std::to_string(s + 1);
    seg.sample_time_s = 0.05;
    const int n = 300;
    seg.time_s = Eigen::VectorXd::LinSpaced(n, 0.0, 0.05 * (n - 1));
    InputSignal signal;
    signal.shape = InputSignal::Shape::k3211;
    signal.amplitude = s == 0 ? 0.05 : -0.03;
    signal.start_s = 1.0;
    signal.pulse_s = 0.6;
    seg.inputs = GenerateSignal(signal, seg.time_s).transpose();
    seg.measurements = Eigen::MatrixXd::Zero(sig.num_outputs(), n);
    seg.constants = p.model.constants;
    seg.initial_state = Eigen::VectorXd::Zero(sig.num_states());
    seg.initial_state_free.assign(sig.num_states(), false);
    MeasurementNoise noise;
    noise.std_dev = Eigen::Vector2d(0.001, 0.002);
    noise.seed = 11 + s;
    const Record r = SimulateRecord(*p.model.model, truth, seg, p.model.input_channels,
                                    p.model.output_channels, IntegratorOptions(), noise);
    p.segments.push_back(MakeSegment(r, sig, p.model.input_channels, p.model.output_channels,
                                     seg.constants, seg.initial_state, seg.initial_state_free));
  }
  p.summary = EstimateOutputError(*p.model.model, p.model.parameters, p.segments, p.options);
  return p;
}

const Problem& SmallProblem() {
  static const Problem* problem = [] {
    Eigen::VectorXd truth(5);
    truth << -1.0, 1.0, -4.0, -2.0, -5.0;
    return new Problem(Estimate(kModel, truth, 2));
  }();
  return *problem;
}

Provenance MakeProvenance(const std::string& hashed_file) {
  Provenance p;
  p.command = "mlid estimate case.toml --out r.json";
  p.case_file = "case.toml";
  p.model_file = "model.toml";
  p.input_files.emplace_back(hashed_file, Sha256OfFile(hashed_file));
  p.timestamp_utc = "2026-12-12T08:30:00Z";
  return p;
}

TEST(UtcTimestamp, IsIso8601Utc) {
  const std::string t = UtcTimestamp();
  EXPECT_TRUE(std::regex_match(t, std::regex(R"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ)"))) << t;
}

TEST(SummaryToJson, SchemaOfARealEstimation) {
  const Problem& p = SmallProblem();
  ASSERT_TRUE(p.summary.converged()) << p.summary.FullReport();
  const std::string dir = TestDirectory();
  WriteText(dir + "/abc.csv", "abc");
  const json j = json::parse(SummaryToJson(p.summary, p.options, MakeProvenance(dir + "/abc.csv")));

  EXPECT_EQ(j.at("schema"), "mlid-result/1");
  EXPECT_EQ(j.at("converged"), true);
  EXPECT_EQ(j.at("termination"), ToString(TerminationType::kConverged));
  EXPECT_EQ(j.at("iterations").get<int>(), p.summary.iterations);
  EXPECT_GE(j.at("iterations").get<int>(), 1);
  EXPECT_EQ(j.at("log").size(), p.summary.log.size());
  EXPECT_EQ(j.at("final_cost").get<double>(), p.summary.final_cost);

  const json& params = j.at("parameters");
  ASSERT_TRUE(params.is_array());
  ASSERT_EQ(params.size(), 5u);
  const std::vector<std::string> names = {"Za", "Zq", "Ma", "Mq", "Mde"};
  for (size_t i = 0; i < names.size(); ++i) {
    const json& e = params[i];
    const ParameterEstimate& s = p.summary.parameters[i];
    EXPECT_EQ(e.at("name"), names[i]);
    // Bit for bit: the JSON text reads back to the same double.
    EXPECT_EQ(e.at("value").get<double>(), s.value) << names[i];
    EXPECT_EQ(e.at("start_value").get<double>(), s.start_value) << names[i];
    EXPECT_EQ(e.at("free").get<bool>(), s.free) << names[i];
    ASSERT_TRUE(e.contains("std_dev")) << names[i];
    if (s.free) {
      ASSERT_TRUE(e.at("std_dev").is_number()) << names[i] << ": " << e.dump();
      EXPECT_EQ(e.at("std_dev").get<double>(), s.cramer_rao_sigma) << names[i];
      EXPECT_GT(s.cramer_rao_sigma, 0.0) << names[i];
    }
    // Unbounded: no number, but a null.
    EXPECT_TRUE(e.at("lower").is_null()) << e.dump();
    EXPECT_TRUE(e.at("upper").is_null()) << e.dump();
  }
  // The fixed parameter has no standard deviation.
  EXPECT_EQ(params[1].at("free"), false);
  EXPECT_TRUE(params[1].at("std_dev").is_null()) << params[1].dump();
  EXPECT_TRUE(params[1].at("corrected_std_dev").is_null()) << params[1].dump();
  EXPECT_EQ(params[1].at("value").get<double>(), 1.0);

  // Correlation: square over the free variables, labelled, unit diagonal.
  const json& labels = j.at("free_labels");
  const json& corr = j.at("correlation");
  ASSERT_EQ(labels.size(), 4u) << labels.dump();
  EXPECT_EQ(labels, json({"Za", "Ma", "Mq", "Mde"}));
  ASSERT_EQ(corr.size(), labels.size());
  for (size_t a = 0; a < corr.size(); ++a) {
    ASSERT_EQ(corr[a].size(), labels.size()) << "row " << a;
    EXPECT_NEAR(corr[a][a].get<double>(), 1.0, 1e-12) << "row " << a;
    for (size_t b = 0; b < corr.size(); ++b) {
      EXPECT_EQ(corr[a][b].get<double>(), p.summary.correlation(a, b)) << a << "," << b;
    }
  }
  EXPECT_EQ(j.at("covariance").size(), labels.size());
  EXPECT_EQ(j.at("information_rank").get<int>(), 4);

  // R: ny x ny, the summary's, near the simulated noise variances.
  const json& r = j.at("noise_covariance");
  ASSERT_EQ(r.size(), 2u);
  ASSERT_EQ(r[0].size(), 2u);
  EXPECT_EQ(j.at("outputs"), json({"alpha", "q"}));
  for (int a = 0; a < 2; ++a) {
    for (int b = 0; b < 2; ++b) EXPECT_EQ(r[a][b].get<double>(), p.summary.noise_covariance(a, b));
  }
  EXPECT_NEAR(std::sqrt(r[0][0].get<double>()), 0.001, 0.0001);
  EXPECT_NEAR(std::sqrt(r[1][1].get<double>()), 0.002, 0.0002);
  ASSERT_EQ(j.at("fit").size(), 2u);
  EXPECT_EQ(j.at("fit")[0].at("name"), "alpha");
  EXPECT_EQ(j.at("segments"), json({"segment 1", "segment 2"}));
  EXPECT_EQ(j.at("num_samples").get<int>(), 600);
  EXPECT_EQ(j.at("initial_states").size(), 4u);  // 2 states x 2 segments, all fixed

  // Options as used.
  EXPECT_EQ(j.at("options").at("max_iterations").get<int>(), p.options.optimizer.max_iterations);
  EXPECT_EQ(j.at("options").at("noise"), ToString(p.options.noise));
  EXPECT_FALSE(j.at("options").contains("noise_covariance"));

  // Provenance.
  const json& prov = j.at("provenance");
  EXPECT_EQ(prov.at("mlid_version"), MLID_VERSION_STRING);
  EXPECT_EQ(prov.at("command"), "mlid estimate case.toml --out r.json");
  EXPECT_EQ(prov.at("case_file"), "case.toml");
  EXPECT_EQ(prov.at("model_file"), "model.toml");
  EXPECT_EQ(prov.at("timestamp_utc"), "2026-12-12T08:30:00Z");
  ASSERT_EQ(prov.at("input_files").size(), 1u);
  EXPECT_EQ(prov.at("input_files")[0].at("path"), dir + "/abc.csv");
  EXPECT_EQ(prov.at("input_files")[0].at("sha256"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

// segment_fit: one entry per segment and output, segment-major, bit for bit the summary's,
// in units of the estimate's own R (relaxed, so "own estimate"), and referred to another
// R the ratios change with it.
// The writer produces its text in one pass; the layout is nlohmann's dump(2) of the same
// values (sorted keys, two-space indent, its number formatting), so that result files stay
// byte-identical to those written through a json tree. Strings with every escape, a
// filter-error result (process noise, its own options) and non-finite numbers included.
TEST(SummaryToJson, TextIsLaidOutAsNlohmannDumpsIt) {
  const Problem& p = SmallProblem();
  const std::string dir = TestDirectory();
  WriteText(dir + "/abc.csv", "abc");
  Provenance provenance = MakeProvenance(dir + "/abc.csv");
  provenance.command =
      std::string("mlid \"quoted\" \\ tab\t nl\n cr\r bs\b ff\f ") + '\x01' + " \xc3\xa9";
  EstimationSummary s = p.summary;
  s.warnings.push_back("a warning with \"quotes\"");
  s.final_cost = std::numeric_limits<double>::quiet_NaN();
  const std::string text = SummaryToJson(s, p.options, provenance);
  EXPECT_EQ(text, json::parse(text).dump(2) + "\n");
  EXPECT_EQ(json::parse(text).at("provenance").at("command"), provenance.command);
  EXPECT_TRUE(json::parse(text).at("final_cost").is_null());

  FilterErrorOptions fe;
  const std::vector<std::string> states = {"alpha", "q"};
  EstimationSummary f = p.summary;
  for (const char* name : {"f_alpha", "f_q"}) {
    ParameterEstimate e = f.parameters.front();
    e.name = name;
    f.parameters.push_back(e);
  }
  const std::string filter_text = SummaryToJson(f, fe, states, provenance, 2);
  EXPECT_EQ(filter_text, json::parse(filter_text).dump(2) + "\n");
  EXPECT_EQ(json::parse(filter_text).at("process_noise").size(), 2u);
}

TEST(SummaryToJson, SegmentFitPerSegmentAndOutput) {
  Problem p = SmallProblem();
  ASSERT_TRUE(p.summary.converged()) << p.summary.FullReport();
  const std::string dir = TestDirectory();
  WriteText(dir + "/abc.csv", "abc");
  json j = json::parse(SummaryToJson(p.summary, p.options, MakeProvenance(dir + "/abc.csv")));
  const json cells = j.at("segment_fit");  // a copy: j is written again below
  ASSERT_EQ(cells.size(), 4u) << cells.dump();
  for (size_t c = 0; c < cells.size(); ++c) {
    const json& e = cells[c];
    const SegmentFit& f = p.summary.segment_fit.at(c);
    EXPECT_EQ(e.at("segment"), c < 2 ? "segment 1" : "segment 2") << e.dump();
    EXPECT_EQ(e.at("output"), c % 2 == 0 ? "alpha" : "q") << e.dump();
    EXPECT_EQ(e.at("num_samples").get<int>(), 300);
    EXPECT_EQ(e.at("residual_rms").get<double>(), f.residual_rms);
    EXPECT_EQ(e.at("mean_residual").get<double>(), f.mean_residual);
    EXPECT_EQ(e.at("noise_sigma").get<double>(),
              std::sqrt(p.summary.noise_covariance(c % 2, c % 2)));
    EXPECT_EQ(e.at("noise_reference"), "own estimate");
    EXPECT_EQ(e.at("rms_over_noise").get<double>(), f.rms_over_noise);
    EXPECT_EQ(e.at("mean_residual_over_noise").get<double>(), f.mean_residual_over_noise);
    EXPECT_EQ(e.at("autocorrelation_lag1").get<double>(), f.autocorrelation_lag1);
    EXPECT_EQ(e.at("flagged").get<bool>(), f.flagged());
    // The model fits its own records: white residuals of the noise's size.
    EXPECT_NEAR(f.rms_over_noise, 1.0, 0.1) << e.dump();
    EXPECT_FALSE(f.flagged()) << e.dump();
    EXPECT_TRUE(e.at("unit").is_null()) << e.dump();  // the model declares no units
  }
  // Referred to an R four times the variance of q: q's ratios halve, alpha's are kept.
  Eigen::MatrixXd r = p.summary.noise_covariance;
  r(1, 1) *= 4.0;
  ASSERT_EQ(ReferSegmentFitToNoise(p.summary.output_names, r, &p.summary), 2);
  j = json::parse(SummaryToJson(p.summary, p.options, MakeProvenance(dir + "/abc.csv")));
  EXPECT_EQ(j.at("segment_fit")[1].at("noise_reference"), "identification");
  EXPECT_DOUBLE_EQ(j.at("segment_fit")[1].at("rms_over_noise").get<double>(),
                   0.5 * cells[1].at("rms_over_noise").get<double>());
  EXPECT_EQ(j.at("segment_fit")[0].at("rms_over_noise"), cells[0].at("rms_over_noise"));
}

TEST(SummaryToJson, EstimatesAreConsistentWithTheirStdDev) {
  const Problem& p = SmallProblem();
  const double truth[] = {-1.0, 1.0, -4.0, -2.0, -5.0};
  for (int i = 0; i < 5; ++i) {
    const ParameterEstimate& e = p.summary.parameters[i];
    if (!e.free) continue;
    EXPECT_LT(std::abs(e.value - truth[i]), 4.0 * e.cramer_rao_sigma)
        << e.name << ": estimate " << e.value << ", truth " << truth[i] << ", sigma "
        << e.cramer_rao_sigma;
  }
}

TEST(SummaryToJson, UnidentifiableParametersHaveNullStdDev) {
  Eigen::VectorXd truth(5);
  truth << -1.0, -4.0, -2.0, -4.0, -1.0;
  const Problem p = Estimate(kAliasedModel, truth, 1);
  const json j = json::parse(SummaryToJson(p.summary, p.options, Provenance()));
  EXPECT_EQ(j.at("information_rank").get<int>(), 4) << p.summary.FullReport();
  EXPECT_FALSE(j.at("dropped_directions").empty()) << j.at("dropped_directions").dump();
  const json& params = j.at("parameters");
  ASSERT_EQ(params.size(), 5u);
  for (size_t i : {3u, 4u}) {
    EXPECT_EQ(params[i].at("unidentifiable"), true) << params[i].dump();
    EXPECT_TRUE(params[i].at("std_dev").is_null()) << params[i].dump();
  }
  for (size_t i : {0u, 1u, 2u}) {
    EXPECT_EQ(params[i].at("unidentifiable"), false) << params[i].dump();
    EXPECT_TRUE(params[i].at("std_dev").is_number()) << params[i].dump();
  }
  // Their sum is still found.
  EXPECT_NEAR(params[3].at("value").get<double>() + params[4].at("value").get<double>(), -5.0,
              0.05);
}

TEST(SummaryToJson, GivenNoiseCovarianceIsWrittenWithTheOptions) {
  const Problem& p = SmallProblem();
  OutputErrorOptions options = p.options;
  options.noise = NoiseCovariance::kGiven;
  options.noise_covariance = Eigen::Matrix2d(Eigen::Vector2d(1e-6, 4e-6).asDiagonal());
  const json j = json::parse(SummaryToJson(p.summary, options, Provenance()));
  EXPECT_EQ(j.at("options").at("noise"), ToString(NoiseCovariance::kGiven));
  ASSERT_EQ(j.at("options").at("noise_covariance").size(), 2u);
  EXPECT_EQ(j.at("options").at("noise_covariance")[1][1].get<double>(), 4e-6);
}

TEST(SummaryToJson, NonFiniteNumbersBecomeNull) {
  EstimationSummary s;
  s.method = EstimationKind::kOutputError;
  s.initial_cost = std::numeric_limits<double>::quiet_NaN();
  s.final_cost = std::numeric_limits<double>::infinity();
  ParameterEstimate e;
  e.name = "a";
  e.value = 0.1 + 0.2;  // not a short decimal
  e.free = true;
  s.parameters.push_back(e);
  s.correlation = Eigen::MatrixXd::Constant(1, 1, std::numeric_limits<double>::quiet_NaN());
  const std::string text = SummaryToJson(s, OutputErrorOptions(), Provenance());
  const json j = json::parse(text);  // a NaN written as a number would not parse
  EXPECT_TRUE(j.at("initial_cost").is_null()) << text;
  EXPECT_TRUE(j.at("final_cost").is_null()) << text;
  EXPECT_TRUE(j.at("correlation")[0][0].is_null()) << text;
  EXPECT_TRUE(j.at("parameters")[0].at("std_dev").is_null()) << text;
  EXPECT_EQ(j.at("converged"), false);
  EXPECT_EQ(j.at("parameters")[0].at("value").get<double>(), 0.1 + 0.2);
}

// Stabilised output error says so: its method, and K by state and output, so that a
// result never reads as plain output error.
TEST(SummaryToJson, StabilisedOutputErrorWritesItsMethodAndGain) {
  EstimationSummary s;
  s.method = EstimationKind::kStabilisedOutputError;
  s.output_names = {"alpha", "q"};
  s.stabilisation_states = {"alpha", "q"};
  s.stabilisation_gain = Eigen::Matrix2d::Zero();
  s.stabilisation_gain(0, 0) = 0.1;
  s.stabilisation_gain(1, 0) = -0.05;
  const json j = json::parse(SummaryToJson(s, OutputErrorOptions(), Provenance()));
  EXPECT_EQ(j.at("method"), "stabilised output error");
  EXPECT_EQ(j.at("stabilisation_gain").at("alpha").at("alpha").get<double>(), 0.1);
  EXPECT_EQ(j.at("stabilisation_gain").at("q").at("alpha").get<double>(), -0.05);
  EXPECT_EQ(j.at("stabilisation_gain").at("q").at("q").get<double>(), 0.0);
  EXPECT_EQ(s.StabilisationGainText(), "K[alpha, alpha] = 0.1, K[q, alpha] = -0.05");
  // Plain output error has no such key.
  s.method = EstimationKind::kOutputError;
  s.stabilisation_gain.resize(0, 0);
  EXPECT_FALSE(json::parse(SummaryToJson(s, OutputErrorOptions(), Provenance()))
                   .contains("stabilisation_gain"));
}

TEST(ReadResultParameters, RoundTripsTheWrittenValues) {
  const Problem& p = SmallProblem();
  const std::string dir = TestDirectory();
  const std::string path = dir + "/result.json";
  WriteResultJson(path, p.summary, p.options, Provenance());
  const std::vector<std::pair<std::string, double>> read = ReadResultParameters(path);
  ASSERT_EQ(read.size(), p.summary.parameters.size());
  for (size_t i = 0; i < read.size(); ++i) {
    EXPECT_EQ(read[i].first, p.summary.parameters[i].name);
    EXPECT_EQ(read[i].second, p.summary.parameters[i].value)
        << read[i].first << " differs in its last bits";
  }
}

TEST(ReadResultParameters, ErrorsNameTheFile) {
  const std::string dir = TestDirectory();
  struct Bad {
    std::string file, text, expected;
  };
  const std::vector<Bad> cases = {
      {"not_json.json", "parameters: [a = 1]\n", "not valid JSON"},
      {"no_list.json", R"({"schema": "mlid-result/1"})", "no \"parameters\" list"},
      {"list_not_array.json", R"({"parameters": {"a": 1}})", "no \"parameters\" list"},
      {"array.json", R"([1, 2, 3])", "no \"parameters\" list"},
      {"no_value.json", R"({"parameters": [{"name": "a"}]})", "numeric value"},
      {"null_value.json", R"({"parameters": [{"name": "a", "value": null}]})", "numeric value"},
      {"no_name.json", R"({"parameters": [{"value": 1.0}]})", "string name"},
  };
  for (const Bad& b : cases) {
    const std::string path = dir + "/" + b.file;
    WriteText(path, b.text);
    try {
      ReadResultParameters(path);
      ADD_FAILURE() << "no InputError for " << b.file << ": " << b.text;
    } catch (const InputError& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find(path), std::string::npos) << m;
      EXPECT_NE(m.find(b.expected), std::string::npos)
          << "expected '" << b.expected << "' in: " << m;
    }
  }
  EXPECT_THROW(ReadResultParameters(dir + "/absent.json"), InputError);
}

TEST(WriteResultJson, AnUnwritablePathIsAnInputError) {
  const Problem& p = SmallProblem();
  const std::string path = TestDirectory() + "/no_such_dir/result.json";
  try {
    WriteResultJson(path, p.summary, p.options, Provenance());
    ADD_FAILURE() << "no InputError for " << path;
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
}

// Splits a CSV line at commas.
std::vector<std::string> Fields(const std::string& line) {
  std::vector<std::string> out;
  std::stringstream in(line);
  std::string f;
  while (std::getline(in, f, ',')) out.push_back(f);
  return out;
}

// kModel with the units of its states and input declared (issue 10).
constexpr char kModelWithUnits[] = R"(
[parameters]
Za = -0.8
Zq = { value = 1.0, free = false }
Ma = -3.0
Mq = -1.5
Mde = -4.0

[states]
alpha = { initial = 0.0, unit = "rad" }
q = { initial = 0.0, free = true, unit = "rad/s" }

[inputs]
de = { unit = "rad" }

[dynamics]
alpha = "Za * alpha + Zq * q"
q = "Ma * alpha + Mq * q + Mde * de"

[outputs]
alpha = "alpha"
q = "q"
)";

TEST(Units, TheModelsUnitsReachTheTableTheJsonAndTheTimeHistories) {
  Eigen::VectorXd truth(5);
  truth << -1.0, 1.0, -4.0, -2.0, -5.0;
  Problem p = Estimate(kModelWithUnits, truth, 1);
  EXPECT_TRUE(p.summary.output_units.empty());  // until the caller labels the summary
  LabelUnits(p.model, &p.summary);
  EXPECT_EQ(p.summary.output_units, (std::vector<std::string>{"rad", "rad/s"}));

  const std::string table = p.summary.EstimateTable();
  EXPECT_NE(table.find("value unit "), std::string::npos) << table;
  std::istringstream rows(table);
  std::map<std::string, std::string> unit_of;
  for (std::string line; std::getline(rows, line);) {
    std::istringstream fields(line);
    std::string name, value, unit;
    fields >> name >> value >> unit;
    unit_of[name] = unit;
  }
  EXPECT_EQ(unit_of["Ma"], "1/s^2") << table;
  EXPECT_EQ(unit_of["Mq"], "1/s") << table;
  EXPECT_EQ(unit_of["Zq"], "1") << table;

  const json j = json::parse(SummaryToJson(p.summary, p.options, Provenance()));
  EXPECT_EQ(j.at("parameters")[2].at("name"), "Ma");
  EXPECT_EQ(j.at("parameters")[2].at("unit"), "1/s^2");
  EXPECT_EQ(j.at("output_units"), json::array({"rad", "rad/s"}));
  EXPECT_EQ(j.at("fit")[0].at("unit"), "rad");
  EXPECT_EQ(j.at("initial_states")[1].at("unit"), "rad/s");

  const std::string path = TestDirectory() + "/histories.csv";
  WriteTimeHistoriesCsv(path, p.summary, p.segments);
  std::istringstream in(ReadText(path));
  std::string header;
  std::getline(in, header);
  EXPECT_EQ(header,
            "segment,time [s],alpha measured [rad],alpha model [rad],alpha residual [rad],"
            "q measured [rad/s],q model [rad/s],q residual [rad/s]");
}

TEST(Units, WithoutUnitsTheReportsAreAsBefore) {
  Problem p = SmallProblem();
  LabelUnits(p.model, &p.summary);
  EXPECT_EQ(p.summary.EstimateTable().find("unit"), std::string::npos);
  const json j = json::parse(SummaryToJson(p.summary, p.options, Provenance()));
  EXPECT_TRUE(j.at("parameters")[0].at("unit").is_null());
  EXPECT_EQ(j.at("output_units"), json::array({nullptr, nullptr}));
}

TEST(WriteTimeHistoriesCsv, Layout) {
  const Problem& p = SmallProblem();
  const std::string path = TestDirectory() + "/histories.csv";
  WriteTimeHistoriesCsv(path, p.summary, p.segments);
  std::istringstream in(ReadText(path));
  std::string line;
  ASSERT_TRUE(std::getline(in, line));
  EXPECT_EQ(line,
            "segment,time [s],alpha measured,alpha model,alpha residual,q measured,q model,q "
            "residual");
  int rows = 0;
  for (size_t s = 0; s < p.segments.size(); ++s) {
    const Segment& seg = p.segments[s];
    for (int k = 0; k < seg.num_samples(); ++k) {
      ASSERT_TRUE(std::getline(in, line)) << "row of segment " << s + 1 << " sample " << k;
      const std::vector<std::string> f = Fields(line);
      ASSERT_EQ(f.size(), 8u) << line;
      ++rows;
      EXPECT_EQ(f[0], std::to_string(s + 1)) << line;
      // 17 significant digits: every number reads back exactly.
      EXPECT_EQ(std::strtod(f[1].c_str(), nullptr), seg.time_s[k]) << line;
      for (int i = 0; i < 2; ++i) {
        const double z = std::strtod(f[2 + 3 * i].c_str(), nullptr);
        const double m = std::strtod(f[3 + 3 * i].c_str(), nullptr);
        const double v = std::strtod(f[4 + 3 * i].c_str(), nullptr);
        EXPECT_EQ(z, seg.measurements(i, k)) << line;
        EXPECT_EQ(m, p.summary.model_outputs[s](i, k)) << line;
        EXPECT_EQ(v, z - m) << line;
      }
    }
  }
  EXPECT_EQ(rows, 600);
  EXPECT_FALSE(std::getline(in, line)) << "extra line: " << line;
}

TEST(WriteTimeHistoriesCsv, AnUnwritablePathIsAnInputError) {
  const Problem& p = SmallProblem();
  EXPECT_THROW(WriteTimeHistoriesCsv(TestDirectory() + "/no_such_dir/h.csv", p.summary, p.segments),
               InputError);
}

// A filter-error run on the small problem's first segment: f11 free, f22 held.
struct FilterProblem {
  EstimationSummary summary;
  FilterErrorOptions options;
  std::vector<Segment> segments;
  std::vector<std::string> states;
};

const FilterProblem& SmallFilterProblem() {
  static const FilterProblem* problem = [] {
    const Problem& p = SmallProblem();
    auto* f = new FilterProblem;
    f->segments = {p.segments[0]};
    f->states = p.model.model->signature().states;
    f->options.sensitivities = FilterErrorOptions::Sensitivities::kForwardDifference;
    f->options.covariance_point = FilterErrorOptions::CovariancePoint::kLastStep;
    ParameterSet noise;
    noise.Add({"f11", 0.002, true, 0.0});
    noise.Add({"f22", 0.001, false, 0.0});
    f->summary =
        EstimateFilterError(*p.model.model, p.model.parameters, noise, f->segments, f->options);
    return f;
  }();
  return *problem;
}

TEST(SummaryToJson, FilterErrorSplitsProcessNoiseFromTheParameters) {
  const FilterProblem& f = SmallFilterProblem();
  ASSERT_EQ(f.summary.parameters.size(), 7u);
  const json j = json::parse(SummaryToJson(f.summary, f.options, f.states, Provenance()));
  EXPECT_EQ(j.at("method"), "filter error");
  ASSERT_EQ(j.at("parameters").size(), 5u);
  for (int k = 0; k < 5; ++k) {
    EXPECT_EQ(j.at("parameters")[k].at("name"), f.summary.parameters[k].name);
    EXPECT_EQ(j.at("parameters")[k].at("value").get<double>(), f.summary.parameters[k].value);
  }
  const json& pn = j.at("process_noise");
  ASSERT_EQ(pn.size(), 2u);
  EXPECT_EQ(pn[0].at("state"), "alpha");
  EXPECT_EQ(pn[0].at("name"), "f11");
  EXPECT_EQ(pn[0].at("value").get<double>(), f.summary.parameters[5].value);
  EXPECT_EQ(pn[0].at("free"), true);
  ASSERT_TRUE(pn[0].at("std_dev").is_number()) << pn.dump(1);
  EXPECT_EQ(pn[0].at("std_dev").get<double>(), f.summary.parameters[5].cramer_rao_sigma);
  EXPECT_EQ(pn[0].at("lower").get<double>(), 0.0);
  EXPECT_TRUE(pn[0].at("upper").is_null());
  EXPECT_EQ(pn[1].at("state"), "q");
  EXPECT_EQ(pn[1].at("free"), false);
  EXPECT_EQ(pn[1].at("value").get<double>(), 0.001);
  EXPECT_TRUE(pn[1].at("std_dev").is_null());
  // The free variables: four model parameters (Zq is fixed), then f11.
  EXPECT_EQ(j.at("free_labels").size(), 5u);
  EXPECT_EQ(j.at("free_labels").back(), "f11");
  // The filter options as used.
  const json& o = j.at("options");
  EXPECT_EQ(o.at("filter"), "steady-state");
  EXPECT_EQ(o.at("sensitivities"), "forward-difference");
  EXPECT_EQ(o.at("covariance_point"), "last-step");
  EXPECT_EQ(o.at("linearization"), "central-difference");
  EXPECT_EQ(o.at("gain_derivative"), "riccati");
  EXPECT_EQ(o.at("compensation_start_iteration"), 3);
  EXPECT_EQ(o.at("constrain_gain"), true);
  EXPECT_EQ(o.at("max_iterations"), 50);
  EXPECT_EQ(o.at("sigma_step_tolerance"), 0.01);
  EXPECT_FALSE(o.contains("noise")) << o.dump(1);
  // An output-error result has no process_noise list.
  const Problem& p = SmallProblem();
  EXPECT_FALSE(
      json::parse(SummaryToJson(p.summary, p.options, Provenance())).contains("process_noise"));
  // A states list longer than the parameters is refused.
  EXPECT_THROW(SummaryToJson(f.summary, f.options, std::vector<std::string>(9, "x"), Provenance()),
               InputError);
}

TEST(ReadResultFile, RoundTripsAFilterErrorResult) {
  const FilterProblem& f = SmallFilterProblem();
  const std::string path = TestDirectory() + "/filter.json";
  WriteResultJson(path, f.summary, f.options, f.states, Provenance());
  const ResultFile r = ReadResultFile(path);
  EXPECT_EQ(r.method, EstimationKind::kFilterError);
  EXPECT_EQ(r.filter, FilterErrorOptions::Filter::kSteadyState);
  ASSERT_EQ(r.parameters.size(), 5u);
  EXPECT_EQ(r.parameters[4].first, "Mde");
  EXPECT_EQ(r.parameters[4].second, f.summary.parameters[4].value);
  ASSERT_EQ(r.process_noise.size(), 2u);
  EXPECT_EQ(r.process_noise[0].first, "alpha");
  EXPECT_EQ(r.process_noise[0].second, f.summary.parameters[5].value);
  EXPECT_EQ(r.process_noise[1].first, "q");
  EXPECT_EQ(r.outputs, (std::vector<std::string>{"alpha", "q"}));
  ASSERT_EQ(r.noise_covariance.rows(), 2);
  EXPECT_EQ(r.noise_covariance, f.summary.noise_covariance);
  // ReadResultParameters gives the model parameters only (predict and simulate use it).
  EXPECT_EQ(ReadResultParameters(path), r.parameters);
  // An output-error result reads with no process noise.
  const Problem& p = SmallProblem();
  const std::string oe = TestDirectory() + "/oe.json";
  WriteResultJson(oe, p.summary, p.options, Provenance());
  const ResultFile o = ReadResultFile(oe);
  EXPECT_EQ(o.method, EstimationKind::kOutputError);
  EXPECT_FALSE(o.filter.has_value());
  EXPECT_TRUE(o.process_noise.empty());
  EXPECT_EQ(o.noise_covariance, p.summary.noise_covariance);
}

TEST(ReadResultFile, TheMethodAndFilterAreReadByTheirOneSpelling) {
  // The writer's "method" is ToString, which ParseEstimationKind inverts.
  for (EstimationKind k : {EstimationKind::kOutputError, EstimationKind::kFilterError,
                           EstimationKind::kPrediction, EstimationKind::kStabilisedOutputError}) {
    EXPECT_EQ(ParseEstimationKind(ToString(k)), k) << ToString(k);
  }
  EXPECT_FALSE(ParseEstimationKind("filter-error").has_value());
  const std::string dir = TestDirectory();
  const std::string head = R"({"parameters": [{"name": "a", "value": 1.0}], )";
  WriteText(dir + "/ekf.json",
            head + R"("method": "filter error", "options": {"filter": "extended"}})");
  const ResultFile r = ReadResultFile(dir + "/ekf.json");
  EXPECT_EQ(r.method, EstimationKind::kFilterError);
  EXPECT_EQ(r.filter, FilterErrorOptions::Filter::kExtended);
  const std::vector<std::pair<std::string, std::string>> bad = {
      {R"("method": "least squares"})", "unknown \"method\" \"least squares\""},
      {R"("method": "filter error", "options": {"filter": "unscented"}})",
       "unknown options.filter \"unscented\""}};
  for (const auto& [tail, message] : bad) {
    WriteText(dir + "/bad.json", head + tail);
    try {
      ReadResultFile(dir + "/bad.json");
      ADD_FAILURE() << "accepted " << tail;
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(dir + "/bad.json: " + message), std::string::npos)
          << e.what();
    }
  }
}

TEST(ReadResultFile, MalformedProcessNoiseAndCovarianceNameTheFile) {
  const std::string dir = TestDirectory();
  const std::string head = R"({"parameters": [{"name": "a", "value": 1.0}], )";
  struct Bad {
    std::string file, text, expected;
  };
  for (const Bad& b : std::vector<Bad>{
           {"pn_object.json", head + R"("process_noise": {"alpha": 1}})", "must be a list"},
           {"pn_no_state.json", head + R"("process_noise": [{"value": 1}]})", "string state"},
           {"r_rows.json", head + R"("outputs": ["a", "b"], "noise_covariance": [[1, 0]]})",
            "1 rows for 2 outputs"},
           {"r_null.json", head + R"("outputs": ["a"], "noise_covariance": [[null]]})",
            "non-number"},
       }) {
    const std::string path = dir + "/" + b.file;
    WriteText(path, b.text);
    try {
      ReadResultFile(path);
      ADD_FAILURE() << "no InputError for " << b.file;
    } catch (const InputError& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find(path), std::string::npos) << m;
      EXPECT_NE(m.find(b.expected), std::string::npos)
          << "expected '" << b.expected << "' in " << m;
    }
  }
}

TEST(WriteTimeHistoriesCsv, FilterErrorColumnsArePredictionsAndInnovations) {
  const FilterProblem& f = SmallFilterProblem();
  const std::string path = TestDirectory() + "/histories.csv";
  WriteTimeHistoriesCsv(path, f.summary, f.segments);
  std::istringstream in(ReadText(path));
  std::string line;
  ASSERT_TRUE(std::getline(in, line));
  EXPECT_EQ(line,
            "segment,time [s],alpha measured,alpha predicted,alpha innovation,q measured,q "
            "predicted,q innovation");
  ASSERT_TRUE(std::getline(in, line));
  ASSERT_TRUE(std::getline(in, line));  // sample 1: the filter has corrected once
  const std::vector<std::string> fields = Fields(line);
  ASSERT_EQ(fields.size(), 8u);
  EXPECT_EQ(std::strtod(fields[3].c_str(), nullptr), f.summary.model_outputs[0](0, 1));
  EXPECT_EQ(std::strtod(fields[4].c_str(), nullptr),
            f.segments[0].measurements(0, 1) - f.summary.model_outputs[0](0, 1));
}

// --- the case's derivative-set mapping, carried by the result --------------------------

constexpr char kMapping[] = R"([derivative_set]
name = "short period"
inputs = ["de"]

[conventions]
reference_area_m2 = 2.0
span_m = 3.0
chord_m = 0.5
moment_reference_m = [0.25, 0.0, -0.125]
rate_normalization = "reference_speed"
reference_speed_mps = 40.0
angle_unit = "rad"
force_axes = "stability"

[condition]
tas_mps = 41.0
alpha = 0.05

[[coefficients.Cm]]
derivative = "Cmalpha"
parameter = "Ma"
regressor = ["alpha"]
scale = 0.1
[[coefficients.Cm]]
derivative = "Cmde"
parameter = "Mde"
regressor = ["de"]
[[coefficients.Cm]]
derivative = "Cmq"
parameter = "Mq"
regressor = ["qhat"]
scale = -0.3
)";

// A case file naming map.toml, and the mapping, in a fresh directory; returns the case file.
std::string WriteMappedCase(const std::string& dir) {
  std::ofstream(dir + "/map.toml") << kMapping;
  std::ofstream(dir + "/case.toml") << "[case]\nmodel = \"model.toml\"\n"
                                    << "derivative_set = \"map.toml\"\n";
  return dir + "/case.toml";
}

// Each mapped derivative of a loaded set equals scale x the summary's estimate, bit for bit.
void ExpectDerivativesOf(const aircraft::DerivativeSet& set, const EstimationSummary& s) {
  const std::vector<std::tuple<const char*, const char*, double>> expected = {
      {"Cmalpha", "Ma", 0.1}, {"Cmde", "Mde", 1.0}, {"Cmq", "Mq", -0.3}};
  for (const auto& [derivative, parameter, scale] : expected) {
    const aircraft::AeroTerm* t = set.FindTerm(derivative);
    ASSERT_NE(t, nullptr) << derivative;
    const ParameterEstimate* e = nullptr;
    for (const ParameterEstimate& p : s.parameters) {
      if (p.name == parameter) e = &p;
    }
    ASSERT_NE(e, nullptr) << parameter;
    EXPECT_EQ(t->value.at(0), scale * e->value) << derivative;
    EXPECT_EQ(t->sigma.at(0), std::abs(scale) * e->cramer_rao_sigma) << derivative;
  }
}

// The mapping as the case reader hands it over (CaseDefinition::derivative_set and its path).
void GiveMapping(const std::string& dir, Provenance* prov) {
  prov->derivative_set = aircraft::LoadDerivativeSetMapping(dir + "/map.toml");
  prov->derivative_set_path = dir + "/map.toml";
}

TEST(SummaryToJson, CarriesTheDerivativeSetItIsGiven) {
  const std::string dir = TestDirectory();
  const Problem& p = SmallProblem();
  ASSERT_TRUE(p.summary.converged());
  Provenance prov = MakeProvenance(WriteMappedCase(dir));
  prov.case_file = dir + "/case.toml";
  GiveMapping(dir, &prov);
  const std::string path = dir + "/r.json";
  WriteResultJson(path, p.summary, p.options, prov);
  json j;
  std::ifstream(path) >> j;
  ASSERT_TRUE(j.contains("derivative_set")) << j.dump(1);
  const aircraft::DerivativeSetMapping m = aircraft::LoadDerivativeSetMapping(dir + "/map.toml");
  json carried = j.at("derivative_set");
  // The mapping file is named beside the object, with its hash.
  EXPECT_EQ(carried.at("file"), dir + "/map.toml");
  EXPECT_EQ(carried.at("sha256"), Sha256OfFile(dir + "/map.toml"));
  carried.erase("file");
  carried.erase("sha256");
  EXPECT_EQ(carried, json::parse(aircraft::MappingToJson(m)));
  EXPECT_EQ(carried.at("conventions").at("reference_speed_mps"), 40.0);
  EXPECT_EQ(carried.at("terms").size(), 3u);
  // input_files stays what the estimation read.
  EXPECT_EQ(j.at("provenance").at("input_files").size(), 1u);
  // No mapping file needed to load it.
  const aircraft::DerivativeSet set = aircraft::LoadEstimateResult(path, nullptr);
  EXPECT_EQ(set.conventions.reference_speed_mps, 40.0);
  EXPECT_EQ(set.conventions.moment_reference_m.z(), -0.125);
  ExpectDerivativesOf(set, p.summary);
}

TEST(SummaryToJson, FilterErrorResultsCarryTheMappingToo) {
  const std::string dir = TestDirectory();
  const FilterProblem& f = SmallFilterProblem();
  ASSERT_TRUE(f.summary.converged());
  Provenance prov;
  prov.case_file = WriteMappedCase(dir);
  GiveMapping(dir, &prov);
  const std::string path = dir + "/f.json";
  WriteResultJson(path, f.summary, f.options, f.states, prov);
  json j;
  std::ifstream(path) >> j;
  ASSERT_TRUE(j.contains("derivative_set"));
  EXPECT_EQ(j.at("derivative_set").at("name"), "short period");
  // The filter-error summary lists f11, f22 after the model parameters; only these map.
  const aircraft::DerivativeSet set = aircraft::LoadEstimateResult(path, nullptr);
  EstimationSummary model_only = f.summary;
  model_only.parameters.resize(5);
  ExpectDerivativesOf(set, model_only);
}

TEST(SummaryToJson, WritesAGivenMappingAndNoneWithoutOne) {
  const std::string dir = TestDirectory();
  const Problem& p = SmallProblem();
  std::ofstream(dir + "/map.toml") << kMapping;
  Provenance prov;
  prov.derivative_set = aircraft::LoadDerivativeSetMapping(dir + "/map.toml");
  prov.derivative_set->name = "given";
  prov.derivative_set_path = dir + "/map.toml";
  const json j = json::parse(SummaryToJson(p.summary, p.options, prov));
  EXPECT_EQ(j.at("derivative_set").at("name"), "given");
  EXPECT_EQ(j.at("derivative_set").at("file"), dir + "/map.toml");
  // Without a given mapping there is no object, even when the provenance names a case
  // file with [case] derivative_set: the writer records what it is given and reads no
  // case file.
  Provenance named;
  named.case_file = WriteMappedCase(dir);
  EXPECT_FALSE(json::parse(SummaryToJson(p.summary, p.options, named)).contains("derivative_set"));
  EXPECT_FALSE(json::parse(SummaryToJson(p.summary, p.options, MakeProvenance(dir + "/map.toml")))
                   .contains("derivative_set"));
  EXPECT_FALSE(
      json::parse(SummaryToJson(p.summary, p.options, Provenance())).contains("derivative_set"));
  // A result without it is refused by the link, with the message.
  const std::string path = dir + "/bare.json";
  WriteResultJson(path, p.summary, p.options, Provenance());
  try {
    aircraft::LoadEstimateResult(path, nullptr);
    ADD_FAILURE() << "a result without conventions loaded";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("carries no conventions"), std::string::npos) << e.what();
  }
}

// "start": given by default; with the equation-error start, the regression's outcome and
// per free parameter the given value, the start it produced and its standard error, the
// start being the estimate's start_value.
TEST(SummaryToJson, TheStartRecordsWhereTheStartValuesCameFrom) {
  const Problem& p = SmallProblem();
  const json given = json::parse(SummaryToJson(p.summary, p.options, Provenance()));
  ASSERT_TRUE(given.contains("start"));
  EXPECT_EQ(given.at("start"), json({{"method", "given"}}));

  const EquationErrorSummary ee =
      StartFromEquationError(*p.model.model, p.model.parameters, p.segments);
  ASSERT_TRUE(ee.ok) << ee.message;
  const EstimationSummary s =
      EstimateOutputError(*p.model.model, ee.parameters, p.segments, p.options);
  Provenance provenance;
  provenance.start_method = "equation-error";
  provenance.equation_error = ee;
  const json j = json::parse(SummaryToJson(s, p.options, provenance));
  const json& start = j.at("start");
  EXPECT_EQ(start.at("method"), "equation-error");
  EXPECT_EQ(start.at("formed"), true);
  EXPECT_EQ(start.at("iterations"), ee.iterations);
  ASSERT_EQ(start.at("equations").size(), ee.equations.size());
  for (size_t e = 0; e < ee.equations.size(); ++e) {
    EXPECT_EQ(start.at("equations")[e].at("equation"), ee.equations[e]);
    EXPECT_EQ(start.at("equations")[e].at("residual_rms").get<double>(), ee.residual_rms[e]);
  }
  EXPECT_EQ(start.at("undetermined"), json(ee.undetermined));
  // The four free parameters (Zq is held) in model order.
  const json& values = start.at("parameters");
  ASSERT_EQ(values.size(), 4u);
  const std::vector<std::string> names = {"Za", "Ma", "Mq", "Mde"};
  const std::vector<int> index = {0, 2, 3, 4};
  for (int v = 0; v < 4; ++v) {
    const int i = index[v];
    EXPECT_EQ(values[v].at("name"), names[v]);
    EXPECT_EQ(values[v].at("given").get<double>(), p.model.parameters[i].value);
    EXPECT_EQ(values[v].at("start").get<double>(), ee.parameters[i].value);
    EXPECT_EQ(values[v].at("std_error").get<double>(), ee.standard_error[i]);
    EXPECT_EQ(j.at("parameters")[i].at("start_value").get<double>(), ee.parameters[i].value);
  }
}

// A filter-error run that fails at its start values (the model gives NaN there) has no
// estimates; its result is still written, with empty lists, so that the CLI can write it
// and exit with 3.
TEST(SummaryToJson, AFilterErrorRunThatFailsAtTheStartIsWritten) {
  const Problem& p = SmallProblem();
  std::string text = kModel;
  text.replace(text.find("Ma * alpha"), 10, "sqrt(Ma) * alpha");
  const ModelDefinition m = ParseModelText(text, "result_json_test failing model");
  ParameterSet noise;
  noise.Add({"f11", 0.002, true, 0.0});
  noise.Add({"f22", 0.001, false, 0.0});
  const EstimationSummary s =
      EstimateFilterError(*m.model, m.parameters, noise, {p.segments[0]}, FilterErrorOptions());
  ASSERT_FALSE(s.converged());
  EXPECT_EQ(s.termination, TerminationType::kModelFailure) << s.message;
  EXPECT_TRUE(s.parameters.empty());
  const json j = json::parse(SummaryToJson(s, FilterErrorOptions(), {"alpha", "q"}, Provenance()));
  EXPECT_EQ(j.at("converged"), false);
  EXPECT_EQ(j.at("termination"), ToString(s.termination));
  EXPECT_EQ(j.at("message"), s.message);
  EXPECT_TRUE(j.at("parameters").empty());
  EXPECT_TRUE(j.at("process_noise").empty());
}

}  // namespace
}  // namespace mlid
