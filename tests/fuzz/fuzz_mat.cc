// SPDX-License-Identifier: Apache-2.0
// The .mat reader (mlid's own v4/v5 reader, zlib for compressed variables; matio only for
// v7.3) on any bytes: the only variable, time in column 1, one channel in column 2.
#include "fuzz_input.h"
#include "mlid/io/mat_reader.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace mlid;
  const std::string path = fuzz::ScratchFile(fuzz::Text(data, size), ".mat");
  MatReadOptions options;
  options.columns = {{2, "alpha", "deg"}};
  return fuzz::Refused([&] { ReadMatSegments(path, options); });
}
