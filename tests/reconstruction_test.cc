// SPDX-License-Identifier: Apache-2.0
// Flight-path reconstruction (reconstruction.h, examples/models/kinematics.toml): a flight
// whose kinematics are known in closed form, measured by sensors with known biases, scale
// factors and a sub-sample time skew, plus noise. Output error on the kinematic model
// recovers every sensor error within its Cramér-Rao σ over seeded runs; the corrected
// record, re-checked, has no significant error left; `mlid reconstruct` writes the
// result and the corrected CSV.
#include "mlid/reconstruction.h"

#include <gtest/gtest.h>
#include <sys/wait.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/io/csv_reader.h"
#include "mlid/io/record_writer.h"
#include "mlid/model.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "test_files.h"

namespace mlid {
namespace {

constexpr double kG = 9.80665;
const std::string kModelFile = std::string(MLID_SOURCE_DIR) + "/examples/models/kinematics.toml";

// c0 + c1 t + Σ a sin(ω t + φ), with its time derivative.
struct Smooth {
  double c0 = 0.0, c1 = 0.0;
  std::vector<std::array<double, 3>> terms;  // a, ω, φ
  double Value(double t) const {
    double v = c0 + c1 * t;
    for (const auto& [a, w, p] : terms) v += a * std::sin(w * t + p);
    return v;
  }
  double Rate(double t) const {
    double v = c1;
    for (const auto& [a, w, p] : terms) v += a * w * std::cos(w * t + p);
    return v;
  }
};

// A manoeuvring flight in closed form: airspeed, angle of attack and sideslip, bank,
// pitch and heading are smooth functions of time (no wind, so the air-relative velocity
// is the earth-relative one); the body rates and the specific force follow from them by
// the kinematic equations written out independently of the model file below.
struct Flight {
  Smooth V{60.0, 0.0, {{4.0, 0.25, 0.0}, {1.5, 1.1, 0.7}}};
  Smooth alpha{0.06, 0.0, {{0.05, 0.9, 0.0}, {0.02, 2.1, 0.5}}};
  Smooth beta{0.0, 0.0, {{0.04, 0.7, 1.0}, {0.015, 1.9, 0.0}}};
  Smooth phi{0.0, 0.0, {{0.5, 0.35, 0.0}, {0.1, 1.3, 0.4}}};
  Smooth theta{0.05, 0.0, {{0.08, 0.6, 0.3}, {0.02, 1.7, 0.0}}};
  Smooth psi{0.5, 0.04, {{0.3, 0.2, 0.0}}};

  // Body-axis velocity and its derivative.
  void Velocity(double t, double uvw[3], double uvw_dot[3]) const {
    const double v = V.Value(t), a = alpha.Value(t), b = beta.Value(t);
    const double vd = V.Rate(t), ad = alpha.Rate(t), bd = beta.Rate(t);
    uvw[0] = v * std::cos(a) * std::cos(b);
    uvw[1] = v * std::sin(b);
    uvw[2] = v * std::sin(a) * std::cos(b);
    uvw_dot[0] = vd * std::cos(a) * std::cos(b) - v * std::sin(a) * ad * std::cos(b) -
                 v * std::cos(a) * std::sin(b) * bd;
    uvw_dot[1] = vd * std::sin(b) + v * std::cos(b) * bd;
    uvw_dot[2] = vd * std::sin(a) * std::cos(b) + v * std::cos(a) * ad * std::cos(b) -
                 v * std::sin(a) * std::sin(b) * bd;
  }
  // Body rates from the Euler-angle rates.
  void Rates(double t, double pqr[3]) const {
    const double f = phi.Value(t), th = theta.Value(t);
    const double fd = phi.Rate(t), thd = theta.Rate(t), psd = psi.Rate(t);
    pqr[0] = fd - psd * std::sin(th);
    pqr[1] = thd * std::cos(f) + psd * std::cos(th) * std::sin(f);
    pqr[2] = -thd * std::sin(f) + psd * std::cos(th) * std::cos(f);
  }
  // Specific force: v̇ = −ω × v + g_body + a.
  void SpecificForce(double t, double a[3]) const {
    double x[3], xd[3], w[3];
    Velocity(t, x, xd);
    Rates(t, w);
    const double f = phi.Value(t), th = theta.Value(t);
    a[0] = xd[0] - (w[2] * x[1] - w[1] * x[2]) + kG * std::sin(th);
    a[1] = xd[1] - (w[0] * x[2] - w[2] * x[0]) - kG * std::cos(th) * std::sin(f);
    a[2] = xd[2] - (w[1] * x[0] - w[0] * x[1]) - kG * std::cos(th) * std::cos(f);
  }
  double ClimbRate(double t) const {
    double x[3], xd[3];
    Velocity(t, x, xd);
    const double f = phi.Value(t), th = theta.Value(t);
    return x[0] * std::sin(th) - x[1] * std::sin(f) * std::cos(th) -
           x[2] * std::cos(f) * std::cos(th);
  }
};

// The sensor errors flown, and the noise.
struct Sensors {
  double b_ax = 0.08, b_ay = -0.05, b_az = 0.12;  // m/s^2
  double b_p = 0.004, b_q = -0.003, b_r = 0.002;  // rad/s (0.23, -0.17, 0.11 deg/s)
  double alpha_bias = 0.015, alpha_scale = 0.08;  // rad (0.86 deg), -
  double alpha_delay = 0.013;                     // s: 0.65 of a sample
  double beta_bias = -0.01, beta_scale = 0.05;    // rad, -
  double sigma_v = 0.2, sigma_angle = 0.002, sigma_attitude = 0.003, sigma_h = 1.0;
};

constexpr double kSampleTime = 0.02;  // 50 Hz
constexpr int kSamples = 1501;        // 30 s

// The record the sensors write (channels in SI, named as kinematics.toml names them).
Record Measure(const Flight& f, const Sensors& e, unsigned seed, double h0 = 1000.0) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n01(0.0, 1.0);
  const auto noise = [&](double sigma) { return sigma * n01(rng); };
  Eigen::VectorXd t(kSamples);
  std::map<std::string, Eigen::VectorXd> ch;
  for (const char* name :
       {"ax", "ay", "az", "p", "q", "r", "V", "alpha", "beta", "phi", "theta", "psi", "h"}) {
    ch[name].resize(kSamples);
  }
  double h = h0;
  for (int k = 0; k < kSamples; ++k) {
    const double tk = k * kSampleTime;
    t[k] = tk;
    if (k > 0) {
      // h by 3-point Gauss-Legendre over the interval: exact to far below the noise.
      const double a = tk - kSampleTime, m = a + 0.5 * kSampleTime, d = 0.5 * kSampleTime;
      const double x = std::sqrt(0.6) * d;
      h += d * (5.0 * f.ClimbRate(m - x) + 8.0 * f.ClimbRate(m) + 5.0 * f.ClimbRate(m + x)) / 9.0;
    }
    double a[3], w[3];
    f.SpecificForce(tk, a);
    f.Rates(tk, w);
    ch["ax"][k] = a[0] + e.b_ax;
    ch["ay"][k] = a[1] + e.b_ay;
    ch["az"][k] = a[2] + e.b_az;
    ch["p"][k] = w[0] + e.b_p;
    ch["q"][k] = w[1] + e.b_q;
    ch["r"][k] = w[2] + e.b_r;
    ch["V"][k] = f.V.Value(tk) + noise(e.sigma_v);
    // The vane sees alpha late by the skew.
    ch["alpha"][k] = (1.0 + e.alpha_scale) * f.alpha.Value(tk - e.alpha_delay) + e.alpha_bias +
                     noise(e.sigma_angle);
    ch["beta"][k] = (1.0 + e.beta_scale) * f.beta.Value(tk) + e.beta_bias + noise(e.sigma_angle);
    ch["phi"][k] = f.phi.Value(tk) + noise(e.sigma_attitude);
    ch["theta"][k] = f.theta.Value(tk) + noise(e.sigma_attitude);
    ch["psi"][k] = f.psi.Value(tk) + noise(e.sigma_attitude);
    ch["h"][k] = h + noise(e.sigma_h);
  }
  Record r("flight");
  r.set_time_s(t);
  const std::map<std::string, std::string> units = {
      {"ax", "m/s^2"},  {"ay", "m/s^2"}, {"az", "m/s^2"},  {"p", "rad/s"},  {"q", "rad/s"},
      {"r", "rad/s"},   {"V", "m/s"},    {"alpha", "rad"}, {"beta", "rad"}, {"phi", "rad"},
      {"theta", "rad"}, {"psi", "rad"},  {"h", "m"}};
  for (const auto& [name, values] : ch) {
    Channel c;
    c.name = name;
    c.si_unit = units.at(name);
    c.source_unit = units.at(name);
    c.values = values;
    r.AddChannel(c);
  }
  return r;
}

// A reconstruction case on `record_file`: x0 of u, v, w from a rough guess (V = 60 m/s,
// alpha = 0.06 rad), the attitudes and h measured; the vane terms in [instruments].
std::string CaseText(const std::string& record_file, bool with_delay = true) {
  return "[case]\nname = \"reconstruction test\"\nmodel = \"" + kModelFile +
         "\"\n\n[instruments]\nalpha = { bias = 0.0, scale = 0.0" +
         (with_delay ? ", delay = { value = 0.0, lower = -0.1, upper = 0.1 }" : "") +
         " }\nbeta = { bias = 0.0, scale = 0.0 }\n\n[[records]]\nfile = \"" + record_file +
         "\"\ninitial_state = { u = 60.0, v = 0.0, w = 3.6, phi = \"measured\", theta = "
         "\"measured\", psi = \"measured\", h = \"measured\" }\n";
}

struct Fit {
  CaseDefinition c;
  EstimationSummary s;
  std::vector<SensorError> errors;
};

Fit Reconstruct(const std::string& dir, const Record& record, bool with_delay = true) {
  WriteCsvRecord(record, dir + "/flight.csv");
  testing_files::WriteText(dir + "/case.toml", CaseText("flight.csv", with_delay));
  Fit r;
  r.c = LoadCaseFile(dir + "/case.toml");
  r.s = EstimateOutputError(*r.c.estimation_model, r.c.parameters, r.c.segments, r.c.options);
  LabelUnits(r.c.model, &r.s);
  r.errors = SensorErrors(r.s, r.c);
  return r;
}

std::map<std::string, double> Truth(const Sensors& e) {
  return {{"b_ax", e.b_ax},
          {"b_ay", e.b_ay},
          {"b_az", e.b_az},
          {"b_p", e.b_p},
          {"b_q", e.b_q},
          {"b_r", e.b_r},
          {"alpha.bias", e.alpha_bias},
          {"alpha.scale", e.alpha_scale},
          {"alpha.delay", e.alpha_delay},
          {"beta.bias", e.beta_bias},
          {"beta.scale", e.beta_scale}};
}

const SensorError& Named(const std::vector<SensorError>& errors, const std::string& parameter) {
  for (const SensorError& e : errors) {
    if (e.parameter == parameter) return e;
  }
  ADD_FAILURE() << "no sensor error '" << parameter << "'";
  static const SensorError none;
  return none;
}

// The model file's equations against the kinematics written out above: at points of the
// flight, f(x, u, θ) is the flight's own state derivative and h(x, u, θ) its V, α, β, φ, θ,
// ψ, h, with the biases in the inputs and θ; with a wind, V, α and β are those of the
// air-relative velocity, the body-axis wind computed here by rotating it through ψ, θ, φ.
TEST(Reconstruction, KinematicModelIsTheRigidBodyKinematics) {
  const ModelDefinition m = LoadModelFile(kModelFile);
  const ModelSignature& sig = m.model->signature();
  ASSERT_EQ(sig.states, (std::vector<std::string>{"u", "v", "w", "phi", "theta", "psi", "h"}));
  ASSERT_EQ(sig.inputs, (std::vector<std::string>{"ax", "ay", "az", "p", "q", "r"}));
  ASSERT_EQ(sig.outputs,
            (std::vector<std::string>{"V", "alpha", "beta", "phi", "theta", "psi", "h"}));
  ASSERT_EQ(sig.parameters, (std::vector<std::string>{"b_ax", "b_ay", "b_az", "b_p", "b_q", "b_r",
                                                      "w_n", "w_e", "w_d"}));
  const Flight f;
  const Sensors e;
  std::unique_ptr<ModelEvaluator> evaluator = m.model->NewEvaluator();
  for (const double wind : {0.0, 1.0}) {
    const double w_ned[3] = {4.0 * wind, -3.0 * wind, 0.5 * wind};
    const Eigen::VectorXd theta = (Eigen::VectorXd(9) << e.b_ax, e.b_ay, e.b_az, e.b_p, e.b_q,
                                   e.b_r, w_ned[0], w_ned[1], w_ned[2])
                                      .finished();
    for (const double t : {0.0, 3.7, 11.2, 19.9, 28.4}) {
      double uvw[3], uvw_dot[3], pqr[3], a[3];
      f.Velocity(t, uvw, uvw_dot);
      f.Rates(t, pqr);
      f.SpecificForce(t, a);
      const double phi = f.phi.Value(t), th = f.theta.Value(t), psi = f.psi.Value(t);
      // The earth-relative velocity is uvw plus the wind: the air-relative one is the flight's.
      const double cf = std::cos(phi), sf = std::sin(phi), ct = std::cos(th), st = std::sin(th),
                   cp = std::cos(psi), sp = std::sin(psi);
      const double l[3][3] = {{ct * cp, ct * sp, -st},
                              {sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct},
                              {cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct}};
      double wind_body[3];
      for (int i = 0; i < 3; ++i) {
        wind_body[i] = l[i][0] * w_ned[0] + l[i][1] * w_ned[1] + l[i][2] * w_ned[2];
      }
      const Eigen::VectorXd x = (Eigen::VectorXd(7) << uvw[0] + wind_body[0], uvw[1] + wind_body[1],
                                 uvw[2] + wind_body[2], phi, th, psi, 500.0)
                                    .finished();
      const Eigen::VectorXd u = (Eigen::VectorXd(6) << a[0] + e.b_ax, a[1] + e.b_ay, a[2] + e.b_az,
                                 pqr[0] + e.b_p, pqr[1] + e.b_q, pqr[2] + e.b_r)
                                    .finished();
      ModelPoint point;
      point.time_s = t;
      point.state = x.data();
      point.input = u.data();
      point.parameters = theta.data();
      point.constants = m.constants.data();
      Eigen::VectorXd xdot(7), y(7);
      ASSERT_TRUE(evaluator->Dynamics(point, xdot.data(), ModelJacobians()));
      ASSERT_TRUE(evaluator->Outputs(point, y.data(), ModelJacobians()));
      if (wind == 0.0) {
        // The earth-relative velocity changes as the flight's (a constant wind rotates
        // into body axes with the body, so only the windless case is compared here).
        const double expected[7] = {uvw_dot[0],      uvw_dot[1],    uvw_dot[2],    f.phi.Rate(t),
                                    f.theta.Rate(t), f.psi.Rate(t), f.ClimbRate(t)};
        for (int i = 0; i < 7; ++i) {
          EXPECT_NEAR(xdot[i], expected[i], 1e-12 * std::max(1.0, std::abs(expected[i])))
              << "d" << sig.states[i] << "/dt at t = " << t;
        }
      }
      const double expected_y[7] = {f.V.Value(t), f.alpha.Value(t), f.beta.Value(t), phi, th, psi,
                                    500.0};
      for (int i = 0; i < 7; ++i) {
        EXPECT_NEAR(y[i], expected_y[i], 1e-12 * std::max(1.0, std::abs(expected_y[i])))
            << sig.outputs[i] << " at t = " << t << ", wind " << wind;
      }
    }
  }
}

// With the errors the record was made with (not estimates), (5) and (6) give back the true
// inputs exactly and the true angles to the interpolation error of the delay shift.
TEST(Reconstruction, CorrectRecordUndoesKnownErrors) {
  const std::string dir = testing_files::TestDirectory("mlid_reconstruction_test");
  Sensors quiet;
  quiet.sigma_v = 2e-4;
  quiet.sigma_angle = 2e-6;
  quiet.sigma_attitude = 3e-6;
  quiet.sigma_h = 1e-3;
  const Flight flight;
  const Record measured = Measure(flight, quiet, 4);
  Fit r = Reconstruct(dir, measured);
  const std::map<std::string, double> truth = Truth(quiet);
  int set = 0;
  for (ParameterEstimate& p : r.s.parameters) {
    const auto at = truth.find(p.name);
    if (at == truth.end()) continue;
    p.value = at->second;
    ++set;
  }
  ASSERT_EQ(set, 11);
  const Record corrected = CorrectRecord(r.s, r.c, 0);
  double worst_input = 0.0, worst_alpha = 0.0, worst_beta = 0.0;
  for (int k = 0; k < kSamples; ++k) {
    const double t = k * kSampleTime;
    double a[3], w[3];
    flight.SpecificForce(t, a);
    flight.Rates(t, w);
    worst_input = std::max({worst_input, std::abs(corrected.values("az")[k] - a[2]),
                            std::abs(corrected.values("q")[k] - w[1])});
    worst_beta = std::max(worst_beta, std::abs(corrected.values("beta")[k] - flight.beta.Value(t)));
    // The last sample is held (nothing was measured after it), and the cubic through the
    // first and the last interval repeats the end sample: those three are left out.
    if (k > 0 && k < kSamples - 2) {
      worst_alpha =
          std::max(worst_alpha, std::abs(corrected.values("alpha")[k] - flight.alpha.Value(t)));
    }
  }
  EXPECT_LT(worst_input, 1e-13);
  EXPECT_LT(worst_beta, 1.5e-5);   // 1.9e-6 rad of noise left: 8 sigma
  EXPECT_LT(worst_alpha, 1.5e-5);  // the noise and the cubic's error at 0.65 of a sample
  std::printf("known errors removed: worst input %.1e, alpha %.1e rad, beta %.1e rad\n",
              worst_input, worst_alpha, worst_beta);
  // Channels without a term are copied bit for bit.
  EXPECT_EQ(corrected.values("V"), measured.values("V"));
  EXPECT_EQ(corrected.values("h"), measured.values("h"));
}

TEST(Reconstruction, SensorErrorsAreTheInputBiasesThenTheInstrumentTerms) {
  const std::string dir = testing_files::TestDirectory("mlid_reconstruction_test");
  const Fit r = Reconstruct(dir, Measure(Flight(), Sensors(), 1));
  ASSERT_TRUE(r.s.converged()) << r.s.BriefReport();
  std::vector<std::string> order;
  for (const SensorError& e : r.errors) order.push_back(e.parameter);
  EXPECT_EQ(order,
            (std::vector<std::string>{"b_ax", "b_ay", "b_az", "b_p", "b_q", "b_r", "alpha.bias",
                                      "alpha.scale", "alpha.delay", "beta.bias", "beta.scale"}));
  EXPECT_EQ(Named(r.errors, "b_ax").kind, SensorError::Kind::kInputBias);
  EXPECT_EQ(Named(r.errors, "b_ax").sensor, "ax");
  EXPECT_EQ(Named(r.errors, "b_ax").unit, "m/s^2");
  EXPECT_EQ(Named(r.errors, "b_q").unit, "rad/s");
  EXPECT_EQ(Named(r.errors, "alpha.delay").kind, SensorError::Kind::kDelay);
  EXPECT_EQ(Named(r.errors, "alpha.delay").unit, "s");
  EXPECT_EQ(Named(r.errors, "beta.scale").kind, SensorError::Kind::kScale);
  EXPECT_EQ(Named(r.errors, "beta.scale").index, 2);
  const std::string report = SensorErrorReport(r.errors);
  EXPECT_NE(report.find("alpha"), std::string::npos) << report;
  EXPECT_NE(report.find("delay"), std::string::npos) << report;
  EXPECT_EQ(std::count(report.begin(), report.end(), '\n'), 13) << report;
  // An explicit bias mapping that names what the model lacks is refused by name.
  ReconstructionOptions wrong;
  wrong.input_bias_parameters["ax"] = "bias_of_ax";
  try {
    SensorErrors(r.s, r.c, wrong);
    ADD_FAILURE() << "no error for an unknown bias parameter";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("bias_of_ax"), std::string::npos) << e.what();
  }
}

// Noise-free: what the discretisation (RK4 at 50 Hz with linearly interpolated inputs, the
// cubic delay interpolant) leaves is far below the σ of the noisy runs.
TEST(Reconstruction, NoiseFreeFlightGivesTheSensorErrorsExactly) {
  const std::string dir = testing_files::TestDirectory("mlid_reconstruction_test");
  Sensors clean;
  clean.sigma_v = clean.sigma_angle = clean.sigma_attitude = clean.sigma_h = 0.0;
  // R must stay invertible: noise 1e-3 of the noisy runs'.
  clean.sigma_v = 2e-4;
  clean.sigma_angle = 2e-6;
  clean.sigma_attitude = 3e-6;
  clean.sigma_h = 1e-3;
  const Fit r = Reconstruct(dir, Measure(Flight(), clean, 2));
  ASSERT_TRUE(r.s.converged()) << r.s.BriefReport();
  const Fit noisy = Reconstruct(dir, Measure(Flight(), Sensors(), 2));
  ASSERT_TRUE(noisy.s.converged()) << noisy.s.BriefReport();
  double worst = 0.0;
  for (const auto& [name, truth] : Truth(clean)) {
    const SensorError& e = Named(r.errors, name);
    const double sigma = Named(noisy.errors, name).cramer_rao_sigma;
    EXPECT_LT(std::abs(e.value - truth), 0.1 * sigma)
        << name << ": " << e.value << " against " << truth << ", noisy sigma " << sigma;
    worst = std::max(worst, std::abs(e.value - truth) / sigma);
  }
  std::printf("noise-free: largest |estimate - truth| %.2g of the noisy run's sigma\n", worst);
}

// Seeded runs: every error within 4 σ of the truth, and the scatter of (estimate − truth)/σ,
// per term and over all of them, near 1 (Cramér-Rao consistent). 40 seeds (measured once):
// RMS 0.94 over 440 estimates, per term 0.74 (beta.bias) to 1.12 (alpha.scale).
TEST(Reconstruction, RecoversEverySensorErrorWithinItsCramerRaoSigma) {
  const std::string dir = testing_files::TestDirectory("mlid_reconstruction_test");
  const Sensors truth;
  const std::map<std::string, double> values = Truth(truth);
  std::map<std::string, Eigen::VectorXd> scatter;
  double worst = 0.0;
  for (unsigned seed = 100; seed < 120; ++seed) {
    const Fit r = Reconstruct(dir, Measure(Flight(), truth, seed));
    ASSERT_TRUE(r.s.converged()) << "seed " << seed << ": " << r.s.BriefReport();
    for (const auto& [name, value] : values) {
      const SensorError& e = Named(r.errors, name);
      ASSERT_TRUE(std::isfinite(e.cramer_rao_sigma)) << name;
      const double z = (e.value - value) / e.cramer_rao_sigma;
      EXPECT_LT(std::abs(z), 4.0) << "seed " << seed << " " << name << ": " << e.value
                                  << " against " << value << ", sigma " << e.cramer_rao_sigma;
      Eigen::VectorXd& v = scatter[name];
      v.conservativeResize(v.size() + 1);
      v[v.size() - 1] = z;
      worst = std::max(worst, std::abs(z));
    }
  }
  double sum_squares = 0.0;
  int count = 0;
  for (const auto& [name, z] : scatter) {
    const double rms = std::sqrt(z.squaredNorm() / z.size());
    std::printf("%-12s RMS of (estimate - truth)/sigma over %d seeds: %.3f\n", name.c_str(),
                static_cast<int>(z.size()), rms);
    EXPECT_GT(rms, 0.4) << name;
    EXPECT_LT(rms, 1.7) << name;
    sum_squares += z.squaredNorm();
    count += static_cast<int>(z.size());
  }
  const double rms = std::sqrt(sum_squares / count);
  std::printf("all: RMS %.3f over %d estimates, worst %.2f sigma\n", rms, count, worst);
  EXPECT_GT(rms, 0.8);
  EXPECT_LT(rms, 1.2);
}

// The corrected record, reconstructed again, has nothing significant left, and its
// corrected vane channels are the true angles within the noise.
TEST(Reconstruction, CorrectedRecordShowsNoSignificantSensorErrors) {
  const std::string dir = testing_files::TestDirectory("mlid_reconstruction_test");
  const Flight flight;
  const Fit r = Reconstruct(dir, Measure(flight, Sensors(), 21));
  ASSERT_TRUE(r.s.converged()) << r.s.BriefReport();
  const Record corrected = CorrectRecord(r.s, r.c, 0);
  ASSERT_EQ(corrected.num_samples(), kSamples);
  EXPECT_NE(corrected.metadata().at("corrected alpha").find("delay"), std::string::npos);
  EXPECT_EQ(corrected.metadata().count("corrected V"), 0u);  // no term: copied as is
  // The angle of attack, corrected, against the truth (away from the held end sample).
  double mean = 0.0, square = 0.0;
  for (int k = 0; k < kSamples - 1; ++k) {
    const double d = corrected.values("alpha")[k] - flight.alpha.Value(k * kSampleTime);
    mean += d;
    square += d * d;
  }
  mean /= kSamples - 1;
  const double rms = std::sqrt(square / (kSamples - 1));
  const double noise = Sensors().sigma_angle / (1.0 + Sensors().alpha_scale);
  EXPECT_LT(std::abs(mean), 4.0 * Named(r.errors, "alpha.bias").cramer_rao_sigma) << mean;
  // The shift by the delay interpolates the noise too: at 0.55 of a sample the cubic's
  // weights leave sqrt(sum w^2) = 0.80 of it.
  EXPECT_LT(rms, 1.1 * noise) << rms;
  EXPECT_GT(rms, 0.6 * noise) << rms;
  // The rate gyro, corrected: the truth exactly but for the estimate's error.
  double w[3];
  flight.Rates(0.5, w);
  EXPECT_NEAR(corrected.values("q")[25], w[1], 4.0 * Named(r.errors, "b_q").cramer_rao_sigma);

  const std::string again = dir + "/again";
  std::filesystem::create_directories(again);
  const Fit check = Reconstruct(again, corrected);
  ASSERT_TRUE(check.s.converged()) << check.s.BriefReport();
  double worst = 0.0;
  for (const SensorError& e : check.errors) {
    EXPECT_LT(std::abs(e.value), 3.5 * e.cramer_rao_sigma)
        << e.parameter << " = " << e.value << " +- " << e.cramer_rao_sigma
        << " left in the corrected record";
    worst = std::max(worst, std::abs(e.value) / e.cramer_rao_sigma);
  }
  std::printf(
      "corrected record: angle of attack error mean %.2g rad, RMS %.3g rad (noise %.3g); "
      "largest sensor error left %.2f sigma\n",
      mean, rms, noise, worst);
}

// Two records with one β-vane bias each (per_segment): each is found in its own segment
// and removed from its own record only; the shared terms are common to both.
TEST(Reconstruction, PerSegmentBiasesCorrectTheirOwnRecords) {
  const std::string dir = testing_files::TestDirectory("mlid_reconstruction_test");
  Sensors first, second;
  second.beta_bias = 0.02;
  WriteCsvRecord(Measure(Flight(), first, 41), dir + "/one.csv");
  WriteCsvRecord(Measure(Flight(), second, 42, 1500.0), dir + "/two.csv");
  std::string text = CaseText("one.csv");
  text.replace(text.find("beta = { bias = 0.0,"), std::string("beta = { bias = 0.0,").size(),
               "beta = { bias = { value = 0.0, per_segment = true },");
  const std::string record = text.substr(text.find("[[records]]"));
  std::string two = record;
  two.replace(two.find("one.csv"), 7, "two.csv");
  testing_files::WriteText(dir + "/case.toml", text + "\n" + two);
  const CaseDefinition c = LoadCaseFile(dir + "/case.toml");
  ASSERT_EQ(c.segments.size(), 2u);
  EstimationSummary s =
      EstimateOutputError(*c.estimation_model, c.parameters, c.segments, c.options);
  ASSERT_TRUE(s.converged()) << s.BriefReport();
  LabelUnits(c.model, &s);
  const std::vector<SensorError> errors = SensorErrors(s, c);
  const SensorError& b1 = Named(errors, "beta.bias[one.csv]");
  const SensorError& b2 = Named(errors, "beta.bias[two.csv]");
  EXPECT_EQ(b1.segment, 0);
  EXPECT_EQ(b2.segment, 1);
  EXPECT_EQ(b2.segment_name, "two.csv");
  EXPECT_LT(std::abs(b1.value - first.beta_bias), 4.0 * b1.cramer_rao_sigma) << b1.value;
  EXPECT_LT(std::abs(b2.value - second.beta_bias), 4.0 * b2.cramer_rao_sigma) << b2.value;
  const std::string report = SensorErrorReport(errors);
  EXPECT_NE(report.find("two.csv"), std::string::npos) << report;

  const std::vector<Record> corrected = CorrectRecords(s, c);
  ASSERT_EQ(corrected.size(), 2u);
  const double scale = Named(errors, "beta.scale").value;
  for (int k : {0, 700, 1500}) {
    EXPECT_NEAR(corrected[0].values("beta")[k],
                (c.records[0].records[0].values("beta")[k] - b1.value) / (1.0 + scale), 1e-15);
    EXPECT_NEAR(corrected[1].values("beta")[k],
                (c.records[1].records[0].values("beta")[k] - b2.value) / (1.0 + scale), 1e-15);
  }
  // Each record says which bias it lost: its own.
  EXPECT_NE(corrected[0].metadata().at("corrected beta"),
            corrected[1].metadata().at("corrected beta"));
}

// A record whose channel is not the one the case fed the model is refused by name.
TEST(Reconstruction, RefusesARecordChannelThatIsNotTheSegments) {
  const std::string dir = testing_files::TestDirectory("mlid_reconstruction_test");
  Fit r = Reconstruct(dir, Measure(Flight(), Sensors(), 3), false);
  ASSERT_TRUE(r.s.converged()) << r.s.BriefReport();
  r.c.segments[0].measurements(1, 10) += 0.1;  // as if alpha came from another channel
  try {
    CorrectRecord(r.s, r.c, 0);
    ADD_FAILURE() << "no error for a channel that does not hold the segment's samples";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("'alpha'"), std::string::npos) << e.what();
  }
  EXPECT_THROW(CorrectRecord(r.s, r.c, 1), InputError);
}

struct CliRun {
  int exit_code = -1;
  std::string out, err;
};

// Runs `mlid <arguments>` in `dir`, stdout through a pipe and stderr to a file.
CliRun Mlid(const std::string& arguments, const std::string& dir) {
  CliRun r;
  const std::string command = "cd '" + dir + "' && exec '" + std::string(MLID_CLI_PATH) + "' " +
                              arguments + " 2>stderr.txt";
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) {
    ADD_FAILURE() << "popen failed: " << command;
    return r;
  }
  char buffer[4096];
  size_t n;
  while ((n = fread(buffer, 1, sizeof(buffer), pipe)) > 0) r.out.append(buffer, n);
  const int status = pclose(pipe);
  if (WIFEXITED(status)) r.exit_code = WEXITSTATUS(status);
  std::ifstream err(dir + "/stderr.txt");
  std::ostringstream text;
  text << err.rdbuf();
  r.err = text.str();
  return r;
}

// `mlid reconstruct` on a generated case: exit 0, the report, the result JSON with the
// instrument terms flagged, and a corrected CSV that ReadCsvRecord reads back.
TEST(ReconstructionCli, WritesTheResultAndTheCorrectedRecord) {
  const std::string dir = testing_files::TestDirectory("mlid_reconstruction_test");
  WriteCsvRecord(Measure(Flight(), Sensors(), 31), dir + "/flight.csv");
  testing_files::WriteText(dir + "/case.toml", CaseText("flight.csv"));
  const CliRun run = Mlid("reconstruct case.toml --out result.json --record corrected.csv", dir);
  EXPECT_EQ(run.exit_code, 0) << run.out << run.err;
  EXPECT_NE(run.out.find("sensor errors"), std::string::npos) << run.out;
  EXPECT_NE(run.out.find("corrected record written to corrected.csv"), std::string::npos)
      << run.out;

  std::ifstream in(dir + "/result.json");
  ASSERT_TRUE(in);
  const nlohmann::json result = nlohmann::json::parse(in);
  int instruments = 0;
  for (const auto& p : result.at("parameters")) {
    if (p.value("instrument", false)) ++instruments;
  }
  EXPECT_EQ(instruments, 5) << result.at("parameters").dump(1);

  const Record corrected = ReadCsvRecord(dir + "/corrected.csv");
  ASSERT_EQ(corrected.num_samples(), kSamples);
  for (const char* name :
       {"ax", "ay", "az", "p", "q", "r", "V", "alpha", "beta", "phi", "theta", "psi", "h"}) {
    EXPECT_TRUE(corrected.HasChannel(name)) << name;
  }
  EXPECT_EQ(corrected.channel("alpha").si_unit, "rad");
  EXPECT_NE(corrected.metadata().at("corrected az").find("bias"), std::string::npos);
  // The accelerometer channel lost its bias (0.12 m/s^2) to within a few of its σ.
  const Record raw = ReadCsvRecord(dir + "/flight.csv");
  EXPECT_NEAR(raw.values("az")[100] - corrected.values("az")[100], Sensors().b_az, 0.01);

  // -q prints nothing.
  const CliRun quiet = Mlid("reconstruct -q case.toml", dir);
  EXPECT_EQ(quiet.exit_code, 0) << quiet.err;
  EXPECT_TRUE(quiet.out.empty()) << quiet.out;
}

// Not converged: exit 3, the result written, no corrected record. A filter-error case is
// refused (exit 1) before anything runs.
TEST(ReconstructionCli, WritesNoCorrectedRecordFromAnEstimateThatDidNotConverge) {
  const std::string dir = testing_files::TestDirectory("mlid_reconstruction_test");
  WriteCsvRecord(Measure(Flight(), Sensors(), 32), dir + "/flight.csv");
  std::string text = CaseText("flight.csv");
  testing_files::WriteText(dir + "/short.toml", text.replace(text.find("\n\n[instruments]"), 0,
                                                             "\n\n[options]\nmax_iterations = 1"));
  const CliRun run = Mlid("reconstruct short.toml --out result.json --record corrected.csv", dir);
  EXPECT_EQ(run.exit_code, 3) << run.out << run.err;
  EXPECT_TRUE(std::filesystem::exists(dir + "/result.json"));
  EXPECT_FALSE(std::filesystem::exists(dir + "/corrected.csv"));
  EXPECT_NE(run.err.find("no corrected record written"), std::string::npos) << run.err;

  std::string filter = CaseText("flight.csv", false);
  filter.replace(filter.find("\n\n[instruments]"), 0,
                 "\nmethod = \"filter-error\"\n\n[options]\nfilter = \"extended\"");
  testing_files::WriteText(dir + "/filter.toml", filter);
  const CliRun refused = Mlid("reconstruct filter.toml", dir);
  EXPECT_EQ(refused.exit_code, 1) << refused.out << refused.err;
  EXPECT_NE(refused.err.find("the reconstruction runs output error"), std::string::npos)
      << refused.err;
}

}  // namespace
}  // namespace mlid
