// SPDX-License-Identifier: Apache-2.0
#include "mlid/io/csv_reader.h"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <string>
#include <vector>

#include "mlid/error.h"

namespace mlid {
namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;

// Writes `text` to a file named after the running test; returns its path.
std::string WriteFile(const std::string& text, const std::string& suffix = ".csv") {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const std::string path = ::testing::TempDir() + "csv_reader_test_" + info->name() + suffix;
  std::ofstream out(path, std::ios::binary);
  out << text;
  return path;
}

std::string FileName(const std::string& path) { return path.substr(path.find_last_of('/') + 1); }

template <typename F>
std::string MessageOf(F&& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no InputError thrown";
  return "";
}

void ExpectContains(const std::string& what, const std::vector<std::string>& parts) {
  for (const std::string& p : parts) {
    EXPECT_NE(what.find(p), std::string::npos) << "'" << p << "' not in: " << what;
  }
}

// Reads `text` and expects an InputError naming the file, `line` and `parts`.
void ExpectError(const std::string& text, int line, const std::vector<std::string>& parts,
                 const CsvReadOptions& options = {}) {
  const std::string path = WriteFile(text);
  const std::string what = MessageOf([&] { ReadCsvRecord(path, options); });
  ExpectContains(what, {FileName(path) + ":" + std::to_string(line) + ":"});
  ExpectContains(what, parts);
}

TEST(ReadCsvRecord, ReadsMetadataHeaderUnitsAndConvertsToSi) {
  const std::string path = WriteFile(
      "# aircraft: HFB-320\n"
      "# flight:  12 : second run \n"
      "time [s],alpha [deg],q (deg/s),V [kt],h-ft,vt-fps,delta_e\n"
      "0,1.5,-2,100,1000,200,0.25\n"
      "0.1,3,4,110,1010,201,0.5\n"
      "0.2,-90,0,120,1020,202,0.75\n");
  const Record r = ReadCsvRecord(path);
  EXPECT_EQ(r.source(), path);
  EXPECT_EQ(r.metadata().at("aircraft"), "HFB-320");
  EXPECT_EQ(r.metadata().at("flight"), "12 : second run");
  ASSERT_EQ(r.num_samples(), 3);
  EXPECT_EQ(r.time_s()[2], 0.2);
  ASSERT_EQ(r.channels().size(), 6u);  // time is the axis, not a channel
  EXPECT_FALSE(r.HasChannel("time"));
  EXPECT_EQ(r.channels()[0].name, "alpha");
  EXPECT_EQ(r.channel("alpha").source_unit, "deg");
  EXPECT_EQ(r.channel("alpha").si_unit, "rad");
  EXPECT_DOUBLE_EQ(r.values("alpha")[0], 1.5 * kDeg);
  EXPECT_DOUBLE_EQ(r.values("alpha")[2], -90.0 * kDeg);
  EXPECT_EQ(r.channel("q").si_unit, "rad/s");
  EXPECT_DOUBLE_EQ(r.values("q")[1], 4.0 * kDeg);
  EXPECT_DOUBLE_EQ(r.values("V")[0], 100.0 * 1852.0 / 3600.0);
  EXPECT_DOUBLE_EQ(r.values("h")[2], 1020.0 * 0.3048);
  EXPECT_EQ(r.channel("vt").si_unit, "m/s");
  EXPECT_DOUBLE_EQ(r.values("vt")[1], 201.0 * 0.3048);
  EXPECT_EQ(r.channel("delta_e").si_unit, "1");
  EXPECT_EQ(r.values("delta_e")[2], 0.75);
}

TEST(ReadCsvRecord, AcceptsJsbsimTimeCrlfSeparatorsCommentsAndBlankLines) {
  CsvReadOptions options;
  options.separator = ';';
  const std::string path = WriteFile(
      "Time;alpha-rad;q-rad_sec\r\n"
      "0.0;+0.1;1e-3\r\n"
      "\r\n"
      "# a comment between rows\r\n"
      "0.5; 0.2 ;2E-3\r\n"
      "1.0;0.3;1e-320\r\n");
  const Record r = ReadCsvRecord(path, options);
  ASSERT_EQ(r.num_samples(), 3);
  EXPECT_EQ(r.time_s()[1], 0.5);
  EXPECT_EQ(r.values("alpha")[0], 0.1);
  EXPECT_EQ(r.values("alpha")[1], 0.2);
  EXPECT_EQ(r.values("q")[1], 2e-3);
  EXPECT_EQ(r.values("q")[2], 1e-320);  // subnormal, kept
  EXPECT_EQ(r.channel("q").si_unit, "rad/s");
}

TEST(ReadCsvRecord, ConvertsTheTimeUnit) {
  const Record r = ReadCsvRecord(WriteFile("t [ms],x\n0,1\n20,2\n40,3\n"), [] {
    CsvReadOptions o;
    o.time_channel = "t";
    return o;
  }());
  EXPECT_DOUBLE_EQ(r.sample_time_s(), 0.02);
}

TEST(ReadCsvRecord, MissingTimeChannelListsTheChannels) {
  ExpectError("# a: b\nt [s],alpha [deg]\n0,1\n", 2, {"'time'", "'t'", "'alpha'"});
}

TEST(ReadCsvRecord, TimeChannelNeedsATimeUnit) {
  ExpectError("time [deg],alpha\n0,1\n", 1, {"channel 'time'", "'deg'"});
}

TEST(ReadCsvRecord, UnknownUnitNamesTheChannel) {
  ExpectError("# source: test\ntime [s],range [furlong]\n0,1\n", 2,
              {"channel 'range'", "unknown unit 'furlong'"});
}

TEST(ReadCsvRecord, DuplicateChannelNamesBothFields) {
  ExpectError("time,q [deg/s],q [rad/s]\n0,1,2\n", 1, {"'q'", "twice", "2", "3"});
}

TEST(ReadCsvRecord, EmptyHeaderFieldIsRefused) {
  ExpectError("time,alpha,,q\n0,1,2,3\n", 1, {"header field 3", "empty"});
}

TEST(ReadCsvRecord, ShortRowNamesTheMissingChannel) {
  ExpectError("time,alpha [deg],q [deg/s]\n0,1,2\n0.1,1\n0.2,1,2\n", 3,
              {"2 fields", "3 channels", "channel 'q'"});
}

TEST(ReadCsvRecord, LongRowIsRefused) {
  ExpectError("time,alpha [deg]\n0,1\n0.1,1,7\n", 3, {"3 fields", "2 channels", "field 3"});
}

TEST(ReadCsvRecord, EmptyFieldNamesTheChannel) {
  ExpectError("time,alpha [deg],q\n0,1,2\n0.1,,2\n", 3, {"channel 'alpha'", "empty"});
}

TEST(ReadCsvRecord, NonNumericFieldNamesTheChannel) {
  ExpectError("time,alpha [deg],q\n0,1,2\n0.1,1,2x\n", 3, {"channel 'q'", "'2x'", "not a number"});
}

TEST(ReadCsvRecord, NanFieldNamesTheChannel) {
  ExpectError("time,alpha [deg],q\n0,1,2\n0.1,nan,2\n", 3, {"channel 'alpha'", "NaN"});
}

TEST(ReadCsvRecord, MissingValuesAreReadAsNanOnlyWhenAllowed) {
  const std::string text = "time,alpha [deg],q\n0,1,2\n0.1,nan,\n0.2,NaN,3\n";
  ExpectError(text, 3, {"channel 'alpha'", "NaN", "allow_missing_values"});
  ExpectError("time,alpha [deg],q\n0,1,2\n0.1,1,\n", 3,
              {"channel 'q'", "empty", "missing_samples = \"delete\""});
  CsvReadOptions o;
  o.allow_missing_values = true;
  const Record r = ReadCsvRecord(WriteFile(text), o);
  ASSERT_EQ(r.num_samples(), 3);
  EXPECT_DOUBLE_EQ(r.values("alpha")[0], kDeg);
  EXPECT_TRUE(std::isnan(r.values("alpha")[1]));
  EXPECT_TRUE(std::isnan(r.values("alpha")[2]));
  EXPECT_TRUE(std::isnan(r.values("q")[1]));
  EXPECT_EQ(r.values("q")[2], 3.0);
  // Infinity is not a missing sample, and the time may not miss.
  ExpectError("time,alpha [deg],q\n0,1,2\n0.1,inf,2\n", 3, {"channel 'alpha'", "infinite"}, o);
  ExpectError("time,alpha [deg],q\n0,1,2\n,1,2\n0.2,1,2\n", 3,
              {"channel 'time' (field 1)", "the time is missing"}, o);
  ExpectError("alpha [deg],t [s]\n1,0\n2,nan\n", 3,
              {"channel 't' (field 2)", "the time is missing"}, [] {
                CsvReadOptions t;
                t.time_channel = "t";
                t.allow_missing_values = true;
                return t;
              }());
}

TEST(ReadCsvRecord, InfiniteFieldNamesTheChannel) {
  ExpectError("time,alpha [deg],q\n0,1,2\n0.1,1,-inf\n", 3, {"channel 'q'", "infinite"});
  ExpectError("time,alpha [deg],q\n0,1,2\n0.1,1e999,1\n", 3, {"channel 'alpha'", "infinite"});
}

TEST(ReadCsvRecord, NonIncreasingTimeNamesTheLine) {
  ExpectError("# m: 1\ntime,x\n0,1\n0.1,1\n# note\n0.1,1\n", 6,
              {"channel 'time'", "not increasing"});
}

TEST(ReadCsvRecord, StepOutsideTheToleranceNamesTheLine) {
  ExpectError("time,x\n0,1\n0.1,1\n0.2,1\n0.31,1\n0.41,1\n0.51,1\n", 5,
              {"channel 'time'", "relative_step_tolerance"});
}

TEST(ReadCsvRecord, TimeJumpIsRefusedAndReadCsvSegmentsSplitsIt) {
  const std::string text = "time,x\n0,1\n0.1,2\n0.2,3\n5.0,4\n5.1,5\n5.2,6\n5.3,7\n";
  ExpectError(text, 5, {"channel 'time'", "jumps", "ReadCsvSegments"});
  const std::vector<Record> segments = ReadCsvSegments(WriteFile(text));
  ASSERT_EQ(segments.size(), 2u);
  EXPECT_EQ(segments[0].num_samples(), 3);
  EXPECT_EQ(segments[1].num_samples(), 4);
  EXPECT_EQ(segments[1].values("x")[0], 4.0);
  EXPECT_EQ(ReadCsvSegments(WriteFile("time,x\n0,1\n1,2\n")).size(), 1u);
}

TEST(ReadCsvRecord, FileWithoutHeaderOrRowsIsRefused) {
  {
    const std::string path = WriteFile("# only: metadata\n\n");
    ExpectContains(MessageOf([&] { ReadCsvRecord(path); }), {FileName(path), "no header"});
  }
  ExpectError("time,x\n# nothing\n", 1, {"no data rows"});
}

// Notepad and Excel on Windows start a UTF-8 file with a byte-order mark; the time
// channel was "\ufefftime" and the record had no time channel.
TEST(ReadCsvRecord, ByteOrderMarkIsSkipped) {
  const Record r = ReadCsvRecord(WriteFile("\xEF\xBB\xBFtime [s],alpha [deg]\n0,1\n0.1,2\n"));
  ASSERT_EQ(r.num_samples(), 2);
  ASSERT_EQ(r.channels().size(), 1u);
  EXPECT_EQ(r.channels()[0].name, "alpha");
  EXPECT_EQ(r.time_s()[1], 0.1);
  const Record with_metadata =
      ReadCsvRecord(WriteFile("\xEF\xBB\xBF# aircraft: HFB-320\ntime,alpha\n0,1\n0.1,2\n"));
  EXPECT_EQ(with_metadata.metadata().at("aircraft"), "HFB-320");
}

// A file in another separator than the one declared: its header is one field. It was
// "no time channel 'time' in the header (channels: 'time;alpha;q')", or for rows with
// decimal commas "row has 3 fields but the header (line 1) names 1 channels".
TEST(ReadCsvRecord, UndeclaredSeparatorIsSuggested) {
  ExpectError(
      "time;alpha;q\n0;1;2\n", 1,
      {"the header is one field when split at ','", "it holds ';'", "set separator = \";\""});
  ExpectError("time [s]\talpha [deg]\n0\t1\n", 1, {"it holds tab", "set separator = \"\\t\""});
  CsvReadOptions semicolon;
  semicolon.separator = ';';
  ExpectError("time,alpha\n0,1\n", 1, {"split at ';'", "it holds ','", "separator = \",\""},
              semicolon);
  ExpectError("time;alpha\n0;1\n0.1,2\n", 3, {"the row is one field", "it holds ','"}, semicolon);
  // A one-channel file without another separator is not second-guessed.
  EXPECT_NO_THROW(ReadCsvRecord(WriteFile("time\n0\n0.1\n")));
}

TEST(ReadCsvRecord, MissingFileIsAnInputError) {
  const std::string path = ::testing::TempDir() + "csv_reader_test_does_not_exist.csv";
  ExpectContains(MessageOf([&] { ReadCsvRecord(path); }), {path, "cannot open"});
}

TEST(ReadCsvRecord, MissingChannelIsReportedByTheRecord) {
  const Record r = ReadCsvRecord(WriteFile("time,alpha [deg],q\n0,1,2\n"));
  ExpectContains(MessageOf([&] { r.values("beta"); }), {"'beta'", "'alpha'", "'q'"});
}

}  // namespace
}  // namespace mlid
