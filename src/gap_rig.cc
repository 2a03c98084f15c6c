// SPDX-License-Identifier: Apache-2.0
#include "gap_rig.h"

#include <algorithm>
#include <cmath>

namespace mlid::internal {
namespace {

// The largest |x| − min… of output `name` on the segments: its span (angles) or its largest
// magnitude (rates); 0 when the model has no such output.
double Span(const ModelSignature& sig, const std::vector<Segment>& segments,
            const std::string& name, bool magnitude) {
  const int i = IndexOf(sig.outputs, name);
  if (i < 0) return 0.0;
  double lo = INFINITY, hi = -INFINITY, largest = 0.0;
  for (const Segment& s : segments) {
    for (int k = 0; k < s.measurements.cols() && i < s.measurements.rows(); ++k) {
      const bool used = s.output_used.rows() <= i || s.output_used(i, k) != 0.0;
      const double z = s.measurements(i, k);
      if (!used || !std::isfinite(z)) continue;
      lo = std::min(lo, z);
      hi = std::max(hi, z);
      largest = std::max(largest, std::abs(z));
    }
  }
  if (magnitude) return largest;
  return hi > lo ? hi - lo : 0.0;
}

}  // namespace

std::vector<RigFrictionCandidate> RigFrictionTerms(const CaseDefinition& simulator,
                                                   const std::vector<Segment>& identify,
                                                   std::vector<std::string>* notes) {
  std::vector<RigFrictionCandidate> out;
  const ModelSignature& sig = simulator.estimation_model->signature();
  const struct {
    const char* axis;
    const char* angle;
    const char* rate;
  } joints[] = {{"roll", "phi", "p"}, {"pitch", "theta", "q"}, {"yaw", "psi", "r"}};
  for (const auto& j : joints) {
    const std::string damping = std::string("rig_damping_") + j.axis;
    const std::string friction = std::string("rig_friction_") + j.axis;
    if (IndexOf(sig.parameters, damping) < 0 || IndexOf(sig.parameters, friction) < 0) continue;
    const std::string kind = std::string("rig_friction ") + j.axis;
    bool estimated = false;
    for (const std::string& name : {damping, friction}) {
      const int p = simulator.parameters.Find(name);
      estimated = estimated || (p >= 0 && simulator.parameters[p].free);
    }
    if (estimated) {
      notes->push_back(kind + ": not offered, the case estimates " + damping + " or " + friction +
                       " already (its estimate list)");
      continue;
    }
    const double angle = Span(sig, identify, j.angle, false);
    const double rate = Span(sig, identify, j.rate, true);
    if (!(angle >= 0.01 || rate >= 0.01)) {
      notes->push_back(kind + ": not offered, the joint does not move on the identify records (" +
                       j.angle + " spans less than 0.01 rad and " + j.rate +
                       " stays below 0.01 rad/s, or neither is measured)");
      continue;
    }
    out.push_back({j.axis, {damping, friction}});
  }
  return out;
}

}  // namespace mlid::internal
