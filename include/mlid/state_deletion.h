// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_STATE_DELETION_H_
#define MLID_STATE_DELETION_H_

#include <memory>
#include <string>
#include <vector>

#include "mlid/model.h"

namespace mlid {

/// State deletion (SCIDNT's option 8; Maine & Iliff 1985, §3.5 on partitioned models): a
/// state that does not take part in the motion a manoeuvre excites is frozen for that
/// manoeuvre and replaced by its measurement, so that its equation and its errors do not
/// enter the fit. The wrapper keeps the base model's states and adds, per state that may be
/// frozen, an input "<state>_measured" (its measurement) and a constant "freeze_<state>"
/// (1 in the segments that freeze it, 0 elsewhere). In a segment that freezes state i,
///
///   ẋ_i = 0,   and x_i is replaced by u_i,measured in every equation of f and h,
///
/// so the Jacobians move the state's column to the new input's (exact, from the base's).
/// In the other segments the model is the base model and the extra input is unused.
class FrozenStatesModel final : public Model {
 public:
  /// `states`: names of base states that segments may freeze. Throws InputError for a
  /// name that is not a state, a repeat, or an input or constant name already taken.
  FrozenStatesModel(std::shared_ptr<const Model> base, std::vector<std::string> states);
  ~FrozenStatesModel() override;

  const ModelSignature& signature() const override { return signature_; }
  std::unique_ptr<ModelEvaluator> NewEvaluator() const override;
  JacobianMethod jacobian_method() const override { return base_->jacobian_method(); }
  std::vector<OutputDelay> output_delays() const override { return base_->output_delays(); }
  int parameter_segment(int parameter) const override {
    return base_->parameter_segment(parameter);
  }

  /// The base state index of each freezable state, in the order given.
  const std::vector<int>& frozen_states() const { return states_; }

 private:
  class Evaluator;
  std::shared_ptr<const Model> base_;
  std::vector<int> states_;
  ModelSignature signature_;
};

}  // namespace mlid

#endif  // MLID_STATE_DELETION_H_
