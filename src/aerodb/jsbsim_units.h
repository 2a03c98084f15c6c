// SPDX-License-Identifier: Apache-2.0
// JSBSim's English units in SI, shared by its reader (jsbsim_reader.cc) and writer
// (jsbsim_writer.cc).
#ifndef MLID_SRC_AERODB_JSBSIM_UNITS_H_
#define MLID_SRC_AERODB_JSBSIM_UNITS_H_

namespace mlid {
namespace internal {
namespace jsbsim {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDegPerRad = 180.0 / kPi;
constexpr double kFt = 0.3048;                                      // m per ft (exact)
constexpr double kIn = 0.0254;                                      // m per in (exact)
constexpr double kLbf = 4.4482216152605;                            // N per lbf (exact)
constexpr double kPsf = kLbf / (kFt * kFt);                         // Pa per lbf/ft²
constexpr double kSlugFt3 = 14.59390293720636 / (kFt * kFt * kFt);  // kg/m³ per slug/ft³
constexpr double kSlugFt2 = 14.59390293720636 * kFt * kFt;          // kg·m² per slug·ft²
constexpr double kLbm = 0.45359237;                                 // kg per lbm

}  // namespace jsbsim
}  // namespace internal
}  // namespace mlid

#endif  // MLID_SRC_AERODB_JSBSIM_UNITS_H_
