// SPDX-License-Identifier: Apache-2.0
// What every libFuzzer harness of tests/fuzz shares: a refused input is an InputError and
// returns; anything else escaping a reader (another exception, a crash, a sanitizer
// report) is a finding.
#ifndef MLID_TESTS_FUZZ_FUZZ_INPUT_H_
#define MLID_TESTS_FUZZ_FUZZ_INPUT_H_

#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <fstream>
#include <string>

#include "mlid/error.h"

namespace mlid::fuzz {

inline std::string Text(const std::uint8_t* data, std::size_t size) {
  return std::string(reinterpret_cast<const char*>(data), size);
}

// The readers of records take a path: the input goes to a scratch file of this process
// (one per process, so that parallel fuzzing jobs do not share it).
inline std::string ScratchFile(const std::string& bytes, const std::string& suffix) {
  const std::string path = "/tmp/mlid_fuzz_" + std::to_string(getpid()) + suffix;
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << bytes;
  return path;
}

// The folder of the shipped examples, for the files a case or flight file names.
inline std::string ExamplesDirectory() { return std::string(MLID_SOURCE_DIR) + "/examples"; }

template <typename Read>
int Refused(Read&& read) {
  try {
    read();
  } catch (const InputError&) {
  }
  return 0;
}

}  // namespace mlid::fuzz

#endif  // MLID_TESTS_FUZZ_FUZZ_INPUT_H_
