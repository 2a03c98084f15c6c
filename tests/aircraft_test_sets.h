// SPDX-License-Identifier: Apache-2.0
// A representative derivative set shared by the aircraft tests: the Navion light aircraft
// at 176 ft/s, sea level, as tabulated by Nelson (Flight Stability and Automatic Control,
// 2nd ed., 1998, Appendix B), converted to SI. Two deliberate changes: I_xz = 200 kg·m²
// (the published value is 0) to exercise the product of inertia, and C_L0 chosen so that
// level flight trims at α = 0 with δe = 0 (C_m0 = 0), which makes the body axes the
// stability axes at trim and the textbook small-perturbation matrices exact.
#ifndef MLID_TESTS_AIRCRAFT_TEST_SETS_H_
#define MLID_TESTS_AIRCRAFT_TEST_SETS_H_

#include <string>
#include <vector>

#include "mlid/aircraft/atmosphere.h"
#include "mlid/aircraft/derivative_set.h"

namespace mlid::aircraft::testing {

struct NavionFacts {
  static constexpr double kMassKg = 2750.0 * 0.45359237;
  static constexpr double kAreaM2 = 184.0 * 0.09290304;
  static constexpr double kSpanM = 33.4 * 0.3048;
  static constexpr double kChordM = 5.7 * 0.3048;
  static constexpr double kSlugFt2 = 1.3558179483314004;
  static constexpr double kIxx = 1048.0 * kSlugFt2, kIyy = 3000.0 * kSlugFt2,
                          kIzz = 3530.0 * kSlugFt2, kIxz = 200.0;
  static constexpr double kSpeedMps = 176.0 * 0.3048;
  static constexpr double kGravity = 9.80665;
  /// ISA sea-level density (p₀ / (R T₀), 1.2250 to five digits).
  static double Density() {
    AtmosphereSample<double> air;
    IsaAtmosphere(0.0, &air);
    return air.density_kg_m3;
  }
  static double Qbar() { return 0.5 * Density() * kSpeedMps * kSpeedMps; }
  /// C_L of level flight at V0, sea level.
  static double TrimLift() { return kMassKg * kGravity / (Qbar() * kAreaM2); }
};

inline AeroTerm Term(const std::string& name, std::vector<std::string> regressor, double value) {
  AeroTerm t;
  t.derivative = name;
  t.regressor = std::move(regressor);
  t.value = GriddedTable(value);
  return t;
}

inline DerivativeSet NavionSet() {
  using F = NavionFacts;
  DerivativeSet set;
  set.name = "Navion (Nelson 1998, App. B), sea level, 176 ft/s";
  set.conventions.reference_area_m2 = F::kAreaM2;
  set.conventions.span_m = F::kSpanM;
  set.conventions.chord_m = F::kChordM;
  set.conventions.rate_normalization = RateNormalization::kTrueAirspeed;
  set.conventions.angle_unit = AngleUnit::kRadian;
  set.conventions.force_axes = ForceAxes::kStability;
  MassProperties mass;
  mass.mass_kg = F::kMassKg;
  mass.ixx_kgm2 = F::kIxx;
  mass.iyy_kgm2 = F::kIyy;
  mass.izz_kgm2 = F::kIzz;
  mass.ixz_kgm2 = F::kIxz;
  set.mass = mass;
  set.condition = {{"mach", F::kSpeedMps / 340.294}, {"altitude_m", 0.0}};
  set.input_names = {"de", "da", "dr"};
  set.coefficients = {
      {Coefficient::kCD, {Term("CD0", {}, 0.05), Term("CDalpha", {"alpha"}, 0.33)}},
      {Coefficient::kCY, {Term("CYbeta", {"beta"}, -0.564), Term("CYdr", {"dr"}, 0.157)}},
      {Coefficient::kCL,
       {Term("CL0", {}, F::TrimLift()), Term("CLalpha", {"alpha"}, 4.44),
        Term("CLq", {"qhat"}, 3.8), Term("CLde", {"de"}, 0.355)}},
      {Coefficient::kCl,
       {Term("Clbeta", {"beta"}, -0.074), Term("Clp", {"phat"}, -0.410),
        Term("Clr", {"rhat"}, 0.107), Term("Clda", {"da"}, -0.134), Term("Cldr", {"dr"}, 0.107)}},
      {Coefficient::kCm,
       {Term("Cm0", {}, 0.0), Term("Cmalpha", {"alpha"}, -0.683), Term("Cmq", {"qhat"}, -9.96),
        Term("Cmalphadot", {"alphadot_hat"}, -4.36), Term("Cmde", {"de"}, -0.923)}},
      {Coefficient::kCn,
       {Term("Cnbeta", {"beta"}, 0.071), Term("Cnp", {"phat"}, -0.0575),
        Term("Cnr", {"rhat"}, -0.125), Term("Cnda", {"da"}, -0.0035),
        Term("Cndr", {"dr"}, -0.072)}},
  };
  set.provenance = "Nelson 1998, Appendix B (Navion); Ixz and CL0 set for the tests";
  return set;
}

}  // namespace mlid::aircraft::testing

#endif  // MLID_TESTS_AIRCRAFT_TEST_SETS_H_
