// SPDX-License-Identifier: Apache-2.0
#include "mlid/simulation_case.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "mlid/error.h"
#include "mlid/io/csv_reader.h"
#include "mlid/model_file.h"
#include "mlid/simulation.h"
#include "test_files.h"

namespace mlid {
namespace {

namespace fs = std::filesystem;

// Two states, two inputs, two outputs, a constant.
constexpr char kModel[] = R"(
[constants]
gain = 1.0

[parameters]
a = -1.0
b = 2.0
c = -0.5

[states]
x1 = 0.0
x2 = 0.5

[inputs]
u = {}
w = { channel = "gust" }

[dynamics]
x1 = "a * x1 + gain * b * u"
x2 = "c * x2 + w"

[outputs]
y1 = "x1"
y2 = { equation = "x1 + x2", channel = "y2_measured" }
)";

std::string TestDirectory() { return testing_files::TestDirectory("mlid_simulation_case_test"); }
using testing_files::WriteText;

int LineOf(const std::string& text, const std::string& marker) {
  std::istringstream in(text);
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    if (line.find(marker) != std::string::npos) return n;
  }
  ADD_FAILURE() << "marker '" << marker << "' not in:\n" << text;
  return -1;
}

const std::string kSimulation = R"([simulation]
name = "small"
model = "model.toml"
output = "out/record.csv"
seed = 42
sample_time_s = 0.05
duration_s = 3.0
integrator = "heun"
substeps = 2
write_states = true

[parameters]
b = 3.0

[initial_state]
x1 = 0.1

[constants]
gain = 0.5

[inputs.u]
shape = "doublet"
trim = 0.01
amplitude = 0.2
start_s = 0.5
pulse_s = 0.4

[inputs.w]
shape = "sweep"
amplitude = 0.1
start_s = 0.0
sweep_start_hz = 0.5
sweep_end_hz = 3.0
sweep_duration_s = 2.0
sweep_exponential = true

[noise]
y1 = 0.01
y2 = 0.02
time_constant_s = 0.2
)";

TEST(LoadSimulationCase, ReadsEveryKey) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/model.toml", kModel);
  WriteText(dir + "/sim.toml", kSimulation);
  const SimulationCase sc = LoadSimulationCase(dir + "/sim.toml");
  EXPECT_EQ(sc.path, dir + "/sim.toml");
  EXPECT_EQ(sc.name, "small");
  EXPECT_EQ(sc.output_path, dir + "/out/record.csv");
  EXPECT_EQ(sc.parameters, Eigen::Vector3d(-1.0, 3.0, -0.5));
  EXPECT_EQ(sc.integrator.method, IntegratorOptions::Method::kHeun);
  EXPECT_EQ(sc.integrator.substeps, 2);
  EXPECT_TRUE(sc.write_states);
  EXPECT_EQ(sc.noise.seed, 42u);
  EXPECT_EQ(sc.noise.std_dev, Eigen::Vector2d(0.01, 0.02));
  EXPECT_EQ(sc.noise.time_constant_s, 0.2);

  const Segment& s = sc.segment;
  EXPECT_EQ(s.name, "small");
  ASSERT_EQ(s.num_samples(), 61);  // 0, 0.05, ..., 3.0
  EXPECT_EQ(s.sample_time_s, 0.05);
  EXPECT_DOUBLE_EQ(s.time_s[60], 3.0);
  EXPECT_EQ(s.initial_state, Eigen::Vector2d(0.1, 0.5));
  EXPECT_EQ(s.constants, Eigen::VectorXd::Constant(1, 0.5));
  EXPECT_EQ(s.measurements.rows(), 2);
  EXPECT_EQ(s.measurements.cols(), 61);

  ASSERT_EQ(sc.signals.size(), 2u);
  EXPECT_EQ(sc.signals[0].shape, InputSignal::Shape::kDoublet);
  EXPECT_EQ(sc.signals[0].trim, 0.01);
  EXPECT_EQ(sc.signals[0].amplitude, 0.2);
  EXPECT_EQ(sc.signals[0].start_s, 0.5);
  EXPECT_EQ(sc.signals[0].pulse_s, 0.4);
  EXPECT_EQ(sc.signals[1].shape, InputSignal::Shape::kSweep);
  EXPECT_EQ(sc.signals[1].sweep_start_hz, 0.5);
  EXPECT_EQ(sc.signals[1].sweep_end_hz, 3.0);
  EXPECT_EQ(sc.signals[1].sweep_duration_s, 2.0);
  EXPECT_TRUE(sc.signals[1].sweep_exponential);
  // The inputs are the signals on the time axis.
  ASSERT_EQ(s.inputs.rows(), 2);
  for (int i = 0; i < 2; ++i) {
    const Eigen::VectorXd expected = GenerateSignal(sc.signals[i], s.time_s);
    EXPECT_EQ(Eigen::VectorXd(s.inputs.row(i).transpose()), expected) << "input " << i;
  }
  EXPECT_DOUBLE_EQ(s.inputs(0, 12), 0.21);   // t = 0.6: +A
  EXPECT_DOUBLE_EQ(s.inputs(0, 20), -0.19);  // t = 1.0: -A
  EXPECT_DOUBLE_EQ(s.inputs(0, 40), 0.01);   // t = 2.0: trim
}

TEST(LoadSimulationCase, DefaultsAndAResultFileOfParameters) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/model.toml", kModel);
  WriteText(dir + "/result.json",
            R"({"parameters": [{"name": "a", "value": -2.0}, {"name": "c", "value": -0.25}]})");
  WriteText(dir + "/sim.toml", R"([simulation]
model = "model.toml"
parameters = "result.json"
sample_time_s = 0.1
duration_s = 1.05

[parameters]
c = -0.75
)");
  const SimulationCase sc = LoadSimulationCase(dir + "/sim.toml");
  EXPECT_EQ(sc.name, dir + "/sim.toml");
  EXPECT_TRUE(sc.output_path.empty());
  // The result file, then [parameters] on top.
  EXPECT_EQ(sc.parameters, Eigen::Vector3d(-2.0, 2.0, -0.75));
  EXPECT_EQ(sc.segment.num_samples(), 11);  // floor(1.05 / 0.1) + 1
  EXPECT_EQ(sc.segment.initial_state, Eigen::Vector2d(0.0, 0.5));
  EXPECT_EQ(sc.noise.std_dev, Eigen::Vector2d::Zero());
  EXPECT_EQ(sc.noise.time_constant_s, 0.0);
  EXPECT_EQ(sc.noise.seed, 1u);
  EXPECT_FALSE(sc.write_states);
  EXPECT_EQ(sc.integrator.method, IntegratorOptions::Method::kRungeKutta4);
  // Inputs without a [inputs] entry hold trim 0.
  EXPECT_EQ(sc.segment.inputs, Eigen::MatrixXd::Zero(2, 11));
}

TEST(LoadSimulationCase, ReadsTheStickPumpingAndRampHoldKeys) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/model.toml", kModel);
  WriteText(dir + "/sim.toml", R"([simulation]
model = "model.toml"
sample_time_s = 0.05
duration_s = 6.0

[inputs.u]
shape = "stick-pumping"
amplitude = 0.1
start_s = 0.5
sine_frequency_hz = 0.8
sine_cycles = 2.5

[inputs.w]
shape = "ramp-hold"
amplitude = 0.2
start_s = 1.0
ramp_s = 0.5
hold_s = 2.0
)");
  const SimulationCase sc = LoadSimulationCase(dir + "/sim.toml");
  ASSERT_EQ(sc.signals.size(), 2u);
  EXPECT_EQ(sc.signals[0].shape, InputSignal::Shape::kSine);
  EXPECT_EQ(sc.signals[0].sine_frequency_hz, 0.8);
  EXPECT_EQ(sc.signals[0].sine_cycles, 2.5);
  EXPECT_EQ(sc.signals[1].shape, InputSignal::Shape::kRampHold);
  EXPECT_EQ(sc.signals[1].ramp_s, 0.5);
  EXPECT_EQ(sc.signals[1].hold_s, 2.0);
  for (int i = 0; i < 2; ++i) {
    const Eigen::VectorXd expected = GenerateSignal(sc.signals[i], sc.segment.time_s);
    EXPECT_EQ(Eigen::VectorXd(sc.segment.inputs.row(i).transpose()), expected) << "input " << i;
  }
  // Ramp reaches the amplitude at t = 1.5 s and holds it until 3.5 s.
  EXPECT_NEAR(sc.segment.inputs(1, 40), 0.2, 1e-12);  // t = 2.0
}

TEST(LoadSimulationCase, ErrorsNameFileLineAndKey) {
  const std::string dir = TestDirectory();
  WriteText(dir + "/model.toml", kModel);
  struct Bad {
    std::string replace, with, marker, expected;
  };
  const std::vector<Bad> cases = {
      {"write_states = true", "write_state = true", "write_state", "unknown key 'write_state'"},
      {"[inputs.w]", "[inputs.v]", "[inputs.v]", "'v' is not an input"},
      {"y2 = 0.02", "y3 = 0.02", "y3", "'y3' is not an output"},
      {"b = 3.0", "d = 3.0", "d = 3.0", "'d' is not a parameter"},
      {"x1 = 0.1", "x3 = 0.1", "x3", "'x3' is not a state"},
      {"gain = 0.5", "mass = 0.5", "mass", "'mass' is not a constant"},
      {"shape = \"doublet\"", "shape = \"doublett\"", "doublett", "inputs.u.shape"},
      {"pulse_s = 0.4", "pulse_s = 0.0", "pulse_s = 0.0", "pulse_s must be > 0"},
      {"pulse_s = 0.4", "pulse_width = 0.4", "pulse_width", "unknown key 'pulse_width'"},
      {"y1 = 0.01", "y1 = -0.01", "y1 = -0.01", "noise.y1"},
      {"time_constant_s = 0.2", "time_constant_s = -0.2", "time_constant_s",
       "noise.time_constant_s"},
      {"substeps = 2", "substeps = 0", "substeps", "substeps"},
      {"integrator = \"heun\"", "integrator = \"rk45\"", "rk45", "simulation.integrator"},
      {"seed = 42", "seed = -42", "seed", "simulation.seed"},
      {"duration_s = 3.0", "duration_s = 0.05", "duration_s", "simulation.duration_s"},
      {"sample_time_s = 0.05", "sample_time_s = 0.0", "sample_time_s", "sample_time_s"},
      {"sample_time_s = 0.05", "sample_time_s = \"fast\"", "sample_time_s", "number"},
  };
  for (const Bad& b : cases) {
    std::string text = kSimulation;
    ASSERT_NE(text.find(b.replace), std::string::npos) << b.replace;
    text.replace(text.find(b.replace), b.replace.size(), b.with);
    const std::string path = dir + "/sim.toml";
    WriteText(path, text);
    const std::string where = path + ":" + std::to_string(LineOf(text, b.marker)) + ":";
    try {
      LoadSimulationCase(path);
      ADD_FAILURE() << "no InputError for '" << b.with << "'";
    } catch (const InputError& e) {
      const std::string m = e.what();
      EXPECT_EQ(m.rfind(where, 0), 0u) << "expected '" << where << "' at the start of: " << m;
      EXPECT_NE(m.find(b.expected), std::string::npos)
          << "expected '" << b.expected << "' in: " << m;
    }
  }
  EXPECT_THROW(LoadSimulationCase(dir + "/absent.toml"), InputError);
  WriteText(dir + "/no_sim.toml", "[noise]\ny1 = 0.1\n");
  EXPECT_THROW(LoadSimulationCase(dir + "/no_sim.toml"), InputError);
}

TEST(LoadSimulationCase, TheShippedHfb320ExampleLoadsAndMakesTheShippedRecord) {
  const std::string path = std::string(MLID_SOURCE_DIR) + "/examples/hfb320/simulate.toml";
  const SimulationCase sc = LoadSimulationCase(path);
  EXPECT_EQ(sc.name, "hfb320_3211");
  EXPECT_EQ(sc.output_path, std::string(MLID_SOURCE_DIR) + "/examples/hfb320/hfb320_3211.csv");
  const ModelSignature& sig = sc.model.model->signature();
  ASSERT_EQ(sig.num_parameters(), 11);
  ASSERT_EQ(sig.num_inputs(), 2);
  EXPECT_EQ(sc.noise.std_dev.size(), 7);
  EXPECT_GT(sc.noise.std_dev.minCoeff(), 0.0);
  EXPECT_EQ(sc.signals[0].shape, InputSignal::Shape::k3211);
  EXPECT_EQ(sc.signals[1].shape, InputSignal::Shape::kDoublet);
  // A uniform axis from 0, and the inputs are the signals on it.
  const Segment& s = sc.segment;
  ASSERT_GT(s.num_samples(), 100);
  for (int k = 0; k < s.num_samples(); ++k) {
    ASSERT_DOUBLE_EQ(s.time_s[k], k * s.sample_time_s) << "sample " << k;
  }
  for (int i = 0; i < 2; ++i) {
    EXPECT_EQ(Eigen::VectorXd(s.inputs.row(i).transpose()), GenerateSignal(sc.signals[i], s.time_s))
        << sig.inputs[i];
  }
  // The 3-2-1-1: trim + A half-way through the 3Δ, trim - A in the 2Δ, trim after 7Δ.
  const InputSignal& de = sc.signals[0];
  const auto sample = [&](double t) { return static_cast<int>(std::lround(t / s.sample_time_s)); };
  EXPECT_DOUBLE_EQ(s.inputs(0, sample(de.start_s + 1.5 * de.pulse_s)), de.trim + de.amplitude);
  EXPECT_DOUBLE_EQ(s.inputs(0, sample(de.start_s + 4.0 * de.pulse_s)), de.trim - de.amplitude);
  EXPECT_DOUBLE_EQ(s.inputs(0, sample(de.start_s + 7.5 * de.pulse_s)), de.trim);

  // The shipped record says it was made with these truths and this seed.
  const Record shipped = ReadCsvRecord(sc.output_path);
  ASSERT_EQ(shipped.num_samples(), s.num_samples());
  EXPECT_EQ(shipped.metadata().at("noise_seed"), std::to_string(sc.noise.seed));
  for (int j = 0; j < sig.num_parameters(); ++j) {
    EXPECT_EQ(std::stod(shipped.metadata().at("true " + sig.parameters[j])), sc.parameters[j])
        << sig.parameters[j];
  }
#ifdef __GLIBCXX__
  // And it is what simulate.toml makes. std::normal_distribution is
  // implementation-defined, so the noise is reproducible with libstdc++ only.
  const Record made =
      SimulateRecord(*sc.model.model, sc.parameters, sc.segment, sc.model.input_channels,
                     sc.model.output_channels, sc.integrator, sc.noise);
  for (const Channel& c : made.channels()) {
    const Eigen::VectorXd& v = shipped.values(c.name);
    const double scale = c.values.cwiseAbs().maxCoeff();
    EXPECT_LE((v - c.values).cwiseAbs().maxCoeff(), 1e-12 * scale) << c.name;
  }
#endif
}

// Model whose outputs are zero (x0 = 0, u = 0): the simulated outputs are pure noise.
struct QuietModel {
  ModelDefinition model = ParseModelText(kModel, "quiet model");
  Segment segment;

  explicit QuietModel(int n, double dt = 0.01) {
    segment.name = "quiet";
    segment.sample_time_s = dt;
    segment.time_s = Eigen::VectorXd::LinSpaced(n, 0.0, dt * (n - 1));
    segment.inputs = Eigen::MatrixXd::Zero(2, n);
    segment.measurements = Eigen::MatrixXd::Zero(2, n);
    segment.constants = model.constants;
    segment.initial_state = Eigen::Vector2d::Zero();
  }

  Record Simulate(const MeasurementNoise& noise, bool with_states = false) const {
    return SimulateRecord(*model.model, model.parameters.values(), segment, {"u", "w"},
                          {"y1", "y2"}, IntegratorOptions(), noise, with_states);
  }
};

struct Moments {
  double mean = 0.0, std_dev = 0.0, lag1 = 0.0;
};

Moments Measure(const Eigen::VectorXd& v) {
  Moments m;
  const int n = static_cast<int>(v.size());
  m.mean = v.mean();
  const Eigen::VectorXd d = v.array() - m.mean;
  const double var = d.squaredNorm() / n;
  m.std_dev = std::sqrt(var);
  m.lag1 = d.head(n - 1).dot(d.tail(n - 1)) / (n * var);
  return m;
}

TEST(SimulateRecord, WhiteNoiseHasItsStandardDeviation) {
  const int n = 100000;
  const QuietModel q(n);
  MeasurementNoise noise;
  noise.std_dev = Eigen::Vector2d(0.5, 0.002);
  noise.seed = 7;
  const Record r = q.Simulate(noise);
  const double sd[] = {0.5, 0.002};
  const char* names[] = {"y1", "y2"};
  for (int i = 0; i < 2; ++i) {
    const Moments m = Measure(r.values(names[i]));
    // Sample σ of N Gaussian draws: relative standard error 1/√(2N) = 0.22 %.
    EXPECT_NEAR(m.std_dev / sd[i], 1.0, 0.01) << names[i] << ": sample sigma " << m.std_dev;
    EXPECT_NEAR(m.mean, 0.0, 5.0 * sd[i] / std::sqrt(n)) << names[i];
    EXPECT_NEAR(m.lag1, 0.0, 5.0 / std::sqrt(n)) << names[i];
  }
  // The two outputs' noise is independent.
  const Eigen::VectorXd a = r.values("y1") / 0.5, b = r.values("y2") / 0.002;
  EXPECT_NEAR(a.dot(b) / n, 0.0, 5.0 / std::sqrt(n));
  // Inputs pass through unchanged.
  EXPECT_EQ(r.values("u"), Eigen::VectorXd::Zero(n));
}

TEST(SimulateRecord, ColouredNoiseHasItsCorrelationAndTheSameVariance) {
  const int n = 200000;
  const double dt = 0.01, tau = 0.05;
  const QuietModel q(n, dt);
  MeasurementNoise noise;
  noise.std_dev = Eigen::Vector2d(0.3, 0.03);
  noise.time_constant_s = tau;
  noise.seed = 2024;
  const Record r = q.Simulate(noise);
  const double a = std::exp(-dt / tau);  // 0.819
  const double sd[] = {0.3, 0.03};
  const char* names[] = {"y1", "y2"};
  for (int i = 0; i < 2; ++i) {
    const Moments m = Measure(r.values(names[i]));
    // Standard errors for an AR(1) series: lag 1 √((1 − a²)/N) = 0.13 %; the sample
    // variance 2σ⁴(1 + a²)/((1 − a²) N), so σ to about 0.4 %.
    EXPECT_NEAR(m.lag1, a, 0.01) << names[i];
    EXPECT_NEAR(m.std_dev / sd[i], 1.0, 0.03) << names[i] << ": sample sigma " << m.std_dev;
  }
  // White noise with the same seed is not correlated: the colouring is the filter.
  noise.time_constant_s = 0.0;
  EXPECT_NEAR(Measure(q.Simulate(noise).values("y1")).lag1, 0.0, 5.0 / std::sqrt(n));
}

TEST(SimulateRecord, IsDeterministicForASeed) {
  const QuietModel q(500);
  MeasurementNoise noise;
  noise.std_dev = Eigen::Vector2d(1.0, 1.0);
  noise.seed = 99;
  const Record first = q.Simulate(noise);
  const Record again = q.Simulate(noise);
  EXPECT_EQ(first.values("y1"), again.values("y1"));
  EXPECT_EQ(first.values("y2"), again.values("y2"));
  noise.seed = 100;
  const Record other = q.Simulate(noise);
  EXPECT_NE(first.values("y1"), other.values("y1"));
  noise.time_constant_s = 0.1;
  noise.seed = 99;
  EXPECT_EQ(q.Simulate(noise).values("y2"), q.Simulate(noise).values("y2"));
}

TEST(SimulateRecord, WithoutNoiseTheOutputsAreTheModel) {
  QuietModel q(101, 0.01);
  q.segment.initial_state = Eigen::Vector2d(1.0, 0.0);
  const Record r = q.Simulate(MeasurementNoise(), /*with_states=*/true);
  EXPECT_EQ(r.source(), "quiet");
  EXPECT_EQ(r.time_s(), q.segment.time_s);
  std::vector<std::string> names;
  for (const Channel& c : r.channels()) names.push_back(c.name);
  EXPECT_EQ(names, (std::vector<std::string>{"u", "w", "y1", "y2", "state:x1", "state:x2"}));
  // ẋ1 = −x1: x1(1 s) = e^−1 (RK4 with Δt = 0.01: error ~1e-11).
  EXPECT_NEAR(r.values("y1")[100], std::exp(-1.0), 1e-9);
  EXPECT_EQ(r.values("y1"), r.values("state:x1"));
  EXPECT_EQ(r.values("y2"), r.values("state:x1") + r.values("state:x2"));
}

TEST(SimulateRecord, BadArgumentsAreInputErrors) {
  const QuietModel q(50);
  const ModelDefinition& m = q.model;
  const Eigen::VectorXd p = m.parameters.values();
  auto expect_error = [&](const std::vector<std::string>& in, const std::vector<std::string>& out,
                          const MeasurementNoise& noise, const std::string& expected) {
    try {
      SimulateRecord(*m.model, p, q.segment, in, out, IntegratorOptions(), noise);
      ADD_FAILURE() << "no InputError; expected '" << expected << "'";
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(expected), std::string::npos)
          << "expected '" << expected << "' in: " << e.what();
    }
  };
  const MeasurementNoise none;
  expect_error({"u", "w"}, {"y", "y"}, none, "'y' is used twice");
  expect_error({"u", "y1"}, {"y1", "y2"}, none, "'y1' is used twice");
  expect_error({"u", "w"}, {"time", "y2"}, none, "'time' is used twice");
  MeasurementNoise three;
  three.std_dev = Eigen::Vector3d(1.0, 1.0, 1.0);
  expect_error({"u", "w"}, {"y1", "y2"}, three, "3 standard deviations for 2 outputs");
  MeasurementNoise negative;
  negative.time_constant_s = -1.0;
  expect_error({"u", "w"}, {"y1", "y2"}, negative, "time constant");
  Segment wrong = q.segment;
  wrong.inputs.resize(1, 50);
  EXPECT_THROW(
      SimulateRecord(*m.model, p, wrong, {"u", "w"}, {"y1", "y2"}, IntegratorOptions(), none),
      InputError);
}

}  // namespace
}  // namespace mlid
