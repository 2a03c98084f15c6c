// SPDX-License-Identifier: Apache-2.0
#include "mlid/smoothing.h"

#include <gtest/gtest.h>
#include <sys/stat.h>

#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/io/csv_reader.h"
#include "test_files.h"

namespace mlid {
namespace {

const std::string kData = MLID_SHARED_DATA_DIR;
const std::string kSource = MLID_SOURCE_DIR;
const std::string kCase = kSource + "/examples/hfb320/estimate_filter_error.toml";

bool HaveData() {
  struct stat st;
  return stat((kData + "/fvsysid-flt_data/hfb320_1_10.asc").c_str(), &st) == 0;
}

#define REQUIRE_DATA()                                                                \
  do {                                                                                \
    if (!HaveData()) {                                                                \
      if (MLID_REQUIRE_REFERENCE_DATA) FAIL() << "reference data missing: " << kData; \
      GTEST_SKIP() << "reference data missing: " << kData;                            \
    }                                                                                 \
    setenv("MLID_SHARED_DATA", kData.c_str(), 1);                                     \
  } while (0)

int RunCli(const std::string& args, std::string* log) {
  const std::string command = std::string(MLID_CLI_PATH) + " " + args + " 2>&1";
  FILE* pipe = popen(command.c_str(), "r");
  char buffer[4096];
  while (pipe && fgets(buffer, sizeof(buffer), pipe)) *log += buffer;
  return pipe ? pclose(pipe) : -1;
}

// SmoothCase on the filter-error estimate of the HFB-320 flight record gives what
// `mlid smooth` writes, sample for sample (the CSV is round-trip exact).
TEST(SmoothCase, EqualsTheCommandLine) {
  REQUIRE_DATA();
  const std::string dir = testing_files::TestDirectory("smoothing_test");
  const std::string result = dir + "/fe.json", states = dir + "/states.csv";
  std::string log;
  const int estimate = RunCli("estimate " + kCase + " -q --out " + result, &log);
  ASSERT_TRUE(estimate == 0 || estimate == (4 << 8)) << log;
  ASSERT_EQ(RunCli("smooth " + kCase + " -q --parameters " + result + " --out " + states, &log), 0)
      << log;
  const Record cli = ReadCsvRecord(states);
  const std::vector<SmoothedSegment> smoothed = SmoothCase(LoadCaseFile(kCase), result);
  ASSERT_EQ(smoothed.size(), 1u);
  ASSERT_TRUE(smoothed[0].filter.ok() && smoothed[0].filter.smoothed) << smoothed[0].filter.message;
  const Record& r = smoothed[0].record;
  ASSERT_EQ(r.channels().size(), cli.channels().size());
  ASSERT_TRUE(r.HasChannel("state:alpha") && r.HasChannel("state_sigma:q"));
  for (const Channel& ch : cli.channels()) {
    ASSERT_TRUE(r.HasChannel(ch.name)) << ch.name;
    const Eigen::VectorXd& mine = r.values(ch.name);
    ASSERT_EQ(mine.size(), ch.values.size()) << ch.name;
    for (Eigen::Index k = 0; k < mine.size(); ++k) {
      ASSERT_EQ(mine[k], ch.values[k]) << ch.name << " sample " << k;
    }
  }
}

// An output-error result has no process noise: refused, naming the result file.
TEST(SmoothCase, RefusesAnOutputErrorResult) {
  const std::string dir = testing_files::TestDirectory("smoothing_test");
  const std::string example = kSource + "/examples/hfb320/estimate.toml";
  const std::string result = dir + "/oe.json";
  std::string log;
  const int status = RunCli("estimate " + example + " -q --out " + result, &log);
  ASSERT_TRUE(status == 0 || status == (4 << 8)) << log;
  try {
    SmoothCase(LoadCaseFile(example), result);
    FAIL() << "an output-error result was smoothed";
  } catch (const InputError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find(result), std::string::npos) << what;
    EXPECT_NE(what.find("no process noise"), std::string::npos) << what;
  }
}

}  // namespace
}  // namespace mlid
