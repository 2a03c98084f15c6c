// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/derivative_set_model.h"

#include <algorithm>
#include <utility>

#include "mlid/error.h"

namespace mlid::aircraft {
namespace {

constexpr const char* kSlotNames[] = {"alpha",      "beta",    "alphadot_hat", "betadot_hat",
                                      "phat",       "qhat",    "rhat",         "mach",
                                      "altitude_m", "qbar_pa", "tas_mps"};

}  // namespace

DerivativeSetModel::DerivativeSetModel(DerivativeSet set, DerivativeSetModelOptions options)
    : set_(std::move(set)) {
  std::string error;
  if (!set_.IsValid(&error)) throw InputError(error);
  const std::string where = "derivative set '" + set_.name + "'";
  const int num_inputs = static_cast<int>(set_.input_names.size());
  if (num_inputs > 16) {
    throw InputError(where + ": " + std::to_string(num_inputs) + " inputs, at most 16");
  }
  for (const std::string& input : set_.input_names) {
    input_is_angle_.push_back(std::find(options.non_angle_inputs.begin(),
                                        options.non_angle_inputs.end(),
                                        input) == options.non_angle_inputs.end());
  }
  auto slot_of = [&](const std::string& name) {
    for (int i = 0; i < kNumStateSlots; ++i) {
      if (name == kSlotNames[i]) return i;
    }
    for (int i = 0; i < num_inputs; ++i) {
      if (name == set_.input_names[i]) return kNumStateSlots + i;
    }
    return -1;  // IsValid has ruled this out
  };
  std::vector<double> values;
  for (const CoefficientBuildup& buildup : set_.coefficients) {
    const bool force = buildup.coefficient != Coefficient::kCl &&
                       buildup.coefficient != Coefficient::kCm &&
                       buildup.coefficient != Coefficient::kCn;
    for (const AeroTerm& term : buildup.terms) {
      const std::string tname =
          where + ": " + ToString(buildup.coefficient) + " term '" + term.derivative + "'";
      CompiledTerm compiled;
      compiled.coefficient = static_cast<int>(buildup.coefficient);
      compiled.value = term.value;
      for (const std::string& v : term.value.variables()) {
        const int slot = slot_of(v);
        if (slot == kAlphaDotHat || slot == kBetaDotHat) {
          throw InputError(tname + ": '" + v +
                           "' cannot be a table variable (the loads must be affine in the "
                           "flow-angle rates)");
        }
        compiled.table_slots.push_back(slot);
      }
      for (const std::string& v : term.regressor) {
        const int slot = slot_of(v);
        if (slot == kAlphaDotHat || slot == kBetaDotHat) {
          if (compiled.rate_part != 0) {
            throw InputError(tname +
                             ": the regressor holds alphadot_hat/betadot_hat more than once "
                             "(the loads must be affine in the flow-angle rates)");
          }
          compiled.rate_part = slot == kAlphaDotHat ? 1 : 2;
          has_flow_angle_rate_terms_ = true;
          if (force) force_flow_angle_rates_ = true;
        } else {
          compiled.regressor_slots.push_back(slot);
        }
      }
      if (term.value.is_constant()) {
        compiled.parameter = static_cast<int>(parameter_names_.size());
        parameter_names_.push_back(term.derivative);
        values.push_back(term.value.at(0));
      }
      terms_.push_back(std::move(compiled));
    }
  }
  parameter_values_ = Eigen::Map<const Eigen::VectorXd>(values.data(), values.size());
}

bool DerivativeSetModel::Evaluate(const AeroState<double>& state, AeroLoads<double>* loads,
                                  std::string* message) const {
  if (state.inputs.size() != static_cast<int>(set_.input_names.size())) {
    if (message != nullptr) {
      *message = "derivative set '" + set_.name + "': " + std::to_string(state.inputs.size()) +
                 " inputs given, " + std::to_string(set_.input_names.size()) + " expected";
    }
    return false;
  }
  if (!Loads<double>(state, nullptr, loads)) {
    if (message != nullptr) {
      *message = "derivative set '" + set_.name +
                 "': a state variable or input is not finite, or the normalising speed is "
                 "not positive";
    }
    return false;
  }
  return true;
}

}  // namespace mlid::aircraft
