// SPDX-License-Identifier: Apache-2.0
// Scratch files for the tests that write case, model and record files: one fresh folder per
// test, and a writer that makes the folders a path needs.
#ifndef MLID_TESTS_TEST_FILES_H_
#define MLID_TESTS_TEST_FILES_H_

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <string>

namespace mlid::testing_files {

// An empty folder <temp>/<program>/<suite>.<test> for the running test.
inline std::string TestDirectory(const std::string& program) {
  const ::testing::TestInfo* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const std::filesystem::path dir = std::filesystem::path(::testing::TempDir()) / program /
                                    (std::string(info->test_suite_name()) + "." + info->name());
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

// Writes `text` to `path` byte for byte, creating the folders it lies in.
inline void WriteText(const std::string& path, const std::string& text) {
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  if (!parent.empty()) std::filesystem::create_directories(parent);
  std::ofstream out(path, std::ios::binary);
  ASSERT_TRUE(out) << "cannot write " << path;
  out << text;
}

}  // namespace mlid::testing_files

#endif  // MLID_TESTS_TEST_FILES_H_
