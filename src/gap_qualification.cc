// SPDX-License-Identifier: Apache-2.0
// The qualification figures of a gap diagnosis' records: the handling-quality figures each
// manoeuvre yields on the airplane, the simulator and the simulator with the fixes, with
// their margins against the Part 60 tolerances (docs/gap.md, "The qualification figures").
#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "mlid/aircraft/handling_qualities.h"
#include "mlid/gap.h"

namespace mlid {
namespace {

namespace hq = aircraft;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kDeg = hq::kHandlingPi / 180.0;
constexpr int kReplicas = 16;
// The bank changes whose time to bank is reported (those the airplane reaches).
const std::vector<double> kBankChanges = {5 * kDeg,  10 * kDeg, 20 * kDeg, 30 * kDeg,
                                          45 * kDeg, 60 * kDeg, 90 * kDeg};

int Index(const std::vector<std::string>& names, const char* name) {
  const auto it = std::find(names.begin(), names.end(), name);
  return it == names.end() ? -1 : static_cast<int>(it - names.begin());
}

// The time after which input u stays within 5 % of its excursion of its last value (the
// end of the manoeuvre's input), or NaN when it does not move.
double InputEndTime(const Eigen::VectorXd& t, const Eigen::VectorXd& u) {
  const double excursion = u.maxCoeff() - u.minCoeff();
  if (!(excursion > 0.0)) return kNaN;
  const double last = u[u.size() - 1];
  for (Eigen::Index k = u.size() - 1; k >= 0; --k) {
    if (std::abs(u[k] - last) > 0.05 * excursion) {
      return k + 1 < t.size() ? t[k + 1] : kNaN;
    }
  }
  return kNaN;  // it never left its last value: it does not move
}

// The time the aileron holds a step from: after its start, the input stays within 10 % of
// its excursion of the value it stepped to until the returned end (NaN when it never holds
// for 2 s: a doublet or a pulse).
double StepHoldEnd(const Eigen::VectorXd& t, const Eigen::VectorXd& u, double start_s) {
  const double excursion = (u.array() - u[0]).abs().maxCoeff();
  Eigen::Index k0 = 0;
  while (k0 < t.size() && t[k0] < start_s) ++k0;
  if (k0 >= t.size()) return kNaN;
  Eigen::Index k = k0;
  while (k + 1 < t.size() && std::abs(u[k + 1] - u[k0]) <= 0.1 * excursion) ++k;
  return t[k] - start_s >= 2.0 ? t[k] : kNaN;
}

// The figures one response (the rows of `y`, in output order) yields for this record's
// inputs.
hq::FigureSet Figures(const std::vector<std::string>& inputs,
                      const std::vector<std::string>& outputs, const Eigen::VectorXd& t,
                      const Eigen::MatrixXd& u, const Eigen::MatrixXd& y) {
  hq::FigureSet set;
  if (y.cols() != t.size() || y.rows() != static_cast<Eigen::Index>(outputs.size())) return set;
  if (!y.allFinite()) return set;  // a diverged flight has no figures
  const double t_end = t[t.size() - 1];
  const int de = Index(inputs, "de"), da = Index(inputs, "da"), dr = Index(inputs, "dr");
  const int q = Index(outputs, "q"), p = Index(outputs, "p"), r = Index(outputs, "r");
  const int phi = Index(outputs, "phi");
  auto free_response = [&](int input, int output, const char* mode, double longest_s) {
    if (input < 0 || output < 0) return;
    const double from = InputEndTime(t, u.row(input).transpose());
    if (!std::isfinite(from) || t_end - from < 3.0) return;
    hq::OscillationFitOptions o;
    o.window = {from, std::min(t_end, from + longest_s)};
    o.fit_linear_drift = true;
    set.AddOscillation(mode, hq::FitDampedOscillation(t, y.row(output).transpose(), o));
  };
  free_response(de, q, "short_period", 3.0);
  free_response(dr, r, "dutch_roll", 20.0);
  if (da >= 0 && (phi >= 0 || p >= 0)) {
    const Eigen::VectorXd aileron = u.row(da).transpose();
    const double start = hq::InputStartTime(t, aileron);
    if (std::isfinite(start)) {
      set.AddTimeToBank(
          phi >= 0 ? hq::TimeToBankFromBankAngle(t, y.row(phi).transpose(), start, kBankChanges)
                   : hq::TimeToBankFromRollRate(t, y.row(p).transpose(), start, kBankChanges));
      const double hold = StepHoldEnd(t, aileron, start);
      if (p >= 0 && std::isfinite(hold)) {
        set.AddRollMode(
            hq::FitFirstOrderStep(t, y.row(p).transpose(), start, hq::TimeWindow{start, hold}));
      }
    }
  }
  return set;
}

std::vector<hq::FigureTolerance> Tolerances() {
  std::vector<hq::FigureTolerance> all = hq::Part60Tolerances();
  for (double change : kBankChanges) {
    const std::string name = "time_to_bank_" + std::to_string(std::lround(change / kDeg));
    bool listed = false;
    for (const hq::FigureTolerance& t : all) listed = listed || t.name == name;
    if (!listed) {
      all.push_back({name, 0.0, 0.10, "by analogy with time_to_bank_30 (±10 %)"});
    }
  }
  return all;
}

}  // namespace

GapQualification QualifyRecord(const std::string& record, GapRole role,
                               const std::vector<std::string>& input_names,
                               const std::vector<std::string>& output_names,
                               const Eigen::VectorXd& time_s, const Eigen::MatrixXd& inputs,
                               const Eigen::MatrixXd& measured, const Eigen::MatrixXd& simulator,
                               const Eigen::MatrixXd& corrected,
                               const Eigen::VectorXd& noise_sigma) {
  GapQualification out;
  out.record = record;
  out.role = role;
  if (time_s.size() < 10 || inputs.cols() != time_s.size()) return out;
  const hq::FigureSet airplane = Figures(input_names, output_names, time_s, inputs, measured);
  if (airplane.figures().empty()) return out;
  const hq::FigureSet before = Figures(input_names, output_names, time_s, inputs, simulator);
  const hq::FigureSet after =
      corrected.size() > 0 ? Figures(input_names, output_names, time_s, inputs, corrected) : before;
  // The noise scatter of each figure: the method on replicas of the response closest to
  // the airplane plus white noise of the noise σ (a fixed seed: the same on every run).
  const Eigen::MatrixXd& closest = corrected.size() > 0 ? corrected : simulator;
  std::vector<hq::FigureSet> replicas;
  if (closest.rows() == measured.rows() && closest.cols() == measured.cols() &&
      noise_sigma.size() == measured.rows()) {
    std::mt19937_64 rng(20261224);
    std::normal_distribution<double> unit(0.0, 1.0);
    for (int m = 0; m < kReplicas; ++m) {
      Eigen::MatrixXd y = closest;
      for (Eigen::Index k = 0; k < y.cols(); ++k) {
        for (Eigen::Index i = 0; i < y.rows(); ++i) {
          const double sigma = std::isfinite(noise_sigma[i]) ? noise_sigma[i] : 0.0;
          y(i, k) += sigma * unit(rng);
        }
      }
      replicas.push_back(Figures(input_names, output_names, time_s, inputs, y));
    }
  }
  // The band of (HQ-5): |sim − airplane| ≤ max(absolute, relative · |airplane|).
  const std::vector<hq::FigureTolerance> tolerances = Tolerances();
  for (size_t i = 0; i < tolerances.size(); ++i) {
    const hq::Figure* real = airplane.Find(tolerances[i].name);
    if (real == nullptr || !std::isfinite(real->value)) continue;  // not this manoeuvre's
    GapQualification::Row row;
    row.name = real->name;
    row.unit = real->unit;
    row.method = real->method;
    row.airplane = real->value;
    row.allowed = std::max(tolerances[i].absolute, tolerances[i].relative * std::abs(real->value));
    row.source = tolerances[i].source;
    auto value = [&](const hq::FigureSet& set) {
      const hq::Figure* f = set.Find(row.name);
      return f != nullptr && std::isfinite(f->value) ? f->value : kNaN;
    };
    row.simulator = value(before);
    row.corrected = value(after);
    row.margin_before = std::abs(row.simulator - row.airplane) / row.allowed;
    row.margin_after = std::abs(row.corrected - row.airplane) / row.allowed;
    double sum = 0.0, square = 0.0;
    int count = 0;
    for (const hq::FigureSet& set : replicas) {
      const double v = value(set);
      if (!std::isfinite(v)) continue;
      sum += v;
      square += v * v;
      ++count;
    }
    // A method that finds no figure in most replicas cannot resolve it either.
    row.noise_scatter = count >= kReplicas / 2
                            ? std::sqrt(std::max(0.0, (square - sum * sum / count) / (count - 1)))
                            : std::numeric_limits<double>::infinity();
    row.resolved = row.noise_scatter <= 0.5 * row.allowed;
    out.rows.push_back(row);
  }
  return out;
}

}  // namespace mlid
