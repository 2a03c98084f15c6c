// SPDX-License-Identifier: Apache-2.0
// State deletion (state_deletion.h, [[records]] freeze_states): exact Jacobians with a state
// frozen and not, an estimation in which the frozen state's measurement replaces it, and
// the case-file key with its errors.
#include "mlid/state_deletion.h"

#include <gtest/gtest.h>
#include <sys/stat.h>

#include <cmath>
#include <fstream>
#include <random>
#include <string>

#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "mlid/simulation.h"

namespace mlid {
namespace {

// Short period with a slow airspeed state that feeds the angle of attack a little.
const char* kModel = R"MODEL(
[model]
name = "short period with airspeed"
[parameters]
Za = -1.2
Zv = -0.02
Zde = -0.15
Ma = -5.0
Mq = -1.8
Mde = -7.0
Xv = -0.05
Xa = 3.0
[states]
alpha = { initial = 0.0, free = false }
q = { initial = 0.0, free = false }
V = { initial = 100.0, free = false }
[inputs]
de = { channel = "de" }
[dynamics]
alpha = "Za * alpha + q + Zde * de + Zv * (V - 100)"
q = "Ma * alpha + Mq * q + Mde * de"
V = "Xv * (V - 100) + Xa * alpha"
[outputs]
alpha = "alpha"
q = "q"
V = "V"
)MODEL";

TEST(FrozenStatesModel, JacobiansMoveTheFrozenStateToItsInputExactly) {
  const ModelDefinition def = ParseModelText(kModel, "m.toml");
  const FrozenStatesModel model(def.model, {"V"});
  const ModelSignature& sig = model.signature();
  ASSERT_EQ(sig.inputs.back(), "V_measured");
  ASSERT_EQ(sig.constants.back(), "freeze_V");
  auto evaluator = model.NewEvaluator();
  const int nx = 3, nu = 2, ny = 3, np = 8;
  evaluator->SetDimensions(nx, ny, np);
  const Eigen::VectorXd theta = def.parameters.values();
  for (const double flag : {0.0, 1.0}) {
    SCOPED_TRACE(flag);
    Eigen::Vector3d x(0.05, -0.02, 101.0);
    Eigen::Vector2d u(0.01, 103.0);  // de, V_measured
    Eigen::VectorXd c = Eigen::VectorXd::Constant(1, flag);
    const auto eval = [&](bool dynamics, const Eigen::VectorXd& xs, const Eigen::VectorXd& us) {
      ModelPoint p;
      p.state = xs.data();
      p.input = us.data();
      p.parameters = theta.data();
      p.constants = c.data();
      Eigen::VectorXd v(3);
      EXPECT_TRUE(dynamics ? evaluator->Dynamics(p, v.data(), ModelJacobians())
                           : evaluator->Outputs(p, v.data(), ModelJacobians()));
      return v;
    };
    for (const bool dynamics : {true, false}) {
      ModelPoint p;
      p.state = x.data();
      p.input = u.data();
      p.parameters = theta.data();
      p.constants = c.data();
      Eigen::VectorXd v(3);
      Eigen::MatrixXd jx(3, nx), ju(3, nu), jp(3, np);
      ModelJacobians jac{jx.data(), ju.data(), jp.data()};
      ASSERT_TRUE(dynamics ? evaluator->Dynamics(p, v.data(), jac)
                           : evaluator->Outputs(p, v.data(), jac));
      if (flag == 1.0) {
        // The measured V stands for the state: V' = 0, the output V is the measurement.
        EXPECT_EQ(v[2], dynamics ? 0.0 : 103.0);
      }
      for (int j = 0; j < nx; ++j) {
        Eigen::VectorXd a = x, b = x;
        a[j] += 1e-6;
        b[j] -= 1e-6;
        const Eigen::VectorXd fd = (eval(dynamics, a, u) - eval(dynamics, b, u)) / 2e-6;
        EXPECT_LT((jx.col(j) - fd).norm(), 1e-6) << "state " << j;
      }
      for (int j = 0; j < nu; ++j) {
        Eigen::VectorXd a = u, b = u;
        a[j] += 1e-6;
        b[j] -= 1e-6;
        const Eigen::VectorXd fd = (eval(dynamics, x, a) - eval(dynamics, x, b)) / 2e-6;
        EXPECT_LT((ju.col(j) - fd).norm(), 1e-6) << "input " << j;
      }
    }
  }
  EXPECT_THROW(FrozenStatesModel(def.model, {"W"}), InputError);
  EXPECT_THROW(FrozenStatesModel(def.model, {"V", "V"}), InputError);
}

// A short-period manoeuvre: freezing V to its noisy measurement leaves the short-period
// derivatives within 3 σ of the truth (the V equation's Xv, Xa no longer enter and are
// held), and the case file's freeze_states does the same through LoadCaseFile.
TEST(StateDeletion, AFrozenStateIsReplacedByItsMeasurementInTheFit) {
  const ModelDefinition def = ParseModelText(kModel, "m.toml");
  Segment s;
  s.name = "sp";
  s.sample_time_s = 0.02;
  const int n = 800;
  s.time_s = Eigen::VectorXd::LinSpaced(n, 0.0, 0.02 * (n - 1));
  s.inputs.resize(1, n);
  for (int k = 0; k < n; ++k) {
    const double t = s.time_s[k];
    s.inputs(0, k) = 0.03 * std::sin(2.0 * M_PI * 0.4 * t) + 0.02 * std::sin(2.0 * M_PI * 1.3 * t);
  }
  s.initial_state = def.initial_state;
  s.initial_state_free = {false, false, false};
  Simulator simulator(*def.model, IntegratorOptions());
  ASSERT_TRUE(simulator.Simulate(s, def.parameters.values(), s.initial_state, &s.measurements).ok);
  std::mt19937_64 rng(9);
  std::normal_distribution<double> noise(0.0, 1.0);
  const Eigen::Vector3d sigma(1e-3, 2e-3, 0.05);
  for (int k = 0; k < n; ++k) {
    for (int i = 0; i < 3; ++i) s.measurements(i, k) += sigma[i] * noise(rng);
  }
  // The case file, with the record written out.
  const std::string dir = ::testing::TempDir() + "state_deletion";
  mkdir(dir.c_str(), 0755);
  std::ofstream(dir + "/m.toml") << kModel;
  {
    std::ofstream csv(dir + "/r.csv");
    csv.precision(17);
    csv << "time,de,alpha,q,V\n";
    for (int k = 0; k < n; ++k) {
      csv << s.time_s[k] << "," << s.inputs(0, k) << "," << s.measurements(0, k) << ","
          << s.measurements(1, k) << "," << s.measurements(2, k) << "\n";
    }
  }
  const std::string text =
      "[case]\nmodel = \"m.toml\"\n[parameters]\nXv = { free = false }\nXa = { free = false }\n"
      "[[records]]\nfile = \"r.csv\"\nfreeze_states = [\"V\"]\n";
  const CaseDefinition c = ParseCaseText(text, dir + "/case.toml", dir);
  ASSERT_EQ(c.estimation_model->signature().inputs.back(), "V_measured");
  const EstimationSummary frozen =
      EstimateOutputError(*c.estimation_model, c.parameters, c.segments, c.options);
  ASSERT_TRUE(frozen.converged()) << frozen.message;
  const Eigen::VectorXd truth = def.parameters.values();
  for (int j = 0; j < 6; ++j) {
    const ParameterEstimate& e = frozen.parameters[j];
    SCOPED_TRACE(e.name);
    EXPECT_LT(std::abs(e.value - truth[j]), 3.0 * e.cramer_rao_sigma);
  }
  bool said = false;
  for (const std::string& w : frozen.warnings) {
    said = said || w.find("state 'V' frozen to its measurement") != std::string::npos;
  }
  EXPECT_TRUE(said);
  // The V output repeats its measurement: it leaves the fit, reported as a deletion.
  EXPECT_EQ(frozen.fit[2].num_samples, 0);
  ASSERT_EQ(frozen.deletions.size(), 1u);
  EXPECT_EQ(frozen.deletions[0].samples.reason, "frozen state");
  // Errors: a state the model lacks, with the nearest spelling.
  try {
    ParseCaseText(
        "[case]\nmodel = \"m.toml\"\n[[records]]\nfile = \"r.csv\"\nfreeze_states = "
        "[\"alphaa\"]\n",
        dir + "/case.toml", dir);
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("freeze_states: 'alphaa' is not a state of the model (did "
                                         "you mean 'alpha'?"),
              std::string::npos)
        << e.what();
  }
}

}  // namespace
}  // namespace mlid
