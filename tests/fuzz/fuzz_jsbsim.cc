// SPDX-License-Identifier: Apache-2.0
// A JSBSim aircraft file through the public reader.
#include "fuzz_input.h"
#include "mlid/aerodb/jsbsim.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace mlid;
  return fuzz::Refused(
      [&] { JsbsimAeroModel::ReadString(fuzz::Text(data, size), "fuzz.xml", {}); });
}
