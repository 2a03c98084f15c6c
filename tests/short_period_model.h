// SPDX-License-Identifier: Apache-2.0
// The short-period text model the instrument, control-effect and many-manoeuvre tests and
// benchmarks share: two states (alpha, q), the elevator, and outputs alpha, q and a
// normal acceleration, with true values Za = -1.2, Zde = -0.15, Ma = -5, Mq = -1.8,
// Mde = -7 (docs/model-file.md).
#ifndef MLID_TESTS_SHORT_PERIOD_MODEL_H_
#define MLID_TESTS_SHORT_PERIOD_MODEL_H_

namespace mlid::testing_models {

inline constexpr const char* kShortPeriodModel = R"MODEL(
[model]
name = "short period"
[parameters]
Za = -1.2
Zde = -0.15
Ma = -5.0
Mq = -1.8
Mde = -7.0
[states]
alpha = { initial = 0.0, free = false }
q = { initial = 0.0, free = false }
[inputs]
de = { channel = "de" }
[dynamics]
alpha = "Za * alpha + q + Zde * de"
q = "Ma * alpha + Mq * q + Mde * de"
[outputs]
alpha = "alpha"
q = "q"
az = "-60 * (Za * alpha + Zde * de)"
)MODEL";

}  // namespace mlid::testing_models

#endif  // MLID_TESTS_SHORT_PERIOD_MODEL_H_
