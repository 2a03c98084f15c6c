// SPDX-License-Identifier: Apache-2.0
// A DAVE-ML file; one that loads runs its checkData and is evaluated at its initial values.
#include <string>
#include <vector>

#include "fuzz_input.h"
#include "mlid/aerodb/daveml.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace mlid;
  return fuzz::Refused([&] {
    const DaveModel model = DaveModel::ReadString(fuzz::Text(data, size), "fuzz.dml");
    model.RunCheckData();
    std::vector<double> values = model.InitialValues();
    for (double& v : values) {
      if (v != v) v = 0.5;
    }
    std::string message;
    model.Evaluate(&values, &message);
  });
}
