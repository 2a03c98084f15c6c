// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/derivative_set.h"

#include <cmath>
#include <set>

namespace mlid::aircraft {
namespace {

struct CoefficientName {
  Coefficient coefficient;
  const char* name;
};
constexpr CoefficientName kCoefficientNames[] = {
    {Coefficient::kCD, "CD"}, {Coefficient::kCL, "CL"}, {Coefficient::kCX, "CX"},
    {Coefficient::kCY, "CY"}, {Coefficient::kCZ, "CZ"}, {Coefficient::kCl, "Cl"},
    {Coefficient::kCm, "Cm"}, {Coefficient::kCn, "Cn"},
};

constexpr const char* kStateVariables[] = {
    "alpha", "beta", "alphadot_hat", "betadot_hat", "phat",    "qhat",
    "rhat",  "mach", "altitude_m",   "qbar_pa",     "tas_mps",
};

bool Fail(std::string* error, const std::string& message) {
  if (error != nullptr) *error = message;
  return false;
}

bool PositiveFinite(double x) { return std::isfinite(x) && x > 0.0; }

}  // namespace

const char* ToString(Coefficient coefficient) {
  for (const CoefficientName& c : kCoefficientNames) {
    if (c.coefficient == coefficient) return c.name;
  }
  return "?";
}

bool ParseCoefficient(const std::string& text, Coefficient* coefficient) {
  for (const CoefficientName& c : kCoefficientNames) {
    if (text == c.name) {
      *coefficient = c.coefficient;
      return true;
    }
  }
  return false;
}

const char* ToString(ForceAxes axes) {
  return axes == ForceAxes::kStability ? "stability" : "body";
}
const char* ToString(RateNormalization normalization) {
  return normalization == RateNormalization::kTrueAirspeed ? "true_airspeed" : "reference_speed";
}
const char* ToString(AngleUnit unit) { return unit == AngleUnit::kRadian ? "rad" : "deg"; }

bool ParseForceAxes(const std::string& text, ForceAxes* axes) {
  if (text == "stability") {
    *axes = ForceAxes::kStability;
  } else if (text == "body") {
    *axes = ForceAxes::kBody;
  } else {
    return false;
  }
  return true;
}

bool ParseRateNormalization(const std::string& text, RateNormalization* normalization) {
  if (text == "true_airspeed") {
    *normalization = RateNormalization::kTrueAirspeed;
  } else if (text == "reference_speed") {
    *normalization = RateNormalization::kReferenceSpeed;
  } else {
    return false;
  }
  return true;
}

bool ParseAngleUnit(const std::string& text, AngleUnit* unit) {
  if (text == "rad") {
    *unit = AngleUnit::kRadian;
  } else if (text == "deg") {
    *unit = AngleUnit::kDegree;
  } else {
    return false;
  }
  return true;
}

bool AeroConventions::IsValid(std::string* error) const {
  if (!PositiveFinite(reference_area_m2)) {
    return Fail(error,
                "reference_area_m2 must be positive, got " + std::to_string(reference_area_m2));
  }
  if (!PositiveFinite(span_m)) {
    return Fail(error, "span_m must be positive, got " + std::to_string(span_m));
  }
  if (!PositiveFinite(chord_m)) {
    return Fail(error, "chord_m must be positive, got " + std::to_string(chord_m));
  }
  if (!moment_reference_m.allFinite()) return Fail(error, "moment_reference_m is not finite");
  if (rate_normalization == RateNormalization::kReferenceSpeed &&
      !PositiveFinite(reference_speed_mps)) {
    return Fail(error,
                "reference_speed_mps must be positive when rate_normalization is "
                "reference_speed, got " +
                    std::to_string(reference_speed_mps));
  }
  return true;
}

bool MassProperties::IsValid(std::string* error) const {
  if (!PositiveFinite(mass_kg)) {
    return Fail(error, "mass_kg must be positive, got " + std::to_string(mass_kg));
  }
  if (!cg_m.allFinite()) return Fail(error, "cg_m is not finite");
  if (!PositiveFinite(ixx_kgm2)) return Fail(error, "ixx_kgm2 must be positive");
  if (!PositiveFinite(iyy_kgm2)) return Fail(error, "iyy_kgm2 must be positive");
  if (!PositiveFinite(izz_kgm2)) return Fail(error, "izz_kgm2 must be positive");
  if (!std::isfinite(ixz_kgm2) || ixx_kgm2 * izz_kgm2 <= ixz_kgm2 * ixz_kgm2) {
    return Fail(error, "ixz_kgm2 must satisfy Ixx·Izz > Ixz² (inertia positive definite)");
  }
  return true;
}

bool IsStateVariableName(const std::string& name) {
  for (const char* v : kStateVariables) {
    if (name == v) return true;
  }
  return false;
}

bool DerivativeSet::IsValid(std::string* error) const {
  const std::string where = "derivative set '" + name + "'";
  std::string message;
  if (!conventions.IsValid(&message)) return Fail(error, where + ": conventions: " + message);
  if (mass && !mass->IsValid(&message)) return Fail(error, where + ": mass: " + message);
  std::set<std::string> inputs;
  for (const std::string& input : input_names) {
    if (input.empty()) return Fail(error, where + ": an input has no name");
    if (IsStateVariableName(input)) {
      return Fail(error, where + ": input '" + input + "' clashes with a state variable name");
    }
    if (!inputs.insert(input).second) {
      return Fail(error, where + ": input '" + input + "' is listed twice");
    }
  }
  auto known = [&](const std::string& v) { return IsStateVariableName(v) || inputs.count(v); };
  std::set<Coefficient> coefficients_seen;
  std::set<std::string> derivatives_seen;
  for (const CoefficientBuildup& c : coefficients) {
    const std::string cname = ToString(c.coefficient);
    if (!coefficients_seen.insert(c.coefficient).second) {
      return Fail(error, where + ": coefficient " + cname + " is built up twice");
    }
    const bool stability_only =
        c.coefficient == Coefficient::kCD || c.coefficient == Coefficient::kCL;
    const bool body_only = c.coefficient == Coefficient::kCX || c.coefficient == Coefficient::kCZ;
    if ((stability_only && conventions.force_axes != ForceAxes::kStability) ||
        (body_only && conventions.force_axes != ForceAxes::kBody)) {
      return Fail(error, where + ": coefficient " + cname + " does not belong to the " +
                             ToString(conventions.force_axes) + " force axes");
    }
    for (const AeroTerm& t : c.terms) {
      const std::string tname = where + ": " + cname + " term '" + t.derivative + "'";
      if (t.derivative.empty()) return Fail(error, where + ": a " + cname + " term has no name");
      if (!derivatives_seen.insert(t.derivative).second) {
        return Fail(error, where + ": derivative '" + t.derivative + "' appears twice");
      }
      for (const std::string& v : t.regressor) {
        if (!known(v)) return Fail(error, tname + ": unknown regressor variable '" + v + "'");
      }
      for (const std::string& v : t.value.variables()) {
        if (!known(v)) return Fail(error, tname + ": unknown table variable '" + v + "'");
      }
      if (!t.sigma.is_constant() && !t.sigma.SameGrid(t.value)) {
        return Fail(error, tname + ": σ table is not on the value's grid");
      }
    }
  }
  return true;
}

const AeroTerm* DerivativeSet::FindTerm(const std::string& derivative) const {
  for (const CoefficientBuildup& c : coefficients) {
    for (const AeroTerm& t : c.terms) {
      if (t.derivative == derivative) return &t;
    }
  }
  return nullptr;
}

AeroTerm* DerivativeSet::FindTerm(const std::string& derivative) {
  for (CoefficientBuildup& c : coefficients) {
    for (AeroTerm& t : c.terms) {
      if (t.derivative == derivative) return &t;
    }
  }
  return nullptr;
}

const CoefficientBuildup* DerivativeSet::FindCoefficient(Coefficient coefficient) const {
  for (const CoefficientBuildup& c : coefficients) {
    if (c.coefficient == coefficient) return &c;
  }
  return nullptr;
}

}  // namespace mlid::aircraft
