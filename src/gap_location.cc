// SPDX-License-Identifier: Apache-2.0
// Where a residual lives: its RMS per time window and its power per octave band, in noise
// units (docs/gap.md, "Where the gap lies").
#include <algorithm>
#include <cmath>
#include <complex>
#include <unsupported/Eigen/FFT>
#include <vector>

#include "mlid/gap.h"

namespace mlid {
namespace {

// The octave bands of an N-sample record at sample time dt: bins k of the one-sided
// periodogram (k = 0 … N/2, f_k = k / (N dt)) from the Nyquist frequency down, halving,
// while a band still holds at least 4 bins; the last one starts at 0.
struct BinRange {
  int first = 0;
  int last = 0;  // inclusive
};
std::vector<BinRange> OctaveBins(int n) {
  std::vector<BinRange> bands;
  const int top = n / 2;
  int high = top;
  while (true) {
    const int low = high / 2 + 1;
    if (high - low + 1 < 4 || low <= 1) break;
    bands.push_back({low, high});
    high = low - 1;
  }
  if (high >= 0) bands.push_back({0, high});
  std::reverse(bands.begin(), bands.end());
  return bands;
}

}  // namespace

std::vector<GapLocation> LocateResiduals(
    const std::string& record, GapRole role, const std::vector<std::string>& outputs,
    const Eigen::VectorXd& time_s, const Eigen::MatrixXd& residuals, const Eigen::MatrixXd& used,
    const Eigen::VectorXd& noise_sigma, double window_s, const Eigen::MatrixXd& measured) {
  std::vector<GapLocation> cells;
  // The regime channels the record has.
  std::vector<int> regime;
  std::vector<std::string> regime_names;
  for (const char* name : {"alpha", "beta", "V", "mach"}) {
    for (size_t i = 0; i < outputs.size(); ++i) {
      if (outputs[i] == name && static_cast<Eigen::Index>(i) < measured.rows() &&
          measured.cols() == residuals.cols()) {
        regime.push_back(static_cast<int>(i));
        regime_names.push_back(name);
      }
    }
  }
  const int n = static_cast<int>(residuals.cols());
  if (n < 2 || time_s.size() != n) return cells;
  const double dt = (time_s[n - 1] - time_s[0]) / (n - 1);
  // Windows of `per` samples; a last one shorter than half a window joins the one before.
  const int per = std::max(2, static_cast<int>(std::lround(window_s / dt)));
  std::vector<std::pair<int, int>> windows;  // [begin, end)
  for (int b = 0; b < n; b += per) windows.push_back({b, std::min(n, b + per)});
  if (windows.size() > 1 && windows.back().second - windows.back().first < per / 2) {
    windows[windows.size() - 2].second = n;
    windows.pop_back();
  }
  const std::vector<BinRange> bins = OctaveBins(n);
  Eigen::FFT<double> fft;
  std::vector<double> series(static_cast<size_t>(n));
  std::vector<std::complex<double>> spectrum;
  for (int i = 0; i < static_cast<int>(residuals.rows()); ++i) {
    GapLocation cell;
    cell.record = record;
    cell.role = role;
    cell.output = i < static_cast<int>(outputs.size()) ? outputs[static_cast<size_t>(i)] : "";
    const double sigma = i < noise_sigma.size() ? noise_sigma[i] : 0.0;
    auto is_used = [&](int k) { return used.rows() <= i || used(i, k) != 0.0; };
    int num_used = 0;
    for (int k = 0; k < n; ++k) {
      const bool u = is_used(k) && std::isfinite(residuals(i, k));
      series[static_cast<size_t>(k)] = u ? residuals(i, k) : 0.0;
      num_used += u ? 1 : 0;
    }
    if (!(sigma > 0.0) || num_used < 2) {
      cells.push_back(std::move(cell));
      continue;
    }
    double worst = -1.0;
    for (const auto& [begin, end] : windows) {
      GapLocation::Window w;
      w.start_s = time_s[begin];
      w.end_s = time_s[end - 1];
      double sum = 0.0;
      for (int k = begin; k < end; ++k) {
        if (!is_used(k) || !std::isfinite(residuals(i, k))) continue;
        sum += residuals(i, k) * residuals(i, k);
        ++w.num_samples;
      }
      w.rms_over_noise = w.num_samples > 0 ? std::sqrt(sum / w.num_samples) / sigma : 0.0;
      w.regime = regime_names;
      w.regime_min.resize(static_cast<Eigen::Index>(regime.size()));
      w.regime_max.resize(static_cast<Eigen::Index>(regime.size()));
      for (size_t r = 0; r < regime.size(); ++r) {
        const auto span = measured.row(regime[r]).segment(begin, end - begin);
        w.regime_min[static_cast<Eigen::Index>(r)] = span.minCoeff();
        w.regime_max[static_cast<Eigen::Index>(r)] = span.maxCoeff();
      }
      if (w.num_samples > 0 && w.rms_over_noise > worst) {
        worst = w.rms_over_noise;
        cell.worst_window = static_cast<int>(cell.windows.size());
      }
      cell.windows.push_back(w);
    }
    // E|V_k|² = n σ² for white noise over the n samples used, at every bin.
    fft.fwd(spectrum, series);
    const double scale = 1.0 / (static_cast<double>(num_used) * sigma * sigma);
    worst = -1.0;
    for (const BinRange& r : bins) {
      GapLocation::Band b;
      b.low_hz = r.first / (n * dt);
      b.high_hz = r.last / (n * dt);
      double sum = 0.0;
      for (int k = r.first; k <= r.last; ++k) sum += std::norm(spectrum[static_cast<size_t>(k)]);
      b.num_bins = r.last - r.first + 1;
      b.power_over_noise = sum * scale / b.num_bins;
      if (b.power_over_noise > worst) {
        worst = b.power_over_noise;
        cell.worst_band = static_cast<int>(cell.bands.size());
      }
      cell.bands.push_back(b);
    }
    cells.push_back(std::move(cell));
  }
  return cells;
}

ResidualEvidence ComputeResidualEvidence(const std::vector<Segment>& segments,
                                         const std::vector<Eigen::MatrixXd>& outputs) {
  ResidualEvidence e;
  if (outputs.size() != segments.size() || segments.empty()) {
    e.mean_r1 = e.max_cross_correlation = std::nan("");
    return e;
  }
  double r1_sum = 0.0;
  int cells = 0;
  for (size_t s = 0; s < segments.size(); ++s) {
    const Segment& seg = segments[s];
    const Eigen::Index n = seg.measurements.cols();
    if (outputs[s].rows() != seg.measurements.rows() || outputs[s].cols() != n || n < 3) continue;
    Eigen::MatrixXd v = seg.measurements - outputs[s];
    for (Eigen::Index i = 0; i < v.rows(); ++i) {
      for (Eigen::Index k = 0; k < n; ++k) {
        const bool used = seg.output_used.rows() <= i || seg.output_used(i, k) != 0.0;
        if (!used || !std::isfinite(v(i, k))) v(i, k) = 0.0;  // not used: no contribution
      }
      const double square = v.row(i).squaredNorm();
      if (!(square > 0.0)) continue;
      r1_sum += v.row(i).head(n - 1).dot(v.row(i).tail(n - 1)) / square;
      ++cells;
    }
    // The cross-correlation of mean-removed signals (a residual's offset is not the input's).
    Eigen::MatrixXd w = v;
    for (Eigen::Index i = 0; i < w.rows(); ++i) {
      double sum = 0.0;
      int used = 0;
      for (Eigen::Index k = 0; k < n; ++k) {
        if (seg.output_used.rows() > i && seg.output_used(i, k) == 0.0) continue;
        sum += w(i, k);
        ++used;
      }
      const double mean = used > 0 ? sum / used : 0.0;
      for (Eigen::Index k = 0; k < n; ++k) {
        if (seg.output_used.rows() <= i || seg.output_used(i, k) != 0.0) w(i, k) -= mean;
      }
    }
    const int lags =
        std::max(1, static_cast<int>(std::lround(1.0 / std::max(seg.sample_time_s, 1e-6))));
    for (Eigen::Index j = 0; j < seg.inputs.rows(); ++j) {
      if (seg.inputs.cols() != n) continue;
      const Eigen::RowVectorXd u = seg.inputs.row(j).array() - seg.inputs.row(j).mean();
      const double uu = u.squaredNorm();
      if (!(uu > 0.0)) continue;  // an input that does not move
      for (Eigen::Index i = 0; i < w.rows(); ++i) {
        const double vv = w.row(i).squaredNorm();
        if (!(vv > 0.0)) continue;
        for (int l = 0; l <= lags && l < n; ++l) {
          const double c = u.head(n - l).dot(w.row(i).tail(n - l)) / std::sqrt(uu * vv);
          e.max_cross_correlation = std::max(e.max_cross_correlation, std::abs(c));
        }
      }
    }
  }
  e.mean_r1 = cells > 0 ? r1_sum / cells : std::nan("");
  return e;
}

}  // namespace mlid
