// SPDX-License-Identifier: Apache-2.0
#include <Eigen/Core>
#include <algorithm>
#include <climits>
#include <cmath>
#include <complex>
#include <limits>
#include <stdexcept>
#include <string>
#include <unsupported/Eigen/FFT>
#include <vector>

#include "mlid/statistics.h"

namespace mlid {
namespace {

// Smallest FFT length >= min_length that is a multiple of 4 (kissfft's fast path for real
// transforms) and otherwise has only the factors 2, 3 and 5.
int FftLength(Eigen::Index min_length) {
  Eigen::Index length = std::max<Eigen::Index>(4, (min_length + 3) / 4 * 4);
  for (;; length += 4) {
    Eigen::Index rest = length / 4;
    for (const int factor : {2, 3, 5}) {
      while (rest % factor == 0) rest /= factor;
    }
    if (rest == 1) return static_cast<int>(length);
  }
}

std::string Shape(const Eigen::MatrixXd& m) {
  return std::to_string(m.rows()) + " x " + std::to_string(m.cols());
}

// Adds Σ_i Σ_j S_iᵀ R⁻¹ R_vv(j − i) R⁻¹ S_j of one segment to `lag_sum`.
//
// With R_vv(τ) = (1/N) Σ_k v_k v_{k+τ}ᵀ the double sum is a Gram matrix,
//
//   Σ_i Σ_j S_iᵀ R⁻¹ R_vv(j − i) R⁻¹ S_j = (1/N) Σ_τ g(τ) g(τ)ᵀ,
//   g(τ) = Σ_i S_iᵀ u_{i+τ},   u = R⁻¹ v,   |τ| < N,
//
// (substitute τ = k − i), so it is positive semi-definite by construction and only the np
// correlations g need to be formed: g_r = Σ_q corr(S_qr, u_q) is one product per output and
// parameter in the frequency domain, G_r = Σ_q conj(FFT S_qr) · FFT u_q. Zero padding to
// L >= 2N − 1 keeps the circular correlation free of wrap-around for all lags.
// Cost: ny² N + ny (np + 1) FFTs of length L + np² N; memory O((ny + np) L).
void AccumulateSegment(const Eigen::MatrixXd& residuals, const Eigen::MatrixXd& sensitivities,
                       const Eigen::MatrixXd& noise_covariance_inverse, Eigen::FFT<double>* fft,
                       std::vector<double>* padded, Eigen::MatrixXd* lag_sum) {
  const Eigen::Index ny = residuals.rows();
  const Eigen::Index n = residuals.cols();
  const Eigen::Index np = lag_sum->rows();
  const int length = FftLength(2 * n - 1);
  const Eigen::Index bins = length / 2 + 1;  // half spectrum of a real sequence
  padded->assign(length, 0.0);

  const Eigen::MatrixXd weighted = noise_covariance_inverse * residuals;  // u_k, ny x N
  Eigen::MatrixXcd weighted_spectrum(bins, ny);
  for (Eigen::Index q = 0; q < ny; ++q) {
    for (Eigen::Index k = 0; k < n; ++k) (*padded)[k] = weighted(q, k);
    fft->fwd(weighted_spectrum.col(q).data(), padded->data(), length);
  }

  Eigen::MatrixXcd correlation_spectrum = Eigen::MatrixXcd::Zero(bins, np);
  Eigen::VectorXcd sensitivity_spectrum(bins);
  for (Eigen::Index q = 0; q < ny; ++q) {
    for (Eigen::Index r = 0; r < np; ++r) {
      for (Eigen::Index k = 0; k < n; ++k) (*padded)[k] = sensitivities(q, k * np + r);
      fft->fwd(sensitivity_spectrum.data(), padded->data(), length);
      correlation_spectrum.col(r) +=
          sensitivity_spectrum.conjugate().cwiseProduct(weighted_spectrum.col(q));
    }
  }

  // Row τ mod L of `correlation` holds g(τ)ᵀ; rows N .. L − N are zero up to rounding and
  // are left out.
  Eigen::MatrixXd correlation(length, np);
  for (Eigen::Index r = 0; r < np; ++r) {
    fft->inv(correlation.col(r).data(), correlation_spectrum.col(r).data(), length);
  }
  const double inverse_n = 1.0 / static_cast<double>(n);
  lag_sum->selfadjointView<Eigen::Lower>().rankUpdate(correlation.topRows(n).transpose(),
                                                      inverse_n);
  if (n > 1) {
    lag_sum->selfadjointView<Eigen::Lower>().rankUpdate(correlation.bottomRows(n - 1).transpose(),
                                                        inverse_n);
  }
}

}  // namespace

Eigen::MatrixXd ColouredResidualCovariance(const std::vector<ResidualSequence>& segments,
                                           const Eigen::MatrixXd& noise_covariance_inverse,
                                           const Eigen::MatrixXd& information_inverse) {
  const Eigen::Index ny = noise_covariance_inverse.rows();
  const Eigen::Index np = information_inverse.rows();
  if (noise_covariance_inverse.cols() != ny || information_inverse.cols() != np) {
    throw std::invalid_argument(
        "ColouredResidualCovariance: expected square R⁻¹ and M⁻¹, got R⁻¹ " +
        Shape(noise_covariance_inverse) + " and M⁻¹ " + Shape(information_inverse));
  }
  // R⁻¹ enters on both sides of R_vv; the Gram form of AccumulateSegment needs it symmetric.
  // (A NaN in R⁻¹ is not caught here: it propagates into the result.)
  const double asymmetry =
      (noise_covariance_inverse - noise_covariance_inverse.transpose()).cwiseAbs().maxCoeff();
  if (ny > 0 && asymmetry > 1e-10 * noise_covariance_inverse.cwiseAbs().maxCoeff()) {
    throw std::invalid_argument(
        "ColouredResidualCovariance: R⁻¹ is not symmetric (largest |R⁻¹ − R⁻ᵀ| entry " +
        std::to_string(asymmetry) + ")");
  }
  const Eigen::MatrixXd weight =
      0.5 * (noise_covariance_inverse + noise_covariance_inverse.transpose());

  Eigen::MatrixXd lag_sum = Eigen::MatrixXd::Zero(np, np);
  Eigen::FFT<double> fft;
  fft.SetFlag(Eigen::FFT<double>::HalfSpectrum);
  std::vector<double> padded;
  for (size_t s = 0; s < segments.size(); ++s) {
    const std::string where = "ColouredResidualCovariance: segment " + std::to_string(s) + ": ";
    const Eigen::MatrixXd* residuals = segments[s].residuals;
    const Eigen::MatrixXd* sensitivities = segments[s].sensitivities;
    if (residuals == nullptr || sensitivities == nullptr) {
      throw std::invalid_argument(where + "residuals or sensitivities not set");
    }
    const Eigen::Index n = residuals->cols();
    if (residuals->rows() != ny || sensitivities->rows() != ny || sensitivities->cols() != n * np) {
      throw std::invalid_argument(where + "expected residuals " + std::to_string(ny) + " x N and " +
                                  "sensitivities " + std::to_string(ny) + " x (N·" +
                                  std::to_string(np) + "), got " + Shape(*residuals) + " and " +
                                  Shape(*sensitivities));
    }
    if (n == 0) continue;
    if (n > INT_MAX / 4) {
      throw std::invalid_argument(where + std::to_string(n) + " samples exceed the FFT size limit");
    }
    AccumulateSegment(*residuals, *sensitivities, weight, &fft, &padded, &lag_sum);
  }
  const Eigen::MatrixXd middle = lag_sum.selfadjointView<Eigen::Lower>();
  const Eigen::MatrixXd covariance = information_inverse * middle * information_inverse.transpose();
  return 0.5 * (covariance + covariance.transpose());
}

// Conventions, chosen so that the figures stay comparable with R_vv of the coloured-residual
// correction above:
// - Autocorrelations r(τ) = (1/N) Σ_s Σ_k e_k e_{k+τ} use the residuals as they are, without
//   removing their mean: a residual bias is a model deficiency and shows up as colour.
// - max_lag is clamped to [0, longest segment − 1], so that every examined lag has samples;
//   OutputFit::max_lag reports the value used.
// Degenerate inputs:
// - No samples: num_samples = 0 and every figure is NaN (there is nothing to measure).
// - Measured and modelled both identically zero: U = 0 (the fit is perfect).
// - Constant measured signal (all samples equal): R² = 1 for a perfect fit, otherwise NaN,
//   since there is no variation to explain.
// - All residuals zero: lag-1 coefficient and outside-band fraction are 0 (nothing is coloured).
// - Non-finite samples give NaN figures.
OutputFit ComputeOutputFit(const std::string& name, const std::vector<Eigen::VectorXd>& measured,
                           const std::vector<Eigen::VectorXd>& modelled, int max_lag) {
  if (measured.size() != modelled.size()) {
    throw std::invalid_argument("ComputeOutputFit('" + name +
                                "'): " + std::to_string(measured.size()) + " measured but " +
                                std::to_string(modelled.size()) + " modelled segments");
  }
  OutputFit fit;
  fit.name = name;
  Eigen::Index num_samples = 0;
  Eigen::Index longest = 0;
  for (size_t s = 0; s < measured.size(); ++s) {
    if (measured[s].size() != modelled[s].size()) {
      throw std::invalid_argument("ComputeOutputFit('" + name + "'): segment " + std::to_string(s) +
                                  " has " + std::to_string(measured[s].size()) + " measured but " +
                                  std::to_string(modelled[s].size()) + " modelled samples");
    }
    num_samples += measured[s].size();
    longest = std::max(longest, measured[s].size());
  }
  if (num_samples > INT_MAX) {
    throw std::invalid_argument("ComputeOutputFit('" + name + "'): too many samples");
  }
  fit.num_samples = static_cast<int>(num_samples);
  fit.max_lag = static_cast<int>(
      std::clamp<Eigen::Index>(max_lag, 0, std::max<Eigen::Index>(longest - 1, 0)));
  const double nan = std::numeric_limits<double>::quiet_NaN();
  if (num_samples == 0) {
    fit.residual_rms = fit.theil_inequality = fit.coefficient_of_determination = nan;
    fit.autocorrelation_lag1 = fit.autocorrelation_outside_band = nan;
    return fit;
  }

  const double n = static_cast<double>(num_samples);
  double sum_measured = 0.0, sum_measured_sq = 0.0, sum_modelled_sq = 0.0;
  bool measured_constant = true;
  double first = 0.0;  // any one measured sample, for the constancy test
  for (const Eigen::VectorXd& z : measured) {
    if (z.size() > 0) {
      first = z[0];
      break;
    }
  }
  // Σ_s Σ_k e_k e_{k+τ} for τ = 0 .. max(max_lag, 1); lag 1 is reported whatever max_lag is.
  std::vector<double> lag_products(std::max(fit.max_lag, 1) + 1, 0.0);
  for (size_t s = 0; s < measured.size(); ++s) {
    const Eigen::VectorXd& z = measured[s];
    const Eigen::VectorXd& y = modelled[s];
    const Eigen::VectorXd e = z - y;
    sum_measured += z.sum();
    sum_measured_sq += z.squaredNorm();
    sum_modelled_sq += y.squaredNorm();
    measured_constant = measured_constant && (z.array() == first).all();
    const Eigen::Index len = e.size();
    for (int lag = 0; lag < static_cast<int>(lag_products.size()) && lag < len; ++lag) {
      lag_products[lag] += e.head(len - lag).dot(e.tail(len - lag));
    }
  }
  const double sum_residual_sq = lag_products[0];
  fit.residual_rms = std::sqrt(sum_residual_sq / n);

  const double signal_rms = std::sqrt(sum_measured_sq / n) + std::sqrt(sum_modelled_sq / n);
  fit.theil_inequality = signal_rms > 0.0    ? fit.residual_rms / signal_rms
                         : signal_rms == 0.0 ? 0.0  // both signals identically zero
                                             : nan;

  double sum_deviation_sq = 0.0;
  if (!measured_constant) {
    const double mean = sum_measured / n;
    for (const Eigen::VectorXd& z : measured) sum_deviation_sq += (z.array() - mean).square().sum();
  }
  if (sum_deviation_sq > 0.0) {
    fit.coefficient_of_determination = 1.0 - sum_residual_sq / sum_deviation_sq;
  } else if (measured_constant && sum_residual_sq == 0.0) {
    fit.coefficient_of_determination = 1.0;
  } else {
    fit.coefficient_of_determination = nan;
  }

  bool finite = std::isfinite(sum_residual_sq);
  for (const double p : lag_products) finite = finite && std::isfinite(p);
  if (!finite) {
    fit.autocorrelation_lag1 = fit.autocorrelation_outside_band = nan;
  } else if (sum_residual_sq == 0.0) {
    fit.autocorrelation_lag1 = fit.autocorrelation_outside_band = 0.0;
  } else {
    fit.autocorrelation_lag1 = lag_products[1] / sum_residual_sq;  // 0 without sample pairs
    const double band = 1.96 / std::sqrt(n);
    int outside = 0;
    for (int lag = 1; lag <= fit.max_lag; ++lag) {
      if (std::abs(lag_products[lag] / sum_residual_sq) > band) ++outside;
    }
    fit.autocorrelation_outside_band =
        fit.max_lag > 0 ? static_cast<double>(outside) / fit.max_lag : 0.0;
  }
  return fit;
}

const char* ToString(FitNoiseReference reference) {
  switch (reference) {
    case FitNoiseReference::kOwnEstimate:
      return "own estimate";
    case FitNoiseReference::kGiven:
      return "given";
    case FitNoiseReference::kIdentification:
      return "identification";
  }
  return "?";
}

bool SegmentFit::flagged() const {
  return rms_over_noise > kSegmentFitRmsLimit || autocorrelation_lag1 > kSegmentFitLag1Limit;
}

void SetSegmentFitNoise(double noise_sigma, FitNoiseReference reference, SegmentFit* fit) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const bool usable = noise_sigma > 0.0 && std::isfinite(noise_sigma);
  fit->noise_sigma = usable ? noise_sigma : nan;
  fit->noise_reference = reference;
  fit->rms_over_noise = usable ? fit->residual_rms / noise_sigma : nan;
  fit->mean_residual_over_noise = usable ? fit->mean_residual / noise_sigma : nan;
}

SegmentFit ComputeSegmentFit(const std::string& segment, const std::string& output,
                             const Eigen::RowVectorXd& residuals, const Eigen::RowVectorXd& used,
                             double noise_sigma, FitNoiseReference reference) {
  if (used.size() != 0 && used.size() != residuals.size()) {
    throw std::invalid_argument("ComputeSegmentFit('" + segment + "', '" + output +
                                "'): " + std::to_string(residuals.size()) +
                                " residuals but a mask of " + std::to_string(used.size()));
  }
  SegmentFit fit;
  fit.segment = segment;
  fit.output = output;
  const auto in_use = [&](Eigen::Index k) { return used.size() == 0 || used[k] != 0.0; };
  double sum = 0.0, sum_sq = 0.0, lag1 = 0.0;
  int n = 0;
  for (Eigen::Index k = 0; k < residuals.size(); ++k) {
    if (!in_use(k)) continue;
    ++n;
    sum += residuals[k];
    sum_sq += residuals[k] * residuals[k];
    if (k + 1 < residuals.size() && in_use(k + 1)) lag1 += residuals[k] * residuals[k + 1];
  }
  fit.num_samples = n;
  if (n > 0) {
    fit.residual_rms = std::sqrt(sum_sq / n);
    fit.mean_residual = sum / n;
    fit.autocorrelation_lag1 = sum_sq > 0.0 ? lag1 / sum_sq : 0.0;
  }
  SetSegmentFitNoise(noise_sigma, reference, &fit);
  return fit;
}

}  // namespace mlid
