// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/rig.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "aircraft_test_sets.h"
#include "mlid/aircraft/aircraft_model.h"
#include "mlid/aircraft/atmosphere.h"
#include "mlid/aircraft/froude.h"
#include "mlid/aircraft/trim.h"
#include "mlid/error.h"
#include "mlid/output_error.h"
#include "mlid/simulation.h"

namespace mlid::aircraft {
namespace {

using testing::NavionFacts;
using testing::NavionSet;
using F = NavionFacts;

RigOptions FullScaleRig(const DerivativeSet& set) {
  RigOptions rig;
  rig.mass = *set.mass;
  rig.tunnel_speed_mps = F::kSpeedMps;
  rig.density_kg_m3 = F::Density();
  rig.joint_damping_nms_rad << 40.0, 120.0, 60.0;
  return rig;
}

// Simulates a model on a time axis with the given inputs (nu × N) from x0.
Eigen::MatrixXd Fly(const Model& model, const Eigen::VectorXd& theta, const Eigen::VectorXd& x0,
                    const Eigen::VectorXd& time, const Eigen::MatrixXd& inputs) {
  Segment segment;
  segment.name = "rig";
  segment.sample_time_s = time[1] - time[0];
  segment.time_s = time;
  segment.inputs = inputs;
  segment.measurements = Eigen::MatrixXd::Zero(model.num_outputs(), time.size());
  segment.initial_state = x0;
  Simulator simulator(model, IntegratorOptions());
  Eigen::MatrixXd y;
  const SimulationStatus status = simulator.Simulate(segment, theta, x0, &y);
  EXPECT_TRUE(status.ok) << status.message;
  return y;
}

Eigen::MatrixXd Doublets(const Eigen::VectorXd& time, double period_s) {
  Eigen::MatrixXd u = Eigen::MatrixXd::Zero(3, time.size());
  for (int k = 0; k < time.size(); ++k) {
    const double t = time[k];
    if (t >= 0.5 * period_s && t < period_s) u(0, k) = -0.03;
    if (t >= period_s && t < 1.5 * period_s) u(0, k) = 0.03;
    if (t >= 2.0 * period_s && t < 2.5 * period_s) u(1, k) = 0.04;
    if (t >= 2.5 * period_s && t < 3.0 * period_s) u(1, k) = -0.04;
    if (t >= 3.0 * period_s && t < 3.5 * period_s) u(2, k) = 0.03;
  }
  return u;
}

TEST(RigModel, AtFullScaleItIsTheAircraftModelsRotationalDynamics) {
  // Without α̇ and β̇ terms the aerodynamics of the rig and of the free aircraft see the
  // same state when the aircraft's velocity is the rig's relative wind.
  DerivativeSet set = NavionSet();
  for (CoefficientBuildup& c : set.coefficients) {
    std::vector<AeroTerm> kept;
    for (const AeroTerm& t : c.terms) {
      if (t.derivative != "Cmalphadot") kept.push_back(t);
    }
    c.terms = kept;
  }
  const auto aero = std::make_shared<DerivativeSetModel>(set);
  RigOptions rig_options = FullScaleRig(set);
  rig_options.joint_damping_nms_rad.setZero();
  AtmosphereSample<double> air;
  ASSERT_TRUE(IsaAtmosphere(0.0, &air));
  rig_options.speed_of_sound_mps = air.speed_of_sound_mps;
  const RigModel rig(aero, rig_options);
  AircraftModelOptions aircraft_options;
  aircraft_options.engine.max_thrust_n = 0.0;
  const AircraftModel aircraft(aero, aircraft_options);

  Eigen::VectorXd x_rig(6);
  x_rig << 0.2, -0.1, 0.3, 0.15, 0.07, -0.05;
  const double phi = x_rig[3], th = x_rig[4], psi = x_rig[5];
  const Eigen::Matrix3d c_nb = (Eigen::AngleAxisd(psi, Eigen::Vector3d::UnitZ()) *
                                Eigen::AngleAxisd(th, Eigen::Vector3d::UnitY()) *
                                Eigen::AngleAxisd(phi, Eigen::Vector3d::UnitX()))
                                   .toRotationMatrix();
  Eigen::VectorXd x_ac = Eigen::VectorXd::Zero(13);
  x_ac.head<3>() = c_nb.transpose() * Eigen::Vector3d(F::kSpeedMps, 0.0, 0.0);
  x_ac.segment<3>(3) = x_rig.head<3>();
  x_ac.segment<3>(6) = x_rig.tail<3>();
  Eigen::VectorXd u(3), u_ac(4);
  u << -0.02, 0.01, 0.015;
  u_ac << u, 0.0;
  auto rig_eval = rig.NewEvaluator();
  auto ac_eval = aircraft.NewEvaluator();
  const Eigen::VectorXd theta_rig = rig.nominal_parameters();
  const Eigen::VectorXd theta_ac = aircraft.nominal_parameters();
  Eigen::VectorXd xdot_rig(6), xdot_ac(13), y_rig(11), y_ac(16);
  ModelPoint p_rig{0.0, x_rig.data(), u.data(), theta_rig.data(), nullptr};
  ModelPoint p_ac{0.0, x_ac.data(), u_ac.data(), theta_ac.data(), nullptr};
  ASSERT_TRUE(rig_eval->Dynamics(p_rig, xdot_rig.data(), ModelJacobians()));
  ASSERT_TRUE(ac_eval->Dynamics(p_ac, xdot_ac.data(), ModelJacobians()));
  ASSERT_TRUE(rig_eval->Outputs(p_rig, y_rig.data(), ModelJacobians()));
  ASSERT_TRUE(ac_eval->Outputs(p_ac, y_ac.data(), ModelJacobians()));
  for (int i = 0; i < 6; ++i) {
    EXPECT_NEAR(xdot_rig[i], xdot_ac[3 + i], 1e-12 * (1.0 + std::abs(xdot_ac[3 + i]))) << i;
  }
  EXPECT_NEAR(y_rig[0], y_ac[1], 1e-14);  // α
  EXPECT_NEAR(y_rig[1], y_ac[2], 1e-14);  // β
}

TEST(RigModel, FroudeScaledRigReproducesTheFullScaleAttitudeDynamicsAtScaledTime) {
  const DerivativeSet full_set = NavionSet();
  FroudeScale scale;
  scale.length_ratio = 1.0 / 8.0;
  scale.density_ratio = 1.0;
  const DerivativeSet model_set = ScaleDerivativeSet(full_set, scale);
  const RigOptions full_options = FullScaleRig(full_set);
  RigOptions model_options = full_options;
  model_options.mass = ScaleMassProperties(*full_set.mass, scale);
  model_options.tunnel_speed_mps = full_options.tunnel_speed_mps * scale.speed_ratio();
  model_options.density_kg_m3 = full_options.density_kg_m3 * scale.density_ratio;
  // Joint friction is a moment per rate: σ λ⁴ / (1/√λ) = σ λ^4.5.
  model_options.joint_damping_nms_rad =
      full_options.joint_damping_nms_rad * scale.moment_ratio() / scale.rate_ratio();
  // The Mach number is not matched (Froude scaling keeps V²/(g l), not V/a); this set does
  // not read it.
  const RigModel full(std::make_shared<DerivativeSetModel>(full_set), full_options);
  const RigModel model(std::make_shared<DerivativeSetModel>(model_set), model_options);

  const int n = 801;
  const Eigen::VectorXd t_full = Eigen::VectorXd::LinSpaced(n, 0.0, 16.0);
  const Eigen::VectorXd t_model = t_full * scale.time_ratio();
  const Eigen::MatrixXd inputs = Doublets(t_full, 2.0);  // the same deflections, scaled time
  Eigen::VectorXd x0_full(6), x0_model(6);
  x0_full << 0.1, 0.05, -0.05, 0.1, 0.02, 0.0;
  x0_model << x0_full.head<3>() * scale.rate_ratio(), x0_full.tail<3>();
  const Eigen::MatrixXd y_full = Fly(full, full.nominal_parameters(), x0_full, t_full, inputs);
  const Eigen::MatrixXd y_model = Fly(model, model.nominal_parameters(), x0_model, t_model, inputs);
  double worst_angle = 0.0, worst_rate = 0.0;
  for (int k = 0; k < n; ++k) {
    for (int i : {0, 1, 5, 6, 7}) {  // α β φ θ ψ: the same at scaled time
      worst_angle = std::max(worst_angle, std::abs(y_model(i, k) - y_full(i, k)));
    }
    for (int i : {2, 3, 4}) {  // p q r scale as 1/√λ
      worst_rate =
          std::max(worst_rate, std::abs(y_model(i, k) / scale.rate_ratio() - y_full(i, k)));
    }
  }
  EXPECT_LT(worst_angle, 1e-11);
  EXPECT_LT(worst_rate, 1e-10);
  // And it moved: the comparison is not between two resting rigs.
  EXPECT_GT(y_full.row(5).cwiseAbs().maxCoeff(), 0.05);
  EXPECT_GT(y_full.row(6).cwiseAbs().maxCoeff(), 0.02);
  std::cout << "scaled rig vs full scale: angles " << worst_angle << " rad, rates " << worst_rate
            << " rad/s\n";
}

TEST(RigModel, PitchModeIsTheClosedFormWeathercockWithFrictionAndNoPhugoid) {
  const DerivativeSet set = NavionSet();
  const RigOptions options = FullScaleRig(set);
  const RigModel rig(std::make_shared<DerivativeSetModel>(set), options);
  const LinearModel linear =
      Linearize(rig, Eigen::VectorXd::Zero(6), Eigen::VectorXd::Zero(3), rig.nominal_parameters());
  // θ̈ = (q̄ S c̄ / Iyy) [C_mα θ + (C_mq + C_mα̇) c̄/(2V) θ̇] − c_θ θ̇ / Iyy  (α = θ on the rig).
  const double qsc = F::Qbar() * F::kAreaM2 * F::kChordM;
  const double k = -qsc * -0.683 / F::kIyy;
  const double c = -(qsc * (-9.96 - 4.36) * F::kChordM / (2.0 * F::kSpeedMps) - 120.0) / F::kIyy;
  EXPECT_NEAR(linear.a(1, 4), -k, 1e-10 * k);
  EXPECT_NEAR(linear.a(1, 1), -c, 1e-10 * c);
  Eigen::Matrix2d pitch;
  pitch << linear.a(1, 1), linear.a(1, 4), linear.a(4, 1), linear.a(4, 4);
  const Eigen::Vector2cd e = Eigen::EigenSolver<Eigen::Matrix2d>(pitch).eigenvalues();
  const double omega_n = std::sqrt(k), zeta = c / (2.0 * omega_n);
  EXPECT_NEAR(std::abs(e[0]), omega_n, 1e-9 * omega_n);
  EXPECT_NEAR(-e[0].real() / std::abs(e[0]), zeta, 1e-9);
  // The full 6 × 6 spectrum: the pitch pair, the lateral modes, and the neutral heading of
  // a rig whose yaw restoring moment comes from C_nβ alone; nothing near the phugoid's 0.2
  // rad/s with light damping.
  const Eigen::VectorXcd all = Eigen::EigenSolver<Eigen::MatrixXd>(linear.a).eigenvalues();
  for (int i = 0; i < all.size(); ++i) {
    const bool lightly_damped_slow = std::abs(all[i].imag()) > 0.0 && std::abs(all[i]) < 0.5;
    EXPECT_FALSE(lightly_damped_slow) << all[i];
  }
}

TEST(RigModel, JacobiansMatchCentralDifferencesIncludingTheJointFriction) {
  const DerivativeSet set = NavionSet();
  RigOptions options = FullScaleRig(set);
  options.joint_friction_nm << 30.0, 50.0, 20.0;
  options.friction_smoothing_rad_s = 0.2;  // the rates below sit on the tanh's slope
  options.tunnel_speed_input = true;
  const RigModel rig(std::make_shared<DerivativeSetModel>(set), options);
  const std::vector<std::string>& names = rig.signature().parameters;
  ASSERT_GE(names.size(), 6u);
  for (int i = 0; i < 6; ++i) EXPECT_EQ(names[names.size() - 6 + i], kRigParameterNames[i]);
  EXPECT_EQ(rig.signature().inputs.back(), "V");
  EXPECT_EQ(rig.jacobian_method(), Model::JacobianMethod::kAutomatic);
  Eigen::VectorXd x(6), u(4);
  x << 0.3, -0.2, 0.25, 0.4, 0.2, -0.3;
  u << 0.02, -0.01, 0.03, F::kSpeedMps;
  const Eigen::VectorXd theta = rig.nominal_parameters();
  auto eval = rig.NewEvaluator();
  Eigen::MatrixXd a(6, 6), b(6, 4), e(6, theta.size());
  Eigen::VectorXd xdot(6);
  ModelPoint point{0.0, x.data(), u.data(), theta.data(), nullptr};
  ModelJacobians jac{a.data(), b.data(), e.data()};
  ASSERT_TRUE(eval->Dynamics(point, xdot.data(), jac));
  auto f = [&](const Eigen::VectorXd& xx, const Eigen::VectorXd& uu, const Eigen::VectorXd& tt) {
    Eigen::VectorXd out(6);
    ModelPoint p{0.0, xx.data(), uu.data(), tt.data(), nullptr};
    EXPECT_TRUE(eval->Dynamics(p, out.data(), ModelJacobians()));
    return out;
  };
  const double h = 1e-6;
  for (int j = 0; j < 6; ++j) {
    Eigen::VectorXd xp = x, xm = x;
    xp[j] += h;
    xm[j] -= h;
    const Eigen::VectorXd fd = (f(xp, u, theta) - f(xm, u, theta)) / (2 * h);
    EXPECT_LT((a.col(j) - fd).cwiseAbs().maxCoeff(), 1e-6 * (1.0 + fd.norm())) << "x" << j;
  }
  for (int j = 0; j < 4; ++j) {  // the controls and the tunnel speed
    Eigen::VectorXd up = u, um = u;
    up[j] += h;
    um[j] -= h;
    const Eigen::VectorXd fd = (f(x, up, theta) - f(x, um, theta)) / (2 * h);
    EXPECT_LT((b.col(j) - fd).cwiseAbs().maxCoeff(), 1e-6 * (1.0 + fd.norm())) << "u" << j;
  }
  for (int j = 0; j < theta.size(); ++j) {
    Eigen::VectorXd tp = theta, tm = theta;
    tp[j] += h;
    tm[j] -= h;
    const Eigen::VectorXd fd = (f(x, u, tp) - f(x, u, tm)) / (2 * h);
    EXPECT_LT((e.col(j) - fd).cwiseAbs().maxCoeff(), 1e-6 * (1.0 + fd.norm()))
        << rig.signature().parameters[j];
  }
  // The pitch joint's damping and Coulomb torque move q̇ (−θ̇ cos φ / Iyy-ish): not zero.
  EXPECT_NE(e(1, theta.size() - 5), 0.0);
  EXPECT_NE(e(1, theta.size() - 2), 0.0);
  EXPECT_NE(b(1, 3), 0.0);  // the tunnel speed changes the aerodynamic moment
}

TEST(RigModel, CoulombFrictionIsTheSlidingTorqueAboutEachJointAxis) {
  // Away from a rate reversal (|ε̇| ≫ w) the smoothed Coulomb term is ∓T_j e_j exactly:
  // ω̇ changes by I⁻¹ (−T_j sign(ε̇_j) e_j).
  const DerivativeSet set = NavionSet();
  RigOptions plain = FullScaleRig(set);
  RigOptions dry = plain;
  dry.joint_friction_nm << 30.0, 50.0, 20.0;
  const RigModel a(std::make_shared<DerivativeSetModel>(set), plain);
  const RigModel b(std::make_shared<DerivativeSetModel>(set), dry);
  Eigen::VectorXd x(6), u = Eigen::VectorXd::Zero(3);
  x << 0.3, -0.2, 0.25, 0.4, 0.2, -0.3;
  const double phi = x[3], th = x[4];
  const double phi_dot = x[0] + (x[1] * std::sin(phi) + x[2] * std::cos(phi)) * std::tan(th);
  const double theta_dot = x[1] * std::cos(phi) - x[2] * std::sin(phi);
  const double psi_dot = (x[1] * std::sin(phi) + x[2] * std::cos(phi)) / std::cos(th);
  const Eigen::Vector3d e_phi(1.0, 0.0, 0.0), e_theta(0.0, std::cos(phi), -std::sin(phi)),
      e_psi(-std::sin(th), std::sin(phi) * std::cos(th), std::cos(phi) * std::cos(th));
  const double w = dry.friction_smoothing_rad_s;
  const Eigen::Vector3d moment = -30.0 * std::tanh(phi_dot / w) * e_phi -
                                 50.0 * std::tanh(theta_dot / w) * e_theta -
                                 20.0 * std::tanh(psi_dot / w) * e_psi;
  const MassProperties& m = *set.mass;
  Eigen::Matrix3d inertia;
  inertia << m.ixx_kgm2, 0.0, -m.ixz_kgm2, 0.0, m.iyy_kgm2, 0.0, -m.ixz_kgm2, 0.0, m.izz_kgm2;
  const Eigen::Vector3d expected = inertia.inverse() * moment;
  Eigen::VectorXd xa(6), xb(6);
  const Eigen::VectorXd ta = a.nominal_parameters(), tb = b.nominal_parameters();
  ModelPoint pa{0.0, x.data(), u.data(), ta.data(), nullptr};
  ModelPoint pb{0.0, x.data(), u.data(), tb.data(), nullptr};
  ASSERT_TRUE(a.NewEvaluator()->Dynamics(pa, xa.data(), ModelJacobians()));
  ASSERT_TRUE(b.NewEvaluator()->Dynamics(pb, xb.data(), ModelJacobians()));
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(xb[i] - xa[i], expected[i], 1e-12) << i;
    EXPECT_GT(std::abs(expected[i]), 1e-3) << i;
  }
  EXPECT_EQ(xb.tail<3>(), xa.tail<3>());  // friction is a torque: the kinematics do not see it
  EXPECT_NEAR(std::tanh(phi_dot / w), phi_dot > 0 ? 1.0 : -1.0, 1e-9);
}

TEST(RigModel, RefusesBadOptions) {
  const DerivativeSet set = NavionSet();
  RigOptions options = FullScaleRig(set);
  options.tunnel_speed_mps = 0.0;
  try {
    RigModel rig(std::make_shared<DerivativeSetModel>(set), options);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("tunnel_speed_mps"), std::string::npos) << e.what();
  }
  options = FullScaleRig(set);
  options.joint_damping_nms_rad[1] = -1.0;
  EXPECT_THROW(RigModel(std::make_shared<DerivativeSetModel>(set), options), InputError);
  options = FullScaleRig(set);
  options.joint_friction_nm[2] = -1.0;
  EXPECT_THROW(RigModel(std::make_shared<DerivativeSetModel>(set), options), InputError);
  options = FullScaleRig(set);
  options.friction_smoothing_rad_s = 0.0;
  try {
    RigModel rig(std::make_shared<DerivativeSetModel>(set), options);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("friction_smoothing_rad_s"), std::string::npos)
        << e.what();
  }
  // With the tunnel speed an input, a sample without flow cannot be evaluated.
  options = FullScaleRig(set);
  options.tunnel_speed_input = true;
  const RigModel rig(std::make_shared<DerivativeSetModel>(set), options);
  Eigen::VectorXd x = Eigen::VectorXd::Zero(6), u = Eigen::VectorXd::Zero(4), xdot(6);
  const Eigen::VectorXd theta = rig.nominal_parameters();
  ModelPoint point{0.0, x.data(), u.data(), theta.data(), nullptr};
  EXPECT_FALSE(rig.NewEvaluator()->Dynamics(point, xdot.data(), ModelJacobians()));
}

// The separation study (docs/aircraft-model.md §5, "Friction and aerodynamic damping"): the
// Navion as a 1:4 Froude-scaled model on the rig, its pitch and yaw joints with viscous and
// Coulomb friction, free decays from initial displacements in θ and ψ (4 s at 100 Hz, rates
// and attitudes measured with noise) at the given tunnel speeds.
struct SeparationStudy {
  FroudeScale scale{0.25, 1.0};
  DerivativeSet model_set;
  RigOptions options;
  std::shared_ptr<const Model> rig;  // p q r phi theta psi measured
  Eigen::VectorXd truth;
  ParameterSet parameters;  // start: the set's values, friction 0

  // Pitch friction ≈ 25 % of the aerodynamic damping at the middle speed, yaw ≈ 30 %.
  static constexpr double kDamping[3] = {0.0, 6.0, 2.0};  // N·m·s/rad
  static constexpr double kCoulomb[3] = {0.0, 1.0, 0.5};  // N·m

  SeparationStudy() {
    model_set = ScaleDerivativeSet(NavionSet(), scale);
    options.mass = *model_set.mass;
    options.tunnel_speed_mps = F::kSpeedMps * scale.speed_ratio();
    options.density_kg_m3 = F::Density();
    options.tunnel_speed_input = true;
    options.friction_smoothing_rad_s = 0.05;
    auto full =
        std::make_shared<RigModel>(std::make_shared<DerivativeSetModel>(model_set), options);
    rig = SelectOutputs(full, {2, 3, 4, 5, 6, 7});
    truth = full->nominal_parameters();
    const int na = full->num_aero_parameters();
    for (int j = 0; j < 3; ++j) {
      truth[na + j] = kDamping[j];
      truth[na + 3 + j] = kCoulomb[j];
    }
    const std::vector<std::string>& names = full->signature().parameters;
    for (size_t j = 0; j < names.size(); ++j) {
      Parameter p;
      p.name = names[j];
      p.value = j < static_cast<size_t>(na) ? truth[j] : 0.0;
      p.free = names[j] == "Cmalpha" || names[j] == "Cmq" || names[j] == "Cnbeta" ||
               names[j] == "Cnr" || names[j] == "rig_damping_pitch" ||
               names[j] == "rig_damping_yaw" || names[j] == "rig_friction_pitch" ||
               names[j] == "rig_friction_yaw";
      parameters.Add(p);
    }
  }

  std::vector<Segment> Records(const std::vector<double>& speeds, std::uint64_t seed) const {
    std::vector<Segment> out;
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> noise(0.0, 1.0);
    const double sigma[6] = {0.003, 0.003, 0.003, 0.001, 0.001, 0.001};
    const double displacement[2][2] = {{0.12, 0.15}, {-0.09, -0.2}};  // θ0, ψ0 [rad]
    for (double v : speeds) {
      for (const auto& d : displacement) {
        Segment s;
        s.name = "decay_" + std::to_string(static_cast<int>(v)) + "_" + std::to_string(out.size());
        s.sample_time_s = 0.01;
        s.time_s = Eigen::VectorXd::LinSpaced(401, 0.0, 4.0);
        s.inputs = Eigen::MatrixXd::Zero(4, 401);
        s.inputs.row(3).setConstant(v);
        s.initial_state = Eigen::VectorXd::Zero(6);
        s.initial_state[4] = d[0];
        s.initial_state[5] = d[1];
        s.measurements = Eigen::MatrixXd::Zero(6, 401);
        Simulator simulator(*rig, IntegratorOptions());
        Eigen::MatrixXd y;
        const SimulationStatus status = simulator.Simulate(s, truth, s.initial_state, &y);
        EXPECT_TRUE(status.ok) << status.message;
        for (int k = 0; k < y.cols(); ++k) {
          for (int i = 0; i < 6; ++i) y(i, k) += sigma[i] * noise(rng);
        }
        s.measurements = y;
        out.push_back(s);
      }
    }
    return out;
  }

  struct Fit {
    EstimationSummary summary;
    double Value(const std::string& name) const { return Find(name).value; }
    double Sigma(const std::string& name) const { return Find(name).cramer_rao_sigma; }
    const ParameterEstimate& Find(const std::string& name) const {
      for (const ParameterEstimate& e : summary.parameters) {
        if (e.name == name) return e;
      }
      ADD_FAILURE() << name;
      return summary.parameters.front();
    }
    double Correlation(const std::string& a, const std::string& b) const {
      const auto& l = summary.free_labels;
      const auto ia = std::find(l.begin(), l.end(), a) - l.begin();
      const auto ib = std::find(l.begin(), l.end(), b) - l.begin();
      if (ia >= static_cast<long>(l.size()) || ib >= static_cast<long>(l.size())) return NAN;
      return summary.correlation(ia, ib);
    }
  };

  Fit Estimate(const std::vector<Segment>& records, const ParameterSet& start) const {
    Fit f;
    f.summary = EstimateOutputError(*rig, start, records);
    return f;
  }
  double Truth(const std::string& name) const {
    return truth[IndexOf(rig->signature().parameters, name)];
  }
};

// Over 8 seeds, each of the eight estimates (the aerodynamic damping and stiffness of pitch
// and yaw, the viscous and Coulomb friction of both joints) must scatter about the truth as
// its Cramér-Rao σ says: within 2 σ in at least 85 % of the 64 cases, RMS of Δ/σ in [0.5,
// 1.5] per parameter. With one tunnel speed the correlation of c_j with its aerodynamic
// damping derivative is measured.
TEST(RigModel, DecaysAtThreeTunnelSpeedsSeparateJointFrictionFromAerodynamicDamping) {
  const SeparationStudy study;
  const std::vector<std::string> names = {"Cmalpha",
                                          "Cmq",
                                          "Cnbeta",
                                          "Cnr",
                                          "rig_damping_pitch",
                                          "rig_damping_yaw",
                                          "rig_friction_pitch",
                                          "rig_friction_yaw"};
  constexpr int kSeeds = 8;
  std::vector<double> sum_z2(names.size(), 0.0), sum_z(names.size(), 0.0);
  int within = 0;
  double rho_pitch = 0.0, rho_yaw = 0.0;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    const SeparationStudy::Fit fit =
        study.Estimate(study.Records({18.0, 26.8, 36.0}, 100 + seed), study.parameters);
    ASSERT_TRUE(fit.summary.converged()) << fit.summary.message;
    for (size_t i = 0; i < names.size(); ++i) {
      const double value = fit.Value(names[i]), sigma = fit.Sigma(names[i]);
      const double truth = study.Truth(names[i]), z = (value - truth) / sigma;
      ASSERT_TRUE(std::isfinite(z)) << names[i];
      if (seed == 1) {
        std::printf("three speeds, seed 101: %-18s %10.5f ± %8.5f  truth %9.5f  (%+.2f σ)\n",
                    names[i].c_str(), value, sigma, truth, z);
      }
      sum_z2[i] += z * z;
      sum_z[i] += z;
      within += std::abs(z) < 2.0;
    }
    rho_pitch = std::max(rho_pitch, std::abs(fit.Correlation("rig_damping_pitch", "Cmq")));
    rho_yaw = std::max(rho_yaw, std::abs(fit.Correlation("rig_damping_yaw", "Cnr")));
  }
  for (size_t i = 0; i < names.size(); ++i) {
    const double rms = std::sqrt(sum_z2[i] / kSeeds);
    std::printf("%-18s mean Δ/σ %+.2f, RMS Δ/σ %.2f over %d seeds\n", names[i].c_str(),
                sum_z[i] / kSeeds, rms, kSeeds);
    EXPECT_GT(rms, 0.5) << names[i];
    EXPECT_LT(rms, 1.5) << names[i];
  }
  std::printf("within 2 σ: %d of %zu; largest |correlation| c_pitch/Cmq %.3f, c_yaw/Cnr %.3f\n",
              within, kSeeds * names.size(), rho_pitch, rho_yaw);
  EXPECT_GE(within, static_cast<int>(0.85 * kSeeds * names.size()));

  // One tunnel speed, the same count of records: the aerodynamic damping ¼ρVSl²C and the
  // joint's c act as one number where the motion is about that joint alone.
  const SeparationStudy::Fit single =
      study.Estimate(study.Records({26.8, 26.8, 26.8}, 101), study.parameters);
  ASSERT_TRUE(single.summary.converged()) << single.summary.message;
  const SeparationStudy::Fit three =
      study.Estimate(study.Records({18.0, 26.8, 36.0}, 101), study.parameters);
  const double rho1_pitch = single.Correlation("rig_damping_pitch", "Cmq");
  const double rho1_yaw = single.Correlation("rig_damping_yaw", "Cnr");
  std::printf(
      "one speed: correlation c_pitch/Cmq %.4f, c_yaw/Cnr %.5f; σ(c_yaw) %.4g (three "
      "speeds %.4g), σ(Cnr) %.4g (%.4g), σ(c_pitch) %.4g (%.4g), σ(Cmq) %.4g (%.4g)\n",
      rho1_pitch, rho1_yaw, single.Sigma("rig_damping_yaw"), three.Sigma("rig_damping_yaw"),
      single.Sigma("Cnr"), three.Sigma("Cnr"), single.Sigma("rig_damping_pitch"),
      three.Sigma("rig_damping_pitch"), single.Sigma("Cmq"), three.Sigma("Cmq"));
  EXPECT_GT(std::abs(rho1_yaw), 0.99);
  EXPECT_GT(single.Sigma("rig_damping_yaw"), 3.0 * three.Sigma("rig_damping_yaw"));
}

// The Froude-scaled rig's results at full scale (docs/aircraft-model.md §5): the identified
// derivatives are non-dimensional and carry over unchanged (ScaleDerivativeSet with the
// inverse scale restores S, b, c̄, mass and inertia); the joint friction is the rig's, not
// the aircraft's: it is removed, not scaled. Left in the aerodynamic damping (friction held
// at zero), it would be carried to full scale as a false C_mq.
TEST(RigModel, FroudeScaledResultsMapBackToFullScaleWithTheFrictionRemoved) {
  const SeparationStudy study;
  const SeparationStudy::Fit fit =
      study.Estimate(study.Records({18.0, 26.8, 36.0}, 101), study.parameters);
  ASSERT_TRUE(fit.summary.converged()) << fit.summary.message;
  DerivativeSet identified = study.model_set;
  for (CoefficientBuildup& c : identified.coefficients) {
    for (AeroTerm& t : c.terms) {
      for (const ParameterEstimate& e : fit.summary.parameters) {
        if (e.name == t.derivative && e.free) {
          t.value = GriddedTable(e.value);
          t.sigma = GriddedTable(e.cramer_rao_sigma);
        }
      }
    }
  }
  const DerivativeSet full = ScaleDerivativeSet(identified, study.scale.Inverse());
  const DerivativeSet navion = NavionSet();
  EXPECT_NEAR(full.conventions.reference_area_m2, navion.conventions.reference_area_m2, 1e-12);
  EXPECT_NEAR(full.conventions.span_m, navion.conventions.span_m, 1e-12);
  EXPECT_NEAR(full.conventions.chord_m, navion.conventions.chord_m, 1e-12);
  EXPECT_NEAR(full.mass->iyy_kgm2, navion.mass->iyy_kgm2, 1e-9 * navion.mass->iyy_kgm2);
  auto value = [](const DerivativeSet& set, const std::string& name) {
    for (const CoefficientBuildup& c : set.coefficients) {
      for (const AeroTerm& t : c.terms) {
        if (t.derivative == name) return t.value.Evaluate({});
      }
    }
    ADD_FAILURE() << name;
    return std::nan("");
  };
  for (const char* name : {"Cmalpha", "Cmq", "Cnbeta", "Cnr"}) {
    EXPECT_EQ(value(full, name), fit.Value(name)) << name;  // non-dimensional: unchanged
    EXPECT_LT(std::abs(value(full, name) - value(navion, name)), 2.0 * fit.Sigma(name)) << name;
  }
  // The set has no friction terms: nothing of the joints reaches the full-scale aircraft.
  for (const CoefficientBuildup& c : full.coefficients) {
    for (const AeroTerm& t : c.terms) EXPECT_EQ(t.derivative.rfind("rig_", 0), std::string::npos);
  }

  // Friction held at zero, one tunnel speed: C_mq takes the joint's viscous friction,
  // ΔC_mq = −c_θ / (¼ ρ V S c̄²), as a false aerodynamic damping.
  ParameterSet lumped = study.parameters;
  for (const char* name :
       {"rig_damping_pitch", "rig_damping_yaw", "rig_friction_pitch", "rig_friction_yaw"}) {
    lumped[lumped.IndexOrThrow(name)].free = false;
  }
  const double v = 26.8;
  const SeparationStudy::Fit wrong = study.Estimate(study.Records({v, v, v}, 101), lumped);
  ASSERT_TRUE(wrong.summary.converged()) << wrong.summary.message;
  const AeroConventions& k = study.model_set.conventions;
  const double delta =
      -SeparationStudy::kDamping[1] /
      (0.25 * study.options.density_kg_m3 * v * k.reference_area_m2 * k.chord_m * k.chord_m);
  const double cmq_truth = value(navion, "Cmq");
  std::printf(
      "friction lumped into the aerodynamics at %.1f m/s: Cmq %.3f ± %.3f (truth %.3f, "
      "the viscous friction alone predicts %.3f); separated %.3f ± %.3f\n",
      v, wrong.Value("Cmq"), wrong.Sigma("Cmq"), cmq_truth, cmq_truth + delta, fit.Value("Cmq"),
      fit.Sigma("Cmq"));
  EXPECT_LT(wrong.Value("Cmq"), cmq_truth + 0.5 * delta);  // at least half the friction taken
  EXPECT_GT(std::abs(wrong.Value("Cmq") - cmq_truth), 10.0 * wrong.Sigma("Cmq"));
}

}  // namespace
}  // namespace mlid::aircraft
