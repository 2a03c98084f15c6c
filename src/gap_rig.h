// SPDX-License-Identifier: Apache-2.0
// The rig term of mlid gap's catalogue (rig_friction; docs/gap.md, "The rig"): which joints
// of a 3-DOF wind-tunnel rig (aircraft/rig.h) get a friction candidate.
#ifndef MLID_SRC_GAP_RIG_H_
#define MLID_SRC_GAP_RIG_H_

#include <string>
#include <vector>

#include "mlid/case_file.h"
#include "mlid/segment.h"

namespace mlid::internal {

/// One joint's friction candidate: the axis ("roll", "pitch", "yaw") and the parameters it
/// frees, rig_damping_<axis> (viscous c [N·m·s/rad]) and rig_friction_<axis> (Coulomb T
/// [N·m]).
struct RigFrictionCandidate {
  std::string axis;
  std::vector<std::string> parameters;
};

/// The joints offered: those whose two parameters the simulator's model has (a `[rig]`
/// case), that the case holds (an `estimate` that frees them already fits them in the
/// derivative fit), and whose joint angle (phi, theta, psi) spans at least 0.01 rad or
/// whose rate (p, q, r) reaches 0.01 rad/s on the identify records (a joint at rest shows
/// no friction). Each joint not offered on a rig adds a line to *notes saying why; a model
/// without the rig's parameters adds none.
std::vector<RigFrictionCandidate> RigFrictionTerms(const CaseDefinition& simulator,
                                                   const std::vector<Segment>& identify,
                                                   std::vector<std::string>* notes);

}  // namespace mlid::internal

#endif  // MLID_SRC_GAP_RIG_H_
