// SPDX-License-Identifier: Apache-2.0
// Buffet is random: no deterministic term added to the simulator can reproduce it, so it is
// fitted where it shows, in the spectra of the accelerometers' residuals (docs/gap.md,
// "Buffet"). Each window's periodogram ordinates are independent exponential variables of
// mean S_w(f_m) (Whittle 1953; Percival & Walden 1993, §6.6), which gives the likelihood.
#include "gap_buffet.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <string>
#include <vector>

#include "nlopt_optimizer.h"

namespace mlid {

double GapBuffet::Variance(double alpha, double mach) const {
  const double onset_here =
      onset + (mach_slope_estimated ? onset_mach_slope * (mach - mach_reference) : 0.0);
  const double r = std::max(alpha - onset_here, 0.0);
  return growth * growth * r * r;
}

namespace internal {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// The window lengths and sample times met (usually one): the ordinates m = m_lo … m_hi of
// an n-sample window and the weights 2 cos(2π m τ / n), τ = 1 … n − 1, of the expected
// periodogram (G-5).
struct Shape {
  int n = 0;
  double dt = 0.0;
  int m_lo = 0, m_hi = 0;
  Eigen::MatrixXd weights;  // (m_hi − m_lo + 1) × (n − 1)
};

struct Window {
  int shape = 0;
  Eigen::VectorXd ordinates;  // I(f_m) = |Σ v_k e^{−2πi m k/n}|² / n
  Eigen::VectorXd alpha, mach;
};

// The autocorrelation ρ_τ, τ = 1 … n − 1, of the unit-variance resonance: the AR(2) whose
// poles are the continuous resonance's, z = exp((−ζω ± iω√(1−ζ²)) Δt).
Eigen::VectorXd Autocorrelation(const Shape& s, double frequency_hz, double damping) {
  const double w = 2.0 * M_PI * frequency_hz;
  const double r = std::exp(-damping * w * s.dt);
  const double phi1 = 2.0 * r * std::cos(w * std::sqrt(1.0 - damping * damping) * s.dt);
  const double phi2 = -r * r;
  Eigen::VectorXd rho(s.n - 1);
  double previous = 1.0, current = phi1 / (1.0 - phi2);
  for (int tau = 1; tau < s.n; ++tau) {
    rho[tau - 1] = current;
    const double next = phi1 * current + phi2 * previous;
    previous = current;
    current = next;
  }
  return rho;
}

// The parameters in natural units: σ, α₀, a, f_b, ζ, and α₁ when estimated.
struct Theta {
  double sigma, onset, growth, frequency, damping, slope;
};

struct Problem {
  std::vector<Shape> shapes;
  std::vector<Window> windows;
  bool mach_slope = false;
  double mach_reference = 0.0;
  double alpha_range = 1.0;
  int num_ordinates = 0;

  // The lag products c_τ = Σ_j r_j r_{j+τ}, τ = 0 … n − 1, of the window's ramp r_j =
  // max(α_j − α_on(M_j), 0).
  Eigen::VectorXd LagProducts(const Window& w, const Theta& t) const {
    const Eigen::Index n = w.alpha.size();
    Eigen::VectorXd r(n);
    for (Eigen::Index j = 0; j < n; ++j) {
      const double dm = mach_slope ? w.mach[j] - mach_reference : 0.0;
      r[j] = std::max(w.alpha[j] - t.onset - t.slope * dm, 0.0);
    }
    Eigen::VectorXd c(n);
    for (Eigen::Index tau = 0; tau < n; ++tau) {
      c[tau] = r.head(n - tau).dot(r.tail(n - tau));
    }
    return c;
  }

  // S_w(f_m) of every window (G-5): σ² + a² (c₀ + Σ_τ 2 cos(2π m τ/n) c_τ ρ_τ) / n, the
  // expected periodogram of white noise plus the modulated resonance a r_j x_j.
  std::vector<Eigen::VectorXd> Spectra(const Theta& t) const {
    std::vector<Eigen::VectorXd> rho(shapes.size());
    for (size_t s = 0; s < shapes.size(); ++s) {
      rho[s] = Autocorrelation(shapes[s], t.frequency, t.damping);
    }
    std::vector<Eigen::VectorXd> spectra;
    spectra.reserve(windows.size());
    for (const Window& w : windows) {
      const Shape& sh = shapes[static_cast<size_t>(w.shape)];
      const Eigen::VectorXd c = LagProducts(w, t);
      const Eigen::VectorXd cr = c.tail(sh.n - 1).cwiseProduct(rho[static_cast<size_t>(w.shape)]);
      Eigen::VectorXd s = sh.weights * cr;
      s.array() += c[0];
      s *= t.growth * t.growth / sh.n;
      s.array() += t.sigma * t.sigma;
      spectra.push_back(std::move(s));
    }
    return spectra;
  }

  // The negative Whittle log-likelihood Σ_w Σ_m ln S + I/S (G-6).
  double Cost(const Theta& t) const {
    const std::vector<Eigen::VectorXd> spectra = Spectra(t);
    double cost = 0.0;
    for (size_t w = 0; w < windows.size(); ++w) {
      cost += (spectra[w].array().log() + windows[w].ordinates.array() / spectra[w].array()).sum();
    }
    return cost;
  }

  // The Whittle information Σ (∂S/∂θ)(∂S/∂θ)ᵀ / S² in the natural parameters (σ, α₀, a,
  // f_b, ζ[, α₁]), the derivatives by central differences of the spectra.
  Eigen::MatrixXd Information(const Theta& t) const {
    const int p = mach_slope ? 6 : 5;
    const std::vector<Eigen::VectorXd> s0 = Spectra(t);
    std::vector<std::vector<Eigen::VectorXd>> d(static_cast<size_t>(p));
    for (int i = 0; i < p; ++i) {
      Theta plus = t, minus = t;
      double* pp[6] = {&plus.sigma,     &plus.onset,   &plus.growth,
                       &plus.frequency, &plus.damping, &plus.slope};
      double* pm[6] = {&minus.sigma,     &minus.onset,   &minus.growth,
                       &minus.frequency, &minus.damping, &minus.slope};
      const double scale[6] = {t.sigma, 1e-3 * alpha_range, t.growth, t.frequency, t.damping, 1e-1};
      const double h = 1e-4 * scale[i];
      *pp[i] += h;
      *pm[i] -= h;
      const std::vector<Eigen::VectorXd> up = Spectra(plus), down = Spectra(minus);
      for (size_t w = 0; w < up.size(); ++w)
        d[static_cast<size_t>(i)].push_back((up[w] - down[w]) / (2.0 * h));
    }
    Eigen::MatrixXd info = Eigen::MatrixXd::Zero(p, p);
    for (size_t w = 0; w < s0.size(); ++w) {
      for (Eigen::Index m = 0; m < s0[w].size(); ++m) {
        Eigen::VectorXd g(p);
        for (int i = 0; i < p; ++i) g[i] = d[static_cast<size_t>(i)][w][m];
        info += g * g.transpose() / (s0[w][m] * s0[w][m]);
      }
    }
    return info;
  }
};

// The optimiser works on u ∈ [0, 1]^d, x = lower + u (upper − lower): BOBYQA's trust region
// is a ball, and α₀ (hundredths of a radian) and f_b (hertz) differ in scale by 10³.
struct Search {
  const Problem* problem;
  std::vector<double> lower, upper;
  std::vector<double> X(const std::vector<double>& u) const {
    std::vector<double> x(u.size());
    for (size_t i = 0; i < u.size(); ++i) x[i] = lower[i] + u[i] * (upper[i] - lower[i]);
    return x;
  }
};

Theta FromX(const std::vector<double>& x, bool slope) {
  return {std::exp(x[0]), x[1], std::exp(x[2]), x[3], x[4], slope ? x[5] : 0.0};
}

double Objective(const std::vector<double>& u, std::vector<double>& /*gradient*/, void* data) {
  const Search& search = *static_cast<const Search*>(data);
  const Problem& p = *search.problem;
  const double c = p.Cost(FromX(search.X(u), p.mach_slope));
  return std::isfinite(c) ? c : 1e300;
}

double Quantile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  const size_t i = static_cast<size_t>(q * static_cast<double>(v.size() - 1));
  return v[i];
}

}  // namespace

BuffetFit FitBuffet(const std::vector<Segment>& identify,
                    const std::vector<Eigen::MatrixXd>& residuals,
                    const std::vector<Eigen::MatrixXd>& regime, int channel,
                    const std::string& channel_name, int alpha, int mach, double window_s) {
  BuffetFit fit;
  GapCandidate& k = fit.candidate;
  k.effect = "buffet";
  k.target = channel_name;
  k.cost = kNaN;
  k.residual_r1 = k.input_cross_correlation = kNaN;
  fit.buffet.channel = channel_name;
  Problem p;
  // The windows of every identify record: whole windows whose samples are all used in the
  // channel, α and Mach.
  auto used = [](const Segment& s, int row, int col) {
    return row < 0 || s.output_used.size() == 0 || s.output_used(row, col) > 0.0;
  };
  double mach_low = 1e300, mach_high = -1e300, mach_sum = 0.0;
  int mach_count = 0;
  for (size_t s = 0; s < identify.size() && s < residuals.size(); ++s) {
    const Segment& seg = identify[s];
    const double dt = seg.sample_time_s;
    const int n = std::max(16, static_cast<int>(std::lround(window_s / dt)));
    int shape = -1;
    for (size_t i = 0; i < p.shapes.size(); ++i) {
      if (p.shapes[i].n == n && p.shapes[i].dt == dt) shape = static_cast<int>(i);
    }
    if (shape < 0) {
      Shape sh;
      sh.n = n;
      sh.dt = dt;
      sh.m_lo = 2;  // the lowest ordinates carry the slow residual of the model, not buffet
      sh.m_hi = (n - 1) / 2;
      if (sh.m_hi - sh.m_lo < 3) {
        k.message = "buffet: a " + std::to_string(window_s) + " s window has too few ordinates";
        return fit;
      }
      sh.weights.resize(sh.m_hi - sh.m_lo + 1, n - 1);
      for (int m = sh.m_lo; m <= sh.m_hi; ++m) {
        for (int tau = 1; tau < n; ++tau) {
          sh.weights(m - sh.m_lo, tau - 1) = 2.0 * std::cos(2.0 * M_PI * m * tau / n);
        }
      }
      shape = static_cast<int>(p.shapes.size());
      p.shapes.push_back(sh);
    }
    const Shape& sh = p.shapes[static_cast<size_t>(shape)];
    for (int start = 0; start + n <= seg.num_samples(); start += n) {
      bool all = true;
      for (int j = start; j < start + n && all; ++j) {
        all = used(seg, channel, j) && used(seg, alpha, j) && used(seg, mach, j);
      }
      if (!all) continue;
      Window w;
      w.shape = shape;
      w.ordinates.resize(sh.m_hi - sh.m_lo + 1);
      for (int m = sh.m_lo; m <= sh.m_hi; ++m) {
        double re = 0.0, im = 0.0;
        for (int j = 0; j < n; ++j) {
          const double v = residuals[s](channel, start + j);
          re += v * std::cos(2.0 * M_PI * m * j / n);
          im -= v * std::sin(2.0 * M_PI * m * j / n);
        }
        w.ordinates[m - sh.m_lo] = (re * re + im * im) / n;
      }
      w.alpha = regime[s].row(alpha).segment(start, n).transpose();
      if (mach >= 0) {
        w.mach = regime[s].row(mach).segment(start, n).transpose();
        mach_low = std::min(mach_low, w.mach.minCoeff());
        mach_high = std::max(mach_high, w.mach.maxCoeff());
        mach_sum += w.mach.sum();
        mach_count += n;
      }
      p.num_ordinates += static_cast<int>(w.ordinates.size());
      p.windows.push_back(w);
    }
  }
  fit.num_ordinates = p.num_ordinates;
  if (p.windows.size() < 2) {
    k.message = "buffet: fewer than two whole " + std::to_string(window_s) +
                " s windows in the identify records";
    return fit;
  }
  p.mach_slope = mach >= 0 && mach_high - mach_low > 0.05;
  p.mach_reference = mach_count > 0 ? mach_sum / mach_count : 0.0;
  fit.buffet.mach_reference = p.mach_reference;
  fit.buffet.mach_slope_estimated = p.mach_slope;

  // The white spectrum: S = σ̂², σ̂² the mean ordinate (its Whittle estimate).
  std::vector<double> all_ordinates, all_alpha;
  double sum = 0.0;
  for (const Window& w : p.windows) {
    for (Eigen::Index m = 0; m < w.ordinates.size(); ++m) all_ordinates.push_back(w.ordinates[m]);
    for (Eigen::Index j = 0; j < w.alpha.size(); ++j) all_alpha.push_back(w.alpha[j]);
    sum += w.ordinates.sum();
  }
  const double white = sum / p.num_ordinates;
  const double cost_white = p.num_ordinates * (std::log(white) + 1.0);

  // Starts: the noise from the median ordinate (an exponential's median is S ln 2), the
  // frequency at the largest mean ordinate of the first shape, the onset at α quantiles.
  const double sigma0 = std::sqrt(Quantile(all_ordinates, 0.5) / std::log(2.0));
  const Shape& first = p.shapes.front();
  Eigen::VectorXd mean_ordinate = Eigen::VectorXd::Zero(first.m_hi - first.m_lo + 1);
  for (const Window& w : p.windows) {
    if (w.shape == 0) mean_ordinate += w.ordinates;
  }
  Eigen::Index peak = 0;
  mean_ordinate.maxCoeff(&peak);
  const double f0 = static_cast<double>(peak + first.m_lo) / (first.n * first.dt);
  const double alpha_low = Quantile(all_alpha, 0.0), alpha_high = Quantile(all_alpha, 1.0);
  const double range = std::max(alpha_high - alpha_low, 1e-6);
  p.alpha_range = range;
  double f_low = 1e300, f_high = 1e300;
  for (const Shape& sh : p.shapes) {
    // A peak needs an ordinate on either side: one below the lowest kept is only a slope.
    f_low = std::min(f_low, (sh.m_lo + 1.0) / (sh.n * sh.dt));
    f_high = std::min(f_high, 0.98 * 0.5 / sh.dt);
  }
  const int dim = p.mach_slope ? 6 : 5;
  const std::vector<double> lower = {
      std::log(sigma0) - 3.0, alpha_low, std::log(1e-3 * sigma0 / range), f_low, 0.01, -1.0};
  const std::vector<double> upper = {
      std::log(sigma0) + 1.0, alpha_high, std::log(1e4 * sigma0 / range), f_high, 0.5, 1.0};
  const Search search{&p, std::vector<double>(lower.begin(), lower.begin() + dim),
                      std::vector<double>(upper.begin(), upper.begin() + dim)};
  std::vector<double> best;
  double best_cost = 1e300;
  std::string failure;
  for (double q : {0.1, 0.3, 0.5, 0.7, 0.9}) {
    const double onset = Quantile(all_alpha, q);
    Theta t{sigma0, onset, 0.0, std::clamp(f0, f_low, f_high), 0.1, 0.0};
    // The growth that puts the excess power of the windows above the onset into the peak.
    double excess = 0.0, weight = 0.0;
    t.growth = 1.0;
    t.sigma = 0.0;
    const std::vector<Eigen::VectorXd> unit = p.Spectra(t);
    for (size_t w = 0; w < p.windows.size(); ++w) {
      excess += (p.windows[w].ordinates.array() - sigma0 * sigma0).sum();
      weight += unit[w].sum();
    }
    if (!(weight > 0.0)) continue;
    const double growth = std::sqrt(std::max(excess, 1e-6 * sigma0 * sigma0) / weight);
    std::vector<double> x = {std::log(sigma0), onset, std::log(growth), t.frequency, 0.1};
    if (p.mach_slope) x.push_back(0.0);
    for (int i = 0; i < dim; ++i) {
      x[static_cast<size_t>(i)] = std::clamp(
          x[static_cast<size_t>(i)], lower[static_cast<size_t>(i)], upper[static_cast<size_t>(i)]);
    }
    try {
      // BOBYQA from the start, then once more from where it stopped (a fresh trust region).
      std::vector<double> u(static_cast<size_t>(dim));
      for (size_t i = 0; i < u.size(); ++i) {
        u[i] = (x[i] - search.lower[i]) / (search.upper[i] - search.lower[i]);
      }
      double value = 0.0;
      for (int pass = 0; pass < 2; ++pass) {
        NloptOptimizer opt(NLOPT_LN_BOBYQA, static_cast<unsigned>(dim));
        opt.SetLowerBounds(std::vector<double>(u.size(), 0.0));
        opt.SetUpperBounds(std::vector<double>(u.size(), 1.0));
        opt.SetMinObjective(Objective, const_cast<Search*>(&search));
        opt.SetMaxEvaluations(3000);
        opt.SetRelativeFunctionTolerance(1e-13);
        opt.SetRelativeStepTolerance(1e-10);
        opt.Optimize(u, value);
      }
      if (value < best_cost) {
        best_cost = value;
        best = search.X(u);
      }
    } catch (const std::exception& e) {
      failure = e.what();
    }
  }
  if (best.empty()) {
    k.message = "buffet: the Whittle fit failed" + (failure.empty() ? "" : ": " + failure);
    return fit;
  }
  const Theta t = FromX(best, p.mach_slope);
  k.cost = best_cost;
  k.score = 2.0 * (cost_white - best_cost);
  const int added = p.mach_slope ? 5 : 4;  // σ is in both spectra
  k.delta_bic = -k.score + added * std::log(static_cast<double>(p.num_ordinates));
  // Cramér-Rao σ from the Whittle information at the estimate.
  const Eigen::MatrixXd info = p.Information(t);
  Eigen::VectorXd sd = Eigen::VectorXd::Constant(info.rows(), kNaN);
  const Eigen::LDLT<Eigen::MatrixXd> ldlt(info);
  if (ldlt.info() == Eigen::Success && ldlt.isPositive()) {
    const Eigen::MatrixXd cov = ldlt.solve(Eigen::MatrixXd::Identity(info.rows(), info.cols()));
    for (Eigen::Index i = 0; i < cov.rows(); ++i) {
      if (cov(i, i) > 0.0) sd[i] = std::sqrt(cov(i, i));
    }
  }
  GapBuffet& b = fit.buffet;
  b.onset = t.onset;
  b.onset_mach_slope = t.slope;
  b.growth = t.growth;
  b.frequency_hz = t.frequency;
  b.damping = t.damping;
  b.noise_sigma = t.sigma;
  const std::string c = channel_name + ".buffet_";
  b.parameters = {{c + "onset", t.onset, sd[1]},
                  {c + "growth", t.growth, sd[2]},
                  {c + "frequency", t.frequency, sd[3]},
                  {c + "damping", t.damping, sd[4]}};
  if (p.mach_slope) b.parameters.push_back({c + "onset_mach_slope", t.slope, sd[5]});
  k.parameters = b.parameters;
  k.converged = std::isfinite(best_cost);
  // A peak at the lowest frequency allowed is the tail of power below it: a slow residual.
  if (t.frequency < f_low * 1.01 + 1e-9) {
    k.converged = false;
    k.message = "buffet: the peak lies at the lowest frequency the windows resolve (" +
                std::to_string(f_low) + " Hz): a slow residual, not buffet";
    return fit;
  }
  if (!p.mach_slope) {
    k.message = mach < 0 ? "onset Mach slope held at 0: no mach channel"
                         : "onset Mach slope held at 0: the records span less than 0.05 Mach";
  }
  return fit;
}

double BuffetRmsRatio(const GapBuffet& buffet, const Segment& s, const Eigen::MatrixXd& regime,
                      const Eigen::RowVectorXd& v, int channel, int alpha, int mach, double sigma) {
  double num = 0.0, den = 0.0;
  for (int j = 0; j < s.num_samples(); ++j) {
    if (s.output_used.size() > 0 && !(s.output_used(channel, j) > 0.0)) continue;
    const double m = mach >= 0 ? regime(mach, j) : 0.0;
    num += v[j] * v[j];
    den += sigma * sigma + buffet.Variance(regime(alpha, j), m);
  }
  return den > 0.0 ? std::sqrt(num / den) : kNaN;
}

}  // namespace internal
}  // namespace mlid
