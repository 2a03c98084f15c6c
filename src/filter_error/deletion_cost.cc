// SPDX-License-Identifier: Apache-2.0
#include "filter_error/deletion_cost.h"

#include "summary_builder.h"

namespace mlid {
namespace {

// The passes that refine the filled measurements, and the innovation (in units of σ_i)
// below which a filled sample counts as predicted exactly.
constexpr int kMaxFillPasses = 50;
constexpr double kFillTolerance = 1e-9;

// `masked` with its masks lifted except for the outputs in `kept` (1: stays deleted
// where it was), each segment's mask dropped where nothing is left deleted.
std::vector<Segment> LiftMasks(const std::vector<Segment>& masked, const Eigen::VectorXd& kept) {
  std::vector<Segment> lifted = masked;
  for (Segment& seg : lifted) {
    if (seg.output_used.size() == 0) continue;
    for (Eigen::Index o = 0; o < seg.output_used.rows(); ++o) {
      if (kept[o] == 0.0) seg.output_used.row(o).setOnes();
    }
    if ((seg.output_used.array() != 0.0).all()) seg.output_used.resize(0, 0);
  }
  return lifted;
}

// Sets each lifted sample of `filled` (deleted in `masked`, used in `filled`) to the
// prediction there; returns the largest change, in units of `scale` (per output).
double FillPredictions(const std::vector<Segment>& masked,
                       const std::vector<Eigen::MatrixXd>& predicted, const Eigen::VectorXd& scale,
                       std::vector<Segment>* filled) {
  double change = 0.0;
  for (size_t s = 0; s < masked.size(); ++s) {
    const Segment& m = masked[s];
    Segment& f = (*filled)[s];
    if (m.output_used.size() == 0) continue;
    for (int k = 0; k < m.num_samples(); ++k) {
      for (int o = 0; o < static_cast<int>(m.output_used.rows()); ++o) {
        if (m.output_used(o, k) != 0.0 || !filter_error::Used(f, o, k)) continue;
        const double y = predicted[s](o, k);
        change = std::max(change, std::abs(f.measurements(o, k) - y) / scale[o]);
        f.measurements(o, k) = y;
      }
    }
  }
  return change;
}

void WarnNoCost(const std::string& why, EstimationSummary* out) {
  out->warnings.push_back("the cost of the deleted samples could not be computed: " + why);
}

}  // namespace

void AddDeletionCost(const DeletionCostFilter& filter, const Eigen::VectorXd& solution,
                     const std::function<ParameterEstimate&(int)>& estimate_for,
                     EstimationSummary* out) {
  std::vector<Segment>& segments = *filter.segments;
  bool deletes = false;
  for (const Segment& seg : segments) deletes = deletes || filter_error::DeletesSamples(seg);
  if (!deletes) return;
  const std::vector<Segment> masked = segments;
  auto use = [&](const std::vector<Segment>& s) {
    segments = s;
    if (filter.segments_changed) filter.segments_changed();
  };
  LikelihoodPoint point;
  std::string message;
  std::vector<Eigen::MatrixXd> predicted;
  // The masked run's ŷ first; with the mask lifted the gain differs after a filled
  // sample (the EKF's P, a steady-state filter's gain where a whole segment deleted an
  // output), and so do the predictions at the filled samples after it: z ← ŷ until the
  // innovations there are 0.
  bool ok = filter.run(false, &predicted, nullptr, &message);
  std::vector<Segment> filled = LiftMasks(masked, filter.kept);
  for (int pass = 0; ok && pass <= kMaxFillPasses; ++pass) {
    const double change = FillPredictions(masked, predicted, filter.noise_sigma, &filled);
    use(filled);
    if (pass > 0 && change < kFillTolerance) break;
    ok = filter.run(false, &predicted, nullptr, &message);
  }
  ok = ok && filter.run(true, &predicted, &point.information, &message);
  use(masked);
  if (!ok) {
    WarnNoCost(message, out);
    return;
  }
  point.gradient = Eigen::VectorXd::Zero(solution.size());
  if (filter.priors) AddPriors(*filter.priors, solution, true, &point);
  ReportDeletionCost(point.information, filter.rank_threshold, estimate_for, out);
}

}  // namespace mlid
