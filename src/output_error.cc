// SPDX-License-Identifier: Apache-2.0
#include "mlid/output_error.h"

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <limits>
#include <sstream>

#include "mlid/error.h"
#include "mlid/simulation.h"
#include "summary_builder.h"

namespace mlid {

const char* ToString(NoiseCovariance noise) {
  switch (noise) {
    case NoiseCovariance::kEstimatedDiagonal:
      return "estimated-diagonal";
    case NoiseCovariance::kEstimatedFull:
      return "estimated-full";
    case NoiseCovariance::kGiven:
      return "given";
  }
  return "unknown";
}

bool OutputErrorOptions::IsValid(std::string* error, std::string* key) const {
  OptionValidator v;
  VisitFields(*this, v);
  if (noise == NoiseCovariance::kGiven) {
    const bool square =
        noise_covariance.rows() > 0 && noise_covariance.rows() == noise_covariance.cols();
    v.Require(square, "noise_covariance", "noise = given needs a square noise_covariance");
    if (square) {
      Eigen::LLT<Eigen::MatrixXd> llt(noise_covariance);
      v.Require(noise_covariance.allFinite() && llt.info() == Eigen::Success, "noise_covariance",
                "noise_covariance must be symmetric positive definite");
    }
  }
  v.Require(stabilisation_gain.allFinite(), "stabilisation_gain",
            "stabilisation_gain must be finite");
  v.Require(
      wild_point_gate == 0.0 || wild_point_gate >= 3.0, "wild_point_gate",
      "wild_point_gate must be 0 (off) or at least 3, got " + std::to_string(wild_point_gate));
  return v.Report(error, key);
}

bool OutputErrorOptions::stabilised() const {
  return stabilisation_gain.size() > 0 && (stabilisation_gain.array() != 0.0).any();
}

namespace {

// The variables the optimiser moves: free model parameters first, then each
// segment's free initial-state elements. A segment's sensitivities are taken for the
// free parameters that enter it (a per-segment parameter, Model::parameter_segment,
// enters its own segment only) and its own initial states: `columns` maps them to the
// variables, so that the work per segment does not grow with the number of segments.
struct VariableMap {
  std::vector<int> free_parameters;                  // indices into θ
  std::vector<std::vector<int>> free_states;         // per segment, indices into x0
  std::vector<int> state_offset;                     // per segment, first variable
  std::vector<std::vector<int>> segment_parameters;  // per segment, θ indices it takes
  std::vector<std::vector<int>> columns;             // per segment, variable of each column
  int size = 0;
};

VariableMap MapVariables(const Model& model, const ParameterSet& parameters,
                         const std::vector<Segment>& segments) {
  VariableMap map;
  for (int j = 0; j < parameters.size(); ++j) {
    if (parameters[j].free) map.free_parameters.push_back(j);
  }
  map.size = static_cast<int>(map.free_parameters.size());
  for (size_t s = 0; s < segments.size(); ++s) {
    std::vector<int> free;
    for (size_t i = 0; i < segments[s].initial_state_free.size(); ++i) {
      if (segments[s].initial_state_free[i]) free.push_back(static_cast<int>(i));
    }
    std::vector<int> taken, columns;
    for (size_t v = 0; v < map.free_parameters.size(); ++v) {
      const int owner = model.parameter_segment(map.free_parameters[v]);
      if (owner >= 0 && owner != static_cast<int>(s)) continue;
      taken.push_back(map.free_parameters[v]);
      columns.push_back(static_cast<int>(v));
    }
    map.state_offset.push_back(map.size);
    for (size_t i = 0; i < free.size(); ++i) columns.push_back(map.size + static_cast<int>(i));
    map.size += static_cast<int>(free.size());
    map.free_states.push_back(std::move(free));
    map.segment_parameters.push_back(std::move(taken));
    map.columns.push_back(std::move(columns));
  }
  return map;
}

class OutputErrorLikelihood final : public Likelihood {
 public:
  OutputErrorLikelihood(const Model& model, const ParameterSet& parameters,
                        const std::vector<Segment>& segments, const VariableMap& map,
                        const OutputErrorOptions& options)
      : segments_(segments),
        map_(map),
        options_(options),
        simulator_(model, options.integrator,
                   options.stabilised() ? options.stabilisation_gain : Eigen::MatrixXd()),
        theta_(parameters.values()),
        ny_(model.num_outputs()) {
    for (const Segment& s : segments_) {
      SensitivityPattern pattern;
      pattern.parameters = map_.segment_parameters[patterns_.size()];
      pattern.initial_states = map_.free_states[patterns_.size()];
      patterns_.push_back(pattern);
      total_samples_ += s.num_samples();
    }
    outputs_.resize(segments_.size());
    residuals_.resize(segments_.size());
    sensitivities_.resize(segments_.size());
    if (options_.noise == NoiseCovariance::kGiven) {
      noise_ = options_.noise_covariance;
    }
    // A segment deletes samples when its mask holds a zero (a mask of ones is no mask).
    used_count_ = Eigen::VectorXd::Constant(ny_, static_cast<double>(total_samples_));
    for (const Segment& s : segments_) {
      const bool deletes = s.output_used.size() != 0 && (s.output_used.array() == 0.0).any();
      deletes_.push_back(deletes);
      masked_ = masked_ || deletes;
    }
    if (masked_) {
      used_count_.setZero();
      for (const Segment& s : segments_) {
        used_count_ += s.output_used.size() == 0 ? Eigen::VectorXd::Constant(ny_, s.num_samples())
                                                 : Eigen::VectorXd(s.output_used.rowwise().sum());
      }
    }
    for (const OutputDelay& d : model.output_delays()) {
      Delay delay;
      delay.output = d.output;
      delay.parameter = d.parameter;
      for (const std::vector<int>& taken : map_.segment_parameters) {
        delay.column.push_back(-1);
        for (size_t c = 0; c < taken.size(); ++c) {
          if (taken[c] == d.parameter) delay.column.back() = static_cast<int>(c);
        }
      }
      delays_.push_back(delay);
    }
  }

  // The deleted samples count again (for the σ the deletion cost); the residuals there
  // are taken as 0, so only the information matrix of such an evaluation means anything.
  void IgnoreDeletions(bool ignore) { ignore_deletions_ = ignore; }
  bool masked() const { return masked_; }

  int num_variables() const override { return map_.size; }

  bool Evaluate(const Eigen::VectorXd& p, bool derivatives, LikelihoodPoint* out,
                std::string* message) override {
    last_point_valid_ = false;
    Unpack(p);
    // Simulate every segment and collect residuals.
    Eigen::MatrixXd residual_sum = Eigen::MatrixXd::Zero(ny_, ny_);
    const bool exact = options_.sensitivities == OutputErrorOptions::Sensitivities::kExact;
    for (size_t s = 0; s < segments_.size(); ++s) {
      const bool carry = derivatives && exact;
      const SimulationStatus status = simulator_.Simulate(
          segments_[s], theta_, x0_[s], &outputs_[s], carry ? &patterns_[s] : nullptr,
          carry ? &sensitivities_[s] : nullptr);
      if (!status.ok) {
        if (message) *message = status.message;
        return false;
      }
      if (derivatives && !exact && !ForwardDifferences(s, message)) return false;
      if (!delays_.empty()) ApplyDelays(s, carry);
      residuals_[s] = segments_[s].measurements - outputs_[s];
      if (Used(s) != nullptr) residuals_[s].array() *= Used(s)->array();
      residual_sum.noalias() += residuals_[s] * residuals_[s].transpose();
    }
    const double n = static_cast<double>(total_samples_);
    if (options_.noise != NoiseCovariance::kGiven) {
      noise_ = residual_sum / n;
      if (options_.noise == NoiseCovariance::kEstimatedDiagonal) {
        noise_ = Eigen::MatrixXd(noise_.diagonal().asDiagonal());
      }
      if (masked_) {
        // R_ii over the samples of output i that remain (a diagonal R: CheckInputs).
        for (int i = 0; i < ny_; ++i) {
          // An output with nothing left adds nothing (R_ii = 1, N_i = 0).
          noise_(i, i) = used_count_[i] > 0.0 ? residual_sum(i, i) / used_count_[i] : 1.0;
        }
      }
    }
    Eigen::LLT<Eigen::MatrixXd> llt(noise_);
    if (llt.info() != Eigen::Success || !noise_.allFinite()) {
      if (message) {
        *message =
            "the residual covariance R is singular: an output is reproduced exactly "
            "(is a measured channel a copy of an input?) or is constant";
      }
      return false;
    }
    const Eigen::MatrixXd l = llt.matrixL();
    double log_det = 0.0;
    for (int i = 0; i < ny_; ++i) log_det += 2.0 * std::log(l(i, i));
    out->noise_determinant =
        options_.noise == NoiseCovariance::kGiven ? std::nan("") : std::exp(log_det);
    // Whitened residuals ṽ = L⁻¹ v give vᵀ R⁻¹ v = ṽᵀ ṽ.
    double weighted = 0.0;
    if (options_.noise == NoiseCovariance::kGiven) {
      for (size_t s = 0; s < segments_.size(); ++s) {
        const Eigen::MatrixXd w = llt.matrixL().solve(residuals_[s]);
        weighted += w.squaredNorm();
      }
    } else {
      weighted = n * ny_;  // Σ vᵀ R̂⁻¹ v = N ny for the relaxed R̂ (diagonal or full)
    }
    out->cost = 0.5 * weighted + 0.5 * n * log_det;
    if (masked_) {
      // Each output's sums run over its N_i remaining samples: ½ Σ_i N_i (v̄_i + ln R_ii).
      double log_term = 0.0;
      for (int i = 0; i < ny_; ++i) log_term += used_count_[i] * std::log(noise_(i, i));
      if (options_.noise != NoiseCovariance::kGiven) weighted = used_count_.sum();
      out->cost = 0.5 * weighted + 0.5 * log_term;
    }
    if (!derivatives) return true;

    out->gradient.setZero(map_.size);
    out->information.setZero(map_.size, map_.size);
    const Eigen::MatrixXd l_inverse =
        l.triangularView<Eigen::Lower>().solve(Eigen::MatrixXd::Identity(ny_, ny_));
    const bool diagonal =
        options_.noise == NoiseCovariance::kEstimatedDiagonal ||
        (noise_ - Eigen::MatrixXd(noise_.diagonal().asDiagonal())).cwiseAbs().maxCoeff() == 0.0;
    for (size_t s = 0; s < segments_.size(); ++s) {
      Eigen::MatrixXd& sens = sensitivities_[s];  // (N ny) × ns, whitened in place
      const int ns = static_cast<int>(sens.cols());
      if (ns == 0) continue;  // nothing free in this segment (e.g. a prediction)
      const int count = segments_[s].num_samples();
      Eigen::MatrixXd white_residuals = residuals_[s];
      const Eigen::MatrixXd* used = ignore_deletions_ ? nullptr : Used(s);
      if (diagonal && used != nullptr) {
        const Eigen::VectorXd w = l_inverse.diagonal();
        for (int k = 0; k < count; ++k) {
          sens.middleRows(static_cast<Eigen::Index>(k) * ny_, ny_).array().colwise() *=
              w.array() * used->col(k).array();
        }
        white_residuals.array().colwise() *= w.array();
      } else if (diagonal) {
        const Eigen::VectorXd w = l_inverse.diagonal();
        for (int k = 0; k < count; ++k) {
          sens.middleRows(static_cast<Eigen::Index>(k) * ny_, ny_).array().colwise() *= w.array();
        }
        white_residuals.array().colwise() *= w.array();
      } else {
        for (int k = 0; k < count; ++k) {
          auto block = sens.middleRows(static_cast<Eigen::Index>(k) * ny_, ny_);
          block = (l_inverse * block).eval();
        }
        white_residuals = l_inverse * residuals_[s];
      }
      const Eigen::Map<const Eigen::VectorXd> v(white_residuals.data(), white_residuals.size());
      Eigen::MatrixXd m_seg = Eigen::MatrixXd::Zero(ns, ns);
      m_seg.selfadjointView<Eigen::Lower>().rankUpdate(sens.transpose());
      m_seg = m_seg.selfadjointView<Eigen::Lower>();
      const Eigen::VectorXd g_seg = -(sens.transpose() * v);
      // Scatter into the variable space.
      const std::vector<int>& index = map_.columns[s];
      for (int a = 0; a < ns; ++a) {
        out->gradient[index[a]] += g_seg[a];
        for (int b = 0; b < ns; ++b) out->information(index[a], index[b]) += m_seg(a, b);
      }
    }
    // sensitivities_ now hold L⁻¹ ∂y/∂p; SensitivityBlocks undoes it when needed.
    whitening_ = l_inverse;
    last_point_ = p;
    last_point_valid_ = true;
    return true;
  }

  // FVSysID's sensitivities (Jategaonkar 2015, §4.5): one perturbed simulation per
  // variable, (y(p + δ_j e_j) − y(p)) / δ_j with δ_j = step · |p_j| (step when p_j = 0).
  bool ForwardDifferences(size_t s, std::string* message) {
    const SensitivityPattern& pattern = patterns_[s];
    const int ns = pattern.size();
    const int count = segments_[s].num_samples();
    sensitivities_[s].resize(static_cast<Eigen::Index>(count) * ny_, ns);
    const double step = options_.sensitivity_step;
    for (int c = 0; c < ns; ++c) {
      Eigen::VectorXd theta = theta_;
      Eigen::VectorXd x0 = x0_[s];
      double* value = c < static_cast<int>(pattern.parameters.size())
                          ? &theta[pattern.parameters[c]]
                          : &x0[pattern.initial_states[c - pattern.parameters.size()]];
      const double delta = *value != 0.0 ? step * std::abs(*value) : step;
      *value += delta;
      const SimulationStatus status = simulator_.Simulate(segments_[s], theta, x0, &perturbed_);
      if (!status.ok) {
        if (message) *message = "forward-difference sensitivity: " + status.message;
        return false;
      }
      const Eigen::MatrixXd difference = (perturbed_ - outputs_[s]) / delta;
      sensitivities_[s].col(c) =
          Eigen::Map<const Eigen::VectorXd>(difference.data(), difference.size());
    }
    return true;
  }

  // The use mask of segment s, or null when every sample is used.
  const Eigen::MatrixXd* Used(size_t s) const {
    return deletes_[s] ? &segments_[s].output_used : nullptr;
  }

  // The instrument time delays: output i seen τ late, z_i(t_k) = y_i(t_k − τ), by cubic
  // (Catmull-Rom) interpolation of the simulated samples, held at the first (last)
  // sample before (after) the record. The sensitivities are interpolated with the same
  // weights, and the delay's own is −(1/Δt) times the interpolant's derivative: both
  // exact for the interpolated output.
  void ApplyDelays(size_t s, bool derivatives) {
    const Segment& segment = segments_[s];
    const int count = segment.num_samples();
    const double dt = segment.sample_time_s;
    Eigen::MatrixXd& sens = sensitivities_[s];
    const Eigen::Index ns = derivatives ? sens.cols() : 0;
    for (const Delay& d : delays_) {
      const Eigen::RowVectorXd y = outputs_[s].row(d.output);
      Eigen::MatrixXd rows(count, ns);
      for (int k = 0; k < count && ns > 0; ++k) {
        rows.row(k) = sens.row(static_cast<Eigen::Index>(k) * ny_ + d.output);
      }
      const double shift = theta_[d.parameter] / dt;
      for (int k = 0; k < count; ++k) {
        double u = k - shift;
        bool clamped = false;
        if (u <= 0.0 || u >= count - 1) {
          clamped = true;
          u = u <= 0.0 ? 0.0 : count - 1;
        }
        int m = std::min(static_cast<int>(std::floor(u)), count - 2);
        if (count < 2) m = 0;
        const double f = count < 2 ? 0.0 : u - m;
        const int i0 = std::max(m - 1, 0), i1 = m, i2 = std::min(m + 1, count - 1),
                  i3 = std::min(m + 2, count - 1);
        const double f2 = f * f, f3 = f2 * f;
        const double w0 = -0.5 * f + f2 - 0.5 * f3, w1 = 1.0 - 2.5 * f2 + 1.5 * f3,
                     w2 = 0.5 * f + 2.0 * f2 - 1.5 * f3, w3 = -0.5 * f2 + 0.5 * f3;
        outputs_[s](d.output, k) = w0 * y[i0] + w1 * y[i1] + w2 * y[i2] + w3 * y[i3];
        if (ns == 0) continue;
        const Eigen::Index row = static_cast<Eigen::Index>(k) * ny_ + d.output;
        sens.row(row) =
            w0 * rows.row(i0) + w1 * rows.row(i1) + w2 * rows.row(i2) + w3 * rows.row(i3);
        if (d.column[s] >= 0) {
          const double d0 = -0.5 + 2.0 * f - 1.5 * f2, d1 = -5.0 * f + 4.5 * f2,
                       d2 = 0.5 + 4.0 * f - 4.5 * f2, d3 = -f + 1.5 * f2;
          const double slope = d0 * y[i0] + d1 * y[i1] + d2 * y[i2] + d3 * y[i3];
          sens(row, d.column[s]) = clamped ? 0.0 : -slope / dt;
        }
      }
    }
  }

  // Writes θ and the initial states from the variable vector p.
  void Unpack(const Eigen::VectorXd& p) {
    x0_.resize(segments_.size());
    for (size_t j = 0; j < map_.free_parameters.size(); ++j) {
      theta_[map_.free_parameters[j]] = p[j];
    }
    for (size_t s = 0; s < segments_.size(); ++s) {
      x0_[s] = segments_[s].initial_state;
      for (size_t i = 0; i < map_.free_states[s].size(); ++i) {
        x0_[s][map_.free_states[s][i]] = p[map_.state_offset[s] + i];
      }
    }
  }

  // True when the buffers (outputs, residuals, sensitivities, R) belong to p.
  bool HoldsDerivativesAt(const Eigen::VectorXd& p) const {
    return last_point_valid_ && last_point_.size() == p.size() && last_point_ == p;
  }

  const Eigen::VectorXd& theta() const { return theta_; }
  const std::vector<Eigen::VectorXd>& initial_states() const { return x0_; }
  const std::vector<Eigen::MatrixXd>& outputs() const { return outputs_; }
  const std::vector<Eigen::MatrixXd>& residuals() const { return residuals_; }
  const Eigen::MatrixXd& noise() const { return noise_; }
  int total_samples() const { return total_samples_; }

  // The output sensitivities of segment s from the last evaluation with derivatives,
  // whitened (L⁻¹ ∂y/∂p, deleted samples zero), (N · ny) × ns, and the L of the whitening:
  // ∂y/∂p = L · whitened.
  const Eigen::MatrixXd& whitened_sensitivities(size_t s) const { return sensitivities_[s]; }
  Eigen::MatrixXd Unwhitening() const {
    return whitening_.triangularView<Eigen::Lower>().solve(Eigen::MatrixXd::Identity(ny_, ny_));
  }

 private:
  const std::vector<Segment>& segments_;
  const VariableMap& map_;
  const OutputErrorOptions& options_;
  Simulator simulator_;
  Eigen::VectorXd theta_;
  std::vector<Eigen::VectorXd> x0_;
  std::vector<SensitivityPattern> patterns_;
  std::vector<Eigen::MatrixXd> outputs_, residuals_, sensitivities_;
  Eigen::MatrixXd noise_;
  Eigen::MatrixXd whitening_;
  Eigen::MatrixXd perturbed_;
  Eigen::VectorXd last_point_;
  bool last_point_valid_ = false;
  int ny_;
  int total_samples_ = 0;
  // Deleted samples: whether any segment has a mask, the samples each output keeps, and
  // whether an evaluation counts the deleted ones again (IgnoreDeletions).
  bool masked_ = false;
  std::vector<bool> deletes_;  // per segment: its mask deletes a sample
  bool ignore_deletions_ = false;
  Eigen::VectorXd used_count_;
  struct Delay {
    int output = -1;
    int parameter = -1;
    std::vector<int> column;  // per segment, the delay's sensitivity column; -1: held
  };
  std::vector<Delay> delays_;
};

void CheckInputs(const Model& model, const ParameterSet& parameters,
                 const std::vector<Segment>& segments, const OutputErrorOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw InputError("output-error options: " + error);
  parameters.CheckAgainst(model.signature().parameters);
  if (segments.empty()) throw InputError("output error: no segments given");
  for (const Segment& s : segments) CheckSegment(s, model.signature());
  if (options.noise == NoiseCovariance::kGiven &&
      options.noise_covariance.rows() != model.num_outputs()) {
    throw InputError("output-error options: noise_covariance is " +
                     std::to_string(options.noise_covariance.rows()) + "x" +
                     std::to_string(options.noise_covariance.cols()) + " but the model has " +
                     std::to_string(model.num_outputs()) + " outputs");
  }
  bool masked = false;
  for (const Segment& s : segments) {
    if (s.output_used.size() == 0) continue;
    masked = masked || (s.output_used.array() == 0.0).any();
    if (s.output_used.rows() != model.num_outputs() || s.output_used.cols() != s.num_samples()) {
      throw InputError("segment '" + s.name + "': the use mask is " +
                       std::to_string(s.output_used.rows()) + "x" +
                       std::to_string(s.output_used.cols()) + " for " +
                       std::to_string(model.num_outputs()) + " outputs and " +
                       std::to_string(s.num_samples()) + " samples");
    }
  }
  const bool full_r = options.noise == NoiseCovariance::kEstimatedFull ||
                      (options.noise == NoiseCovariance::kGiven &&
                       !(options.noise_covariance -
                         Eigen::MatrixXd(options.noise_covariance.diagonal().asDiagonal()))
                            .isZero(0.0));
  if (masked && full_r) {
    throw InputError(
        "output error: deleted samples (failed channels, missing samples, wild points) need a "
        "diagonal R; this case has noise = \"" +
        std::string(ToString(options.noise)) + "\" with a full covariance");
  }
  if (!model.output_delays().empty()) {
    if (options.stabilised()) {
      throw InputError(
          "output error: an instrument time delay cannot be estimated with a stabilisation "
          "gain (the feedback would need the delayed output inside the simulation)");
    }
    if (options.sensitivities == OutputErrorOptions::Sensitivities::kForwardDifference) {
      throw InputError(
          "output error: an instrument time delay needs sensitivities = \"exact\" (the "
          "forward differences of FVSysID do not carry the delay)");
    }
  }
  if (options.stabilised() && (options.stabilisation_gain.rows() != model.num_states() ||
                               options.stabilisation_gain.cols() != model.num_outputs())) {
    throw InputError("output-error options: stabilisation_gain is " +
                     std::to_string(options.stabilisation_gain.rows()) + "x" +
                     std::to_string(options.stabilisation_gain.cols()) + " but the model has " +
                     std::to_string(model.num_states()) + " states and " +
                     std::to_string(model.num_outputs()) + " outputs");
  }
}

std::vector<VariablePrior> MapPriors(const ParameterSet& parameters, const VariableMap& map) {
  std::vector<VariablePrior> out;
  for (const GaussianPrior& prior : parameters.priors()) {
    // Priors on fixed parameters drop out: keep the marginal of the free ones.
    std::vector<int> keep, variables;
    for (size_t a = 0; a < prior.names.size(); ++a) {
      const int j = parameters.IndexOrThrow(prior.names[a]);
      for (size_t v = 0; v < map.free_parameters.size(); ++v) {
        if (map.free_parameters[v] == j) {
          keep.push_back(static_cast<int>(a));
          variables.push_back(static_cast<int>(v));
        }
      }
    }
    if (keep.empty()) continue;
    const int m = static_cast<int>(keep.size());
    Eigen::MatrixXd covariance(m, m);
    Eigen::VectorXd mean(m);
    for (int a = 0; a < m; ++a) {
      mean[a] = prior.mean[keep[a]];
      for (int b = 0; b < m; ++b) covariance(a, b) = prior.covariance(keep[a], keep[b]);
    }
    Eigen::LLT<Eigen::MatrixXd> llt(covariance);
    if (llt.info() != Eigen::Success) {
      throw InputError("prior on '" + prior.names.front() + "' is not positive definite");
    }
    VariablePrior vp;
    vp.indices = variables;
    vp.mean = mean;
    vp.information = llt.solve(Eigen::MatrixXd::Identity(m, m));
    out.push_back(vp);
  }
  return out;
}

// The free variables' start values, bounds and labels: the free parameters, then each
// segment's free initial states.
struct StartPoint {
  Eigen::VectorXd start, lower, upper;
  std::vector<std::string> labels;
};

StartPoint FreeVariables(const Model& model, const ParameterSet& parameters,
                         const std::vector<Segment>& segments, const VariableMap& map) {
  const int n = map.size;
  StartPoint sp;
  sp.start.resize(n);
  sp.lower.resize(n);
  sp.upper.resize(n);
  sp.labels.resize(n);
  const ModelSignature& sig = model.signature();
  for (size_t v = 0; v < map.free_parameters.size(); ++v) {
    const Parameter& p = parameters[map.free_parameters[v]];
    sp.start[v] = p.value;
    sp.lower[v] = p.lower;
    sp.upper[v] = p.upper;
    sp.labels[v] = p.name;
  }
  for (size_t s = 0; s < segments.size(); ++s) {
    for (size_t i = 0; i < map.free_states[s].size(); ++i) {
      const int v = map.state_offset[s] + static_cast<int>(i);
      const int state = map.free_states[s][i];
      sp.start[v] = segments[s].initial_state[state];
      sp.lower[v] = -std::numeric_limits<double>::infinity();
      sp.upper[v] = std::numeric_limits<double>::infinity();
      sp.labels[v] = "x0[" + segments[s].name + "]." + sig.states[state];
    }
  }
  return sp;
}

// The NLopt start search when options.start_search asks for it (always, or when the
// likelihood fails at the given start); replaces sp->start when it finds one and returns
// what it did, for the summary's warnings.
std::vector<std::string> SearchStartIfAsked(Likelihood& likelihood,
                                            const std::vector<VariablePrior>& priors,
                                            const OutputErrorOptions& options, StartPoint* sp) {
  std::vector<std::string> search_notes;
  if (options.start_search.mode != StartSearchOptions::Mode::kOff && sp->start.size() > 0) {
    bool search = options.start_search.mode == StartSearchOptions::Mode::kAlways;
    std::string why;
    if (!search) {
      LikelihoodPoint at_start;
      search = !likelihood.Evaluate(sp->start, false, &at_start, &why);
    }
    if (search) {
      const StartSearchResult found =
          SearchStart(likelihood, sp->start, sp->lower, sp->upper, priors, options.start_search);
      if (found.found) {
        sp->start = found.point;
        search_notes.push_back("start values replaced by the NLopt start search (" + found.message +
                               ")" + (why.empty() ? "" : "; at the given start values " + why));
      } else {
        search_notes.push_back("the NLopt start search found no usable start: " + found.message);
      }
    }
  }
  return search_notes;
}

// The default start rescue (start_search = "on-failure"): when the fit from the given
// start values stops where the point is not an estimate (FalseConvergenceReason), the
// NLopt start search runs and the fit is repeated from what it finds; the repeat is kept
// when it reaches a lower cost. Returns the notes for the summary.
std::vector<std::string> RescueFalseConvergence(Likelihood& likelihood,
                                                const std::vector<VariablePrior>& priors,
                                                const OutputErrorOptions& options, StartPoint* sp,
                                                GaussNewtonSummary* gn) {
  if (options.start_search.mode != StartSearchOptions::Mode::kOnFailure || sp->start.size() == 0 ||
      (gn->termination != TerminationType::kConverged &&
       gn->termination != TerminationType::kNoDescent)) {
    return {};
  }
  const InformationInverse inverse =
      InvertInformation(gn->final_point.information, options.optimizer.rank_threshold);
  const std::string why =
      FalseConvergenceReason(inverse.ok ? inverse.rank : 0, static_cast<int>(sp->start.size()),
                             gn->final_cost, gn->final_point.noise_determinant);
  if (why.empty()) return {};
  const std::string first = "the fit from the given start values stopped where " + why;
  const StartSearchResult found =
      SearchStart(likelihood, sp->start, sp->lower, sp->upper, priors, options.start_search);
  if (!found.found)
    return {first + "; the NLopt start search found no usable start: " + found.message};
  GaussNewtonSummary again =
      MinimizeGaussNewton(likelihood, found.point, sp->lower, sp->upper, priors, options.optimizer);
  if (again.termination == TerminationType::kModelFailure || !(again.final_cost < gn->final_cost)) {
    return {first + "; the fit from the NLopt start search (" + found.message +
            ") reached no lower cost and is not kept"};
  }
  *gn = std::move(again);
  sp->start = found.point;
  return {first + "; it was repeated from the NLopt start search (" + found.message + ")"};
}

// Every initial-state element of every segment, at the values the likelihood holds.
void AppendInitialStateRows(const ModelSignature& sig, const std::vector<Segment>& segments,
                            const std::vector<Eigen::VectorXd>& initial_states,
                            std::vector<ParameterEstimate>* rows) {
  for (size_t s = 0; s < segments.size(); ++s) {
    for (int i = 0; i < sig.num_states(); ++i) {
      ParameterEstimate e;
      e.kind = ParameterEstimate::Kind::kInitialState;
      e.name = sig.states[i];
      e.segment = segments[s].name;
      e.start_value = segments[s].initial_state[i];
      e.value = initial_states[s][i];
      e.free = !segments[s].initial_state_free.empty() && segments[s].initial_state_free[i];
      rows->push_back(e);
    }
  }
}

// The coloured-residual correction (Morelli & Klein) of the covariance over the reported
// variables, and the corrected σ of those with a Cramér-Rao σ.
void AddColouredResidualCorrection(const OutputErrorLikelihood& likelihood,
                                   const std::vector<Segment>& segments, const VariableMap& map,
                                   const ModelSignature& sig,
                                   const std::function<ParameterEstimate&(int)>& estimate_for,
                                   EstimationSummary* out) {
  const int n = map.size;
  const Eigen::MatrixXd r_inverse = out->noise_covariance.llt().solve(
      Eigen::MatrixXd::Identity(sig.num_outputs(), sig.num_outputs()));
  // The sensitivities are read whitened, in place: with ∂y/∂p = L S̃, the score
  // Σ_i S_iᵀ R⁻¹ v_{i+τ} of (27) is Σ_i S̃_iᵀ u_{i+τ} with u = Lᵀ R⁻¹ v.
  const Eigen::MatrixXd residual_weight = likelihood.Unwhitening().transpose() * r_inverse;
  const Eigen::MatrixXd identity = Eigen::MatrixXd::Identity(sig.num_outputs(), sig.num_outputs());
  // Per manoeuvre, then combined: each segment's bracket over its own sensitivity columns
  // (the free parameters and its own initial states and instrument terms), scattered into
  // the variables; the other segments' columns of a segment are zero and add nothing.
  Eigen::MatrixXd middle = Eigen::MatrixXd::Zero(n, n);
  for (size_t s = 0; s < segments.size(); ++s) {
    const Eigen::MatrixXd& whitened = likelihood.whitened_sensitivities(s);
    const int ns = static_cast<int>(whitened.cols());
    const Eigen::MatrixXd weighted = residual_weight * likelihood.residuals()[s];
    const ResidualSequence sequence{&weighted, &whitened, true};
    const Eigen::MatrixXd lag_sum = ColouredResidualLagSum(sequence, identity, ns);
    const std::vector<int>& columns = map.columns[s];
    for (int a = 0; a < ns; ++a) {
      for (int b = 0; b < ns; ++b) middle(columns[a], columns[b]) += lag_sum(a, b);
    }
  }
  const Eigen::MatrixXd corrected = out->covariance * middle * out->covariance.transpose();
  out->corrected_covariance = 0.5 * (corrected + corrected.transpose());
  for (int v = 0; v < n; ++v) {
    ParameterEstimate& e = estimate_for(v);
    if (std::isfinite(e.cramer_rao_sigma) && out->corrected_covariance(v, v) >= 0.0) {
      e.corrected_sigma = std::sqrt(out->corrected_covariance(v, v));
    }
  }
}

// What the deleted samples cost: the Cramér-Rao σ at the solution as they would be had
// the deleted samples been measured (the information matrix with them counted), next to
// the σ without them; a warning names the parameters whose σ grew by half or more and
// those the deletion left unidentifiable.
void AddDeletionCost(OutputErrorLikelihood* likelihood, const Eigen::VectorXd& solution,
                     const std::vector<VariablePrior>& priors, const OutputErrorOptions& options,
                     const std::function<ParameterEstimate&(int)>& estimate_for,
                     EstimationSummary* out) {
  LikelihoodPoint all;
  std::string message;
  likelihood->IgnoreDeletions(true);
  const bool ok = likelihood->Evaluate(solution, true, &all, &message);
  likelihood->IgnoreDeletions(false);
  if (!ok) return;
  AddPriors(priors, solution, true, &all);
  ReportDeletionCost(all.information, options.optimizer.rank_threshold, estimate_for, out);
}

// Stabilised output error: the gain in the summary, and what it means for the estimates.
void AddStabilisationNote(const Eigen::MatrixXd& gain, const ModelSignature& sig,
                          EstimationSummary* out) {
  out->stabilisation_gain = gain;
  out->stabilisation_states = sig.states;
  const std::string k = "the output-feedback gain " + out->StabilisationGainText();
  if (out->method == EstimationKind::kPrediction) {
    out->warnings.push_back(
        "the prediction is stabilised by " + k +
        " (x_k <- x_k + K (z_k - y_k)): its outputs are fed back from the measurements, not "
        "an open-loop prediction");
    return;
  }
  out->warnings.push_back(
      "stabilised output error: the estimates are conditional on " + k +
      ", held, not estimated; the feedback pulls the simulation toward the data, a bias that "
      "grows with K: use the smallest gain that keeps the simulation bounded (Jategaonkar "
      "2015, ch. 9), and filter error (method = \"filter-error\") when the record has "
      "turbulence");
}

EstimationSummary Run(const Model& model, const ParameterSet& parameters,
                      const std::vector<Segment>& segments, const OutputErrorOptions& options,
                      EstimationKind method) {
  const auto started = std::chrono::steady_clock::now();
  CheckInputs(model, parameters, segments, options);
  const VariableMap map = MapVariables(model, parameters, segments);
  OutputErrorLikelihood likelihood(model, parameters, segments, map, options);

  const int n = map.size;
  StartPoint sp = FreeVariables(model, parameters, segments, map);
  const ModelSignature& sig = model.signature();
  const std::vector<VariablePrior> priors = MapPriors(parameters, map);

  const std::vector<std::string> search_notes =
      SearchStartIfAsked(likelihood, priors, options, &sp);
  const Eigen::VectorXd& lower = sp.lower;
  const Eigen::VectorXd& upper = sp.upper;
  const std::vector<std::string>& labels = sp.labels;

  GaussNewtonSummary gn =
      MinimizeGaussNewton(likelihood, sp.start, lower, upper, priors, options.optimizer);
  const std::vector<std::string> rescue_notes =
      RescueFalseConvergence(likelihood, priors, options, &sp, &gn);

  EstimationSummary out;
  out.method = method == EstimationKind::kOutputError && options.stabilised()
                   ? EstimationKind::kStabilisedOutputError
                   : method;
  out.noise_covariance_source = options.noise == NoiseCovariance::kGiven
                                    ? NoiseCovarianceSource::kGiven
                                    : NoiseCovarianceSource::kRelaxed;
  RecordOptimizerRun(gn, &out);
  out.free_labels = labels;
  out.output_names = sig.outputs;
  out.warnings = search_notes;
  out.warnings.insert(out.warnings.end(), rescue_notes.begin(), rescue_notes.end());
  if (options.stabilised()) AddStabilisationNote(options.stabilisation_gain, sig, &out);
  AddRecordPlausibilityWarnings(segments, sig, &out);
  for (const Segment& s : segments) out.segment_names.push_back(s.name);

  // Re-evaluate at the solution so that the likelihood's buffers (outputs,
  // residuals, sensitivities, R) belong to it.
  LikelihoodPoint final_point = gn.final_point;
  std::string message;
  bool final_ok = gn.termination != TerminationType::kModelFailure;
  if (final_ok && !likelihood.HoldsDerivativesAt(gn.solution)) {
    final_ok = likelihood.Evaluate(gn.solution, true, &final_point, &message);
    if (final_ok) AddPriors(priors, gn.solution, true, &final_point);
  }
  likelihood.Unpack(gn.solution);

  // Estimates table.
  AppendParameterRows(parameters, likelihood.theta(), &out.parameters);
  AppendInitialStateRows(sig, segments, likelihood.initial_states(), &out.initial_states);
  auto estimate_for = [&](int v) -> ParameterEstimate& {
    if (v < static_cast<int>(map.free_parameters.size())) {
      return out.parameters[map.free_parameters[v]];
    }
    for (size_t s = segments.size(); s-- > 0;) {
      if (v >= map.state_offset[s]) {
        return out
            .initial_states[s * sig.num_states() + map.free_states[s][v - map.state_offset[s]]];
      }
    }
    return out.parameters.front();  // unreachable
  };

  if (!final_ok) {
    if (out.message.empty()) out.message = message;
    out.wall_time_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    return out;
  }

  out.noise_covariance = likelihood.noise();
  out.noise_determinant = out.noise_covariance.determinant();
  out.model_outputs = likelihood.outputs();
  out.num_samples = likelihood.total_samples();
  out.information = final_point.information;

  CramerRaoInputs bounds;
  bounds.information = &final_point.information;
  bounds.solution = &gn.solution;
  bounds.lower = &lower;
  bounds.upper = &upper;
  bounds.at_bound = &gn.at_bound;
  bounds.labels = &labels;
  bounds.rank_threshold = options.optimizer.rank_threshold;
  bounds.sparse_threshold = options.optimizer.sparse_threshold;
  bounds.correlation_warning = options.correlation_warning;
  bounds.rank_in_direction_warning = true;
  bounds.estimate_for = estimate_for;
  const bool inverted = AddCramerRaoBounds(bounds, &out);

  if (options.coloured_residual_correction && inverted && n > 0) {
    AddColouredResidualCorrection(likelihood, segments, map, sig, estimate_for, &out);
  }

  AddOutputFit(segments, likelihood.outputs(), sig.outputs, options.fit_max_lag, &out);
  AddColouredResidualWarnings(&out);
  if (likelihood.masked() && inverted && n > 0) {
    AddDeletionCost(&likelihood, gn.solution, priors, options, estimate_for, &out);
  }
  JudgeConvergence(&out);
  if (!out.converged()) {
    out.warnings.push_back("the estimator did not converge: " + out.message);
  }
  out.wall_time_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  return out;
}

}  // namespace

struct OutputErrorProblem::Impl {
  Impl(const Model& model, const ParameterSet& p, std::vector<Segment> s,
       const OutputErrorOptions& o)
      : parameters(p),
        segments(std::move(s)),
        options(o),
        map((CheckInputs(model, parameters, segments, options),
             MapVariables(model, parameters, segments))),
        likelihood(model, parameters, segments, map, options) {
    const int n = map.size;
    start.resize(n);
    lower.resize(n);
    upper.resize(n);
    labels.resize(n);
    for (size_t v = 0; v < map.free_parameters.size(); ++v) {
      const Parameter& q = parameters[map.free_parameters[v]];
      start[v] = q.value;
      lower[v] = q.lower;
      upper[v] = q.upper;
      labels[v] = q.name;
    }
    for (size_t seg = 0; seg < segments.size(); ++seg) {
      for (size_t i = 0; i < map.free_states[seg].size(); ++i) {
        const int v = map.state_offset[seg] + static_cast<int>(i);
        start[v] = segments[seg].initial_state[map.free_states[seg][i]];
        lower[v] = -std::numeric_limits<double>::infinity();
        upper[v] = std::numeric_limits<double>::infinity();
        labels[v] =
            "x0[" + segments[seg].name + "]." + model.signature().states[map.free_states[seg][i]];
      }
    }
  }
  ParameterSet parameters;
  std::vector<Segment> segments;
  OutputErrorOptions options;
  VariableMap map;
  OutputErrorLikelihood likelihood;
  Eigen::VectorXd start, lower, upper;
  std::vector<std::string> labels;
};

OutputErrorProblem::OutputErrorProblem(const Model& model, const ParameterSet& parameters,
                                       std::vector<Segment> segments,
                                       const OutputErrorOptions& options)
    : impl_(std::make_unique<Impl>(model, parameters, std::move(segments), options)) {}
OutputErrorProblem::~OutputErrorProblem() = default;
Likelihood& OutputErrorProblem::likelihood() { return impl_->likelihood; }
const Eigen::VectorXd& OutputErrorProblem::start() const { return impl_->start; }
const Eigen::VectorXd& OutputErrorProblem::lower() const { return impl_->lower; }
const Eigen::VectorXd& OutputErrorProblem::upper() const { return impl_->upper; }
const std::vector<std::string>& OutputErrorProblem::labels() const { return impl_->labels; }

namespace {

// Marks the samples whose residual exceeds `gate` robust σ of their output (1.4826 × the
// median absolute residual over the samples still used) as wild in *segments; returns
// how many it added.
int DeleteWildPoints(const EstimationSummary& fit, const ModelSignature& sig, double gate,
                     std::vector<Segment>* segments) {
  const int ny = sig.num_outputs();
  int added = 0;
  for (int i = 0; i < ny; ++i) {
    std::vector<double> magnitudes;
    for (size_t s = 0; s < segments->size(); ++s) {
      const Segment& seg = (*segments)[s];
      for (int k = 0; k < seg.num_samples(); ++k) {
        if (seg.output_used.size() != 0 && seg.output_used(i, k) == 0.0) continue;
        magnitudes.push_back(std::abs(seg.measurements(i, k) - fit.model_outputs[s](i, k)));
      }
    }
    if (magnitudes.size() < 10) continue;
    std::nth_element(magnitudes.begin(), magnitudes.begin() + magnitudes.size() / 2,
                     magnitudes.end());
    const double sigma = 1.4826 * magnitudes[magnitudes.size() / 2];
    if (!(sigma > 0.0)) continue;
    for (size_t s = 0; s < segments->size(); ++s) {
      Segment& seg = (*segments)[s];
      const int count = seg.num_samples();
      if (seg.output_used.size() == 0) seg.output_used = Eigen::MatrixXd::Ones(ny, count);
      DeletedSamples* open = nullptr;
      for (int k = 0; k < count; ++k) {
        const bool wild =
            seg.output_used(i, k) != 0.0 &&
            std::abs(seg.measurements(i, k) - fit.model_outputs[s](i, k)) > gate * sigma;
        if (!wild) {
          open = nullptr;
          continue;
        }
        seg.output_used(i, k) = 0.0;
        seg.measurements(i, k) = 0.0;  // a deleted measurement is 0 (CheckSegment)
        ++added;
        if (open != nullptr) {
          open->end_s = seg.time_s[k];
          ++open->samples;
          continue;
        }
        DeletedSamples d;
        d.channel = sig.outputs[i];
        d.output = i;
        d.reason = "wild";
        d.begin_s = d.end_s = seg.time_s[k];
        d.samples = 1;
        seg.deleted.push_back(d);
        open = &seg.deleted.back();
      }
    }
  }
  return added;
}

}  // namespace

EstimationSummary EstimateOutputError(const Model& model, const ParameterSet& parameters,
                                      const std::vector<Segment>& segments,
                                      const OutputErrorOptions& options) {
  EstimationSummary out = Run(model, parameters, segments, options, EstimationKind::kOutputError);
  if (options.wild_point_gate == 0.0) return out;
  // Wild points: delete, refit from the estimate, until none is new.
  constexpr int kMaxRounds = 5;
  std::vector<Segment> working = segments;
  int rounds = 0, total = 0;
  bool settled = false;
  while (out.converged() && rounds < kMaxRounds) {
    const int added = DeleteWildPoints(out, model.signature(), options.wild_point_gate, &working);
    if (added == 0) {
      settled = true;
      break;
    }
    ++rounds;
    total += added;
    ParameterSet from_estimate;
    for (int j = 0; j < parameters.size(); ++j) {
      Parameter p = parameters[j];
      p.value = std::clamp(out.parameters[j].value, p.lower, p.upper);
      from_estimate.Add(p);
    }
    for (const GaussianPrior& g : parameters.priors()) from_estimate.AddPrior(g);
    for (size_t s = 0; s < working.size(); ++s) {
      for (int i = 0; i < model.num_states(); ++i) {
        working[s].initial_state[i] = out.initial_states[s * model.num_states() + i].value;
      }
    }
    out = Run(model, from_estimate, working, options, EstimationKind::kOutputError);
  }
  // The table's start values are the case's, not the last round's.
  for (int j = 0; j < parameters.size(); ++j) out.parameters[j].start_value = parameters[j].value;
  for (size_t s = 0; s < segments.size(); ++s) {
    for (int i = 0; i < model.num_states(); ++i) {
      out.initial_states[s * model.num_states() + i].start_value = segments[s].initial_state[i];
    }
  }
  if (total == 0 && (settled || !out.converged())) return out;
  char buffer[200];
  std::snprintf(buffer, sizeof(buffer),
                "wild-point deletion (gate %.3g robust sigma): %d sample%s deleted in %d "
                "refit%s",
                options.wild_point_gate, total, total == 1 ? "" : "s", rounds,
                rounds == 1 ? "" : "s");
  out.warnings.push_back(std::string(buffer) +
                         (settled || !out.converged()
                              ? ""
                              : "; still finding new ones after the last refit (the gate may be "
                                "too tight for these residuals)"));
  return out;
}

EstimationSummary PredictOutputError(const Model& model, const ParameterSet& parameters,
                                     const std::vector<Segment>& segments,
                                     const OutputErrorOptions& options) {
  ParameterSet held;
  for (Parameter p : parameters.parameters()) {
    p.free = false;
    held.Add(p);
  }
  return Run(model, held, segments, options, EstimationKind::kPrediction);
}

}  // namespace mlid
