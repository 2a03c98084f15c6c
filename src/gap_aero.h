// SPDX-License-Identifier: Apache-2.0
// The aerodynamic terms of mlid gap's catalogue (stall, wing_rock, ram_drag; docs/gap.md):
// where they go in the simulator (its aircraft model, under the case's wrappers), when the
// identify records can show them, and the fit of an onset.
#ifndef MLID_SRC_GAP_AERO_H_
#define MLID_SRC_GAP_AERO_H_

#include <memory>
#include <string>
#include <vector>

#include "mlid/aircraft/aero_effects.h"
#include "mlid/aircraft/aircraft_model.h"
#include "mlid/estimation.h"
#include "mlid/model.h"
#include "mlid/output_error.h"
#include "mlid/parameters.h"
#include "mlid/segment.h"

namespace mlid::internal {

/// The aircraft model inside `model` (under SelectOutputs and InstrumentedModel), or null.
const aircraft::AircraftModel* FindAircraftModel(const Model& model);

/// `model` rebuilt with `effects` in its aircraft model (the wrappers above it as they
/// were). Throws InputError when it has none or a wrapper cannot be rebuilt.
std::shared_ptr<const Model> WithAeroEffects(const Model& model,
                                             const std::vector<aircraft::AeroEffect>& effects);

/// `held` (the simulator's parameters, by name) in the order of `model`'s signature, with
/// the effect parameters `added` (free) where the signature names them.
ParameterSet InSignatureOrder(const Model& model, const ParameterSet& held,
                              const std::vector<Parameter>& added);

/// Whether the catalogue offers an aero term of `kind` for this simulator and its identify
/// records; when not, *reason says why. For stall and wing_rock, *parameters gets k (start
/// 0) and α₀ bounded to [α_lo + w, α_hi − w] of the identify records' α (the output or
/// frozen input named "alpha"), started at its middle. The rule: the α of the identify
/// records must span at least 4 w, so that an onset inside has samples on both sides of
/// its ramp; wing_rock also needs the roll rate p to move. ram_drag needs an engine and a
/// throttle that moves on the identify records.
bool OfferAeroTerm(const Model& model, const std::vector<Segment>& identify,
                   const aircraft::AeroEffect& effect, std::vector<Parameter>* parameters,
                   std::string* reason);

/// The output-error fit of a candidate whose newest term has an onset α₀ (`onset`, a free
/// parameter with finite bounds): k and the other free parameters fitted by Gauss-Newton
/// with α₀ held at each of 7 points across its bounds (a bounded derivative-free search),
/// then every parameter free from the best point. When that last fit fails, the best
/// grid fit is returned, α₀ without σ.
EstimationSummary FitWithOnset(const Model& model, const ParameterSet& parameters,
                               const std::vector<Segment>& identify,
                               const OutputErrorOptions& options, const std::string& onset);

}  // namespace mlid::internal

#endif  // MLID_SRC_GAP_AERO_H_
