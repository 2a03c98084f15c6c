// SPDX-License-Identifier: Apache-2.0
#include "mlid/extended_kalman.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/QR>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <memory>
#include <sstream>

#include "mlid/error.h"
#include "mlid/kalman.h"

namespace mlid {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kEpsilon = std::numeric_limits<double>::epsilon();
constexpr double kTwoPi = 6.283185307179586476925286766559;

std::string SizeOf(const Eigen::MatrixXd& m) {
  return std::to_string(m.rows()) + " × " + std::to_string(m.cols());
}

void Symmetrize(Eigen::MatrixXd& m) {
  for (Eigen::Index j = 0; j < m.cols(); ++j) {
    for (Eigen::Index i = j + 1; i < m.rows(); ++i) {
      const double mean = 0.5 * (m(i, j) + m(j, i));
      m(i, j) = mean;
      m(j, i) = mean;
    }
  }
}

bool IsSemidefinite(const Eigen::MatrixXd& m, double tolerance, std::string* why) {
  if (!m.allFinite()) {
    *why = "is not finite";
    return false;
  }
  if (m.size() == 0) return true;
  const double scale = m.cwiseAbs().maxCoeff();
  if ((m - m.transpose()).cwiseAbs().maxCoeff() > std::max(tolerance, 1e-12) * scale) {
    *why = "is not symmetric";
    return false;
  }
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> solver(m, Eigen::EigenvaluesOnly);
  if (solver.info() != Eigen::Success) {
    *why = "has no symmetric eigendecomposition";
    return false;
  }
  const double smallest = solver.eigenvalues().minCoeff();
  if (smallest < -tolerance * solver.eigenvalues().cwiseAbs().maxCoeff()) {
    std::ostringstream os;
    os << "is not positive semi-definite (smallest eigenvalue " << smallest << ")";
    *why = os.str();
    return false;
  }
  return true;
}

// The integrator's map x_{k+1} = Φ(x_k, u_k, u_{k+1}) and its transition ∂Φ/∂x
// (integrator.h's StepMap, which the simulation and the filters share), with its own
// evaluator.
class OneStepMap {
 public:
  OneStepMap(const Model& model, const IntegratorOptions& options)
      : evaluator_(model.NewEvaluator()),
        map_(options, model.num_states()),
        nx_(model.num_states()) {
    evaluator_->SetDimensions(model.num_states(), model.num_outputs(), model.num_parameters());
    no_direction_.assign(model.num_parameters(), -1);
  }

  ModelEvaluator& evaluator() { return *evaluator_; }

  // Advances x (nx) over [t_k, t_k + dt] and, when `jacobian` is given, writes ∂Φ/∂x
  // (nx × nx) there. False when f fails; *fail_time is then the stage time.
  bool Step(const Segment& segment, int k, const double* parameters, Eigen::VectorXd* x,
            Eigen::MatrixXd* jacobian, double* fail_time) {
    if (jacobian) jacobian->setIdentity(nx_, nx_);
    return map_.Step(*evaluator_, segment, k, parameters, no_direction_.data(), x, jacobian,
                     fail_time);
  }

 private:
  std::unique_ptr<ModelEvaluator> evaluator_;
  StepMap map_;
  int nx_;
  std::vector<int> no_direction_;
};

std::string At(const Segment& segment, int k) {
  std::ostringstream os;
  os << "segment '" << segment.name << "': ";
  if (k >= 0 && k < segment.num_samples()) {
    os << "at t = " << segment.time_s[k] << " s (sample " << k << "): ";
  }
  return os.str();
}

}  // namespace

const char* ToString(ExtendedKalmanStatus status) {
  switch (status) {
    case ExtendedKalmanStatus::kSuccess:
      return "success";
    case ExtendedKalmanStatus::kInvalidCovariance:
      return "invalid covariance";
    case ExtendedKalmanStatus::kDiverged:
      return "diverged";
    case ExtendedKalmanStatus::kModelFailure:
      return "model failure";
  }
  return "unknown";
}

bool ExtendedKalmanOptions::IsValid(std::string* error) const {
  if (!integrator.IsValid(error)) {
    *error = "integrator: " + *error;
    return false;
  }
  if (!(innovation_ratio_threshold > 0.0) || !std::isfinite(innovation_ratio_threshold)) {
    *error = "innovation_ratio_threshold must lie in (0, ∞), got " +
             std::to_string(innovation_ratio_threshold);
    return false;
  }
  if (!(divergence_ratio > innovation_ratio_threshold)) {
    *error = "divergence_ratio must exceed innovation_ratio_threshold (" +
             std::to_string(innovation_ratio_threshold) + "), got " +
             std::to_string(divergence_ratio);
    return false;
  }
  if (divergence_samples < 1 || divergence_samples > 1000000) {
    *error =
        "divergence_samples must lie in [1, 1000000], got " + std::to_string(divergence_samples);
    return false;
  }
  if (!(semidefinite_tolerance >= 0.0 && semidefinite_tolerance < 1.0)) {
    *error =
        "semidefinite_tolerance must lie in [0, 1), got " + std::to_string(semidefinite_tolerance);
    return false;
  }
  return true;
}

std::string ExtendedKalmanResult::BriefReport() const {
  std::ostringstream os;
  os << "Extended Kalman filter: " << ToString(status);
  if (!ok()) os << " (" << message << ")";
  const int processed = ok() ? num_samples : std::max(failed_sample, 0);
  os << "; " << processed << " of " << num_samples << " samples processed"
     << "; cost ½Σ(νᵀB⁻¹ν + ln det B) = " << cost << ", log-likelihood " << log_likelihood
     << "; mean normalised innovation squared " << mean_normalised_innovation_squared
     << " (expected ny = " << innovations.rows() << ")"
     << "; innovation ratios above threshold per channel: [";
  for (size_t i = 0; i < innovation_ratio_exceedances.size(); ++i) {
    os << (i ? ", " : "") << innovation_ratio_exceedances[i];
  }
  os << "]" << (smoothed ? "; smoothed." : ".");
  return os.str();
}

namespace {

// The sizes of the inputs against the model's; throws InputError naming the input.
void CheckSizes(const Model& model, const Segment& segment, const Eigen::VectorXd& parameters,
                const Eigen::MatrixXd& process_noise_input,
                const Eigen::MatrixXd& measurement_noise, const Eigen::VectorXd& initial_state,
                const Eigen::MatrixXd& initial_covariance) {
  const int nx = model.num_states(), ny = model.num_outputs(), np = model.num_parameters();
  auto size_error = [&](const char* what, const Eigen::MatrixXd& m, const std::string& expected) {
    throw InputError("RunExtendedKalmanFilter (segment '" + segment.name + "'): " + what + " is " +
                     SizeOf(m) + ", expected " + expected);
  };
  if (parameters.size() != np) size_error("parameters", parameters, std::to_string(np) + " × 1");
  if (process_noise_input.rows() != nx) {
    size_error("process_noise_input F", process_noise_input,
               "nx × nq = " + std::to_string(nx) + " × nq");
  }
  if (measurement_noise.rows() != ny || measurement_noise.cols() != ny) {
    size_error("measurement_noise R", measurement_noise,
               std::to_string(ny) + " × " + std::to_string(ny));
  }
  if (initial_state.size() != nx) {
    size_error("initial_state", initial_state, std::to_string(nx) + " × 1");
  }
  if (initial_covariance.rows() != nx || initial_covariance.cols() != nx) {
    size_error("initial_covariance P0", initial_covariance,
               std::to_string(nx) + " × " + std::to_string(nx));
  }
  if (segment.num_samples() > 1 && !(segment.sample_time_s > 0.0)) {
    throw InputError("RunExtendedKalmanFilter: segment '" + segment.name +
                     "' has sample_time_s = " + std::to_string(segment.sample_time_s));
  }
}

// A result of n samples with every history NaN (filled as the filter reaches them).
ExtendedKalmanResult EmptyResult(int nx, int ny, int n) {
  ExtendedKalmanResult r;
  r.num_samples = n;
  r.predicted_states.setConstant(nx, n, kNaN);
  r.filtered_states.setConstant(nx, n, kNaN);
  r.predicted_outputs.setConstant(ny, n, kNaN);
  r.innovations.setConstant(ny, n, kNaN);
  r.normalised_innovations.setConstant(ny, n, kNaN);
  r.normalised_innovation_squared.setConstant(n, kNaN);
  r.innovation_ratio_exceedances.assign(ny, 0);
  r.predicted_covariances.reserve(n);
  r.filtered_covariances.reserve(n);
  r.innovation_covariances.reserve(n);
  r.gains.reserve(n);
  r.transitions.reserve(n > 0 ? n - 1 : 0);
  return r;
}

// Marks *r as stopped at sample k (−1: before the first) and channel (−1: none); false.
bool Stop(const Segment& segment, ExtendedKalmanStatus status, int k, int channel,
          const std::string& what, ExtendedKalmanResult* r) {
  const int n = segment.num_samples();
  r->status = status;
  r->failed_sample = k;
  r->failed_time_s = (k >= 0 && k < n) ? segment.time_s[k] : kNaN;
  r->failed_channel = channel;
  r->message = At(segment, k) + what;
  return false;
}

// R and P0 positive semi-definite, F, θ and x0 finite; false (and *r stopped) otherwise.
bool CheckValues(const Segment& segment, const Eigen::VectorXd& parameters,
                 const Eigen::MatrixXd& process_noise_input,
                 const Eigen::MatrixXd& measurement_noise, const Eigen::VectorXd& initial_state,
                 const Eigen::MatrixXd& initial_covariance, double semidefinite_tolerance,
                 ExtendedKalmanResult* r) {
  std::string why;
  if (!IsSemidefinite(measurement_noise, semidefinite_tolerance, &why)) {
    return Stop(segment, ExtendedKalmanStatus::kInvalidCovariance, -1, -1,
                "measurement_noise R " + why, r);
  }
  if (!IsSemidefinite(initial_covariance, semidefinite_tolerance, &why)) {
    return Stop(segment, ExtendedKalmanStatus::kInvalidCovariance, -1, -1,
                "initial_covariance P0 " + why, r);
  }
  if (!process_noise_input.allFinite()) {
    return Stop(segment, ExtendedKalmanStatus::kInvalidCovariance, -1, -1,
                "process_noise_input F is not finite", r);
  }
  if (!parameters.allFinite() || !initial_state.allFinite()) {
    return Stop(segment, ExtendedKalmanStatus::kModelFailure, -1, -1,
                "the parameters or the initial state are not finite", r);
  }
  return true;
}

// The forward pass: at each sample the measurement update (innovation, its covariance B,
// the gain and the filtered state), then the prediction to the next sample. It fills
// the histories, the cost and the exceedance counts of the result it is given.
class ForwardPass {
 public:
  ForwardPass(const Model& model, const Segment& segment, const Eigen::VectorXd& parameters,
              const Eigen::MatrixXd& process_noise_input, const Eigen::MatrixXd& measurement_noise,
              const ExtendedKalmanOptions& options, ExtendedKalmanResult* result)
      : model_(model),
        segment_(segment),
        parameters_(parameters),
        process_noise_input_(process_noise_input),
        measurement_noise_(measurement_noise),
        options_(options),
        r_(*result),
        nx_(model.num_states()),
        ny_(model.num_outputs()),
        n_(segment.num_samples()),
        map_(model, options.integrator),
        evaluator_(map_.evaluator()),
        ffT_(process_noise_input * process_noise_input.transpose()),
        q_first_order_(ffT_ * segment.sample_time_s),
        identity_(Eigen::MatrixXd::Identity(nx_, nx_)),
        y_(ny_),
        nu_(ny_),
        white_(ny_),
        p_(nx_, nx_),
        c_(ny_, nx_),
        b_(ny_, ny_),
        k_gain_(nx_, ny_),
        i_kc_(nx_, nx_),
        phi_(nx_, nx_),
        a_(nx_, nx_),
        pct_(nx_, ny_),
        llt_(ny_),
        run_(ny_, 0),
        t0_(n_ > 0 ? segment.time_s[0] : 0.0) {
    point_.parameters = parameters.data();
    point_.constants = segment.constants.size() ? segment.constants.data() : nullptr;
    jac_h_.wrt_state = c_.data();
  }

  // Filters every sample from x0 and P0 (the prediction at the first sample); false
  // when the model fails or the filter diverges (the result then says where).
  bool Run(const Eigen::VectorXd& initial_state, const Eigen::MatrixXd& initial_covariance) {
    x_ = initial_state;
    p_pred_ = initial_covariance;
    for (int k = 0; k < n_; ++k) {
      if (!Update(k)) return false;
      if (k + 1 == n_) break;
      if (!Predict(k)) return false;
    }
    r_.mean_normalised_innovation_squared = n_ > 0 ? nis_sum_ / n_ : 0.0;
    r_.log_likelihood = -r_.cost - 0.5 * used_ * std::log(kTwoPi);
    return true;
  }

 private:
  bool Stop(ExtendedKalmanStatus status, int k, int channel, const std::string& what) {
    return mlid::Stop(segment_, status, k, channel, what, &r_);
  }

  // The measurement update at sample k: x̂_k⁻ and P_k⁻ in x_ and p_pred_ become x̂_k and
  // P_k (x_ and p_).
  bool Update(int k) {
    r_.predicted_states.col(k) = x_;
    r_.predicted_covariances.push_back(p_pred_);
    const auto z = segment_.measurements.col(k);
    if (!z.allFinite() || (segment_.inputs.rows() > 0 && !segment_.inputs.col(k).allFinite())) {
      return Stop(ExtendedKalmanStatus::kModelFailure, k, -1,
                  "a measurement or input is not finite");
    }
    point_.time_s = segment_.time_s[k] - t0_;
    point_.state = x_.data();
    point_.input = segment_.inputs.col(k).data();
    if (!evaluator_.Outputs(point_, y_.data(), jac_h_) || !y_.allFinite() || !c_.allFinite()) {
      return Stop(ExtendedKalmanStatus::kModelFailure, k, -1,
                  "the output equations gave a non-finite value");
    }
    r_.predicted_outputs.col(k) = y_;
    nu_ = z - y_;
    // Deleted samples (Segment::output_used): the update uses the outputs present at k
    // only. A deleted output o gets C_o = 0, ν_o = 0 and R's row and column o replaced by
    // e_o: B is block-diagonal with B_oo = 1, K's column o is 0, and the sample's term
    // ½ (νᵀ B⁻¹ ν + ln det B) is that of the present outputs (B_S = C_S P⁻ C_Sᵀ + R_SS).
    deleted_.clear();
    for (int o = 0; o < ny_ && segment_.output_used.size() != 0; ++o) {
      if (segment_.output_used(o, k) == 0.0) deleted_.push_back(o);
    }
    const Eigen::MatrixXd* noise = &measurement_noise_;
    if (!deleted_.empty()) {
      noise_k_ = measurement_noise_;
      for (int o : deleted_) {
        c_.row(o).setZero();
        nu_[o] = 0.0;
        noise_k_.row(o).setZero();
        noise_k_.col(o).setZero();
        noise_k_(o, o) = 1.0;
      }
      noise = &noise_k_;
    }
    used_ += ny_ - static_cast<int>(deleted_.size());
    pct_.noalias() = p_pred_ * c_.transpose();
    b_.noalias() = c_ * pct_;
    b_ += *noise;
    Symmetrize(b_);
    llt_.compute(b_);
    if (llt_.info() != Eigen::Success || !(llt_.rcond() > kEpsilon)) {
      int worst = 0;
      b_.diagonal().minCoeff(&worst);
      return Stop(ExtendedKalmanStatus::kDiverged, k, worst,
                  "the innovation covariance B = C P⁻ Cᵀ + R is not positive definite (smallest "
                  "diagonal in channel '" +
                      model_.signature().outputs[worst] + "')");
    }
    if (!ScoreInnovation(k)) return false;
    r_.innovation_covariances.push_back(b_);
    k_gain_ = llt_.solve(pct_.transpose()).transpose();  // P⁻ Cᵀ B⁻¹
    r_.gains.push_back(k_gain_);
    x_.noalias() += k_gain_ * nu_;
    i_kc_ = identity_;
    i_kc_.noalias() -= k_gain_ * c_;
    if (options_.joseph_form) {
      a_.noalias() = i_kc_ * p_pred_;
      p_.noalias() = a_ * i_kc_.transpose();
      pct_.noalias() = k_gain_ * (*noise);
      p_.noalias() += pct_ * k_gain_.transpose();
    } else {
      p_.noalias() = i_kc_ * p_pred_;
    }
    Symmetrize(p_);
    if (!x_.allFinite() || !p_.allFinite()) {
      return Stop(ExtendedKalmanStatus::kDiverged, k, -1,
                  "the filtered state or its covariance is not finite");
    }
    r_.filtered_states.col(k) = x_;
    r_.filtered_covariances.push_back(p_);
    return true;
  }

  // The cost, NIS and normalised innovations of ν_k (B factored in llt_), the exceedance
  // counts and the divergence test.
  bool ScoreInnovation(int k) {
    white_ = llt_.matrixL().solve(nu_);
    const double nis = white_.squaredNorm();
    const double log_det = 2.0 * llt_.matrixLLT().diagonal().array().log().sum();
    r_.cost += 0.5 * (nis + log_det);
    nis_sum_ += nis;
    r_.innovations.col(k) = nu_;
    r_.normalised_innovation_squared[k] = nis;
    for (int o : deleted_) {
      // Not used: no innovation, no ratio (the histories hold NaN there).
      r_.innovations(o, k) = kNaN;
    }
    for (int i = 0; i < ny_; ++i) {
      if (std::find(deleted_.begin(), deleted_.end(), i) != deleted_.end()) {
        run_[i] = 0;
        continue;
      }
      const double normalised = nu_[i] / std::sqrt(b_(i, i));
      r_.normalised_innovations(i, k) = normalised;
      const double ratio = normalised * normalised;
      if (ratio > options_.innovation_ratio_threshold) ++r_.innovation_ratio_exceedances[i];
      run_[i] = ratio > options_.divergence_ratio ? run_[i] + 1 : 0;
      if (run_[i] >= options_.divergence_samples) {
        std::ostringstream os;
        os << "the filter diverged: channel '" << model_.signature().outputs[i]
           << "' has innovation test ratio ν²/B = " << ratio << " > " << options_.divergence_ratio
           << " on " << run_[i] << " consecutive samples";
        return Stop(ExtendedKalmanStatus::kDiverged, k, i, os.str());
      }
    }
    return true;
  }

  // The prediction from sample k to k + 1: x̂_k, P_k (x_, p_) become x̂_{k+1}⁻, P_{k+1}⁻.
  bool Predict(int k) {
    Eigen::MatrixXd q = q_first_order_;
    if (options_.process_noise_discretization == ProcessNoiseDiscretization::kVanLoan &&
        process_noise_input_.cols() > 0) {
      ModelJacobians jac_f;
      jac_f.wrt_state = a_.data();
      Eigen::VectorXd xdot(nx_);
      if (!evaluator_.Dynamics(point_, xdot.data(), jac_f) || !a_.allFinite()) {
        return Stop(ExtendedKalmanStatus::kModelFailure, k, -1,
                    "the state equations gave a non-finite value");
      }
      q = DiscretizeLinearSystem(a_, Eigen::MatrixXd(nx_, 0), process_noise_input_,
                                 segment_.sample_time_s)
              .process_noise;
    }
    double fail_time = kNaN;
    if (!map_.Step(segment_, k, parameters_.data(), &x_, &phi_, &fail_time)) {
      std::ostringstream os;
      os << "the state equations gave a non-finite value at t = " << fail_time << " s";
      return Stop(ExtendedKalmanStatus::kModelFailure, k, -1, os.str());
    }
    r_.transitions.push_back(phi_);
    a_.noalias() = phi_ * p_;
    p_pred_.noalias() = a_ * phi_.transpose();
    p_pred_ += q;
    Symmetrize(p_pred_);
    if (!x_.allFinite() || !p_pred_.allFinite()) {
      return Stop(ExtendedKalmanStatus::kDiverged, k + 1, -1,
                  "the predicted state or its covariance is not finite");
    }
    return true;
  }

  const Model& model_;
  const Segment& segment_;
  const Eigen::VectorXd& parameters_;
  const Eigen::MatrixXd& process_noise_input_;
  const Eigen::MatrixXd& measurement_noise_;
  const ExtendedKalmanOptions& options_;
  ExtendedKalmanResult& r_;
  const int nx_, ny_, n_;
  OneStepMap map_;
  ModelEvaluator& evaluator_;
  const Eigen::MatrixXd ffT_;
  const Eigen::MatrixXd q_first_order_;
  const Eigen::MatrixXd identity_;
  Eigen::VectorXd x_, y_, nu_, white_;
  Eigen::MatrixXd p_pred_, p_, c_, b_, k_gain_, i_kc_, phi_, a_, pct_;
  Eigen::LLT<Eigen::MatrixXd> llt_;
  std::vector<int> run_;
  ModelPoint point_;
  ModelJacobians jac_h_;
  const double t0_;
  double nis_sum_ = 0.0;
  // The outputs deleted at the current sample, R with them replaced, and the count of
  // the (sample, output) pairs used.
  std::vector<int> deleted_;
  Eigen::MatrixXd noise_k_;
  int used_ = 0;
};

// The Rauch-Tung-Striebel backward pass over the filtered result *r (n ≥ 1 samples);
// false (and *r stopped) when a smoothed value is not finite.
bool SmoothBackward(const Segment& segment, ExtendedKalmanResult* result) {
  ExtendedKalmanResult& r = *result;
  const int n = r.num_samples;
  const Eigen::Index nx = r.filtered_states.rows();
  r.smoothed_states = r.filtered_states;
  r.smoothed_covariances.assign(n, Eigen::MatrixXd());
  r.smoothed_covariances[n - 1] = r.filtered_covariances[n - 1];
  Eigen::MatrixXd gain_t(nx, nx), phi_p(nx, nx), gain(nx, nx), tmp(nx, nx);
  Eigen::LLT<Eigen::MatrixXd> llt_x(nx);
  for (int k = n - 2; k >= 0; --k) {
    const Eigen::MatrixXd& pk = r.filtered_covariances[k];
    const Eigen::MatrixXd& p_next = r.predicted_covariances[k + 1];
    phi_p.noalias() = r.transitions[k] * pk;
    llt_x.compute(p_next);
    if (llt_x.info() == Eigen::Success && llt_x.rcond() > 1e3 * kEpsilon) {
      gain_t = llt_x.solve(phi_p);
    } else {
      // P_{k+1}⁻ = Φ P_k Φᵀ + Q holds Φ P_k in its range: the pseudo-inverse is exact.
      Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(p_next);
      gain_t = cod.solve(phi_p);
    }
    gain = gain_t.transpose();
    r.smoothed_states.col(k).noalias() +=
        gain * (r.smoothed_states.col(k + 1) - r.predicted_states.col(k + 1));
    tmp.noalias() = gain * (r.smoothed_covariances[k + 1] - p_next);
    r.smoothed_covariances[k] = pk;
    r.smoothed_covariances[k].noalias() += tmp * gain.transpose();
    Symmetrize(r.smoothed_covariances[k]);
    if (!r.smoothed_states.col(k).allFinite() || !r.smoothed_covariances[k].allFinite()) {
      return Stop(segment, ExtendedKalmanStatus::kDiverged, k, -1,
                  "the smoothed state or its covariance is not finite", result);
    }
  }
  r.smoothed = true;
  return true;
}

}  // namespace

ExtendedKalmanResult RunExtendedKalmanFilter(const Model& model, const Segment& segment,
                                             const Eigen::VectorXd& parameters,
                                             const Eigen::MatrixXd& process_noise_input,
                                             const Eigen::MatrixXd& measurement_noise,
                                             const Eigen::VectorXd& initial_state,
                                             const Eigen::MatrixXd& initial_covariance,
                                             const ExtendedKalmanOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw InputError("ExtendedKalmanOptions: " + error);
  CheckSegment(segment, model.signature());
  CheckSizes(model, segment, parameters, process_noise_input, measurement_noise, initial_state,
             initial_covariance);
  ExtendedKalmanResult r =
      EmptyResult(model.num_states(), model.num_outputs(), segment.num_samples());
  if (!CheckValues(segment, parameters, process_noise_input, measurement_noise, initial_state,
                   initial_covariance, options.semidefinite_tolerance, &r)) {
    return r;
  }
  ForwardPass forward(model, segment, parameters, process_noise_input, measurement_noise, options,
                      &r);
  if (!forward.Run(initial_state, initial_covariance)) return r;
  if (!options.smooth || r.num_samples == 0) return r;
  SmoothBackward(segment, &r);
  return r;
}

}  // namespace mlid
