// SPDX-License-Identifier: Apache-2.0
#include "mlid/io/ascii_reader.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "mlid/error.h"

namespace mlid {
namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;

std::string DataPath(const std::string& relative) {
  return std::string(MLID_SHARED_DATA_DIR) + "/" + relative;
}

// Fails (MLID_REQUIRE_REFERENCE_DATA) or skips when a reference file is missing.
#define REQUIRE_REFERENCE_FILE(path)                                                \
  do {                                                                              \
    if (!std::filesystem::exists(path)) {                                           \
      if (MLID_REQUIRE_REFERENCE_DATA) FAIL() << "missing reference data " << path; \
      GTEST_SKIP() << "reference data not found: " << path;                         \
    }                                                                               \
  } while (0)

std::string WriteFile(const std::string& text) {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const std::string path = ::testing::TempDir() + "ascii_reader_test_" + info->name() + ".asc";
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

AsciiReadOptions ThreeColumns() {
  AsciiReadOptions o;
  o.columns = {{2, "alpha", "deg"}, {3, "q", "rad/s"}};
  return o;
}

void ExpectError(const std::string& text, int line, const std::vector<std::string>& parts,
                 const AsciiReadOptions& options = ThreeColumns()) {
  const std::string path = WriteFile(text);
  const std::string what = MessageOf([&] { ReadAsciiRecord(path, options); });
  ExpectContains(what, {FileName(path) + ":" + std::to_string(line) + ":"});
  ExpectContains(what, parts);
}

TEST(ReadAsciiRecord, ReadsHfb320FirstAndLastRows) {
  const std::string path = DataPath("fvsysid-flt_data/hfb320_1_10.asc");
  REQUIRE_REFERENCE_FILE(path);
  AsciiReadOptions o;
  o.columns = {{2, "delta_e", "rad"}, {4, "thrust", "N"}, {5, "V", "m/s"},
               {6, "alpha", "rad"},   {8, "q", "rad/s"},  {20, "delta_r", "rad"}};
  const Record r = ReadAsciiRecord(path, o);
  ASSERT_EQ(r.num_samples(), 601);
  EXPECT_NEAR(r.sample_time_s(), 0.1, 1e-6);
  // Row 1:   0.00000 -0.00799120 4467.594 11548.70 106.0321 0.1117975 0.1054090 -0.00344005 ...
  //          ... -0.01637254 (column 20)
  EXPECT_EQ(r.time_s()[0], 0.0);
  EXPECT_EQ(r.values("delta_e")[0], -0.00799120);
  EXPECT_EQ(r.values("thrust")[0], 11548.70);
  EXPECT_EQ(r.values("V")[0], 106.0321);
  EXPECT_EQ(r.values("alpha")[0], 0.1117975);
  EXPECT_EQ(r.values("q")[0], -0.00344005);
  EXPECT_EQ(r.values("delta_r")[0], -0.01637254);
  // Row 601: 60.00002 -0.00724842 4314.490 11603.15 104.6197 0.1087376 0.1647474 -0.00412894 ...
  //          ... -0.01602476 (column 20)
  EXPECT_EQ(r.time_s()[600], 60.00002);
  EXPECT_EQ(r.values("delta_e")[600], -0.00724842);
  EXPECT_EQ(r.values("thrust")[600], 11603.15);
  EXPECT_EQ(r.values("V")[600], 104.6197);
  EXPECT_EQ(r.values("alpha")[600], 0.1087376);
  EXPECT_EQ(r.values("q")[600], -0.00412894);
  EXPECT_EQ(r.values("delta_r")[600], -0.01602476);
  EXPECT_EQ(r.channel("V").si_unit, "m/s");

  // 20 columns: a 21st does not exist.
  o.columns.push_back({21, "ghost", ""});
  ExpectContains(MessageOf([&] { ReadAsciiRecord(path, o); }),
                 {"hfb320_1_10.asc:1:", "column 21 ('ghost')", "20 columns"});
}

TEST(ReadAsciiRecord, ConvertsAttasAlphaFromDegToRad) {
  const std::string path = DataPath("fvsysid-flt_data/from_mat_ascii/fAttasElv1.asc");
  REQUIRE_REFERENCE_FILE(path);
  AsciiReadOptions o;
  o.columns = {{13, "alpha", "deg"}, {8, "q", "deg/s"}, {22, "delta_e", "deg"}};
  const Record r = ReadAsciiRecord(path, o);
  ASSERT_EQ(r.num_samples(), 626);
  EXPECT_NEAR(r.sample_time_s(), 0.04, 1e-15);
  EXPECT_EQ(r.channel("alpha").si_unit, "rad");
  // Row 1: column 13 is 2.2275369999999999 deg, column 8 -0.15517 deg/s.
  EXPECT_DOUBLE_EQ(r.values("alpha")[0], 2.2275369999999999 * kDeg);
  EXPECT_DOUBLE_EQ(r.values("q")[0], -0.15517 * kDeg);
  EXPECT_DOUBLE_EQ(r.values("delta_e")[0], 2.2560259999999999 * kDeg);
  // Row 626: 2.30091 deg, 0.17043 deg/s.
  EXPECT_DOUBLE_EQ(r.values("alpha")[625], 2.30091 * kDeg);
  EXPECT_DOUBLE_EQ(r.values("q")[625], 0.17043 * kDeg);
}

TEST(ReadAsciiSegments, SplitsTheJoinedAttasAileronRudderRecord) {
  const std::string path = DataPath("fvsysid-flt_data/from_mat_ascii/fAttasAilRud1.asc");
  REQUIRE_REFERENCE_FILE(path);
  AsciiReadOptions o;
  o.columns = {{7, "p", "deg/s"}, {9, "r", "deg/s"}, {28, "delta_a_left", "deg"}};
  // One read refuses the 30.08 s jump between rows 751 and 752 ...
  ExpectContains(MessageOf([&] { ReadAsciiRecord(path, o); }),
                 {"fAttasAilRud1.asc:752:", "column 1 (time)", "jumps by 30.08 s"});
  ExpectContains(MessageOf([&] { ReadAsciiSegments(path, o); }), {"fAttasAilRud1.asc:752:"});
  // ... the split one gives the two manoeuvres.
  o.split_at_time_jumps = true;
  const std::vector<Record> segments = ReadAsciiSegments(path, o);
  ASSERT_EQ(segments.size(), 2u);
  EXPECT_EQ(segments[0].num_samples(), 751);
  EXPECT_EQ(segments[1].num_samples(), 751);
  EXPECT_EQ(segments[0].time_s()[0], 50.079999999999998);
  EXPECT_EQ(segments[0].time_s()[750], 80.079999999999998);
  EXPECT_EQ(segments[1].time_s()[0], 110.16);
  EXPECT_EQ(segments[1].time_s()[750], 140.16);
  EXPECT_EQ(segments[1].source(), path + "#2");
  EXPECT_NEAR(segments[1].sample_time_s(), 0.04, 1e-12);
}

TEST(ReadAsciiSegments, RegeneratedAttasTimeAxisIsOneSegment) {
  const std::string path = DataPath("fvsysid-flt_data/fAttasAilRud1.asc");
  REQUIRE_REFERENCE_FILE(path);
  AsciiReadOptions o;
  o.columns = {{7, "p", "deg/s"}};
  o.split_at_time_jumps = true;
  const std::vector<Record> segments = ReadAsciiSegments(path, o);
  ASSERT_EQ(segments.size(), 1u);
  EXPECT_EQ(segments[0].num_samples(), 1502);
  EXPECT_EQ(segments[0].time_s()[1501], 60.04);
}

TEST(ReadAsciiRecord, SkipsHeaderLinesCommentsAndBlankLinesKeepingLineNumbers) {
  AsciiReadOptions o = ThreeColumns();
  o.skip_lines = 2;
  const std::string path = WriteFile(
      "T ALPHA Q\n"
      "s deg rad/s\n"
      "# comment\n"
      "0.0  90  0.5\n"
      "\n"
      "% matlab comment\n"
      "\t0.1\t-45\t1e-2\r\n"
      "0.2 0 -1 \n");
  const Record r = ReadAsciiRecord(path, o);
  ASSERT_EQ(r.num_samples(), 3);
  EXPECT_DOUBLE_EQ(r.values("alpha")[0], 90 * kDeg);
  EXPECT_DOUBLE_EQ(r.values("alpha")[1], -45 * kDeg);
  EXPECT_EQ(r.values("q")[1], 1e-2);
  EXPECT_EQ(r.values("q")[2], -1.0);
  o.skip_lines = 0;
  ExpectContains(MessageOf([&] { ReadAsciiRecord(path, o); }),
                 {FileName(path) + ":1:", "column 1 (time)", "'T'", "not a number"});
}

TEST(ReadAsciiRecord, RowOfDifferentLengthNamesTheLineAndColumn) {
  ExpectError("0 1 2\n0.1 1 2\n0.2 1\n", 3, {"2 columns", "line 1", "column 3", "'q'"});
  ExpectError("0 1 2\n0.1 1 2 3\n", 2, {"4 columns", "column 4 is extra"});
}

TEST(ReadAsciiRecord, MissingValuesAreReadAsNanOnlyWhenAllowed) {
  const std::string text = "0 1 2\n0.1 NaN 2\n0.2 1 nan\n";
  ExpectError(text, 2, {"column 2 ('alpha')", "NaN", "allow_missing_values"});
  AsciiReadOptions o = ThreeColumns();
  o.allow_missing_values = true;
  const Record r = ReadAsciiRecord(WriteFile(text), o);
  ASSERT_EQ(r.num_samples(), 3);
  EXPECT_TRUE(std::isnan(r.values("alpha")[1]));
  EXPECT_TRUE(std::isnan(r.values("q")[2]));
  EXPECT_EQ(r.values("q")[1], 2.0);
  ExpectError("0 1 2\nnan 1 2\n", 2, {"column 1 (time)", "NaN"}, o);
  ExpectError("0 1 2\n0.1 1 -inf\n", 2, {"column 3 ('q')", "infinite"}, o);
}

TEST(ReadAsciiRecord, ColumnBeyondTheRowNamesTheChannel) {
  AsciiReadOptions o = ThreeColumns();
  o.columns.push_back({5, "beta", "deg"});
  ExpectError("# c\n0 1 2\n", 2, {"column 5 ('beta')", "3 columns"}, o);
}

TEST(ReadAsciiRecord, NonNumericNanAndInfiniteValuesNameTheColumn) {
  ExpectError("0 1 2\n0.1 one 2\n", 2, {"column 2 ('alpha')", "'one'", "not a number"});
  ExpectError("0 1 2\n0.1 1 NaN\n", 2, {"column 3 ('q')", "NaN"});
  ExpectError("0 1 2\n0.1 inf 2\n", 2, {"column 2 ('alpha')", "infinite"});
  ExpectError("0 1 2\n0.1 1 2,5\n", 2, {"column 3 ('q')", "'2,5'"});
}

TEST(ReadAsciiRecord, UnmappedColumnsAreNotParsed) {
  AsciiReadOptions o;
  o.columns = {{2, "alpha", "rad"}};
  const Record r = ReadAsciiRecord(WriteFile("0 1 text\n1 2 more\n"), o);
  EXPECT_EQ(r.values("alpha")[1], 2.0);
}

TEST(ReadAsciiRecord, TimeAxisFaultsNameTheLine) {
  ExpectError("0 1 2\n0.1 1 2\n% c\n0.1 1 2\n", 4, {"column 1 (time)", "not increasing"});
  ExpectError("0 1 2\n0.1 1 2\n0.2 1 2\n0.31 1 2\n0.41 1 2\n", 4,
              {"column 1 (time)", "relative_step_tolerance"});
  ExpectError("0 1 2\n0.1 1 2\n0.2 1 2\n3.0 1 2\n3.1 1 2\n", 4, {"column 1 (time)", "jumps"});
}

TEST(ReadAsciiRecord, BadColumnMapsAreRefused) {
  const std::string path = WriteFile("0 1 2\n0.1 1 2\n");
  AsciiReadOptions o = ThreeColumns();
  o.columns[1].unit = "furlong";
  ExpectContains(MessageOf([&] { ReadAsciiRecord(path, o); }),
                 {FileName(path), "column 3 ('q')", "unknown unit 'furlong'"});
  o = ThreeColumns();
  o.columns[1].name = "alpha";
  ExpectContains(MessageOf([&] { ReadAsciiRecord(path, o); }), {"'alpha'", "twice"});
  o = ThreeColumns();
  o.columns[0].column = 0;
  ExpectContains(MessageOf([&] { ReadAsciiRecord(path, o); }), {"'alpha'", "column 0"});
  o = ThreeColumns();
  o.time_column = 0;
  ExpectContains(MessageOf([&] { ReadAsciiRecord(path, o); }), {"time_column"});
  o = ThreeColumns();
  o.time_unit = "deg";
  ExpectContains(MessageOf([&] { ReadAsciiRecord(path, o); }), {"column 1 (time)", "'deg'"});
}

TEST(ReadAsciiRecord, ByteOrderMarkIsSkipped) {
  const Record r = ReadAsciiRecord(WriteFile("\xEF\xBB\xBF"
                                             "0 1 2\n0.1 1 2\n"),
                                   ThreeColumns());
  ASSERT_EQ(r.num_samples(), 2);
  EXPECT_EQ(r.time_s()[0], 0.0);
}

// A ';' or ',' separated file reads as one column: say so instead of "column 2 does not
// exist: the row has only 1 columns".
TEST(ReadAsciiRecord, CommaOrSemicolonSeparatedFileIsRecognised) {
  ExpectError(
      "0;1;2\n0.1;1;2\n", 1,
      {"the row has only 1 columns", "it holds ';'", "format = \"csv\"", "separator = \";\""});
  AsciiReadOptions time_only;
  ExpectError("0,1\n0.1,2\n", 1, {"'0,1' is not a number", "it holds ','"}, time_only);
}

TEST(ReadAsciiRecord, EmptyAndMissingFilesAreInputErrors) {
  const std::string path = WriteFile("# nothing\n\n");
  ExpectContains(MessageOf([&] { ReadAsciiRecord(path, ThreeColumns()); }),
                 {FileName(path), "no data rows"});
  const std::string missing = ::testing::TempDir() + "ascii_reader_test_missing.asc";
  ExpectContains(MessageOf([&] { ReadAsciiRecord(missing, ThreeColumns()); }),
                 {missing, "cannot open"});
}

}  // namespace
}  // namespace mlid
