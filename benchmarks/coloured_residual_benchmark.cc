// SPDX-License-Identifier: Apache-2.0
// The coloured-residual correction (ColouredResidualCovariance, docs/estimator.md §11) on
// its own, at the shapes of reference case 1 (HFB-320: 7 outputs, 601 samples, 11
// parameters) and of a two-segment record of the same size per segment. The cost depends
// on the shapes only, so the residuals and sensitivities are seeded random numbers.
#include <benchmark/benchmark.h>

#include <Eigen/Core>
#include <random>
#include <vector>

#include "mlid/statistics.h"

namespace {

struct Inputs {
  std::vector<Eigen::MatrixXd> residuals, sensitivities;
  Eigen::MatrixXd r_inverse, information_inverse;
};

Inputs MakeInputs(int segments, int ny, int n, int np) {
  std::mt19937 rng(7);
  std::normal_distribution<double> normal;
  auto random = [&](Eigen::Index rows, Eigen::Index cols) {
    Eigen::MatrixXd m(rows, cols);
    for (Eigen::Index j = 0; j < cols; ++j) {
      for (Eigen::Index i = 0; i < rows; ++i) m(i, j) = normal(rng);
    }
    return m;
  };
  Inputs in;
  for (int s = 0; s < segments; ++s) {
    in.residuals.push_back(random(ny, n));
    in.sensitivities.push_back(random(ny, static_cast<Eigen::Index>(n) * np));
  }
  const Eigen::MatrixXd a = random(ny, ny), b = random(np, np);
  in.r_inverse = a * a.transpose() + Eigen::MatrixXd::Identity(ny, ny);
  in.information_inverse = b * b.transpose() + Eigen::MatrixXd::Identity(np, np);
  return in;
}

void BM_ColouredResidualCovariance(benchmark::State& state) {
  const Inputs in = MakeInputs(static_cast<int>(state.range(0)), 7, 601, 11);
  std::vector<mlid::ResidualSequence> sequences(in.residuals.size());
  for (size_t s = 0; s < sequences.size(); ++s) {
    sequences[s].residuals = &in.residuals[s];
    sequences[s].sensitivities = &in.sensitivities[s];
  }
  for (auto _ : state) {
    const Eigen::MatrixXd c =
        mlid::ColouredResidualCovariance(sequences, in.r_inverse, in.information_inverse);
    benchmark::DoNotOptimize(c.data());
  }
}
// Argument: segments of 601 samples (1: the HFB-320's shape).
BENCHMARK(BM_ColouredResidualCovariance)->Arg(1)->Arg(2)->Unit(benchmark::kMicrosecond);

}  // namespace

BENCHMARK_MAIN();
