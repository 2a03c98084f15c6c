// SPDX-License-Identifier: Apache-2.0
// A case file read beside examples/hfb320 (so "../models/hfb320.toml" and
// "hfb320_3211.csv" resolve): its TOML, options, priors and records keys.
#include "fuzz_input.h"
#include "mlid/case_file.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace mlid;
  return fuzz::Refused([&] {
    ParseCaseText(fuzz::Text(data, size), "fuzz.toml", fuzz::ExamplesDirectory() + "/hfb320");
  });
}
