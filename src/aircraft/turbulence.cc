// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/turbulence.h"

#include <Eigen/Cholesky>
#include <cmath>
#include <random>
#include <string>

#include "mlid/error.h"
#include "mlid/kalman.h"

namespace mlid::aircraft {
namespace {

bool Fail(std::string* error, const std::string& message) {
  if (error != nullptr) *error = message;
  return false;
}

}  // namespace

bool DrydenOptions::IsValid(std::string* error) const {
  if (!(std::isfinite(airspeed_mps) && airspeed_mps > 0.0)) {
    return Fail(error, "dryden airspeed_mps must be positive");
  }
  const double sigmas[] = {sigma_u_mps, sigma_v_mps, sigma_w_mps};
  const char* sigma_names[] = {"sigma_u_mps", "sigma_v_mps", "sigma_w_mps"};
  const double lengths[] = {length_u_m, length_v_m, length_w_m};
  const char* length_names[] = {"length_u_m", "length_v_m", "length_w_m"};
  for (int i = 0; i < 3; ++i) {
    if (!(std::isfinite(sigmas[i]) && sigmas[i] >= 0.0)) {
      return Fail(error, std::string("dryden ") + sigma_names[i] + " must be >= 0");
    }
    if (!(std::isfinite(lengths[i]) && lengths[i] > 0.0)) {
      return Fail(error, std::string("dryden ") + length_names[i] + " must be positive");
    }
  }
  return true;
}

Eigen::MatrixXd GenerateDrydenGusts(const DrydenOptions& options, const Eigen::VectorXd& time_s) {
  std::string error;
  if (!options.IsValid(&error)) throw InputError(error);
  const int n = static_cast<int>(time_s.size());
  Eigen::MatrixXd gusts = Eigen::MatrixXd::Zero(3, n);
  if (n == 0) return gusts;
  const double dt = n > 1 ? (time_s[n - 1] - time_s[0]) / (n - 1) : 1.0;
  for (int k = 1; k < n; ++k) {
    if (!(std::abs(time_s[k] - time_s[k - 1] - dt) <= 1e-6 * dt)) {
      throw InputError("dryden: the time axis is not uniform at sample " + std::to_string(k));
    }
  }
  const double v = options.airspeed_mps;
  const double sigma[3] = {options.sigma_u_mps, options.sigma_v_mps, options.sigma_w_mps};
  const double length[3] = {options.length_u_m, options.length_v_m, options.length_w_m};
  for (int axis = 0; axis < 3; ++axis) {
    // One generator per axis, so that a shorter record is a prefix of a longer one.
    std::seed_seq seq{static_cast<std::uint32_t>(options.seed),
                      static_cast<std::uint32_t>(options.seed >> 32),
                      static_cast<std::uint32_t>(axis)};
    std::mt19937_64 rng(seq);
    std::normal_distribution<double> normal(0.0, 1.0);
    const double tau = length[axis] / v;
    Eigen::MatrixXd a, f, c;
    if (axis == 0) {
      const double gain = sigma[0] * std::sqrt(2.0 * length[0] / (M_PI * v));
      a = Eigen::MatrixXd::Constant(1, 1, -1.0 / tau);
      f = Eigen::MatrixXd::Constant(1, 1, std::sqrt(M_PI));
      c = Eigen::MatrixXd::Constant(1, 1, gain / tau);
    } else {
      const double gain = sigma[axis] * std::sqrt(length[axis] / (M_PI * v));
      a.resize(2, 2);
      a << 0.0, 1.0, -1.0 / (tau * tau), -2.0 / tau;
      f = Eigen::MatrixXd::Zero(2, 1);
      f(1, 0) = std::sqrt(M_PI);
      c.resize(1, 2);
      c << gain / (tau * tau), gain * std::sqrt(3.0) / tau;
    }
    const int m = static_cast<int>(a.rows());
    const Eigen::MatrixXd no_input(m, 0);
    const DiscretizedSystem step = DiscretizeLinearSystem(a, no_input, f, dt);
    // The stationary covariance: the process noise accumulated over many correlation times.
    const DiscretizedSystem long_run = DiscretizeLinearSystem(a, no_input, f, 60.0 * tau);
    Eigen::LLT<Eigen::MatrixXd> step_chol(step.process_noise);
    Eigen::LLT<Eigen::MatrixXd> stationary_chol(long_run.process_noise);
    if (step_chol.info() != Eigen::Success || stationary_chol.info() != Eigen::Success) {
      throw InputError("dryden: the shaping filter's noise covariance is not positive definite");
    }
    const Eigen::MatrixXd step_l = step_chol.matrixL();
    const Eigen::MatrixXd stationary_l = stationary_chol.matrixL();
    Eigen::VectorXd x(m), w(m);
    for (int i = 0; i < m; ++i) w[i] = normal(rng);
    x = stationary_l * w;
    for (int k = 0; k < n; ++k) {
      gusts(axis, k) = (c * x)(0, 0);
      for (int i = 0; i < m; ++i) w[i] = normal(rng);
      x = step.transition * x + step_l * w;
    }
  }
  return gusts;
}

}  // namespace mlid::aircraft
