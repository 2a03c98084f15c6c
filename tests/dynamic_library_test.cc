// SPDX-License-Identifier: Apache-2.0
// The libraries opened on first use (src/dynamic_library.h): messages when one is missing,
// typed look-ups, and that matio is mapped only once a .mat record is read.
#include "dynamic_library.h"

#include <gtest/gtest.h>
#include <link.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include "mlid/error.h"
#include "mlid/io/csv_reader.h"
#include "mlid/io/mat_reader.h"

namespace mlid::internal {
namespace {

std::string MessageOf(void (*f)()) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no InputError thrown";
  return "";
}

// True when a loaded object's path contains `name`.
bool Mapped(const std::string& name) {
  struct Search {
    std::string name;
    bool found = false;
  } search{name, false};
  dl_iterate_phdr(
      [](dl_phdr_info* info, size_t, void* data) {
        auto* s = static_cast<Search*>(data);
        if (info->dlpi_name != nullptr &&
            std::string(info->dlpi_name).find(s->name) != std::string::npos) {
          s->found = true;
        }
        return 0;
      },
      &search);
  return search.found;
}

TEST(DynamicLibrary, AMissingLibraryIsAnInputErrorNamingItAndWhatItIsFor) {
  const std::string message = MessageOf([] {
    DynamicLibrary::Open({"libmlid_absent_a.so.0", "libmlid_absent_b.so.1"}, "to test");
  });
  EXPECT_NE(message.find("cannot load libmlid_absent_a.so.0 or libmlid_absent_b.so.1"),
            std::string::npos)
      << message;
  EXPECT_NE(message.find("which mlid needs to test"), std::string::npos) << message;
}

TEST(DynamicLibrary, AMissingSymbolIsAnInputErrorNamingIt) {
  const std::string message = MessageOf(
      [] { DynamicLibrary::Open({"libm.so.6"}, "to test").Symbol("mlid_no_such_function"); });
  EXPECT_NE(message.find("libm.so.6 has no symbol mlid_no_such_function (mlid needs it to test)"),
            std::string::npos)
      << message;
}

TEST(DynamicLibrary, BindGivesTheFunctionWithItsDeclaredType) {
  const DynamicLibrary libm = DynamicLibrary::Open({"libmlid_absent.so.0", "libm.so.6"}, "to test");
  EXPECT_EQ(libm.name(), "libm.so.6");  // the first that loads
  double (*hypotenuse)(double, double) = nullptr;
  libm.Bind(&hypotenuse, "hypot");
  ASSERT_NE(hypotenuse, nullptr);
  EXPECT_EQ(hypotenuse(3.0, 4.0), 5.0);
}

TEST(DynamicLibrary, ModuleFoldersStartWithTheEnvironmentThenTheExecutablesFolder) {
  setenv("MLID_MODULE_DIR", "/opt/mlid-modules", 1);
  const std::vector<std::string> folders = MlidModuleDirectories();
  unsetenv("MLID_MODULE_DIR");
  ASSERT_GE(folders.size(), 3u);
  EXPECT_EQ(folders[0], "/opt/mlid-modules");
  const std::string executable = std::filesystem::canonical("/proc/self/exe").string();
  const std::string beside = executable.substr(0, executable.rfind('/'));
  bool found = false;
  for (const std::string& f : folders) found = found || f == beside;
  EXPECT_TRUE(found) << beside;
}

// The .mat reader's libraries are not mapped by a program that reads only text records:
// v4 and v5 files are read by mlid's own reader, which opens zlib on the first compressed
// variable; matio and its HDF5 stack are opened only for a v7.3 (HDF5) file.
TEST(DynamicLibrary, MatioIsMappedOnlyWhenAMatRecordIsRead) {
  ASSERT_FALSE(Mapped("libmatio")) << "matio mapped at start-up";
  ASSERT_FALSE(Mapped("libhdf5")) << "HDF5 mapped at start-up";
  ASSERT_FALSE(Mapped("libz.so")) << "zlib mapped at start-up";
  const std::string csv = std::string(MLID_SOURCE_DIR) + "/examples/hfb320/hfb320_3211.csv";
  const Record text = ReadCsvRecord(csv);
  EXPECT_GT(text.num_samples(), 0);
  EXPECT_FALSE(Mapped("libmatio")) << "a CSV record mapped matio";
  const std::string mat = std::string(MLID_SHARED_DATA_DIR) + "/fvsysid-flt_data/fAttasElv1.mat";
  if (!std::filesystem::exists(mat)) {
    if (MLID_REQUIRE_REFERENCE_DATA) FAIL() << "missing reference data " << mat;
    GTEST_SKIP() << "reference data not found: " << mat;
  }
  MatReadOptions o;
  o.columns = {{13, "alpha", "deg"}};
  const Record r = ReadMatRecord(mat, o);
  EXPECT_GT(r.num_samples(), 0);
  EXPECT_FALSE(Mapped("libmatio")) << "an uncompressed v5 record mapped matio";
  EXPECT_FALSE(Mapped("libz.so")) << "an uncompressed v5 record mapped zlib";
  MatReadOptions c;
  c.columns = {{2, "x", ""}};
  const Record compressed =
      ReadMatRecord(std::string(MLID_SOURCE_DIR) + "/tests/fuzz/corpus/mat/compressed_v5.mat", c);
  EXPECT_EQ(compressed.num_samples(), 4);
  EXPECT_TRUE(Mapped("libz.so"));
  EXPECT_FALSE(Mapped("libmatio")) << "a compressed v5 record mapped matio";
}

}  // namespace
}  // namespace mlid::internal
