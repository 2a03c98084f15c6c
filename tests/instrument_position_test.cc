// SPDX-License-Identifier: Apache-2.0
// Sensor-position (lever-arm) terms of the instrument model (instruments.h): the corrected
// outputs against the rigid-body formulas v + ω × r and a + ω̇ × r + ω × (ω × r) written
// here independently, exact Jacobians and tangents through every kind of signal source,
// recovery of vane and accelerometer positions from a wrong start over 20 seeds (and by
// filter error on one record), and the case file's position keys and their errors.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <cstdio>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/filter_error.h"
#include "mlid/instruments.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "mlid/simulation.h"
#include "test_files.h"

namespace mlid {
namespace {

using K = InstrumentTerm::Kind;
using S = InstrumentTerm::Sensor;

// Short period and lateral motion with the rates p, q, r as states. The signals come
// from every kind of source: p and q are outputs, r a state (its output is r_m), q̇ an
// output, ṗ and ṙ the derivatives of the states p and r, V a constant, Vtas an input.
const char* kModel = R"MODEL(
[model]
name = "coupled rates"
[constants]
V = 60.0
[parameters]
Za = -1.2
Zde = -0.15
Ma = -5.0
Mq = -1.8
Mde = -7.0
Yb = -0.3
Lb = -8.0
Lp = -2.0
Lda = -10.0
Nb = 3.0
Nr = -0.4
Ndr = -2.5
[states]
alpha = { initial = 0.0, free = false }
q = { initial = 0.0, free = false }
beta = { initial = 0.0, free = false }
p = { initial = 0.0, free = false }
r = { initial = 0.0, free = false }
[inputs]
de = { channel = "de" }
da = { channel = "da" }
dr = { channel = "dr" }
Vtas = { channel = "Vtas" }
[dynamics]
alpha = "Za * alpha + q + Zde * de"
q = "Ma * alpha + Mq * q + Mde * de"
beta = "Yb * beta + 0.05 * p - r"
p = "Lb * beta + Lp * p + Lda * da"
r = "Nb * beta + Nr * r + Ndr * dr"
[outputs]
alpha = "alpha"
beta = "beta"
p = "p"
q = "q"
r_m = "r"
qdot = "Ma * alpha + Mq * q + Mde * de"
ax = "3.0 * alpha - 0.5 * de"
ay = "V * Yb * beta"
az = "-V * (Za * alpha + Zde * de)"
)MODEL";

enum Out { kAlpha, kBeta, kP, kQ, kRm, kQdot, kAx, kAy, kAz, kNy };
constexpr int kNx = 5, kNu = 4, kNpBase = 12;
constexpr double kV = 60.0;

ModelDefinition Coupled() { return ParseModelText(kModel, "coupled.toml"); }

InstrumentTerm Position(K kind, int output, S sensor, const std::string& airspeed = "") {
  InstrumentTerm t;
  t.kind = kind;
  t.output = output;
  t.sensor = sensor;
  t.signals.airspeed = airspeed;
  return t;
}

// Every component on every sensor (the β vane reads V from the input Vtas).
std::vector<InstrumentTerm> AllTerms() {
  std::vector<InstrumentTerm> terms;
  const std::pair<int, S> sensors[] = {{kAlpha, S::kAlphaVane},
                                       {kBeta, S::kBetaVane},
                                       {kAx, S::kAccelerometerX},
                                       {kAy, S::kAccelerometerY},
                                       {kAz, S::kAccelerometerZ}};
  for (const auto& [output, sensor] : sensors) {
    for (K kind : {K::kPositionX, K::kPositionY, K::kPositionZ}) {
      terms.push_back(Position(kind, output, sensor, sensor == S::kBetaVane ? "Vtas" : ""));
    }
  }
  return terms;
}

struct Point {
  Eigen::VectorXd x, u, theta, c;
  ModelPoint At() const {
    ModelPoint p;
    p.state = x.data();
    p.input = u.data();
    p.parameters = theta.data();
    p.constants = c.data();
    return p;
  }
};

Point APoint(const ModelDefinition& def, const InstrumentedModel& model,
             const Eigen::Vector3d& position) {
  Point pt;
  pt.x.resize(kNx);
  pt.x << 0.04, 0.3, -0.02, -0.6, 0.25;  // alpha, q, beta, p, r
  pt.u.resize(kNu);
  pt.u << 0.02, -0.03, 0.01, 61.5;
  pt.c = Eigen::VectorXd::Constant(1, kV);
  pt.theta = Eigen::VectorXd::Zero(model.num_parameters());
  pt.theta.head(kNpBase) = def.parameters.values();
  for (int t = 0; t < static_cast<int>(model.terms().size()); ++t) {
    const int c = static_cast<int>(model.terms()[t].kind) - static_cast<int>(K::kPositionX);
    if (c < 0 || c > 2) continue;  // a scale factor or a bias: set by the caller
    pt.theta[model.parameter_of(t)] = position[c];
  }
  return pt;
}

TEST(InstrumentPosition, NamesItsComponentsAfterTheOutput) {
  const ModelDefinition def = Coupled();
  const InstrumentedModel model(def.model, {Position(K::kPositionX, kAlpha, S::kAlphaVane),
                                            Position(K::kPositionZ, kAy, S::kAccelerometerY)});
  const std::vector<std::string>& names = model.signature().parameters;
  ASSERT_EQ(names.size(), 14u);
  EXPECT_EQ(names[12], "alpha.x");
  EXPECT_EQ(names[13], "ay.z");
  EXPECT_TRUE(IsPosition(K::kPositionY));
  EXPECT_FALSE(IsPosition(K::kScale));
  EXPECT_STREQ(ToString(S::kAccelerometerZ), "accelerometer-z");
  EXPECT_EQ(PositionSignals(S::kAlphaVane, K::kPositionX), (std::vector<std::string>{"q", "V"}));
  EXPECT_TRUE(PositionSignals(S::kAlphaVane, K::kPositionZ).empty());
  EXPECT_EQ(PositionSignals(S::kAccelerometerY, K::kPositionZ),
            (std::vector<std::string>{"q", "r", "pdot"}));
}

// The corrected outputs minus the base's against v_s = v + ω × r (vanes: Δα = Δw/V,
// Δβ = Δv/V) and a_s = a + ω̇ × r + ω × (ω × r), with ω̇ from the base dynamics.
TEST(InstrumentPosition, CorrectionsAreTheRigidBodyLeverArmFormulas) {
  const ModelDefinition def = Coupled();
  const InstrumentedModel model(def.model, AllTerms());
  const Eigen::Vector3d r(3.1, -0.7, 0.45);  // forward, right, down [m]
  const Point pt = APoint(def, model, r);
  auto evaluator = model.NewEvaluator();
  Eigen::VectorXd y(kNy), y0(kNy), xdot(kNx);
  ASSERT_TRUE(evaluator->Outputs(pt.At(), y.data(), ModelJacobians()));
  auto base = def.model->NewEvaluator();
  ModelPoint bp = pt.At();
  ASSERT_TRUE(base->Outputs(bp, y0.data(), ModelJacobians()));
  ASSERT_TRUE(base->Dynamics(bp, xdot.data(), ModelJacobians()));
  const Eigen::Vector3d omega(pt.x[3], pt.x[1], pt.x[4]);
  const Eigen::Vector3d omega_dot(xdot[3], xdot[1], xdot[4]);
  const Eigen::Vector3d v_rel = omega.cross(r);
  const Eigen::Vector3d a_rel = omega_dot.cross(r) + omega.cross(omega.cross(r));
  EXPECT_NEAR(y[kAlpha] - y0[kAlpha], v_rel.z() / kV, 1e-15);
  EXPECT_NEAR(y[kBeta] - y0[kBeta], v_rel.y() / pt.u[3], 1e-15);  // V from the input Vtas
  EXPECT_NEAR(y[kAx] - y0[kAx], a_rel.x(), 1e-13);
  EXPECT_NEAR(y[kAy] - y0[kAy], a_rel.y(), 1e-13);
  EXPECT_NEAR(y[kAz] - y0[kAz], a_rel.z(), 1e-13);
  // The outputs without a position are the base's.
  for (int i : {kP, kQ, kRm, kQdot}) EXPECT_EQ(y[i], y0[i]);
  // The small-angle vane forms against the exact flow angles of u, v, w at the sensor
  // (V = 60, α = 0.04, β = −0.02): within the neglected second-order terms.
  const double a = pt.x[0], b = pt.x[2];
  const Eigen::Vector3d v_cg(kV * std::cos(a) * std::cos(b), kV * std::sin(b),
                             kV * std::sin(a) * std::cos(b));
  const Eigen::Vector3d v_s = v_cg + v_rel;
  const double alpha_s = std::atan2(v_s.z(), v_s.x());
  const double small = (v_rel.norm() / kV);
  EXPECT_NEAR(y[kAlpha], alpha_s, 3.0 * small * (small + std::abs(a)));
  // Plain physics: a vane ahead of the CG sees the nose's upward motion as less α.
  const InstrumentedModel ahead(def.model, {Position(K::kPositionX, kAlpha, S::kAlphaVane)});
  Point q_only = APoint(def, ahead, Eigen::Vector3d(3.0, 0.0, 0.0));
  q_only.x << 0.04, 0.2, 0.0, 0.0, 0.0;  // pitching up, no roll or yaw
  auto e = ahead.NewEvaluator();
  ASSERT_TRUE(e->Outputs(q_only.At(), y.data(), ModelJacobians()));
  EXPECT_NEAR(y[kAlpha], 0.04 - 3.0 * 0.2 / kV, 1e-15);
}

// ∂ỹ/∂(x, u, θ) against central differences, and OutputsTangent against the Jacobians,
// with every component of every sensor (a scale factor and a bias on top of two of them).
TEST(InstrumentPosition, OutputJacobiansAndTangentsAreExact) {
  const ModelDefinition def = Coupled();
  std::vector<InstrumentTerm> terms = AllTerms();
  terms.push_back({K::kScale, kAz});
  terms.push_back({K::kBias, kAlpha});
  const InstrumentedModel model(def.model, terms);
  const int np = model.num_parameters();
  Point pt = APoint(def, model, Eigen::Vector3d(2.2, 0.6, -0.35));
  pt.theta[np - 2] = 0.05;
  pt.theta[np - 1] = 0.01;
  // Different positions per output, so that a column mixed up between them shows.
  for (int t = 0; t < 15; ++t) pt.theta[kNpBase + t] *= 1.0 + 0.1 * t;
  auto evaluator = model.NewEvaluator();
  evaluator->SetDimensions(kNx, kNy, np);
  Eigen::VectorXd y(kNy);
  Eigen::MatrixXd hx(kNy, kNx), hu(kNy, kNu), hp(kNy, np);
  ASSERT_TRUE(evaluator->Outputs(pt.At(), y.data(), {hx.data(), hu.data(), hp.data()}));
  const auto outputs = [&](const Point& p) {
    Eigen::VectorXd v(kNy);
    EXPECT_TRUE(evaluator->Outputs(p.At(), v.data(), ModelJacobians()));
    return v;
  };
  const auto check = [&](Eigen::VectorXd Point::*member, const Eigen::MatrixXd& jac,
                         const char* what) {
    for (int j = 0; j < jac.cols(); ++j) {
      Point plus = pt, minus = pt;
      const double h = 1e-6 * std::max(1.0, std::abs((pt.*member)[j]));
      (plus.*member)[j] += h;
      (minus.*member)[j] -= h;
      const Eigen::VectorXd fd = (outputs(plus) - outputs(minus)) / (2.0 * h);
      for (int i = 0; i < kNy; ++i) {
        EXPECT_NEAR(jac(i, j), fd[i], 2e-7 * std::max(1.0, std::abs(fd[i])))
            << what << " column " << j << ", output " << i;
      }
    }
  };
  check(&Point::x, hx, "state");
  check(&Point::u, hu, "input");
  check(&Point::theta, hp, "parameter");
  // Some entries that only the signals can give.
  EXPECT_NE(hu(kBeta, 3), 0.0);  // the β vane through V = Vtas
  EXPECT_NE(hx(kAy, 2), 0.0);    // ay through ṙ = Nb β + ...
  EXPECT_NE(hp(kAy, 6), 0.0);    // and through ṗ's Lb
  // Tangents along Ma, Lb, alpha.x, az.z and the az scale factor, with a state tangent.
  std::vector<int> direction(np, -1);
  direction[2] = 0;
  direction[6] = 1;
  direction[kNpBase] = 2;
  direction[kNpBase + 14] = 3;
  direction[np - 2] = 4;
  const Eigen::MatrixXd state_tangent = Eigen::MatrixXd::Random(kNx, 5);
  Eigen::VectorXd y_t(kNy);
  Eigen::MatrixXd tangent(kNy, 5);
  ASSERT_TRUE(evaluator->OutputsTangent(pt.At(), state_tangent.data(), direction.data(), 5,
                                        y_t.data(), tangent.data()));
  EXPECT_LT((y_t - y).norm(), 1e-14);
  Eigen::MatrixXd expected = hx * state_tangent;
  for (int j = 0; j < np; ++j) {
    if (direction[j] >= 0) expected.col(direction[j]) += hp.col(j);
  }
  EXPECT_LT((tangent - expected).norm(), 1e-12) << "tangent\n"
                                                << tangent << "\nexpected\n"
                                                << expected;
}

TEST(InstrumentPosition, RefusesAMissingSensorOrSignalAndDisagreeingComponents) {
  const ModelDefinition def = Coupled();
  const auto message = [&](const std::vector<InstrumentTerm>& terms) {
    try {
      InstrumentedModel(def.model, terms);
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message({Position(K::kPositionX, kAlpha, S::kNone)}).find("needs its sensor"),
            std::string::npos);
  InstrumentTerm renamed = Position(K::kPositionX, kAlpha, S::kAlphaVane);
  renamed.signals.q = "q_body";
  EXPECT_NE(message({renamed}).find("needs the pitch rate q [rad/s], but the model has no output, "
                                    "state, input or constant 'q_body'"),
            std::string::npos)
      << message({renamed});
  EXPECT_NE(message({Position(K::kPositionX, kAlpha, S::kAlphaVane),
                     Position(K::kPositionY, kAlpha, S::kBetaVane)})
                .find("disagree on the sensor"),
            std::string::npos);
  // A signal read from an output that is itself corrected.
  InstrumentTerm circular = Position(K::kPositionX, kAy, S::kAccelerometerY);
  circular.signals.r_dot = "az";
  EXPECT_NE(message({circular, Position(K::kPositionX, kAz, S::kAccelerometerZ)})
                .find("has a position correction itself"),
            std::string::npos);
  EXPECT_THROW(InstrumentedModel(def.model, {Position(K::kPositionX, kAz, S::kAccelerometerZ),
                                             Position(K::kPositionX, kAz, S::kAccelerometerZ)}),
               InputError);
}

// Elevator, aileron and rudder multisines [rad].
Eigen::Vector3d Controls(double t) {
  const double w = 2.0 * M_PI;
  return {0.03 * std::sin(w * 0.3 * t) + 0.02 * std::sin(w * 0.9 * t + 1.0) +
              0.015 * std::sin(w * 1.7 * t + 2.0),
          0.02 * std::sin(w * 0.4 * t + 0.5) + 0.015 * std::sin(w * 1.1 * t + 2.5) +
              0.01 * std::sin(w * 2.1 * t),
          0.02 * std::sin(w * 0.25 * t + 1.5) + 0.015 * std::sin(w * 0.8 * t + 0.3) +
              0.01 * std::sin(w * 1.5 * t + 1.2)};
}

// An α vane and a β vane 3 m ahead of the CG, an accelerometer package at x = 1.5 m,
// z = 0.4 m (below): 20 noisy records, every position started at 0 with the aerodynamic
// parameters free; each estimate within 3.5 σ of the truth, the scatter over the mean
// Cramér-Rao σ in [0.5, 1.6], the mean error within 3 s/√20.
TEST(InstrumentPosition, MonteCarloRecoversVaneAndAccelerometerPositionsFromAWrongStart) {
  const ModelDefinition def = Coupled();
  std::vector<InstrumentTerm> terms = {Position(K::kPositionX, kAlpha, S::kAlphaVane),
                                       Position(K::kPositionX, kBeta, S::kBetaVane, "Vtas"),
                                       Position(K::kPositionZ, kAx, S::kAccelerometerX),
                                       Position(K::kPositionX, kAy, S::kAccelerometerY),
                                       Position(K::kPositionZ, kAy, S::kAccelerometerY),
                                       Position(K::kPositionX, kAz, S::kAccelerometerZ)};
  const auto model = std::make_shared<InstrumentedModel>(def.model, terms);
  const double truth[6] = {3.0, 3.0, 0.4, 1.5, 0.4, 1.5};
  ParameterSet parameters = def.parameters;
  for (int t = 0; t < 6; ++t) {
    Parameter p;
    p.name = model->signature().parameters[kNpBase + t];
    p.instrument = true;
    p.unit = "m";
    parameters.Add(p);  // start 0: the sensors taken for at the CG
  }
  Eigen::VectorXd theta_true = parameters.values();
  for (int t = 0; t < 6; ++t) theta_true[kNpBase + t] = truth[t];
  const double dt = 0.02;
  const int count = 1000;
  Segment clean;
  clean.name = "coupled";
  clean.sample_time_s = dt;
  clean.time_s.resize(count);
  clean.inputs.resize(kNu, count);
  for (int k = 0; k < count; ++k) {
    clean.time_s[k] = k * dt;
    clean.inputs.col(k) << Controls(k * dt), kV;
  }
  clean.constants = Eigen::VectorXd::Constant(1, kV);
  clean.initial_state = Eigen::VectorXd::Zero(kNx);
  clean.initial_state_free.assign(kNx, false);
  Simulator simulator(*model, IntegratorOptions());
  const SimulationStatus status =
      simulator.Simulate(clean, theta_true, clean.initial_state, &clean.measurements);
  ASSERT_TRUE(status.ok) << status.message;
  Eigen::VectorXd sigma(kNy);
  sigma << 1e-3, 1e-3, 2e-3, 2e-3, 2e-3, 0.01, 0.05, 0.05, 0.05;
  const int seeds = 20;
  Eigen::MatrixXd estimates(seeds, 6), sigmas(seeds, 6);
  for (int seed = 0; seed < seeds; ++seed) {
    Segment segment = clean;
    std::mt19937_64 rng(500 + seed);
    std::normal_distribution<double> noise(0.0, 1.0);
    for (int k = 0; k < count; ++k) {
      for (int i = 0; i < kNy; ++i) segment.measurements(i, k) += sigma[i] * noise(rng);
    }
    const EstimationSummary s = EstimateOutputError(*model, parameters, {segment});
    ASSERT_TRUE(s.converged()) << s.message;
    for (int t = 0; t < 6; ++t) {
      const ParameterEstimate& e = s.parameters[kNpBase + t];
      estimates(seed, t) = e.value;
      sigmas(seed, t) = e.cramer_rao_sigma;
      EXPECT_TRUE(e.instrument);
      EXPECT_LT(std::abs(e.value - truth[t]), 3.5 * e.cramer_rao_sigma)
          << e.name << " seed " << seed << ": " << e.value << " +- " << e.cramer_rao_sigma;
    }
  }
  for (int t = 0; t < 6; ++t) {
    const double mean = estimates.col(t).mean();
    const double scatter =
        std::sqrt((estimates.col(t).array() - mean).square().sum() / (seeds - 1));
    const double mean_sigma = sigmas.col(t).mean();
    const std::string& name = model->signature().parameters[kNpBase + t];
    SCOPED_TRACE(name);
    EXPECT_GT(scatter / mean_sigma, 0.5);
    EXPECT_LT(scatter / mean_sigma, 1.6);
    EXPECT_LT(std::abs(mean - truth[t]), 3.0 * scatter / std::sqrt(seeds));
    std::printf("%-8s truth %.3f m: mean %.4f m, mean sigma %.2e m, scatter/sigma %.2f\n",
                name.c_str(), truth[t], mean, mean_sigma, scatter / mean_sigma);
  }
}

// The filter-error method takes the position terms too (they are part of h): one record
// with the true positions, every position from 0, a small fixed process noise.
TEST(InstrumentPosition, FilterErrorRecoversThePositionsToo) {
  const ModelDefinition def = Coupled();
  const auto model = std::make_shared<InstrumentedModel>(
      def.model, std::vector<InstrumentTerm>{Position(K::kPositionX, kAlpha, S::kAlphaVane),
                                             Position(K::kPositionX, kAy, S::kAccelerometerY),
                                             Position(K::kPositionZ, kAy, S::kAccelerometerY)});
  const double truth[3] = {3.0, 1.5, 0.4};
  ParameterSet parameters = def.parameters;
  for (int t = 0; t < 3; ++t) {
    Parameter p;
    p.name = model->signature().parameters[kNpBase + t];
    p.instrument = true;
    parameters.Add(p);
  }
  Eigen::VectorXd theta_true = parameters.values();
  for (int t = 0; t < 3; ++t) theta_true[kNpBase + t] = truth[t];
  const int count = 1000;
  Segment segment;
  segment.name = "coupled";
  segment.sample_time_s = 0.02;
  segment.time_s.resize(count);
  segment.inputs.resize(kNu, count);
  for (int k = 0; k < count; ++k) {
    segment.time_s[k] = k * 0.02;
    segment.inputs.col(k) << Controls(k * 0.02), kV;
  }
  segment.constants = Eigen::VectorXd::Constant(1, kV);
  segment.initial_state = Eigen::VectorXd::Zero(kNx);
  segment.initial_state_free.assign(kNx, false);
  Simulator simulator(*model, IntegratorOptions());
  const SimulationStatus status =
      simulator.Simulate(segment, theta_true, segment.initial_state, &segment.measurements);
  ASSERT_TRUE(status.ok) << status.message;
  Eigen::VectorXd sigma(kNy);
  sigma << 1e-3, 1e-3, 2e-3, 2e-3, 2e-3, 0.01, 0.05, 0.05, 0.05;
  std::mt19937_64 rng(77);
  std::normal_distribution<double> noise(0.0, 1.0);
  for (int k = 0; k < count; ++k) {
    for (int i = 0; i < kNy; ++i) segment.measurements(i, k) += sigma[i] * noise(rng);
  }
  ParameterSet f;
  for (int i = 0; i < kNx; ++i) f.Add({"f" + std::to_string(i + 1), 1e-4, false});
  const EstimationSummary s = EstimateFilterError(*model, parameters, f, {segment});
  ASSERT_TRUE(s.converged()) << s.message;
  for (int t = 0; t < 3; ++t) {
    const ParameterEstimate& e = s.parameters[kNpBase + t];
    EXPECT_LT(std::abs(e.value - truth[t]), 4.0 * e.cramer_rao_sigma)
        << e.name << ": " << e.value << " +- " << e.cramer_rao_sigma;
    std::printf("filter error: %-6s %.4f +- %.4f m (truth %.1f)\n", e.name.c_str(), e.value,
                e.cramer_rao_sigma, truth[t]);
  }
}

// --- the case file ---------------------------------------------------------------------

struct CaseFiles {
  std::string dir, case_file;
};

const std::string kHead = R"([case]
name = "positions"
model = "model.toml"

[[records]]
file = "record.csv"

[instruments]
)";

CaseFiles WriteCase(const std::string& instruments) {
  CaseFiles f;
  f.dir = testing_files::TestDirectory("mlid_instrument_position_test");
  testing_files::WriteText(f.dir + "/model.toml", kModel);
  std::ostringstream csv;
  csv.precision(17);
  csv << "time [s],de [rad],da [rad],dr [rad],Vtas [m/s],alpha [rad],beta [rad],p [rad/s],"
         "q [rad/s],r_m [rad/s],qdot [rad/s^2],ax [m/s^2],ay [m/s^2],az [m/s^2]\n";
  for (int k = 0; k < 40; ++k) {
    const Eigen::Vector3d c = Controls(0.02 * k);
    csv << 0.02 * k << "," << c[0] << "," << c[1] << "," << c[2] << ",60";
    for (int i = 0; i < kNy; ++i) csv << "," << 0.001 * (i + 1) * std::sin(0.1 * k + i);
    csv << "\n";
  }
  testing_files::WriteText(f.dir + "/record.csv", csv.str());
  f.case_file = f.dir + "/case.toml";
  testing_files::WriteText(f.case_file, kHead + instruments);
  return f;
}

int LineOf(const std::string& text, const std::string& marker) {
  std::istringstream in(text);
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    if (line.find(marker) != std::string::npos) return n;
  }
  ADD_FAILURE() << "marker '" << marker << "' not in:\n" << text;
  return -1;
}

void ExpectCaseError(const std::string& instruments, const std::string& line_marker,
                     const std::vector<std::string>& parts) {
  const CaseFiles f = WriteCase(instruments);
  std::string message = "no error";
  try {
    LoadCaseFile(f.case_file);
  } catch (const InputError& e) {
    message = e.what();
  }
  const std::string where =
      f.case_file + ":" + std::to_string(LineOf(kHead + instruments, line_marker)) + ":";
  EXPECT_EQ(message.rfind(where, 0), 0u) << "expected '" << where << "'\n  message: " << message;
  for (const std::string& part : parts) {
    EXPECT_NE(message.find(part), std::string::npos)
        << "expected '" << part << "'\n  message: " << message;
  }
}

TEST(InstrumentPositionCase, ReadsComponentsSensorAndRenamedRates) {
  const CaseFiles f = WriteCase(
      "alpha = { bias = 0.0, position = { x = 2.0, z = { value = 0.1, free = false } } }\n"
      "beta = { position = { x = { value = 2.5, lower = 0.0, upper = 6.0, prior = { mean = 3.0, "
      "sigma = 0.5 } }, rates = { V = \"Vtas\" } } }\n"
      "r_m = { bias = 0.0 }\n"
      "[instruments.az]\n"
      "sensor = \"accelerometer-z\"\n"
      "position = { x = 1.0, rates = { qdot = \"qdot\" } }\n");
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const auto* model = dynamic_cast<const InstrumentedModel*>(c.estimation_model.get());
  ASSERT_NE(model, nullptr);
  const auto index = [&](const std::string& name) { return c.parameters.Find(name); };
  ASSERT_GE(index("alpha.x"), 0);
  ASSERT_GE(index("alpha.z"), 0);
  ASSERT_GE(index("beta.x"), 0);
  ASSERT_GE(index("az.x"), 0);
  const Parameter& ax = c.parameters[index("alpha.x")];
  EXPECT_EQ(ax.value, 2.0);
  EXPECT_TRUE(ax.free);
  EXPECT_TRUE(ax.instrument);
  EXPECT_EQ(ax.unit, "m");
  EXPECT_FALSE(c.parameters[index("alpha.z")].free);
  EXPECT_EQ(c.parameters[index("alpha.z")].value, 0.1);
  EXPECT_EQ(c.parameters[index("beta.x")].upper, 6.0);
  bool prior = false;
  for (const GaussianPrior& g : c.parameters.priors()) {
    prior = prior || (g.names == std::vector<std::string>{"beta.x"} && g.mean[0] == 3.0);
  }
  EXPECT_TRUE(prior);
  int positions = 0;
  for (const InstrumentTerm& t : model->terms()) {
    if (!IsPosition(t.kind)) continue;
    ++positions;
    if (t.output == kBeta) {
      EXPECT_EQ(t.sensor, S::kBetaVane);
      EXPECT_EQ(t.signals.airspeed, "Vtas");
    }
    if (t.output == kAz) {
      EXPECT_EQ(t.sensor, S::kAccelerometerZ);
    }
  }
  EXPECT_EQ(positions, 4);
}

TEST(InstrumentPositionCase, ErrorsAreLocatedWithTheNearestSpelling) {
  ExpectCaseError("alpha = { position = { x = 2.0, rate = { q = \"q\" } } }\n", "rate",
                  {"unknown key 'rate'", "did you mean 'rates'"});
  ExpectCaseError("alpha = { positon = { x = 2.0 } }\n", "positon",
                  {"unknown key 'positon'", "position"});
  ExpectCaseError("qdot = { position = { x = 2.0 } }\n", "qdot",
                  {"instruments.qdot.position needs sensor = \"alpha-vane\""});
  ExpectCaseError("[instruments.qdot]\nsensor = \"acelerometer-z\"\nposition = { x = 1.0 }\n",
                  "acelerometer", {"instruments.qdot.sensor", "accelerometer-z"});
  ExpectCaseError("alpha = { sensor = \"alpha-vane\" }\n", "alpha",
                  {"sensor is given without a position"});
  ExpectCaseError("alpha = { position = { x = 2.0, rates = { q = \"qdto\" } } }\n", "qdto",
                  {"position.rates.q = \"qdto\" is not an output, state, input or constant",
                   "did you mean 'qdot'"});
  ExpectCaseError("alpha = { position = { x = 2.0, z = 0.3 } }\n", "z = 0.3",
                  {"alpha vane's z does not enter", "free = false"});
  ExpectCaseError("alpha = { position = { rates = { q = \"q\" } } }\n", "alpha",
                  {"gives no component"});
  // The β vane's default V is "V", a constant; ay reads ṙ from the state r: both resolve.
  // An accelerometer on an output whose rates do not exist fails at the component.
  ExpectCaseError("az = { position = { x = 1.0, rates = { p = \"Vtas\", pdot = \"nope\" } } }\n",
                  "nope", {"rates.pdot = \"nope\" is not an output"});
}

// End to end: a record simulated with the α vane at x = 3 m and the a_y accelerometer at
// x = 1.5 m, z = 0.4 m, written as CSV, and a case that starts both at the CG: the estimates
// are within 4 σ of the truth, in metres, marked as instrument terms.
TEST(InstrumentPositionCase, ACaseRecoversThePositionsOfItsRecord) {
  const std::string instruments =
      "alpha = { position = { x = 0.0 } }\n"
      "ay = { position = { x = 0.0, z = { value = 0.0, lower = -2.0, upper = 2.0 } } }\n";
  const CaseFiles f = WriteCase(instruments);
  const ModelDefinition def = Coupled();
  const InstrumentedModel truth_model(def.model,
                                      {Position(K::kPositionX, kAlpha, S::kAlphaVane),
                                       Position(K::kPositionX, kAy, S::kAccelerometerY),
                                       Position(K::kPositionZ, kAy, S::kAccelerometerY)});
  Eigen::VectorXd theta(kNpBase + 3);
  theta << def.parameters.values(), 3.0, 1.5, 0.4;
  const int count = 1000;
  Segment segment;
  segment.sample_time_s = 0.02;
  segment.time_s.resize(count);
  segment.inputs.resize(kNu, count);
  for (int k = 0; k < count; ++k) {
    segment.time_s[k] = k * 0.02;
    segment.inputs.col(k) << Controls(k * 0.02), kV;
  }
  segment.constants = Eigen::VectorXd::Constant(1, kV);
  segment.initial_state = Eigen::VectorXd::Zero(kNx);
  Simulator simulator(truth_model, IntegratorOptions());
  Eigen::MatrixXd y;
  ASSERT_TRUE(simulator.Simulate(segment, theta, segment.initial_state, &y).ok);
  Eigen::VectorXd sigma(kNy);
  sigma << 1e-3, 1e-3, 2e-3, 2e-3, 2e-3, 0.01, 0.05, 0.05, 0.05;
  std::mt19937_64 rng(91);
  std::normal_distribution<double> noise(0.0, 1.0);
  std::ostringstream csv;
  csv.precision(17);
  csv << "time [s],de [rad],da [rad],dr [rad],Vtas [m/s],alpha [rad],beta [rad],p [rad/s],"
         "q [rad/s],r_m [rad/s],qdot [rad/s^2],ax [m/s^2],ay [m/s^2],az [m/s^2]\n";
  for (int k = 0; k < count; ++k) {
    csv << segment.time_s[k];
    for (int j = 0; j < kNu; ++j) csv << "," << segment.inputs(j, k);
    for (int i = 0; i < kNy; ++i) csv << "," << y(i, k) + sigma[i] * noise(rng);
    csv << "\n";
  }
  testing_files::WriteText(f.dir + "/record.csv", csv.str());
  const CaseDefinition c = LoadCaseFile(f.case_file);
  const EstimationSummary s =
      EstimateOutputError(*c.estimation_model, c.parameters, c.segments, c.options);
  ASSERT_TRUE(s.converged()) << s.message;
  const std::pair<const char*, double> truth[] = {{"alpha.x", 3.0}, {"ay.x", 1.5}, {"ay.z", 0.4}};
  for (const auto& [name, value] : truth) {
    const int j = c.parameters.Find(name);
    ASSERT_GE(j, 0) << name;
    const ParameterEstimate& e = s.parameters[j];
    EXPECT_EQ(e.name, name);
    EXPECT_TRUE(e.instrument);
    EXPECT_EQ(e.unit, "m");
    EXPECT_LT(std::abs(e.value - value), 4.0 * e.cramer_rao_sigma)
        << name << ": " << e.value << " +- " << e.cramer_rao_sigma;
  }
}

// A rate or an output in another unit than the SI one the correction is written in.
TEST(InstrumentPositionCase, RefusesSignalsAndOutputsNotInSiUnits) {
  const auto message = [](const std::string& from, const std::string& to,
                          const std::string& instruments) {
    const CaseFiles f = WriteCase(instruments);
    std::string model = kModel;
    model.replace(model.find(from), from.size(), to);
    testing_files::WriteText(f.dir + "/model.toml", model);
    try {
      LoadCaseFile(f.case_file);
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  const std::string deg_q = message("q = { initial = 0.0, free = false }",
                                    "q = { initial = 0.0, free = false, unit = \"deg/s\" }",
                                    "alpha = { position = { x = 3.0 } }\n");
  EXPECT_NE(deg_q.find(":9:"), std::string::npos) << deg_q;
  EXPECT_NE(deg_q.find("the signal q ('q') is in 'deg/s'; a sensor position needs it in rad/s"),
            std::string::npos)
      << deg_q;
  // ṙ from the state equation of r, which is in deg/s.
  const std::string deg_r = message("r = { initial = 0.0, free = false }",
                                    "r = { initial = 0.0, free = false, unit = \"deg/s\" }",
                                    "ay = { position = { x = 1.0 } }\n");
  EXPECT_NE(deg_r.find("the signal rdot ('r') is in 'deg/s'"), std::string::npos) << deg_r;
  // The same rate is fine for a component that does not read it (an α vane's x reads q, V).
  EXPECT_EQ(message("r = { initial = 0.0, free = false }",
                    "r = { initial = 0.0, free = false, unit = \"deg/s\" }",
                    "alpha = { position = { x = 3.0 } }\n"),
            "no error");
  const std::string in_g =
      message("az = \"-V * (Za * alpha + Zde * de)\"",
              "az = { equation = \"-V * (Za * alpha + Zde * de)\", unit = \"g\" }",
              "az = { position = { x = 1.0 } }\n");
  EXPECT_NE(in_g.find("the output 'az' is in 'g'; a sensor position needs it in m/s^2"),
            std::string::npos)
      << in_g;
}

}  // namespace
}  // namespace mlid
