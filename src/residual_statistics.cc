// SPDX-License-Identifier: Apache-2.0
#include <Eigen/Core>
#include <algorithm>
#include <climits>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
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

// The transforms of AccumulateSegment: forward DFTs, y_f = Σ_t x_t e^{−2πi f t / L}, of
// kLanes complex sequences at once. Element (t, b) of a set of sequences is at
// [t · kLanes + b] of separate real and imaginary arrays, so that every butterfly's
// innermost loop runs over the lanes and vectorises (AVX2 where the CPU has it, chosen at
// run time; SSE2 otherwise: the same operations in the same order, so the same bits).
// Stockham autosort (no bit reversal), radix 4 first, then 2, 3 and 5; the twiddles
// e^{−2πi t / L} come from one table per length.
constexpr int kLanes = 4;

#if defined(__GNUC__) && defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && \
    !defined(__clang__)
#define MLID_LANE_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define MLID_LANE_CLONES
#endif

// kLanes doubles as one value (GCC/Clang vector extension): one AVX2 register, two SSE2;
// loads and stores through it are unaligned and may alias the doubles.
typedef double Lanes
    __attribute__((vector_size(kLanes * sizeof(double)), aligned(sizeof(double)), may_alias));
inline void Load(Lanes* v, const double* p) { *v = *reinterpret_cast<const Lanes*>(p); }
inline void Store(double* p, const Lanes* v) { *reinterpret_cast<Lanes*>(p) = *v; }

// One Stockham stage of sub-transforms of length `len` (m = len / R of them per stride s):
// y[q + s (R p + k)] = w^{p k} Σ_j x[q + s (p + j m)] e^{−2πi j k / R}, w = e^{−2πi / len}.
// The table holds e^{−2πi t / L} with L = len · step.
template <int R>
MLID_LANE_CLONES void Stage(int len, int s, int step, const double* __restrict wr,
                            const double* __restrict wi, const double* __restrict xr,
                            const double* __restrict xi, double* __restrict yr,
                            double* __restrict yi) {
  const int m = len / R;
  const size_t jump = static_cast<size_t>(s) * m * kLanes;  // from x[.. + j m] to the next j
  const size_t out_jump = static_cast<size_t>(s) * kLanes;  // from y[.. + k] to the next k
  // ω = e^{−2πi/R}: radix 3, ω = −1/2 + i t3; radix 5, ω = c1 + i t1 and ω² = c2 + i t2.
  const double t3 = wi[m * step], c1 = wr[m * step], t1 = wi[m * step];
  const double c2 = wr[(2 * m * step) % (len * step)], t2 = wi[(2 * m * step) % (len * step)];
  for (int p = 0; p < m; ++p) {
    double tr[R], ti[R];  // w^{p k}
    for (int k = 0; k < R; ++k) {
      tr[k] = wr[p * k * step];
      ti[k] = wi[p * k * step];
    }
    for (int q = 0; q < s; ++q) {
      const size_t in = static_cast<size_t>(q + s * p) * kLanes;
      const size_t out = static_cast<size_t>(q + s * R * p) * kLanes;
      Lanes ar[R], ai[R], yr_[R], yi_[R];
      for (int j = 0; j < R; ++j) {
        Load(&ar[j], xr + in + j * jump);
        Load(&ai[j], xi + in + j * jump);
      }
      if constexpr (R == 4) {
        const Lanes t0r = ar[0] + ar[2], t0i = ai[0] + ai[2];
        const Lanes t1r = ar[0] - ar[2], t1i = ai[0] - ai[2];
        const Lanes t2r = ar[1] + ar[3], t2i = ai[1] + ai[3];
        const Lanes t3r = ar[1] - ar[3], t3i = ai[1] - ai[3];
        yr_[0] = t0r + t2r;
        yi_[0] = t0i + t2i;
        yr_[1] = t1r + t3i;  // t1 − i t3
        yi_[1] = t1i - t3r;
        yr_[2] = t0r - t2r;
        yi_[2] = t0i - t2i;
        yr_[3] = t1r - t3i;  // t1 + i t3
        yi_[3] = t1i + t3r;
      } else if constexpr (R == 2) {
        yr_[0] = ar[0] + ar[1];
        yi_[0] = ai[0] + ai[1];
        yr_[1] = ar[0] - ar[1];
        yi_[1] = ai[0] - ai[1];
      } else if constexpr (R == 3) {
        // y1,2 = a0 − (a1 + a2)/2 ± i t3 (a1 − a2).
        const Lanes sr = ar[1] + ar[2], si = ai[1] + ai[2];
        const Lanes dr = t3 * (ar[1] - ar[2]), di = t3 * (ai[1] - ai[2]);
        const Lanes hr = ar[0] - 0.5 * sr, hi = ai[0] - 0.5 * si;
        yr_[0] = ar[0] + sr;
        yi_[0] = ai[0] + si;
        yr_[1] = hr - di;
        yi_[1] = hi + dr;
        yr_[2] = hr + di;
        yi_[2] = hi - dr;
      } else {
        // y1,4 = A1 ± i B1, y2,3 = A2 ± i B2 with A1 = a0 + c1 s1 + c2 s2,
        // B1 = t1 d1 + t2 d2, A2 = a0 + c2 s1 + c1 s2, B2 = t2 d1 − t1 d2,
        // s1 = a1 + a4, d1 = a1 − a4, s2 = a2 + a3, d2 = a2 − a3.
        const Lanes s1r = ar[1] + ar[4], s1i = ai[1] + ai[4];
        const Lanes d1r = ar[1] - ar[4], d1i = ai[1] - ai[4];
        const Lanes s2r = ar[2] + ar[3], s2i = ai[2] + ai[3];
        const Lanes d2r = ar[2] - ar[3], d2i = ai[2] - ai[3];
        const Lanes a1r = ar[0] + c1 * s1r + c2 * s2r, a1i = ai[0] + c1 * s1i + c2 * s2i;
        const Lanes b1r = t1 * d1r + t2 * d2r, b1i = t1 * d1i + t2 * d2i;
        const Lanes a2r = ar[0] + c2 * s1r + c1 * s2r, a2i = ai[0] + c2 * s1i + c1 * s2i;
        const Lanes b2r = t2 * d1r - t1 * d2r, b2i = t2 * d1i - t1 * d2i;
        yr_[0] = ar[0] + s1r + s2r;
        yi_[0] = ai[0] + s1i + s2i;
        yr_[1] = a1r - b1i;
        yi_[1] = a1i + b1r;
        yr_[2] = a2r - b2i;
        yi_[2] = a2i + b2r;
        yr_[3] = a2r + b2i;
        yi_[3] = a2i - b2r;
        yr_[4] = a1r + b1i;
        yi_[4] = a1i - b1r;
      }
      Store(yr + out, &yr_[0]);
      Store(yi + out, &yi_[0]);
      for (int k = 1; k < R; ++k) {
        const Lanes vr = yr_[k] * tr[k] - yi_[k] * ti[k];
        const Lanes vi = yr_[k] * ti[k] + yi_[k] * tr[k];
        Store(yr + out + k * out_jump, &vr);
        Store(yi + out + k * out_jump, &vi);
      }
    }
  }
}

class LaneFft {
 public:
  explicit LaneFft(int length) : length_(length), wr_(length), wi_(length) {
    for (int t = 0; t < length; ++t) {
      const double angle = -2.0 * M_PI * static_cast<double>(t) / static_cast<double>(length);
      wr_[t] = std::cos(angle);
      wi_[t] = std::sin(angle);
    }
    int rest = length;
    for (const int radix : {4, 2, 3, 5}) {
      while (rest % radix == 0) {
        radices_.push_back(radix);
        rest /= radix;
      }
    }
    if (rest != 1) throw std::logic_error("LaneFft: length with a prime factor above 5");
    const size_t size = static_cast<size_t>(length) * kLanes;
    work_r_.resize(size);
    work_i_.resize(size);
    input_r.resize(size);
    input_i.resize(size);
  }
  int length() const { return length_; }
  // The caller's buffers for Forward, length() · kLanes each.
  std::vector<double> input_r, input_i;

  // Transforms (re, im) in place; each holds length() · kLanes values.
  void Forward(double* re, double* im) {
    double *xr = re, *xi = im, *yr = work_r_.data(), *yi = work_i_.data();
    int len = length_, stride = 1;
    for (const int radix : radices_) {
      const int step = length_ / len;
      const double *wr = wr_.data(), *wi = wi_.data();
      switch (radix) {
        case 4:
          Stage<4>(len, stride, step, wr, wi, xr, xi, yr, yi);
          break;
        case 2:
          Stage<2>(len, stride, step, wr, wi, xr, xi, yr, yi);
          break;
        case 3:
          Stage<3>(len, stride, step, wr, wi, xr, xi, yr, yi);
          break;
        default:
          Stage<5>(len, stride, step, wr, wi, xr, xi, yr, yi);
          break;
      }
      len /= radix;
      stride *= radix;
      std::swap(xr, yr);
      std::swap(xi, yi);
    }
    if (xr != re) {
      std::copy(xr, xr + static_cast<size_t>(length_) * kLanes, re);
      std::copy(xi, xi + static_cast<size_t>(length_) * kLanes, im);
    }
  }

 private:
  int length_;
  std::vector<double> wr_, wi_;  // e^{−2πi t / L}
  std::vector<int> radices_;
  std::vector<double> work_r_, work_i_;
};

// Adds Σ_i Σ_j S_iᵀ R⁻¹ R_vv(j − i) R⁻¹ S_j of one segment to `lag_sum`.
//
// With R_vv(τ) = (1/N) Σ_k v_k v_{k+τ}ᵀ the double sum is a Gram matrix,
//
//   Σ_i Σ_j S_iᵀ R⁻¹ R_vv(j − i) R⁻¹ S_j = (1/N) Σ_τ g(τ) g(τ)ᵀ,
//   g(τ) = Σ_i S_iᵀ u_{i+τ},   u = R⁻¹ v,   |τ| < N,
//
// (substitute τ = k − i), so it is positive semi-definite by construction and only the np
// correlations g need to be formed: g_r = Σ_q corr(S_qr, u_q), whose transform is
// G_r = Σ_q conj(FFT S_qr) · FFT u_q. Zero padding to L >= 2N − 1 keeps the circular
// correlation free of wrap-around for all lags, and by Parseval's theorem the sum over all
// lags is one over the frequencies, Σ_τ g(τ) g(τ)ᵀ = (1/L) Σ_f Re G(f) G(f)ᴴ: no inverse
// transforms. The half spectrum of a real sequence suffices (bins 1 .. L/2 − 1 count twice),
// and two real sequences go through one complex transform (x + i y).
// Cost: ny² N + ny (np + 1) / 2 complex FFTs of length L + ny np L + np² L;
// memory O((ny + np) L).
//
// The sensitivity S_qr at sample t is sensitivities[t · sample_stride + r · column_stride + q]
// (either layout of ResidualSequence).
void AccumulateSegment(const Eigen::MatrixXd& residuals, const double* sensitivities,
                       Eigen::Index sample_stride, Eigen::Index column_stride,
                       const Eigen::MatrixXd& noise_covariance_inverse,
                       std::unique_ptr<LaneFft>* fft, Eigen::MatrixXd* lag_sum) {
  const Eigen::Index ny = residuals.rows();
  const Eigen::Index n = residuals.cols();
  const Eigen::Index np = lag_sum->rows();
  const int length = FftLength(2 * n - 1);
  const Eigen::Index bins = length / 2 + 1;
  if (!*fft || (*fft)->length() != length) *fft = std::make_unique<LaneFft>(length);
  std::vector<double>& zr = (*fft)->input_r;
  std::vector<double>& zi = (*fft)->input_i;

  // The sequences: first the ny weighted residuals u_q, then the sensitivity S_qr as
  // number ny + r ny + q. Pairs of them are one complex sequence, kLanes pairs one
  // transform.
  const Eigen::MatrixXd weighted = noise_covariance_inverse * residuals;  // u_k, ny x N
  const Eigen::Index block = ny * np;
  const Eigen::Index count = ny + block;
  // Spectra (bins x ny) of the u_q, and G (bins x np).
  Eigen::MatrixXd ur(bins, ny), ui(bins, ny);
  Eigen::MatrixXd gr = Eigen::MatrixXd::Zero(bins, np), gi = Eigen::MatrixXd::Zero(bins, np);
  Eigen::VectorXd xr(bins), xi(bins), yr(bins), yi(bins);  // one lane's two spectra
  // The u_q come first and fill whole transforms of their own, so that their spectra are
  // known before the first sensitivity's.
  const Eigen::Index u_pairs = (ny + 1) / 2;
  const Eigen::Index u_groups = (u_pairs + kLanes - 1) / kLanes;
  const Eigen::Index s_pairs = (block + 1) / 2;
  const Eigen::Index groups = u_groups + (s_pairs + kLanes - 1) / kLanes;
  for (Eigen::Index g = 0; g < groups; ++g) {
    // Sequence numbers of lane b's real and imaginary parts (-1: none).
    Eigen::Index first[kLanes], second[kLanes];
    for (int b = 0; b < kLanes; ++b) {
      const bool of_u = g < u_groups;
      const Eigen::Index pair = of_u ? g * kLanes + b : (g - u_groups) * kLanes + b;
      const Eigen::Index offset = of_u ? 0 : ny, end = of_u ? ny : count;
      first[b] = offset + 2 * pair < end ? offset + 2 * pair : -1;
      second[b] = offset + 2 * pair + 1 < end ? offset + 2 * pair + 1 : -1;
    }
    std::fill(zr.begin(), zr.end(), 0.0);
    std::fill(zi.begin(), zi.end(), 0.0);
    for (int b = 0; b < kLanes; ++b) {
      for (int half = 0; half < 2; ++half) {
        const Eigen::Index c = half == 0 ? first[b] : second[b];
        if (c < 0) continue;
        // Sequence c at sample t: u_c(t), or S_qr(t) with c = ny + r ny + q.
        const double* from = c < ny ? weighted.data() + c
                                    : sensitivities + (c - ny) / ny * column_stride + (c - ny) % ny;
        const Eigen::Index from_step = c < ny ? ny : sample_stride;
        double* to = (half == 0 ? zr.data() : zi.data()) + b;
        for (Eigen::Index t = 0; t < n; ++t) to[t * kLanes] = from[t * from_step];
      }
    }
    (*fft)->Forward(zr.data(), zi.data());
    // X(f) = (Z(f) + conj Z(L − f)) / 2, Y(f) = (Z(f) − conj Z(L − f)) / 2i.
    for (int b = 0; b < kLanes; ++b) {
      if (first[b] < 0) continue;
      for (Eigen::Index f = 0; f < bins; ++f) {
        const Eigen::Index mirror = f == 0 ? 0 : length - f;
        const double a = zr[f * kLanes + b], bb = zi[f * kLanes + b];
        const double c = zr[mirror * kLanes + b], d = zi[mirror * kLanes + b];
        xr(f) = 0.5 * (a + c);
        xi(f) = 0.5 * (bb - d);
        yr(f) = 0.5 * (bb + d);
        yi(f) = 0.5 * (c - a);
      }
      for (int half = 0; half < 2; ++half) {
        const Eigen::Index c = half == 0 ? first[b] : second[b];
        if (c < 0) continue;
        const Eigen::VectorXd& sr = half == 0 ? xr : yr;
        const Eigen::VectorXd& si = half == 0 ? xi : yi;
        if (c < ny) {
          ur.col(c) = sr;
          ui.col(c) = si;
        } else {
          // Sequence c is S_qr: G_r += conj(S_qr) U_q = (sr ur + si ui) + i (sr ui − si ur).
          const Eigen::Index q = (c - ny) % ny, r = (c - ny) / ny;
          gr.col(r).array() += sr.array() * ur.col(q).array() + si.array() * ui.col(q).array();
          gi.col(r).array() += sr.array() * ui.col(q).array() - si.array() * ur.col(q).array();
        }
      }
    }
  }
  // Σ over the whole spectrum from the half: bins 1 .. L/2 − 1 stand for two (L is even).
  const double root_two = std::sqrt(2.0);
  gr.middleRows(1, bins - 2) *= root_two;
  gi.middleRows(1, bins - 2) *= root_two;
  const double scale = 1.0 / (static_cast<double>(n) * static_cast<double>(length));
  lag_sum->selfadjointView<Eigen::Lower>().rankUpdate(gr.transpose(), scale);
  lag_sum->selfadjointView<Eigen::Lower>().rankUpdate(gi.transpose(), scale);
}

}  // namespace

namespace {

// R⁻¹ made exactly symmetric, after checking that it is to rounding: it enters on both
// sides of R_vv, and the Gram form of AccumulateSegment needs it symmetric. (A NaN in R⁻¹
// is not caught here: it propagates into the result.)
Eigen::MatrixXd SymmetricWeight(const Eigen::MatrixXd& noise_covariance_inverse,
                                const char* caller) {
  const Eigen::Index ny = noise_covariance_inverse.rows();
  const double asymmetry =
      (noise_covariance_inverse - noise_covariance_inverse.transpose()).cwiseAbs().maxCoeff();
  if (ny > 0 && asymmetry > 1e-10 * noise_covariance_inverse.cwiseAbs().maxCoeff()) {
    throw std::invalid_argument(std::string(caller) +
                                ": R⁻¹ is not symmetric (largest |R⁻¹ − R⁻ᵀ| entry " +
                                std::to_string(asymmetry) + ")");
  }
  return 0.5 * (noise_covariance_inverse + noise_covariance_inverse.transpose());
}

// Adds the lag sum of one segment with np sensitivity columns to the lower triangle of
// `lag_sum`, after checking its shapes (`where` starts the messages).
void AddSegmentLagSum(const ResidualSequence& segment, const Eigen::MatrixXd& weight,
                      const std::string& where, Eigen::MatrixXd* lag_sum) {
  const Eigen::Index ny = weight.rows();
  const Eigen::Index np = lag_sum->rows();
  const Eigen::MatrixXd* residuals = segment.residuals;
  const Eigen::MatrixXd* sensitivities = segment.sensitivities;
  if (residuals == nullptr || sensitivities == nullptr) {
    throw std::invalid_argument(where + "residuals or sensitivities not set");
  }
  const Eigen::Index n = residuals->cols();
  const bool shaped = segment.sample_major
                          ? sensitivities->rows() == n * ny && sensitivities->cols() == np
                          : sensitivities->rows() == ny && sensitivities->cols() == n * np;
  if (residuals->rows() != ny || !shaped) {
    const std::string expected = segment.sample_major
                                     ? "(N·" + std::to_string(ny) + ") x " + std::to_string(np)
                                     : std::to_string(ny) + " x (N·" + std::to_string(np) + ")";
    throw std::invalid_argument(where + "expected residuals " + std::to_string(ny) +
                                " x N and sensitivities " + expected + ", got " +
                                Shape(*residuals) + " and " + Shape(*sensitivities));
  }
  if (n == 0) return;
  if (n > INT_MAX / 4) {
    throw std::invalid_argument(where + std::to_string(n) + " samples exceed the FFT size limit");
  }
  // The transform of the last length used on this thread, with its twiddles and buffers.
  thread_local std::unique_ptr<LaneFft> fft;
  const Eigen::Index sample_stride = segment.sample_major ? ny : ny * np;
  const Eigen::Index column_stride = segment.sample_major ? n * ny : ny;
  AccumulateSegment(*residuals, sensitivities->data(), sample_stride, column_stride, weight, &fft,
                    lag_sum);
}

}  // namespace

Eigen::MatrixXd ColouredResidualLagSum(const ResidualSequence& segment,
                                       const Eigen::MatrixXd& noise_covariance_inverse,
                                       int num_columns) {
  const Eigen::Index ny = noise_covariance_inverse.rows();
  if (noise_covariance_inverse.cols() != ny || num_columns < 0) {
    throw std::invalid_argument("ColouredResidualLagSum: expected a square R⁻¹ and np >= 0, got " +
                                Shape(noise_covariance_inverse) +
                                " and np = " + std::to_string(num_columns));
  }
  const Eigen::MatrixXd weight =
      SymmetricWeight(noise_covariance_inverse, "ColouredResidualLagSum");
  Eigen::MatrixXd lag_sum = Eigen::MatrixXd::Zero(num_columns, num_columns);
  AddSegmentLagSum(segment, weight, "ColouredResidualLagSum: ", &lag_sum);
  return lag_sum.selfadjointView<Eigen::Lower>();
}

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
  const Eigen::MatrixXd weight =
      SymmetricWeight(noise_covariance_inverse, "ColouredResidualCovariance");
  Eigen::MatrixXd lag_sum = Eigen::MatrixXd::Zero(np, np);
  for (size_t s = 0; s < segments.size(); ++s) {
    AddSegmentLagSum(segments[s], weight,
                     "ColouredResidualCovariance: segment " + std::to_string(s) + ": ", &lag_sum);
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
