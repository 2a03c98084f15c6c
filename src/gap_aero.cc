// SPDX-License-Identifier: Apache-2.0
#include "gap_aero.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

#include "mlid/error.h"
#include "mlid/instruments.h"

namespace mlid::internal {

const aircraft::AircraftModel* FindAircraftModel(const Model& model) {
  if (const auto* a = dynamic_cast<const aircraft::AircraftModel*>(&model)) return a;
  if (const auto base = SelectedOutputsBase(model)) return FindAircraftModel(*base);
  if (const auto* i = dynamic_cast<const InstrumentedModel*>(&model)) {
    return i->has_segment_constant() ? nullptr : FindAircraftModel(i->base());
  }
  return nullptr;
}

std::shared_ptr<const Model> WithAeroEffects(const Model& model,
                                             const std::vector<aircraft::AeroEffect>& effects) {
  if (const auto* a = dynamic_cast<const aircraft::AircraftModel*>(&model)) {
    return a->WithAeroEffects(effects);
  }
  std::vector<int> rows, surfaces;
  if (const auto base = SelectedOutputsBase(model, &rows, &surfaces)) {
    return SelectOutputs(WithAeroEffects(*base, effects), rows, surfaces);
  }
  if (const auto* i = dynamic_cast<const InstrumentedModel*>(&model)) {
    if (!i->has_segment_constant()) {
      return std::make_shared<InstrumentedModel>(WithAeroEffects(i->base(), effects), i->terms());
    }
  }
  throw InputError(
      "gap: the aero terms need the simulator's aircraft model ([aircraft] of the case) "
      "under output selection and instruments only");
}

ParameterSet InSignatureOrder(const Model& model, const ParameterSet& held,
                              const std::vector<Parameter>& added) {
  ParameterSet out;
  for (const std::string& name : model.signature().parameters) {
    const int j = held.Find(name);
    if (j >= 0) {
      out.Add(held[j]);
      continue;
    }
    for (const Parameter& p : added) {
      if (p.name == name) out.Add(p);
    }
  }
  for (const GaussianPrior& prior : held.priors()) out.AddPrior(prior);
  return out;
}

namespace {

// The samples of the channel `name` over the segments: a measured output, or an input
// (a reduction's frozen quantity).
std::vector<double> Channel(const Model& model, const std::vector<Segment>& segments,
                            const std::string& name) {
  std::vector<double> out;
  const ModelSignature& sig = model.signature();
  const int output = IndexOf(sig.outputs, name);
  const int input = IndexOf(sig.inputs, name);
  for (const Segment& s : segments) {
    const Eigen::MatrixXd* m = output >= 0 ? &s.measurements : input >= 0 ? &s.inputs : nullptr;
    const int row = output >= 0 ? output : input;
    if (m == nullptr || m->rows() <= row) continue;
    for (int k = 0; k < m->cols(); ++k) {
      const bool used = output < 0 || s.output_used.rows() <= row || s.output_used(row, k) != 0.0;
      if (used && std::isfinite((*m)(row, k))) out.push_back((*m)(row, k));
    }
  }
  return out;
}

}  // namespace

bool OfferAeroTerm(const Model& model, const std::vector<Segment>& identify,
                   const aircraft::AeroEffect& effect, std::vector<Parameter>* parameters,
                   std::string* reason) {
  using K = aircraft::AeroEffect::Kind;
  const std::string kind = aircraft::ToString(effect.kind);
  const aircraft::AircraftModel* aircraft = FindAircraftModel(model);
  if (aircraft == nullptr) {
    *reason = kind +
              ": not offered, no aircraft model under the simulator's output selection and "
              "instruments (an [aircraft] case without frozen states or per-record terms)";
    return false;
  }
  // Each term acts on the equations of one axis: where the reduction freezes them (from
  // the measurements or the trim), it cannot change an output.
  const aircraft::AircraftReduction reduction = aircraft->options().reduction;
  const bool longitudinal = reduction != aircraft::AircraftReduction::kLateralDirectional;
  const bool lateral = reduction != aircraft::AircraftReduction::kLongitudinal;
  if (effect.kind == K::kWingRock ? !lateral : !longitudinal) {
    *reason = kind + ": not offered, the " + aircraft::ToString(reduction) +
              " reduction does not integrate the equations it acts on";
    return false;
  }
  if (effect.kind == K::kRamDrag) {
    if (!(aircraft->options().engine.max_thrust_n > 0.0)) {
      *reason = kind + ": not offered, the simulator has no engine";
      return false;
    }
    const std::vector<double> throttle = Channel(model, identify, "throttle");
    const auto [lo, hi] = std::minmax_element(throttle.begin(), throttle.end());
    if (throttle.empty() || !(*hi - *lo > 0.02)) {
      *reason = kind + ": not offered, the throttle does not move on the identify records";
      return false;
    }
    *parameters = aircraft::AeroEffectParameters(effect);
    return true;
  }
  if (aircraft->derivative_set_model() == nullptr) {
    *reason = kind + ": not offered, the simulator's aerodynamics are not a derivative set";
    return false;
  }
  const std::vector<double> alpha = Channel(model, identify, "alpha");
  if (alpha.size() < 20) {
    *reason = kind + ": not offered, the identify records have no alpha channel";
    return false;
  }
  if (effect.kind == K::kWingRock) {
    const std::vector<double> p = Channel(model, identify, "p");
    double largest = 0.0;
    for (double x : p) largest = std::max(largest, std::abs(x));
    if (!(largest > 0.02)) {
      *reason = kind +
                ": not offered, the roll rate stays below 0.02 rad/s on the identify "
                "records";
      return false;
    }
  }
  const auto [lo, hi] = std::minmax_element(alpha.begin(), alpha.end());
  const double w = effect.width_rad;
  char text[200];
  if (!(*hi - *lo >= 4.0 * w)) {
    std::snprintf(text, sizeof text,
                  ": not offered, the identify records' alpha spans %.2f deg (%.2f to %.2f), "
                  "less than 4 ramp widths (%.2f deg): no onset inside it is identifiable",
                  (*hi - *lo) * 180.0 / M_PI, *lo * 180.0 / M_PI, *hi * 180.0 / M_PI,
                  4.0 * w * 180.0 / M_PI);
    *reason = kind + text;
    return false;
  }
  *parameters = aircraft::AeroEffectParameters(effect, 0.5 * (*lo + *hi));
  Parameter& onset = (*parameters)[1];
  onset.lower = *lo + w;
  onset.upper = *hi - w;
  onset.value = 0.5 * (onset.lower + onset.upper);
  return true;
}

EstimationSummary FitWithOnset(const Model& model, const ParameterSet& parameters,
                               const std::vector<Segment>& identify,
                               const OutputErrorOptions& options, const std::string& onset) {
  const int j = parameters.IndexOrThrow(onset);
  const Parameter bounds = parameters[j];
  constexpr int kPoints = 7;
  EstimationSummary best;
  double best_cost = std::numeric_limits<double>::infinity();
  ParameterSet best_start = parameters;
  for (int i = 0; i < kPoints; ++i) {
    ParameterSet held = parameters;
    const double a = bounds.lower + (bounds.upper - bounds.lower) * i / (kPoints - 1.0);
    held[j].value = a;
    held[j].free = false;
    EstimationSummary s = EstimateOutputError(model, held, identify, options);
    if (!(s.final_cost < best_cost)) continue;
    best_cost = s.final_cost;
    best_start = parameters;
    for (const ParameterEstimate& e : s.parameters) {
      if (e.kind == ParameterEstimate::Kind::kParameter && best_start.Find(e.name) >= 0) {
        best_start.SetValue(e.name, e.value);
      }
    }
    best_start.SetValue(onset, a);
    best = std::move(s);
  }
  EstimationSummary s = EstimateOutputError(model, best_start, identify, options);
  if (s.converged() && s.final_cost <= best_cost + 1e-9 * std::abs(best_cost)) return s;
  return best;
}

}  // namespace mlid::internal
