// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/trim.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <sstream>

#include "mlid/aircraft/atmosphere.h"
#include "mlid/error.h"

namespace mlid::aircraft {
namespace {

bool Fail(std::string* error, const std::string& message) {
  if (error != nullptr) *error = message;
  return false;
}

Eigen::Matrix3d BodyFromNed(double phi, double theta, double psi) {
  const double cf = std::cos(phi), sf = std::sin(phi), ct = std::cos(theta), st = std::sin(theta),
               cp = std::cos(psi), sp = std::sin(psi);
  Eigen::Matrix3d c;
  c << ct * cp, ct * sp, -st, sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct,
      cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct;
  return c;
}

// The trim problem: unknowns z ↦ full state and inputs ↦ residuals.
class TrimProblem {
 public:
  TrimProblem(const AircraftModel& model, const TrimTarget& target, const TrimOptions& options)
      : model_(model),
        target_(target),
        evaluator_(model.NewEvaluator()),
        parameters_(model.nominal_parameters()),
        base_inputs_(Eigen::VectorXd::Zero(model.num_inputs())) {
    const std::vector<std::string>& inputs = model.signature().inputs;
    for (const auto& [name, value] : target.fixed_inputs) {
      const int i = IndexOf(inputs, name);
      if (i < 0 || i == model.throttle_input()) {
        std::string known;
        for (int k = 0; k < model.throttle_input(); ++k) known += (k ? ", " : "") + inputs[k];
        throw InputError("trim: fixed input '" + name +
                         "' is not an aerodynamic input of the model (inputs: " + known + ")");
      }
      if (!std::isfinite(value)) {
        throw InputError("trim: fixed input '" + name + "' is not finite");
      }
      base_inputs_[i] = value;
      fixed_.push_back(i);
    }
    auto control = [&](const std::string& name) {
      if (name.empty()) return -1;
      const int i = IndexOf(inputs, name);
      if (i < 0 || i >= model.throttle_input()) return -1;
      if (std::find(fixed_.begin(), fixed_.end(), i) != fixed_.end()) return -1;
      return i;
    };
    controls_ = {control(options.elevator), control(options.aileron), control(options.rudder)};
    control_names_ = {options.elevator, options.aileron, options.rudder};
  }

  // z = [α, φ, θ, controls present..., throttle, (Ω)].
  int num_unknowns() const {
    int n = 4;
    for (int c : controls_) n += c >= 0 ? 1 : 0;
    return n + (target_.manoeuvre == TrimManoeuvre::kTurn ? 1 : 0);
  }
  int num_residuals() const { return target_.manoeuvre == TrimManoeuvre::kTurn ? 8 : 7; }

  Eigen::VectorXd Start() const {
    Eigen::VectorXd z = Eigen::VectorXd::Zero(num_unknowns());
    const double g = model_.options().gravity_mps2;
    z[0] = 0.05;
    if (target_.manoeuvre == TrimManoeuvre::kTurn) {
      const double phi = std::acos(std::min(1.0, 1.0 / target_.load_factor));
      z[1] = phi;
      z[z.size() - 1] = g * std::tan(phi) / target_.airspeed_mps;
    }
    z[2] = z[0] + target_.flight_path_angle_rad;
    z[ThrottleIndex()] = 0.5;
    return z;
  }
  int ThrottleIndex() const {
    int n = 3;
    for (int c : controls_) n += c >= 0 ? 1 : 0;
    return n;
  }

  void Unpack(const Eigen::VectorXd& z, Eigen::VectorXd* x, Eigen::VectorXd* u,
              double* turn_rate) const {
    const double alpha = z[0], phi = z[1], theta = z[2];
    const double v_air_speed = target_.airspeed_mps, beta = target_.sideslip_rad;
    const Eigen::Vector3d v_air(v_air_speed * std::cos(alpha) * std::cos(beta),
                                v_air_speed * std::sin(beta),
                                v_air_speed * std::sin(alpha) * std::cos(beta));
    const Eigen::Vector3d v =
        v_air + BodyFromNed(phi, theta, target_.heading_rad) * model_.options().wind_ned_mps;
    *u = base_inputs_;
    int k = 3;
    for (int c : controls_) {
      if (c >= 0) (*u)[c] = z[k++];
    }
    const double throttle = z[k++];
    (*u)[model_.throttle_input()] = throttle;
    Eigen::Vector3d rates = Eigen::Vector3d::Zero();
    *turn_rate = 0.0;
    const double g = model_.options().gravity_mps2;
    if (target_.manoeuvre == TrimManoeuvre::kTurn) {
      const double omega = z[k];
      *turn_rate = omega;
      rates << -omega * std::sin(theta), omega * std::sin(phi) * std::cos(theta),
          omega * std::cos(phi) * std::cos(theta);
    } else if (target_.manoeuvre == TrimManoeuvre::kPullUp) {
      rates[1] = g * (target_.load_factor - std::cos(target_.flight_path_angle_rad)) / v_air_speed;
    }
    x->resize(AircraftModel::kNumFullStates);
    *x << v, rates, phi, theta, target_.heading_rad, 0.0, 0.0, target_.altitude_m,
        model_.CommandedThrust(throttle, target_.altitude_m);
  }

  bool Residual(const Eigen::VectorXd& z, Eigen::VectorXd* r) const {
    Eigen::VectorXd x, u;
    double turn_rate;
    Unpack(z, &x, &u, &turn_rate);
    Eigen::VectorXd xdot(model_.num_states());
    ModelPoint point;
    point.state = x.data();
    point.input = u.data();
    point.parameters = parameters_.data();
    if (!evaluator_->Dynamics(point, xdot.data(), ModelJacobians())) return false;
    r->resize(num_residuals());
    for (int i = 0; i < 6; ++i) (*r)[i] = xdot[i];
    const Eigen::Vector3d v = x.segment<3>(0);
    (*r)[6] = xdot[AircraftModel::kH] - v.norm() * std::sin(target_.flight_path_angle_rad);
    if (target_.manoeuvre == TrimManoeuvre::kTurn) {
      const double g = model_.options().gravity_mps2;
      const double phi = x[AircraftModel::kPhi], theta = x[AircraftModel::kTheta];
      // Specific force at the CG, body z: ẇ − g cos φ cos θ + (p v − q u).
      const double fz = xdot[AircraftModel::kW] - g * std::cos(phi) * std::cos(theta) +
                        (x[AircraftModel::kP] * x[AircraftModel::kV] -
                         x[AircraftModel::kQ] * x[AircraftModel::kU]);
      (*r)[7] = -fz / g - target_.load_factor;
    }
    return r->allFinite();
  }

  const std::vector<int>& controls() const { return controls_; }
  const std::vector<std::string>& control_names() const { return control_names_; }

 private:
  const AircraftModel& model_;
  const TrimTarget& target_;
  std::unique_ptr<ModelEvaluator> evaluator_;
  Eigen::VectorXd parameters_;
  Eigen::VectorXd base_inputs_;
  std::vector<int> fixed_;
  std::vector<int> controls_;
  std::vector<std::string> control_names_;
};

constexpr const char* kResidualNames[] = {"udot", "vdot", "wdot",  "pdot",
                                          "qdot", "rdot", "climb", "nz"};

}  // namespace

const char* ToString(TrimManoeuvre manoeuvre) {
  switch (manoeuvre) {
    case TrimManoeuvre::kStraight:
      return "straight";
    case TrimManoeuvre::kTurn:
      return "turn";
    case TrimManoeuvre::kPullUp:
      return "pull-up";
  }
  return "?";
}

const char* ToString(TrimStatus status) {
  switch (status) {
    case TrimStatus::kConverged:
      return "converged";
    case TrimStatus::kNoTrim:
      return "no trim";
    case TrimStatus::kFailed:
      return "failed";
  }
  return "?";
}

bool TrimTarget::IsValid(std::string* error) const {
  if (!(std::isfinite(airspeed_mps) && airspeed_mps > 0.0)) {
    return Fail(error,
                "trim target airspeed_mps must be positive, got " + std::to_string(airspeed_mps));
  }
  std::string message;
  if (!IsaAltitudeInRange(altitude_m, &message)) {
    return Fail(error, "trim target altitude_m: " + message);
  }
  if (!(std::abs(flight_path_angle_rad) < 0.5 * M_PI)) {
    return Fail(error, "trim target flight_path_angle_rad must lie in (-pi/2, pi/2)");
  }
  if (!(std::abs(sideslip_rad) < 0.5 * M_PI)) {
    return Fail(error, "trim target sideslip_rad must lie in (-pi/2, pi/2)");
  }
  if (!std::isfinite(heading_rad)) return Fail(error, "trim target heading_rad is not finite");
  if (manoeuvre == TrimManoeuvre::kTurn && !(load_factor > 1.0 && load_factor < 20.0)) {
    return Fail(error, "trim target load_factor of a turn must lie in (1, 20), got " +
                           std::to_string(load_factor));
  }
  if (manoeuvre == TrimManoeuvre::kPullUp && !(load_factor > -10.0 && load_factor < 20.0)) {
    return Fail(error, "trim target load_factor of a pull-up must lie in (-10, 20), got " +
                           std::to_string(load_factor));
  }
  return true;
}

bool TrimOptions::IsValid(std::string* error) const {
  if (!(max_iterations >= 1 && max_iterations <= 1000)) {
    return Fail(error, "trim max_iterations must lie in [1, 1000]");
  }
  if (!(residual_tolerance > 0.0 && residual_tolerance <= 1e-3)) {
    return Fail(error, "trim residual_tolerance must lie in (0, 1e-3]");
  }
  if (!(max_surface_rad > 0.0 && max_surface_rad <= 0.5 * M_PI)) {
    return Fail(error, "trim max_surface_rad must lie in (0, pi/2]");
  }
  if (!(max_alpha_rad > 0.0 && max_alpha_rad < 0.5 * M_PI)) {
    return Fail(error, "trim max_alpha_rad must lie in (0, pi/2)");
  }
  return true;
}

std::string TrimSummary::BriefReport() const {
  std::ostringstream out;
  out.precision(6);
  out << "trim " << ToString(status) << " after " << iterations << " iterations, residual "
      << residual_norm << ": alpha " << alpha_rad * 180.0 / M_PI << " deg, beta "
      << beta_rad * 180.0 / M_PI << " deg, phi " << phi_rad * 180.0 / M_PI << " deg, theta "
      << theta_rad * 180.0 / M_PI << " deg, throttle " << throttle;
  if (turn_rate_rad_s != 0.0) out << ", turn rate " << turn_rate_rad_s * 180.0 / M_PI << " deg/s";
  if (!message.empty()) out << " (" << message << ")";
  return out.str();
}

TrimSummary Trim(const AircraftModel& model, const TrimTarget& target, const TrimOptions& options) {
  std::string error;
  if (!target.IsValid(&error)) throw InputError(error);
  if (!options.IsValid(&error)) throw InputError(error);
  if (model.options().reduction != AircraftReduction::kFull) {
    throw InputError(std::string("trim needs the full aircraft model, not the ") +
                     ToString(model.options().reduction) + " reduction");
  }
  TrimProblem problem(model, target, options);
  const int n = problem.num_unknowns();
  const int m = problem.num_residuals();
  TrimSummary summary;
  Eigen::VectorXd z = problem.Start();
  Eigen::VectorXd r(m), r_trial(m);
  if (!problem.Residual(z, &r)) {
    summary.status = TrimStatus::kFailed;
    summary.message = "the model cannot be evaluated at the start point";
    return summary;
  }
  double lambda = 1e-3;
  Eigen::MatrixXd jacobian(m, n);
  int iteration = 0;
  for (; iteration < options.max_iterations && r.norm() > options.residual_tolerance; ++iteration) {
    bool ok = true;
    for (int j = 0; j < n && ok; ++j) {
      const double h = 1e-7 * std::max(std::abs(z[j]), 1.0);
      Eigen::VectorXd zp = z, zm = z, rp, rm;
      zp[j] += h;
      zm[j] -= h;
      ok = problem.Residual(zp, &rp) && problem.Residual(zm, &rm);
      if (ok) jacobian.col(j) = (rp - rm) / (2.0 * h);
    }
    if (!ok) {
      summary.status = TrimStatus::kFailed;
      summary.message = "the model cannot be evaluated next to the current trim estimate";
      break;
    }
    const Eigen::MatrixXd jtj = jacobian.transpose() * jacobian;
    const Eigen::VectorXd gradient = jacobian.transpose() * r;
    bool improved = false;
    while (lambda < 1e12) {
      Eigen::MatrixXd damped = jtj;
      damped.diagonal() += lambda * (jtj.diagonal().array() + 1e-12).matrix();
      Eigen::LDLT<Eigen::MatrixXd> ldlt(damped);
      if (ldlt.info() != Eigen::Success) {
        lambda *= 10.0;
        continue;
      }
      const Eigen::VectorXd step = ldlt.solve(-gradient);
      const Eigen::VectorXd z_trial = z + step;
      if (problem.Residual(z_trial, &r_trial) && r_trial.norm() < r.norm()) {
        z = z_trial;
        r = r_trial;
        lambda = std::max(lambda / 10.0, 1e-12);
        improved = true;
        break;
      }
      lambda *= 10.0;
    }
    if (!improved) break;  // no step reduces the residual: a local minimum above zero
  }
  summary.iterations = iteration;
  Eigen::VectorXd x, u;
  double turn_rate;
  problem.Unpack(z, &x, &u, &turn_rate);
  summary.state = x;
  summary.inputs = u;
  summary.alpha_rad = z[0];
  summary.beta_rad = target.sideslip_rad;
  summary.phi_rad = z[1];
  summary.theta_rad = z[2];
  summary.throttle = u[model.throttle_input()];
  summary.turn_rate_rad_s = turn_rate;
  summary.residual_norm = r.norm();
  for (int i = 0; i < m; ++i) summary.residuals.emplace_back(kResidualNames[i], r[i]);
  if (summary.status == TrimStatus::kFailed && !summary.message.empty()) return summary;
  if (summary.residual_norm > options.residual_tolerance) {
    int worst = 0;
    r.cwiseAbs().maxCoeff(&worst);
    std::ostringstream out;
    out << "no trim for " << ToString(target.manoeuvre) << " flight at " << target.airspeed_mps
        << " m/s, " << target.altitude_m << " m: the residual stays at " << summary.residual_norm
        << " (largest: " << kResidualNames[worst] << " = " << r[worst] << ") after " << iteration
        << " iterations";
    summary.status = TrimStatus::kNoTrim;
    summary.message = out.str();
    return summary;
  }
  std::ostringstream limit;
  if (summary.throttle < 0.0 || summary.throttle > 1.0) {
    limit << "throttle " << summary.throttle << " outside [0, 1]";
  } else if (std::abs(summary.alpha_rad) > options.max_alpha_rad) {
    limit << "alpha " << summary.alpha_rad << " rad beyond max_alpha_rad " << options.max_alpha_rad;
  } else {
    for (size_t c = 0; c < problem.controls().size(); ++c) {
      const int i = problem.controls()[c];
      if (i >= 0 && std::abs(u[i]) > options.max_surface_rad) {
        limit << problem.control_names()[c] << " " << u[i] << " rad beyond max_surface_rad "
              << options.max_surface_rad;
        break;
      }
    }
  }
  if (!limit.str().empty()) {
    summary.status = TrimStatus::kNoTrim;
    summary.message = "no trim within limits: " + limit.str();
    return summary;
  }
  summary.status = TrimStatus::kConverged;
  return summary;
}

LinearModel Linearize(const Model& model, const Eigen::VectorXd& state,
                      const Eigen::VectorXd& inputs, const Eigen::VectorXd& parameters) {
  const int nx = model.num_states(), nu = model.num_inputs(), ny = model.num_outputs();
  if (state.size() != nx || inputs.size() != nu || parameters.size() != model.num_parameters()) {
    throw InputError("linearize: sizes of state, inputs or parameters do not match the model");
  }
  LinearModel linear;
  linear.a.resize(nx, nx);
  linear.b.resize(nx, nu);
  linear.c.resize(ny, nx);
  linear.d.resize(ny, nu);
  linear.states = model.signature().states;
  linear.inputs = model.signature().inputs;
  linear.outputs = model.signature().outputs;
  std::unique_ptr<ModelEvaluator> evaluator = model.NewEvaluator();
  ModelPoint point;
  point.state = state.data();
  point.input = inputs.data();
  point.parameters = parameters.data();
  Eigen::VectorXd xdot(nx), y(ny);
  ModelJacobians f_jac, h_jac;
  f_jac.wrt_state = linear.a.data();
  f_jac.wrt_input = linear.b.data();
  h_jac.wrt_state = linear.c.data();
  h_jac.wrt_input = linear.d.data();
  if (!evaluator->Dynamics(point, xdot.data(), f_jac) ||
      !evaluator->Outputs(point, y.data(), h_jac)) {
    throw InputError("linearize: the model cannot be evaluated at the given point");
  }
  return linear;
}

FlightMode MakeMode(std::complex<double> eigenvalue) {
  FlightMode mode;
  mode.eigenvalue = std::complex<double>(eigenvalue.real(), std::abs(eigenvalue.imag()));
  mode.natural_frequency_rad_s = std::abs(eigenvalue);
  mode.damping_ratio =
      mode.natural_frequency_rad_s > 0.0 ? -eigenvalue.real() / mode.natural_frequency_rad_s : 0.0;
  mode.time_constant_s =
      (eigenvalue.imag() == 0.0 && eigenvalue.real() != 0.0) ? -1.0 / eigenvalue.real() : 0.0;
  return mode;
}

ModalSummary AnalyzeModes(const LinearModel& linear) {
  ModalSummary summary;
  if (linear.a.rows() != AircraftModel::kNumFullStates ||
      linear.a.cols() != AircraftModel::kNumFullStates) {
    summary.message = "modes need the 13-state A matrix of the full aircraft model";
    return summary;
  }
  const int lon[] = {AircraftModel::kU, AircraftModel::kW, AircraftModel::kQ,
                     AircraftModel::kTheta};
  const int lat[] = {AircraftModel::kV, AircraftModel::kP, AircraftModel::kR, AircraftModel::kPhi};
  Eigen::Matrix4d a_lon, a_lat;
  double coupling = 0.0, largest = 0.0;
  for (int i = 0; i < 4; ++i) {
    for (int j = 0; j < 4; ++j) {
      a_lon(i, j) = linear.a(lon[i], lon[j]);
      a_lat(i, j) = linear.a(lat[i], lat[j]);
      largest = std::max({largest, std::abs(a_lon(i, j)), std::abs(a_lat(i, j))});
      coupling = std::max(
          {coupling, std::abs(linear.a(lon[i], lat[j])), std::abs(linear.a(lat[i], lon[j]))});
    }
  }
  summary.coupling = largest > 0.0 ? coupling / largest : 0.0;
  Eigen::EigenSolver<Eigen::Matrix4d> lon_solver(a_lon, false), lat_solver(a_lat, false);
  if (lon_solver.info() != Eigen::Success || lat_solver.info() != Eigen::Success) {
    summary.message = "the eigenvalue solver did not converge";
    return summary;
  }
  std::vector<std::complex<double>> lon_eig, lat_eig;
  for (int i = 0; i < 4; ++i) {
    lon_eig.push_back(lon_solver.eigenvalues()[i]);
    lat_eig.push_back(lat_solver.eigenvalues()[i]);
  }
  auto by_modulus = [](const std::complex<double>& a, const std::complex<double>& b) {
    return std::abs(a) < std::abs(b);
  };
  std::sort(lon_eig.begin(), lon_eig.end(), by_modulus);
  summary.phugoid = MakeMode(lon_eig[0]);
  summary.short_period = MakeMode(lon_eig[3]);
  std::vector<std::complex<double>> real_lat;
  bool have_dutch_roll = false;
  for (const std::complex<double>& e : lat_eig) {
    if (e.imag() != 0.0) {
      if (have_dutch_roll && std::abs(e - std::conj(summary.dutch_roll.eigenvalue)) > 1e-9 &&
          std::abs(e - summary.dutch_roll.eigenvalue) > 1e-9) {
        summary.message = "two complex lateral pairs (a coupled roll-spiral mode)";
        return summary;
      }
      summary.dutch_roll = MakeMode(e);
      have_dutch_roll = true;
    } else {
      real_lat.push_back(e);
    }
  }
  if (!have_dutch_roll || real_lat.size() != 2) {
    summary.message = "no complex lateral pair: the Dutch roll is overdamped";
    return summary;
  }
  std::sort(real_lat.begin(), real_lat.end(), by_modulus);
  summary.spiral = MakeMode(real_lat[0]);
  summary.roll = MakeMode(real_lat[1]);
  summary.ok = true;
  return summary;
}

std::string ModalSummary::Report() const {
  std::ostringstream out;
  out.precision(5);
  auto line = [&](const char* name, const FlightMode& m) {
    out << name << ": lambda = " << m.eigenvalue.real()
        << (m.eigenvalue.imag() >= 0 ? " + " : " - ") << std::abs(m.eigenvalue.imag()) << "i";
    if (m.oscillatory()) {
      out << ", omega_n = " << m.natural_frequency_rad_s << " rad/s, zeta = " << m.damping_ratio;
    } else {
      out << ", tau = " << m.time_constant_s << " s";
    }
    out << "\n";
  };
  if (!ok) out << "modes not classified: " << message << "\n";
  line("short period", short_period);
  line("phugoid", phugoid);
  line("roll", roll);
  line("spiral", spiral);
  line("Dutch roll", dutch_roll);
  out << "longitudinal/lateral coupling " << coupling << "\n";
  return out.str();
}

}  // namespace mlid::aircraft
