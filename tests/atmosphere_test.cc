// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/atmosphere.h"

#include <ceres/jet.h>
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

namespace mlid::aircraft {
namespace {

// U.S. Standard Atmosphere 1976, Table I (geometric altitude), as printed: T to 3
// decimals, p and ρ to 5-6 significant digits (tolerances: half a unit of the 5th digit).
struct TableRow {
  double altitude_m, temperature_k, pressure_pa, density_kg_m3;
};
constexpr TableRow kTable[] = {
    {0.0, 288.150, 101325.0, 1.22500},       {1000.0, 281.651, 89876.0, 1.1117},
    {5000.0, 255.676, 54048.3, 0.736429},    {10000.0, 223.252, 26499.9, 0.413510},
    {11000.0, 216.774, 22699.9, 0.364801},   {15000.0, 216.650, 12111.8, 0.194755},
    {20000.0, 216.650, 5529.30, 0.0889097},  {30000.0, 226.509, 1197.03, 0.0184101},
    {40000.0, 250.350, 287.144, 0.00399566},
};

TEST(IsaAtmosphere, MatchesTheTabulatedStandardAtmosphere) {
  for (const TableRow& row : kTable) {
    AtmosphereSample<double> air;
    ASSERT_TRUE(IsaAtmosphere(row.altitude_m, &air)) << row.altitude_m;
    EXPECT_NEAR(air.temperature_k, row.temperature_k, 1.5e-3) << "h = " << row.altitude_m;
    EXPECT_NEAR(air.pressure_pa / row.pressure_pa, 1.0, 2e-5) << "h = " << row.altitude_m;
    EXPECT_NEAR(air.density_kg_m3 / row.density_kg_m3, 1.0, 5e-5) << "h = " << row.altitude_m;
  }
}

TEST(IsaAtmosphere, SeaLevelSpeedOfSound) {
  AtmosphereSample<double> air;
  ASSERT_TRUE(IsaAtmosphere(0.0, &air));
  EXPECT_NEAR(air.speed_of_sound_mps, 340.294, 1e-3);
  ASSERT_TRUE(IsaAtmosphere(15000.0, &air));
  EXPECT_NEAR(air.speed_of_sound_mps, 295.070, 1e-3);
}

TEST(IsaAtmosphere, HydrostaticEquationHoldsThroughTheJetDerivative) {
  // dp/dh = −ρ g₀ (r₀/(r₀+h))² for geometric h; the jet carries dp/dh.
  using Jet = ceres::Jet<double, 1>;
  for (double h : {-2000.0, 500.0, 10999.0, 11100.0, 19000.0, 25000.0, 35000.0, 46000.0}) {
    AtmosphereSample<Jet> air;
    ASSERT_TRUE(IsaAtmosphere(Jet(h, 0), &air));
    const double r0 = IsaConstants::kEarthRadiusM;
    const double factor = (r0 / (r0 + h)) * (r0 / (r0 + h));
    EXPECT_NEAR(air.pressure_pa.v[0] / (-air.density_kg_m3.a * IsaConstants::kGravityMps2 * factor),
                1.0, 1e-12)
        << "h = " << h;
    // ρ' against a central difference of the plain function.
    AtmosphereSample<double> up, down;
    ASSERT_TRUE(IsaAtmosphere(h + 0.01, &up));
    ASSERT_TRUE(IsaAtmosphere(h - 0.01, &down));
    EXPECT_NEAR(air.density_kg_m3.v[0], (up.density_kg_m3 - down.density_kg_m3) / 0.02,
                1e-9 * air.density_kg_m3.a)
        << "h = " << h;
  }
}

TEST(IsaAtmosphere, ContinuousAcrossLayerBoundaries) {
  for (double h_geopotential : {11000.0, 20000.0, 32000.0}) {
    const double r0 = IsaConstants::kEarthRadiusM;
    const double h = r0 * h_geopotential / (r0 - h_geopotential);
    AtmosphereSample<double> below, above;
    ASSERT_TRUE(IsaAtmosphere(h - 1e-6, &below));
    ASSERT_TRUE(IsaAtmosphere(h + 1e-6, &above));
    EXPECT_NEAR(above.pressure_pa / below.pressure_pa, 1.0, 1e-9) << h_geopotential;
    EXPECT_NEAR(above.temperature_k, below.temperature_k, 1e-6) << h_geopotential;
  }
}

TEST(IsaAtmosphere, RefusesAltitudesOutsideItsRange) {
  AtmosphereSample<double> air;
  EXPECT_FALSE(IsaAtmosphere(-5001.0, &air));
  EXPECT_FALSE(IsaAtmosphere(47001.0, &air));
  EXPECT_FALSE(IsaAtmosphere(std::numeric_limits<double>::quiet_NaN(), &air));
  std::string error;
  EXPECT_FALSE(IsaAltitudeInRange(60000.0, &error));
  EXPECT_NE(error.find("60000"), std::string::npos) << error;
  EXPECT_TRUE(IsaAltitudeInRange(12000.0, &error));
}

}  // namespace
}  // namespace mlid::aircraft
