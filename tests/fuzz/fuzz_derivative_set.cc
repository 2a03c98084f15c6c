// SPDX-License-Identifier: Apache-2.0
// A derivative-set file and, the same bytes, a derivative-set mapping file.
#include "fuzz_input.h"
#include "mlid/aircraft/derivative_set_io.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace mlid;
  const std::string text = fuzz::Text(data, size);
  fuzz::Refused([&] { aircraft::ParseDerivativeSetText(text, "fuzz.toml"); });
  return fuzz::Refused([&] { aircraft::ParseDerivativeSetMappingText(text, "fuzz.toml"); });
}
