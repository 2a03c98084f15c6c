// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_INSTRUMENTS_H_
#define MLID_INSTRUMENTS_H_

#include <memory>
#include <string>
#include <vector>

#include "mlid/model.h"

namespace mlid {

/// One term of the instrument model of a measured output (InstrumentedModel).
struct InstrumentTerm {
  enum class Kind {
    /// b: an offset added to the output [output unit].
    kBias,
    /// s: a scale-factor error, the output multiplied by (1 + s) [-].
    kScale,
    /// τ: a pure time delay, the output seen τ seconds late [s]; output error only.
    kDelay,
  };
  Kind kind = Kind::kBias;
  /// The model output (index into ModelSignature::outputs).
  int output = -1;
  /// −1: one value shared by every segment. Otherwise the segment (0-based, in the order
  /// the estimator is given them) it belongs to; the term is zero in the others.
  int segment = -1;
};

/// "bias", "scale" or "delay".
const char* ToString(InstrumentTerm::Kind kind);

/// The instrument model of the measured outputs, kept apart from the aerodynamics: a
/// model y = h(x, u, θ) wrapped so that what the estimators compare with the
/// measurement z_i of output i is
///
///   ỹ_i(t) = (1 + s_i) y_i(t − τ_i) + b_i,s,
///
/// with a bias b (shared by all segments or one per segment s), a scale-factor error s
/// and a time delay τ, each a parameter appended to θ after the base model's (named
/// "alpha.bias", "alpha.bias[segment]", "alpha.scale", "alpha.delay") that is free,
/// fixed, bounded or under a prior like any other. The state equations are the base
/// model's. Per-segment terms read the segment's number from one appended constant,
/// "instrument_segment", which the caller sets to 0, 1, ... in the order of the segments
/// it gives the estimator (the case reader does).
///
/// Bias and scale factor enter h, with exact Jacobians, so that every estimator takes
/// them (output error and the three filter-error filters). The delay is not part of h:
/// the model reports it in output_delays(), and output error applies it to the
/// simulated output history by cubic (Catmull-Rom) interpolation, with the exact
/// derivative of that interpolant as the delay's sensitivity; the filter-error
/// estimators refuse a delay (their innovation at t_k would need the state at t_k − τ).
class InstrumentedModel final : public Model {
 public:
  /// `segment_names` name the per-segment terms' parameters (one per segment; empty
  /// when no term is per segment). Throws InputError for an output index out of range,
  /// a repeated term, or a per-segment term without its segment's name.
  InstrumentedModel(std::shared_ptr<const Model> base, std::vector<InstrumentTerm> terms,
                    std::vector<std::string> segment_names = {});
  ~InstrumentedModel() override;

  const ModelSignature& signature() const override { return signature_; }
  std::unique_ptr<ModelEvaluator> NewEvaluator() const override;
  JacobianMethod jacobian_method() const override { return base_->jacobian_method(); }
  std::vector<OutputDelay> output_delays() const override;
  int parameter_segment(int parameter) const override;

  const Model& base() const { return *base_; }
  const std::vector<InstrumentTerm>& terms() const { return terms_; }
  /// θ index of term t (the base model's parameters come first).
  int parameter_of(int t) const { return base_->num_parameters() + t; }
  /// True when a term is per segment: the signature then ends with the constant
  /// "instrument_segment".
  bool has_segment_constant() const { return segment_constant_; }

 private:
  class Evaluator;
  std::shared_ptr<const Model> base_;
  std::vector<InstrumentTerm> terms_;
  ModelSignature signature_;
  bool segment_constant_ = false;
};

/// The parameter name of an instrument term ("alpha.bias", "alpha.bias[fAttasAil1]").
std::string InstrumentParameterName(const std::string& output, InstrumentTerm::Kind kind,
                                    const std::string& segment = "");

}  // namespace mlid

#endif  // MLID_INSTRUMENTS_H_
