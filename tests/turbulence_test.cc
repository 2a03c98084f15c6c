// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/turbulence.h"

#include <gtest/gtest.h>

#include <Eigen/Core>
#include <cmath>
#include <string>

#include "mlid/error.h"

namespace mlid::aircraft {
namespace {

TEST(Turbulence, DrydenGustsHaveTheSpecifiedVarianceAndCorrelation) {
  DrydenOptions dryden;
  dryden.airspeed_mps = 100.0;
  dryden.sigma_u_mps = 2.0;
  dryden.sigma_v_mps = 1.5;
  dryden.sigma_w_mps = 1.0;
  dryden.length_u_m = 300.0;
  dryden.length_v_m = 200.0;
  dryden.length_w_m = 100.0;
  dryden.seed = 7;
  const int n = 400000;
  const double dt = 0.05;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, dt * (n - 1));
  const Eigen::MatrixXd gusts = GenerateDrydenGusts(dryden, time);
  const double sigma[] = {2.0, 1.5, 1.0};
  for (int axis = 0; axis < 3; ++axis) {
    const Eigen::VectorXd g = gusts.row(axis).transpose();
    const double mean = g.mean();
    const double variance = (g.array() - mean).square().mean();
    // ~20 000 s over correlation times of 1–3 s: a few per cent of sampling error.
    EXPECT_NEAR(std::sqrt(variance) / sigma[axis], 1.0, 0.05) << "axis " << axis;
  }
  // u: exponential autocorrelation, ρ(τ) = exp(−V τ / L_u); at τ = L_u / V, e⁻¹.
  const int lag = static_cast<int>(std::round(300.0 / 100.0 / dt));
  const Eigen::VectorXd gu = gusts.row(0).transpose();
  const double c0 = gu.squaredNorm() / n;
  const double c1 = gu.head(n - lag).dot(gu.tail(n - lag)) / (n - lag);
  EXPECT_NEAR(c1 / c0, std::exp(-1.0), 0.03);
  // The same seed gives the same gusts (a shorter record is a prefix); a bad option names
  // itself.
  EXPECT_EQ(GenerateDrydenGusts(dryden, time.head(100)), gusts.leftCols(100));
  dryden.length_w_m = 0.0;
  try {
    GenerateDrydenGusts(dryden, time);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("length_w_m"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace mlid::aircraft
