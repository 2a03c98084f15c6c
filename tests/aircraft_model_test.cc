// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/aircraft_model.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <memory>

#include "aircraft_test_sets.h"
#include "mlid/aircraft/atmosphere.h"
#include "mlid/aircraft/trim.h"
#include "mlid/error.h"
#include "mlid/io/csv_reader.h"
#include "mlid/io/record_writer.h"
#include "mlid/output_error.h"
#include "mlid/parameters.h"
#include "mlid/segment.h"

namespace mlid::aircraft {
namespace {

using testing::NavionFacts;
using testing::NavionSet;
using testing::Term;
using F = NavionFacts;

constexpr double kMaxThrust = 3000.0;
constexpr double kEngineLag = 1.5;

AircraftModelOptions NavionOptions() {
  AircraftModelOptions options;
  options.engine.max_thrust_n = kMaxThrust;
  options.engine.time_constant_s = kEngineLag;
  return options;
}

std::shared_ptr<const DerivativeSetModel> NavionAero() {
  return std::make_shared<DerivativeSetModel>(NavionSet());
}

// The level trim the Navion set is built for: α = 0, δe = 0, thrust = drag.
void LevelTrim(Eigen::VectorXd* x, Eigen::VectorXd* u) {
  const double drag = F::Qbar() * F::kAreaM2 * 0.05;
  x->setZero(13);
  (*x)[AircraftModel::kU] = F::kSpeedMps;
  (*x)[AircraftModel::kThrust] = drag;
  u->setZero(4);
  (*u)[3] = drag / kMaxThrust;
}

Eigen::VectorXd Dynamics(const Model& model, const Eigen::VectorXd& x, const Eigen::VectorXd& u,
                         const Eigen::VectorXd& theta, Eigen::MatrixXd* a = nullptr,
                         Eigen::MatrixXd* b = nullptr, Eigen::MatrixXd* e = nullptr) {
  auto evaluator = model.NewEvaluator();
  ModelPoint point;
  point.state = x.data();
  point.input = u.data();
  point.parameters = theta.data();
  Eigen::VectorXd xdot(model.num_states());
  ModelJacobians jac;
  if (a) {
    a->resize(model.num_states(), model.num_states());
    jac.wrt_state = a->data();
  }
  if (b) {
    b->resize(model.num_states(), model.num_inputs());
    jac.wrt_input = b->data();
  }
  if (e) {
    e->resize(model.num_states(), model.num_parameters());
    jac.wrt_parameters = e->data();
  }
  EXPECT_TRUE(evaluator->Dynamics(point, xdot.data(), jac));
  return xdot;
}

Eigen::VectorXd Outputs(const Model& model, const Eigen::VectorXd& x, const Eigen::VectorXd& u,
                        const Eigen::VectorXd& theta, Eigen::MatrixXd* c = nullptr) {
  auto evaluator = model.NewEvaluator();
  ModelPoint point;
  point.state = x.data();
  point.input = u.data();
  point.parameters = theta.data();
  Eigen::VectorXd y(model.num_outputs());
  ModelJacobians jac;
  if (c) {
    c->resize(model.num_outputs(), model.num_states());
    jac.wrt_state = c->data();
  }
  EXPECT_TRUE(evaluator->Outputs(point, y.data(), jac));
  return y;
}

TEST(AircraftModel, SignatureNamesStatesInputsOutputsAndParameters) {
  const AircraftModel model(NavionAero(), NavionOptions());
  EXPECT_EQ(model.num_states(), 13);
  EXPECT_EQ(model.signature().inputs, (std::vector<std::string>{"de", "da", "dr", "throttle"}));
  EXPECT_EQ(model.num_outputs(), 16);
  EXPECT_EQ(model.signature().outputs[1], "alpha");
  EXPECT_EQ(model.num_parameters(), 23);  // every Navion term is a constant
  EXPECT_EQ(model.signature().parameters[0], "CD0");
  EXPECT_EQ(model.jacobian_method(), Model::JacobianMethod::kAutomatic);
}

TEST(AircraftModel, SteadyLevelTrimHoldsStill) {
  const AircraftModel model(NavionAero(), NavionOptions());
  Eigen::VectorXd x, u;
  LevelTrim(&x, &u);
  const Eigen::VectorXd xdot = Dynamics(model, x, u, model.nominal_parameters());
  Eigen::VectorXd expected = Eigen::VectorXd::Zero(13);
  expected[AircraftModel::kX] = F::kSpeedMps;  // it flies north
  EXPECT_LT((xdot - expected).cwiseAbs().maxCoeff(), 1e-11) << xdot.transpose();
  // Flown for 60 s at 50 Hz with RK4 it stays there.
  const int n = 3001;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, 60.0);
  const Eigen::MatrixXd inputs = u.replicate(1, n);
  const Record record = SimulateFlight(model, x, time, inputs);
  for (const char* channel : {"alpha", "beta", "q", "p", "r", "theta", "phi", "psi"}) {
    EXPECT_LT(record.values(channel).cwiseAbs().maxCoeff(), 1e-9) << channel;
  }
  EXPECT_LT((record.values("V").array() - F::kSpeedMps).abs().maxCoeff(), 1e-9);
  EXPECT_LT(record.values("h").cwiseAbs().maxCoeff(), 1e-8);
  EXPECT_LT((record.values("az").array() + F::kGravity).abs().maxCoeff(), 1e-9);
}

// The small-perturbation state matrix of the Navion at its level trim, assembled by hand
// from the dimensional derivatives (Etkin & Reid 1996, §4.9 and Table 4.4, body axes =
// stability axes since α₀ = θ₀ = 0), with the altitude (density gradient of the ISA
// troposphere) and engine-lag columns the full model adds.
struct HandMatrices {
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(13, 13);
  Eigen::MatrixXd b = Eigen::MatrixXd::Zero(13, 4);
};

HandMatrices AssembleByHand() {
  const double m = F::kMassKg, g = F::kGravity, u0 = F::kSpeedMps;
  const double s = F::kAreaM2, b = F::kSpanM, c = F::kChordM;
  const double rho = F::Density();
  const double qs = 0.5 * rho * u0 * u0 * s;
  // ISA troposphere: dρ/dh / ρ = −(g₀/R + dT/dH) / T₀ at sea level.
  const double drho = -(IsaConstants::kGravityMps2 / IsaConstants::kGasConstantJKgK - 0.0065) /
                      IsaConstants::kSeaLevelTemperatureK;
  const double cl0 = F::TrimLift(), cd0 = 0.05, cda = 0.33, cla = 4.44, clq = 3.8, clde = 0.355;
  const double cma = -0.683, cmq = -9.96, cmad = -4.36, cmde = -0.923;
  const double xu = -2.0 * qs * cd0 / u0, xw = qs * (cl0 - cda) / u0, xh = -qs * cd0 * drho;
  const double zu = -2.0 * qs * cl0 / u0, zw = -qs * (cla + cd0) / u0;
  const double zq = -qs * clq * c / (2.0 * u0), zh = -qs * cl0 * drho, zde = -qs * clde;
  const double mw = qs * c * cma / u0, mq = qs * c * cmq * c / (2.0 * u0);
  const double mad = qs * c * cmad * c / (2.0 * u0), mde = qs * c * cmde;
  const double yv = qs * -0.564 / u0, ydr = qs * 0.157;
  const double lv = qs * b * -0.074 / u0, lp = qs * b * -0.410 * b / (2.0 * u0),
               lr = qs * b * 0.107 * b / (2.0 * u0), lda = qs * b * -0.134, ldr = qs * b * 0.107;
  const double nv = qs * b * 0.071 / u0, np = qs * b * -0.0575 * b / (2.0 * u0),
               nr = qs * b * -0.125 * b / (2.0 * u0), nda = qs * b * -0.0035, ndr = qs * b * -0.072;
  enum { U, V, W, P, Q, R, PHI, THETA, PSI, X, Y, H, T };
  HandMatrices hm;
  Eigen::MatrixXd& a = hm.a;
  a(U, U) = xu / m;
  a(U, W) = xw / m;
  a(U, THETA) = -g;
  a(U, H) = xh / m;
  a(U, T) = 1.0 / m;
  a(V, V) = yv / m;
  a(V, R) = -u0;
  a(V, PHI) = g;
  a(W, U) = zu / m;
  a(W, W) = zw / m;
  a(W, Q) = u0 + zq / m;
  a(W, H) = zh / m;
  // q̇ = (M_w w + M_q q + M_α̇ α̇) / Iyy with α̇ = ẇ / u0.
  for (int j = 0; j < 13; ++j) a(Q, j) = mad * a(W, j) / (u0 * F::kIyy);
  a(Q, W) += mw / F::kIyy;
  a(Q, Q) += mq / F::kIyy;
  // ṗ, ṙ from [Ixx −Ixz; −Ixz Izz] [ṗ; ṙ] = [L; N].
  Eigen::Matrix2d inertia;
  inertia << F::kIxx, -F::kIxz, -F::kIxz, F::kIzz;
  const Eigen::Matrix2d gamma = inertia.inverse();
  Eigen::Matrix<double, 2, 3> ln;
  ln << lv, lp, lr, nv, np, nr;
  const Eigen::Matrix<double, 2, 3> pr = gamma * ln;
  const int lat[] = {V, P, R};
  for (int j = 0; j < 3; ++j) {
    a(P, lat[j]) = pr(0, j);
    a(R, lat[j]) = pr(1, j);
  }
  a(PHI, P) = 1.0;
  a(THETA, Q) = 1.0;
  a(PSI, R) = 1.0;
  a(X, U) = 1.0;
  a(Y, V) = 1.0;
  a(Y, PSI) = u0;
  a(H, W) = -1.0;
  a(H, THETA) = u0;
  a(T, T) = -1.0 / kEngineLag;
  Eigen::MatrixXd& bm = hm.b;  // inputs de da dr throttle
  bm(W, 0) = zde / m;
  bm(Q, 0) = (mde + mad * zde / (m * u0)) / F::kIyy;
  bm(V, 2) = ydr / m;
  Eigen::Matrix2d controls;
  controls << lda, ldr, nda, ndr;
  const Eigen::Matrix2d pr_controls = gamma * controls;
  bm(P, 1) = pr_controls(0, 0);
  bm(P, 2) = pr_controls(0, 1);
  bm(R, 1) = pr_controls(1, 0);
  bm(R, 2) = pr_controls(1, 1);
  bm(T, 3) = kMaxThrust / kEngineLag;
  return hm;
}

TEST(AircraftModel, LinearisationEqualsTheHandAssembledStateMatrix) {
  const AircraftModel model(NavionAero(), NavionOptions());
  Eigen::VectorXd x, u;
  LevelTrim(&x, &u);
  const LinearModel linear = Linearize(model, x, u, model.nominal_parameters());
  const HandMatrices hand = AssembleByHand();
  for (int i = 0; i < 13; ++i) {
    for (int j = 0; j < 13; ++j) {
      EXPECT_NEAR(linear.a(i, j), hand.a(i, j), 1e-8 * std::max(1.0, std::abs(hand.a(i, j))))
          << "A(" << model.signature().states[i] << ", " << model.signature().states[j] << ")";
    }
    for (int j = 0; j < 4; ++j) {
      EXPECT_NEAR(linear.b(i, j), hand.b(i, j), 1e-8 * std::max(1.0, std::abs(hand.b(i, j))))
          << "B(" << model.signature().states[i] << ", " << model.signature().inputs[j] << ")";
    }
  }
}

TEST(AircraftModel, ModesFollowFromTheHandAssembledMatrix) {
  const AircraftModel model(NavionAero(), NavionOptions());
  Eigen::VectorXd x, u;
  LevelTrim(&x, &u);
  const ModalSummary modes = AnalyzeModes(Linearize(model, x, u, model.nominal_parameters()));
  ASSERT_TRUE(modes.ok) << modes.Report();
  EXPECT_EQ(modes.coupling, 0.0);
  const HandMatrices hand = AssembleByHand();
  const int lon[] = {0, 2, 4, 7}, lat[] = {1, 3, 5, 6};
  Eigen::Matrix4d a_lon, a_lat;
  for (int i = 0; i < 4; ++i) {
    for (int j = 0; j < 4; ++j) {
      a_lon(i, j) = hand.a(lon[i], lon[j]);
      a_lat(i, j) = hand.a(lat[i], lat[j]);
    }
  }
  const Eigen::Vector4cd e_lon = Eigen::EigenSolver<Eigen::Matrix4d>(a_lon).eigenvalues();
  const Eigen::Vector4cd e_lat = Eigen::EigenSolver<Eigen::Matrix4d>(a_lat).eigenvalues();
  auto find = [](const Eigen::Vector4cd& e, std::complex<double> target) {
    double best = 1e300;
    for (int i = 0; i < 4; ++i) best = std::min(best, std::abs(e[i] - target));
    return best / std::abs(target);
  };
  EXPECT_LT(find(e_lon, modes.short_period.eigenvalue), 1e-8);
  EXPECT_LT(find(e_lon, modes.phugoid.eigenvalue), 1e-8);
  EXPECT_LT(find(e_lat, modes.dutch_roll.eigenvalue), 1e-8);
  EXPECT_LT(find(e_lat, modes.roll.eigenvalue), 1e-8);
  EXPECT_LT(find(e_lat, modes.spiral.eigenvalue), 1e-8);
  // The classical character of each mode (Nelson's Navion: short period ω_n ≈ 3.6 rad/s,
  // ζ ≈ 0.7; phugoid ω_n ≈ 0.2 rad/s; roll τ ≈ 0.1 s; a slow spiral; a Dutch roll near
  // 2 rad/s): here only the qualitative facts, the numbers are in the report.
  EXPECT_TRUE(modes.short_period.oscillatory());
  EXPECT_GT(modes.short_period.damping_ratio, 0.5);
  EXPECT_TRUE(modes.phugoid.oscillatory());
  EXPECT_LT(modes.phugoid.natural_frequency_rad_s,
            0.1 * modes.short_period.natural_frequency_rad_s);
  EXPECT_LT(modes.roll.eigenvalue.real(), -5.0);
  EXPECT_LT(std::abs(modes.spiral.eigenvalue.real()), 0.1);
  EXPECT_TRUE(modes.dutch_roll.oscillatory());
  std::cout << modes.Report();
}

TEST(AircraftModel, LongitudinalReductionIsAnEstimationModel) {
  // Fly the longitudinal reduction of the Navion from its trim through a 3-2-1-1 elevator
  // input with seeded noise, then estimate five derivatives by output error from 20 %
  // off: each must land within 3 sigma and sum (delta/sigma)^2 below chi2_0.99(5) = 15.09.
  Eigen::VectorXd x_trim, u_trim;
  LevelTrim(&x_trim, &u_trim);
  AircraftModelOptions options = NavionOptions();
  options.reduction = AircraftReduction::kLongitudinal;
  options.reference_state = x_trim;
  const AircraftModel model(NavionAero(), options);
  const int n = 1001;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, 20.0);
  Eigen::MatrixXd inputs = u_trim.replicate(1, n);
  for (int k = 0; k < n; ++k) {
    const double t = time[k];
    const double step = 0.6;  // s
    double de = 0.0;
    if (t >= 1.0 && t < 1.0 + 3 * step) de = 0.02;
    if (t >= 1.0 + 3 * step && t < 1.0 + 5 * step) de = -0.02;
    if (t >= 1.0 + 5 * step && t < 1.0 + 6 * step) de = 0.02;
    if (t >= 1.0 + 6 * step && t < 1.0 + 7 * step) de = -0.02;
    inputs(0, k) = de;
  }
  FlightSimulationOptions sim;
  sim.noise.std_dev.resize(7);
  sim.noise.std_dev << 0.1, 0.002, 0.002, 0.002, 0.05, 0.1, 0.01;
  sim.noise.seed = 4242;
  const Eigen::VectorXd x0 = model.ReduceState(x_trim);
  const Record record = SimulateFlight(model, x0, time, inputs, sim);
  Segment segment = MakeSegment(record, model.signature(), model.signature().inputs,
                                model.signature().outputs, Eigen::VectorXd(), x0, {});
  const Eigen::VectorXd truth = model.nominal_parameters();
  const std::vector<std::string> free = {"CLalpha", "CLde", "Cmalpha", "Cmq", "Cmde"};
  std::vector<Parameter> parameters;
  for (int j = 0; j < model.num_parameters(); ++j) {
    Parameter p;
    p.name = model.signature().parameters[j];
    p.value = truth[j];
    p.free = std::find(free.begin(), free.end(), p.name) != free.end();
    if (p.free) p.value *= 1.2;
    parameters.push_back(p);
  }
  const EstimationSummary summary = EstimateOutputError(model, ParameterSet(parameters), {segment});
  ASSERT_TRUE(summary.converged()) << summary.BriefReport();
  double chi2 = 0.0;
  for (const ParameterEstimate& e : summary.parameters) {
    if (!e.free) continue;
    const int j = IndexOf(model.signature().parameters, e.name);
    const double z = (e.value - truth[j]) / e.cramer_rao_sigma;
    EXPECT_LT(std::abs(z), 3.0) << e.name << " = " << e.value << " +- " << e.cramer_rao_sigma
                                << ", true " << truth[j];
    chi2 += z * z;
    std::cout << e.name << ": " << e.value << " +- " << e.cramer_rao_sigma << " (true " << truth[j]
              << ", " << z << " sigma)\n";
  }
  EXPECT_LT(chi2, 15.09);
}

TEST(AircraftModel, LateralDirectionalReductionIsAnEstimationModel) {
  // Aileron and rudder doublets from the level trim, noise, output error from 20 % off,
  // six lateral-directional derivatives, over six seeded runs: each estimate within 3.5
  // sigma and the pooled sum of (delta/sigma)^2 below chi2_0.99(36) = 58.62. (A single run
  // is a weaker check: seed 777 alone gives 19.2 against chi2_0.99(6) = 16.81, an event of
  // about 0.4 %, with Cnr and Cndr, which are correlated, at 3.1 and 2.7 sigma.)
  Eigen::VectorXd x_trim, u_trim;
  LevelTrim(&x_trim, &u_trim);
  AircraftModelOptions options = NavionOptions();
  options.reduction = AircraftReduction::kLateralDirectional;
  options.reference_state = x_trim;
  const AircraftModel model(NavionAero(), options);
  const int n = 1001;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, 20.0);
  Eigen::MatrixXd inputs = u_trim.replicate(1, n);
  for (int k = 0; k < n; ++k) {
    const double t = time[k];
    if (t >= 1.0 && t < 2.0) inputs(1, k) = 0.03;
    if (t >= 2.0 && t < 3.0) inputs(1, k) = -0.03;
    if (t >= 8.0 && t < 9.0) inputs(2, k) = 0.04;
    if (t >= 9.0 && t < 10.0) inputs(2, k) = -0.04;
  }
  const Eigen::VectorXd x0 = model.ReduceState(x_trim);
  const Eigen::VectorXd truth = model.nominal_parameters();
  const std::vector<std::string> free = {"Clbeta", "Clp", "Clda", "Cnbeta", "Cnr", "Cndr"};
  std::vector<Parameter> parameters;
  for (int j = 0; j < model.num_parameters(); ++j) {
    Parameter p;
    p.name = model.signature().parameters[j];
    p.value = truth[j];
    p.free = std::find(free.begin(), free.end(), p.name) != free.end();
    if (p.free) p.value *= 1.2;
    parameters.push_back(p);
  }
  double chi2 = 0.0;
  for (std::uint64_t seed = 1; seed <= 6; ++seed) {
    FlightSimulationOptions sim;
    sim.noise.std_dev.resize(7);
    sim.noise.std_dev << 0.002, 0.003, 0.002, 0.003, 0.05, 0.02, 0.01;
    sim.noise.seed = seed;
    const Record record = SimulateFlight(model, x0, time, inputs, sim);
    const Segment segment = MakeSegment(record, model.signature(), model.signature().inputs,
                                        model.signature().outputs, Eigen::VectorXd(), x0, {});
    const EstimationSummary summary =
        EstimateOutputError(model, ParameterSet(parameters), {segment});
    ASSERT_TRUE(summary.converged()) << summary.BriefReport();
    for (const ParameterEstimate& e : summary.parameters) {
      if (!e.free) continue;
      const int j = IndexOf(model.signature().parameters, e.name);
      const double z = (e.value - truth[j]) / e.cramer_rao_sigma;
      EXPECT_LT(std::abs(z), 3.5) << "seed " << seed << ": " << e.name << " = " << e.value << " +- "
                                  << e.cramer_rao_sigma << ", true " << truth[j];
      chi2 += z * z;
    }
  }
  std::cout << "pooled chi2 over 6 runs x 6 derivatives: " << chi2 << "\n";
  EXPECT_LT(chi2, 58.62);
}

TEST(AircraftModel, SimulatedRecordRoundTripsThroughTheCsvFormatEstimateReads) {
  const AircraftModel model(NavionAero(), NavionOptions());
  Eigen::VectorXd x, u;
  LevelTrim(&x, &u);
  const int n = 201;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, 4.0);
  Eigen::MatrixXd inputs = u.replicate(1, n);
  inputs.row(1).segment(20, 20).setConstant(0.05);  // an aileron pulse
  FlightSimulationOptions options;
  options.control_system = [](const Eigen::VectorXd&, const Eigen::MatrixXd& pilot) {
    Eigen::MatrixXd surfaces = pilot;
    surfaces.row(1) *= 0.5;  // a gearing of 0.5 on the aileron channel
    return surfaces;
  };
  const Record record = SimulateFlight(model, x, time, inputs, options);
  EXPECT_NEAR(record.values("da").maxCoeff(), 0.025, 1e-15);
  EXPECT_GT(record.values("p").cwiseAbs().maxCoeff(), 0.01);
  const std::string path = ::testing::TempDir() + "/aircraft_model_test_flight.csv";
  WriteCsvRecord(record, path);
  const Record back = ReadCsvRecord(path);
  for (const std::string& name : model.signature().outputs) {
    ASSERT_TRUE(back.HasChannel(name)) << name;
    EXPECT_EQ(back.values(name), record.values(name)) << name;
  }
  for (const std::string& name : model.signature().inputs) {
    ASSERT_TRUE(back.HasChannel(name)) << name;
  }
}

// A set with α̇ and β̇ terms in force coefficients too, to check that the implicit
// flow-angle rates are solved exactly.
DerivativeSet SetWithFlowAngleRatesInForces() {
  DerivativeSet set = NavionSet();
  set.coefficients[2].terms.push_back(Term("CLalphadot", {"alphadot_hat"}, 1.7));
  set.coefficients[1].terms.push_back(Term("CYbetadot", {"betadot_hat"}, -0.2));
  set.coefficients[5].terms.push_back(Term("Cnbetadot", {"betadot_hat"}, 0.05));
  return set;
}

Eigen::VectorXd DisturbedState() {
  Eigen::VectorXd x(13);
  x << 52.0, 3.0, 4.0, 0.2, -0.1, 0.15, 0.3, 0.08, 0.5, 10.0, -20.0, 1500.0, 400.0;
  return x;
}

// A level reference state of the reductions (the trim speed at 1000 m).
Eigen::VectorXd LevelState() {
  Eigen::VectorXd x = Eigen::VectorXd::Zero(13);
  x[AircraftModel::kU] = F::kSpeedMps;
  x[AircraftModel::kH] = 1000.0;
  return x;
}

TEST(AircraftModel, FlowAngleRatesAreSolvedExactly) {
  AircraftModelOptions options = NavionOptions();
  options.reduction = AircraftReduction::kLongitudinal;
  options.reference_state = DisturbedState();
  options.reference_state[AircraftModel::kV] = 0.0;
  options.reference_state[AircraftModel::kP] = 0.0;
  options.reference_state[AircraftModel::kR] = 0.0;
  options.reference_state[AircraftModel::kPhi] = 0.0;
  const auto aero = std::make_shared<DerivativeSetModel>(SetWithFlowAngleRatesInForces());
  const AircraftModel full(aero, NavionOptions());
  const AircraftModel lon(aero, options);
  const Eigen::VectorXd x_full = options.reference_state;
  Eigen::VectorXd u(4);
  u << -0.02, 0.0, 0.0, 0.4;
  const Eigen::VectorXd theta = full.nominal_parameters();
  const Eigen::VectorXd xdot = Dynamics(full, x_full, u, theta);
  // α̇ from the full model's accelerations, by kinematics.
  const double uu = x_full[0], ww = x_full[2];
  const double alpha_dot = (uu * xdot[2] - ww * xdot[0]) / (uu * uu + ww * ww);
  // The reduced model's α̇ is the one the aerodynamics used.
  const Eigen::VectorXd x_lon = lon.ReduceState(x_full);
  u[3] = 0.4;
  Eigen::VectorXd x_full_quasi = x_full;
  x_full_quasi[AircraftModel::kThrust] = full.CommandedThrust(0.4, x_full[AircraftModel::kH]);
  const Eigen::VectorXd xdot_q = Dynamics(full, x_full_quasi, u, theta);
  const double alpha_dot_q = (uu * xdot_q[2] - ww * xdot_q[0]) / (uu * uu + ww * ww);
  const Eigen::VectorXd xdot_lon = Dynamics(lon, x_lon, u, theta);
  EXPECT_NEAR(xdot_lon[1], alpha_dot_q, 1e-12);
  EXPECT_NEAR(xdot_lon[2], xdot_q[AircraftModel::kQ], 1e-12);
  EXPECT_NEAR(xdot_lon[3], xdot_q[AircraftModel::kTheta], 1e-12);
  const double speed = std::hypot(uu, ww);
  EXPECT_NEAR(xdot_lon[0], (uu * xdot_q[0] + ww * xdot_q[2]) / speed, 1e-12);
  EXPECT_NE(alpha_dot, alpha_dot_q);  // the engine lag matters in the full model
}

// A gust acts on a reduction as on the full model: the reduced state is the velocity
// relative to the steady wind, and the aerodynamics see it less the gust (a no-op gust
// once made the reductions deaf to turbulence).
TEST(AircraftModel, GustsActOnTheReductionsAsOnTheFullModel) {
  const auto aero = std::make_shared<DerivativeSetModel>(SetWithFlowAngleRatesInForces());
  AircraftModelOptions options = NavionOptions();
  options.gust_inputs = true;
  const AircraftModel full(aero, options);
  options.reduction = AircraftReduction::kLongitudinal;
  options.reference_state = LevelState();
  options.frozen_source = FrozenSource::kReferenceState;
  const AircraftModel lon(aero, options);
  Eigen::VectorXd x_full = LevelState();
  x_full[AircraftModel::kW] = 2.0;
  x_full[AircraftModel::kThrust] = full.CommandedThrust(0.4, x_full[AircraftModel::kH]);
  const Eigen::VectorXd theta = full.nominal_parameters();
  Eigen::VectorXd calm(7), gusty(7);
  calm << -0.02, 0.0, 0.0, 0.4, 0.0, 0.0, 0.0;
  gusty << -0.02, 0.0, 0.0, 0.4, 1.0, 0.0, 1.5;  // u_g, w_g [m/s]
  const Eigen::VectorXd x_lon = lon.ReduceState(x_full);
  const Eigen::VectorXd full_calm = Dynamics(full, x_full, calm, theta);
  const Eigen::VectorXd full_gusty = Dynamics(full, x_full, gusty, theta);
  const Eigen::VectorXd lon_calm = Dynamics(lon, x_lon, calm, theta);
  const Eigen::VectorXd lon_gusty = Dynamics(lon, x_lon, gusty, theta);
  // The pitching acceleration the gust causes, in both.
  const double full_change = full_gusty[AircraftModel::kQ] - full_calm[AircraftModel::kQ];
  EXPECT_GT(std::abs(full_change), 1e-2);
  EXPECT_NEAR(lon_gusty[2] - lon_calm[2], full_change, 1e-9 * (1.0 + std::abs(full_change)));
}

TEST(AircraftModel, JetJacobiansMatchCentralDifferences) {
  AircraftModelOptions options = NavionOptions();
  options.vane_position_m << 4.0, 0.3, -0.2;
  options.accelerometer_position_m << 0.5, -0.1, 0.2;
  options.wind_ned_mps << 3.0, -2.0, 0.5;
  options.gust_inputs = true;
  options.engine.position_m << 0.0, 0.0, 0.3;
  options.engine.density_exponent = 0.7;
  const auto aero = std::make_shared<DerivativeSetModel>(SetWithFlowAngleRatesInForces());
  const AircraftModel ad(aero, options);
  options.central_differences = true;
  const AircraftModel cd(aero, options);
  ASSERT_EQ(cd.jacobian_method(), Model::JacobianMethod::kCentralDifference);
  const Eigen::VectorXd x = DisturbedState();
  Eigen::VectorXd u(7);
  u << -0.03, 0.01, -0.02, 0.6, 1.0, -0.5, 0.7;
  const Eigen::VectorXd theta = ad.nominal_parameters();
  Eigen::MatrixXd a1, b1, e1, a2, b2, e2, c1, c2;
  const Eigen::VectorXd f1 = Dynamics(ad, x, u, theta, &a1, &b1, &e1);
  const Eigen::VectorXd f2 = Dynamics(cd, x, u, theta, &a2, &b2, &e2);
  EXPECT_EQ(f1, f2);
  auto compare = [](const Eigen::MatrixXd& exact, const Eigen::MatrixXd& fd, const char* what) {
    for (int i = 0; i < exact.rows(); ++i) {
      for (int j = 0; j < exact.cols(); ++j) {
        EXPECT_NEAR(exact(i, j), fd(i, j), 2e-5 * (1.0 + std::abs(exact(i, j))))
            << what << "(" << i << ", " << j << ")";
      }
    }
  };
  compare(a1, a2, "df/dx");
  compare(b1, b2, "df/du");
  compare(e1, e2, "df/dtheta");
  Outputs(ad, x, u, theta, &c1);
  Outputs(cd, x, u, theta, &c2);
  compare(c1, c2, "dh/dx");
}

TEST(AircraftModel, TangentPassEqualsTheJacobianProducts) {
  // Sensitivity propagation seeds the jets with the tangents directly; it must equal
  // ∂f/∂x X + ∂f/∂θ E formed from the Jacobians.
  const auto aero = std::make_shared<DerivativeSetModel>(SetWithFlowAngleRatesInForces());
  const AircraftModel model(aero, NavionOptions());
  const Eigen::VectorXd x = DisturbedState();
  Eigen::VectorXd u(4);
  u << -0.03, 0.01, -0.02, 0.6;
  const Eigen::VectorXd theta = model.nominal_parameters();
  Eigen::MatrixXd a, b, e;
  Dynamics(model, x, u, theta, &a, &b, &e);
  const int ns = 5;
  Eigen::MatrixXd tangent = Eigen::MatrixXd::Random(13, ns);
  std::vector<int> direction(model.num_parameters(), -1);
  direction[IndexOf(model.signature().parameters, "Cmq")] = 1;
  direction[IndexOf(model.signature().parameters, "CLalphadot")] = 3;
  auto evaluator = model.NewEvaluator();
  ModelPoint point{0.0, x.data(), u.data(), theta.data(), nullptr};
  Eigen::VectorXd xdot(13);
  Eigen::MatrixXd xdot_tangent(13, ns);
  ASSERT_TRUE(evaluator->DynamicsTangent(point, tangent.data(), direction.data(), ns, xdot.data(),
                                         xdot_tangent.data()));
  Eigen::MatrixXd expected = a * tangent;
  expected.col(1) += e.col(IndexOf(model.signature().parameters, "Cmq"));
  expected.col(3) += e.col(IndexOf(model.signature().parameters, "CLalphadot"));
  EXPECT_LT((xdot_tangent - expected).cwiseAbs().maxCoeff(),
            1e-12 * expected.cwiseAbs().maxCoeff());
}

TEST(AircraftModel, AerodynamicMomentIsMovedFromTheReferencePointToTheCg) {
  DerivativeSet set = NavionSet();
  for (CoefficientBuildup& c : set.coefficients) {
    std::vector<AeroTerm> kept;
    for (const AeroTerm& t : c.terms) {
      if (t.derivative != "Cmalphadot") kept.push_back(t);
    }
    c.terms = kept;
  }
  set.conventions.moment_reference_m << 0.2, 0.0, -0.05;
  const auto aero = std::make_shared<DerivativeSetModel>(set);
  AircraftModelOptions options;
  options.mass = *set.mass;
  options.mass->cg_m << -0.3, 0.02, 0.1;
  const AircraftModel model(aero, options);
  Eigen::VectorXd x = Eigen::VectorXd::Zero(13);
  x << 50.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.1, 0.05, 0.0, 0.0, 0.0, 500.0, 0.0;
  Eigen::VectorXd u(4);
  u << 0.01, 0.02, -0.01, 0.0;
  const Eigen::VectorXd xdot = Dynamics(model, x, u, model.nominal_parameters());
  // The loads at the same air state, by the set alone, moved by hand.
  AtmosphereSample<double> air;
  ASSERT_TRUE(IsaAtmosphere(500.0, &air));
  const Eigen::Vector3d v = x.head<3>();
  AeroState<double> s;
  s.alpha_rad = std::atan2(v[2], v[0]);
  s.beta_rad = std::asin(v[1] / v.norm());
  s.true_airspeed_mps = v.norm();
  s.density_kg_m3 = air.density_kg_m3;
  s.dynamic_pressure_pa = 0.5 * air.density_kg_m3 * v.squaredNorm();
  s.mach = v.norm() / air.speed_of_sound_mps;
  s.altitude_m = 500.0;
  s.inputs = u.head(3);
  AeroLoads<double> loads;
  std::string message;
  ASSERT_TRUE(aero->Evaluate(s, &loads, &message)) << message;
  const Eigen::Vector3d arm = set.conventions.moment_reference_m - options.mass->cg_m;
  const Eigen::Vector3d moment = loads.moment_body_nm + arm.cross(loads.force_body_n);
  Eigen::Matrix3d inertia;
  inertia << F::kIxx, 0.0, -F::kIxz, 0.0, F::kIyy, 0.0, -F::kIxz, 0.0, F::kIzz;
  const Eigen::Vector3d omega_dot = inertia.inverse() * moment;
  EXPECT_LT((xdot.segment<3>(3) - omega_dot).norm(), 1e-12 * omega_dot.norm());
  EXPECT_GT(arm.cross(loads.force_body_n).norm(), 0.1 * loads.moment_body_nm.norm());
}

TEST(AircraftModel, InstrumentsSeeLeverArms) {
  AircraftModelOptions options = NavionOptions();
  const double l = 3.0, za = 0.4;
  options.vane_position_m << l, 0.0, 0.0;
  options.accelerometer_position_m << 0.0, 0.0, za;
  const AircraftModel model(NavionAero(), options);
  const Eigen::VectorXd x = DisturbedState();
  Eigen::VectorXd u(4);
  u << 0.01, 0.02, -0.01, 0.5;
  const Eigen::VectorXd theta = model.nominal_parameters();
  const Eigen::VectorXd xdot = Dynamics(model, x, u, theta);
  const Eigen::VectorXd y = Outputs(model, x, u, theta);
  const double uu = x[0], vv = x[1], ww = x[2], p = x[3], q = x[4], r = x[5];
  // Vane ahead of the CG: ω × (l, 0, 0) = (0, r l, −q l).
  const double wv = ww - q * l, vvane = vv + r * l;
  const double vane_speed = std::sqrt(uu * uu + vvane * vvane + wv * wv);
  EXPECT_NEAR(y[0], vane_speed, 1e-12);
  EXPECT_NEAR(y[1], std::atan2(wv, uu), 1e-12);
  EXPECT_NEAR(y[2], std::asin(vvane / vane_speed), 1e-12);
  // Accelerometer below the CG: f = f_cg + ω̇ × r + ω × (ω × r) with r = (0, 0, z_a); the
  // specific force at the CG is v̇ − g_body + ω × v.
  const double phi = x[6], th = x[7], g = F::kGravity;
  const Eigen::Vector3d g_body(-g * std::sin(th), g * std::cos(th) * std::sin(phi),
                               g * std::cos(th) * std::cos(phi));
  const Eigen::Vector3d omega(p, q, r), v(uu, vv, ww), arm(0.0, 0.0, za);
  const Eigen::Vector3d omega_dot = xdot.segment<3>(3);
  const Eigen::Vector3d f_cg = xdot.segment<3>(0) - g_body + omega.cross(v);
  const Eigen::Vector3d f = f_cg + omega_dot.cross(arm) + omega.cross(omega.cross(arm));
  EXPECT_NEAR(y[9], f[0], 1e-10);
  EXPECT_NEAR(y[10], f[1], 1e-10);
  EXPECT_NEAR(y[11], f[2], 1e-10);
  EXPECT_NEAR(y[14], omega_dot[1], 1e-12);
}

TEST(AircraftModel, SensorPositionsAreInTheDatumFrameAndTheArmsFromTheCg) {
  // vane_position_m and accelerometer_position_m are relative to the reference datum, the
  // frame of MassProperties::cg_m: the lever arms are r − r_cg. Moving the CG with the
  // sensors fixed on the airframe changes the vane's α by about Δx_cg q/V, and a sensor
  // placed at the CG reads the CG's own values.
  const Eigen::Vector3d vane(3.0, 0.0, 0.0), cg(0.5, 0.0, 0.1);
  AircraftModelOptions at_datum = NavionOptions();
  at_datum.mass = *NavionSet().mass;
  at_datum.mass->cg_m.setZero();
  at_datum.vane_position_m = vane;
  AircraftModelOptions moved = at_datum;
  moved.mass->cg_m = cg;
  const AircraftModel a(NavionAero(), at_datum), b(NavionAero(), moved);
  const Eigen::VectorXd x = DisturbedState();
  Eigen::VectorXd u(4);
  u << 0.01, 0.02, -0.01, 0.5;
  const Eigen::VectorXd theta = a.nominal_parameters();
  const Eigen::VectorXd ya = Outputs(a, x, u, theta), yb = Outputs(b, x, u, theta);
  const Eigen::Vector3d v = x.head<3>(), omega = x.segment<3>(3);
  const Eigen::Vector3d v_vane_b = v + omega.cross(vane - cg);
  EXPECT_NEAR(yb[1], std::atan2(v_vane_b[2], v_vane_b[0]), 1e-14);
  EXPECT_NEAR(yb[0], v_vane_b.norm(), 1e-12);
  const double q = x[AircraftModel::kQ];
  const double expected_shift = q * cg[0] / v[0];  // the arm is cg[0] shorter
  EXPECT_NEAR(yb[1] - ya[1], expected_shift, 0.05 * std::abs(expected_shift));
  EXPECT_GT(std::abs(yb[1] - ya[1]), 1e-4);
  // Sensors at the CG: the CG's α, β, V and specific force (the same as sensors at the
  // datum with the CG at the datum, because the forces do not depend on the CG).
  AircraftModelOptions at_cg = moved;
  at_cg.vane_position_m = cg;
  at_cg.accelerometer_position_m = cg;
  AircraftModelOptions at_origin = at_datum;
  at_origin.vane_position_m.setZero();
  const AircraftModel c(NavionAero(), at_cg), o(NavionAero(), at_origin);
  const Eigen::VectorXd yc = Outputs(c, x, u, theta), yo = Outputs(o, x, u, theta);
  EXPECT_NEAR(yc[1], std::atan2(v[2], v[0]), 1e-14);
  EXPECT_NEAR(yc[2], std::asin(v[1] / v.norm()), 1e-14);
  for (int i : {9, 10, 11}) EXPECT_NEAR(yc[i], yo[i], 1e-12) << i;
}

TEST(AircraftModel, FreeFlightWithoutAerodynamicsConservesEnergyAndMomentum) {
  AircraftModelOptions options;
  MassProperties mass;
  mass.mass_kg = 1000.0;
  mass.ixx_kgm2 = 1200.0;
  mass.iyy_kgm2 = 3000.0;
  mass.izz_kgm2 = 3800.0;
  mass.ixz_kgm2 = 250.0;
  options.mass = mass;
  const AircraftModel model(nullptr, options);  // no aerodynamics, no engine
  Eigen::VectorXd x(13);
  x << 60.0, 2.0, 5.0, 0.3, 0.2, -0.25, 0.1, 0.05, 0.2, 0.0, 0.0, 8000.0, 0.0;
  const int n = 1001;
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(n, 0.0, 10.0);
  FlightSimulationOptions sim;
  sim.with_states = true;
  sim.integrator.substeps = 2;
  const Record record = SimulateFlight(model, x, time, Eigen::MatrixXd::Zero(1, n), sim);
  Eigen::Matrix3d inertia;
  inertia << 1200.0, 0.0, -250.0, 0.0, 3000.0, 0.0, -250.0, 0.0, 3800.0;
  auto state = [&](const char* name, int k) {
    return record.values(std::string("state:") + name)[k];
  };
  auto at = [&](int k, double* energy, Eigen::Vector3d* momentum_ned, Eigen::Vector3d* v_ned) {
    const Eigen::Vector3d v(state("u", k), state("v", k), state("w", k));
    const Eigen::Vector3d w(state("p", k), state("q", k), state("r", k));
    const double phi = state("phi", k), th = state("theta", k), psi = state("psi", k);
    const Eigen::Matrix3d c_nb = (Eigen::AngleAxisd(psi, Eigen::Vector3d::UnitZ()) *
                                  Eigen::AngleAxisd(th, Eigen::Vector3d::UnitY()) *
                                  Eigen::AngleAxisd(phi, Eigen::Vector3d::UnitX()))
                                     .toRotationMatrix();
    *energy = 0.5 * 1000.0 * v.squaredNorm() + 0.5 * w.dot(inertia * w) -
              1000.0 * 9.80665 * -state("h", k);
    *momentum_ned = c_nb * (inertia * w);
    *v_ned = c_nb * v;
  };
  double e0, e;
  Eigen::Vector3d h0, h, v0, v;
  at(0, &e0, &h0, &v0);
  double worst_energy = 0.0, worst_momentum = 0.0, worst_velocity = 0.0;
  for (int k = 1; k < n; ++k) {
    at(k, &e, &h, &v);
    worst_energy = std::max(worst_energy, std::abs(e - e0) / e0);
    worst_momentum = std::max(worst_momentum, (h - h0).norm() / h0.norm());
    const Eigen::Vector3d expected = v0 + Eigen::Vector3d(0.0, 0.0, 9.80665 * time[k]);
    worst_velocity = std::max(worst_velocity, (v - expected).norm());
  }
  // RK4 at 200 Hz: the invariants hold to integration accuracy.
  EXPECT_LT(worst_energy, 1e-10);
  EXPECT_LT(worst_momentum, 1e-9);
  EXPECT_LT(worst_velocity, 1e-8);
  std::cout << "energy drift " << worst_energy << ", angular momentum drift " << worst_momentum
            << ", velocity error " << worst_velocity << " m/s\n";
}

TEST(AircraftModel, ReductionsAgreeWithTheFullModel) {
  const auto aero = NavionAero();
  Eigen::VectorXd x_ref(13);
  x_ref << 53.0, 0.0, 2.0, 0.0, 0.05, 0.0, 0.0, 0.04, 0.3, 0.0, 0.0, 800.0, 300.0;
  AircraftModelOptions lon_options = NavionOptions(), lat_options = NavionOptions();
  lon_options.reduction = AircraftReduction::kLongitudinal;
  lon_options.longitudinal_with_altitude = true;
  lon_options.reference_state = x_ref;
  lat_options.reduction = AircraftReduction::kLateralDirectional;
  lat_options.lateral_with_heading = true;
  lat_options.reference_state = x_ref;
  const AircraftModel full(aero, NavionOptions()), lon(aero, lon_options), lat(aero, lat_options);
  EXPECT_EQ(lon.signature().states, (std::vector<std::string>{"V", "alpha", "q", "theta", "h"}));
  EXPECT_EQ(lat.signature().outputs,
            (std::vector<std::string>{"beta", "p", "r", "phi", "ay", "pdot", "rdot", "psi"}));
  Eigen::VectorXd u(4);
  u << -0.01, 0.02, 0.01, 0.3;
  Eigen::VectorXd x_full = x_ref;
  x_full[AircraftModel::kThrust] = full.CommandedThrust(0.3, 800.0);
  const Eigen::VectorXd theta = full.nominal_parameters();
  const Eigen::VectorXd xdot = Dynamics(full, x_full, u, theta);
  const Eigen::VectorXd y = Outputs(full, x_full, u, theta);
  const Eigen::VectorXd ylon = Outputs(lon, lon.ReduceState(x_full), u, theta);
  const Eigen::VectorXd xdot_lon = Dynamics(lon, lon.ReduceState(x_full), u, theta);
  EXPECT_LT((lon.FullState(lon.ReduceState(x_full)) - x_full).head(12).norm(), 1e-12);
  EXPECT_NEAR(xdot_lon[2], xdot[AircraftModel::kQ], 1e-12);
  EXPECT_NEAR(xdot_lon[4], xdot[AircraftModel::kH], 1e-12);
  EXPECT_NEAR(ylon[4], y[9], 1e-12);   // ax
  EXPECT_NEAR(ylon[5], y[11], 1e-12);  // az
  // A lateral state: same full state with sideslip and roll rate.
  Eigen::VectorXd x_lat(5);
  x_lat << 0.05, 0.1, -0.05, 0.2, 0.3;
  const Eigen::VectorXd x_full_lat = lat.FullState(x_lat);
  EXPECT_LT((lat.ReduceState(x_full_lat) - x_lat).norm(), 1e-12);
  Eigen::VectorXd x_full_lat_t = x_full_lat;
  x_full_lat_t[AircraftModel::kThrust] = full.CommandedThrust(0.3, 800.0);
  const Eigen::VectorXd xdot_f = Dynamics(full, x_full_lat_t, u, theta);
  const Eigen::VectorXd xdot_lat = Dynamics(lat, x_lat, u, theta);
  EXPECT_NEAR(xdot_lat[1], xdot_f[AircraftModel::kP], 1e-12);
  EXPECT_NEAR(xdot_lat[2], xdot_f[AircraftModel::kR], 1e-12);
  EXPECT_NEAR(xdot_lat[3], xdot_f[AircraftModel::kPhi], 1e-12);
  // β̇ by kinematics from the full model's accelerations.
  const Eigen::Vector3d v = x_full_lat.head<3>(), vd = xdot_f.head<3>();
  const double speed = v.norm();
  const double beta_dot =
      (vd[1] * speed - v[1] * v.dot(vd) / speed) / (speed * std::sqrt(speed * speed - v[1] * v[1]));
  EXPECT_NEAR(xdot_lat[0], beta_dot, 1e-12);
}

// The inputs u of a reduction with FrozenSource::kInputs: the control inputs, then the
// frozen quantities of the full state x_full.
Eigen::VectorXd WithFrozenInputs(const AircraftModel& model, const Eigen::VectorXd& controls,
                                 const Eigen::VectorXd& x_full) {
  Eigen::VectorXd u(model.num_inputs());
  const Eigen::VectorXd frozen = model.FrozenInputs(x_full);
  EXPECT_EQ(model.first_frozen_input() + frozen.size(), model.num_inputs());
  u.head(model.first_frozen_input()) = controls;
  u.tail(frozen.size()) = frozen;
  return u;
}

TEST(AircraftModel, ReductionsWithFrozenInputsReproduceTheFullModel) {
  // Fed the frozen quantities of a full state, each reduction's equations are the full
  // model's at that state (with quasi-steady thrust): every coupling term reads them.
  const auto aero = std::make_shared<DerivativeSetModel>(SetWithFlowAngleRatesInForces());
  AircraftModelOptions base = NavionOptions();
  base.vane_position_m << 3.0, 0.2, -0.3;
  base.accelerometer_position_m << 0.4, -0.1, 0.2;
  const AircraftModel full(aero, base);
  Eigen::VectorXd x_full = DisturbedState();
  Eigen::VectorXd controls(4);
  controls << -0.02, 0.015, -0.01, 0.4;
  x_full[AircraftModel::kThrust] = full.CommandedThrust(0.4, x_full[AircraftModel::kH]);
  const Eigen::VectorXd theta = full.nominal_parameters();
  const Eigen::VectorXd xdot = Dynamics(full, x_full, controls, theta);
  const Eigen::VectorXd y = Outputs(full, x_full, controls, theta);
  const Eigen::Vector3d v = x_full.head<3>(), vd = xdot.head<3>();
  const double speed = v.norm();
  AircraftModelOptions lat_options = base, lon_options = base;
  lat_options.reduction = AircraftReduction::kLateralDirectional;
  lat_options.frozen_source = FrozenSource::kInputs;
  lat_options.reference_state = LevelState();
  lon_options.reduction = AircraftReduction::kLongitudinal;
  lon_options.frozen_source = FrozenSource::kInputs;
  lon_options.reference_state = LevelState();
  lon_options.reference_state[AircraftModel::kPsi] = x_full[AircraftModel::kPsi];
  const AircraftModel lat(aero, lat_options), lon(aero, lon_options);
  EXPECT_EQ(lat.signature().inputs, (std::vector<std::string>{"de", "da", "dr", "throttle", "V",
                                                              "alpha", "q", "theta", "h"}));
  EXPECT_EQ(lon.signature().inputs,
            (std::vector<std::string>{"de", "da", "dr", "throttle", "beta", "p", "r", "phi", "h"}));
  EXPECT_EQ(lat.first_frozen_input(), 4);

  const Eigen::VectorXd u_lat = WithFrozenInputs(lat, controls, x_full);
  const Eigen::VectorXd x_lat = lat.ReduceState(x_full);
  // ψ, x and y stay at the reference (without wind they enter nothing but themselves).
  Eigen::VectorXd expected_full = x_full;
  expected_full[AircraftModel::kPsi] = 0.0;
  expected_full[AircraftModel::kX] = 0.0;
  expected_full[AircraftModel::kY] = 0.0;
  EXPECT_LT((lat.FullState(x_lat, u_lat) - expected_full).head(12).norm(), 1e-12);
  const Eigen::VectorXd xdot_lat = Dynamics(lat, x_lat, u_lat, theta);
  const double beta_dot =
      (vd[1] * speed - v[1] * v.dot(vd) / speed) / (speed * std::sqrt(speed * speed - v[1] * v[1]));
  EXPECT_NEAR(xdot_lat[0], beta_dot, 1e-12);
  EXPECT_NEAR(xdot_lat[1], xdot[AircraftModel::kP], 1e-12);
  EXPECT_NEAR(xdot_lat[2], xdot[AircraftModel::kR], 1e-12);
  EXPECT_NEAR(xdot_lat[3], xdot[AircraftModel::kPhi], 1e-12);
  const Eigen::VectorXd y_lat = Outputs(lat, x_lat, u_lat, theta);
  const int lat_pick[] = {2, 3, 5, 6, 10, 13, 15};  // beta p r phi ay pdot rdot
  for (int i = 0; i < 7; ++i) {
    EXPECT_NEAR(y_lat[i], y[lat_pick[i]], 1e-12) << lat.signature().outputs[i];
  }

  const Eigen::VectorXd u_lon = WithFrozenInputs(lon, controls, x_full);
  const Eigen::VectorXd x_lon = lon.ReduceState(x_full);
  expected_full[AircraftModel::kPsi] = x_full[AircraftModel::kPsi];
  EXPECT_LT((lon.FullState(x_lon, u_lon) - expected_full).head(12).norm(), 1e-12);
  const Eigen::VectorXd xdot_lon = Dynamics(lon, x_lon, u_lon, theta);
  EXPECT_NEAR(xdot_lon[0], v.dot(vd) / speed, 1e-12);
  EXPECT_NEAR(xdot_lon[1], (v[0] * vd[2] - v[2] * vd[0]) / (v[0] * v[0] + v[2] * v[2]), 1e-12);
  EXPECT_NEAR(xdot_lon[2], xdot[AircraftModel::kQ], 1e-12);
  EXPECT_NEAR(xdot_lon[3], xdot[AircraftModel::kTheta], 1e-12);
  const Eigen::VectorXd y_lon = Outputs(lon, x_lon, u_lon, theta);
  const int lon_pick[] = {0, 1, 4, 7, 9, 11, 14};  // V alpha q theta ax az qdot
  for (int i = 0; i < 7; ++i) {
    EXPECT_NEAR(y_lon[i], y[lon_pick[i]], 1e-12) << lon.signature().outputs[i];
  }
  // With h as a state the longitudinal reduction reads four inputs.
  lon_options.longitudinal_with_altitude = true;
  const AircraftModel lon_h(aero, lon_options);
  EXPECT_EQ(lon_h.num_inputs(), 8);
  const Eigen::VectorXd xdot_lon_h =
      Dynamics(lon_h, lon_h.ReduceState(x_full), WithFrozenInputs(lon_h, controls, x_full), theta);
  EXPECT_NEAR(xdot_lon_h[2], xdot[AircraftModel::kQ], 1e-12);
  EXPECT_NEAR(xdot_lon_h[4], xdot[AircraftModel::kH], 1e-12);
}

TEST(AircraftModel, FrozenInputsAtTheReferenceEqualTheReferenceReduction) {
  // kInputs fed the reference state's frozen quantities is the default reduction, bit for
  // bit (the default path is the one the reductions always had).
  const auto aero = NavionAero();
  Eigen::VectorXd x_ref(13);
  x_ref << 53.0, 0.0, 2.0, 0.0, 0.05, 0.0, 0.0, 0.04, 0.3, 0.0, 0.0, 800.0, 300.0;
  Eigen::VectorXd controls(4);
  controls << -0.01, 0.02, 0.01, 0.3;
  const Eigen::VectorXd theta = aero->parameter_values();
  for (AircraftReduction reduction :
       {AircraftReduction::kLateralDirectional, AircraftReduction::kLongitudinal}) {
    AircraftModelOptions options = NavionOptions();
    options.reduction = reduction;
    options.reference_state = x_ref;
    const AircraftModel frozen(aero, options);
    options.frozen_source = FrozenSource::kInputs;
    const AircraftModel measured(aero, options);
    Eigen::VectorXd x = frozen.ReduceState(x_ref);
    x[1] += 0.1;  // a roll rate, or an angle of attack
    const Eigen::VectorXd u = WithFrozenInputs(measured, controls, x_ref);
    EXPECT_EQ(Dynamics(frozen, x, controls, theta), Dynamics(measured, x, u, theta))
        << ToString(reduction);
    EXPECT_EQ(Outputs(frozen, x, controls, theta), Outputs(measured, x, u, theta))
        << ToString(reduction);
  }
}

TEST(AircraftModel, FrozenInputJacobiansMatchCentralDifferences) {
  const auto aero = std::make_shared<DerivativeSetModel>(SetWithFlowAngleRatesInForces());
  const Eigen::VectorXd x_full = DisturbedState();
  Eigen::VectorXd controls(7);
  controls << -0.03, 0.01, -0.02, 0.6, 1.0, -0.5, 0.7;
  for (AircraftReduction reduction :
       {AircraftReduction::kLateralDirectional, AircraftReduction::kLongitudinal}) {
    AircraftModelOptions options = NavionOptions();
    options.vane_position_m << 4.0, 0.3, -0.2;
    options.accelerometer_position_m << 0.5, -0.1, 0.2;
    options.wind_ned_mps << 3.0, -2.0, 0.5;
    options.gust_inputs = true;
    options.engine.density_exponent = 0.7;
    options.reduction = reduction;
    options.reference_state = LevelState();
    options.frozen_source = FrozenSource::kInputs;
    const AircraftModel ad(aero, options);
    options.central_differences = true;
    const AircraftModel cd(aero, options);
    const Eigen::VectorXd x = ad.ReduceState(x_full);
    const Eigen::VectorXd u = WithFrozenInputs(ad, controls, x_full);
    const Eigen::VectorXd theta = ad.nominal_parameters();
    Eigen::MatrixXd a1, b1, e1, a2, b2, e2;
    const Eigen::VectorXd f1 = Dynamics(ad, x, u, theta, &a1, &b1, &e1);
    const Eigen::VectorXd f2 = Dynamics(cd, x, u, theta, &a2, &b2, &e2);
    EXPECT_EQ(f1, f2);
    auto compare = [&](const Eigen::MatrixXd& exact, const Eigen::MatrixXd& fd, const char* what) {
      for (int i = 0; i < exact.rows(); ++i) {
        for (int j = 0; j < exact.cols(); ++j) {
          EXPECT_NEAR(exact(i, j), fd(i, j), 2e-5 * (1.0 + std::abs(exact(i, j))))
              << ToString(reduction) << " " << what << "(" << i << ", " << j << ")";
        }
      }
    };
    compare(a1, a2, "df/dx");
    compare(b1, b2, "df/du");
    compare(e1, e2, "df/dtheta");
    // The frozen inputs do enter: V in the lateral dynamic pressure, β in the longitudinal
    // side force and kinematics.
    EXPECT_GT(b1.col(ad.first_frozen_input()).norm(), 1e-3) << ToString(reduction);
  }
}

// Any AeroModel flies: a wrapper that is not a DerivativeSetModel takes the black-box path
// (three evaluations for the flow-angle-rate parts, central-difference Jacobians).
class BlackBox final : public AeroModel {
 public:
  explicit BlackBox(std::shared_ptr<const DerivativeSetModel> inner) : inner_(std::move(inner)) {}
  const std::vector<std::string>& input_names() const override { return inner_->input_names(); }
  Eigen::Vector3d moment_reference_m() const override { return inner_->moment_reference_m(); }
  bool Evaluate(const AeroState<double>& s, AeroLoads<double>* loads,
                std::string* message) const override {
    return inner_->Evaluate(s, loads, message);
  }

 private:
  std::shared_ptr<const DerivativeSetModel> inner_;
};

TEST(AircraftModel, AnyAeroModelFliesWithCentralDifferences) {
  const auto aero = std::make_shared<DerivativeSetModel>(SetWithFlowAngleRatesInForces());
  const AircraftModel exact(aero, NavionOptions());
  AircraftModelOptions options = NavionOptions();
  options.mass = *aero->set().mass;  // a black box carries no mass
  const AircraftModel black(std::make_shared<BlackBox>(aero), options);
  EXPECT_EQ(black.jacobian_method(), Model::JacobianMethod::kCentralDifference);
  EXPECT_EQ(black.num_parameters(), 0);
  const Eigen::VectorXd x = DisturbedState();
  Eigen::VectorXd u(4);
  u << -0.03, 0.01, -0.02, 0.6;
  Eigen::MatrixXd a1, a2;
  const Eigen::VectorXd f1 = Dynamics(exact, x, u, exact.nominal_parameters(), &a1);
  const Eigen::VectorXd f2 = Dynamics(black, x, u, Eigen::VectorXd(), &a2);
  EXPECT_LT((f1 - f2).norm(), 1e-9 * f1.norm());
  EXPECT_LT((a1 - a2).cwiseAbs().maxCoeff(), 2e-5 * a1.cwiseAbs().maxCoeff());
}

TEST(AircraftModel, BadInputIsRefusedWithAMessage) {
  AircraftModelOptions options = NavionOptions();
  options.engine.time_constant_s = 0.0;
  try {
    AircraftModel model(NavionAero(), options);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("time_constant_s"), std::string::npos) << e.what();
  }
  options = NavionOptions();
  options.reduction = AircraftReduction::kLateralDirectional;
  try {
    AircraftModel model(NavionAero(), options);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("reference_state"), std::string::npos) << e.what();
  }
  // The added fifth state belongs to one reduction each.
  options = NavionOptions();
  options.reduction = AircraftReduction::kLongitudinal;
  options.reference_state = Eigen::VectorXd::Zero(AircraftModel::kNumFullStates);
  options.lateral_with_heading = true;
  try {
    AircraftModel model(NavionAero(), options);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("lateral_with_heading"), std::string::npos) << e.what();
  }
  // Inputs for the frozen quantities need a reduction, and so does FullState with them.
  options = NavionOptions();
  options.frozen_source = FrozenSource::kInputs;
  try {
    AircraftModel model(NavionAero(), options);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("frozen_source"), std::string::npos) << e.what();
  }
  options.reduction = AircraftReduction::kLateralDirectional;
  options.reference_state = LevelState();
  {
    const AircraftModel lat(NavionAero(), options);
    try {
      lat.FullState(Eigen::VectorXd::Zero(4));
      FAIL();
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find("needs the 9 inputs"), std::string::npos) << e.what();
    }
  }
  DerivativeSet no_mass = NavionSet();
  no_mass.mass.reset();
  EXPECT_THROW(AircraftModel(std::make_shared<DerivativeSetModel>(no_mass), NavionOptions()),
               InputError);
  const AircraftModel model(NavionAero(), NavionOptions());
  Eigen::VectorXd x, u;
  LevelTrim(&x, &u);
  const Eigen::VectorXd time = Eigen::VectorXd::LinSpaced(11, 0.0, 1.0);
  try {
    SimulateFlight(model, x, time, Eigen::MatrixXd::Zero(3, 11));
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("3 x 11"), std::string::npos) << e.what();
  }
  // A flight that leaves the atmosphere is reported, not integrated into nonsense.
  x[AircraftModel::kW] = -5000.0;
  EXPECT_THROW(SimulateFlight(model, x, time, u.replicate(1, 11)), InputError);
}

}  // namespace
}  // namespace mlid::aircraft
