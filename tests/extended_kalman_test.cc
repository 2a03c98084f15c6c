// SPDX-License-Identifier: Apache-2.0
// Extended Kalman filter and RTS smoother: equal to kalman.h's linear filter and
// smoother on a linear model, a smoother that beats the filter on a nonlinear one, and
// clear statuses for bad covariances, model failures and divergence.
#include "mlid/extended_kalman.h"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <cmath>
#include <random>
#include <string>

#include "mlid/autodiff_model.h"
#include "mlid/error.h"
#include "mlid/kalman.h"
#include "reference_models.h"

namespace mlid {
namespace {

const double kAttasTruth[8] = {-8.98779e-3, -0.483362, 0.104198, 0.676322,
                               0.475234,    -4.92651,  -2.00573, -7.20806};

Segment AttasSegment(unsigned seed) {
  const int n = 300;
  const double dt = 0.04;
  Segment s;
  s.name = "attas-synthetic";
  s.sample_time_s = dt;
  s.time_s.resize(n);
  s.inputs.resize(1, n);
  s.measurements.resize(2, n);
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, 1.0);
  for (int k = 0; k < n; ++k) {
    const double t = k * dt;
    s.time_s[k] = t;
    s.inputs(0, k) = -0.06 + ((t >= 1.0 && t < 2.2) ? 0.02 : (t >= 2.2 && t < 3.0) ? -0.02 : 0.0);
    s.measurements(0, k) = 0.06 + 0.01 * std::sin(1.3 * t) + 2e-3 * noise(rng);
    s.measurements(1, k) = 0.02 * std::cos(2.1 * t) + 3e-3 * noise(rng);
  }
  s.initial_state = Eigen::Vector2d(0.06, 0.0);
  return s;
}

// RK4 with the input held over the step on ẋ = A x + g is x⁺ = P₄(A h) x + h P₃(A h) g.
void Rk4Polynomials(const Eigen::MatrixXd& a, double h, Eigen::MatrixXd* p4, Eigen::MatrixXd* p3) {
  const Eigen::MatrixXd m = a * h;
  const Eigen::MatrixXd i = Eigen::MatrixXd::Identity(a.rows(), a.cols());
  *p4 = i + m + m * m / 2.0 + m * m * m / 6.0 + m * m * m * m / 24.0;
  *p3 = h * (i + m / 2.0 + m * m / 6.0 + m * m * m / 24.0);
}

double MaxAbs(const Eigen::MatrixXd& m) { return m.cwiseAbs().maxCoeff(); }

TEST(ExtendedKalman, OptionsRejectNonsense) {
  ExtendedKalmanOptions o;
  std::string error;
  EXPECT_TRUE(o.IsValid(&error));
  o.divergence_ratio = 1.0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("divergence_ratio"), std::string::npos) << error;
  o = ExtendedKalmanOptions();
  o.divergence_samples = 0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("divergence_samples"), std::string::npos) << error;
  o = ExtendedKalmanOptions();
  o.integrator.substeps = 0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("integrator"), std::string::npos) << error;
}

// On the (affine) ATTAS short-period model the EKF is a linear Kalman filter on the
// discrete system (Φ, Γ) of the RK4 map; with the constant terms Z0, M0 carried as a
// second input of value 1, kalman.h's filter and smoother must give the same numbers.
TEST(ExtendedKalman, LinearModelEqualsKalmanFilterAndSmoother) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const Segment s = AttasSegment(5);
  const Eigen::VectorXd theta = Eigen::Map<const Eigen::VectorXd>(kAttasTruth, 8);
  Eigen::MatrixXd a(2, 2), b(2, 2);
  a << theta[1], 1.0 + theta[2], theta[5], theta[6];
  b << theta[3], theta[0], theta[7], theta[4];
  Eigen::MatrixXd f(2, 2);
  f << 0.01, 0.0, 0.004, 0.03;
  const Eigen::MatrixXd r = Eigen::Vector2d(4e-6, 9e-6).asDiagonal();
  Eigen::MatrixXd p0(2, 2);
  p0 << 1e-4, 2e-5, 2e-5, 4e-4;
  const Eigen::Vector2d x0(0.05, 0.01);

  for (auto discretization :
       {ProcessNoiseDiscretization::kFirstOrder, ProcessNoiseDiscretization::kVanLoan}) {
    ExtendedKalmanOptions o;
    o.integrator.input_interpolation = IntegratorOptions::InputInterpolation::kZeroOrderHold;
    o.process_noise_discretization = discretization;
    const ExtendedKalmanResult e = RunExtendedKalmanFilter(model, s, theta, f, r, x0, p0, o);
    ASSERT_TRUE(e.ok()) << e.message;
    ASSERT_TRUE(e.smoothed);

    Eigen::MatrixXd p4, p3;
    Rk4Polynomials(a, s.sample_time_s, &p4, &p3);
    const Eigen::MatrixXd q =
        discretization == ProcessNoiseDiscretization::kFirstOrder
            ? Eigen::MatrixXd(f * f.transpose() * s.sample_time_s)
            : DiscretizeLinearSystem(a, Eigen::MatrixXd(2, 0), f, s.sample_time_s).process_noise;
    const DiscreteLinearSystem system = DiscreteLinearSystem::Constant(
        p4, p3 * b, q, Eigen::MatrixXd::Identity(2, 2), Eigen::MatrixXd(), r, x0, p0);
    Eigen::MatrixXd u(2, s.num_samples());
    u.row(0) = s.inputs.row(0);
    u.row(1).setOnes();
    const KalmanFilterResult kf = RunKalmanFilter(system, s.measurements, u);
    ASSERT_TRUE(kf.ok()) << kf.message;
    const SmootherResult ks = RunRauchTungStriebelSmoother(system, kf);
    ASSERT_TRUE(ks.ok()) << ks.message;

    EXPECT_LT(MaxAbs(e.transitions[17] - p4), 1e-14);
    EXPECT_LT(MaxAbs(e.innovations - kf.innovations), 1e-13 * MaxAbs(kf.innovations));
    EXPECT_LT(MaxAbs(e.filtered_states - kf.filtered_means), 1e-13);
    EXPECT_LT(MaxAbs(e.smoothed_states - ks.means), 1e-13);
    EXPECT_NEAR(e.cost, kf.cost, 1e-10 * std::abs(kf.cost));
    EXPECT_NEAR(e.log_likelihood, kf.log_likelihood, 1e-10 * std::abs(kf.log_likelihood));
    EXPECT_NEAR(e.mean_normalised_innovation_squared, kf.mean_normalised_innovation_squared, 1e-10);
    double worst_p = 0.0, worst_b = 0.0, worst_ps = 0.0;
    for (int k = 0; k < s.num_samples(); ++k) {
      worst_p = std::max(worst_p, MaxAbs(e.filtered_covariances[k] - kf.filtered_covariances[k]) /
                                      MaxAbs(kf.filtered_covariances[k]));
      worst_b =
          std::max(worst_b, MaxAbs(e.innovation_covariances[k] - kf.innovation_covariances[k]) /
                                MaxAbs(kf.innovation_covariances[k]));
      worst_ps = std::max(worst_ps, MaxAbs(e.smoothed_covariances[k] - ks.covariances[k]) /
                                        MaxAbs(ks.covariances[k]));
      for (int i = 0; i < 2; ++i) {
        ASSERT_NEAR(e.normalised_innovations(i, k),
                    kf.innovations(i, k) / std::sqrt(kf.innovation_covariances[k](i, i)), 1e-9);
      }
    }
    EXPECT_LT(worst_p, 1e-11);
    EXPECT_LT(worst_b, 1e-11);
    EXPECT_LT(worst_ps, 1e-10);
    for (int i = 0; i < 2; ++i) {
      EXPECT_EQ(e.innovation_ratio_exceedances[i], kf.innovation_ratio_exceedances[i]);
    }
  }
}

// A damped pendulum observed through the horizontal position of its bob, simulated
// with process noise (Euler-Maruyama on fine sub-steps): the EKF tracks the state and
// the RTS smoother, using the measurements after each sample too, reduces the error.
struct Pendulum {
  static constexpr int kNumStates = 2, kNumInputs = 1, kNumOutputs = 1, kNumParameters = 2;
  static ModelSignature Signature() {
    ModelSignature s;
    s.states = {"phi", "omega"};
    s.inputs = {"torque"};
    s.outputs = {"x_bob"};
    s.parameters = {"g_over_l", "damping"};
    return s;
  }
  template <typename T>
  bool Dynamics(double, const T* x, const T* u, const T* p, const double*, T* xdot) const {
    using std::sin;
    xdot[0] = x[1];
    xdot[1] = -p[0] * sin(x[0]) - p[1] * x[1] + u[0];
    return true;
  }
  template <typename T>
  bool Outputs(double, const T* x, const T*, const T*, const double*, T* y) const {
    using std::sin;
    y[0] = sin(x[0]);
    return true;
  }
};

TEST(ExtendedKalman, SmootherReducesStateErrorOnNonlinearModel) {
  const AutoDiffModel<Pendulum> model(Pendulum::Signature());
  const Pendulum functor;
  const double theta[2] = {9.0, 0.3};
  const double f_true[2] = {0.0, 0.4};
  const double sigma_z = 0.05;
  const int n = 500, sub = 50;
  const double dt = 0.05, h = dt / sub;
  Segment s;
  s.name = "pendulum";
  s.sample_time_s = dt;
  s.time_s.resize(n);
  s.inputs.setZero(1, n);
  s.measurements.resize(1, n);
  Eigen::MatrixXd truth(2, n);
  std::mt19937 rng(42);
  std::normal_distribution<double> noise(0.0, 1.0);
  Eigen::Vector2d x(1.2, 0.0);
  for (int k = 0; k < n; ++k) {
    s.time_s[k] = k * dt;
    truth.col(k) = x;
    s.measurements(0, k) = std::sin(x[0]) + sigma_z * noise(rng);
    for (int j = 0; j < sub; ++j) {
      double xdot[2];
      const double u = 0.0;
      functor.Dynamics(0.0, x.data(), &u, theta, nullptr, xdot);
      for (int i = 0; i < 2; ++i) x[i] += h * xdot[i] + f_true[i] * std::sqrt(h) * noise(rng);
    }
  }
  s.initial_state = Eigen::Vector2d(1.0, 0.2);
  Eigen::MatrixXd f = Eigen::Vector2d(f_true[0], f_true[1]).asDiagonal();
  const Eigen::MatrixXd r = Eigen::MatrixXd::Constant(1, 1, sigma_z * sigma_z);
  const Eigen::MatrixXd p0 = Eigen::Vector2d(0.04, 0.04).asDiagonal();
  ExtendedKalmanOptions o;
  o.integrator.substeps = 2;
  const ExtendedKalmanResult e = RunExtendedKalmanFilter(
      model, s, Eigen::Map<const Eigen::VectorXd>(theta, 2), f, r, s.initial_state, p0, o);
  ASSERT_TRUE(e.ok()) << e.message;
  ASSERT_TRUE(e.smoothed);
  // Skip the first second (initial transient) in both figures.
  double filter_sq = 0.0, smoother_sq = 0.0, filter_nees = 0.0;
  int count = 0;
  for (int k = 20; k < n; ++k) {
    const Eigen::Vector2d ef = e.filtered_states.col(k) - truth.col(k);
    const Eigen::Vector2d es = e.smoothed_states.col(k) - truth.col(k);
    filter_sq += ef.squaredNorm();
    smoother_sq += es.squaredNorm();
    filter_nees += ef.dot(e.filtered_covariances[k].ldlt().solve(ef));
    ++count;
  }
  const double filter_rms = std::sqrt(filter_sq / count);
  const double smoother_rms = std::sqrt(smoother_sq / count);
  std::printf("RMS state error: filter %.4g, smoother %.4g; mean NEES %.3f; mean NIS %.3f\n",
              filter_rms, smoother_rms, filter_nees / count, e.mean_normalised_innovation_squared);
  EXPECT_LT(smoother_rms, 0.8 * filter_rms);
  // Consistency: NEES ≈ nx = 2 and NIS ≈ ny = 1 for a filter whose noise is the truth.
  EXPECT_GT(filter_nees / count, 1.0);
  EXPECT_LT(filter_nees / count, 3.5);
  EXPECT_GT(e.mean_normalised_innovation_squared, 0.7);
  EXPECT_LT(e.mean_normalised_innovation_squared, 1.4);
  // Smoothed covariances are never larger than filtered ones.
  for (int k = 0; k < n; ++k) {
    ASSERT_LE(e.smoothed_covariances[k].trace(), e.filtered_covariances[k].trace() * (1 + 1e-12));
  }
}

// The ATTAS model, but f cannot be evaluated from t = 1.6 s on.
struct FailsLate : testing::AttasShortPeriod {
  template <typename T>
  bool Dynamics(double t, const T* x, const T* u, const T* p, const double* c, T* xdot) const {
    if (t >= 1.6 - 1e-9) return false;
    return testing::AttasShortPeriod::Dynamics(t, x, u, p, c, xdot);
  }
};

TEST(ExtendedKalman, ReportsBadInputWithoutThrowing) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  Segment s = AttasSegment(9);
  const Eigen::VectorXd theta = Eigen::Map<const Eigen::VectorXd>(kAttasTruth, 8);
  const Eigen::MatrixXd f = Eigen::Vector2d(0.01, 0.03).asDiagonal();
  const Eigen::MatrixXd r = Eigen::Vector2d(4e-6, 9e-6).asDiagonal();
  const Eigen::MatrixXd p0 = Eigen::MatrixXd::Zero(2, 2);

  // Wrong sizes throw, naming the argument.
  try {
    RunExtendedKalmanFilter(model, s, theta, f, Eigen::MatrixXd::Identity(3, 3), s.initial_state,
                            p0);
    FAIL() << "no exception";
  } catch (const InputError& error) {
    EXPECT_NE(std::string(error.what()).find("measurement_noise R"), std::string::npos)
        << error.what();
  }
  // A negative-definite R is a status.
  Eigen::MatrixXd bad_r = r;
  bad_r(1, 1) = -1e-6;
  ExtendedKalmanResult e = RunExtendedKalmanFilter(model, s, theta, f, bad_r, s.initial_state, p0);
  EXPECT_EQ(e.status, ExtendedKalmanStatus::kInvalidCovariance);
  EXPECT_NE(e.message.find("measurement_noise R"), std::string::npos) << e.message;

  // A NaN measurement is bad input (CheckSegment), named before the filter starts.
  Segment nan_segment = s;
  nan_segment.measurements(1, 40) = std::nan("");
  EXPECT_THROW(RunExtendedKalmanFilter(model, nan_segment, theta, f, r, s.initial_state, p0),
               InputError);

  // A model that cannot be evaluated from t = 1.6 s on: a status naming the time.
  const AutoDiffModel<FailsLate> failing(FailsLate::Signature());
  e = RunExtendedKalmanFilter(failing, s, theta, f, r, s.initial_state, p0);
  EXPECT_EQ(e.status, ExtendedKalmanStatus::kModelFailure);
  EXPECT_EQ(e.failed_sample, 39);
  EXPECT_NE(e.message.find("t = 1.6 s"), std::string::npos) << e.message;
  EXPECT_TRUE(std::isnan(e.filtered_states(0, 45)));
  EXPECT_FALSE(e.smoothed);

  // A measurement channel that jumps far away and stays there: with tiny process noise
  // and R the filter cannot follow, and the divergence test names the channel.
  Segment jump = s;
  for (int k = 100; k < s.num_samples(); ++k) jump.measurements(1, k) += 5.0;
  e = RunExtendedKalmanFilter(model, jump, theta, 1e-6 * f, r, s.initial_state, p0);
  EXPECT_EQ(e.status, ExtendedKalmanStatus::kDiverged) << e.message;
  EXPECT_EQ(e.failed_channel, 1);
  EXPECT_EQ(e.failed_sample, 104);
  EXPECT_NE(e.message.find("channel 'q'"), std::string::npos) << e.message;
  EXPECT_FALSE(e.smoothed);
}

// ---- Deleted samples (Segment::output_used): not used in the update ----

// The ATTAS model with a third output (Za α + Zde δe).
struct AttasWithAz : testing::AttasShortPeriod {
  static constexpr int kNumOutputs = 3;
  static ModelSignature Signature() {
    ModelSignature s = testing::AttasShortPeriod::Signature();
    s.outputs.push_back("az");
    return s;
  }
  template <typename T>
  bool Outputs(double, const T* x, const T* u, const T* p, const double*, T* y) const {
    y[0] = x[0];
    y[1] = x[1];
    y[2] = p[1] * x[0] + p[3] * u[0];
    return true;
  }
};

struct DeletionSetup {
  Eigen::VectorXd theta = Eigen::Map<const Eigen::VectorXd>(kAttasTruth, 8);
  Eigen::MatrixXd f = Eigen::Vector2d(0.01, 0.03).asDiagonal();
  Eigen::MatrixXd p0 = Eigen::Vector2d(1e-4, 4e-4).asDiagonal();
  Eigen::Vector2d x0{0.05, 0.01};
};

TEST(ExtendedKalmanDeletion, AMaskOfOnesIsNoMask) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const DeletionSetup d;
  const Eigen::MatrixXd r = Eigen::Vector2d(4e-6, 9e-6).asDiagonal();
  const Segment s = AttasSegment(5);
  Segment ones = s;
  ones.output_used = Eigen::MatrixXd::Ones(2, s.num_samples());
  const ExtendedKalmanResult a = RunExtendedKalmanFilter(model, s, d.theta, d.f, r, d.x0, d.p0);
  const ExtendedKalmanResult b = RunExtendedKalmanFilter(model, ones, d.theta, d.f, r, d.x0, d.p0);
  ASSERT_TRUE(a.ok() && b.ok()) << a.message << b.message;
  EXPECT_EQ(a.cost, b.cost);
  EXPECT_EQ(a.log_likelihood, b.log_likelihood);
  EXPECT_TRUE(a.filtered_states == b.filtered_states);
  EXPECT_TRUE(a.smoothed_states == b.smoothed_states);
  EXPECT_TRUE(a.innovations == b.innovations);
}

// An output deleted at every sample is an output not measured: the filter and smoother
// of the three-output model equal those of the two-output one (a full R, whose az row
// and column the deletion replaces).
TEST(ExtendedKalmanDeletion, AnOutputDeletedThroughoutIsNotMeasured) {
  const AutoDiffModel<testing::AttasShortPeriod> two(testing::AttasShortPeriod::Signature());
  const AutoDiffModel<AttasWithAz> three(AttasWithAz::Signature());
  const DeletionSetup d;
  Eigen::MatrixXd r2(2, 2), r3(3, 3);
  r2 << 4e-6, 1e-6, 1e-6, 9e-6;
  r3 << 4e-6, 1e-6, 2e-6, 1e-6, 9e-6, 3e-6, 2e-6, 3e-6, 1e-5;
  const Segment s = AttasSegment(5);
  Segment s3 = s;
  s3.measurements.conservativeResize(3, Eigen::NoChange);
  s3.measurements.row(2).setZero();
  s3.output_used = Eigen::MatrixXd::Ones(3, s.num_samples());
  s3.output_used.row(2).setZero();
  const ExtendedKalmanResult a = RunExtendedKalmanFilter(two, s, d.theta, d.f, r2, d.x0, d.p0);
  const ExtendedKalmanResult b = RunExtendedKalmanFilter(three, s3, d.theta, d.f, r3, d.x0, d.p0);
  ASSERT_TRUE(a.ok() && b.ok()) << a.message << b.message;
  EXPECT_NEAR(b.cost, a.cost, 1e-12 * std::abs(a.cost));
  EXPECT_NEAR(b.log_likelihood, a.log_likelihood, 1e-12 * std::abs(a.log_likelihood));
  EXPECT_LT(MaxAbs(b.filtered_states - a.filtered_states), 1e-15);
  EXPECT_LT(MaxAbs(b.smoothed_states - a.smoothed_states), 1e-15);
  EXPECT_LT(MaxAbs(b.smoothed_covariances[100] - a.smoothed_covariances[100]), 1e-18);
  EXPECT_LT(MaxAbs(b.innovations.topRows(2) - a.innovations), 1e-15);
  EXPECT_TRUE(b.innovations.row(2).array().isNaN().all());
  EXPECT_EQ(b.innovation_ratio_exceedances[2], 0);
  EXPECT_LT(MaxAbs(b.gains[50].col(2)), 1e-300);
}

// q deleted from 4 s to 6 s: the update there is the scalar one of α (K = P⁻ cᵀ / b,
// b = c P⁻ cᵀ + R_αα), the covariance grows over the gap and the smoother bridges it.
TEST(ExtendedKalmanDeletion, AWindowIsBridgedWithThePresentOutputs) {
  const AutoDiffModel<testing::AttasShortPeriod> model(testing::AttasShortPeriod::Signature());
  const DeletionSetup d;
  const Eigen::MatrixXd r = Eigen::Vector2d(4e-6, 9e-6).asDiagonal();
  const Segment s = AttasSegment(5);
  Segment cut = s;
  cut.output_used = Eigen::MatrixXd::Ones(2, s.num_samples());
  int first = -1, last = -1;
  for (int k = 0; k < s.num_samples(); ++k) {
    if (s.time_s[k] < 4.0 || s.time_s[k] > 6.0) continue;
    cut.output_used(1, k) = 0.0;
    cut.measurements(1, k) = 0.0;
    if (first < 0) first = k;
    last = k;
  }
  const ExtendedKalmanResult a = RunExtendedKalmanFilter(model, s, d.theta, d.f, r, d.x0, d.p0);
  const ExtendedKalmanResult b = RunExtendedKalmanFilter(model, cut, d.theta, d.f, r, d.x0, d.p0);
  ASSERT_TRUE(a.ok() && b.ok()) << a.message << b.message;
  const int k = (first + last) / 2;
  const Eigen::MatrixXd& p = b.predicted_covariances[k];
  const Eigen::Vector2d c(1.0, 0.0);
  const double bk = c.dot(p * c) + r(0, 0);
  const Eigen::Vector2d gain = p * c / bk;
  EXPECT_LT(MaxAbs(b.gains[k].col(0) - gain), 1e-12 * MaxAbs(gain));
  EXPECT_EQ(MaxAbs(b.gains[k].col(1)), 0.0);
  EXPECT_NEAR(b.innovation_covariances[k](0, 0), bk, 1e-15);
  // q is not observed over the gap: its variance grows there, above the clean filter's.
  EXPECT_GT(b.filtered_covariances[last](1, 1), 2.0 * a.filtered_covariances[last](1, 1));
  EXPECT_GT(b.filtered_covariances[last](1, 1), b.filtered_covariances[first](1, 1));
  // Before the gap both filters are the same.
  EXPECT_LT(MaxAbs(b.filtered_states.leftCols(first) - a.filtered_states.leftCols(first)), 1e-15);
  // The smoother brings the gap's q variance down again (the data after it).
  EXPECT_LT(b.smoothed_covariances[last](1, 1), 0.5 * b.filtered_covariances[last](1, 1));
  // The log-likelihood counts the samples used.
  const int used = 2 * s.num_samples() - (last - first + 1);
  EXPECT_NEAR(b.log_likelihood, -b.cost - 0.5 * used * std::log(6.283185307179586), 1e-9);
}

}  // namespace
}  // namespace mlid
