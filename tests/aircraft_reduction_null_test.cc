// SPDX-License-Identifier: Apache-2.0
// The null case of the reductions of AircraftModel: records flown by the full 6-DOF model
// with measurement noise and nothing unmodelled, fitted by output error with the
// longitudinal and the lateral-directional reduction. A reduction that takes the
// quantities it freezes from the measured channels (FrozenSource::kInputs) must recover
// the true derivatives within their Cramér-Rao bounds; the one that freezes them at the
// trim (FrozenSource::kReferenceState) is measured on the same records, and is biased.
// Each figure is pooled over six seeded records: single records of this null case have
// a heavier upper tail than χ²(k) (two of 26 lateral records exceed the single-record 99 %
// point, with the coupling inputs noisy or noise-free alike), so one record is too weak a
// check (docs/aircraft-model.md §3, null case).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "aircraft_test_sets.h"
#include "mlid/aircraft/aircraft_model.h"
#include "mlid/output_error.h"
#include "mlid/parameters.h"
#include "mlid/segment.h"

namespace mlid::aircraft {
namespace {

using testing::NavionFacts;
using testing::NavionSet;
using F = NavionFacts;

constexpr double kMaxThrust = 3000.0;
constexpr double kEngineLag = 1.5;

AircraftModelOptions NavionOptions() {
  AircraftModelOptions options;
  options.engine.max_thrust_n = kMaxThrust;
  options.engine.time_constant_s = kEngineLag;
  return options;
}

// The level trim the Navion set is built for: α = 0, δe = 0, thrust = drag (the full
// state and the inputs de da dr throttle).
void LevelTrim(Eigen::VectorXd* x, Eigen::VectorXd* u) {
  const double drag = F::Qbar() * F::kAreaM2 * 0.05;
  x->setZero(13);
  (*x)[AircraftModel::kU] = F::kSpeedMps;
  (*x)[AircraftModel::kThrust] = drag;
  u->setZero(4);
  (*u)[3] = drag / kMaxThrust;
}

// The 99 % point of χ² with k degrees of freedom by the Wilson-Hilferty cube-root
// approximation, k (1 − 2/(9k) + z √(2/(9k)))³ with z = Φ⁻¹(0.99) = 2.326348 (Johnson,
// Kotz & Balakrishnan 1994, §18.5): 21.70 for k = 9 (table: 21.67), 26.25 for k = 12
// (26.22), 100.44 for k = 70 (100.43), within 0.15 % of the exact quantile for k ≥ 9.
double ChiSquare99(int k) {
  const double z = 2.326348, a = 2.0 / (9.0 * k);
  return k * std::pow(1.0 - a + z * std::sqrt(a), 3);
}

// A record of the full 6-DOF Navion flown from its level trim through `pilot` (de da dr,
// 3 × N on `time`), with seeded noise on all sixteen outputs.
Record FlyFullModel(const Eigen::VectorXd& time, const Eigen::MatrixXd& pilot, std::uint64_t seed) {
  Eigen::VectorXd x_trim, u_trim;
  LevelTrim(&x_trim, &u_trim);
  const AircraftModel full(std::make_shared<DerivativeSetModel>(NavionSet()), NavionOptions());
  Eigen::MatrixXd inputs = u_trim.replicate(1, time.size());
  inputs.topRows(3) += pilot;
  FlightSimulationOptions sim;
  sim.noise.std_dev.resize(16);
  //                V    alpha  beta   p      q      r      phi    theta  psi
  sim.noise.std_dev << 0.1, 0.002, 0.002, 0.002, 0.002, 0.002, 0.003, 0.003, 0.003,
      // ax  ay    az    h    pdot  qdot  rdot
      0.05, 0.05, 0.05, 0.5, 0.02, 0.02, 0.02;
  sim.noise.seed = seed;
  return SimulateFlight(full, x_trim, time, inputs, sim);
}

struct NullFigure {
  double chi2 = 0.0;     // Σ over the free derivatives of ((estimate − true)/σ_CR)²
  double worst_z = 0.0;  // the largest |estimate − true|/σ_CR
  std::string worst;     // its derivative
  bool converged = false;
  std::string report;
};

// Fits the reduction `options` to `record` by output error, the derivatives `free` started
// 20 % off (the others held at their true values), the frozen-quantity inputs (if any)
// read from the record's measured channels of the same names.
NullFigure FitReduction(const AircraftModelOptions& options, const Record& record,
                        const std::vector<std::string>& free) {
  Eigen::VectorXd x_trim, u_trim;
  LevelTrim(&x_trim, &u_trim);
  const AircraftModel model(std::make_shared<DerivativeSetModel>(NavionSet()), options);
  const ModelSignature& sig = model.signature();
  const Eigen::VectorXd x0 = model.ReduceState(x_trim);
  const Segment segment =
      MakeSegment(record, sig, sig.inputs, sig.outputs, Eigen::VectorXd(), x0, {});
  const Eigen::VectorXd truth = model.nominal_parameters();
  std::vector<Parameter> parameters;
  for (int j = 0; j < model.num_parameters(); ++j) {
    Parameter p;
    p.name = sig.parameters[j];
    p.value = truth[j];
    p.free = std::find(free.begin(), free.end(), p.name) != free.end();
    if (p.free) p.value *= 1.2;
    parameters.push_back(p);
  }
  OutputErrorOptions oe;
  oe.coloured_residual_correction = false;
  const EstimationSummary summary =
      EstimateOutputError(model, ParameterSet(parameters), {segment}, oe);
  NullFigure figure;
  figure.converged = summary.converged();
  figure.report = summary.BriefReport();
  std::cout << ToString(options.reduction) << " reduction, frozen from "
            << ToString(options.frozen_source) << ":\n";
  for (const ParameterEstimate& e : summary.parameters) {
    if (!e.free) continue;
    const int j = IndexOf(sig.parameters, e.name);
    const double z = (e.value - truth[j]) / e.cramer_rao_sigma;
    std::cout << "  " << e.name << " = " << e.value << " +- " << e.cramer_rao_sigma << " (true "
              << truth[j] << ", " << z << " sigma)\n";
    if (!std::isfinite(z)) figure.converged = false;
    figure.chi2 += z * z;
    if (std::abs(z) > figure.worst_z) {
      figure.worst_z = std::abs(z);
      figure.worst = e.name;
    }
  }
  std::cout << "  sum (delta/sigma)^2 = " << figure.chi2 << " over " << free.size()
            << " (chi2_0.99 = " << ChiSquare99(static_cast<int>(free.size())) << ")\n";
  return figure;
}

TEST(AircraftReductionNull, ChiSquareQuantileMatchesTheTable) {
  // Table values of χ²_0.99 (Abramowitz & Stegun 1964, Table 26.8).
  EXPECT_NEAR(ChiSquare99(9), 21.666, 0.04);
  EXPECT_NEAR(ChiSquare99(12), 26.217, 0.04);
  EXPECT_NEAR(ChiSquare99(70), 100.425, 0.03);
}

constexpr std::uint64_t kSeeds[] = {1, 2, 3, 4, 5, 6};
constexpr int kNumSeeds = 6;

// The pooled null figures of one reduction over the seeded records of `pilot`: with the
// frozen quantities from the measured channels, and (`with_reference`) from the trim.
struct PooledFigures {
  double inputs = 0.0;
  double reference = 0.0;
  bool converged = true;
  std::string report;
};

PooledFigures Pool(AircraftModelOptions options, const Eigen::VectorXd& time,
                   const Eigen::MatrixXd& pilot, const std::vector<std::string>& free,
                   bool with_reference = true) {
  PooledFigures pooled;
  for (std::uint64_t seed : kSeeds) {
    const Record record = FlyFullModel(time, pilot, seed);
    options.frozen_source = FrozenSource::kInputs;
    const NullFigure measured = FitReduction(options, record, free);
    NullFigure frozen;
    if (with_reference) {
      options.frozen_source = FrozenSource::kReferenceState;
      frozen = FitReduction(options, record, free);
    }
    if (!measured.converged) {
      pooled.converged = false;
      pooled.report += "seed " + std::to_string(seed) + ": " + measured.report + "\n";
    }
    pooled.inputs += measured.chi2;
    pooled.reference += frozen.chi2;
    std::cout << "seed " << seed << ": frozen from inputs " << measured.chi2;
    if (with_reference) std::cout << ", from the reference state " << frozen.chi2;
    std::cout << "\n";
  }
  std::cout << "pooled over " << kNumSeeds << " records x " << free.size()
            << " derivatives: from inputs " << pooled.inputs;
  if (with_reference) std::cout << ", from the reference state " << pooled.reference;
  std::cout << " (chi2_0.99 = " << ChiSquare99(kNumSeeds * static_cast<int>(free.size())) << ")\n";
  return pooled;
}

TEST(AircraftReductionNull, LateralDirectionalWithMeasuredCouplingIsUnbiased) {
  // Aileron and rudder doublets (20 s at 50 Hz): the bank and sideslip they give the full
  // model also move V, α, q and θ, which the lateral-directional reduction does not
  // integrate. Twelve derivatives, 20 % off at the start; the pooled bound is
  // χ²_0.99(72) = 102.8.
  const int n = 1001;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, 20.0);
  Eigen::MatrixXd pilot = Eigen::MatrixXd::Zero(3, n);
  for (int k = 0; k < n; ++k) {
    const double t = time[k];
    if (t >= 1.0 && t < 2.5) pilot(1, k) = 0.05;
    if (t >= 2.5 && t < 4.0) pilot(1, k) = -0.05;
    if (t >= 9.0 && t < 10.5) pilot(2, k) = 0.06;
    if (t >= 10.5 && t < 12.0) pilot(2, k) = -0.06;
  }
  const std::vector<std::string> free = {"CYbeta", "CYdr",   "Clbeta", "Clp", "Clr",  "Clda",
                                         "Cldr",   "Cnbeta", "Cnp",    "Cnr", "Cnda", "Cndr"};
  Eigen::VectorXd x_trim, u_trim;
  LevelTrim(&x_trim, &u_trim);
  AircraftModelOptions options = NavionOptions();
  options.reduction = AircraftReduction::kLateralDirectional;
  options.reference_state = x_trim;
  const PooledFigures pooled = Pool(options, time, pilot, free);
  ASSERT_TRUE(pooled.converged) << pooled.report;
  const double bound = ChiSquare99(kNumSeeds * 12);
  EXPECT_LT(pooled.inputs, bound);
  // The same records and fits with V, α, q, θ, h frozen at the trim: the check has the
  // power to see the bias of a reduction that misses the coupling.
  EXPECT_GT(pooled.reference, bound);
}

TEST(AircraftReductionNull, LongitudinalWithMeasuredAltitudeAndLateralStatesIsUnbiased) {
  // An elevator 3-2-1-1 and 32 s of the phugoid it starts (40 s at 50 Hz): the full model
  // stays wings level (the β, p, r, φ inputs read their noise) and its altitude moves
  // between −12 m and +8 m, which changes the density that the reduction without an
  // altitude state sees: from the measured h with kInputs, from the trim with
  // kReferenceState. Nine derivatives, 20 % off at the start; the pooled bound is
  // χ²_0.99(54) = 81.1.
  const int n = 2001;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, 40.0);
  Eigen::MatrixXd pilot = Eigen::MatrixXd::Zero(3, n);
  const double step = 0.6;  // s
  for (int k = 0; k < n; ++k) {
    const double t = time[k] - 1.0;
    if (t >= 0.0 && t < 3 * step) pilot(0, k) = 0.03;
    if (t >= 3 * step && t < 5 * step) pilot(0, k) = -0.03;
    if (t >= 5 * step && t < 6 * step) pilot(0, k) = 0.03;
    if (t >= 6 * step && t < 7 * step) pilot(0, k) = -0.03;
  }
  const std::vector<std::string> free = {"CD0", "CDalpha", "CL0", "CLalpha", "CLde",
                                         "Cm0", "Cmalpha", "Cmq", "Cmde"};
  Eigen::VectorXd x_trim, u_trim;
  LevelTrim(&x_trim, &u_trim);
  AircraftModelOptions options = NavionOptions();
  options.reduction = AircraftReduction::kLongitudinal;
  options.reference_state = x_trim;
  const PooledFigures pooled = Pool(options, time, pilot, free);
  ASSERT_TRUE(pooled.converged) << pooled.report;
  const double bound = ChiSquare99(kNumSeeds * 9);
  EXPECT_LT(pooled.inputs, bound);
  EXPECT_GT(pooled.reference, bound);
  // With h as a state (longitudinal_with_altitude) the reduction needs only β, p, r, φ
  // from the measurements; on this wings-level record they are zero plus noise. (Frozen
  // at the trim instead, it pools 48.6: what biased the reduction above was the density.)
  options.longitudinal_with_altitude = true;
  const PooledFigures with_altitude = Pool(options, time, pilot, free, false);
  ASSERT_TRUE(with_altitude.converged) << with_altitude.report;
  EXPECT_LT(with_altitude.inputs, bound);
}

}  // namespace
}  // namespace mlid::aircraft
