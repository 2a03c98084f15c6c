// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_DERIVATIVE_SET_MODEL_H_
#define MLID_AIRCRAFT_DERIVATIVE_SET_MODEL_H_

#include <Eigen/Core>
#include <cmath>
#include <string>
#include <vector>

#include "mlid/aerodb/gridded_table.h"
#include "mlid/aircraft/aero_model.h"
#include "mlid/aircraft/derivative_set.h"

namespace mlid::aircraft {

/// Options of a compiled derivative set.
struct DerivativeSetModelOptions {
  /// Inputs that are not angles: a set whose angle unit is degrees reads every other input
  /// (surface deflections, flaps) in degrees, these as they are (gear 0/1, a fraction).
  std::vector<std::string> non_angle_inputs = {"gear", "throttle", "speedbrake_fraction"};
};

/// A derivative set (derivative_set.h) compiled once into an AeroModel: variable and
/// input names are resolved to indices, so an evaluation does no string work and no heap
/// allocation.
///
/// Each coefficient is the sum of its terms,  C = Σ_k c_k(condition) · Π_j v_{k,j},  where
/// c_k is the term's value (a constant or a GriddedTable over the variables, clamped) and
/// v_{k,j} its regressor variables:
///
///   α, β and angle inputs in the set's AngleUnit (×180/π for degrees);
///   p̂ = p b/(2V_n), q̂ = q c̄/(2V_n), r̂ = r b/(2V_n), α̇̂ = α̇ c̄/(2V_n), β̇̂ = β̇ b/(2V_n),
///   with V_n the true airspeed or the set's reference speed (RateNormalization);
///   mach, altitude_m, qbar_pa, tas_mps in SI.
///
/// Loads (body axes x forward, y right, z down; about the set's moment reference point):
///
///   stability force axes:  X_s = −q̄S C_D,  Y = q̄S C_Y,  Z_s = −q̄S C_L,
///                          X = X_s cos α − Z_s sin α,  Z = X_s sin α + Z_s cos α;
///   body force axes:       X = q̄S C_X,  Y = q̄S C_Y,  Z = q̄S C_Z;
///   moments:               L = q̄S b C_l,  M = q̄S c̄ C_m,  N = q̄S b C_n
///
/// (Etkin & Reid 1996, §2.2 and ch. 5; Jategaonkar 2015, §3.3). The *parameters* of the
/// model are the terms whose value is a constant, in the set's order (coefficients, then
/// terms): the aircraft model exposes them to the estimator by derivative name; table
/// terms stay fixed.
///
/// α̇ and β̇ appear only linearly: a term may hold α̇̂ or β̇̂ at most once in its regressor
/// and never as a table variable (the constructor refuses other sets). The loads are
/// therefore affine in (α̇, β̇), which lets the aircraft model solve for the flow-angle
/// rates exactly even when force coefficients carry them (AffineLoads).
class DerivativeSetModel final : public AeroModel {
 public:
  /// Compiles `set`. Throws InputError, naming the set, the term and the variable, when
  /// the set is invalid (DerivativeSet::IsValid) or holds α̇̂/β̇̂ other than linearly.
  explicit DerivativeSetModel(DerivativeSet set, DerivativeSetModelOptions options = {});

  const DerivativeSet& set() const { return set_; }
  const std::vector<std::string>& input_names() const override { return set_.input_names; }
  Eigen::Vector3d moment_reference_m() const override {
    return set_.conventions.moment_reference_m;
  }
  bool Evaluate(const AeroState<double>& state, AeroLoads<double>* loads,
                std::string* message) const override;

  /// Derivative names of the constant-valued terms: the parameters θ, in order.
  const std::vector<std::string>& parameter_names() const { return parameter_names_; }
  /// Their values in the set.
  const Eigen::VectorXd& parameter_values() const { return parameter_values_; }
  /// True when some term carries α̇̂ or β̇̂.
  bool has_flow_angle_rate_terms() const { return has_flow_angle_rate_terms_; }
  /// True when a term carrying α̇̂ or β̇̂ belongs to a force coefficient (the translational
  /// accelerations then depend on the flow-angle rates).
  bool force_depends_on_flow_angle_rates() const { return force_flow_angle_rates_; }

  /// Loads at `state` (its α̇, β̇ used as given), with the parameters θ (np values,
  /// parameter_names() order) replacing the set's constants; `parameters` null: the set's.
  /// False when a variable is not finite or V_n ≤ 0.
  template <typename T>
  bool Loads(const AeroState<T>& state, const T* parameters, AeroLoads<T>* loads) const;

  /// The loads split as  loads = base + per_alpha_dot · α̇ + per_beta_dot · β̇  [α̇, β̇ in
  /// rad/s]: `base` ignores the state's α̇ and β̇ (terms with α̇̂ or β̇̂ go to the other two
  /// parts only). Any of the three may be null.
  template <typename T>
  bool AffineLoads(const AeroState<T>& state, const T* parameters, AeroLoads<T>* base,
                   AeroLoads<T>* per_alpha_dot, AeroLoads<T>* per_beta_dot) const;

 private:
  // Variable slots: the state variables of AeroTerm, then the set's inputs.
  enum Slot {
    kAlpha = 0,
    kBeta,
    kAlphaDotHat,
    kBetaDotHat,
    kPHat,
    kQHat,
    kRHat,
    kMach,
    kAltitude,
    kQbar,
    kTas,
    kNumStateSlots
  };
  static constexpr int kMaxSlots = kNumStateSlots + 16;
  struct CompiledTerm {
    int coefficient = 0;               // static_cast<int>(Coefficient)
    GriddedTable value;                // the term's value
    std::vector<int> table_slots;      // slot of each table variable
    std::vector<int> regressor_slots;  // regressor without α̇̂/β̇̂
    int rate_part = 0;                 // 0: none, 1: α̇̂ factor, 2: β̇̂ factor
    int parameter = -1;                // index into θ, or -1 for a table term
  };

  DerivativeSet set_;
  std::vector<CompiledTerm> terms_;
  std::vector<bool> input_is_angle_;
  std::vector<std::string> parameter_names_;
  Eigen::VectorXd parameter_values_;
  bool has_flow_angle_rate_terms_ = false;
  bool force_flow_angle_rates_ = false;
};

// ---------------------------------------------------------------------------------------
// Implementation
// ---------------------------------------------------------------------------------------

template <typename T>
bool DerivativeSetModel::AffineLoads(const AeroState<T>& s, const T* parameters, AeroLoads<T>* base,
                                     AeroLoads<T>* per_alpha_dot,
                                     AeroLoads<T>* per_beta_dot) const {
  using std::cos;
  using std::sin;
  const AeroConventions& c = set_.conventions;
  const double angle = c.angle_unit == AngleUnit::kDegree ? 180.0 / M_PI : 1.0;
  const T v_norm = c.rate_normalization == RateNormalization::kReferenceSpeed
                       ? T(c.reference_speed_mps)
                       : s.true_airspeed_mps;
  if (!(ScalarPart(v_norm) > 0.0)) return false;
  const int num_inputs = static_cast<int>(set_.input_names.size());
  if (s.inputs.size() < num_inputs) return false;
  T slot[kMaxSlots];
  slot[kAlpha] = s.alpha_rad * angle;
  slot[kBeta] = s.beta_rad * angle;
  slot[kAlphaDotHat] = T(0.0);  // the rate parts are carried per unit α̇, β̇
  slot[kBetaDotHat] = T(0.0);
  slot[kPHat] = s.p_rad_s * c.span_m / (2.0 * v_norm);
  slot[kQHat] = s.q_rad_s * c.chord_m / (2.0 * v_norm);
  slot[kRHat] = s.r_rad_s * c.span_m / (2.0 * v_norm);
  slot[kMach] = s.mach;
  slot[kAltitude] = s.altitude_m;
  slot[kQbar] = s.dynamic_pressure_pa;
  slot[kTas] = s.true_airspeed_mps;
  for (int i = 0; i < num_inputs; ++i) {
    slot[kNumStateSlots + i] = input_is_angle_[i] ? s.inputs[i] * angle : s.inputs[i];
  }
  for (int i = 0; i < kNumStateSlots + num_inputs; ++i) {
    if (!std::isfinite(ScalarPart(slot[i]))) return false;
  }
  // Coefficients of the three parts, per Coefficient enumerator.
  T coefficient[3][8];
  for (auto& part : coefficient) {
    for (T& x : part) x = T(0.0);
  }
  const T rate_scale[3] = {T(1.0), c.chord_m / (2.0 * v_norm), c.span_m / (2.0 * v_norm)};
  T table_x[GriddedTable::kMaxDimensions];
  for (const CompiledTerm& term : terms_) {
    T value;
    if (term.parameter >= 0 && parameters != nullptr) {
      value = parameters[term.parameter];
    } else if (term.table_slots.empty()) {
      value = T(term.value.at(0));
    } else {
      for (size_t k = 0; k < term.table_slots.size(); ++k) table_x[k] = slot[term.table_slots[k]];
      value = term.value.Evaluate<T>(table_x);
    }
    for (int r : term.regressor_slots) value *= slot[r];
    coefficient[term.rate_part][term.coefficient] += value * rate_scale[term.rate_part];
  }
  const T qs = s.dynamic_pressure_pa * c.reference_area_m2;
  const T ca = cos(s.alpha_rad), sa = sin(s.alpha_rad);
  AeroLoads<T>* out[3] = {base, per_alpha_dot, per_beta_dot};
  for (int part = 0; part < 3; ++part) {
    if (out[part] == nullptr) continue;
    const T* k = coefficient[part];
    const auto idx = [](Coefficient x) { return static_cast<int>(x); };
    T x_force, z_force;
    if (c.force_axes == ForceAxes::kStability) {
      const T xs = -qs * k[idx(Coefficient::kCD)];
      const T zs = -qs * k[idx(Coefficient::kCL)];
      x_force = xs * ca - zs * sa;
      z_force = xs * sa + zs * ca;
    } else {
      x_force = qs * k[idx(Coefficient::kCX)];
      z_force = qs * k[idx(Coefficient::kCZ)];
    }
    out[part]->force_body_n << x_force, qs * k[idx(Coefficient::kCY)], z_force;
    out[part]->moment_body_nm << qs * c.span_m * k[idx(Coefficient::kCl)],
        qs * c.chord_m * k[idx(Coefficient::kCm)], qs * c.span_m * k[idx(Coefficient::kCn)];
  }
  return true;
}

template <typename T>
bool DerivativeSetModel::Loads(const AeroState<T>& state, const T* parameters,
                               AeroLoads<T>* loads) const {
  AeroLoads<T> per_alpha_dot, per_beta_dot;
  if (!AffineLoads(state, parameters, loads, &per_alpha_dot, &per_beta_dot)) return false;
  loads->force_body_n += per_alpha_dot.force_body_n * state.alpha_dot_rad_s +
                         per_beta_dot.force_body_n * state.beta_dot_rad_s;
  loads->moment_body_nm += per_alpha_dot.moment_body_nm * state.alpha_dot_rad_s +
                           per_beta_dot.moment_body_nm * state.beta_dot_rad_s;
  return true;
}

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_DERIVATIVE_SET_MODEL_H_
