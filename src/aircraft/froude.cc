// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/froude.h"

#include <cmath>

#include "mlid/error.h"

namespace mlid::aircraft {
namespace {

void CheckScale(const FroudeScale& scale) {
  std::string error;
  if (!scale.IsValid(&error)) throw InputError("Froude scale: " + error);
}

// A table with the breakpoints of tas_mps and qbar_pa scaled.
GriddedTable ScaleBreakpoints(const GriddedTable& t, const FroudeScale& s) {
  if (t.is_constant()) return t;
  std::vector<std::vector<double>> b = t.breakpoints();
  bool changed = false;
  for (int k = 0; k < t.dimensions(); ++k) {
    const std::string& v = t.variables()[k];
    const double f = v == "tas_mps"   ? s.speed_ratio()
                     : v == "qbar_pa" ? s.dynamic_pressure_ratio()
                                      : 1.0;
    if (f == 1.0) continue;
    for (double& x : b[k]) x *= f;
    changed = true;
  }
  if (!changed) return t;
  return GriddedTable(t.variables(), b, t.values());
}

}  // namespace

bool FroudeScale::IsValid(std::string* error) const {
  if (!std::isfinite(length_ratio) || !(length_ratio > 0.0)) {
    if (error)
      *error = "length_ratio λ must be positive and finite, got " + std::to_string(length_ratio);
    return false;
  }
  if (!std::isfinite(density_ratio) || !(density_ratio > 0.0)) {
    if (error)
      *error = "density_ratio σ must be positive and finite, got " + std::to_string(density_ratio);
    return false;
  }
  return true;
}

double FroudeScale::mass_ratio() const {
  return density_ratio * length_ratio * length_ratio * length_ratio;
}
double FroudeScale::inertia_ratio() const { return mass_ratio() * length_ratio * length_ratio; }
double FroudeScale::speed_ratio() const { return std::sqrt(length_ratio); }
double FroudeScale::time_ratio() const { return std::sqrt(length_ratio); }
double FroudeScale::rate_ratio() const { return 1.0 / std::sqrt(length_ratio); }

MassProperties ScaleMassProperties(const MassProperties& mass, const FroudeScale& scale) {
  CheckScale(scale);
  MassProperties out = mass;
  out.mass_kg *= scale.mass_ratio();
  out.cg_m *= scale.length_ratio;
  out.ixx_kgm2 *= scale.inertia_ratio();
  out.iyy_kgm2 *= scale.inertia_ratio();
  out.izz_kgm2 *= scale.inertia_ratio();
  out.ixz_kgm2 *= scale.inertia_ratio();
  return out;
}

AeroConventions ScaleConventions(const AeroConventions& conventions, const FroudeScale& scale) {
  CheckScale(scale);
  AeroConventions out = conventions;
  out.reference_area_m2 *= scale.area_ratio();
  out.span_m *= scale.length_ratio;
  out.chord_m *= scale.length_ratio;
  out.moment_reference_m *= scale.length_ratio;
  out.reference_speed_mps *= scale.speed_ratio();
  return out;
}

DerivativeSet ScaleDerivativeSet(const DerivativeSet& set, const FroudeScale& scale) {
  CheckScale(scale);
  std::string error;
  if (!set.IsValid(&error)) throw InputError("Froude scaling: " + error);
  DerivativeSet out = set;
  out.conventions = ScaleConventions(set.conventions, scale);
  if (set.mass) out.mass = ScaleMassProperties(*set.mass, scale);
  for (auto& c : out.condition) {
    if (c.first == "tas_mps") c.second *= scale.speed_ratio();
    if (c.first == "qbar_pa") c.second *= scale.dynamic_pressure_ratio();
  }
  for (CoefficientBuildup& b : out.coefficients) {
    for (AeroTerm& t : b.terms) {
      t.value = ScaleBreakpoints(t.value, scale);
      t.sigma = ScaleBreakpoints(t.sigma, scale);
    }
  }
  return out;
}

}  // namespace mlid::aircraft
