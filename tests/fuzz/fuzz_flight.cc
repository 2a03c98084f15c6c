// SPDX-License-Identifier: Apache-2.0
// A flight file of mlid simulate read beside examples/aircraft (its aircraft files).
#include "fuzz_input.h"
#include "mlid/aircraft/flight_case.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace mlid;
  return fuzz::Refused([&] {
    aircraft::ParseFlightCase(fuzz::Text(data, size), "fuzz.toml",
                              fuzz::ExamplesDirectory() + "/aircraft");
  });
}
