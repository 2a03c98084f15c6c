// SPDX-License-Identifier: Apache-2.0
#include "mlid/io/hash.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "mlid/error.h"
#include "test_files.h"

namespace mlid {
namespace {

namespace fs = std::filesystem;

std::string TestDirectory() { return testing_files::TestDirectory("mlid_hash_test"); }
using testing_files::WriteText;

TEST(Sha256OfFile, KnownVectors) {
  const std::string dir = TestDirectory();
  // FIPS 180-2 appendix B.1 and B.3, and the empty message.
  WriteText(dir + "/abc", "abc");
  EXPECT_EQ(Sha256OfFile(dir + "/abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  WriteText(dir + "/empty", "");
  EXPECT_EQ(Sha256OfFile(dir + "/empty"),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  // A million 'a': longer than the reader's 64 KiB buffer.
  WriteText(dir + "/million", std::string(1000000, 'a'));
  EXPECT_EQ(Sha256OfFile(dir + "/million"),
            "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
}

TEST(Sha256OfFile, AMissingFileIsAnInputErrorNamingIt) {
  const std::string path = TestDirectory() + "/absent.csv";
  try {
    Sha256OfFile(path);
    ADD_FAILURE() << "no InputError for " << path;
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace mlid
