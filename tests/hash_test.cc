// SPDX-License-Identifier: Apache-2.0
#include "mlid/io/hash.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iostream>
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

// FIPS 180-2 appendix B.2 (two blocks after padding), both compression functions.
TEST(Sha256, TwoBlockVectorByBothImplementations) {
  const std::string message = "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
  for (Sha256::Implementation i :
       {Sha256::Implementation::kAutomatic, Sha256::Implementation::kPortable}) {
    Sha256 hash(i);
    hash.Update(message.data(), message.size());
    EXPECT_EQ(hash.HexDigest(), "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
  }
}

// The processor's SHA extensions (when it has them) against the portable code, on every
// length from 0 to 300 bytes (all paddings, one to six blocks) fed in uneven pieces.
TEST(Sha256, HardwareAndPortableAgreeOnEveryLengthAndSplit) {
  std::string data(300, '\0');
  uint32_t x = 12345;
  for (char& c : data) {
    x = x * 1103515245u + 12345u;
    c = static_cast<char>(x >> 24);
  }
  for (size_t n = 0; n <= data.size(); ++n) {
    Sha256 portable(Sha256::Implementation::kPortable);
    portable.Update(data.data(), n);
    Sha256 automatic;
    for (size_t at = 0; at < n;) {
      const size_t piece = std::min<size_t>(n - at, 1 + (at * 7) % 67);
      automatic.Update(data.data() + at, piece);
      at += piece;
    }
    ASSERT_EQ(automatic.HexDigest(), portable.HexDigest()) << n << " bytes";
  }
  std::cout << "SHA extensions " << (Sha256::HardwareAccelerated() ? "used" : "not available")
            << "\n";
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
