// SPDX-License-Identifier: Apache-2.0
#include "mlid/kalman.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <unsupported/Eigen/MatrixFunctions>

#include "mlid/error.h"

namespace mlid {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kEpsilon = std::numeric_limits<double>::epsilon();
constexpr double kTwoPi = 6.283185307179586476925286766559;

std::string SizeOf(const Eigen::MatrixXd& m) {
  return std::to_string(m.rows()) + " × " + std::to_string(m.cols());
}

std::string Sample(int k) { return "sample " + std::to_string(k) + ": "; }

// m ← ½ (m + mᵀ) in place, without a temporary (the per-sample loop does not allocate).
void Symmetrize(Eigen::MatrixXd& m) {
  for (Eigen::Index j = 0; j < m.cols(); ++j) {
    for (Eigen::Index i = j + 1; i < m.rows(); ++i) {
      const double mean = 0.5 * (m(i, j) + m(j, i));
      m(i, j) = mean;
      m(j, i) = mean;
    }
  }
}

Eigen::MatrixXd Symmetrized(const Eigen::MatrixXd& m) {
  Eigen::MatrixXd s = m;
  Symmetrize(s);
  return s;
}

// Checks that m is finite, symmetric and positive semi-definite within a relative
// tolerance; on failure says why in *why. `solver` is preallocated scratch.
bool IsSemidefinite(const Eigen::MatrixXd& m, double tolerance,
                    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>& solver, std::string* why) {
  if (!m.allFinite()) {
    *why = "is not finite";
    return false;
  }
  if (m.size() == 0) return true;
  const double scale = m.cwiseAbs().maxCoeff();
  const double asymmetry = (m - m.transpose()).cwiseAbs().maxCoeff();
  if (asymmetry > std::max(tolerance, 1e-12) * scale) {
    std::ostringstream os;
    os << "is not symmetric (largest |m_ij − m_ji| = " << asymmetry << ")";
    *why = os.str();
    return false;
  }
  solver.compute(m, Eigen::EigenvaluesOnly);
  if (solver.info() != Eigen::Success) {
    *why = "has no symmetric eigendecomposition";
    return false;
  }
  const double smallest = solver.eigenvalues().minCoeff();
  const double largest = solver.eigenvalues().cwiseAbs().maxCoeff();
  if (smallest < -tolerance * largest) {
    std::ostringstream os;
    os << "is not positive semi-definite (smallest eigenvalue " << smallest << ")";
    *why = os.str();
    return false;
  }
  return true;
}

// Checks the number of entries and the size of every entry of one list.
bool CheckList(const std::vector<Eigen::MatrixXd>& list, const char* name, bool may_be_empty,
               bool between_samples, int num_samples, Eigen::Index rows, Eigen::Index cols,
               const char* expected, std::string* error) {
  const size_t count = list.size();
  const size_t n = static_cast<size_t>(num_samples);
  const bool count_ok = (count == 0 && may_be_empty) || count == 1 || count == n ||
                        (between_samples && n >= 1 && count == n - 1);
  if (!count_ok) {
    std::ostringstream os;
    os << name << " has " << count << " entries, expected ";
    if (may_be_empty) os << "0 (none), ";
    os << "1 (constant)";
    if (between_samples) os << ", N − 1 = " << (num_samples - 1);
    os << " or N = " << num_samples << " (one per sample)";
    *error = os.str();
    return false;
  }
  for (size_t k = 0; k < count; ++k) {
    if (list[k].rows() != rows || list[k].cols() != cols) {
      std::ostringstream os;
      os << name << "[" << k << "] is " << SizeOf(list[k]) << ", expected " << expected << " = "
         << rows << " × " << cols;
      *error = os.str();
      return false;
    }
  }
  return true;
}

// Spectral radius of a square matrix; NaN when the eigenvalue solver fails.
double SpectralRadius(const Eigen::MatrixXd& m) {
  if (m.size() == 0) return 0.0;
  Eigen::EigenSolver<Eigen::MatrixXd> solver(m, /*computeEigenvectors=*/false);
  if (solver.info() != Eigen::Success) return kNaN;
  return solver.eigenvalues().cwiseAbs().maxCoeff();
}

// Largest real part of the eigenvalues; NaN when the eigenvalue solver fails.
double MaxRealPart(const Eigen::MatrixXd& m) {
  if (m.size() == 0) return -std::numeric_limits<double>::infinity();
  Eigen::EigenSolver<Eigen::MatrixXd> solver(m, /*computeEigenvectors=*/false);
  if (solver.info() != Eigen::Success) return kNaN;
  return solver.eigenvalues().real().maxCoeff();
}

// Smallest eigenvalue of a symmetric matrix relative to its largest |eigenvalue|
// (0 for the zero matrix); NaN when the solver fails.
double RelativeSmallestEigenvalue(const Eigen::MatrixXd& m) {
  if (m.size() == 0) return 0.0;
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> solver(m, Eigen::EigenvaluesOnly);
  if (solver.info() != Eigen::Success) return kNaN;
  const double largest = solver.eigenvalues().cwiseAbs().maxCoeff();
  if (largest == 0.0) return 0.0;
  return solver.eigenvalues().minCoeff() / largest;
}

}  // namespace

// ---------------------------------------------------------------------------------------
// DiscreteLinearSystem
// ---------------------------------------------------------------------------------------

DiscreteLinearSystem DiscreteLinearSystem::Constant(
    const Eigen::MatrixXd& transition, const Eigen::MatrixXd& input,
    const Eigen::MatrixXd& process_noise, const Eigen::MatrixXd& output,
    const Eigen::MatrixXd& feedthrough, const Eigen::MatrixXd& measurement_noise,
    const Eigen::VectorXd& initial_mean, const Eigen::MatrixXd& initial_covariance) {
  DiscreteLinearSystem s;
  s.transition = {transition};
  if (input.size() > 0) s.input = {input};
  s.process_noise = {process_noise};
  s.output = {output};
  if (feedthrough.size() > 0) s.feedthrough = {feedthrough};
  s.measurement_noise = {measurement_noise};
  s.initial_mean = initial_mean;
  s.initial_covariance = initial_covariance;
  return s;
}

int DiscreteLinearSystem::num_inputs() const {
  if (!input.empty()) return static_cast<int>(input[0].cols());
  if (!feedthrough.empty()) return static_cast<int>(feedthrough[0].cols());
  return 0;
}

bool DiscreteLinearSystem::IsValid(int num_samples, int num_inputs, std::string* error) const {
  std::string message;
  const Eigen::Index nx = initial_mean.size();
  const Eigen::Index nu = num_inputs;
  if (num_samples < 1) {
    message = "the record has no samples";
  } else if (nx < 1) {
    message = "initial_mean is empty (nx = 0)";
  } else if (initial_covariance.rows() != nx || initial_covariance.cols() != nx) {
    message = "initial_covariance is " + SizeOf(initial_covariance) +
              ", expected nx × nx = " + std::to_string(nx) + " × " + std::to_string(nx) +
              " (nx from initial_mean)";
  } else if (output.empty()) {
    message = "output has no entries, expected 1 (constant) or N (one per sample)";
  } else {
    const Eigen::Index ny = output[0].rows();
    if (!CheckList(transition, "transition", false, true, num_samples, nx, nx, "nx × nx",
                   &message) ||
        !CheckList(input, "input", true, true, num_samples, nx, nu, "nx × nu", &message) ||
        !CheckList(process_noise, "process_noise", false, true, num_samples, nx, nx, "nx × nx",
                   &message) ||
        !CheckList(output, "output", false, false, num_samples, ny, nx, "ny × nx", &message) ||
        !CheckList(feedthrough, "feedthrough", true, false, num_samples, ny, nu, "ny × nu",
                   &message) ||
        !CheckList(measurement_noise, "measurement_noise", false, false, num_samples, ny, ny,
                   "ny × ny", &message)) {
      // message set by CheckList
    } else if (ny < 1) {
      message = "output[0] has no rows (ny = 0)";
    }
  }
  if (message.empty()) return true;
  if (error) *error = message;
  return false;
}

// ---------------------------------------------------------------------------------------
// Kalman filter
// ---------------------------------------------------------------------------------------

const char* ToString(KalmanStatus status) {
  switch (status) {
    case KalmanStatus::kSuccess:
      return "success";
    case KalmanStatus::kInvalidCovariance:
      return "invalid noise or prior covariance";
    case KalmanStatus::kInnovationCovarianceNotPositiveDefinite:
      return "innovation covariance not positive definite";
    case KalmanStatus::kNonFinite:
      return "non-finite value";
    case KalmanStatus::kFilterFailed:
      return "filter result unusable";
  }
  return "unknown";
}

bool KalmanFilterOptions::IsValid(std::string* error) const {
  std::string message;
  if (!(innovation_ratio_threshold > 0.0) || !std::isfinite(innovation_ratio_threshold)) {
    message = "innovation_ratio_threshold must lie in (0, ∞)";
  } else if (!(semidefinite_tolerance >= 0.0 && semidefinite_tolerance < 1.0)) {
    message = "semidefinite_tolerance must lie in [0, 1)";
  }
  if (message.empty()) return true;
  if (error) *error = message;
  return false;
}

std::string KalmanFilterResult::BriefReport() const {
  std::ostringstream os;
  os << "Kalman filter: " << ToString(status);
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
  os << "].";
  return os.str();
}

namespace {

// One run of the linear filter: the system, its data, the result being written and the
// scratch memory, allocated once. Each step returns false after recording the failure.
class LinearFilterRun {
 public:
  LinearFilterRun(const DiscreteLinearSystem& system, const Eigen::MatrixXd& measurements,
                  const Eigen::MatrixXd& inputs, const KalmanFilterOptions& options)
      : system_(system),
        measurements_(measurements),
        inputs_(inputs),
        options_(options),
        n_(static_cast<int>(measurements.cols())),
        nu_(inputs.size() == 0 ? 0 : static_cast<int>(inputs.rows())),
        nx_(system.num_states()),
        ny_(system.num_outputs()),
        has_input_(nu_ > 0 && !system.input.empty()),
        has_feedthrough_(nu_ > 0 && !system.feedthrough.empty()),
        store_(options.store_covariances),
        tolerance_(options.semidefinite_tolerance),
        mean_pred_(system.initial_mean),
        mean_(nx_),
        innovation_(ny_),
        white_(ny_),
        cov_pred_(system.initial_covariance),
        cov_(nx_, nx_),
        ph_(nx_, ny_),
        b_(ny_, ny_),
        gain_(nx_, ny_),
        gain_t_(ny_, nx_),
        ikh_(nx_, nx_),
        tmp_(nx_, nx_),
        kr_(nx_, ny_),
        llt_(ny_),
        eig_x_(nx_),
        eig_y_(ny_),
        identity_(Eigen::MatrixXd::Identity(nx_, nx_)) {
    r_.num_samples = n_;
    r_.predicted_means.setConstant(nx_, n_, kNaN);
    r_.filtered_means.setConstant(nx_, n_, kNaN);
    r_.innovations.setConstant(ny_, n_, kNaN);
    r_.innovation_ratios.setConstant(ny_, n_, kNaN);
    r_.normalised_innovation_squared.setConstant(n_, kNaN);
    r_.innovation_ratio_exceedances.assign(static_cast<size_t>(ny_), 0);
    if (store_) {
      r_.predicted_covariances.assign(n_, Eigen::MatrixXd::Constant(nx_, nx_, kNaN));
      r_.filtered_covariances.assign(n_, Eigen::MatrixXd::Constant(nx_, nx_, kNaN));
      r_.innovation_covariances.assign(n_, Eigen::MatrixXd::Constant(ny_, ny_, kNaN));
      r_.gains.assign(n_, Eigen::MatrixXd::Constant(nx_, ny_, kNaN));
    }
  }

  KalmanFilterResult Run() {
    std::string why;
    if (!system_.initial_mean.allFinite()) {
      Fail(0, KalmanStatus::kNonFinite, "initial_mean m_0 is not finite");
      return r_;
    }
    if (!IsSemidefinite(system_.initial_covariance, tolerance_, eig_x_, &why)) {
      Fail(0, KalmanStatus::kInvalidCovariance, "initial_covariance P_0 " + why);
      return r_;
    }
    for (int k = 0; k < n_; ++k) {
      if (!CheckSample(k) || !MeasurementUpdate(k)) return r_;
      if (k == n_ - 1) break;
      if (!TimeUpdate(k)) return r_;
    }
    return r_;
  }

 private:
  // The measurements, inputs, H, D and R of sample k are usable.
  bool CheckSample(int k) {
    for (int i = 0; i < ny_; ++i) {
      if (!std::isfinite(measurements_(i, k))) {
        std::ostringstream os;
        os << "measurement z[" << i << "] is " << measurements_(i, k);
        Fail(k, KalmanStatus::kNonFinite, os.str());
        return false;
      }
    }
    for (int i = 0; i < nu_; ++i) {
      if (!std::isfinite(inputs_(i, k))) {
        std::ostringstream os;
        os << "input u[" << i << "] is " << inputs_(i, k);
        Fail(k, KalmanStatus::kNonFinite, os.str());
        return false;
      }
    }
    if (system_.output.size() > 1 || k == 0) {
      if (!system_.Output(k).allFinite()) {
        Fail(k, KalmanStatus::kNonFinite,
             Name("output", "H", system_.output.size(), k) + " is not finite");
        return false;
      }
    }
    if (has_feedthrough_ && (system_.feedthrough.size() > 1 || k == 0) &&
        !system_.Feedthrough(k).allFinite()) {
      Fail(k, KalmanStatus::kNonFinite,
           Name("feedthrough", "D", system_.feedthrough.size(), k) + " is not finite");
      return false;
    }
    if (system_.measurement_noise.size() > 1 || k == 0) {
      std::string why;
      if (!IsSemidefinite(system_.MeasurementNoise(k), tolerance_, eig_y_, &why)) {
        Fail(k, KalmanStatus::kInvalidCovariance,
             Name("measurement_noise", "R", system_.measurement_noise.size(), k) + " " + why);
        return false;
      }
    }
    return true;
  }

  // The update with z_k, its likelihood term and what the result keeps of sample k.
  bool MeasurementUpdate(int k) {
    const Eigen::MatrixXd& h = system_.Output(k);
    const Eigen::MatrixXd& noise = system_.MeasurementNoise(k);
    innovation_ = measurements_.col(k);
    innovation_.noalias() -= h * mean_pred_;
    if (has_feedthrough_) innovation_.noalias() -= system_.Feedthrough(k) * inputs_.col(k);
    ph_.noalias() = cov_pred_ * h.transpose();
    b_ = noise;
    b_.noalias() += h * ph_;
    Symmetrize(b_);
    llt_.compute(b_);
    if (llt_.info() != Eigen::Success || !b_.allFinite()) {
      std::ostringstream os;
      os << "innovation covariance B = H P⁻ Hᵀ + R is not positive definite (smallest diagonal "
         << b_.diagonal().minCoeff()
         << "): the filter has diverged, or a channel without noise observes a state that is "
            "known exactly";
      Fail(k, KalmanStatus::kInnovationCovarianceNotPositiveDefinite, os.str());
      return false;
    }
    double log_det = 0.0;
    for (int i = 0; i < ny_; ++i) log_det += 2.0 * std::log(llt_.matrixLLT()(i, i));
    white_ = innovation_;
    llt_.matrixL().solveInPlace(white_);  // L⁻¹ ν: νᵀ B⁻¹ ν = |L⁻¹ ν|²
    const double nis = white_.squaredNorm();
    gain_t_ = ph_.transpose();
    llt_.solveInPlace(gain_t_);  // B⁻¹ H P⁻ = Kᵀ
    gain_ = gain_t_.transpose();
    mean_ = mean_pred_;
    mean_.noalias() += gain_ * innovation_;
    if (options_.joseph_form) {
      ikh_ = identity_;
      ikh_.noalias() -= gain_ * h;
      tmp_.noalias() = ikh_ * cov_pred_;
      cov_.noalias() = tmp_ * ikh_.transpose();
      kr_.noalias() = gain_ * noise;
      cov_.noalias() += kr_ * gain_.transpose();
    } else {
      cov_ = cov_pred_;
      cov_.noalias() -= gain_ * ph_.transpose();
    }
    Symmetrize(cov_);
    if (!mean_.allFinite() || !cov_.allFinite() || !std::isfinite(nis) || !std::isfinite(log_det)) {
      Fail(k, KalmanStatus::kNonFinite, "the filtered state or its covariance is not finite");
      return false;
    }

    r_.predicted_means.col(k) = mean_pred_;
    r_.filtered_means.col(k) = mean_;
    r_.innovations.col(k) = innovation_;
    for (int i = 0; i < ny_; ++i) {
      const double ratio = innovation_[i] * innovation_[i] / b_(i, i);
      r_.innovation_ratios(i, k) = ratio;
      if (ratio > options_.innovation_ratio_threshold) ++r_.innovation_ratio_exceedances[i];
    }
    r_.normalised_innovation_squared[k] = nis;
    nis_sum_ += nis;
    r_.cost += 0.5 * (nis + log_det);
    if (store_) {
      r_.predicted_covariances[k] = cov_pred_;
      r_.filtered_covariances[k] = cov_;
      r_.innovation_covariances[k] = b_;
      r_.gains[k] = gain_;
    }
    r_.mean_normalised_innovation_squared = nis_sum_ / (k + 1);
    r_.log_likelihood = -r_.cost - 0.5 * (k + 1) * ny_ * std::log(kTwoPi);
    return true;
  }

  // The prediction from sample k to k + 1.
  bool TimeUpdate(int k) {
    const Eigen::MatrixXd& phi = system_.Transition(k);
    const Eigen::MatrixXd& q = system_.ProcessNoise(k);
    if (system_.transition.size() > 1 || k == 0) {
      if (!phi.allFinite()) {
        Fail(k + 1, KalmanStatus::kNonFinite,
             Name("transition", "Φ", system_.transition.size(), k) + " is not finite");
        return false;
      }
    }
    if (has_input_ && (system_.input.size() > 1 || k == 0) && !system_.Input(k).allFinite()) {
      Fail(k + 1, KalmanStatus::kNonFinite,
           Name("input", "Γ", system_.input.size(), k) + " is not finite");
      return false;
    }
    if (system_.process_noise.size() > 1 || k == 0) {
      std::string why;
      if (!IsSemidefinite(q, tolerance_, eig_x_, &why)) {
        Fail(k + 1, KalmanStatus::kInvalidCovariance,
             Name("process_noise", "Q", system_.process_noise.size(), k) + " " + why);
        return false;
      }
    }
    mean_pred_.noalias() = phi * mean_;
    if (has_input_) mean_pred_.noalias() += system_.Input(k) * inputs_.col(k);
    tmp_.noalias() = phi * cov_;
    cov_pred_ = q;
    cov_pred_.noalias() += tmp_ * phi.transpose();
    Symmetrize(cov_pred_);
    if (!mean_pred_.allFinite() || !cov_pred_.allFinite()) {
      Fail(k + 1, KalmanStatus::kNonFinite, "the predicted state or its covariance is not finite");
      return false;
    }
    return true;
  }

  void Fail(int k, KalmanStatus status, const std::string& why) {
    r_.status = status;
    r_.failed_sample = k;
    r_.message = Sample(k) + why;
    // Leave the columns from k on as NaN; keep what was computed before.
    r_.predicted_means.col(k).setConstant(kNaN);
    r_.filtered_means.col(k).setConstant(kNaN);
    r_.innovations.col(k).setConstant(kNaN);
    r_.innovation_ratios.col(k).setConstant(kNaN);
    r_.normalised_innovation_squared[k] = kNaN;
    if (store_) {
      r_.predicted_covariances[k].setConstant(kNaN);
      r_.filtered_covariances[k].setConstant(kNaN);
      r_.innovation_covariances[k].setConstant(kNaN);
      r_.gains[k].setConstant(kNaN);
    }
  }

  // "measurement_noise R_3" or "measurement_noise R" (constant).
  static std::string Name(const char* list, const char* symbol, size_t count, int k) {
    std::string s = std::string(list) + " " + symbol;
    if (count > 1) s += "_" + std::to_string(k);
    return s;
  }

  const DiscreteLinearSystem& system_;
  const Eigen::MatrixXd& measurements_;
  const Eigen::MatrixXd& inputs_;
  const KalmanFilterOptions& options_;
  const int n_, nu_, nx_, ny_;
  const bool has_input_, has_feedthrough_, store_;
  const double tolerance_;
  KalmanFilterResult r_;
  double nis_sum_ = 0.0;
  Eigen::VectorXd mean_pred_, mean_, innovation_, white_;
  Eigen::MatrixXd cov_pred_, cov_;
  Eigen::MatrixXd ph_, b_, gain_, gain_t_;
  Eigen::MatrixXd ikh_, tmp_, kr_;
  Eigen::LLT<Eigen::MatrixXd> llt_;
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig_x_, eig_y_;
  const Eigen::MatrixXd identity_;
};

}  // namespace

KalmanFilterResult RunKalmanFilter(const DiscreteLinearSystem& system,
                                   const Eigen::MatrixXd& measurements,
                                   const Eigen::MatrixXd& inputs,
                                   const KalmanFilterOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw InputError("KalmanFilterOptions: " + error);
  const int n = static_cast<int>(measurements.cols());
  const int nu = inputs.size() == 0 ? 0 : static_cast<int>(inputs.rows());
  if (nu > 0 && inputs.cols() != n) {
    throw InputError("RunKalmanFilter: inputs are " + SizeOf(inputs) +
                     ", expected nu × N with N = " + std::to_string(n) +
                     " (the columns of measurements)");
  }
  if (!system.IsValid(n, nu, &error)) throw InputError("DiscreteLinearSystem: " + error);
  if (measurements.rows() != system.num_outputs()) {
    throw InputError("RunKalmanFilter: measurements are " + SizeOf(measurements) +
                     ", expected ny × N with ny = " + std::to_string(system.num_outputs()) +
                     " (rows of output[0])");
  }
  return LinearFilterRun(system, measurements, inputs, options).Run();
}

// ---------------------------------------------------------------------------------------
// Rauch-Tung-Striebel smoother
// ---------------------------------------------------------------------------------------

SmootherResult RunRauchTungStriebelSmoother(const DiscreteLinearSystem& system,
                                            const KalmanFilterResult& filtered) {
  SmootherResult s;
  const int n = filtered.num_samples;
  const int nx = static_cast<int>(filtered.filtered_means.rows());
  if (!filtered.ok()) {
    s.status = KalmanStatus::kFilterFailed;
    s.message = "the filter run did not succeed: " + filtered.message;
    return s;
  }
  if (static_cast<int>(filtered.filtered_covariances.size()) != n ||
      static_cast<int>(filtered.predicted_covariances.size()) != n) {
    s.status = KalmanStatus::kFilterFailed;
    s.message =
        "the filter result holds no covariances (run it with "
        "KalmanFilterOptions::store_covariances = true)";
    return s;
  }
  std::string error;
  if (!system.IsValid(n, system.num_inputs(), &error)) {
    throw InputError("DiscreteLinearSystem: " + error);
  }
  if (system.num_states() != nx) {
    throw InputError(
        "RunRauchTungStriebelSmoother: the system has nx = " + std::to_string(system.num_states()) +
        " states, the filter result " + std::to_string(nx));
  }

  s.means = filtered.filtered_means;
  s.covariances.assign(n, Eigen::MatrixXd());
  s.covariances[n - 1] = filtered.filtered_covariances[n - 1];
  s.lag_one_covariances.assign(n > 0 ? n - 1 : 0, Eigen::MatrixXd());
  s.gains.assign(n > 0 ? n - 1 : 0, Eigen::MatrixXd());
  Eigen::LLT<Eigen::MatrixXd> llt(nx);
  Eigen::MatrixXd phi_p(nx, nx), gain_t(nx, nx), difference(nx, nx), tmp(nx, nx);
  for (int k = n - 2; k >= 0; --k) {
    const Eigen::MatrixXd& phi = system.Transition(k);
    const Eigen::MatrixXd& p = filtered.filtered_covariances[k];
    const Eigen::MatrixXd& p_next_pred = filtered.predicted_covariances[k + 1];
    phi_p.noalias() = phi * p;  // Φ P_k = (P_k Φᵀ)ᵀ
    llt.compute(p_next_pred);
    // Cᵀ = (P_{k+1}⁻)⁻¹ Φ P_k. A singular P_{k+1}⁻ still has Φ P_k in its range (P_{k+1}⁻ =
    // Φ P_k Φᵀ + Q), so the pseudo-inverse gives the exact smoothed moments.
    if (llt.info() == Eigen::Success && llt.rcond() > 1e3 * kEpsilon) {
      gain_t = llt.solve(phi_p);
    } else {
      Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(p_next_pred);
      if (cod.info() != Eigen::Success) {
        s.status = KalmanStatus::kNonFinite;
        s.message = Sample(k + 1) + "the predicted covariance has no orthogonal decomposition";
        return s;
      }
      gain_t = cod.solve(phi_p);
      s.pseudo_inverse_samples.push_back(k + 1);
    }
    s.gains[k] = gain_t.transpose();
    const Eigen::MatrixXd& c = s.gains[k];
    s.means.col(k) = filtered.filtered_means.col(k);
    s.means.col(k).noalias() += c * (s.means.col(k + 1) - filtered.predicted_means.col(k + 1));
    difference = s.covariances[k + 1] - p_next_pred;
    tmp.noalias() = c * difference;
    s.covariances[k] = p;
    s.covariances[k].noalias() += tmp * c.transpose();
    Symmetrize(s.covariances[k]);
    s.lag_one_covariances[k].noalias() = s.covariances[k + 1] * c.transpose();
    if (!s.means.col(k).allFinite() || !s.covariances[k].allFinite()) {
      s.status = KalmanStatus::kNonFinite;
      s.message = Sample(k) + "the smoothed state or its covariance is not finite";
      return s;
    }
  }
  std::reverse(s.pseudo_inverse_samples.begin(), s.pseudo_inverse_samples.end());
  return s;
}

// ---------------------------------------------------------------------------------------
// Lyapunov equations
// ---------------------------------------------------------------------------------------

const char* ToString(MatrixEquationStatus status) {
  switch (status) {
    case MatrixEquationStatus::kSuccess:
      return "success";
    case MatrixEquationStatus::kNotConverged:
      return "not converged";
    case MatrixEquationStatus::kNoStabilisingSolution:
      return "no stabilising solution";
    case MatrixEquationStatus::kSingular:
      return "singular";
    case MatrixEquationStatus::kNonFinite:
      return "non-finite value";
  }
  return "unknown";
}

LyapunovSolver::LyapunovSolver(Kind kind, const Eigen::MatrixXd& a) : kind_(kind), a_(a) {
  if (a.rows() != a.cols()) {
    throw InputError("LyapunovSolver: a is " + SizeOf(a) + ", expected square");
  }
  const Eigen::Index n = a.rows();
  if (!a.allFinite()) {
    message_ = "the matrix A is not finite";
    return;
  }
  if (n == 0) {
    factorised_ = true;
    return;
  }
  Eigen::RealSchur<Eigen::MatrixXd> schur(a);
  if (schur.info() != Eigen::Success) {
    message_ = "the real Schur decomposition of A did not converge";
    return;
  }
  schur_t_ = schur.matrixT();
  schur_u_ = schur.matrixU();
  for (Eigen::Index i = 0; i < n;) {
    block_start_.push_back(static_cast<int>(i));
    i += (i + 1 < n && schur_t_(i + 1, i) != 0.0) ? 2 : 1;
  }
  block_start_.push_back(static_cast<int>(n));  // sentinel
  factorised_ = true;
}

LyapunovSolution LyapunovSolver::Solve(const Eigen::MatrixXd& q) const {
  const Eigen::Index n = a_.rows();
  if (q.rows() != n || q.cols() != n) {
    throw InputError("LyapunovSolver::Solve: q is " + SizeOf(q) + ", expected n × n = " +
                     std::to_string(n) + " × " + std::to_string(n) + " (the size of a)");
  }
  LyapunovSolution out;
  const bool continuous = kind_ == Kind::kContinuous;
  if (!factorised_) {
    out.status = MatrixEquationStatus::kNonFinite;
    out.message = message_;
    return out;
  }
  if (!q.allFinite()) {
    out.status = MatrixEquationStatus::kNonFinite;
    out.message = "the matrix Q is not finite";
    return out;
  }
  if (n == 0) {
    out.solution.resize(0, 0);
    return out;
  }
  const Eigen::MatrixXd& t = schur_t_;
  const Eigen::MatrixXd& u = schur_u_;
  const Eigen::MatrixXd c = -(u.transpose() * q * u);
  Eigen::MatrixXd y = Eigen::MatrixXd::Zero(n, n);
  Eigen::MatrixXd v = Eigen::MatrixXd::Zero(n, n);  // discrete: rows of Y Tᵀ, when complete
  const double scale = continuous ? 2.0 * t.norm() : 1.0 + t.squaredNorm();
  const int blocks = static_cast<int>(block_start_.size()) - 1;
  // Blocks are at most 2 × 2 and their Kronecker systems 4 × 4: fixed-capacity types keep
  // the block loop off the heap.
  using Block = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 2, 2>;
  using Kronecker = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 4, 4>;
  using KroneckerVector = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 4, 1>;
  Block rhs, tii, tjj, partial;
  Kronecker kron;
  KroneckerVector rhs_vec, solution;
  Eigen::FullPivLU<Kronecker> lu(4, 4);
  for (int bi = blocks - 1; bi >= 0; --bi) {
    const Eigen::Index i = block_start_[bi];
    const Eigen::Index p = block_start_[bi + 1] - i;
    const Eigen::Index below = n - i - p;
    for (int bj = blocks - 1; bj >= 0; --bj) {
      const Eigen::Index j = block_start_[bj];
      const Eigen::Index r = block_start_[bj + 1] - j;
      const Eigen::Index right = n - j - r;
      rhs = c.block(i, j, p, r);
      tii = t.block(i, i, p, p);
      tjj = t.block(j, j, r, r);
      if (continuous) {
        // T_ii Y_ij + Y_ij T_jjᵀ = C_ij − Σ_{k>i} T_ik Y_kj − Σ_{l>j} Y_il T_jlᵀ.
        if (below > 0) rhs.noalias() -= t.block(i, i + p, p, below) * y.block(i + p, j, below, r);
        if (right > 0) {
          rhs.noalias() -= y.block(i, j + r, p, right) * t.block(j, j + r, r, right).transpose();
        }
      } else {
        // T_ii Y_ij T_jjᵀ − Y_ij = C_ij − T_ii Σ_{l>j} Y_il T_jlᵀ − Σ_{k>i} T_ik (Y Tᵀ)_kj.
        if (right > 0) {
          partial.noalias() = y.block(i, j + r, p, right) * t.block(j, j + r, r, right).transpose();
          rhs.noalias() -= tii * partial;
        }
        if (below > 0) rhs.noalias() -= t.block(i, i + p, p, below) * v.block(i + p, j, below, r);
      }
      // Kronecker form of the block equation, vec column-major: continuous
      // (I_r ⊗ T_ii + T_jj ⊗ I_p), discrete (T_jj ⊗ T_ii − I).
      const Eigen::Index m = p * r;
      kron.setZero(m, m);
      rhs_vec.resize(m);
      for (Eigen::Index c1 = 0; c1 < r; ++c1) {
        for (Eigen::Index r1 = 0; r1 < r; ++r1) {
          for (Eigen::Index c2 = 0; c2 < p; ++c2) {
            for (Eigen::Index r2 = 0; r2 < p; ++r2) {
              double value;
              if (continuous) {
                value = (r1 == c1 ? tii(r2, c2) : 0.0) + (r2 == c2 ? tjj(r1, c1) : 0.0);
              } else {
                value = tjj(r1, c1) * tii(r2, c2) - (r1 == c1 && r2 == c2 ? 1.0 : 0.0);
              }
              kron(r1 * p + r2, c1 * p + c2) = value;
            }
          }
        }
      }
      lu.compute(kron);
      const double smallest_pivot = lu.matrixLU().diagonal().cwiseAbs().minCoeff();
      if (!(smallest_pivot > 1e3 * kEpsilon * scale)) {
        out.status = MatrixEquationStatus::kSingular;
        out.message = continuous ? "A has eigenvalues λ_i + λ_j = 0 (to round-off): the "
                                   "continuous Lyapunov equation has no unique solution"
                                 : "A has eigenvalues λ_i λ_j = 1 (to round-off): the "
                                   "discrete Lyapunov equation has no unique solution";
        return out;
      }
      for (Eigen::Index cc = 0; cc < r; ++cc) {
        for (Eigen::Index rr = 0; rr < p; ++rr) rhs_vec[cc * p + rr] = rhs(rr, cc);
      }
      solution = lu.solve(rhs_vec);
      for (Eigen::Index cc = 0; cc < r; ++cc) {
        for (Eigen::Index rr = 0; rr < p; ++rr) y(i + rr, j + cc) = solution[cc * p + rr];
      }
    }
    if (!continuous) v.middleRows(i, p).noalias() = y.middleRows(i, p) * t.transpose();
  }
  out.solution = u * y * u.transpose();
  if (q.isApprox(q.transpose(), 0.0)) Symmetrize(out.solution);
  Eigen::MatrixXd residual;
  double denominator;
  if (continuous) {
    residual = a_ * out.solution + out.solution * a_.transpose() + q;
    denominator = 2.0 * a_.norm() * out.solution.norm() + q.norm();
  } else {
    residual = a_ * out.solution * a_.transpose() - out.solution + q;
    denominator = a_.squaredNorm() * out.solution.norm() + out.solution.norm() + q.norm();
  }
  out.relative_residual = denominator > 0.0 ? residual.norm() / denominator : 0.0;
  if (!out.solution.allFinite()) {
    out.status = MatrixEquationStatus::kNonFinite;
    out.message = "the solution is not finite (the equation is nearly singular)";
  }
  return out;
}

LyapunovSolution SolveDiscreteLyapunov(const Eigen::MatrixXd& a, const Eigen::MatrixXd& q) {
  return LyapunovSolver(LyapunovSolver::Kind::kDiscrete, a).Solve(q);
}

LyapunovSolution SolveContinuousLyapunov(const Eigen::MatrixXd& a, const Eigen::MatrixXd& q) {
  return LyapunovSolver(LyapunovSolver::Kind::kContinuous, a).Solve(q);
}

// ---------------------------------------------------------------------------------------
// Algebraic Riccati equations
// ---------------------------------------------------------------------------------------

bool RiccatiOptions::IsValid(std::string* error) const {
  std::string message;
  if (max_iterations < 1 || max_iterations > 1000) {
    message = "max_iterations must lie in [1, 1000]";
  } else if (!(convergence_tolerance > 0.0 && convergence_tolerance < 0.1)) {
    message = "convergence_tolerance must lie in (0, 0.1)";
  } else if (refinement_steps < 0 || refinement_steps > 20) {
    message = "refinement_steps must lie in [0, 20]";
  } else if (!(residual_tolerance > 0.0 && residual_tolerance < 1.0)) {
    message = "residual_tolerance must lie in (0, 1)";
  }
  if (message.empty()) return true;
  if (error) *error = message;
  return false;
}

namespace {

void CheckSize(const char* function, const char* name, const Eigen::MatrixXd& m, Eigen::Index rows,
               Eigen::Index cols, const char* expected) {
  if (m.rows() != rows || m.cols() != cols) {
    throw InputError(std::string(function) + ": " + name + " is " + SizeOf(m) + ", expected " +
                     expected + " = " + std::to_string(rows) + " × " + std::to_string(cols));
  }
}

void CheckRiccatiOptions(const RiccatiOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw InputError("RiccatiOptions: " + error);
}

// B, K and the relative residual of the filter DARE at P.
struct DiscreteRiccatiTerms {
  Eigen::MatrixXd innovation_covariance, gain;
  double relative_residual = kNaN;
  bool ok = false;
};

DiscreteRiccatiTerms EvaluateDiscreteRiccati(const Eigen::MatrixXd& phi, const Eigen::MatrixXd& h,
                                             const Eigen::MatrixXd& q, const Eigen::MatrixXd& r,
                                             const Eigen::MatrixXd& p) {
  DiscreteRiccatiTerms terms;
  terms.innovation_covariance = Symmetrized(h * p * h.transpose() + r);
  Eigen::LLT<Eigen::MatrixXd> llt(terms.innovation_covariance);
  if (llt.info() != Eigen::Success) return terms;
  const Eigen::MatrixXd ph = p * h.transpose();
  terms.gain = llt.solve(ph.transpose()).transpose();
  const Eigen::MatrixXd phi_p_phi = phi * p * phi.transpose();
  const Eigen::MatrixXd correction = phi * terms.gain * ph.transpose() * phi.transpose();
  const Eigen::MatrixXd residual = p - phi_p_phi + correction - q;
  const double denominator = p.norm() + phi_p_phi.norm() + correction.norm() + q.norm();
  terms.relative_residual = denominator > 0.0 ? residual.norm() / denominator : 0.0;
  terms.ok = std::isfinite(terms.relative_residual);
  return terms;
}

// K and the relative residual of the filter CARE at P (r_inverse = R⁻¹).
struct ContinuousRiccatiTerms {
  Eigen::MatrixXd gain;
  double relative_residual = kNaN;
};

ContinuousRiccatiTerms EvaluateContinuousRiccati(const Eigen::MatrixXd& a, const Eigen::MatrixXd& c,
                                                 const Eigen::MatrixXd& ffT,
                                                 const Eigen::MatrixXd& r_inverse,
                                                 const Eigen::MatrixXd& p) {
  ContinuousRiccatiTerms terms;
  terms.gain = p * c.transpose() * r_inverse;
  const Eigen::MatrixXd ap = a * p;
  const Eigen::MatrixXd quadratic = terms.gain * c * p;
  const Eigen::MatrixXd residual = ap + ap.transpose() - quadratic + ffT;
  const double denominator = 2.0 * ap.norm() + quadratic.norm() + ffT.norm();
  terms.relative_residual = denominator > 0.0 ? residual.norm() / denominator : 0.0;
  return terms;
}

}  // namespace

DiscreteRiccatiSolution SolveDiscreteRiccati(const Eigen::MatrixXd& transition,
                                             const Eigen::MatrixXd& output,
                                             const Eigen::MatrixXd& process_noise,
                                             const Eigen::MatrixXd& measurement_noise,
                                             const RiccatiOptions& options) {
  constexpr const char* kFunction = "SolveDiscreteRiccati";
  CheckRiccatiOptions(options);
  const Eigen::Index nx = transition.rows();
  const Eigen::Index ny = output.rows();
  if (nx < 1) throw InputError("SolveDiscreteRiccati: transition is empty");
  CheckSize(kFunction, "transition", transition, nx, nx, "nx × nx");
  CheckSize(kFunction, "output", output, ny, nx, "ny × nx");
  CheckSize(kFunction, "process_noise", process_noise, nx, nx, "nx × nx");
  CheckSize(kFunction, "measurement_noise", measurement_noise, ny, ny, "ny × ny");

  DiscreteRiccatiSolution s;
  auto fail = [&](MatrixEquationStatus status, const std::string& message) {
    s.status = status;
    s.message = message;
    return s;
  };
  if (!transition.allFinite() || !output.allFinite() || !process_noise.allFinite() ||
      !measurement_noise.allFinite()) {
    return fail(MatrixEquationStatus::kNonFinite, "an input matrix is not finite");
  }
  const Eigen::MatrixXd r = Symmetrized(measurement_noise);
  const Eigen::MatrixXd q = Symmetrized(process_noise);
  Eigen::LLT<Eigen::MatrixXd> r_llt(r);
  if (r_llt.info() != Eigen::Success) {
    return fail(MatrixEquationStatus::kSingular, "measurement_noise R is not positive definite");
  }
  // G = Hᵀ R⁻¹ H = (L⁻¹ H)ᵀ (L⁻¹ H).
  const Eigen::MatrixXd white_h = r_llt.matrixL().solve(output);
  const Eigen::MatrixXd identity = Eigen::MatrixXd::Identity(nx, nx);

  // Structure-preserving doubling on P = Φ P (I + G P)⁻¹ Φᵀ + Q (A_0 = Φᵀ).
  Eigen::MatrixXd a_k = transition.transpose();
  Eigen::MatrixXd g_k = white_h.transpose() * white_h;
  Eigen::MatrixXd h_k = q;
  bool converged = false;
  for (int i = 1; i <= options.max_iterations; ++i) {
    s.iterations = i;
    const Eigen::MatrixXd w = identity + g_k * h_k;
    Eigen::PartialPivLU<Eigen::MatrixXd> lu(w);
    if (!(lu.rcond() > kEpsilon)) {
      s.covariance = h_k;
      return fail(MatrixEquationStatus::kSingular,
                  "doubling step " + std::to_string(i) + ": I + G H is singular");
    }
    const Eigen::MatrixXd w_a = lu.solve(a_k);  // W⁻¹ A
    const Eigen::MatrixXd w_g = lu.solve(g_k);  // W⁻¹ G
    Eigen::MatrixXd h_next = h_k + a_k.transpose() * h_k * w_a;
    Eigen::MatrixXd g_next = g_k + a_k * w_g * a_k.transpose();
    Eigen::MatrixXd a_next = a_k * w_a;
    Symmetrize(h_next);
    Symmetrize(g_next);
    // ‖H‖_F overflows before its entries do: check the norm, not just the entries.
    if (!h_next.allFinite() || !g_next.allFinite() || !a_next.allFinite() ||
        !std::isfinite(h_next.norm())) {
      s.covariance = h_k;
      return fail(MatrixEquationStatus::kNoStabilisingSolution,
                  "the doubling iteration diverged at step " + std::to_string(i) +
                      ": (Φ, H) is not detectable (an unstable mode is not observed), so there "
                      "is no stabilising solution");
    }
    const double change = (h_next - h_k).norm();
    h_k = std::move(h_next);
    g_k = std::move(g_next);
    a_k = std::move(a_next);
    if (change <= options.convergence_tolerance * h_k.norm()) {
      converged = true;
      break;
    }
  }
  s.covariance = h_k;
  if (!converged) {
    return fail(MatrixEquationStatus::kNotConverged,
                "no convergence in " + std::to_string(options.max_iterations) +
                    " doubling steps: an unstable or marginal mode is not detectable");
  }
  DiscreteRiccatiTerms terms = EvaluateDiscreteRiccati(transition, output, q, r, s.covariance);
  if (!terms.ok) {
    return fail(MatrixEquationStatus::kNonFinite,
                "H P Hᵀ + R is not positive definite at the converged P");
  }

  // Hewer's Newton steps: P' = (Φ − L H) P' (Φ − L H)ᵀ + L R Lᵀ + Q with L = Φ K.
  for (int step = 0; step < options.refinement_steps; ++step) {
    const Eigen::MatrixXd predictor_gain = transition * terms.gain;
    const Eigen::MatrixXd closed_loop = transition - predictor_gain * output;
    if (!(SpectralRadius(closed_loop) < 1.0)) break;
    const LyapunovSolution lyapunov =
        SolveDiscreteLyapunov(closed_loop, predictor_gain * r * predictor_gain.transpose() + q);
    if (!lyapunov.ok()) break;
    const DiscreteRiccatiTerms refined =
        EvaluateDiscreteRiccati(transition, output, q, r, lyapunov.solution);
    if (!refined.ok || !(refined.relative_residual < terms.relative_residual)) break;
    s.covariance = lyapunov.solution;
    terms = refined;
  }
  s.innovation_covariance = terms.innovation_covariance;
  s.gain = terms.gain;
  s.relative_residual = terms.relative_residual;
  s.closed_loop_spectral_radius = SpectralRadius(transition * (identity - s.gain * output));

  std::ostringstream os;
  if (!std::isfinite(s.closed_loop_spectral_radius)) {
    return fail(MatrixEquationStatus::kNonFinite,
                "the eigenvalues of the closed loop Φ (I − K H) could not be computed");
  }
  if (s.closed_loop_spectral_radius >= 1.0) {
    os << "the converged P does not stabilise the filter: spectral radius of Φ (I − K H) is "
       << s.closed_loop_spectral_radius << " ≥ 1 (an unstable mode is not detectable)";
    return fail(MatrixEquationStatus::kNoStabilisingSolution, os.str());
  }
  if (s.relative_residual > options.residual_tolerance) {
    os << "relative residual " << s.relative_residual << " exceeds residual_tolerance "
       << options.residual_tolerance;
    return fail(MatrixEquationStatus::kNoStabilisingSolution, os.str());
  }
  const double smallest = RelativeSmallestEigenvalue(s.covariance);
  if (!(smallest > -1e-10)) {
    os << "the solution P is not positive semi-definite (smallest relative eigenvalue " << smallest
       << ")";
    return fail(MatrixEquationStatus::kNoStabilisingSolution, os.str());
  }
  return s;
}

ContinuousRiccatiSolution SolveContinuousRiccati(const Eigen::MatrixXd& state_matrix,
                                                 const Eigen::MatrixXd& output,
                                                 const Eigen::MatrixXd& process_noise_input,
                                                 const Eigen::MatrixXd& measurement_noise,
                                                 const RiccatiOptions& options) {
  constexpr const char* kFunction = "SolveContinuousRiccati";
  CheckRiccatiOptions(options);
  const Eigen::Index nx = state_matrix.rows();
  const Eigen::Index ny = output.rows();
  if (nx < 1) throw InputError("SolveContinuousRiccati: state_matrix is empty");
  CheckSize(kFunction, "state_matrix", state_matrix, nx, nx, "nx × nx");
  CheckSize(kFunction, "output", output, ny, nx, "ny × nx");
  CheckSize(kFunction, "process_noise_input", process_noise_input, nx, process_noise_input.cols(),
            "nx × nq");
  CheckSize(kFunction, "measurement_noise", measurement_noise, ny, ny, "ny × ny");

  ContinuousRiccatiSolution s;
  auto fail = [&](MatrixEquationStatus status, const std::string& message) {
    s.status = status;
    s.message = message;
    return s;
  };
  if (!state_matrix.allFinite() || !output.allFinite() || !process_noise_input.allFinite() ||
      !measurement_noise.allFinite()) {
    return fail(MatrixEquationStatus::kNonFinite, "an input matrix is not finite");
  }
  const Eigen::MatrixXd& a = state_matrix;
  const Eigen::MatrixXd r = Symmetrized(measurement_noise);
  Eigen::LLT<Eigen::MatrixXd> r_llt(r);
  if (r_llt.info() != Eigen::Success) {
    return fail(MatrixEquationStatus::kSingular, "measurement_noise R is not positive definite");
  }
  const Eigen::MatrixXd r_inverse = Symmetrized(r_llt.solve(Eigen::MatrixXd::Identity(ny, ny)));
  const Eigen::MatrixXd white_c = r_llt.matrixL().solve(output);
  const Eigen::MatrixXd g = white_c.transpose() * white_c;  // Cᵀ R⁻¹ C
  const Eigen::MatrixXd ffT = process_noise_input * process_noise_input.transpose();

  // Sign function of the Hamiltonian by the scaled Newton iteration.
  const Eigen::Index m = 2 * nx;
  Eigen::MatrixXd z(m, m);
  z << a.transpose(), -g, -ffT, -a;
  bool converged = false;
  bool scaling = true;
  double previous_change = std::numeric_limits<double>::infinity();
  for (int i = 1; i <= options.max_iterations; ++i) {
    s.iterations = i;
    Eigen::PartialPivLU<Eigen::MatrixXd> lu(z);
    if (!(lu.rcond() > 1e2 * kEpsilon)) {
      return fail(MatrixEquationStatus::kSingular,
                  "sign-function step " + std::to_string(i) +
                      ": the Hamiltonian has an eigenvalue on (or near) the imaginary axis, so "
                      "there is no stabilising solution");
    }
    double scale = 1.0;
    if (scaling) {
      const double log_det = lu.matrixLU().diagonal().cwiseAbs().array().log().sum();
      scale = std::exp(-log_det / static_cast<double>(m));
    }
    Eigen::MatrixXd z_next = 0.5 * (scale * z + lu.inverse() / scale);
    if (!z_next.allFinite()) {
      return fail(MatrixEquationStatus::kNonFinite,
                  "sign-function step " + std::to_string(i) + " gave a non-finite matrix");
    }
    const double change = (z_next - z).cwiseAbs().colwise().sum().maxCoeff() /
                          z_next.cwiseAbs().colwise().sum().maxCoeff();
    z = std::move(z_next);
    if (change < 1e-2) scaling = false;  // quadratic convergence needs c = 1 near the end
    // Stop at the tolerance, or when round-off stops the iteration improving.
    if (change <= options.convergence_tolerance || (change < 1e-8 && change >= previous_change)) {
      converged = true;
      break;
    }
    previous_change = change;
  }
  if (!converged) {
    return fail(MatrixEquationStatus::kNotConverged,
                "the sign-function iteration did not converge in " +
                    std::to_string(options.max_iterations) +
                    " steps: the Hamiltonian has eigenvalues on or near the imaginary axis (a "
                    "marginally stable mode that is neither detectable nor excited?)");
  }
  // (W + I) [I; P] = 0  →  [W₁₂; W₂₂ + I] P = −[W₁₁ + I; W₂₁].
  Eigen::MatrixXd lhs(m, nx), rhs(m, nx);
  lhs << z.topRightCorner(nx, nx), z.bottomRightCorner(nx, nx) + Eigen::MatrixXd::Identity(nx, nx);
  rhs << z.topLeftCorner(nx, nx) + Eigen::MatrixXd::Identity(nx, nx), z.bottomLeftCorner(nx, nx);
  rhs = -rhs;
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(lhs);
  if (cod.info() != Eigen::Success) {
    return fail(MatrixEquationStatus::kNonFinite,
                "the orthogonal decomposition of the sign function failed");
  }
  if (cod.rank() < nx) {
    return fail(MatrixEquationStatus::kNoStabilisingSolution,
                "the stable invariant subspace of the Hamiltonian is not the graph of a "
                "matrix: (A, C) is not detectable");
  }
  s.covariance = Symmetrized(cod.solve(rhs));
  ContinuousRiccatiTerms terms = EvaluateContinuousRiccati(a, output, ffT, r_inverse, s.covariance);

  // Kleinman's Newton steps: (A − K C) P' + P' (A − K C)ᵀ + K R Kᵀ + F Fᵀ = 0.
  for (int step = 0; step < options.refinement_steps; ++step) {
    const Eigen::MatrixXd closed_loop = a - terms.gain * output;
    if (!(MaxRealPart(closed_loop) < 0.0)) break;
    const LyapunovSolution lyapunov =
        SolveContinuousLyapunov(closed_loop, terms.gain * r * terms.gain.transpose() + ffT);
    if (!lyapunov.ok()) break;
    const ContinuousRiccatiTerms refined =
        EvaluateContinuousRiccati(a, output, ffT, r_inverse, lyapunov.solution);
    if (!(refined.relative_residual < terms.relative_residual)) break;
    s.covariance = lyapunov.solution;
    terms = refined;
  }
  s.gain = terms.gain;
  s.relative_residual = terms.relative_residual;
  s.closed_loop_max_real_part = MaxRealPart(a - s.gain * output);

  std::ostringstream os;
  if (!std::isfinite(s.closed_loop_max_real_part) || !s.covariance.allFinite()) {
    return fail(MatrixEquationStatus::kNonFinite,
                "the solution or the eigenvalues of A − K C are not finite");
  }
  if (s.closed_loop_max_real_part >= 0.0) {
    os << "P does not stabilise the filter: A − K C has an eigenvalue with real part "
       << s.closed_loop_max_real_part << " ≥ 0 (an unstable mode is not detectable)";
    return fail(MatrixEquationStatus::kNoStabilisingSolution, os.str());
  }
  if (!(s.relative_residual <= options.residual_tolerance)) {
    os << "relative residual " << s.relative_residual << " exceeds residual_tolerance "
       << options.residual_tolerance;
    return fail(MatrixEquationStatus::kNoStabilisingSolution, os.str());
  }
  const double smallest = RelativeSmallestEigenvalue(s.covariance);
  if (!(smallest > -1e-10)) {
    os << "the solution P is not positive semi-definite (smallest relative eigenvalue " << smallest
       << ")";
    return fail(MatrixEquationStatus::kNoStabilisingSolution, os.str());
  }
  return s;
}

// ---------------------------------------------------------------------------------------
// Discretisation
// ---------------------------------------------------------------------------------------

DiscretizedSystem DiscretizeLinearSystem(const Eigen::MatrixXd& state_matrix,
                                         const Eigen::MatrixXd& input_matrix,
                                         const Eigen::MatrixXd& process_noise_input,
                                         double sample_time_s) {
  constexpr const char* kFunction = "DiscretizeLinearSystem";
  const Eigen::Index n = state_matrix.rows();
  if (n < 1) throw InputError("DiscretizeLinearSystem: state_matrix is empty");
  CheckSize(kFunction, "state_matrix", state_matrix, n, n, "nx × nx");
  // An empty (0 × 0) B or F means none.
  const Eigen::Index nu = input_matrix.size() == 0 ? 0 : input_matrix.cols();
  const Eigen::Index nq = process_noise_input.size() == 0 ? 0 : process_noise_input.cols();
  if (nu > 0) CheckSize(kFunction, "input_matrix", input_matrix, n, nu, "nx × nu");
  if (nq > 0) {
    CheckSize(kFunction, "process_noise_input", process_noise_input, n, nq, "nx × nq");
  }
  if (!(sample_time_s > 0.0) || !std::isfinite(sample_time_s)) {
    throw InputError("DiscretizeLinearSystem: sample_time_s must be finite and > 0, found " +
                     std::to_string(sample_time_s));
  }
  if (!state_matrix.allFinite() || (nu > 0 && !input_matrix.allFinite()) ||
      (nq > 0 && !process_noise_input.allFinite())) {
    throw InputError(
        "DiscretizeLinearSystem: state_matrix, input_matrix or process_noise_input "
        "is not finite");
  }
  const double dt = sample_time_s;
  DiscretizedSystem d;
  Eigen::MatrixXd augmented = Eigen::MatrixXd::Zero(n + nu, n + nu);
  augmented.topLeftCorner(n, n) = state_matrix * dt;
  if (nu > 0) augmented.topRightCorner(n, nu) = input_matrix * dt;
  const Eigen::MatrixXd exp_augmented = augmented.exp();
  d.transition = exp_augmented.topLeftCorner(n, n);
  d.input = exp_augmented.topRightCorner(n, nu);

  if (nq == 0) {
    d.process_noise = Eigen::MatrixXd::Zero(n, n);
  } else {
    Eigen::MatrixXd van_loan = Eigen::MatrixXd::Zero(2 * n, 2 * n);
    van_loan.topLeftCorner(n, n) = -state_matrix * dt;
    van_loan.topRightCorner(n, n) = process_noise_input * process_noise_input.transpose() * dt;
    van_loan.bottomRightCorner(n, n) = state_matrix.transpose() * dt;
    const Eigen::MatrixXd exp_van_loan = van_loan.exp();
    // M₂₂ᵀ = Φ; Q_d = M₂₂ᵀ M₁₂.
    d.process_noise =
        exp_van_loan.bottomRightCorner(n, n).transpose() * exp_van_loan.topRightCorner(n, n);
    Symmetrize(d.process_noise);
  }
  return d;
}

}  // namespace mlid
