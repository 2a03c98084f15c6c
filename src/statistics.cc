// SPDX-License-Identifier: Apache-2.0
#include "mlid/statistics.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <numeric>

namespace mlid {

InformationInverse InvertInformation(const Eigen::MatrixXd& information,
                                     double relative_threshold) {
  InformationInverse out;
  const int n = static_cast<int>(information.rows());
  out.covariance = Eigen::MatrixXd::Zero(n, n);
  if (n == 0) return out;
  if (!information.allFinite()) {
    out.ok = false;
    out.message = "information matrix is not finite";
    return out;
  }
  const double largest = information.cwiseAbs().maxCoeff();
  if ((information - information.transpose()).cwiseAbs().maxCoeff() > 1e-10 * largest) {
    out.ok = false;
    out.message = "information matrix is not symmetric";
    return out;
  }
  const Eigen::VectorXd d = information.diagonal();
  if ((d.array() < 0.0).any()) {
    out.ok = false;
    out.message = "information matrix has a negative diagonal element";
    return out;
  }
  // Parameters without any influence are dropped on their own; the rest are scaled.
  std::vector<int> live;
  for (int j = 0; j < n; ++j) {
    if (d[j] > 0.0) {
      live.push_back(j);
    } else {
      Eigen::VectorXd e = Eigen::VectorXd::Zero(n);
      e[j] = 1.0;
      out.dropped_directions.push_back(e);
    }
  }
  const int m = static_cast<int>(live.size());
  // A zero information matrix (no variable influences the cost): rank 0, M⁺ = 0, every
  // direction dropped.
  if (m == 0) return out;
  Eigen::VectorXd scale(m);
  Eigen::MatrixXd scaled(m, m);
  for (int a = 0; a < m; ++a) scale[a] = 1.0 / std::sqrt(d[live[a]]);
  for (int a = 0; a < m; ++a) {
    for (int b = 0; b < m; ++b) {
      scaled(a, b) = information(live[a], live[b]) * scale[a] * scale[b];
    }
  }
  scaled = 0.5 * (scaled + scaled.transpose()).eval();
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(scaled);
  if (eig.info() != Eigen::Success) {
    out.ok = false;
    out.message = "eigen-decomposition of the scaled information matrix failed";
    return out;
  }
  out.scaled_eigenvalues = eig.eigenvalues();
  const double lambda_max = m > 0 ? eig.eigenvalues()[m - 1] : 0.0;
  Eigen::MatrixXd scaled_inverse = Eigen::MatrixXd::Zero(m, m);
  for (int i = 0; i < m; ++i) {
    const double lambda = eig.eigenvalues()[i];
    const Eigen::VectorXd v = eig.eigenvectors().col(i);
    if (lambda > relative_threshold * lambda_max && lambda > 0.0) {
      scaled_inverse.noalias() += (v / lambda) * v.transpose();
      ++out.rank;
    } else {
      Eigen::VectorXd e = Eigen::VectorXd::Zero(n);
      for (int a = 0; a < m; ++a) e[live[a]] = v[a];
      out.dropped_directions.push_back(e);
    }
  }
  for (int a = 0; a < m; ++a) {
    for (int b = 0; b < m; ++b) {
      out.covariance(live[a], live[b]) = scaled_inverse(a, b) * scale[a] * scale[b];
    }
  }
  return out;
}

std::string DescribeDirection(const Eigen::VectorXd& direction,
                              const std::vector<std::string>& names) {
  std::vector<int> order(direction.size());
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(),
            [&](int a, int b) { return std::abs(direction[a]) > std::abs(direction[b]); });
  // Sign convention: the largest weight is positive.
  const double sign = (direction.size() > 0 && direction[order[0]] < 0.0) ? -1.0 : 1.0;
  std::string out;
  for (int j : order) {
    const double w = sign * direction[j];
    if (std::abs(w) < 0.05) continue;
    char buffer[64];
    std::snprintf(buffer, sizeof(buffer), "%.3f", std::abs(w));
    if (out.empty()) {
      out += (w < 0 ? "-" : "");
    } else {
      out += (w < 0 ? " - " : " + ");
    }
    out += buffer;
    out += " ";
    out += j < static_cast<int>(names.size()) ? names[j] : ("p" + std::to_string(j));
  }
  return out;
}

Eigen::MatrixXd CorrelationFromCovariance(const Eigen::MatrixXd& covariance) {
  const int n = static_cast<int>(covariance.rows());
  Eigen::MatrixXd rho(n, n);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) {
      const double pii = covariance(i, i), pjj = covariance(j, j);
      if (i == j) {
        rho(i, j) = 1.0;
      } else if (pii > 0.0 && pjj > 0.0 && std::isfinite(pii) && std::isfinite(pjj)) {
        rho(i, j) = covariance(i, j) / std::sqrt(pii * pjj);
      } else {
        rho(i, j) = nan;
      }
    }
  }
  return rho;
}

}  // namespace mlid
