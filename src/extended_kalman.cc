// SPDX-License-Identifier: Apache-2.0
#include "mlid/extended_kalman.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/QR>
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
  const int nx = model.num_states(), ny = model.num_outputs(), np = model.num_parameters();
  const int n = segment.num_samples();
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
  if (n > 1 && !(segment.sample_time_s > 0.0)) {
    throw InputError("RunExtendedKalmanFilter: segment '" + segment.name +
                     "' has sample_time_s = " + std::to_string(segment.sample_time_s));
  }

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

  auto stop = [&](ExtendedKalmanStatus status, int k, int channel, const std::string& what) {
    r.status = status;
    r.failed_sample = k;
    r.failed_time_s = (k >= 0 && k < n) ? segment.time_s[k] : kNaN;
    r.failed_channel = channel;
    r.message = At(segment, k) + what;
    return r;
  };
  std::string why;
  if (!IsSemidefinite(measurement_noise, options.semidefinite_tolerance, &why)) {
    return stop(ExtendedKalmanStatus::kInvalidCovariance, -1, -1, "measurement_noise R " + why);
  }
  if (!IsSemidefinite(initial_covariance, options.semidefinite_tolerance, &why)) {
    return stop(ExtendedKalmanStatus::kInvalidCovariance, -1, -1, "initial_covariance P0 " + why);
  }
  if (!process_noise_input.allFinite()) {
    return stop(ExtendedKalmanStatus::kInvalidCovariance, -1, -1,
                "process_noise_input F is not finite");
  }
  if (!parameters.allFinite() || !initial_state.allFinite()) {
    return stop(ExtendedKalmanStatus::kModelFailure, -1, -1,
                "the parameters or the initial state are not finite");
  }

  OneStepMap map(model, options.integrator);
  ModelEvaluator& evaluator = map.evaluator();
  const Eigen::MatrixXd ffT = process_noise_input * process_noise_input.transpose();
  const Eigen::MatrixXd q_first_order = ffT * segment.sample_time_s;
  const Eigen::MatrixXd identity = Eigen::MatrixXd::Identity(nx, nx);
  Eigen::VectorXd x = initial_state, y(ny), nu(ny), white(ny);
  Eigen::MatrixXd p_pred = initial_covariance, p(nx, nx), c(ny, nx), b(ny, ny), k_gain(nx, ny),
                  i_kc(nx, nx), phi(nx, nx), a(nx, nx), pct(nx, ny);
  Eigen::LLT<Eigen::MatrixXd> llt(ny);
  std::vector<int> run(ny, 0);
  ModelPoint point;
  point.parameters = parameters.data();
  point.constants = segment.constants.size() ? segment.constants.data() : nullptr;
  ModelJacobians jac_h;
  jac_h.wrt_state = c.data();
  const double t0 = n > 0 ? segment.time_s[0] : 0.0;
  double nis_sum = 0.0;

  for (int k = 0; k < n; ++k) {
    r.predicted_states.col(k) = x;
    r.predicted_covariances.push_back(p_pred);
    const auto z = segment.measurements.col(k);
    if (!z.allFinite() || (segment.inputs.rows() > 0 && !segment.inputs.col(k).allFinite())) {
      return stop(ExtendedKalmanStatus::kModelFailure, k, -1,
                  "a measurement or input is not finite");
    }
    point.time_s = segment.time_s[k] - t0;
    point.state = x.data();
    point.input = segment.inputs.col(k).data();
    if (!evaluator.Outputs(point, y.data(), jac_h) || !y.allFinite() || !c.allFinite()) {
      return stop(ExtendedKalmanStatus::kModelFailure, k, -1,
                  "the output equations gave a non-finite value");
    }
    r.predicted_outputs.col(k) = y;
    nu = z - y;
    pct.noalias() = p_pred * c.transpose();
    b.noalias() = c * pct;
    b += measurement_noise;
    Symmetrize(b);
    llt.compute(b);
    if (llt.info() != Eigen::Success || !(llt.rcond() > kEpsilon)) {
      int worst = 0;
      b.diagonal().minCoeff(&worst);
      return stop(ExtendedKalmanStatus::kDiverged, k, worst,
                  "the innovation covariance B = C P⁻ Cᵀ + R is not positive definite (smallest "
                  "diagonal in channel '" +
                      model.signature().outputs[worst] + "')");
    }
    white = llt.matrixL().solve(nu);
    const double nis = white.squaredNorm();
    const double log_det = 2.0 * llt.matrixLLT().diagonal().array().log().sum();
    r.cost += 0.5 * (nis + log_det);
    nis_sum += nis;
    r.innovations.col(k) = nu;
    r.normalised_innovation_squared[k] = nis;
    for (int i = 0; i < ny; ++i) {
      const double normalised = nu[i] / std::sqrt(b(i, i));
      r.normalised_innovations(i, k) = normalised;
      const double ratio = normalised * normalised;
      if (ratio > options.innovation_ratio_threshold) ++r.innovation_ratio_exceedances[i];
      run[i] = ratio > options.divergence_ratio ? run[i] + 1 : 0;
      if (run[i] >= options.divergence_samples) {
        std::ostringstream os;
        os << "the filter diverged: channel '" << model.signature().outputs[i]
           << "' has innovation test ratio ν²/B = " << ratio << " > " << options.divergence_ratio
           << " on " << run[i] << " consecutive samples";
        return stop(ExtendedKalmanStatus::kDiverged, k, i, os.str());
      }
    }
    r.innovation_covariances.push_back(b);
    k_gain = llt.solve(pct.transpose()).transpose();  // P⁻ Cᵀ B⁻¹
    r.gains.push_back(k_gain);
    x.noalias() += k_gain * nu;
    i_kc = identity;
    i_kc.noalias() -= k_gain * c;
    if (options.joseph_form) {
      a.noalias() = i_kc * p_pred;
      p.noalias() = a * i_kc.transpose();
      pct.noalias() = k_gain * measurement_noise;
      p.noalias() += pct * k_gain.transpose();
    } else {
      p.noalias() = i_kc * p_pred;
    }
    Symmetrize(p);
    if (!x.allFinite() || !p.allFinite()) {
      return stop(ExtendedKalmanStatus::kDiverged, k, -1,
                  "the filtered state or its covariance is not finite");
    }
    r.filtered_states.col(k) = x;
    r.filtered_covariances.push_back(p);
    if (k + 1 == n) break;

    // Prediction to sample k + 1.
    Eigen::MatrixXd q = q_first_order;
    if (options.process_noise_discretization == ProcessNoiseDiscretization::kVanLoan &&
        process_noise_input.cols() > 0) {
      ModelJacobians jac_f;
      jac_f.wrt_state = a.data();
      Eigen::VectorXd xdot(nx);
      if (!evaluator.Dynamics(point, xdot.data(), jac_f) || !a.allFinite()) {
        return stop(ExtendedKalmanStatus::kModelFailure, k, -1,
                    "the state equations gave a non-finite value");
      }
      q = DiscretizeLinearSystem(a, Eigen::MatrixXd(nx, 0), process_noise_input,
                                 segment.sample_time_s)
              .process_noise;
    }
    double fail_time = kNaN;
    if (!map.Step(segment, k, parameters.data(), &x, &phi, &fail_time)) {
      std::ostringstream os;
      os << "the state equations gave a non-finite value at t = " << fail_time << " s";
      return stop(ExtendedKalmanStatus::kModelFailure, k, -1, os.str());
    }
    r.transitions.push_back(phi);
    a.noalias() = phi * p;
    p_pred.noalias() = a * phi.transpose();
    p_pred += q;
    Symmetrize(p_pred);
    if (!x.allFinite() || !p_pred.allFinite()) {
      return stop(ExtendedKalmanStatus::kDiverged, k + 1, -1,
                  "the predicted state or its covariance is not finite");
    }
  }
  r.mean_normalised_innovation_squared = n > 0 ? nis_sum / n : 0.0;
  r.log_likelihood = -r.cost - 0.5 * n * ny * std::log(kTwoPi);
  if (!options.smooth || n == 0) return r;

  // Rauch-Tung-Striebel backward pass.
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
      return stop(ExtendedKalmanStatus::kDiverged, k, -1,
                  "the smoothed state or its covariance is not finite");
    }
  }
  r.smoothed = true;
  return r;
}

}  // namespace mlid
