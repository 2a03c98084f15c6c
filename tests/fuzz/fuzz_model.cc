// SPDX-License-Identifier: Apache-2.0
// A model file: the TOML reader, the expression parser and compiler; a model that
// compiles is evaluated once at a point of ones.
#include <memory>
#include <vector>

#include "fuzz_input.h"
#include "mlid/model_file.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace mlid;
  return fuzz::Refused([&] {
    const ModelDefinition def = ParseModelText(fuzz::Text(data, size), "fuzz.toml");
    const Model& model = *def.model;
    std::vector<double> x(model.num_states(), 1.0), u(model.num_inputs(), 1.0),
        p(model.num_parameters(), 1.0), c(model.num_constants(), 1.0);
    const size_t nx = x.size(), ny = model.num_outputs();
    std::vector<double> dx(nx), y(ny), jx(nx * nx), ju(nx * u.size()), jp(nx * p.size());
    std::vector<double> hx(ny * nx), hu(ny * u.size()), hp(ny * p.size());
    ModelPoint point;
    point.state = x.data();
    point.input = u.data();
    point.parameters = p.data();
    point.constants = c.data();
    const std::unique_ptr<ModelEvaluator> evaluator = model.NewEvaluator();
    evaluator->Dynamics(point, dx.data(), {jx.data(), ju.data(), jp.data()});
    evaluator->Outputs(point, y.data(), {hx.data(), hu.data(), hp.data()});
  });
}
