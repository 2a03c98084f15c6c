// SPDX-License-Identifier: Apache-2.0
// An aero-database manifest read beside examples/aircraft/aerodb.
#include "fuzz_input.h"
#include "mlid/aerodb/aero_database.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace mlid;
  return fuzz::Refused([&] {
    ParseAeroDatabaseManifest(fuzz::Text(data, size), "fuzz.toml",
                              fuzz::ExamplesDirectory() + "/aircraft/aerodb");
  });
}
