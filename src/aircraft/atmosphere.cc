// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/atmosphere.h"

#include <array>

namespace mlid::aircraft {
namespace internal {

const IsaLayer* IsaLayers() {
  static const std::array<IsaLayer, kNumIsaLayers> layers = [] {
    using C = IsaConstants;
    std::array<IsaLayer, kNumIsaLayers> l = {{
        {0.0, 288.15, -0.0065, C::kSeaLevelPressurePa},
        {11000.0, 216.65, 0.0, 0.0},
        {20000.0, 216.65, 0.0010, 0.0},
        {32000.0, 228.65, 0.0028, 0.0},
    }};
    // Base pressures by carrying the layer formulas to the next base.
    for (int b = 1; b < kNumIsaLayers; ++b) {
      const IsaLayer& below = l[b - 1];
      const double dh = l[b].base_geopotential_m - below.base_geopotential_m;
      if (below.lapse_rate_k_m != 0.0) {
        const double t = below.base_temperature_k + below.lapse_rate_k_m * dh;
        l[b].base_pressure_pa =
            below.base_pressure_pa *
            std::pow(below.base_temperature_k / t,
                     C::kGravityMps2 / (C::kGasConstantJKgK * below.lapse_rate_k_m));
      } else {
        l[b].base_pressure_pa =
            below.base_pressure_pa *
            std::exp(-C::kGravityMps2 * dh / (C::kGasConstantJKgK * below.base_temperature_k));
      }
    }
    return l;
  }();
  return layers.data();
}

}  // namespace internal

bool IsaAltitudeInRange(double altitude_m, std::string* error) {
  if (altitude_m >= IsaConstants::kMinimumAltitudeM &&
      altitude_m <= IsaConstants::kMaximumAltitudeM) {
    return true;
  }
  if (error != nullptr) {
    *error = "altitude " + std::to_string(altitude_m) +
             " m is outside the ISA model's range [-5000, 47000] m";
  }
  return false;
}

}  // namespace mlid::aircraft
