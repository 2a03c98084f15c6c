// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_FROUDE_H_
#define MLID_AIRCRAFT_FROUDE_H_

#include <string>

#include "mlid/aircraft/derivative_set.h"

namespace mlid::aircraft {

/// Froude (dynamic) scaling of a full-scale aircraft to a model of geometric scale λ and
/// density ratio σ = ρ_model / ρ_full, with gravity the same. Keeping the Froude number
/// V²/(g l) and the relative density m/(ρ l³) equal makes the rigid-body motion similar:
///
///   lengths ∝ λ, areas ∝ λ², mass ∝ σ λ³, inertia ∝ σ λ⁵,
///   speeds ∝ √λ, times ∝ √λ, angular rates and frequencies ∝ 1/√λ,
///   dynamic pressure ∝ σ λ, forces ∝ σ λ³, moments ∝ σ λ⁴, accelerations and angles ∝ 1,
///
/// and the non-dimensional derivatives are unchanged (Wolowicz, Bowman and Gilbert,
/// "Similitude requirements and scaling relationships as applied to model testing",
/// NASA TP-1435, 1979). Reynolds number (∝ σ λ^1.5 / (μ ratio)) and Mach number (∝ √λ ×
/// the speed-of-sound ratio) are not matched: the scaled set carries the full-scale
/// derivatives, so compressibility and viscous effects are those of the full-scale
/// aircraft, not of the model (docs/derivative-set.md § Froude scaling).
struct FroudeScale {
  /// λ = l_model / l_full, > 0 (0.1 for a 1:10 model).
  double length_ratio = 1.0;
  /// σ = ρ_model / ρ_full, > 0 (the air density of the tunnel over that of the flight).
  double density_ratio = 1.0;

  /// False, with a message naming the field, unless both ratios are positive and finite.
  bool IsValid(std::string* error) const;
  /// The scale back from model to full scale: λ → 1/λ, σ → 1/σ.
  FroudeScale Inverse() const { return {1.0 / length_ratio, 1.0 / density_ratio}; }

  double area_ratio() const { return length_ratio * length_ratio; }
  double mass_ratio() const;     ///< σ λ³
  double inertia_ratio() const;  ///< σ λ⁵
  double speed_ratio() const;    ///< √λ
  double time_ratio() const;     ///< √λ
  double rate_ratio() const;     ///< 1/√λ (angular rates, frequencies, eigenvalues)
  double dynamic_pressure_ratio() const { return density_ratio * length_ratio; }  ///< σ λ
  double force_ratio() const { return mass_ratio(); }                             ///< σ λ³
  double moment_ratio() const { return mass_ratio() * length_ratio; }             ///< σ λ⁴
};

/// Mass ∝ σλ³, centre of gravity ∝ λ, moments and product of inertia ∝ σλ⁵.
MassProperties ScaleMassProperties(const MassProperties& mass, const FroudeScale& scale);

/// S ∝ λ², b and c̄ ∝ λ, moment reference point ∝ λ, reference speed V0 ∝ √λ; axes,
/// angle unit and rate normalisation are kept.
AeroConventions ScaleConventions(const AeroConventions& conventions, const FroudeScale& scale);

/// The set of the scaled model: conventions and mass as above, condition and table
/// breakpoints of tas_mps ∝ √λ and qbar_pa ∝ σλ, every derivative value and σ unchanged
/// (they are non-dimensional; normalised rates p b/(2V) are Froude invariant). Mach and
/// altitude are not scaled (they stay the full-scale condition the derivatives belong to,
/// see above). Name and provenance are kept. Throws InputError for an invalid scale or set.
DerivativeSet ScaleDerivativeSet(const DerivativeSet& set, const FroudeScale& scale);

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_FROUDE_H_
