// SPDX-License-Identifier: Apache-2.0
#include "mlid/statistics.h"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <cmath>
#include <limits>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

namespace mlid {
namespace {

constexpr double kPi = 3.14159265358979323846;

Eigen::MatrixXd RandomMatrix(int rows, int cols, std::mt19937* rng) {
  std::normal_distribution<double> normal;
  Eigen::MatrixXd m(rows, cols);
  for (int j = 0; j < cols; ++j) {
    for (int i = 0; i < rows; ++i) m(i, j) = normal(*rng);
  }
  return m;
}

// Symmetric positive definite with eigenvalues spread over about a decade.
Eigen::MatrixXd RandomSpd(int n, std::mt19937* rng) {
  const Eigen::MatrixXd a = RandomMatrix(n, n, rng);
  return a * a.transpose() + n * Eigen::MatrixXd::Identity(n, n);
}

double RelativeDifference(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  return (a - b).cwiseAbs().maxCoeff() / b.cwiseAbs().maxCoeff();
}

// M = Σ_k S_kᵀ R⁻¹ S_k over all segments.
Eigen::MatrixXd Information(const std::vector<Eigen::MatrixXd>& sensitivities,
                            const Eigen::MatrixXd& noise_covariance_inverse, int np) {
  Eigen::MatrixXd information = Eigen::MatrixXd::Zero(np, np);
  for (const Eigen::MatrixXd& s : sensitivities) {
    const int n = static_cast<int>(s.cols()) / np;
    for (int k = 0; k < n; ++k) {
      const Eigen::MatrixXd sk = s.middleCols(k * np, np);
      information += sk.transpose() * noise_covariance_inverse * sk;
    }
  }
  return information;
}

Eigen::MatrixXd Inverse(const Eigen::MatrixXd& spd) {
  const Eigen::LLT<Eigen::MatrixXd> llt(spd);
  EXPECT_EQ(llt.info(), Eigen::Success);
  return llt.solve(Eigen::MatrixXd::Identity(spd.rows(), spd.cols()));
}

std::vector<ResidualSequence> Sequences(const std::vector<Eigen::MatrixXd>& residuals,
                                        const std::vector<Eigen::MatrixXd>& sensitivities) {
  std::vector<ResidualSequence> out(residuals.size());
  for (size_t s = 0; s < residuals.size(); ++s) {
    out[s].residuals = &residuals[s];
    out[s].sensitivities = &sensitivities[s];
  }
  return out;
}

// ---------------------------------------------------------------------------------------
// InvertInformation, DescribeDirection, CorrelationFromCovariance

TEST(InvertInformation, FullRankEqualsOrdinaryInverse) {
  std::mt19937 rng(11);
  // Parameters in very different units: the scaling must not change the answer.
  const Eigen::VectorXd units = (Eigen::VectorXd(5) << 1e-3, 1.0, 10.0, 1e3, 0.5).finished();
  const Eigen::MatrixXd information = units.asDiagonal() * RandomSpd(5, &rng) * units.asDiagonal();
  const InformationInverse inverse = InvertInformation(information, 1e-10);
  ASSERT_TRUE(inverse.ok) << inverse.message;
  EXPECT_EQ(inverse.rank, 5);
  EXPECT_TRUE(inverse.dropped_directions.empty());
  ASSERT_EQ(inverse.scaled_eigenvalues.size(), 5);
  for (int i = 1; i < 5; ++i) {
    EXPECT_LE(inverse.scaled_eigenvalues[i - 1], inverse.scaled_eigenvalues[i]);
  }
  const Eigen::MatrixXd expected = Inverse(information);
  EXPECT_LT(RelativeDifference(inverse.covariance, expected), 1e-12)
      << "M⁺ =\n"
      << inverse.covariance << "\nM⁻¹ =\n"
      << expected;
}

// y = (a + 10 b) x₁ + c x₂: only a + 10 b is determined. In the scaled space (unit
// diagonal) the undetermined direction is (1, −1)/√2 whatever the factor 10.
TEST(InvertInformation, UnidentifiableSumIsDroppedByName) {
  std::mt19937 rng(12);
  const int n = 300;
  const Eigen::MatrixXd x = RandomMatrix(n, 2, &rng);
  Eigen::MatrixXd jacobian(n, 3);
  jacobian << x.col(0), 10.0 * x.col(0), x.col(1);
  const Eigen::MatrixXd information = jacobian.transpose() * jacobian;
  const InformationInverse inverse = InvertInformation(information, 1e-8);
  ASSERT_TRUE(inverse.ok) << inverse.message;
  EXPECT_EQ(inverse.rank, 2);
  ASSERT_EQ(inverse.dropped_directions.size(), 1u);
  const Eigen::VectorXd& dropped = inverse.dropped_directions[0];
  const double sign = dropped[0] > 0.0 ? 1.0 : -1.0;
  EXPECT_NEAR(sign * dropped[0], 1.0 / std::sqrt(2.0), 1e-9) << dropped.transpose();
  EXPECT_NEAR(sign * dropped[1], -1.0 / std::sqrt(2.0), 1e-9) << dropped.transpose();
  EXPECT_NEAR(dropped[2], 0.0, 1e-9) << dropped.transpose();
  EXPECT_EQ(DescribeDirection(dropped, {"a", "b", "c"}), "0.707 a - 0.707 b");
  // A generalised inverse: M M⁺ M = M.
  EXPECT_LT(RelativeDifference(information * inverse.covariance * information, information), 1e-10);
}

// y = a x − b x: the undetermined direction is a = b, i.e. (1, 1)/√2.
TEST(InvertInformation, UnidentifiableDifferenceIsDroppedByName) {
  std::mt19937 rng(13);
  const Eigen::MatrixXd x = RandomMatrix(200, 2, &rng);
  Eigen::MatrixXd jacobian(200, 3);
  jacobian << x.col(1), x.col(0), -x.col(0);
  const InformationInverse inverse = InvertInformation(jacobian.transpose() * jacobian, 1e-8);
  ASSERT_TRUE(inverse.ok) << inverse.message;
  EXPECT_EQ(inverse.rank, 2);
  ASSERT_EQ(inverse.dropped_directions.size(), 1u);
  EXPECT_EQ(DescribeDirection(inverse.dropped_directions[0], {"Cm_0", "Cm_q", "Cm_adot"}),
            "0.707 Cm_q + 0.707 Cm_adot");
}

TEST(InvertInformation, ZeroDiagonalParameterIsDropped) {
  std::mt19937 rng(14);
  const Eigen::MatrixXd kept = RandomSpd(2, &rng);
  Eigen::MatrixXd information = Eigen::MatrixXd::Zero(3, 3);
  information(0, 0) = kept(0, 0);
  information(0, 2) = information(2, 0) = kept(0, 1);
  information(2, 2) = kept(1, 1);
  const InformationInverse inverse = InvertInformation(information, 1e-10);
  ASSERT_TRUE(inverse.ok) << inverse.message;
  EXPECT_EQ(inverse.rank, 2);
  ASSERT_EQ(inverse.dropped_directions.size(), 1u);
  EXPECT_EQ(DescribeDirection(inverse.dropped_directions[0], {"a", "b", "c"}), "1.000 b");
  const Eigen::MatrixXd kept_inverse = Inverse(kept);
  EXPECT_NEAR(inverse.covariance(0, 0), kept_inverse(0, 0), 1e-12 * kept_inverse(0, 0));
  EXPECT_NEAR(inverse.covariance(0, 2), kept_inverse(0, 1), 1e-12 * kept_inverse(0, 0));
  EXPECT_NEAR(inverse.covariance(2, 2), kept_inverse(1, 1), 1e-12 * kept_inverse(1, 1));
  EXPECT_EQ(inverse.covariance.row(1).cwiseAbs().maxCoeff(), 0.0);
  EXPECT_EQ(inverse.covariance.col(1).cwiseAbs().maxCoeff(), 0.0);
}

TEST(InvertInformation, RejectsNonFiniteAndNegativeDiagonal) {
  Eigen::MatrixXd information = Eigen::MatrixXd::Identity(2, 2);
  information(0, 1) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(InvertInformation(information, 1e-10).ok);
  information = Eigen::MatrixXd::Identity(2, 2);
  information(1, 1) = -1.0;
  const InformationInverse negative = InvertInformation(information, 1e-10);
  EXPECT_FALSE(negative.ok);
  EXPECT_FALSE(negative.message.empty());
}

// statistics.h: "ok is false when M is not ... symmetric". Disabled: src/statistics.cc
// symmetrises M instead of rejecting it (reported to its owner); enable once that is fixed.
TEST(InvertInformation, RejectsAsymmetricMatrix) {
  Eigen::MatrixXd information = Eigen::MatrixXd::Identity(2, 2);
  information(0, 1) = 0.5;
  information(1, 0) = -0.5;
  const InformationInverse inverse = InvertInformation(information, 1e-10);
  EXPECT_FALSE(inverse.ok) << "covariance =\n" << inverse.covariance;
}

TEST(CorrelationFromCovariance, KnownMatrix) {
  Eigen::MatrixXd covariance(3, 3);
  covariance << 4.0, 2.0, 0.0,  //
      2.0, 9.0, -3.0,           //
      0.0, -3.0, 1.0;
  const Eigen::MatrixXd rho = CorrelationFromCovariance(covariance);
  Eigen::MatrixXd expected(3, 3);
  expected << 1.0, 1.0 / 3.0, 0.0,  //
      1.0 / 3.0, 1.0, -1.0,         //
      0.0, -1.0, 1.0;
  EXPECT_LT((rho - expected).cwiseAbs().maxCoeff(), 1e-15) << rho;
}

TEST(CorrelationFromCovariance, DegenerateVariancesGiveNanOffDiagonal) {
  Eigen::MatrixXd covariance(3, 3);
  covariance << 4.0, 1.0, 1.0,  //
      1.0, 0.0, 0.0,            //
      1.0, 0.0, std::numeric_limits<double>::quiet_NaN();
  const Eigen::MatrixXd rho = CorrelationFromCovariance(covariance);
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(rho(i, i), 1.0) << i;
    for (int j = 0; j < 3; ++j) {
      if (i != j) {
        EXPECT_TRUE(std::isnan(rho(i, j))) << i << "," << j << ": " << rho(i, j);
      }
    }
  }
}

// ---------------------------------------------------------------------------------------
// ColouredResidualCovariance

// The definition, term by term: R_vv(τ) = (1/N) Σ_k v_k v_{k+τ}ᵀ over 0 ≤ k, k + τ < N.
Eigen::MatrixXd SampleCrossCorrelation(const Eigen::MatrixXd& v, int tau) {
  const int n = static_cast<int>(v.cols());
  Eigen::MatrixXd r = Eigen::MatrixXd::Zero(v.rows(), v.rows());
  for (int k = std::max(0, -tau); k < n && k + tau < n; ++k) {
    r += v.col(k) * v.col(k + tau).transpose();
  }
  return r / n;
}

// M⁻¹ [Σ_s Σ_i Σ_j S_iᵀ R⁻¹ R_vv(sign·(j − i)) R⁻¹ S_j] M⁻¹ in O(N²).
Eigen::MatrixXd BruteForce(const std::vector<Eigen::MatrixXd>& residuals,
                           const std::vector<Eigen::MatrixXd>& sensitivities,
                           const Eigen::MatrixXd& noise_covariance_inverse,
                           const Eigen::MatrixXd& information_inverse, int sign) {
  const int np = static_cast<int>(information_inverse.rows());
  Eigen::MatrixXd middle = Eigen::MatrixXd::Zero(np, np);
  for (size_t s = 0; s < residuals.size(); ++s) {
    const int n = static_cast<int>(residuals[s].cols());
    std::vector<Eigen::MatrixXd> r_vv(2 * n - 1);
    for (int tau = -(n - 1); tau < n; ++tau) {
      r_vv[tau + n - 1] = SampleCrossCorrelation(residuals[s], tau);
    }
    std::vector<Eigen::MatrixXd> weighted(n);  // R⁻¹ S_j
    for (int j = 0; j < n; ++j) {
      weighted[j] = noise_covariance_inverse * sensitivities[s].middleCols(j * np, np);
    }
    for (int i = 0; i < n; ++i) {
      const Eigen::MatrixXd left = weighted[i].transpose();
      for (int j = 0; j < n; ++j) middle += left * r_vv[sign * (j - i) + n - 1] * weighted[j];
    }
  }
  return information_inverse * middle * information_inverse;
}

TEST(ColouredResidualCovariance, MatchesBruteForceDoubleSum) {
  std::mt19937 rng(21);
  const int ny = 3, np = 4;
  // Lengths with different FFT sizes, one segment of a single sample.
  const std::vector<int> lengths = {200, 157, 233, 1};
  std::vector<Eigen::MatrixXd> residuals, sensitivities;
  for (const int n : lengths) {
    // Coloured and cross-correlated residuals: a random moving average of white noise,
    // with a different filter per output so that R_vv(τ) ≠ R_vv(τ)ᵀ.
    const Eigen::MatrixXd white = RandomMatrix(ny, n + 3, &rng);
    const Eigen::MatrixXd mix = RandomMatrix(ny, 4 * ny, &rng);
    Eigen::MatrixXd v(ny, n);
    for (int k = 0; k < n; ++k) {
      Eigen::VectorXd taps(4 * ny);
      for (int d = 0; d < 4; ++d) taps.segment(d * ny, ny) = white.col(k + 3 - d);
      v.col(k) = mix * taps;
    }
    residuals.push_back(v);
    sensitivities.push_back(RandomMatrix(ny, n * np, &rng));
  }
  const Eigen::MatrixXd noise_covariance_inverse = RandomSpd(ny, &rng);
  const Eigen::MatrixXd information_inverse = Inverse(RandomSpd(np, &rng));

  const Eigen::MatrixXd fft = ColouredResidualCovariance(
      Sequences(residuals, sensitivities), noise_covariance_inverse, information_inverse);
  const Eigen::MatrixXd brute =
      BruteForce(residuals, sensitivities, noise_covariance_inverse, information_inverse, 1);
  EXPECT_LT(RelativeDifference(fft, brute), 1e-10) << "FFT =\n" << fft << "\nbrute =\n" << brute;
  EXPECT_EQ((fft - fft.transpose()).cwiseAbs().maxCoeff(), 0.0);

  // The data are such that the sign of τ matters: R_vv(i − j) gives another matrix.
  const Eigen::MatrixXd transposed_lags =
      BruteForce(residuals, sensitivities, noise_covariance_inverse, information_inverse, -1);
  EXPECT_GT(RelativeDifference(transposed_lags, brute), 1e-3);
}

// Issue 12: many manoeuvres, each with its own nuisance variable (an initial state, a
// bias). The correction is formed per manoeuvre over the segment's own columns and
// combined by scattering into the variables; it equals the correction of the segments
// expanded to all variables (zeros in the other manoeuvre's columns), and it differs from
// pooling the manoeuvres into one record, which mixes their colours (lags across the joint)
// and normalises R_vv by the total length.
TEST(ColouredResidualLagSum, ManoeuvresAreCorrectedOneByOneThenCombined) {
  std::mt19937 rng(5);
  const int ny = 2, shared = 2, n_vars = shared + 2;  // two shared, one own per manoeuvre
  const std::vector<int> lengths = {300, 220};
  std::vector<Eigen::MatrixXd> residuals, own_sensitivities, expanded;
  for (size_t s = 0; s < lengths.size(); ++s) {
    const int n = lengths[s];
    // Manoeuvre 0 white, manoeuvre 1 strongly coloured (AR(1), φ = 0.9).
    const Eigen::MatrixXd white = RandomMatrix(ny, n, &rng);
    Eigen::MatrixXd v = white;
    for (int k = 1; k < n && s == 1; ++k) v.col(k) = 0.9 * v.col(k - 1) + white.col(k);
    residuals.push_back(v);
    const Eigen::MatrixXd own = RandomMatrix(ny, n * (shared + 1), &rng);
    own_sensitivities.push_back(own);
    Eigen::MatrixXd full = Eigen::MatrixXd::Zero(ny, n * n_vars);
    for (int k = 0; k < n; ++k) {
      full.middleCols(k * n_vars, shared) = own.middleCols(k * (shared + 1), shared);
      full.col(k * n_vars + shared + static_cast<int>(s)) = own.col(k * (shared + 1) + shared);
    }
    expanded.push_back(full);
  }
  const Eigen::MatrixXd r_inverse = RandomSpd(ny, &rng);
  const Eigen::MatrixXd m_inverse = Inverse(RandomSpd(n_vars, &rng));

  Eigen::MatrixXd middle = Eigen::MatrixXd::Zero(n_vars, n_vars);
  std::vector<Eigen::MatrixXd> lag_sums;
  for (size_t s = 0; s < lengths.size(); ++s) {
    const ResidualSequence one{&residuals[s], &own_sensitivities[s]};
    lag_sums.push_back(ColouredResidualLagSum(one, r_inverse, shared + 1));
    const std::vector<int> columns = {0, 1, shared + static_cast<int>(s)};
    for (int a = 0; a < shared + 1; ++a) {
      for (int b = 0; b < shared + 1; ++b) middle(columns[a], columns[b]) += lag_sums[s](a, b);
    }
  }
  const Eigen::MatrixXd combined = m_inverse * middle * m_inverse;
  const Eigen::MatrixXd of_expanded =
      ColouredResidualCovariance(Sequences(residuals, expanded), r_inverse, m_inverse);
  EXPECT_LT(RelativeDifference(combined, of_expanded), 1e-12) << "per manoeuvre =\n"
                                                              << combined << "\nexpanded =\n"
                                                              << of_expanded;
  EXPECT_LT(
      RelativeDifference(of_expanded, BruteForce(residuals, expanded, r_inverse, m_inverse, 1)),
      1e-10);
  // A manoeuvre's own variable sees its own residuals only: its white ones give about
  // Sᵀ R⁻¹ S, the coloured manoeuvre's about 1 + 2 Σ φ^τ = 19 times more per sample.
  const double white_own = lag_sums[0](shared, shared) / lengths[0];
  const double coloured_own = lag_sums[1](shared, shared) / lengths[1];
  EXPECT_GT(coloured_own / white_own, 5.0) << white_own << " " << coloured_own;

  // Pooled: the two manoeuvres end to end as one record.
  Eigen::MatrixXd pooled_residuals(ny, lengths[0] + lengths[1]);
  pooled_residuals << residuals[0], residuals[1];
  Eigen::MatrixXd pooled_sensitivities(ny, (lengths[0] + lengths[1]) * n_vars);
  pooled_sensitivities << expanded[0], expanded[1];
  const Eigen::MatrixXd pooled = ColouredResidualCovariance(
      {ResidualSequence{&pooled_residuals, &pooled_sensitivities}}, r_inverse, m_inverse);
  EXPECT_GT(RelativeDifference(pooled, combined), 0.1) << "pooled =\n" << pooled;
  const Eigen::MatrixXd pooled_middle = ColouredResidualLagSum(
      ResidualSequence{&pooled_residuals, &pooled_sensitivities}, r_inverse, n_vars);
  EXPECT_GT(std::abs(pooled_middle(shared, shared) / middle(shared, shared) - 1.0), 0.1);

  // Output error's own layout, (N · ny) × np, read in place, gives the same.
  const int n0 = lengths[0];
  Eigen::MatrixXd sample_major(n0 * ny, shared + 1);
  for (int k = 0; k < n0; ++k) {
    sample_major.middleRows(k * ny, ny) =
        own_sensitivities[0].middleCols(k * (shared + 1), shared + 1);
  }
  const Eigen::MatrixXd of_sample_major = ColouredResidualLagSum(
      ResidualSequence{&residuals[0], &sample_major, true}, r_inverse, shared + 1);
  EXPECT_LT(RelativeDifference(of_sample_major, lag_sums[0]), 1e-13);
  EXPECT_THROW(ColouredResidualLagSum(ResidualSequence{&residuals[0], &sample_major, false},
                                      r_inverse, shared + 1),
               std::invalid_argument);

  // Shapes are checked as in ColouredResidualCovariance.
  EXPECT_THROW(ColouredResidualLagSum(ResidualSequence{&residuals[0], &own_sensitivities[0]},
                                      r_inverse, shared),
               std::invalid_argument);
}

// Output 2 sees the same white noise as output 1 one sample later, v₂(k) = e(k − 1), and
// the parameter's sensitivity is delayed the same way, s₂(k) = s₁(k − 1). The score
// g = Σ_k s₁(k) e(k) + s₂(k) e(k − 1) = Σ_k [s₁(k) + s₂(k + 1)] e(k) has the exact variance
// Σ_k [s₁(k) + s₂(k + 1)]² ≈ 4 Σ s₁². Transposed cross-correlations would give ≈ 2 Σ s₁².
TEST(ColouredResidualCovariance, SignOfLagMatchesTheTrueCovariance) {
  std::mt19937 rng(22);
  std::normal_distribution<double> normal;
  const int n = 20000;
  Eigen::VectorXd e(n + 1), s1(n + 1);  // index k + 1 holds time k
  for (int k = 0; k <= n; ++k) {
    e[k] = normal(rng);
    s1[k] = normal(rng);
  }
  std::vector<Eigen::MatrixXd> residuals(1, Eigen::MatrixXd(2, n));
  std::vector<Eigen::MatrixXd> sensitivities(1, Eigen::MatrixXd(2, n));
  for (int k = 0; k < n; ++k) {
    residuals[0](0, k) = e[k + 1];
    residuals[0](1, k) = e[k];
    sensitivities[0](0, k) = s1[k + 1];
    sensitivities[0](1, k) = s1[k];
  }
  double score_variance = 0.0;  // exact, including e(−1) and the missing s₂(N)
  for (int k = 0; k < n; ++k) {
    const double next = k + 1 < n ? sensitivities[0](1, k + 1) : 0.0;
    score_variance += std::pow(sensitivities[0](0, k) + next, 2);
  }
  score_variance += std::pow(sensitivities[0](1, 0), 2);
  const Eigen::MatrixXd identity = Eigen::MatrixXd::Identity(2, 2);
  const double information = Information(sensitivities, identity, 1)(0, 0);
  const Eigen::MatrixXd information_inverse = Eigen::MatrixXd::Constant(1, 1, 1.0 / information);
  const double expected = score_variance / (information * information);

  const double corrected = ColouredResidualCovariance(Sequences(residuals, sensitivities), identity,
                                                      information_inverse)(0, 0);
  EXPECT_NEAR(corrected / expected, 1.0, 0.05) << "corrected " << corrected << ", true " << expected
                                               << ", conventional " << 1.0 / information;
}

// White residuals: the correction reproduces M⁻¹. The sensitivities are broadband here on
// purpose: the sum over all lags has an O(1) relative sampling spread for a slowly varying
// sensitivity (for a constant one it is a quadratic form with about one degree of
// freedom), and O(1/√N) for a broadband one.
TEST(ColouredResidualCovariance, WhiteResidualsGiveTheCramerRaoBound) {
  std::mt19937 rng(23);
  const int ny = 3, np = 4, n = 5000;
  const Eigen::MatrixXd noise_covariance = RandomSpd(ny, &rng);
  const Eigen::LLT<Eigen::MatrixXd> llt(noise_covariance);
  ASSERT_EQ(llt.info(), Eigen::Success);
  const Eigen::MatrixXd noise_covariance_inverse = Inverse(noise_covariance);
  const Eigen::MatrixXd lower = llt.matrixL();
  std::vector<Eigen::MatrixXd> residuals(1, lower * RandomMatrix(ny, n, &rng));
  std::vector<Eigen::MatrixXd> sensitivities(1, RandomMatrix(ny, n * np, &rng));
  const Eigen::MatrixXd information_inverse =
      Inverse(Information(sensitivities, noise_covariance_inverse, np));

  const Eigen::MatrixXd corrected = ColouredResidualCovariance(
      Sequences(residuals, sensitivities), noise_covariance_inverse, information_inverse);
  for (int j = 0; j < np; ++j) {
    EXPECT_NEAR(corrected(j, j) / information_inverse(j, j), 1.0, 0.15)
        << "parameter " << j << ": corrected " << corrected(j, j) << ", M⁻¹ "
        << information_inverse(j, j);
  }
}

// AR(1) residuals v(k) = ρ v(k − 1) + w(k), ρ = 0.9, and a bias parameter (S = 1): the
// variance of the estimated bias (the mean) is (1 + ρ)/(1 − ρ) = 19 times the conventional
// σ²/N. A second, broadband parameter on a second, white output keeps its M⁻¹. Many
// segments, because each segment's all-lag sum for the bias has about one degree of
// freedom (see above).
TEST(ColouredResidualCovariance, Ar1ResidualsInflateBiasVariance) {
  std::mt19937 rng(24);
  std::normal_distribution<double> normal;
  const double rho = 0.9;
  const int num_segments = 400, n = 500, ny = 2, np = 2;
  std::vector<Eigen::MatrixXd> residuals, sensitivities;
  for (int s = 0; s < num_segments; ++s) {
    Eigen::MatrixXd v(ny, n);
    double state = normal(rng) / std::sqrt(1.0 - rho * rho);  // stationary start
    for (int k = 0; k < n; ++k) {
      state = k == 0 ? state : rho * state + normal(rng);
      v(0, k) = state;
      v(1, k) = normal(rng);
    }
    Eigen::MatrixXd sens = Eigen::MatrixXd::Zero(ny, n * np);
    for (int k = 0; k < n; ++k) {
      sens(0, k * np) = 1.0;
      sens(1, k * np + 1) = normal(rng);
    }
    residuals.push_back(v);
    sensitivities.push_back(sens);
  }
  // R: the residuals' sample covariance, as the ML estimate would give it.
  Eigen::MatrixXd noise_covariance = Eigen::MatrixXd::Zero(ny, ny);
  for (const Eigen::MatrixXd& v : residuals) noise_covariance += v * v.transpose();
  noise_covariance /= static_cast<double>(num_segments * n);
  const Eigen::MatrixXd noise_covariance_inverse = Inverse(noise_covariance);
  const Eigen::MatrixXd information_inverse =
      Inverse(Information(sensitivities, noise_covariance_inverse, np));

  const Eigen::MatrixXd corrected = ColouredResidualCovariance(
      Sequences(residuals, sensitivities), noise_covariance_inverse, information_inverse);
  const double ratio = corrected(0, 0) / information_inverse(0, 0);
  EXPECT_NEAR(ratio / ((1.0 + rho) / (1.0 - rho)), 1.0, 0.2) << "variance ratio " << ratio;
  EXPECT_NEAR(corrected(1, 1) / information_inverse(1, 1), 1.0, 0.1);
}

TEST(ColouredResidualCovariance, EmptyInputsAndBadShapes) {
  const Eigen::MatrixXd identity = Eigen::MatrixXd::Identity(2, 2);
  EXPECT_EQ(ColouredResidualCovariance({}, identity, identity).cwiseAbs().maxCoeff(), 0.0);
  const Eigen::MatrixXd no_residuals(2, 0), no_sensitivities(2, 0);
  EXPECT_EQ(ColouredResidualCovariance({{&no_residuals, &no_sensitivities}}, identity, identity)
                .cwiseAbs()
                .maxCoeff(),
            0.0);
  const Eigen::MatrixXd residuals = Eigen::MatrixXd::Ones(2, 10);
  const Eigen::MatrixXd short_sensitivities = Eigen::MatrixXd::Ones(2, 19);
  EXPECT_THROW(ColouredResidualCovariance({{&residuals, &short_sensitivities}}, identity, identity),
               std::invalid_argument);
  EXPECT_THROW(ColouredResidualCovariance({{&residuals, nullptr}}, identity, identity),
               std::invalid_argument);
  Eigen::MatrixXd asymmetric = identity;
  asymmetric(0, 1) = 0.5;
  const Eigen::MatrixXd sensitivities = Eigen::MatrixXd::Ones(2, 20);
  EXPECT_THROW(ColouredResidualCovariance({{&residuals, &sensitivities}}, asymmetric, identity),
               std::invalid_argument);
}

// ---------------------------------------------------------------------------------------
// ComputeOutputFit

Eigen::VectorXd Sine(int n, double periods) {
  Eigen::VectorXd z(n);
  for (int k = 0; k < n; ++k) z[k] = std::sin(2.0 * kPi * periods * k / n);
  return z;
}

TEST(ComputeOutputFit, PerfectFit) {
  const std::vector<Eigen::VectorXd> z = {Sine(100, 3.0), Sine(50, 1.0)};
  const OutputFit fit = ComputeOutputFit("q", z, z, 10);
  EXPECT_EQ(fit.name, "q");
  EXPECT_EQ(fit.num_samples, 150);
  EXPECT_EQ(fit.max_lag, 10);
  EXPECT_EQ(fit.residual_rms, 0.0);
  EXPECT_EQ(fit.theil_inequality, 0.0);
  EXPECT_EQ(fit.coefficient_of_determination, 1.0);
  EXPECT_EQ(fit.autocorrelation_lag1, 0.0);
  EXPECT_EQ(fit.autocorrelation_outside_band, 0.0);
}

// y = z + c over whole periods of a unit sine: rms = c, U = c / (√½ + √(½ + c²)),
// R² = 1 − N c² / (N/2). A constant residual is perfectly correlated: the residuals' mean
// is not removed, so r(1)/r(0) = (N − 1)/N.
TEST(ComputeOutputFit, KnownOffset) {
  const int n = 400;
  const double c = 0.3;
  const Eigen::VectorXd z = Sine(n, 4.0);
  const Eigen::VectorXd y = (z.array() + c).matrix();
  const OutputFit fit = ComputeOutputFit("p", {z}, {y});
  EXPECT_NEAR(fit.residual_rms, c, 1e-14);
  EXPECT_NEAR(fit.theil_inequality, c / (std::sqrt(0.5) + std::sqrt(0.5 + c * c)), 1e-14);
  EXPECT_NEAR(fit.coefficient_of_determination, 1.0 - 2.0 * c * c, 1e-12);
  EXPECT_NEAR(fit.autocorrelation_lag1, (n - 1.0) / n, 1e-14);
  EXPECT_EQ(fit.autocorrelation_outside_band, 1.0);
  EXPECT_EQ(fit.max_lag, 20);
}

// Autocorrelations are taken within each segment: the jump across the boundary between a
// residual of +1 and one of −1 must not enter. Per segment: r(1)/r(0) = (4 + 4)/10; across
// the boundary it would be (4 + 4 − 1)/10.
TEST(ComputeOutputFit, AutocorrelationStaysWithinSegments) {
  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(5);
  const std::vector<Eigen::VectorXd> measured = {Eigen::VectorXd::Ones(5),
                                                 -Eigen::VectorXd::Ones(5)};
  const OutputFit fit = ComputeOutputFit("r", measured, {zero, zero}, 3);
  EXPECT_NEAR(fit.autocorrelation_lag1, 0.8, 1e-15);
  EXPECT_NEAR(fit.residual_rms, 1.0, 1e-15);
  EXPECT_EQ(fit.theil_inequality, 1.0);  // y ≡ 0
}

std::vector<Eigen::VectorXd> Ar1(double rho, const std::vector<int>& lengths, std::mt19937* rng) {
  std::normal_distribution<double> normal(0.0, 0.1);
  std::vector<Eigen::VectorXd> out;
  for (const int n : lengths) {
    Eigen::VectorXd e(n);
    double state = normal(*rng) / std::sqrt(1.0 - rho * rho);
    for (int k = 0; k < n; ++k) {
      state = k == 0 ? state : rho * state + normal(*rng);
      e[k] = state;
    }
    out.push_back(e);
  }
  return out;
}

std::vector<Eigen::VectorXd> Add(const std::vector<Eigen::VectorXd>& a,
                                 const std::vector<Eigen::VectorXd>& b) {
  std::vector<Eigen::VectorXd> out(a.size());
  for (size_t s = 0; s < a.size(); ++s) out[s] = a[s] + b[s];
  return out;
}

TEST(ComputeOutputFit, WhiteResidualsStayInsideTheBand) {
  std::mt19937 rng(31);
  const std::vector<int> lengths = {3000, 2000};
  const std::vector<Eigen::VectorXd> y = {Sine(3000, 7.0), Sine(2000, 5.0)};
  const OutputFit fit = ComputeOutputFit("ax", Add(y, Ar1(0.0, lengths, &rng)), y, 40);
  EXPECT_EQ(fit.num_samples, 5000);
  EXPECT_EQ(fit.max_lag, 40);
  EXPECT_NEAR(fit.residual_rms, 0.1, 0.005);
  EXPECT_LT(std::abs(fit.autocorrelation_lag1), 3.0 / std::sqrt(5000.0));
  EXPECT_LE(fit.autocorrelation_outside_band, 0.15);
  EXPECT_GT(fit.coefficient_of_determination, 0.95);
  EXPECT_LT(fit.theil_inequality, 0.1);
}

TEST(ComputeOutputFit, ColouredResidualsLeaveTheBand) {
  std::mt19937 rng(32);
  const std::vector<int> lengths = {3000, 2000};
  const std::vector<Eigen::VectorXd> y = {Sine(3000, 7.0), Sine(2000, 5.0)};
  const OutputFit fit = ComputeOutputFit("ax", Add(y, Ar1(0.95, lengths, &rng)), y, 20);
  EXPECT_NEAR(fit.autocorrelation_lag1, 0.95, 0.02);
  EXPECT_EQ(fit.autocorrelation_outside_band, 1.0);
}

TEST(ComputeOutputFit, DegenerateInputs) {
  const OutputFit empty = ComputeOutputFit("none", {}, {});
  EXPECT_EQ(empty.num_samples, 0);
  EXPECT_EQ(empty.max_lag, 0);
  EXPECT_TRUE(std::isnan(empty.residual_rms));
  EXPECT_TRUE(std::isnan(empty.theil_inequality));
  EXPECT_TRUE(std::isnan(empty.coefficient_of_determination));

  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(8);
  const OutputFit zeros = ComputeOutputFit("zeros", {zero}, {zero});
  EXPECT_EQ(zeros.theil_inequality, 0.0);
  EXPECT_EQ(zeros.coefficient_of_determination, 1.0);
  EXPECT_EQ(zeros.autocorrelation_lag1, 0.0);
  EXPECT_EQ(zeros.max_lag, 7);  // clamped to the segment length − 1

  // Constant measured signal: R² is undefined unless the fit is perfect.
  const Eigen::VectorXd constant = Eigen::VectorXd::Constant(8, 0.1);
  EXPECT_EQ(ComputeOutputFit("c", {constant}, {constant}).coefficient_of_determination, 1.0);
  const OutputFit misfit = ComputeOutputFit("c", {constant}, {Sine(8, 1.0)});
  EXPECT_TRUE(std::isnan(misfit.coefficient_of_determination));
  EXPECT_TRUE(std::isfinite(misfit.residual_rms));
  EXPECT_TRUE(std::isfinite(misfit.theil_inequality));
  EXPECT_TRUE(std::isfinite(misfit.autocorrelation_lag1));

  const Eigen::VectorXd zero50 = Eigen::VectorXd::Zero(50);
  const OutputFit no_lags = ComputeOutputFit("n", {Sine(50, 1.0)}, {zero50}, -3);
  EXPECT_EQ(no_lags.max_lag, 0);
  EXPECT_EQ(no_lags.autocorrelation_outside_band, 0.0);
  EXPECT_GT(no_lags.autocorrelation_lag1, 0.9);  // still reported

  const Eigen::VectorXd one = Eigen::VectorXd::Ones(1);
  const OutputFit single = ComputeOutputFit("s", {one}, {2.0 * one});
  EXPECT_EQ(single.num_samples, 1);
  EXPECT_EQ(single.max_lag, 0);
  EXPECT_EQ(single.autocorrelation_lag1, 0.0);

  EXPECT_THROW(ComputeOutputFit("x", {zero}, {}), std::invalid_argument);
  EXPECT_THROW(ComputeOutputFit("x", {zero}, {one}), std::invalid_argument);
}

}  // namespace
}  // namespace mlid
