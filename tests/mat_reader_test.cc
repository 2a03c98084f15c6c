// SPDX-License-Identifier: Apache-2.0
#include "mlid/io/mat_reader.h"

#include <gtest/gtest.h>
#include <matio.h>
#include <zlib.h>

#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "io/mat_file.h"
#include "mlid/error.h"
#include "mlid/io/ascii_reader.h"

namespace mlid {
namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;

std::string DataPath(const std::string& relative) {
  return std::string(MLID_SHARED_DATA_DIR) + "/" + relative;
}

#define REQUIRE_REFERENCE_FILE(path)                                                \
  do {                                                                              \
    if (!std::filesystem::exists(path)) {                                           \
      if (MLID_REQUIRE_REFERENCE_DATA) FAIL() << "missing reference data " << path; \
      GTEST_SKIP() << "reference data not found: " << path;                         \
    }                                                                               \
  } while (0)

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

// A minimal MAT v5 writer (little endian, uncompressed), independent of matio, so
// that the tests build files with known contents and known faults.
struct MatVariable {
  std::string name;
  int rows = 0;
  int cols = 0;
  std::vector<double> column_major;  // numeric (double) variables
  std::string text;                  // char variables (one row) when non-empty
};

void Append(std::string* out, const void* data, size_t size) {
  out->append(static_cast<const char*>(data), size);
}
void AppendU32(std::string* out, uint32_t v) { Append(out, &v, 4); }
void Pad8(std::string* out) { out->append((8 - out->size() % 8) % 8, '\0'); }
void AppendElement(std::string* out, uint32_t type, const void* data, uint32_t size) {
  AppendU32(out, type);
  AppendU32(out, size);
  Append(out, data, size);
  Pad8(out);
}

// The 128-byte header of a v5 file.
std::string Mat5Header() {
  std::string file(116, ' ');
  std::memcpy(&file[0], "MATLAB 5.0 MAT-file, written by mlid tests", 42);
  file.append(8, '\0');
  const uint16_t version = 0x0100;
  Append(&file, &version, 2);
  return file + "IM";
}

void WriteMat5(const std::string& path, const std::vector<MatVariable>& variables) {
  std::string file = Mat5Header();
  for (const MatVariable& v : variables) {
    std::string body;
    const bool is_char = !v.text.empty();
    const uint32_t flags[2] = {is_char ? 4u : 6u, 0u};  // mxCHAR_CLASS, mxDOUBLE_CLASS
    AppendElement(&body, 6, flags, 8);                  // miUINT32
    const int32_t dims[2] = {v.rows, v.cols};
    AppendElement(&body, 5, dims, 8);                                              // miINT32
    AppendElement(&body, 1, v.name.data(), static_cast<uint32_t>(v.name.size()));  // miINT8
    if (is_char) {
      std::vector<uint16_t> chars(v.text.begin(), v.text.end());
      AppendElement(&body, 4, chars.data(), static_cast<uint32_t>(2 * chars.size()));  // miUINT16
    } else {
      AppendElement(&body, 9, v.column_major.data(),
                    static_cast<uint32_t>(8 * v.column_major.size()));  // miDOUBLE
    }
    AppendU32(&file, 14);  // miMATRIX
    AppendU32(&file, static_cast<uint32_t>(body.size()));
    file += body;
  }
  std::ofstream(path, std::ios::binary) << file;
}

std::string TempPath(const std::string& suffix) {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  return ::testing::TempDir() + "mat_reader_test_" + info->name() + suffix;
}

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

// t = 0, 0.1, 0.2, 0.3; x = 10, 11, 12, 13; alpha = 0, 90, 180, 270 deg.
MatVariable SmallMatrix(const std::string& name = "flight") {
  return {name, 4, 3, {0, 0.1, 0.2, 0.3, 10, 11, 12, 13, 0, 90, 180, 270}, ""};
}

TEST(ReadMatRecord, ReadsColumnsOfAHandWrittenV5Matrix) {
  const std::string path = TempPath(".mat");
  WriteMat5(path, {SmallMatrix()});
  MatReadOptions o;
  o.columns = {{3, "alpha", "deg"}, {2, "x", ""}};
  const Record r = ReadMatRecord(path, o);  // the only matrix is found by itself
  EXPECT_EQ(r.source(), path + ":flight");
  ASSERT_EQ(r.num_samples(), 4);
  EXPECT_EQ(r.time_s()[3], 0.3);
  EXPECT_EQ(r.channels()[0].name, "alpha");
  EXPECT_EQ(r.values("x")[2], 12.0);
  EXPECT_DOUBLE_EQ(r.values("alpha")[1], 90 * kDeg);
  EXPECT_EQ(r.channel("alpha").si_unit, "rad");
  EXPECT_EQ(r.channel("alpha").source_unit, "deg");
}

TEST(ReadMatRecord, ReadsFattasElv1IdenticalToItsLosslessAsciiCopy) {
  const std::string mat = DataPath("fvsysid-flt_data/fAttasElv1.mat");
  const std::string asc = DataPath("fvsysid-flt_data/from_mat_ascii/fAttasElv1.asc");
  REQUIRE_REFERENCE_FILE(mat);
  REQUIRE_REFERENCE_FILE(asc);
  MatReadOptions mo;
  mo.variable = "fAttasElv1";
  AsciiReadOptions ao;
  for (int c = 1; c <= 45; ++c) {
    mo.columns.push_back({c, "c" + std::to_string(c), ""});
    ao.columns.push_back({c, "c" + std::to_string(c), ""});
  }
  const Record from_mat = ReadMatRecord(mat, mo);
  const Record from_asc = ReadAsciiRecord(asc, ao);
  EXPECT_EQ(from_mat.source(), mat + ":fAttasElv1");
  ASSERT_EQ(from_mat.num_samples(), 626);
  ASSERT_EQ(from_asc.num_samples(), 626);
  EXPECT_NEAR(from_mat.sample_time_s(), 0.04, 1e-15);
  int differences = 0;
  for (int k = 0; k < 626; ++k) {
    differences += from_mat.time_s()[k] != from_asc.time_s()[k];
    for (int c = 1; c <= 45; ++c) {
      const std::string name = "c" + std::to_string(c);
      if (from_mat.values(name)[k] != from_asc.values(name)[k]) {
        if (++differences <= 5) {
          ADD_FAILURE() << "row " << k + 1 << " column " << c << ": mat "
                        << from_mat.values(name)[k] << " asc " << from_asc.values(name)[k];
        }
      }
    }
  }
  EXPECT_EQ(differences, 0);

  // The variable is also found without its name: it is the file's only matrix.
  mo.variable.clear();
  EXPECT_EQ(ReadMatRecord(mat, mo).values("c13")[625], from_asc.values("c13")[625]);
}

TEST(ReadMatRecord, ConvertsFattasElv1AlphaFromDegToRad) {
  const std::string mat = DataPath("fvsysid-flt_data/fAttasElv1.mat");
  REQUIRE_REFERENCE_FILE(mat);
  MatReadOptions o;
  o.variable = "fAttasElv1";
  o.columns = {{13, "alpha", "deg"}, {8, "q", "deg/s"}};
  const Record r = ReadMatRecord(mat, o);
  // Row 1 of the lossless copy: alpha 2.2275369999999999 deg, q -0.15517 deg/s;
  // row 626: 2.30091 deg, 0.17043 deg/s.
  EXPECT_DOUBLE_EQ(r.values("alpha")[0], 2.2275369999999999 * kDeg);
  EXPECT_DOUBLE_EQ(r.values("q")[0], -0.15517 * kDeg);
  EXPECT_DOUBLE_EQ(r.values("alpha")[625], 2.30091 * kDeg);
  EXPECT_DOUBLE_EQ(r.values("q")[625], 0.17043 * kDeg);
  EXPECT_EQ(r.channel("q").si_unit, "rad/s");
}

TEST(ReadMatSegments, SplitsFattasAilRud1IntoItsTwoManoeuvres) {
  const std::string mat = DataPath("fvsysid-flt_data/fAttasAilRud1.mat");
  REQUIRE_REFERENCE_FILE(mat);
  MatReadOptions o;
  o.variable = "fAttasAilRud1";
  o.columns = {{7, "p", "deg/s"}, {30, "delta_r", "deg"}};
  ExpectContains(
      MessageOf([&] { ReadMatRecord(mat, o); }),
      {"fAttasAilRud1.mat:fAttasAilRud1", "row 752", "column 1 (time)", "jumps by 30.08 s"});
  o.split_at_time_jumps = true;
  ExpectContains(MessageOf([&] { ReadMatRecord(mat, o); }), {"row 752", "jumps"});
  const std::vector<Record> segments = ReadMatSegments(mat, o);
  ASSERT_EQ(segments.size(), 2u);
  EXPECT_EQ(segments[0].num_samples(), 751);
  EXPECT_EQ(segments[1].num_samples(), 751);
  EXPECT_EQ(segments[1].time_s()[0], 110.16);
  EXPECT_EQ(segments[0].source(), mat + ":fAttasAilRud1#1");
}

// The book's own ASCII copy of this record (FVSysID flt_data/fAttasAilRud1.asc) holds the
// two manoeuvres on one regenerated axis, 1502 samples of 0.04 s from t = 0: joining the
// .mat file's pieces gives the same samples on an axis of the same step.
TEST(JoinOnRegeneratedTimeAxis, FattasAilRud1IsTheBooksOneSegmentRecord) {
  const std::string mat = DataPath("fvsysid-flt_data/fAttasAilRud1.mat");
  const std::string asc = DataPath("fvsysid-flt_data/fAttasAilRud1.asc");
  REQUIRE_REFERENCE_FILE(mat);
  REQUIRE_REFERENCE_FILE(asc);
  MatReadOptions o;
  o.variable = "fAttasAilRud1";
  o.columns = {{7, "p", "deg/s"}, {30, "delta_r", "deg"}};
  o.split_at_time_jumps = true;
  const Record joined = JoinOnRegeneratedTimeAxis(ReadMatSegments(mat, o), "fAttasAilRud1");
  AsciiReadOptions a;
  a.columns = {{7, "p", "deg/s"}, {30, "delta_r", "deg"}};
  const Record book = ReadAsciiRecord(asc, a);
  ASSERT_EQ(joined.num_samples(), book.num_samples());
  EXPECT_EQ(joined.time_s()[0], 50.08);
  EXPECT_NEAR(joined.sample_time_s(), book.sample_time_s(), 1e-12);
  for (const char* name : {"p", "delta_r"}) {
    // The ASCII copy prints 5 to 6 significant digits.
    EXPECT_LT((joined.values(name) - book.values(name)).cwiseAbs().maxCoeff(),
              1e-5 * book.values(name).cwiseAbs().maxCoeff())
        << name;
  }
  EXPECT_NE(joined.metadata().at("time_axis").find("t = 80.08 s to 110.16 s"), std::string::npos)
      << joined.metadata().at("time_axis");
}

TEST(ReadMatRecord, TwinOtterFileNeedsTheVariableNamed) {
  const std::string mat = DataPath("sidpac-twin-otter/totter_f1_017_data.mat");
  REQUIRE_REFERENCE_FILE(mat);
  MatReadOptions o;
  o.columns = {{2, "x", ""}};
  ExpectContains(MessageOf([&] { ReadMatRecord(mat, o); }),
                 {"totter_f1_017_data.mat", "2 numeric matrices", "'fdata'", "'t'", "struct"});
  o.variable = "fdata";
  o.columns = {{91, "beyond", ""}};
  ExpectContains(MessageOf([&] { ReadMatRecord(mat, o); }),
                 {"totter_f1_017_data.mat:fdata", "column 91 ('beyond')", "90 columns"});
  o.variable = "t";
  o.columns = {};
  EXPECT_EQ(ReadMatRecord(mat, o).num_samples(), 1001);
  o.variable = "fds";
  ExpectContains(MessageOf([&] { ReadMatRecord(mat, o); }), {"'fds'", "struct", "not a real"});
}

TEST(ReadMatRecord, MissingVariableListsTheVariables) {
  const std::string path = TempPath(".mat");
  WriteMat5(path, {SmallMatrix("a"), SmallMatrix("b")});
  MatReadOptions o;
  o.variable = "c";
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {path, "'c'", "'a' (4x3 double)", "'b'"});
  o.variable.clear();
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }), {path, "2 numeric matrices"});
}

TEST(ReadMatRecord, NonNumericVariableIsRefused) {
  const std::string path = TempPath(".mat");
  WriteMat5(path, {SmallMatrix(), {"note", 1, 5, {}, "hello"}});
  MatReadOptions o;
  o.variable = "note";
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }), {path, "'note'", "char"});
}

TEST(ReadMatRecord, MissingValuesAreReadAsNanOnlyWhenAllowed) {
  const std::string path = TempPath(".mat");
  MatVariable v = SmallMatrix();
  v.column_major[6] = std::nan("");  // row 3 of column 2
  WriteMat5(path, {v});
  MatReadOptions o;
  o.columns = {{2, "x", ""}};
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {"row 3", "column 2 ('x')", "NaN", "allow_missing_values"});
  o.allow_missing_values = true;
  const Record r = ReadMatRecord(path, o);
  EXPECT_TRUE(std::isnan(r.values("x")[2]));
  EXPECT_EQ(r.values("x")[3], 13.0);
  // A missing time is refused all the same.
  v = SmallMatrix();
  v.column_major[1] = std::nan("");
  WriteMat5(path, {v});
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }), {"row 2", "column 1 (time)", "NaN"});
}

TEST(ReadMatRecord, ColumnOutOfRangeNamesTheChannel) {
  const std::string path = TempPath(".mat");
  WriteMat5(path, {SmallMatrix()});
  MatReadOptions o;
  o.columns = {{4, "beta", "deg"}};
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {path + ":flight", "column 4 ('beta')", "3 columns"});
  o.columns = {{0, "zero", ""}};
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }), {"column 0 ('zero')"});
  o.columns = {};
  o.time_column = 9;
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }), {"column 9 (time)"});
}

TEST(ReadMatRecord, NanAndInfiniteSamplesNameRowAndColumn) {
  const std::string path = TempPath(".mat");
  MatVariable v = SmallMatrix();
  v.column_major[6] = std::nan("");  // row 3 of column 2
  v.column_major[11] = -INFINITY;    // row 4 of column 3
  WriteMat5(path, {v});
  MatReadOptions o;
  o.columns = {{2, "x", ""}};
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {path + ":flight", "row 3", "column 2 ('x')", "NaN"});
  o.columns = {{3, "alpha", "deg"}};
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {"row 4", "column 3 ('alpha')", "infinite"});
}

TEST(ReadMatRecord, TimeAxisFaultsNameTheRow) {
  const std::string path = TempPath(".mat");
  MatVariable v = SmallMatrix();
  v.column_major[2] = 0.1;  // t = 0, 0.1, 0.1, 0.3
  WriteMat5(path, {v});
  ExpectContains(MessageOf([&] { ReadMatRecord(path, MatReadOptions()); }),
                 {path + ":flight", "row 3", "column 1 (time)", "not increasing"});
}

TEST(ReadMatRecord, UnknownUnitNamesTheColumn) {
  const std::string path = TempPath(".mat");
  WriteMat5(path, {SmallMatrix()});
  MatReadOptions o;
  o.columns = {{2, "x", "parsec"}};
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {path, "column 2 ('x')", "unknown unit 'parsec'"});
}

TEST(ReadMatRecord, NonMatAndMissingFilesAreInputErrors) {
  const std::string text = TempPath(".mat");
  std::ofstream(text) << "0 1 2\n0.1 1 2\n";
  ExpectContains(MessageOf([&] { ReadMatRecord(text, MatReadOptions()); }),
                 {text, "not a MATLAB file"});
  const std::string missing = TempPath("_missing.mat");
  ExpectContains(MessageOf([&] { ReadMatRecord(missing, MatReadOptions()); }),
                 {missing, "cannot open"});
}

// A v5 file of 448 bytes whose header declares about 3 GB (found by tests/fuzz/fuzz_mat):
// matio allocated it before reading, and the fuzzer ran out of memory.
TEST(ReadMatRecord, HeaderDeclaringMoreThanTheFileHoldsIsRefused) {
  const std::string path =
      std::string(MLID_SOURCE_DIR) + "/tests/fuzz/corpus/mat/oversized_header.mat";
  MatReadOptions options;
  options.columns = {{2, "alpha", "deg"}};
  // Its dimensions tag (0xffff0005) is a "small" element of 65535 bytes.
  ExpectContains(MessageOf([&] { ReadMatRecord(path, options); }),
                 {"oversized_header.mat: variable #1: the dimensions tag is a small element of "
                  "65535 bytes, at most 4 fit (at byte 152)",
                  "damaged"});
}

// Headers whose tags declare more than the file holds (found by tests/fuzz/fuzz_mat): matio
// allocated what they declare while listing the variables (Mat_VarReadNextInfo: 1 GB for
// the rank of a 438-byte v5 file, 544 MB for a name) or opening the file (a v4 name of 1.3 GB in 40
// bytes), and the fuzzer ran out of memory.
TEST(ReadMatRecord, TagsDeclaringMoreThanTheFileHoldsAreRefused) {
  const std::string corpus = std::string(MLID_SOURCE_DIR) + "/tests/fuzz/corpus/mat/";
  MatReadOptions options;
  options.columns = {{2, "alpha", "deg"}};
  ExpectContains(
      MessageOf([&] { ReadMatRecord(corpus + "oversized_dimensions_tag.mat", options); }),
      {"oversized_dimensions_tag.mat", "variable #1: the dimensions tag declares",
       "536870920 bytes where 128 remain", "damaged"});
  // A top-level matrix element that declares 0 bytes after one whose name tag is of type
  // 256: matio read the next variable's dimensions tag as its own and allocated 4 GB
  // (found by the CI's fuzz smoke run). The first variable's name tag is refused.
  ExpectContains(
      MessageOf([&] { ReadMatRecord(corpus + "empty_top_level_matrix.mat", options); }),
      {"empty_top_level_matrix.mat: variable #1: the name is an element of type 256, expected "
       "int8 (1) (at byte 168)",
       "damaged"});
  // And a whole first variable followed by a matrix element of 0 bytes.
  const std::string empty = TempPath("_empty.mat");
  std::ofstream(empty, std::ios::binary)
      << ReadFile(corpus + "hand_written_v5.mat") << std::string("\x0e\0\0\0\0\0\0\0", 8);
  ExpectContains(MessageOf([&] { ReadMatRecord(empty, options); }),
                 {empty, "variable #2 is a matrix element of 0 bytes", "at byte 288", "damaged"});
  // Dimensions of type miUINT16 (3 bytes), which MATLAB does not write.
  ExpectContains(
      MessageOf([&] { ReadMatRecord(corpus + "name_tag_after_uint16_dimensions.mat", options); }),
      {"name_tag_after_uint16_dimensions.mat",
       "variable #1: the dimensions are an element of type 4 and 3 bytes, expected int32 (5)",
       "damaged"});
  ExpectContains(MessageOf([&] { ReadMatRecord(corpus + "v4_oversized_name.mat", options); }),
                 {"v4_oversized_name.mat",
                  "matrix #1: the name length declares 1293955118 bytes where 20 "
                  "remain",
                  "damaged"});
}

// The miMATRIX element of a cell array (class 1) or struct (class 2) of rows x cols elements
// named `name`, holding `parts` (whole elements, tags included) after its header.
std::string Container(uint32_t class_type, int32_t rows, int32_t cols, const std::string& parts) {
  std::string body;
  const uint32_t flags[2] = {class_type, 0u};
  AppendElement(&body, 6, flags, 8);  // miUINT32
  const int32_t dims[2] = {rows, cols};
  AppendElement(&body, 5, dims, 8);  // miINT32
  AppendU32(&body, 0x00010001);      // the name "c", packed in its tag (miINT8)
  AppendU32(&body, 'c');
  if (class_type == 2) {
    AppendU32(&body, 0x00040005);  // field-name length 8, packed (miINT32)
    AppendU32(&body, 8);
    AppendElement(&body, 1, "a\0\0\0\0\0\0\0", 8);  // one field, "a" (miINT8)
  }
  body += parts;
  std::string element;
  AppendU32(&element, 14);  // miMATRIX
  AppendU32(&element, static_cast<uint32_t>(body.size()));
  return element + body;
}

void WriteMat5Elements(const std::string& path, const std::string& elements) {
  std::ofstream(path, std::ios::binary) << Mat5Header() << elements;
}

// A cell array and a struct of 10^10 elements in a few bytes: matio allocated a pointer for
// each (80 GB) before reading any; each element takes a tag of 8 bytes at least.
TEST(ReadMatRecord, CellsAndStructsDeclaringMoreThanTheFileHoldsAreRefused) {
  const std::string empty_parts(16, '\0');  // two empty elements (tags of 0 bytes)
  for (uint32_t class_type : {1u, 2u}) {
    const std::string path = TempPath("_" + std::to_string(class_type) + ".mat");
    WriteMat5Elements(path, Container(class_type, 100000, 100000, empty_parts));
    ExpectContains(MessageOf([&] { ReadMatRecord(path, MatReadOptions()); }),
                   {path, "variable #1: the ", class_type == 1 ? "cell array" : "struct",
                    " declares 10000000000 elements in 16 bytes", "damaged"});
  }
  // The contents of cells are never read: cells nested 1,000 deep are listed by the
  // header of the outer one, and refused as not numeric.
  std::string nested = Container(1, 1, 1, std::string(8, '\0'));
  for (int depth = 2; depth <= 1000; ++depth) nested = Container(1, 1, 1, nested);
  const std::string path = TempPath("_nested.mat");
  WriteMat5Elements(path, nested);
  ExpectContains(MessageOf([&] { ReadMatRecord(path, MatReadOptions()); }),
                 {path, "0 numeric matrices", "variables: 'c' (1x1 cell)"});
}

// A v4 file (no header; per matrix: type 0000 = little-endian double, rows, columns,
// imaginary flag, name length, the name with its NUL, the data) reads as a v5 one does, and
// one whose data's size wraps in 32 bits (rows 2^25) is refused, not read from inside it.
TEST(ReadMatRecord, ReadsAV4MatrixAndRefusesOneLongerThanTheFile) {
  const MatVariable v = SmallMatrix();
  std::string file;
  for (uint32_t word : {0u, 4u, 3u, 0u, 7u}) AppendU32(&file, word);
  file.append("flight", 7);
  Append(&file, v.column_major.data(), 8 * v.column_major.size());
  const std::string path = TempPath(".mat");
  std::ofstream(path, std::ios::binary) << file;
  MatReadOptions options;
  options.columns = {{2, "x", "m"}, {3, "alpha", "deg"}};
  const Record r = ReadMatRecord(path, options);
  ASSERT_EQ(r.num_samples(), 4);
  EXPECT_DOUBLE_EQ(r.channel("x").values[3], 13.0);

  const std::string corpus = std::string(MLID_SOURCE_DIR) + "/tests/fuzz/corpus/mat/";
  ExpectContains(MessageOf([&] { ReadMatRecord(corpus + "v4_wrapped_data_size.mat", options); }),
                 {"v4_wrapped_data_size.mat", "matrix #1's data of 33554432 x",
                  "elements is longer than", "damaged"});
}

// --- compressed variables (miCOMPRESSED, MATLAB's default since v7) ---------------------

// An miCOMPRESSED element holding `element` (a whole miMATRIX element, tag included)
// deflated by zlib.
std::string Compressed(const std::string& element) {
  uLongf size = compressBound(static_cast<uLong>(element.size()));
  std::string out(size, '\0');
  EXPECT_EQ(compress2(reinterpret_cast<Bytef*>(&out[0]), &size,
                      reinterpret_cast<const Bytef*>(element.data()),
                      static_cast<uLong>(element.size()), 6),
            Z_OK);
  out.resize(size);
  std::string tag;
  AppendU32(&tag, 15);  // miCOMPRESSED
  AppendU32(&tag, static_cast<uint32_t>(out.size()));
  return tag + out;
}

// The v5 file at `path` with each top-level element deflated, as MATLAB -v7 writes it.
std::string CompressedCopy(const std::string& file) {
  std::string out = file.substr(0, 128);
  size_t pos = 128;
  while (pos + 8 <= file.size()) {
    uint32_t bytes;
    std::memcpy(&bytes, &file[pos + 4], 4);
    out += Compressed(file.substr(pos, 8 + bytes));
    pos += 8 + bytes;
  }
  return out;
}

TEST(ReadMatRecord, ReadsACompressedV5MatrixAsTheUncompressedOne) {
  const std::string plain = TempPath("_plain.mat");
  WriteMat5(plain, {SmallMatrix("a"), SmallMatrix("flight")});
  const std::string packed = TempPath("_packed.mat");
  std::ofstream(packed, std::ios::binary) << CompressedCopy(ReadFile(plain));
  MatReadOptions o;
  o.variable = "flight";
  o.columns = {{2, "x", ""}, {3, "alpha", "deg"}};
  const Record a = ReadMatRecord(plain, o);
  const Record b = ReadMatRecord(packed, o);
  EXPECT_EQ(b.source(), packed + ":flight");
  ASSERT_EQ(b.num_samples(), 4);
  EXPECT_EQ(b.values("x"), a.values("x"));
  EXPECT_EQ(b.values("alpha"), a.values("alpha"));
  EXPECT_EQ(b.time_s(), a.time_s());
  // The listing names both from the first bytes of each.
  o.variable = "c";
  ExpectContains(MessageOf([&] { ReadMatRecord(packed, o); }),
                 {"'a' (4x3 double)", "'flight' (4x3 double)"});
  // And the corpus seed.
  MatReadOptions seed;
  seed.columns = {{2, "x", ""}};
  EXPECT_EQ(
      ReadMatRecord(std::string(MLID_SOURCE_DIR) + "/tests/fuzz/corpus/mat/compressed_v5.mat", seed)
          .values("x")[3],
      13.0);
}

// Compressed data that do not match their header (tests/fuzz/corpus/mat): the matrix tag
// inside declares 2 GB in 89 compressed bytes (more than deflate's 1032:1 can hold: refused
// before anything inflates), or 960 bytes where 160 inflate; the stream runs on past what
// the tag declares, stops short, is not zlib, or holds another compressed element.
TEST(ReadMatRecord, ForgedCompressedVariablesAreRefused) {
  const std::string corpus = std::string(MLID_SOURCE_DIR) + "/tests/fuzz/corpus/mat/";
  MatReadOptions o;
  o.columns = {{2, "x", ""}};
  o.variable = "flight";
  ExpectContains(
      MessageOf(
          [&] { ReadMatRecord(corpus + "compressed_declares_more_than_it_inflates.mat", o); }),
      {"compressed_declares_more_than_it_inflates.mat: variable #1: the compressed matrix "
       "declares 2147483632 bytes, more than its 89 compressed bytes inflate to (at most 92624)",
       "inflated from byte 128", "damaged"});
  ExpectContains(MessageOf([&] { ReadMatRecord(corpus + "compressed_ends_short.mat", o); }),
                 {"compressed_ends_short.mat:flight: the compressed data end after 160 of the 960 "
                  "bytes the variable declares (at byte 160 of the variable inflated from byte "
                  "128)",
                  "damaged"});

  std::string element;
  {
    const std::string plain = TempPath("_plain.mat");
    WriteMat5(plain, {SmallMatrix("flight")});
    element = ReadFile(plain).substr(128);
  }
  o.variable = "flight";
  const std::string path = TempPath(".mat");
  // Runs long: 8 bytes more than the matrix tag declares.
  std::ofstream(path, std::ios::binary)
      << Mat5Header() << Compressed(element + std::string(8, 'x'));
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {path + ":flight", "run on past the 160 bytes the variable declares", "damaged"});
  // Stops short: the last 10 bytes of the zlib stream cut off (the element says so).
  std::string cut = Compressed(element);
  cut.resize(cut.size() - 10);
  const uint32_t cut_bytes = static_cast<uint32_t>(cut.size() - 8);
  std::memcpy(&cut[4], &cut_bytes, 4);
  std::ofstream(path, std::ios::binary) << Mat5Header() << cut;
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }), {path + ":flight", "damaged"});
  // Not zlib.
  std::string garbage = Compressed(element);
  for (size_t k = 8; k < garbage.size(); ++k) garbage[k] = static_cast<char>(0x5a ^ k);
  std::ofstream(path, std::ios::binary) << Mat5Header() << garbage;
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {path, "variable #1: the compressed data are not a zlib stream", "damaged"});
  // Compressed twice: nothing nests.
  std::ofstream(path, std::ios::binary) << Mat5Header() << Compressed(Compressed(element));
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {path,
                  "variable #1: the compressed data hold an element of type 15, expected a "
                  "matrix (14)",
                  "damaged"});
}

// A compressed variable declaring 1100 x 1000 uint8 elements (1.1 MB, within what its
// 1077 compressed bytes could inflate to) of which 1 MB is present: the buffer grows with
// the data and the variable is refused where the stream ends, quickly.
TEST(ReadMatRecord, ACompressedVariableThatEndsShortIsRefusedQuickly) {
  const std::string path =
      std::string(MLID_SOURCE_DIR) + "/tests/fuzz/corpus/mat/compressed_zeros_short.mat";
  MatReadOptions o;
  o.columns = {{2, "x", ""}};
  const auto start = std::chrono::steady_clock::now();
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {"compressed_zeros_short.mat:z: the compressed data end after 1048632 of the "
                  "1100056 bytes the variable declares",
                  "damaged"});
  // Generous for sanitizer builds; the point is "not minutes" (issue 15's matio input).
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 5.0);
}

// MATLAB stores a double matrix whose values are small integers as uint8 (or int16 ...),
// and a big-endian file ('MI') swaps every word: both read as the same doubles.
TEST(ReadMatRecord, ReadsDoublesStoredAsIntegersAndBigEndianFiles) {
  auto u32 = [](std::string* out, uint32_t v, bool big) {
    for (int k = 0; k < 4; ++k) {
      out->push_back(static_cast<char>(big ? (v >> (24 - 8 * k)) & 0xff : (v >> (8 * k)) & 0xff));
    }
  };
  for (bool big : {false, true}) {
    std::string body;
    u32(&body, 6, big);  // array flags: double
    u32(&body, 8, big);
    u32(&body, 6, big);
    u32(&body, 0, big);
    u32(&body, 5, big);  // dimensions 3 x 2
    u32(&body, 8, big);
    u32(&body, 3, big);
    u32(&body, 2, big);
    u32(&body, 0x00010001, big);  // name "m", packed
    body += std::string("m\0\0\0", 4);
    u32(&body, 4, big);  // miUINT16, 6 elements: 0 1 2 10 20 65535
    u32(&body, 12, big);
    for (uint16_t v : {0, 1, 2, 10, 20, 65535}) {
      body.push_back(static_cast<char>(big ? v >> 8 : v & 0xff));
      body.push_back(static_cast<char>(big ? v & 0xff : v >> 8));
    }
    body.append(4, '\0');
    std::string file = Mat5Header();
    if (big) {
      file[124] = 1;
      file[125] = 0;
      file[126] = 'M';
      file[127] = 'I';
    }
    u32(&file, 14, big);
    u32(&file, static_cast<uint32_t>(body.size()), big);
    const std::string path = TempPath(big ? "_big.mat" : "_little.mat");
    std::ofstream(path, std::ios::binary) << file << body;
    MatReadOptions o;
    o.columns = {{2, "y", ""}};
    const Record r = ReadMatRecord(path, o);
    ASSERT_EQ(r.num_samples(), 3) << path;
    EXPECT_EQ(r.time_s()[2], 2.0);
    EXPECT_EQ(r.values("y")[0], 10.0);
    EXPECT_EQ(r.values("y")[2], 65535.0);
  }
}

// --- against matio, on the reference records -------------------------------------------

double MatioElement(const matvar_t& v, size_t k) {
  switch (v.data_type) {
    case MAT_T_DOUBLE:
      return static_cast<const double*>(v.data)[k];
    case MAT_T_SINGLE:
      return static_cast<const float*>(v.data)[k];
    case MAT_T_INT8:
      return static_cast<const int8_t*>(v.data)[k];
    case MAT_T_UINT8:
      return static_cast<const uint8_t*>(v.data)[k];
    case MAT_T_INT16:
      return static_cast<const int16_t*>(v.data)[k];
    case MAT_T_UINT16:
      return static_cast<const uint16_t*>(v.data)[k];
    case MAT_T_INT32:
      return static_cast<const int32_t*>(v.data)[k];
    case MAT_T_UINT32:
      return static_cast<const uint32_t*>(v.data)[k];
    case MAT_T_INT64:
      return static_cast<double>(static_cast<const int64_t*>(v.data)[k]);
    case MAT_T_UINT64:
      return static_cast<double>(static_cast<const uint64_t*>(v.data)[k]);
    default:
      ADD_FAILURE() << "matio data type " << v.data_type;
      return 0;
  }
}

// Lists the file with both readers (names, classes, dimensions) and reads every real
// numeric variable with both: the doubles must be the same bits. Returns the number of
// elements compared.
size_t CompareWithMatio(const std::string& path) {
  internal::MatFile file(path);
  mat_t* mat = Mat_Open(path.c_str(), MAT_ACC_RDONLY);
  EXPECT_NE(mat, nullptr) << path;
  if (mat == nullptr) return 0;
  size_t compared = 0;
  size_t index = 0;
  while (matvar_t* info = Mat_VarReadNextInfo(mat)) {
    EXPECT_LT(index, file.variables().size()) << path;
    if (index >= file.variables().size()) {
      Mat_VarFree(info);
      break;
    }
    const internal::MatVariableInfo& mine = file.variables()[index];
    EXPECT_EQ(mine.name, info->name) << path;
    EXPECT_EQ(mine.mat_class, static_cast<int>(info->class_type)) << path << " " << mine.name;
    EXPECT_EQ(mine.complex, info->isComplex != 0) << mine.name;
    EXPECT_EQ(mine.logical, info->isLogical != 0) << mine.name;
    EXPECT_EQ(mine.dims.size(), static_cast<size_t>(info->rank)) << mine.name;
    for (int d = 0; d < info->rank && static_cast<size_t>(d) < mine.dims.size(); ++d) {
      EXPECT_EQ(mine.dims[d], info->dims[d]) << mine.name;
    }
    if (mine.IsRealMatrix()) {
      const internal::MatMatrix m = file.Read(index);
      matvar_t* v = Mat_VarRead(mat, mine.name.c_str());
      EXPECT_NE(v, nullptr) << mine.name;
      if (v != nullptr) {
        const size_t n = v->dims[0] * v->dims[1];
        EXPECT_EQ(m.rows() * m.cols(), n) << mine.name;
        size_t differ = 0;
        for (size_t k = 0; k < n && k < m.rows() * m.cols(); ++k) {
          const double a = m[k];
          const double b = MatioElement(*v, k);
          differ += std::memcmp(&a, &b, sizeof a) != 0;
        }
        EXPECT_EQ(differ, 0u) << path << ":" << mine.name;
        compared += n;
        Mat_VarFree(v);
      }
    }
    Mat_VarFree(info);
    ++index;
  }
  EXPECT_EQ(index, file.variables().size()) << path;
  Mat_Close(mat);
  return compared;
}

TEST(MatFile, ReadsEveryNumericVariableOfTheReferenceRecordsAsMatioDoes) {
  const char* files[] = {
      "fvsysid-flt_data/fAttasAil1.mat",          "fvsysid-flt_data/fAttasAilRud1.mat",
      "fvsysid-flt_data/fAttasAilRud2.mat",       "fvsysid-flt_data/fAttasElv1.mat",
      "fvsysid-flt_data/fAttasElv2.mat",          "fvsysid-flt_data/fAttasRud1.mat",
      "sidpac-twin-otter/totter_f1_014_data.mat", "sidpac-twin-otter/totter_f1_017_data.mat"};
  size_t total = 0;
  for (const char* relative : files) {
    const std::string path = DataPath(relative);
    REQUIRE_REFERENCE_FILE(path);
    const size_t plain = CompareWithMatio(path);
    EXPECT_GT(plain, 0u) << path;
    // The same file compressed, as MATLAB -v7 writes it, read by both.
    const std::string packed = TempPath("_" + std::filesystem::path(path).filename().string());
    std::ofstream(packed, std::ios::binary) << CompressedCopy(ReadFile(path));
    EXPECT_EQ(CompareWithMatio(packed), plain) << packed;
    total += plain;
  }
  // From 626 x 45 (each ATTAS elevator record) to 1001 x 90 (each Twin Otter fdata):
  // 441,029 elements in all.
  EXPECT_GT(total, 400000u);
}

// Files Octave 7 wrote (save -v7: compressed, -v6, -v4) of every class: double, single,
// int16, int64, uint8, logical, complex, char, struct, cell, sparse, 3-D, empty. Both
// readers list the same names, classes, sizes and flags, and read the same bits.
TEST(MatFile, ListsAndReadsOctavesFilesAsMatioDoes) {
  const std::string corpus = std::string(MLID_SOURCE_DIR) + "/tests/fuzz/corpus/mat/";
  // x, s, i16, i64, u8, sc, small: 40 + 40 + 40 + 4 + 10 + 1 + 4 elements.
  EXPECT_EQ(CompareWithMatio(corpus + "octave_v7.mat"), 139u);
  EXPECT_EQ(CompareWithMatio(corpus + "octave_v6.mat"), 139u);
  // -v4 keeps x, s (as double), small, sc and c.
  EXPECT_EQ(CompareWithMatio(corpus + "octave_v4.mat"), 85u);
  internal::MatFile v7(corpus + "octave_v7.mat");
  std::string all;
  for (const internal::MatVariableInfo& v : v7.variables()) all += v.Describe() + " ";
  ExpectContains(
      all, {"'z' (10x4 complex double)", "'lg' (10x4 logical)", "'sp' (4x4 sparse)",
            "'st' (1x1 struct)", "'ce' (1x3 cell)", "'big' (2x3x4 double)", "'e' (0x0 double)"});
}

// A v7.3 (HDF5) file is read through matio, as before.
TEST(ReadMatRecord, ReadsAV73FileThroughMatio) {
  const std::string path = TempPath(".mat");
  std::remove(path.c_str());
  mat_t* mat = Mat_CreateVer(path.c_str(), nullptr, MAT_FT_MAT73);
  if (mat == nullptr) GTEST_SKIP() << "matio was built without HDF5";
  MatVariable v = SmallMatrix();
  size_t dims[2] = {4, 3};
  matvar_t* var = Mat_VarCreate("flight", MAT_C_DOUBLE, MAT_T_DOUBLE, 2, dims,
                                v.column_major.data(), MAT_F_DONT_COPY_DATA);
  ASSERT_EQ(Mat_VarWrite(mat, var, MAT_COMPRESSION_NONE), 0);
  Mat_VarFree(var);
  Mat_Close(mat);
  EXPECT_EQ(internal::MatFile(path).format(), internal::MatFormat::kV73);
  MatReadOptions o;
  o.columns = {{2, "x", ""}};
  const Record r = ReadMatRecord(path, o);
  ASSERT_EQ(r.num_samples(), 4);
  EXPECT_EQ(r.values("x")[3], 13.0);
  o.variable = "none";
  ExpectContains(MessageOf([&] { ReadMatRecord(path, o); }),
                 {path, "no variable 'none'", "'flight' (4x3 double)"});
}

}  // namespace
}  // namespace mlid
