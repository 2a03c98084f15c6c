// SPDX-License-Identifier: Apache-2.0
#include "mlid/channel_screening.h"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "mlid/error.h"
#include "mlid/io/ascii_reader.h"
#include "mlid/io/mat_reader.h"
#include "mlid/record.h"
#include "mlid/segment.h"

namespace mlid {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kDt = 0.02;  // 50 Hz
constexpr double kPi = 3.14159265358979323846;

// A smooth manoeuvre-like signal (two sines) with seeded Gaussian noise of σ `sigma`.
Eigen::VectorXd NoisySignal(int n, double sigma, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, sigma);
  Eigen::VectorXd z(n);
  for (int k = 0; k < n; ++k) {
    const double t = k * kDt;
    z[k] = 0.1 * std::sin(2.0 * kPi * 0.3 * t) + 0.03 * std::sin(2.0 * kPi * 1.1 * t + 0.4) +
           noise(rng);
  }
  return z;
}

// A record of `z` (output channel "alpha") and a smooth input "de", t = 0, 0.02, ...
Record RecordOf(const Eigen::VectorXd& z, const Eigen::VectorXd& de = Eigen::VectorXd()) {
  const int n = static_cast<int>(z.size());
  Record r("flight.csv");
  Eigen::VectorXd t(n);
  for (int k = 0; k < n; ++k) t[k] = k * kDt;
  r.set_time_s(t);
  Channel in;
  in.name = "de";
  in.si_unit = "rad";
  in.values = de.size() == n ? de : Eigen::VectorXd(Eigen::VectorXd::LinSpaced(n, 0.0, 0.01));
  r.AddChannel(in);
  Channel out;
  out.name = "alpha";
  out.si_unit = "rad";
  out.values = z;
  r.AddChannel(out);
  return r;
}

ModelSignature OneOutputSignature() {
  ModelSignature sig;
  sig.states = {"alpha"};
  sig.inputs = {"de"};
  sig.outputs = {"alpha"};
  return sig;
}

Segment SegmentOf(const Eigen::VectorXd& z, const SegmentOptions& options = {}) {
  return MakeSegment(RecordOf(z), OneOutputSignature(), {"de"}, {"alpha"}, Eigen::VectorXd(),
                     Eigen::VectorXd::Zero(1), {false}, {}, {}, options);
}

// A segment of `ny` outputs of `n` clean samples (no record needed).
Segment PlainSegment(int ny, int n) {
  Segment s;
  s.name = "plain";
  s.sample_time_s = 0.1;
  s.time_s = Eigen::VectorXd::LinSpaced(n, 0.0, 0.1 * (n - 1));
  s.inputs = Eigen::MatrixXd::Zero(1, n);
  s.measurements = Eigen::MatrixXd::Constant(ny, n, 1.0);
  s.constants = Eigen::VectorXd();
  s.initial_state = Eigen::VectorXd::Zero(1);
  return s;
}

// The number of deleted samples of output `o`.
int ZerosOf(const Segment& s, int o) {
  if (s.output_used.size() == 0) return 0;
  return static_cast<int>((s.output_used.row(o).array() == 0.0).count());
}

std::string Describe(const std::vector<SampleStretch>& stretches) {
  std::string text;
  for (const SampleStretch& st : stretches) {
    text += std::string(ToString(st.reason)) + " " + std::to_string(st.first_sample) + "+" +
            std::to_string(st.num_samples) + "; ";
  }
  return text.empty() ? "(none)" : text;
}

template <typename F>
std::string InputErrorOf(F&& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no InputError thrown";
  return "";
}

void ExpectContains(const std::string& text, const std::vector<std::string>& parts) {
  for (const std::string& p : parts) {
    EXPECT_NE(text.find(p), std::string::npos) << "'" << p << "' not in: " << text;
  }
}

TEST(ChannelScreening, ReasonsAreTheTextsOfDeletedSamples) {
  EXPECT_STREQ(ToString(DeletionReason::kMissing), "missing");
  EXPECT_STREQ(ToString(DeletionReason::kStuck), "stuck");
  EXPECT_STREQ(ToString(DeletionReason::kSaturated), "saturated");
  EXPECT_STREQ(ToString(DeletionReason::kWild), "wild");
  EXPECT_STREQ(ToString(DeletionReason::kCaseFile), "deleted by the case file");
}

TEST(ChannelScreening, OptionsNameTheOffendingField) {
  EXPECT_TRUE(ChannelScreeningOptions().IsValid(nullptr, nullptr));
  std::string error, key;
  ChannelScreeningOptions o;
  o.stuck_samples = 1;
  EXPECT_FALSE(o.IsValid(&error, &key));
  EXPECT_EQ(key, "stuck_samples");
  ExpectContains(error, {"stuck_samples", "[2, 1000000]", "1"});
  o = ChannelScreeningOptions();
  o.stuck_tolerance = -1e-3;
  EXPECT_FALSE(o.IsValid(&error, &key));
  EXPECT_EQ(key, "stuck_tolerance");
  o = ChannelScreeningOptions();
  o.saturated_samples = 0;
  EXPECT_FALSE(o.IsValid(&error, &key));
  EXPECT_EQ(key, "saturated_samples");
  EXPECT_THROW(ScreenChannel(Eigen::VectorXd::Zero(5), o), std::invalid_argument);
}

// The case of the issue: a sensor freezes mid-manoeuvre (a dropout holding the last
// value) and then delivers nothing (NaN) before it recovers.
TEST(ChannelScreening, AChannelThatSticksThenGoesMissingIsFoundWithItsTimesAndCounts) {
  Eigen::VectorXd z = NoisySignal(500, 0.002, 7);
  for (int k = 200; k < 260; ++k) z[k] = z[199];  // frozen at the value of sample 199
  for (int k = 260; k < 300; ++k) z[k] = kNaN;

  // The pure function on the raw channel.
  const std::vector<SampleStretch> found = ScreenChannel(z, ChannelScreeningOptions());
  ASSERT_EQ(found.size(), 2u) << Describe(found);
  EXPECT_EQ(found[0].reason, DeletionReason::kStuck);
  EXPECT_EQ(found[0].first_sample, 199);  // the last good sample starts the repeats
  EXPECT_EQ(found[0].num_samples, 61);
  EXPECT_EQ(found[1].reason, DeletionReason::kMissing);
  EXPECT_EQ(found[1].first_sample, 260);
  EXPECT_EQ(found[1].num_samples, 40);

  // Through a segment: MakeSegment deletes the missing samples, the screening the stuck.
  SegmentOptions options;
  options.missing_output_samples = MissingOutputSamples::kDelete;
  Segment s = SegmentOf(z, options);
  ASSERT_EQ(s.deleted.size(), 1u);
  EXPECT_EQ(s.deleted[0].reason, "missing");
  ApplyDeletions(ScreenSegment(s, ChannelScreeningOptions()), {"alpha"}, &s);
  ASSERT_EQ(s.deleted.size(), 2u);
  const DeletedSamples& stuck = s.deleted[0];
  EXPECT_EQ(stuck.channel, "alpha");
  EXPECT_EQ(stuck.output, 0);
  EXPECT_EQ(stuck.reason, "stuck");
  EXPECT_DOUBLE_EQ(stuck.begin_s, 199 * kDt);
  EXPECT_DOUBLE_EQ(stuck.end_s, 259 * kDt);
  EXPECT_EQ(stuck.samples, 61);
  const DeletedSamples& missing = s.deleted[1];
  EXPECT_EQ(missing.reason, "missing");
  EXPECT_DOUBLE_EQ(missing.begin_s, 260 * kDt);
  EXPECT_DOUBLE_EQ(missing.end_s, 299 * kDt);
  EXPECT_EQ(missing.samples, 40);
  EXPECT_EQ(ZerosOf(s, 0), 101);
  for (int k = 199; k < 300; ++k) EXPECT_EQ(s.measurements(0, k), 0.0) << "k = " << k;
  EXPECT_EQ(s.measurements(0, 198), z[198]);
  EXPECT_EQ(s.measurements(0, 300), z[300]);
  EXPECT_NO_THROW(CheckSegment(s, OneOutputSignature()));
  // Screening again finds nothing new: deleted samples are not looked at.
  EXPECT_TRUE(ScreenSegment(s, ChannelScreeningOptions()).empty());
}

TEST(ChannelScreening, ARunShorterThanStuckSamplesIsKept) {
  Eigen::VectorXd z = NoisySignal(300, 0.002, 8);
  for (int k = 101; k < 109; ++k) z[k] = z[100];  // 9 equal samples: one short of 10
  EXPECT_TRUE(ScreenChannel(z, ChannelScreeningOptions()).empty());
  z[109] = z[100];  // now 10
  const std::vector<SampleStretch> found = ScreenChannel(z, ChannelScreeningOptions());
  ASSERT_EQ(found.size(), 1u) << Describe(found);
  EXPECT_EQ(found[0].first_sample, 100);
  EXPECT_EQ(found[0].num_samples, 10);
  // With a tolerance, a frozen value with a little bit noise on it is stuck too.
  Eigen::VectorXd dithered = NoisySignal(300, 0.002, 9);
  for (int k = 100; k < 130; ++k) dithered[k] = 0.05 + ((k % 2) != 0 ? 1e-5 : -1e-5);
  EXPECT_TRUE(ScreenChannel(dithered, ChannelScreeningOptions()).empty());
  ChannelScreeningOptions tolerant;
  tolerant.stuck_tolerance = 3e-5;
  const std::vector<SampleStretch> dithered_found = ScreenChannel(dithered, tolerant);
  ASSERT_EQ(dithered_found.size(), 1u) << Describe(dithered_found);
  EXPECT_EQ(dithered_found[0].first_sample, 100);
  EXPECT_EQ(dithered_found[0].num_samples, 30);
}

// A sensor clipping at its range: a noisy sine of amplitude 1.2 through a ±1 limiter.
TEST(ChannelScreening, SaturationAtTheChannelsOwnExtremesAndBeyondGivenLimits) {
  const int n = 1000;
  std::mt19937 rng(11);
  std::normal_distribution<double> noise(0.0, 0.002);
  Eigen::VectorXd z(n);
  int clipped = 0;
  for (int k = 0; k < n; ++k) {
    const double raw = 1.2 * std::sin(2.0 * kPi * 0.5 * k * kDt) + noise(rng);
    z[k] = std::min(1.0, std::max(-1.0, raw));
    if (std::abs(z[k]) == 1.0) ++clipped;
  }
  ASSERT_GT(clipped, 100);
  const std::vector<SampleStretch> found = ScreenChannel(z, ChannelScreeningOptions());
  int saturated = 0;
  for (const SampleStretch& st : found) {
    EXPECT_EQ(st.reason, DeletionReason::kSaturated) << Describe(found);
    EXPECT_GE(st.num_samples, 5);
    for (int k = st.first_sample; k <= st.last_sample(); ++k) EXPECT_EQ(std::abs(z[k]), 1.0);
    // Each stretch is the whole clipped run: its neighbours are inside the range.
    if (st.first_sample > 0) {
      EXPECT_LT(std::abs(z[st.first_sample - 1]), 1.0);
    }
    if (st.last_sample() < n - 1) {
      EXPECT_LT(std::abs(z[st.last_sample() + 1]), 1.0);
    }
    saturated += st.num_samples;
  }
  // 10 periods of 2 s at 50 Hz, each clipped at +1 and at -1 for about 0.37 s.
  EXPECT_EQ(found.size(), 20u) << Describe(found);
  EXPECT_EQ(saturated, clipped);

  // Given limits: every sample at or beyond them, whatever the run length.
  SaturationLimits limits{-0.9, 0.9};
  int beyond = 0;
  for (int k = 0; k < n; ++k) beyond += std::abs(z[k]) >= 0.9 ? 1 : 0;
  int limited = 0;
  for (const SampleStretch& st : ScreenChannel(z, ChannelScreeningOptions(), limits)) {
    EXPECT_EQ(st.reason, DeletionReason::kSaturated);
    limited += st.num_samples;
  }
  EXPECT_EQ(limited, beyond);
  EXPECT_GT(beyond, clipped);

  // Without saturation, the clipped runs (18 or so equal samples) are stuck instead.
  ChannelScreeningOptions off;
  off.detect_saturated = false;
  int stuck = 0;
  for (const SampleStretch& st : ScreenChannel(z, off, limits)) {
    EXPECT_EQ(st.reason, DeletionReason::kStuck);
    stuck += st.num_samples;
  }
  EXPECT_EQ(stuck, clipped);
  off.detect_stuck = false;
  EXPECT_TRUE(ScreenChannel(z, off, limits).empty());
  EXPECT_THROW(ScreenChannel(z, ChannelScreeningOptions(), SaturationLimits{1.0, -1.0}),
               std::invalid_argument);
}

TEST(ChannelScreening, ADeadChannelIsOneStuckStretchOverEveryUsedSample) {
  Eigen::VectorXd z = Eigen::VectorXd::Constant(200, 0.25);
  std::vector<SampleStretch> found = ScreenChannel(z, ChannelScreeningOptions(), {}, 3);
  ASSERT_EQ(found.size(), 1u) << Describe(found);
  EXPECT_EQ(found[0].output, 3);
  EXPECT_EQ(found[0].reason, DeletionReason::kStuck);
  EXPECT_EQ(found[0].first_sample, 0);
  EXPECT_EQ(found[0].num_samples, 200);
  // Dead around a gap: the stuck stretches cover every finite sample, even a piece
  // shorter than stuck_samples.
  for (int k = 50; k < 195; ++k) z[k] = kNaN;
  found = ScreenChannel(z, ChannelScreeningOptions());
  ASSERT_EQ(found.size(), 3u) << Describe(found);
  EXPECT_EQ(found[0].reason, DeletionReason::kStuck);
  EXPECT_EQ(found[0].num_samples, 50);
  EXPECT_EQ(found[1].reason, DeletionReason::kMissing);
  EXPECT_EQ(found[2].reason, DeletionReason::kStuck);
  EXPECT_EQ(found[2].first_sample, 195);
  EXPECT_EQ(found[2].num_samples, 5);

  // In a segment: every sample deleted, and a warning says that the output is lost.
  Segment s = SegmentOf(Eigen::VectorXd::Constant(200, 0.25));
  ApplyDeletions(ScreenSegment(s, ChannelScreeningOptions()), {"alpha"}, &s);
  ASSERT_EQ(s.deleted.size(), 1u);
  EXPECT_EQ(s.deleted[0].samples, 200);
  EXPECT_EQ(ZerosOf(s, 0), 200);
  ASSERT_FALSE(s.warnings.empty());
  ExpectContains(s.warnings.back(), {"'alpha'", "every sample"});

  ChannelScreeningOptions off;
  off.detect_stuck = false;
  off.detect_saturated = false;
  EXPECT_TRUE(ScreenChannel(Eigen::VectorXd::Constant(200, 0.25), off).empty());
}

// No false alarm: a smooth signal with Gaussian noise, as read (full precision) and as a
// 16-bit-like converter quantises it (a step of half the noise σ), screened with the
// defaults over 20 seeded runs of 100 s at 50 Hz.
TEST(ChannelScreening, ACleanNoisyChannelIsNotDeleted) {
  const double sigma = 0.002;
  for (unsigned seed = 1; seed <= 20; ++seed) {
    const Eigen::VectorXd z = NoisySignal(5000, sigma, seed);
    const std::vector<SampleStretch> found = ScreenChannel(z, ChannelScreeningOptions());
    EXPECT_TRUE(found.empty()) << "seed " << seed << ": " << Describe(found);
    const double step = 0.5 * sigma;
    const Eigen::VectorXd quantised =
        z.unaryExpr([step](double v) { return step * std::round(v / step); });
    const std::vector<SampleStretch> q = ScreenChannel(quantised, ChannelScreeningOptions());
    EXPECT_TRUE(q.empty()) << "seed " << seed << " (quantised): " << Describe(q);
  }
}

// A slow signal through a coarse converter (a step of 2.5 noise σ): it holds levels for
// many samples, which is quantisation, not a failure; a frozen stretch in it, left by a
// jump, is still found.
TEST(ChannelScreening, AQuantisedSlowChannelKeepsItsLevelsAndLosesAFrozenStretch) {
  const int n = 3000;  // 120 s at 25 Hz
  std::mt19937 rng(5);
  std::normal_distribution<double> noise(0.0, 0.0004);
  const double step = 0.001;
  Eigen::VectorXd z(n);
  for (int k = 0; k < n; ++k) {
    const double t = 0.04 * k;
    const double slow =
        0.02 * std::sin(2.0 * kPi * 0.01 * t) + 0.005 * std::sin(2.0 * kPi * 0.13 * t);
    z[k] = step * std::round((slow + noise(rng)) / step);
  }
  // Levels longer than stuck_samples, which the run-length floor alone would delete.
  int long_levels = 0;
  for (int k = 1, run = 1; k < n; ++k) {
    run = z[k] == z[k - 1] ? run + 1 : 1;
    if (run == ChannelScreeningOptions().stuck_samples) ++long_levels;
  }
  ASSERT_GE(long_levels, 3);
  const std::vector<SampleStretch> clean = ScreenChannel(z, ChannelScreeningOptions());
  EXPECT_TRUE(clean.empty()) << Describe(clean);

  // The sensor freezes for 4 s while the signal moves on by 0.1 (100 levels: 0.1 is added
  // to the slow signal during the freeze, as in a manoeuvre), and resumes with a jump.
  Eigen::VectorXd frozen = z;
  for (int k = 1501; k < 1600; ++k) frozen[k] = z[1500];
  for (int k = 1600; k < 1700; ++k) frozen[k] = z[k] + 0.1;
  const std::vector<SampleStretch> found = ScreenChannel(frozen, ChannelScreeningOptions());
  ASSERT_EQ(found.size(), 1u) << Describe(found);
  EXPECT_EQ(found[0].reason, DeletionReason::kStuck);
  EXPECT_LE(found[0].first_sample, 1500);
  EXPECT_GE(found[0].first_sample, 1480);  // the level the freeze began on may start earlier
  EXPECT_EQ(found[0].last_sample(), 1599);
}

// The reference flight records (../shared/data/real): no motion channel of the HFB-320
// and ATTAS records is deleted with the defaults, and the ATTAS radio altimeter, which
// holds one reading throughout, is dead.
TEST(ChannelScreening, TheReferenceFlightRecordsScreenClean) {
  const std::string data = MLID_SHARED_DATA_DIR;
  std::ifstream probe(data + "/fvsysid-flt_data/hfb320_1_10.asc");
  if (!probe.good()) {
    if (MLID_REQUIRE_REFERENCE_DATA) FAIL() << "reference data missing: " << data;
    GTEST_SKIP() << "reference data missing: " << data;
  }
  AsciiReadOptions hfb;
  for (int c = 2; c <= 20; ++c) hfb.columns.push_back({c, "column " + std::to_string(c), ""});
  const Record hfb320 = ReadAsciiRecord(data + "/fvsysid-flt_data/hfb320_1_10.asc", hfb);
  for (const Channel& c : hfb320.channels()) {
    const std::vector<SampleStretch> found = ScreenChannel(c.values, ChannelScreeningOptions());
    EXPECT_TRUE(found.empty()) << "hfb320_1_10.asc " << c.name << ": " << Describe(found);
  }
  // ATTAS: columns 2-19 and 21-22 are the accelerations, rates, attitudes, air data,
  // altitude, angular accelerations, calibrated airspeed and elevator; 20 is HRADIO.
  for (const char* file : {"fAttasElv1.mat", "fAttasAil1.mat", "fAttasRud1.mat"}) {
    MatReadOptions o;
    for (int c = 2; c <= 22; ++c) o.columns.push_back({c, "column " + std::to_string(c), ""});
    const Record r = ReadMatRecord(data + "/fvsysid-flt_data/" + file, o);
    for (const Channel& c : r.channels()) {
      const std::vector<SampleStretch> found = ScreenChannel(c.values, ChannelScreeningOptions());
      if (c.name == "column 20") {
        ASSERT_EQ(found.size(), 1u) << file << " HRADIO: " << Describe(found);
        EXPECT_EQ(found[0].reason, DeletionReason::kStuck);
        EXPECT_EQ(found[0].num_samples, r.num_samples());
      } else {
        EXPECT_TRUE(found.empty()) << file << " " << c.name << ": " << Describe(found);
      }
    }
  }
  // The stall record: the rates and attitudes hold quantisation levels for up to 2 s.
  AsciiReadOptions stall;
  for (int c : {2, 3, 4, 7, 8, 9, 10, 11, 13, 14, 15, 21}) {
    stall.columns.push_back({c, "column " + std::to_string(c), ""});
  }
  const Record qst = ReadAsciiRecord(data + "/fvsysid-flt_data/fAttas_qst01.asc", stall);
  for (const Channel& c : qst.channels()) {
    const std::vector<SampleStretch> found = ScreenChannel(c.values, ChannelScreeningOptions());
    EXPECT_TRUE(found.empty()) << "fAttas_qst01.asc " << c.name << ": " << Describe(found);
  }
}

TEST(ChannelScreening, ApplyDeletionsMergesContiguousStretchesOfOneReason) {
  Segment s = PlainSegment(2, 100);
  // Two touching stretches in one call, and a third that touches them in a later call.
  ApplyDeletions({{0, 10, 5, DeletionReason::kCaseFile}, {0, 15, 5, DeletionReason::kCaseFile}},
                 {"alpha_vane", "q_gyro"}, &s);
  ASSERT_EQ(s.deleted.size(), 1u);
  EXPECT_EQ(s.deleted[0].samples, 10);
  ApplyDeletions({{0, 20, 3, DeletionReason::kCaseFile}}, {"alpha_vane", "q_gyro"}, &s);
  ASSERT_EQ(s.deleted.size(), 1u);
  EXPECT_EQ(s.deleted[0].channel, "alpha_vane");
  EXPECT_EQ(s.deleted[0].reason, "deleted by the case file");
  EXPECT_DOUBLE_EQ(s.deleted[0].begin_s, 1.0);
  EXPECT_DOUBLE_EQ(s.deleted[0].end_s, 2.2);
  EXPECT_EQ(s.deleted[0].samples, 13);

  // A stretch bridging two entries joins all three.
  ApplyDeletions({{1, 0, 5, DeletionReason::kStuck}, {1, 10, 5, DeletionReason::kStuck}},
                 {"alpha_vane", "q_gyro"}, &s);
  ASSERT_EQ(s.deleted.size(), 3u);
  ApplyDeletions({{1, 5, 5, DeletionReason::kStuck}}, {"alpha_vane", "q_gyro"}, &s);
  ASSERT_EQ(s.deleted.size(), 2u);
  EXPECT_EQ(s.deleted[1].output, 1);
  EXPECT_EQ(s.deleted[1].channel, "q_gyro");
  EXPECT_DOUBLE_EQ(s.deleted[1].begin_s, 0.0);
  EXPECT_DOUBLE_EQ(s.deleted[1].end_s, 1.4);
  EXPECT_EQ(s.deleted[1].samples, 15);

  // Another reason over deleted samples takes only the samples still used, and stays
  // separate: the entries' samples add up to the mask's zeros.
  ApplyDeletions({{0, 5, 30, DeletionReason::kSaturated}}, {"alpha_vane", "q_gyro"}, &s);
  int counted0 = 0, counted1 = 0;
  for (const DeletedSamples& d : s.deleted) (d.output == 0 ? counted0 : counted1) += d.samples;
  EXPECT_EQ(counted0, ZerosOf(s, 0));
  EXPECT_EQ(counted1, ZerosOf(s, 1));
  EXPECT_EQ(ZerosOf(s, 0), 30);
  ASSERT_EQ(s.deleted.size(), 4u);  // saturated 5..9, case file 10..22, saturated 23..34, q
  EXPECT_EQ(s.deleted[0].reason, "saturated");
  EXPECT_EQ(s.deleted[0].samples, 5);
  EXPECT_EQ(s.deleted[1].reason, "deleted by the case file");
  EXPECT_EQ(s.deleted[2].reason, "saturated");
  EXPECT_DOUBLE_EQ(s.deleted[2].begin_s, 2.3);
  EXPECT_EQ(s.deleted[2].samples, 12);
  EXPECT_TRUE(s.warnings.empty());
  for (int k = 5; k < 35; ++k) EXPECT_EQ(s.measurements(0, k), 0.0);
  EXPECT_EQ(s.measurements(0, 35), 1.0);

  EXPECT_THROW(ApplyDeletions({{0, 95, 10, DeletionReason::kCaseFile}}, {"a", "q"}, &s),
               std::invalid_argument);
  EXPECT_THROW(ApplyDeletions({{2, 0, 1, DeletionReason::kCaseFile}}, {"a", "q"}, &s),
               std::invalid_argument);
  EXPECT_THROW(ApplyDeletions({}, {"a"}, &s), std::invalid_argument);
}

TEST(ChannelScreening, DeletionWindowTakesTheSamplesBetweenFromAndTo) {
  const Segment s = PlainSegment(2, 200);  // t = 0 ... 19.9 s
  const SampleStretch w = DeletionWindow(s, 1, 12.0, 15.5);
  EXPECT_EQ(w.output, 1);
  EXPECT_EQ(w.reason, DeletionReason::kCaseFile);
  EXPECT_EQ(w.first_sample, 120);
  EXPECT_EQ(w.num_samples, 36);
  const SampleStretch whole = DeletionWindow(s, 0);
  EXPECT_EQ(whole.first_sample, 0);
  EXPECT_EQ(whole.num_samples, 200);
  const SampleStretch open_end = DeletionWindow(s, 0, 19.0);
  EXPECT_EQ(open_end.first_sample, 190);
  EXPECT_EQ(open_end.num_samples, 10);
  EXPECT_EQ(DeletionWindow(s, 0, 30.0, 40.0).num_samples, 0);
  EXPECT_EQ(DeletionWindow(s, 0, 12.01, 12.09).num_samples, 0);  // between two samples
  ExpectContains(InputErrorOf([&] { DeletionWindow(s, 0, 15.5, 12.0); }),
                 {"segment 'plain'", "from 15.5", "to 12", "from <= to"});
  ExpectContains(InputErrorOf([&] { DeletionWindow(s, 2); }), {"output 2", "2 outputs"});
}

TEST(ChannelScreening, MakeSegmentRefusesOrDeletesMissingOutputSamples) {
  Eigen::VectorXd z = NoisySignal(100, 0.002, 3);
  z[40] = kNaN;
  z[41] = std::numeric_limits<double>::infinity();
  // The default: an error that says where, and which option deletes instead.
  ExpectContains(InputErrorOf([&] { SegmentOf(z); }),
                 {"flight.csv", "'alpha'", "sample 41", "t = 0.8 s", "missing_samples = \"delete\"",
                  "missing_output_samples"});
  SegmentOptions options;
  options.missing_output_samples = MissingOutputSamples::kDelete;
  const Segment s = SegmentOf(z, options);
  ASSERT_EQ(s.deleted.size(), 1u);
  EXPECT_EQ(s.deleted[0].reason, "missing");
  EXPECT_EQ(s.deleted[0].channel, "alpha");
  EXPECT_DOUBLE_EQ(s.deleted[0].begin_s, 0.8);
  EXPECT_DOUBLE_EQ(s.deleted[0].end_s, 0.82);
  EXPECT_EQ(s.deleted[0].samples, 2);
  EXPECT_EQ(s.measurements(0, 40), 0.0);
  EXPECT_EQ(s.output_used(0, 41), 0.0);
  EXPECT_EQ(ZerosOf(s, 0), 2);
  // A clean record keeps an empty mask.
  EXPECT_EQ(SegmentOf(NoisySignal(100, 0.002, 3), options).output_used.size(), 0);

  // An input sample is never deleted.
  Eigen::VectorXd de = Eigen::VectorXd::LinSpaced(100, 0.0, 0.01);
  de[7] = kNaN;
  ExpectContains(InputErrorOf([&] {
                   MakeSegment(RecordOf(NoisySignal(100, 0.002, 3), de), OneOutputSignature(),
                               {"de"}, {"alpha"}, Eigen::VectorXd(), Eigen::VectorXd::Zero(1),
                               {false}, {}, {}, options);
                 }),
                 {"'de'", "input", "sample 8", "cannot be deleted"});
}

TEST(ChannelScreening, CheckSegmentChecksTheMask) {
  Segment s = PlainSegment(2, 10);
  ModelSignature sig;
  sig.states = {"x"};
  sig.inputs = {"u"};
  sig.outputs = {"a", "b"};
  EXPECT_NO_THROW(CheckSegment(s, sig));
  s.output_used = Eigen::MatrixXd::Ones(1, 10);
  ExpectContains(InputErrorOf([&] { CheckSegment(s, sig); }), {"output_used is 1x10", "2x10"});
  s.output_used = Eigen::MatrixXd::Ones(2, 10);
  s.output_used(1, 3) = 0.5;
  ExpectContains(InputErrorOf([&] { CheckSegment(s, sig); }), {"output_used(1, 3)", "0 or 1"});
  s.output_used(1, 3) = 0.0;  // deleted, but its measurement is still 1
  ExpectContains(InputErrorOf([&] { CheckSegment(s, sig); }), {"sample 4", "not 0"});
  s.measurements(1, 3) = 0.0;
  EXPECT_NO_THROW(CheckSegment(s, sig));
}

// docs/case-file.md documents every screening option as ChannelScreeningOptions declares
// it: its [[records]] key, type, default and range (the rows of the table under
// "### Failed-channel deletion").
class DocumentedRowChecker {
 public:
  explicit DocumentedRowChecker(std::map<std::string, std::vector<std::string>> rows)
      : rows_(std::move(rows)) {}
  void Bool(const OptionName& name, bool value, const char*) {
    Check(name.key, "bool", value ? "true" : "false", "");
  }
  void Integer(const OptionName& name, int value, int lower, int upper, const char*) {
    Check(name.key, "integer", std::to_string(value),
          "[" + std::to_string(lower) + ", " + std::to_string(upper) + "]");
  }
  void Number(const OptionName& name, double value, const OptionRange& range, const char*) {
    Check(name.key, "number", FormatOptionNumber(value), range.Describe());
  }
  int checked = 0;

 private:
  static std::string Plain(std::string s) {
    std::string out;
    for (char c : s) {
      if (c != '`') out += c;
    }
    return out;
  }
  void Check(const std::string& key, const std::string& type, const std::string& default_value,
             const std::string& valid) {
    ++checked;
    const auto row = rows_.find(key);
    ASSERT_NE(row, rows_.end()) << "docs/case-file.md has no row for [[records]] " << key;
    ASSERT_GE(row->second.size(), 3u) << key;
    EXPECT_EQ(row->second[0], type) << key;
    EXPECT_EQ(Plain(row->second[1]), default_value) << key;
    EXPECT_EQ(row->second[2], valid) << key;
  }
  std::map<std::string, std::vector<std::string>> rows_;
};

TEST(ChannelScreening, TheCaseFileDocumentsEveryOptionAsDeclared) {
  std::ifstream in(std::string(MLID_SOURCE_DIR) + "/docs/case-file.md");
  ASSERT_TRUE(in.good()) << "cannot read docs/case-file.md";
  std::map<std::string, std::vector<std::string>> rows;  // key: type, default, valid
  bool in_section = false;
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("### Failed-channel deletion", 0) == 0) {
      in_section = true;
      continue;
    }
    if (in_section && line.rfind("#", 0) == 0) break;
    if (!in_section || line.rfind("| `", 0) != 0) continue;
    std::vector<std::string> cells;
    std::istringstream row(line.substr(1));
    std::string cell;
    while (std::getline(row, cell, '|')) {
      cell.erase(0, cell.find_first_not_of(' '));
      cell.erase(cell.find_last_not_of(' ') + 1);
      cells.push_back(cell);
    }
    const std::string key = cells[0].substr(1, cells[0].size() - 2);
    rows[key] = {cells.begin() + 1, cells.end()};
  }
  ASSERT_TRUE(in_section) << "no section '### Failed-channel deletion' in docs/case-file.md";
  for (const char* key : {"missing_samples", "delete_channels", "screen", "saturation_limits"}) {
    EXPECT_EQ(rows.count(key), 1u) << "docs/case-file.md has no row for [[records]] " << key;
  }
  DocumentedRowChecker checker(rows);
  const ChannelScreeningOptions defaults;
  ChannelScreeningOptions::VisitFields(defaults, checker);
  EXPECT_EQ(checker.checked, 6);
}

}  // namespace
}  // namespace mlid
