// SPDX-License-Identifier: Apache-2.0
// The steady-state filter of ml_fem2 (FilterErrorOptions::Filter::kSteadyState).
#ifndef MLID_FILTER_ERROR_STEADY_STATE_H_
#define MLID_FILTER_ERROR_STEADY_STATE_H_

#include "filter_error/common.h"
#include "mlid/gauss_newton.h"

namespace mlid {

struct FilterErrorProblem::Impl {
  using SegmentRun = filter_error::SegmentRun;
  static constexpr double kNaN = filter_error::kNaN;

  const Model& model;
  ParameterSet parameters, process_noise;
  std::vector<Segment> segments;
  FilterErrorOptions options;
  std::unique_ptr<ModelEvaluator> evaluator;
  int nx, nu, ny, np;
  std::vector<int> free_theta;  // indices into θ
  std::vector<int> free_f;      // indices into f
  int n = 0;
  Eigen::VectorXd start, lower, upper;
  std::vector<std::string> labels;
  Eigen::MatrixXd r;  // held innovation covariance
  // Deleted samples: per output the samples used over all segments (N_i), and per
  // segment the outputs it measures at all (1) or deletes throughout (0).
  Eigen::VectorXd used_count;
  std::vector<Eigen::VectorXd> measured;
  // Whether a segment deletes an output it measures on part of its samples only.
  bool partial_deletions = false;
  // The outputs the gain being computed uses (Gain, GainDerivatives): a segment's
  // measured ones, or those present at the samples of one deletion pattern.
  Eigen::VectorXd pattern_weight;
  // Scratch.
  Eigen::VectorXd theta, f;
  // The innovation sensitivities ((N · ny) × n per segment, 0.5 MB on HFB-320) are
  // recycled instead of reallocated: an evaluation without derivatives parks the
  // buffers it holds here, one with derivatives takes them back (docs/performance.md).
  std::vector<Eigen::MatrixXd> spare_sensitivities;
  Eigen::MatrixXd white;       // whitened sensitivities of one segment
  Eigen::VectorXd root_tiled;  // √(1/R_ii) repeated for every sample of a segment

  void ParkSensitivities(FilterErrorEvaluation* out) {
    if (out->innovation_sensitivities.empty()) return;
    if (spare_sensitivities.empty()) spare_sensitivities.swap(out->innovation_sensitivities);
    out->innovation_sensitivities.clear();
  }
  void TakeSensitivities(FilterErrorEvaluation* out) {
    if (out->innovation_sensitivities.empty()) {
      out->innovation_sensitivities.swap(spare_sensitivities);
    }
    out->innovation_sensitivities.resize(segments.size());
  }

  Impl(const Model& m, const ParameterSet& p, const ParameterSet& pn, std::vector<Segment> s,
       const FilterErrorOptions& o);

  void Unpack(const Eigen::VectorXd& p) {
    int v = 0;
    for (int j : free_theta) theta[j] = p[v++];
    for (int i : free_f) f[i] = p[v++];
  }

  bool Linearize(const Segment& seg, const Eigen::VectorXd& th, Eigen::MatrixXd* a,
                 Eigen::MatrixXd* c);

  bool Gain(const Segment& seg, const Eigen::VectorXd& th, const Eigen::VectorXd& fv,
            Eigen::MatrixXd* k, Eigen::MatrixXd* p, Eigen::MatrixXd* a, Eigen::MatrixXd* c,
            std::string* message);

  bool GainDerivatives(const Segment& seg, const Eigen::MatrixXd& k, const Eigen::MatrixXd& p,
                       const Eigen::MatrixXd& a, const Eigen::MatrixXd& c,
                       std::vector<Eigen::MatrixXd>* dk, std::vector<Eigen::MatrixXd>* dc,
                       std::string* message);

  bool Evaluate(const Eigen::VectorXd& pv, bool derivatives, FilterErrorEvaluation* out,
                std::string* message, const std::vector<Eigen::MatrixXd>* gain_override);

  bool EvaluateExact(const Eigen::VectorXd& pv, bool derivatives, FilterErrorEvaluation* out,
                     std::string* message, const std::vector<Eigen::MatrixXd>* gain_override);

  void CompensateProcessNoise(Eigen::VectorXd* p, const Eigen::MatrixXd& c,
                              const Eigen::MatrixXd& r_old, const Eigen::MatrixXd& r_new) const;

  // ml_fem2's estimation on MinimizeGaussNewton (steady_state_estimate.cc).
  class SteadyStateLikelihood;
  EstimationSummary Estimate(FilterErrorProblem& problem,
                             std::chrono::steady_clock::time_point started);
  void Summarize(const GaussNewtonSummary& run, const FilterErrorEvaluation* at,
                 EstimationSummary* summary);
};

}  // namespace mlid

#endif  // MLID_FILTER_ERROR_STEADY_STATE_H_
