// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_ATMOSPHERE_H_
#define MLID_AIRCRAFT_ATMOSPHERE_H_

#include <cmath>
#include <string>
#include <type_traits>

namespace mlid::aircraft {

/// Constants of the International Standard Atmosphere as the U.S. Standard Atmosphere 1976
/// (NOAA/NASA/USAF, 1976) defines them; ISO 2533:1975 agrees below 32 km.
struct IsaConstants {
  /// Sea-level temperature T₀ [K], pressure p₀ [Pa] and density ρ₀ [kg/m³].
  static constexpr double kSeaLevelTemperatureK = 288.15;
  static constexpr double kSeaLevelPressurePa = 101325.0;
  static constexpr double kSeaLevelDensityKgM3 = 1.225;
  /// Standard gravity g₀ [m/s²], the gravity of the flat-earth aircraft model as well.
  static constexpr double kGravityMps2 = 9.80665;
  /// Specific gas constant of air R = R*/M₀ = 8314.32 / 28.9644 [J/(kg·K)].
  static constexpr double kGasConstantJKgK = 287.05287;
  /// Ratio of specific heats γ [-].
  static constexpr double kHeatCapacityRatio = 1.4;
  /// Effective earth radius r₀ of the geopotential altitude H = r₀ h / (r₀ + h) [m].
  static constexpr double kEarthRadiusM = 6356766.0;
  /// Lowest and highest geometric altitude the model covers [m] (the 47 km upper limit is
  /// the top of the fourth layer, the stratopause).
  static constexpr double kMinimumAltitudeM = -5000.0;
  static constexpr double kMaximumAltitudeM = 47000.0;
};

/// The air at one altitude.
template <typename T>
struct AtmosphereSample {
  T temperature_k = T(0.0);       ///< static temperature [K]
  T pressure_pa = T(0.0);         ///< static pressure [Pa]
  T density_kg_m3 = T(0.0);       ///< density ρ = p / (R T) [kg/m³]
  T speed_of_sound_mps = T(0.0);  ///< a = √(γ R T) [m/s]
};

/// The ISA 1976 at geometric altitude h [m] above mean sea level, for
/// kMinimumAltitudeM ≤ h ≤ kMaximumAltitudeM. With the geopotential altitude
/// H = r₀ h / (r₀ + h), each layer b (base H_b, T_b, p_b, lapse rate L_b = dT/dH) gives
///
///   T = T_b + L_b (H − H_b),
///   p = p_b (T_b / T)^{g₀ / (R L_b)}          (L_b ≠ 0),
///   p = p_b exp(−g₀ (H − H_b) / (R T_b))      (L_b = 0),
///
/// with the layers 0–11 km (−6.5 K/km, the troposphere), 11–20 km (isothermal, 216.65 K),
/// 20–32 km (+1.0 K/km) and 32–47 km (+2.8 K/km); the troposphere also covers −5 km to 0.
/// The base pressures follow from p₀ by the same formulas. Templated on the scalar so
/// that a model differentiated with ceres::Jet sees dρ/dh. Returns false (leaving *air
/// untouched) outside the altitude range or for a NaN altitude.
template <typename T>
bool IsaAtmosphere(const T& altitude_m, AtmosphereSample<T>* air);

/// False, with a message naming the altitude and the range, when `altitude_m` lies outside
/// the ISA model's range.
bool IsaAltitudeInRange(double altitude_m, std::string* error);

// ---------------------------------------------------------------------------------------
// Implementation
// ---------------------------------------------------------------------------------------

namespace internal {
struct IsaLayer {
  double base_geopotential_m;
  double base_temperature_k;
  double lapse_rate_k_m;
  double base_pressure_pa;
};
/// The four layers with their base pressures (computed once from p₀).
const IsaLayer* IsaLayers();
inline constexpr int kNumIsaLayers = 4;
}  // namespace internal

template <typename T>
bool IsaAtmosphere(const T& altitude_m, AtmosphereSample<T>* air) {
  using std::exp;
  using std::pow;
  using std::sqrt;
  using C = IsaConstants;
  double h_plain;
  if constexpr (std::is_same_v<T, double>) {
    h_plain = altitude_m;
  } else {
    h_plain = altitude_m.a;
  }
  if (!(h_plain >= C::kMinimumAltitudeM && h_plain <= C::kMaximumAltitudeM)) return false;
  const T geopotential = C::kEarthRadiusM * altitude_m / (C::kEarthRadiusM + altitude_m);
  const double h_geo_plain = C::kEarthRadiusM * h_plain / (C::kEarthRadiusM + h_plain);
  const internal::IsaLayer* layers = internal::IsaLayers();
  int b = 0;
  while (b + 1 < internal::kNumIsaLayers && h_geo_plain >= layers[b + 1].base_geopotential_m) ++b;
  const internal::IsaLayer& layer = layers[b];
  const T dh = geopotential - layer.base_geopotential_m;
  const T temperature = layer.base_temperature_k + layer.lapse_rate_k_m * dh;
  T pressure;
  if (layer.lapse_rate_k_m != 0.0) {
    pressure = layer.base_pressure_pa *
               pow(layer.base_temperature_k / temperature,
                   C::kGravityMps2 / (C::kGasConstantJKgK * layer.lapse_rate_k_m));
  } else {
    pressure = layer.base_pressure_pa *
               exp(-C::kGravityMps2 * dh / (C::kGasConstantJKgK * layer.base_temperature_k));
  }
  air->temperature_k = temperature;
  air->pressure_pa = pressure;
  air->density_kg_m3 = pressure / (C::kGasConstantJKgK * temperature);
  air->speed_of_sound_mps = sqrt(C::kHeatCapacityRatio * C::kGasConstantJKgK * temperature);
  return true;
}

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_ATMOSPHERE_H_
