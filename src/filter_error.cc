// SPDX-License-Identifier: Apache-2.0
#include "mlid/filter_error.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <complex>
#include <cstdio>
#include <limits>
#include <sstream>
#include <utility>

#include "mlid/error.h"
#include "mlid/kalman.h"
#include "mlid/statistics.h"

namespace mlid {

bool FilterErrorOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  std::string sub;
  if (!integrator.IsValid(&sub)) return fail(sub);
  if (EstimatesMeasurementNoise(filter) && !extended.IsValid(&sub)) return fail(sub);
  if (!(linearization_step > 0.0 && linearization_step <= 1.0)) {
    return fail("linearization_step must lie in (0, 1]");
  }
  if (linearization_state.size() == 0 && linearization_input.size() > 0) {
    return fail("linearization_input is given without linearization_state");
  }
  if (!linearization_state.allFinite() || !linearization_input.allFinite()) {
    return fail("linearization_state and linearization_input must be finite");
  }
  if (!(gain_derivative_step > 0.0 && gain_derivative_step <= 0.1)) {
    return fail("gain_derivative_step must lie in (0, 0.1]");
  }
  if (!(sensitivity_step > 0.0 && sensitivity_step <= 0.1)) {
    return fail("sensitivity_step must lie in (0, 0.1]");
  }
  if (max_iterations < 0 || max_iterations > 10000) {
    return fail("max_iterations must lie in [0, 10000]");
  }
  if (!(noise_determinant_tolerance >= 0.0 && noise_determinant_tolerance < 1.0)) {
    return fail("noise_determinant_tolerance must lie in [0, 1)");
  }
  if (max_step_halvings < 0 || max_step_halvings > 60) {
    return fail("max_step_halvings must lie in [0, 60]");
  }
  if (compensation_start_iteration < 0 || compensation_start_iteration > 10000) {
    return fail("compensation_start_iteration must lie in [0, 10000]");
  }
  if (!(rank_threshold > 0.0 && rank_threshold < 1.0)) {
    return fail("rank_threshold must lie in (0, 1)");
  }
  if (!(correlation_warning > 0.0 && correlation_warning < 1.0)) {
    return fail("correlation_warning must lie in (0, 1)");
  }
  if (fit_max_lag < 1 || fit_max_lag > 10000) return fail("fit_max_lag must lie in [1, 10000]");
  return true;
}

namespace {

// Writes the start values, bounds and labels of the free entries `free` of `set` into the
// variables from index v on; returns the index after them.
int PackVariables(const ParameterSet& set, const std::vector<int>& free, int v,
                  Eigen::VectorXd* start, Eigen::VectorXd* lower, Eigen::VectorXd* upper,
                  std::vector<std::string>* labels) {
  for (int j : free) {
    (*start)[v] = set[j].value;
    (*lower)[v] = set[j].lower;
    (*upper)[v] = set[j].upper;
    (*labels)[v++] = set[j].name;
  }
  return v;
}

// A chosen linearisation point must fit the model (FilterErrorOptions::linearization_state).
void CheckLinearizationPoint(const FilterErrorOptions& o, int nx, int nu) {
  if (o.linearization_state.size() == 0) return;
  if (o.linearization_state.size() != nx || o.linearization_input.size() != nu) {
    throw InputError("filter-error options: the linearisation point has " +
                     std::to_string(o.linearization_state.size()) + " states and " +
                     std::to_string(o.linearization_input.size()) + " inputs, the model " +
                     std::to_string(nx) + " and " + std::to_string(nu) +
                     " (linearization_state, linearization_input)");
  }
}

// Explicit Runge-Kutta tableaux as in simulation.cc (the prediction must be the
// same discrete map as the output-error simulation).
struct Tableau {
  int stages;
  double a[4][4];
  double b[4];
  double c[4];
};

const Tableau& TableauFor(IntegratorOptions::Method method) {
  static const Tableau kRk4 = {4,
                               {{0, 0, 0, 0}, {0.5, 0, 0, 0}, {0, 0.5, 0, 0}, {0, 0, 1, 0}},
                               {1.0 / 6, 1.0 / 3, 1.0 / 3, 1.0 / 6},
                               {0, 0.5, 0.5, 1}};
  static const Tableau kHeun = {2, {{0, 0, 0, 0}, {1, 0, 0, 0}, {0}, {0}}, {0.5, 0.5}, {0, 1}};
  static const Tableau kEuler = {1, {{0}}, {1}, {0}};
  switch (method) {
    case IntegratorOptions::Method::kHeun:
      return kHeun;
    case IntegratorOptions::Method::kEuler:
      return kEuler;
    case IntegratorOptions::Method::kRungeKutta4:
      break;
  }
  return kRk4;
}

// Stabilising solution of A P + P Aᵀ − P G P + Q = 0 (G = Cᵀ R⁻¹ C / Δt, Q = F Fᵀ) by
// Potter's method: P = U₂ U₁⁻¹ from the eigenvectors [U₁; U₂] of the Hamiltonian
// [Aᵀ −G; −Q −A] that belong to its n stable eigenvalues (Jategaonkar 2015, eqs.
// 5.15–5.17 use the mirrored form). For Q = 0 the answer is P = 0 (the output-error
// limit; stabilising when A is stable).
bool SolveFilterRiccati(const Eigen::MatrixXd& a, const Eigen::MatrixXd& g,
                        const Eigen::MatrixXd& q, Eigen::MatrixXd* p, std::string* message) {
  const int n = static_cast<int>(a.rows());
  if (q.cwiseAbs().maxCoeff() == 0.0) {
    p->setZero(n, n);
    return true;
  }
  Eigen::MatrixXd h(2 * n, 2 * n);
  h << a.transpose(), -g, -q, -a;
  Eigen::EigenSolver<Eigen::MatrixXd> eig(h, true);
  if (eig.info() != Eigen::Success) {
    *message = "the Hamiltonian eigenvalue problem of the Riccati equation did not converge";
    return false;
  }
  Eigen::MatrixXcd u(2 * n, n);
  int m = 0;
  for (int i = 0; i < 2 * n; ++i) {
    if (eig.eigenvalues()[i].real() < 0.0) {
      if (m == n) break;
      u.col(m++) = eig.eigenvectors().col(i);
    }
  }
  if (m != n) {
    *message = "the Riccati equation has no stabilising solution (the Hamiltonian has " +
               std::to_string(m) + " stable eigenvalues, " + std::to_string(n) + " needed)";
    return false;
  }
  const Eigen::MatrixXcd u1 = u.topRows(n), u2 = u.bottomRows(n);
  Eigen::PartialPivLU<Eigen::MatrixXcd> lu(u1.transpose());
  const Eigen::MatrixXcd pc = lu.solve(u2.transpose()).transpose();  // U₂ U₁⁻¹
  *p = pc.real();
  *p = 0.5 * (*p + p->transpose());
  // Newton (Kleinman) refinement, (A − P G) P⁺ + P⁺ (A − P G)ᵀ + Q + P G P = 0: the
  // eigenvector solution carries the eigensolver's error, and the gain derivatives
  // (and their check against differences) need P to working precision.
  auto residual = [&](const Eigen::MatrixXd& x) {
    return (a * x + x * a.transpose() - x * g * x + q).norm();
  };
  double res = residual(*p);
  for (int it = 0; it < 3 && p->allFinite(); ++it) {
    const LyapunovSolver lyapunov(LyapunovSolver::Kind::kContinuous, a - (*p) * g);
    const LyapunovSolution solved = lyapunov.Solve(q + (*p) * g * (*p));
    if (!solved.ok()) break;
    const Eigen::MatrixXd next = 0.5 * (solved.solution + solved.solution.transpose());
    const double next_res = residual(next);
    if (!(next_res < res)) break;
    *p = next;
    res = next_res;
  }
  if (!p->allFinite()) {
    *message = "the Riccati solution is not finite";
    return false;
  }
  return true;
}

}  // namespace

struct FilterErrorProblem::Impl {
  const Model& model;
  ParameterSet parameters, process_noise;
  std::vector<Segment> segments;
  FilterErrorOptions options;
  std::unique_ptr<ModelEvaluator> evaluator;
  int nx, nu, ny, np;
  std::vector<int> free_theta;  // indices into θ
  std::vector<int> free_f;      // indices into f
  int n = 0;
  Eigen::VectorXd start, lower, upper;
  std::vector<std::string> labels;
  Eigen::MatrixXd r;  // held innovation covariance
  // Scratch.
  Eigen::VectorXd theta, f;
  // The innovation sensitivities ((N · ny) × n per segment, 0.5 MB on HFB-320) are
  // recycled instead of reallocated: an evaluation without derivatives parks the
  // buffers it holds here, one with derivatives takes them back (docs/performance.md).
  std::vector<Eigen::MatrixXd> spare_sensitivities;
  Eigen::MatrixXd white;       // whitened sensitivities of one segment
  Eigen::VectorXd root_tiled;  // √(1/R_ii) repeated for every sample of a segment

  void ParkSensitivities(FilterErrorEvaluation* out) {
    if (out->innovation_sensitivities.empty()) return;
    if (spare_sensitivities.empty()) spare_sensitivities.swap(out->innovation_sensitivities);
    out->innovation_sensitivities.clear();
  }
  void TakeSensitivities(FilterErrorEvaluation* out) {
    if (out->innovation_sensitivities.empty()) {
      out->innovation_sensitivities.swap(spare_sensitivities);
    }
    out->innovation_sensitivities.resize(segments.size());
  }

  Impl(const Model& m, const ParameterSet& p, const ParameterSet& pn, std::vector<Segment> s,
       const FilterErrorOptions& o)
      : model(m),
        parameters(p),
        process_noise(pn),
        segments(std::move(s)),
        options(o),
        evaluator(m.NewEvaluator()),
        nx(m.num_states()),
        nu(m.num_inputs()),
        ny(m.num_outputs()),
        np(m.num_parameters()) {
    std::string error;
    if (!options.IsValid(&error)) throw InputError("filter-error options: " + error);
    parameters.CheckAgainst(m.signature().parameters);
    CheckLinearizationPoint(options, nx, m.num_inputs());
    if (IsFullProcessNoise(process_noise.size(), nx)) {
      throw InputError(
          "filter error: a full (lower-triangular) F needs filter = extended or "
          "discrete-steady-state; the steady-state filter of ml_fem2 compensates F for the "
          "change of R element by element (eq. 5.41), which is defined for a diagonal F");
    }
    if (process_noise.size() != nx) {
      throw InputError("filter error: " + std::to_string(process_noise.size()) +
                       " process-noise elements given, the model has " + std::to_string(nx) +
                       " states (one f_ii per state)");
    }
    if (segments.empty()) throw InputError("filter error: no segments given");
    for (const Segment& seg : segments) {
      CheckSegment(seg, m.signature());
      for (bool b : seg.initial_state_free) {
        if (b) {
          throw InputError("filter error: segment '" + seg.name +
                           "' has a free initial state; the filter-error estimator holds "
                           "initial states fixed");
        }
      }
      if (seg.num_samples() < 2) {
        throw InputError("filter error: segment '" + seg.name + "' has fewer than 2 samples");
      }
    }
    evaluator->SetDimensions(nx, ny, np);
    for (int j = 0; j < np; ++j) {
      if (parameters[j].free) free_theta.push_back(j);
    }
    for (int i = 0; i < nx; ++i) {
      if (process_noise[i].free) free_f.push_back(i);
    }
    n = static_cast<int>(free_theta.size() + free_f.size());
    start.resize(n);
    lower.resize(n);
    upper.resize(n);
    labels.resize(n);
    int v = PackVariables(parameters, free_theta, 0, &start, &lower, &upper, &labels);
    PackVariables(process_noise, free_f, v, &start, &lower, &upper, &labels);
    r = Eigen::MatrixXd::Identity(ny, ny);
    theta = parameters.values();
    f = process_noise.values();
  }

  void Unpack(const Eigen::VectorXd& p) {
    int v = 0;
    for (int j : free_theta) theta[j] = p[v++];
    for (int i : free_f) f[i] = p[v++];
  }

  // A = ∂f/∂x and C = ∂h/∂x at (x0, u0) of a segment for parameters th.
  bool Linearize(const Segment& seg, const Eigen::VectorXd& th, Eigen::MatrixXd* a,
                 Eigen::MatrixXd* c) {
    a->resize(nx, nx);
    c->resize(ny, nx);
    ModelPoint point;
    point.time_s = 0.0;
    point.parameters = th.data();
    point.constants = seg.constants.size() ? seg.constants.data() : nullptr;
    const bool chosen = options.linearization_state.size() > 0;
    Eigen::VectorXd u0 = chosen ? options.linearization_input : Eigen::VectorXd(seg.inputs.col(0));
    point.input = u0.data();
    Eigen::VectorXd x = chosen ? options.linearization_state : seg.initial_state;
    if (options.linearization == FilterErrorOptions::Linearization::kExact) {
      Eigen::VectorXd fx(nx), y(ny);
      point.state = x.data();
      ModelJacobians ja, jc;
      ja.wrt_state = a->data();
      jc.wrt_state = c->data();
      return evaluator->Dynamics(point, fx.data(), ja) && evaluator->Outputs(point, y.data(), jc);
    }
    const double d = options.linearization_step;
    Eigen::VectorXd fp(nx), fm(nx), yp(ny), ym(ny);
    for (int i = 0; i < nx; ++i) {
      Eigen::VectorXd xp = x, xm = x;
      xp[i] += d;
      xm[i] -= d;
      point.state = xp.data();
      if (!evaluator->Dynamics(point, fp.data(), {}) || !evaluator->Outputs(point, yp.data(), {})) {
        return false;
      }
      point.state = xm.data();
      if (!evaluator->Dynamics(point, fm.data(), {}) || !evaluator->Outputs(point, ym.data(), {})) {
        return false;
      }
      a->col(i) = (fp - fm) / (2.0 * d);
      c->col(i) = (yp - ym) / (2.0 * d);
    }
    return true;
  }

  // Steady-state gain of a segment at (th, fv) with the held R.
  bool Gain(const Segment& seg, const Eigen::VectorXd& th, const Eigen::VectorXd& fv,
            Eigen::MatrixXd* k, Eigen::MatrixXd* p, Eigen::MatrixXd* a, Eigen::MatrixXd* c,
            std::string* message) {
    if (!Linearize(seg, th, a, c)) {
      *message = "segment '" + seg.name + "': the model cannot be linearised at the first sample";
      return false;
    }
    const Eigen::VectorXd r_inverse = r.diagonal().cwiseInverse();
    const Eigen::MatrixXd g = c->transpose() * r_inverse.asDiagonal() * (*c) / seg.sample_time_s;
    const Eigen::VectorXd q_diagonal = fv.cwiseAbs2();
    const Eigen::MatrixXd q = q_diagonal.asDiagonal();
    if (!SolveFilterRiccati(*a, g, q, p, message)) {
      *message = "segment '" + seg.name + "': " + *message;
      return false;
    }
    *k = (*p) * c->transpose() * r_inverse.asDiagonal();
    return true;
  }

  // ∂K/∂p_v for every variable.
  bool GainDerivatives(const Segment& seg, const Eigen::MatrixXd& k, const Eigen::MatrixXd& p,
                       const Eigen::MatrixXd& a, const Eigen::MatrixXd& c,
                       std::vector<Eigen::MatrixXd>* dk, std::vector<Eigen::MatrixXd>* dc,
                       std::string* message) {
    dk->assign(n, Eigen::MatrixXd::Zero(nx, ny));
    dc->assign(n, Eigen::MatrixXd::Zero(ny, nx));
    const double step = options.gain_derivative_step;
    const int npf = static_cast<int>(free_theta.size());
    Eigen::MatrixXd kp, km, pp, pm, ap, am, cp, cm;
    if (options.gain_derivative == FilterErrorOptions::GainDerivative::kCentralDifference) {
      for (int v = 0; v < n; ++v) {
        Eigen::VectorXd th = theta, fv = f;
        double* x = v < npf ? &th[free_theta[v]] : &fv[free_f[v - npf]];
        const double x0 = *x, h = step * std::max(std::abs(x0), 1.0);
        *x = x0 + h;
        if (!Gain(seg, th, fv, &kp, &pp, &ap, &cp, message)) return false;
        *x = x0 - h;
        if (!Gain(seg, th, fv, &km, &pm, &am, &cm, message)) return false;
        (*dk)[v] = (kp - km) / (2.0 * h);
        (*dc)[v] = (cp - cm) / (2.0 * h);
      }
      return true;
    }
    // Differentiated Riccati equation: with A_cl = A − P G,
    //   A_cl dP + dP A_clᵀ + dA P + P dAᵀ − P dG P + dQ = 0,
    //   dK = dP Cᵀ R⁻¹ + P dCᵀ R⁻¹.
    const Eigen::VectorXd r_inverse = r.diagonal().cwiseInverse();
    const double dt = seg.sample_time_s;
    const Eigen::MatrixXd g = c.transpose() * r_inverse.asDiagonal() * c / dt;
    const Eigen::MatrixXd closed = a - p * g;
    const LyapunovSolver lyapunov(LyapunovSolver::Kind::kContinuous, closed);
    if (!lyapunov.factorised()) {
      *message = "segment '" + seg.name + "': " + lyapunov.factorisation_message();
      return false;
    }
    for (int v = 0; v < n; ++v) {
      Eigen::MatrixXd w;
      Eigen::MatrixXd dcv = Eigen::MatrixXd::Zero(ny, nx);
      if (v < npf) {
        Eigen::VectorXd th = theta;
        const int j = free_theta[v];
        const double h = step * std::max(std::abs(th[j]), 1.0);
        th[j] = theta[j] + h;
        if (!Linearize(seg, th, &ap, &cp)) {
          *message = "segment '" + seg.name + "': the model cannot be linearised";
          return false;
        }
        th[j] = theta[j] - h;
        if (!Linearize(seg, th, &am, &cm)) {
          *message = "segment '" + seg.name + "': the model cannot be linearised";
          return false;
        }
        const Eigen::MatrixXd da = (ap - am) / (2.0 * h);
        dcv = (cp - cm) / (2.0 * h);
        const Eigen::MatrixXd ct_ri_dc = c.transpose() * r_inverse.asDiagonal() * dcv / dt;
        const Eigen::MatrixXd dg = ct_ri_dc + ct_ri_dc.transpose();
        w = da * p + p * da.transpose() - p * dg * p;
      } else {
        const int i = free_f[v - npf];
        w = Eigen::MatrixXd::Zero(nx, nx);
        w(i, i) = 2.0 * f[i];
      }
      const LyapunovSolution solved = lyapunov.Solve(w);
      if (!solved.ok()) {
        *message = "segment '" + seg.name +
                   "': the gain-derivative Lyapunov equation failed: " + solved.message;
        return false;
      }
      const Eigen::MatrixXd dp = 0.5 * (solved.solution + solved.solution.transpose());
      (*dk)[v] = (dp * c.transpose() + p * dcv.transpose()) * r_inverse.asDiagonal();
      (*dc)[v] = dcv;
    }
    return true;
  }

  bool Evaluate(const Eigen::VectorXd& pv, bool derivatives, FilterErrorEvaluation* out,
                std::string* message, const std::vector<Eigen::MatrixXd>* gain_override) {
    if (!derivatives || gain_override ||
        options.sensitivities == FilterErrorOptions::Sensitivities::kExact) {
      return EvaluateExact(pv, derivatives, out, message, gain_override);
    }
    // Forward differences of whole filter runs (FVSysID's gradFG), gain recomputed.
    if (!EvaluateExact(pv, false, out, message, nullptr)) return false;
    const size_t ns_seg = segments.size();
    TakeSensitivities(out);
    out->gain_sensitivities.assign(ns_seg, std::vector<Eigen::MatrixXd>(n));
    out->kc_diagonal_gradient.resize(ns_seg);
    for (size_t s = 0; s < ns_seg; ++s) {
      out->innovation_sensitivities[s].resize(out->innovations[s].size(), n);
      out->kc_diagonal_gradient[s].resize(nx, n);
    }
    FilterErrorEvaluation perturbed;
    for (int v = 0; v < n; ++v) {
      Eigen::VectorXd pp = pv;
      const double delta =
          pv[v] == 0.0 ? options.sensitivity_step : options.sensitivity_step * pv[v];
      pp[v] += delta;
      if (!EvaluateExact(pp, false, &perturbed, message, nullptr)) return false;
      for (size_t s = 0; s < ns_seg; ++s) {
        const Eigen::MatrixXd d = (perturbed.innovations[s] - out->innovations[s]) / delta;
        out->innovation_sensitivities[s].col(v) =
            Eigen::Map<const Eigen::VectorXd>(d.data(), d.size());
        out->gain_sensitivities[s][v] = (perturbed.gains[s] - out->gains[s]) / delta;
        out->kc_diagonal_gradient[s].col(v) =
            (perturbed.kc_diagonal[s] - out->kc_diagonal[s]) / delta;
      }
    }
    Unpack(pv);
    const Eigen::VectorXd weight = r.diagonal().cwiseInverse();
    out->gradient.setZero(n);
    out->information.setZero(n, n);
    for (size_t s = 0; s < ns_seg; ++s) {
      const Eigen::MatrixXd& sens = out->innovation_sensitivities[s];
      const int count = static_cast<int>(out->innovations[s].cols());
      for (int i = 0; i < count; ++i) {
        const auto block = sens.middleRows(static_cast<Eigen::Index>(i) * ny, ny);
        out->gradient.noalias() +=
            block.transpose() * weight.asDiagonal() * out->innovations[s].col(i);
        out->information.noalias() += block.transpose() * weight.asDiagonal() * block;
      }
    }
    if (!out->gradient.allFinite() || !out->information.allFinite()) {
      *message = "the filter-error derivatives are not finite";
      return false;
    }
    return true;
  }

  bool EvaluateExact(const Eigen::VectorXd& pv, bool derivatives, FilterErrorEvaluation* out,
                     std::string* message, const std::vector<Eigen::MatrixXd>* gain_override) {
    Unpack(pv);
    const size_t ns_seg = segments.size();
    out->innovations.resize(ns_seg);
    out->predicted_outputs.resize(ns_seg);
    out->gains.resize(ns_seg);
    out->output_matrices.resize(ns_seg);
    out->kc_diagonal.resize(ns_seg);
    if (derivatives) {
      TakeSensitivities(out);
    } else {
      ParkSensitivities(out);
    }
    out->gain_sensitivities.resize(derivatives ? ns_seg : 0);
    out->kc_diagonal_gradient.resize(derivatives ? ns_seg : 0);
    const Eigen::VectorXd weight = r.diagonal().cwiseInverse();
    const int npf = static_cast<int>(free_theta.size());
    std::vector<int> direction(np, -1);
    for (int v = 0; v < npf; ++v) direction[free_theta[v]] = v;
    const Tableau& tab = TableauFor(options.integrator.method);
    const int substeps = options.integrator.substeps;
    const bool zoh = options.integrator.input_interpolation ==
                     IntegratorOptions::InputInterpolation::kZeroOrderHold;

    Eigen::VectorXd residual_sum = Eigen::VectorXd::Zero(ny);
    double weighted = 0.0;
    int total = 0;
    if (derivatives) {
      out->gradient.setZero(n);
      out->information.setZero(n, n);
    }
    for (size_t s = 0; s < ns_seg; ++s) {
      const Segment& seg = segments[s];
      const int count = seg.num_samples();
      Eigen::MatrixXd k, p, a, c;
      if (gain_override) {
        if (!Linearize(seg, theta, &a, &c)) {
          *message = "segment '" + seg.name + "': the model cannot be linearised";
          return false;
        }
        k = (*gain_override)[s];
      } else if (!Gain(seg, theta, f, &k, &p, &a, &c, message)) {
        return false;
      }
      std::vector<Eigen::MatrixXd> dk, dc;
      if (derivatives) {
        if (gain_override) {
          dk.assign(n, Eigen::MatrixXd::Zero(nx, ny));
          dc.assign(n, Eigen::MatrixXd::Zero(ny, nx));
        } else if (!GainDerivatives(seg, k, p, a, c, &dk, &dc, message)) {
          return false;
        }
        Eigen::MatrixXd grad_kc(nx, n);
        for (int v = 0; v < n; ++v) grad_kc.col(v) = (dk[v] * c + k * dc[v]).diagonal();
        out->kc_diagonal_gradient[s] = grad_kc;
        out->gain_sensitivities[s] = dk;
      }
      out->gains[s] = k;
      out->output_matrices[s] = c;
      out->kc_diagonal[s] = (k * c).diagonal();

      Eigen::MatrixXd& nu_k = out->innovations[s];
      Eigen::MatrixXd& y_k = out->predicted_outputs[s];
      nu_k.resize(ny, count);
      y_k.resize(ny, count);
      Eigen::MatrixXd* sens = derivatives ? &out->innovation_sensitivities[s] : nullptr;
      if (sens) sens->resize(static_cast<Eigen::Index>(count) * ny, n);

      Eigen::VectorXd x = seg.initial_state, xi(nx), ui(nu), nu_now(ny);
      Eigen::MatrixXd xs = Eigen::MatrixXd::Zero(nx, n), xsi(nx, n), ys(ny, n);
      Eigen::MatrixXd kst(nx, tab.stages);
      std::vector<Eigen::MatrixXd> kt(tab.stages, Eigen::MatrixXd(nx, n));
      ModelPoint point;
      point.parameters = theta.data();
      point.constants = seg.constants.size() ? seg.constants.data() : nullptr;
      const double t0 = seg.time_s[0];
      const double dt = seg.sample_time_s;
      const double h = dt / substeps;
      for (int i = 0; i < count; ++i) {
        point.time_s = seg.time_s[i] - t0;
        point.state = x.data();
        point.input = seg.inputs.col(i).data();
        const bool ok = derivatives ? evaluator->OutputsTangent(point, xs.data(), direction.data(),
                                                                n, y_k.col(i).data(), ys.data())
                                    : evaluator->Outputs(point, y_k.col(i).data(), {});
        if (!ok) {
          std::ostringstream m;
          m << "segment '" << seg.name
            << "': the output equations gave a non-finite value at t = " << seg.time_s[i]
            << " s (sample " << i << ")";
          *message = m.str();
          return false;
        }
        nu_now = seg.measurements.col(i) - y_k.col(i);
        nu_k.col(i) = nu_now;
        if (sens) sens->middleRows(static_cast<Eigen::Index>(i) * ny, ny) = -ys;
        if (i + 1 == count) break;
        // Correction x̂ = x̃ + K ν and its tangent X̂ = X̃ − K Y + Σ_v (∂K/∂p_v ν) e_vᵀ.
        x.noalias() += k * nu_now;
        if (derivatives) {
          xs.noalias() -= k * ys;
          for (int v = 0; v < n; ++v) xs.col(v).noalias() += dk[v] * nu_now;
        }
        // Prediction by the integrator from the corrected state.
        const auto u0 = seg.inputs.col(i);
        const auto u1 = seg.inputs.col(i + 1);
        for (int sub = 0; sub < substeps; ++sub) {
          for (int st = 0; st < tab.stages; ++st) {
            xi = x;
            if (derivatives) xsi = xs;
            for (int j = 0; j < st; ++j) {
              if (tab.a[st][j] == 0.0) continue;
              xi.noalias() += (h * tab.a[st][j]) * kst.col(j);
              if (derivatives) xsi.noalias() += (h * tab.a[st][j]) * kt[j];
            }
            const double frac = (sub + tab.c[st]) / substeps;
            if (zoh || nu == 0) {
              ui = u0;
            } else {
              ui = (1.0 - frac) * u0 + frac * u1;
            }
            point.time_s = seg.time_s[i] - t0 + frac * dt;
            point.state = xi.data();
            point.input = ui.data();
            const bool sok = derivatives
                                 ? evaluator->DynamicsTangent(point, xsi.data(), direction.data(),
                                                              n, kst.col(st).data(), kt[st].data())
                                 : evaluator->Dynamics(point, kst.col(st).data(), {});
            if (!sok) {
              std::ostringstream m;
              m << "segment '" << seg.name
                << "': the state equations gave a non-finite value at t = "
                << seg.time_s[i] + frac * dt << " s (sample " << i << ")";
              *message = m.str();
              return false;
            }
          }
          for (int st = 0; st < tab.stages; ++st) {
            x.noalias() += (h * tab.b[st]) * kst.col(st);
            if (derivatives) xs.noalias() += (h * tab.b[st]) * kt[st];
          }
        }
        if (!x.allFinite()) {
          std::ostringstream m;
          m << "segment '" << seg.name
            << "': the filter diverged (non-finite state) at t = " << seg.time_s[i + 1] << " s";
          *message = m.str();
          return false;
        }
      }
      residual_sum += nu_k.rowwise().squaredNorm();
      weighted += (weight.asDiagonal() * nu_k.cwiseAbs2()).sum();
      total += count;
      if (sens) {
        // Whitened sensitivities give M = S̃ᵀ S̃ and g = S̃ᵀ ν̃ in one product each.
        // The scaled copy goes into a buffer kept between evaluations.
        root_tiled = weight.cwiseSqrt().replicate(count, 1);
        white = sens->array().colwise() * root_tiled.array();
        const Eigen::Map<const Eigen::VectorXd> nu_column(nu_k.data(), nu_k.size());
        const Eigen::VectorXd vnu = nu_column.cwiseProduct(root_tiled);
        out->gradient.noalias() += white.transpose() * vnu;
        out->information.noalias() += white.transpose() * white;
      }
    }
    out->num_samples = total;
    const Eigen::VectorXd r_hat = residual_sum / total;
    out->innovation_covariance = r_hat.asDiagonal();
    out->innovation_determinant = out->innovation_covariance.diagonal().prod();
    out->cost = 0.5 * weighted + 0.5 * total * r.diagonal().array().log().sum();
    if (!std::isfinite(out->cost) ||
        (derivatives && (!out->gradient.allFinite() || !out->information.allFinite()))) {
      *message = "the filter-error cost or its derivatives are not finite";
      return false;
    }
    return true;
  }

  // F compensation for the change of R (Jategaonkar 2015, eq. 5.41), on the free f_ii.
  void CompensateProcessNoise(Eigen::VectorXd* p, const Eigen::MatrixXd& c,
                              const Eigen::MatrixXd& r_old, const Eigen::MatrixXd& r_new) const {
    const int npf = static_cast<int>(free_theta.size());
    const Eigen::VectorXd ri_old = r_old.diagonal().cwiseInverse();
    const Eigen::VectorXd ratio = (r_new.diagonal().array() / r_old.diagonal().array()).sqrt();
    const Eigen::MatrixXd c2 = c.cwiseAbs2();
    const Eigen::VectorXd num = c2.transpose() * ri_old.cwiseProduct(ratio);
    const Eigen::VectorXd den = c2.transpose() * ri_old;
    for (size_t v = 0; v < free_f.size(); ++v) {
      const int i = free_f[v];
      if (den[i] > 0.0) (*p)[npf + static_cast<int>(v)] *= num[i] / den[i];
    }
  }
};

FilterErrorProblem::FilterErrorProblem(const Model& model, const ParameterSet& parameters,
                                       const ParameterSet& process_noise,
                                       std::vector<Segment> segments,
                                       const FilterErrorOptions& options)
    : impl_(
          std::make_unique<Impl>(model, parameters, process_noise, std::move(segments), options)) {}
FilterErrorProblem::~FilterErrorProblem() = default;
int FilterErrorProblem::num_variables() const { return impl_->n; }
const Eigen::VectorXd& FilterErrorProblem::start() const { return impl_->start; }
const Eigen::VectorXd& FilterErrorProblem::lower() const { return impl_->lower; }
const Eigen::VectorXd& FilterErrorProblem::upper() const { return impl_->upper; }
const std::vector<std::string>& FilterErrorProblem::labels() const { return impl_->labels; }
int FilterErrorProblem::num_free_model_parameters() const {
  return static_cast<int>(impl_->free_theta.size());
}
void FilterErrorProblem::set_innovation_covariance(const Eigen::MatrixXd& r) {
  if (r.rows() != impl_->ny || r.cols() != impl_->ny || !(r.diagonal().array() > 0.0).all()) {
    throw InputError("filter error: the innovation covariance must be " +
                     std::to_string(impl_->ny) + "x" + std::to_string(impl_->ny) +
                     " with a positive diagonal");
  }
  impl_->r = Eigen::MatrixXd(r.diagonal().asDiagonal());
}
const Eigen::MatrixXd& FilterErrorProblem::innovation_covariance() const { return impl_->r; }
bool FilterErrorProblem::Evaluate(const Eigen::VectorXd& p, bool derivatives,
                                  FilterErrorEvaluation* out, std::string* message,
                                  const std::vector<Eigen::MatrixXd>* gain_override) {
  std::string local;
  return impl_->Evaluate(p, derivatives, out, message ? message : &local, gain_override);
}

namespace {

// Gauss-Newton step M Δ = −g (rank-truncated) with FVSysID's linearised KC ≤ 1
// constraint: active rows S_i = diag(KC)_i + ∇KC_i Δ − 1 > 0 are projected out by
// Δ ← Δ − M⁻¹ Nᵀ (N M⁻¹ Nᵀ)⁻¹ S (Jategaonkar 2015, eq. 5.39).
bool SolveStep(const FilterErrorEvaluation& e, const FilterErrorOptions& options,
               Eigen::VectorXd* step, Eigen::MatrixXd* covariance, std::string* message) {
  const InformationInverse inverse = InvertInformation(e.information, options.rank_threshold);
  if (!inverse.ok) {
    *message = "information matrix could not be inverted: " + inverse.message;
    return false;
  }
  *covariance = inverse.covariance;
  *step = -(inverse.covariance * e.gradient);
  if (!options.constrain_gain) return true;
  for (size_t s = 0; s < e.kc_diagonal.size(); ++s) {
    const Eigen::VectorXd ineq = e.kc_diagonal[s] + e.kc_diagonal_gradient[s] * (*step) -
                                 Eigen::VectorXd::Ones(e.kc_diagonal[s].size());
    std::vector<int> active;
    for (int i = 0; i < ineq.size(); ++i) {
      if (ineq[i] > 0.0) active.push_back(i);
    }
    if (active.empty()) continue;
    const int m = static_cast<int>(active.size());
    Eigen::MatrixXd nrows(m, step->size());
    Eigen::VectorXd sv(m);
    for (int a = 0; a < m; ++a) {
      nrows.row(a) = e.kc_diagonal_gradient[s].row(active[a]);
      sv[a] = ineq[active[a]];
    }
    const Eigen::MatrixXd nm = nrows * inverse.covariance * nrows.transpose();
    Eigen::FullPivLU<Eigen::MatrixXd> lu(nm);
    if (!lu.isInvertible()) continue;
    *step -= inverse.covariance * nrows.transpose() * lu.solve(sv);
  }
  return true;
}

double RelativeChange(double now, double before) { return std::abs((now - before) / now); }

}  // namespace

// ---------------------------------------------------------------------------------------
// Time-varying filter: the extended Kalman filter with R estimated by Gauss-Newton
// ---------------------------------------------------------------------------------------

bool EstimatesMeasurementNoise(FilterErrorOptions::Filter filter) {
  return filter == FilterErrorOptions::Filter::kExtended ||
         filter == FilterErrorOptions::Filter::kDiscreteSteadyState;
}

bool IsFullProcessNoise(int count, int nx) { return nx > 1 && count == nx * (nx + 1) / 2; }

std::pair<int, int> ProcessNoiseElement(int e, int count, int nx) {
  if (!IsFullProcessNoise(count, nx)) return {e, e};
  int row = 0;
  while ((row + 1) * (row + 2) / 2 <= e) ++row;
  return {row, e - row * (row + 1) / 2};
}

Eigen::MatrixXd ProcessNoiseMatrix(const Eigen::VectorXd& elements, int nx) {
  const int count = static_cast<int>(elements.size());
  if (count != nx && !IsFullProcessNoise(count, nx)) {
    throw InputError("process noise: " + std::to_string(count) + " elements for " +
                     std::to_string(nx) + " states (expected " + std::to_string(nx) +
                     " for a diagonal F or " + std::to_string(nx * (nx + 1) / 2) +
                     " for a lower-triangular one)");
  }
  Eigen::MatrixXd fm = Eigen::MatrixXd::Zero(nx, nx);
  for (int e = 0; e < count; ++e) {
    const auto [i, j] = ProcessNoiseElement(e, count, nx);
    fm(i, j) = elements[e];
  }
  return fm;
}

std::string ProcessNoiseElementName(int row, int col, int nx) {
  const std::string r = std::to_string(row + 1), c = std::to_string(col + 1);
  return nx < 10 ? "f" + r + c : "f" + r + "_" + c;
}

bool ExtendedFilterErrorOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  if (!(curvature_step > 0.0 && curvature_step <= 0.01)) {
    return fail("extended.curvature_step must lie in (0, 0.01]");
  }
  if (!(difference_step > 0.0 && difference_step <= 0.01)) {
    return fail("extended.difference_step must lie in (0, 0.01]");
  }
  if (!(forward_curvature_step > 0.0 && forward_curvature_step <= 1e-3)) {
    return fail("extended.forward_curvature_step must lie in (0, 0.001]");
  }
  if (start_relaxation_passes < 0 || start_relaxation_passes > 1000) {
    return fail("extended.start_relaxation_passes must lie in [0, 1000]");
  }
  for (size_t i = 0; i < measurement_noise_sigma.size(); ++i) {
    if (!(measurement_noise_sigma[i] > 0.0) || !std::isfinite(measurement_noise_sigma[i])) {
      return fail("extended.measurement_noise_sigma[" + std::to_string(i) +
                  "] must be positive and finite, got " +
                  std::to_string(measurement_noise_sigma[i]));
    }
  }
  if (!(divergence_ratio > 1.0)) return fail("extended.divergence_ratio must lie in (1, ∞]");
  if (divergence_samples < 1 || divergence_samples > 1000000) {
    return fail("extended.divergence_samples must lie in [1, 1000000]");
  }
  std::string sub;
  if (!optimizer.IsValid(&sub)) return fail("extended.optimizer: " + sub);
  return true;
}

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// x ← Φ(x, u_k, u_{k+1}, θ) with the tangent X ← ∂Φ/∂x X + ∂Φ/∂θ E (columns `direction`
// as in ModelEvaluator::DynamicsTangent), the integrator's map as simulation.cc runs it.
class TangentStep {
 public:
  TangentStep(ModelEvaluator& evaluator, const IntegratorOptions& options, int nx)
      : evaluator_(evaluator), options_(options), tab_(TableauFor(options.method)), nx_(nx) {
    k_.resize(nx, 4);
    xi_.resize(nx);
  }

  bool Step(const Segment& seg, int k, const double* theta, const int* direction, int ns,
            Eigen::VectorXd* x, Eigen::MatrixXd* tangent, double* fail_time) {
    const int substeps = options_.substeps;
    const double dt = seg.sample_time_s;
    const double h = dt / substeps;
    const bool zoh =
        options_.input_interpolation == IntegratorOptions::InputInterpolation::kZeroOrderHold;
    const auto u0 = seg.inputs.col(k);
    const auto u1 = seg.inputs.col(k + 1);
    if (static_cast<int>(kt_.size()) != tab_.stages || kt_[0].cols() != ns) {
      kt_.assign(tab_.stages, Eigen::MatrixXd(nx_, ns));
      xti_.resize(nx_, ns);
    }
    ModelPoint point;
    point.parameters = theta;
    point.constants = seg.constants.size() ? seg.constants.data() : nullptr;
    for (int sub = 0; sub < substeps; ++sub) {
      for (int st = 0; st < tab_.stages; ++st) {
        xi_ = *x;
        xti_ = *tangent;
        for (int j = 0; j < st; ++j) {
          if (tab_.a[st][j] == 0.0) continue;
          xi_.noalias() += (h * tab_.a[st][j]) * k_.col(j);
          xti_.noalias() += (h * tab_.a[st][j]) * kt_[j];
        }
        const double frac = (sub + tab_.c[st]) / substeps;
        if (zoh || seg.inputs.rows() == 0) {
          ui_ = u0;
        } else {
          ui_ = (1.0 - frac) * u0 + frac * u1;
        }
        point.time_s = seg.time_s[k] - seg.time_s[0] + frac * dt;
        point.state = xi_.data();
        point.input = ui_.data();
        if (!evaluator_.DynamicsTangent(point, xti_.data(), direction, ns, k_.col(st).data(),
                                        kt_[st].data())) {
          *fail_time = seg.time_s[k] + frac * dt;
          return false;
        }
      }
      for (int st = 0; st < tab_.stages; ++st) {
        x->noalias() += (h * tab_.b[st]) * k_.col(st);
        tangent->noalias() += (h * tab_.b[st]) * kt_[st];
      }
    }
    return true;
  }

 private:
  ModelEvaluator& evaluator_;
  IntegratorOptions options_;
  const Tableau& tab_;
  int nx_;
  Eigen::MatrixXd k_, xti_;
  std::vector<Eigen::MatrixXd> kt_;
  Eigen::VectorXd xi_, ui_;
};

// What one segment's filter run leaves behind: the per-sample innovations and their
// covariances, and (with derivatives) their sensitivities along the segment's directions.
struct SegmentRun {
  Eigen::MatrixXd innovations, outputs;          // ny × N
  std::vector<Eigen::MatrixXd> covariances;      // B_k
  Eigen::MatrixXd innovation_sensitivities;      // (N · ny) × m
  std::vector<Eigen::MatrixXd> covariance_sens;  // [k · m + d], ny × ny; [d] when steady
  // B_k and ∂B_k/∂p are the same at every sample (the steady-state filter).
  bool steady = false;
  double cost = 0.0, nis_sum = 0.0;
  std::vector<int> exceedances;
};

}  // namespace

struct ExtendedFilterErrorProblem::Impl final : public Likelihood {
  const Model& model;
  ParameterSet parameters, process_noise;
  std::vector<Segment> segments;
  FilterErrorOptions options;
  ExtendedFilterErrorOptions ext;
  std::unique_ptr<ModelEvaluator> evaluator;
  int nx, nu, ny, np;
  // Variables: free θ, free f_ii, free ln σ_i, then per segment its free x0 elements.
  std::vector<int> free_theta, free_f, free_sigma;
  std::vector<std::vector<int>> free_x0;
  std::vector<int> x0_offset;
  int num_global = 0, n = 0;
  Eigen::VectorXd start, lower, upper;
  std::vector<std::string> labels;
  std::vector<VariablePrior> priors;
  Eigen::MatrixXd p0;
  // The steady-state gain of the DARE (Filter::kDiscreteSteadyState) instead of the EKF.
  bool steady = false;
  // Row and column of each process-noise element in F.
  std::vector<std::pair<int, int>> f_element;
  // Values at the current point; fm is F (nx × nx) from f.
  Eigen::VectorXd theta, f, sigma;
  Eigen::MatrixXd fm;
  std::vector<Eigen::VectorXd> x0;
  // Scratch.
  std::vector<SegmentRun> runs;
  SegmentRun plus, minus;

  Impl(const Model& m, const ParameterSet& p, const ParameterSet& pn, std::vector<Segment> s,
       const FilterErrorOptions& o)
      : model(m),
        parameters(p),
        process_noise(pn),
        segments(std::move(s)),
        options(o),
        ext(o.extended),
        evaluator(m.NewEvaluator()),
        nx(m.num_states()),
        nu(m.num_inputs()),
        ny(m.num_outputs()),
        np(m.num_parameters()) {
    std::string error;
    if (!options.IsValid(&error)) throw InputError("filter-error options: " + error);
    if (!ext.IsValid(&error)) throw InputError("filter-error options: " + error);
    parameters.CheckAgainst(m.signature().parameters);
    CheckLinearizationPoint(options, nx, nu);
    const ModelSignature& sig = m.signature();
    const int nf = process_noise.size();
    if (nf != nx && !IsFullProcessNoise(nf, nx)) {
      throw InputError("filter error: " + std::to_string(nf) +
                       " process-noise elements given, the model has " + std::to_string(nx) +
                       " states (one f_ii per state, or " + std::to_string(nx * (nx + 1) / 2) +
                       " for a full lower-triangular F)");
    }
    for (int e = 0; e < nf; ++e) f_element.push_back(ProcessNoiseElement(e, nf, nx));
    steady = options.filter == FilterErrorOptions::Filter::kDiscreteSteadyState;
    if (!ext.measurement_noise_sigma.empty() &&
        static_cast<int>(ext.measurement_noise_sigma.size()) != ny) {
      throw InputError("filter-error options: extended.measurement_noise_sigma has " +
                       std::to_string(ext.measurement_noise_sigma.size()) +
                       " entries, the model has " + std::to_string(ny) + " outputs");
    }
    if (!ext.measurement_noise_free.empty() &&
        static_cast<int>(ext.measurement_noise_free.size()) != ny) {
      throw InputError("filter-error options: extended.measurement_noise_free has " +
                       std::to_string(ext.measurement_noise_free.size()) +
                       " entries, the model has " + std::to_string(ny) + " outputs");
    }
    p0 = ext.initial_covariance.size() ? ext.initial_covariance : Eigen::MatrixXd::Zero(nx, nx);
    if (p0.rows() != nx || p0.cols() != nx || !p0.allFinite()) {
      throw InputError("filter-error options: extended.initial_covariance is " +
                       std::to_string(p0.rows()) + "x" + std::to_string(p0.cols()) +
                       ", expected finite " + std::to_string(nx) + "x" + std::to_string(nx));
    }
    if (segments.empty()) throw InputError("filter error: no segments given");
    for (const Segment& seg : segments) {
      CheckSegment(seg, sig);
      if (seg.num_samples() < 2) {
        throw InputError("filter error: segment '" + seg.name + "' has fewer than 2 samples");
      }
    }
    evaluator->SetDimensions(nx, ny, np);
    for (int j = 0; j < np; ++j) {
      if (parameters[j].free) free_theta.push_back(j);
    }
    for (int e = 0; e < nf; ++e) {
      if (process_noise[e].free) free_f.push_back(e);
    }
    for (int i = 0; i < ny; ++i) {
      if (ext.measurement_noise_free.empty() || ext.measurement_noise_free[i]) {
        free_sigma.push_back(i);
      }
    }
    num_global = static_cast<int>(free_theta.size() + free_f.size() + free_sigma.size());
    n = num_global;
    for (const Segment& seg : segments) {
      std::vector<int> free;
      for (int i = 0; i < nx && !seg.initial_state_free.empty(); ++i) {
        if (seg.initial_state_free[i]) free.push_back(i);
      }
      x0_offset.push_back(n);
      n += static_cast<int>(free.size());
      free_x0.push_back(free);
      x0.push_back(seg.initial_state);
    }
    theta = parameters.values();
    f = process_noise.values();
    fm = ProcessNoiseMatrix(f, nx);
    sigma = Eigen::VectorXd::Ones(ny);
    for (int i = 0; i < ny && !ext.measurement_noise_sigma.empty(); ++i) {
      sigma[i] = ext.measurement_noise_sigma[i];
    }
    if (ext.measurement_noise_sigma.empty()) SigmaFromOutputError();
    start.resize(n);
    lower.setConstant(n, -std::numeric_limits<double>::infinity());
    upper.setConstant(n, std::numeric_limits<double>::infinity());
    labels.resize(n);
    int v = PackVariables(parameters, free_theta, 0, &start, &lower, &upper, &labels);
    const int first_f = v;
    v = PackVariables(process_noise, free_f, v, &start, &lower, &upper, &labels);
    for (int a = 0; a < static_cast<int>(free_f.size()); ++a) {
      const int i = free_f[a];
      // A lower bound of 0 on a diagonal element is the sign convention, not a
      // constraint: F enters as F Fᵀ, so ∂J/∂f_ii = 0 at f_ii = 0 and a variable held
      // there by its bound could never leave it. The optimiser sees ±upper instead; the
      // summary reports |f_ii| (the column's sign flipped, see Estimate).
      const int var = first_f + a;
      if (f_element[i].first == f_element[i].second && lower[var] == 0.0) {
        lower[var] = -upper[var];
      }
    }
    for (int i : free_sigma) {
      start[v] = std::log(sigma[i]);
      labels[v++] = "ln_sigma[" + sig.outputs[i] + "]";
    }
    for (size_t s = 0; s < segments.size(); ++s) {
      for (int i : free_x0[s]) {
        start[v] = segments[s].initial_state[i];
        labels[v++] = "x0[" + segments[s].name + "]." + sig.states[i];
      }
    }
    MapPriors();
    runs.resize(segments.size());
  }

  // σ_i from the RMS of z − y of the start point's output-error simulation (K = 0).
  void SigmaFromOutputError() {
    Eigen::VectorXd sum = Eigen::VectorXd::Zero(ny);
    int count = 0;
    Eigen::VectorXd f_saved = f;
    f.setZero();
    fm.setZero(nx, nx);
    sigma.setOnes();
    for (size_t s = 0; s < segments.size(); ++s) {
      std::string message;
      if (!RunSegment(s, false, &runs.emplace_back(), &message, true)) continue;
      sum += runs.back().innovations.rowwise().squaredNorm();
      count += segments[s].num_samples();
    }
    runs.clear();
    f = f_saved;
    fm = ProcessNoiseMatrix(f, nx);
    for (int i = 0; i < ny; ++i) {
      const double rms = count > 0 ? std::sqrt(sum[i] / count) : 0.0;
      sigma[i] = rms > 0.0 && std::isfinite(rms) ? rms : 1.0;
    }
  }

  void MapPriors() {
    for (const GaussianPrior& prior : parameters.priors()) {
      std::vector<int> keep, variables;
      for (size_t a = 0; a < prior.names.size(); ++a) {
        const int j = parameters.IndexOrThrow(prior.names[a]);
        for (size_t v = 0; v < free_theta.size(); ++v) {
          if (free_theta[v] == j) {
            keep.push_back(static_cast<int>(a));
            variables.push_back(static_cast<int>(v));
          }
        }
      }
      if (keep.empty()) continue;
      const int m = static_cast<int>(keep.size());
      Eigen::MatrixXd covariance(m, m);
      Eigen::VectorXd mean(m);
      for (int a = 0; a < m; ++a) {
        mean[a] = prior.mean[keep[a]];
        for (int b = 0; b < m; ++b) covariance(a, b) = prior.covariance(keep[a], keep[b]);
      }
      Eigen::LLT<Eigen::MatrixXd> llt(covariance);
      if (llt.info() != Eigen::Success) {
        throw InputError("prior on '" + prior.names.front() + "' is not positive definite");
      }
      VariablePrior vp;
      vp.indices = variables;
      vp.mean = mean;
      vp.information = llt.solve(Eigen::MatrixXd::Identity(m, m));
      priors.push_back(vp);
    }
  }

  // ∂(F Fᵀ Δt)/∂f_e = Δt (e_i F_jᵀ + F_j e_iᵀ) for element e = (i, j), added to *m.
  void AddProcessNoiseDerivative(int e, double dt, Eigen::MatrixXd* m) const {
    const auto [i, j] = f_element[e];
    m->row(i) += dt * fm.col(j).transpose();
    m->col(i) += dt * fm.col(j);
  }

  void Unpack(const Eigen::VectorXd& p) {
    int v = 0;
    for (int j : free_theta) theta[j] = p[v++];
    for (int i : free_f) f[i] = p[v++];
    fm = ProcessNoiseMatrix(f, nx);
    for (int i : free_sigma) sigma[i] = std::exp(p[v++]);
    for (size_t s = 0; s < segments.size(); ++s) {
      for (int i : free_x0[s]) x0[s][i] = p[v++];
    }
  }

  // The segment's directions: the global variables, then its own initial states.
  int NumDirections(size_t s) const { return num_global + static_cast<int>(free_x0[s].size()); }
  int GlobalIndex(size_t s, int d) const {
    return d < num_global ? d : x0_offset[s] + (d - num_global);
  }

  std::string Where(const Segment& seg, int k) const {
    std::ostringstream os;
    os << "segment '" << seg.name << "' at t = " << seg.time_s[k] << " s (sample " << k << ")";
    return os.str();
  }

  // Sizes a segment's run for `count` samples and m directions; a steady run keeps one
  // ∂B per direction instead of one per sample and direction.
  void StartRun(int count, int m, bool steady_run, SegmentRun* run) const {
    run->innovations.resize(ny, count);
    run->outputs.resize(ny, count);
    run->covariances.resize(count);
    run->steady = steady_run;
    run->cost = 0.0;
    run->nis_sum = 0.0;
    run->exceedances.assign(ny, 0);
    if (m > 0) {
      run->innovation_sensitivities.resize(static_cast<Eigen::Index>(count) * ny, m);
      run->covariance_sens.resize(steady_run ? m : static_cast<size_t>(count) * m);
    }
  }

  // Adds sample k's term ½ (νᵀ B⁻¹ ν + ln det B) to the run and applies the innovation
  // tests: per channel the count of ν_i²/B_ii > 9, and divergence when a channel stays
  // above `divergence_ratio` for `divergence_samples` samples (`run_length` counts them).
  bool ScoreSample(const Segment& seg, int k, const Eigen::VectorXd& nu, const Eigen::MatrixXd& b,
                   double nis, double log_det, std::vector<int>* run_length, SegmentRun* run,
                   std::string* message) const {
    run->cost += 0.5 * (nis + log_det);
    run->nis_sum += nis;
    run->covariances[k] = b;
    for (int i = 0; i < ny; ++i) {
      const double ratio = nu[i] * nu[i] / b(i, i);
      if (ratio > 9.0) ++run->exceedances[i];
      (*run_length)[i] = ratio > ext.divergence_ratio ? (*run_length)[i] + 1 : 0;
      if ((*run_length)[i] >= ext.divergence_samples) {
        std::ostringstream os;
        os << Where(seg, k) << ": the filter diverged: channel '" << model.signature().outputs[i]
           << "' has innovation test ratio nu^2/B = " << ratio << " > " << ext.divergence_ratio
           << " on " << (*run_length)[i] << " consecutive samples";
        *message = os.str();
        return false;
      }
    }
    if (!std::isfinite(run->cost)) {
      *message = Where(seg, k) + ": the filter diverged: the likelihood is not finite";
      return false;
    }
    return true;
  }

  // Runs the EKF on segment s at the current values; with `derivatives` the forward-mode
  // derivative of every quantity along the segment's directions.
  bool RunSegment(size_t s, bool derivatives, SegmentRun* run, std::string* message,
                  bool output_error = false) {
    const Segment& seg = segments[s];
    const int count = seg.num_samples();
    const int m = derivatives ? NumDirections(s) : 0;
    const int npf = static_cast<int>(free_theta.size());
    const int nff = static_cast<int>(free_f.size());
    const int nsf = static_cast<int>(free_sigma.size());
    const double dt = seg.sample_time_s;
    // Forward differences reuse the Jacobians at the point (C_k and Φ_k, computed anyway).
    const bool forward =
        ext.curvature_difference == ExtendedFilterErrorOptions::CurvatureDifference::kForward;
    const double step = forward ? ext.forward_curvature_step : ext.curvature_step;
    const ModelSignature& sig = model.signature();
    StartRun(count, m, false, run);
    // Parameter directions of the tangent calls: θ_j is column d (outputs) or nx + d
    // (the stacked [I | X] of the prediction).
    // Without derivatives (m = 0) no parameter has a column: a direction ≥ the tangent's
    // width would be written past its end.
    std::vector<int> dir_out(np, -1), dir_pred(np, -1), none(np, -1);
    for (int v = 0; v < npf && derivatives; ++v) {
      dir_out[free_theta[v]] = v;
      dir_pred[free_theta[v]] = nx + v;
    }
    const Eigen::VectorXd r = sigma.cwiseAbs2();
    const Eigen::MatrixXd identity = Eigen::MatrixXd::Identity(nx, nx);
    Eigen::VectorXd x = x0[s], y(ny), nu_k(ny), binv_nu(ny), xp(nx), xm(nx), yp(ny), ym(ny);
    Eigen::MatrixXd p = p0, c(ny, nx), b(ny, ny), w(ny, ny), kg(nx, ny), l(nx, nx), pf(nx, nx);
    Eigen::MatrixXd cp(ny, nx), cm(ny, nx), big(nx, nx + m), phi(nx, nx), tp(nx, nx), tm(nx, nx);
    Eigen::MatrixXd xt = Eigen::MatrixXd::Zero(nx, m), yt(ny, m), nut(ny, m);
    std::vector<Eigen::MatrixXd> dp(m, Eigen::MatrixXd::Zero(nx, nx)), dc(m), dk(m), dpf(m),
        dphi(m);
    for (size_t a = 0; a < free_x0[s].size() && derivatives; ++a) {
      xt(free_x0[s][a], num_global + static_cast<int>(a)) = 1.0;
    }
    Eigen::VectorXd theta_p = theta, theta_m = theta;
    Eigen::LLT<Eigen::MatrixXd> llt(ny);
    std::vector<int> run_length(ny, 0);
    TangentStep stepper(*evaluator, options.integrator, nx);
    TangentStep curvature_stepper(*evaluator, options.integrator, nx);
    ModelPoint point;
    point.constants = seg.constants.size() ? seg.constants.data() : nullptr;
    ModelJacobians jac;
    const double t0 = seg.time_s[0];

    // The relative size of a direction: the perturbation ε (X_d, e_d) has its largest
    // component change equal to `step` relative to max(|value|, 1).
    auto epsilon_for = [&](const Eigen::MatrixXd& tangent, int d, const Eigen::VectorXd& at) {
      double scale = 0.0;
      for (int i = 0; i < nx; ++i) {
        scale = std::max(scale, std::abs(tangent(i, d)) / std::max(std::abs(at[i]), 1.0));
      }
      if (d < npf) scale = std::max(scale, 1.0 / std::max(std::abs(theta[free_theta[d]]), 1.0));
      return scale > 0.0 ? step / scale : 0.0;
    };
    auto perturb_theta = [&](int d, double eps) {
      theta_p = theta;
      theta_m = theta;
      if (d < npf) {
        theta_p[free_theta[d]] += eps;
        theta_m[free_theta[d]] -= eps;
      }
    };

    for (int k = 0; k < count; ++k) {
      point.time_s = seg.time_s[k] - t0;
      point.input = seg.inputs.col(k).data();
      point.state = x.data();
      point.parameters = theta.data();
      jac.wrt_state = c.data();
      if (!evaluator->Outputs(point, y.data(), jac) ||
          (derivatives &&
           !evaluator->OutputsTangent(point, xt.data(), dir_out.data(), m, y.data(), yt.data()))) {
        *message = Where(seg, k) + ": the output equations gave a non-finite value";
        return false;
      }
      nu_k = seg.measurements.col(k) - y;
      run->outputs.col(k) = y;
      run->innovations.col(k) = nu_k;
      if (output_error) {
        b = r.asDiagonal();
      } else {
        b.noalias() = c * p * c.transpose();
        b.diagonal() += r;
      }
      llt.compute(b);
      if (llt.info() != Eigen::Success || !b.allFinite()) {
        int worst = 0;
        b.diagonal().minCoeff(&worst);
        *message = Where(seg, k) +
                   ": the filter diverged: the innovation covariance is not "
                   "positive definite (channel '" +
                   sig.outputs[worst] + "')";
        return false;
      }
      binv_nu = llt.solve(nu_k);
      if (!ScoreSample(seg, k, nu_k, b, nu_k.dot(binv_nu),
                       2.0 * llt.matrixLLT().diagonal().array().log().sum(), &run_length, run,
                       message)) {
        return false;
      }
      if (output_error && k + 1 < count) {
        double fail_time = kNaN;
        big.setZero(nx, 0);
        if (!stepper.Step(seg, k, theta.data(), none.data(), 0, &x, &big, &fail_time)) {
          *message = Where(seg, k) + ": the state equations gave a non-finite value";
          return false;
        }
        continue;
      }
      if (output_error) break;

      // Measurement update and its derivatives.
      w = llt.solve(Eigen::MatrixXd::Identity(ny, ny));
      kg.noalias() = p * c.transpose() * w;
      if (derivatives) {
        nut = -yt;
        run->innovation_sensitivities.middleRows(static_cast<Eigen::Index>(k) * ny, ny) = nut;
        for (int d = 0; d < m; ++d) {
          // ∂C along the direction, by differences of the exact Jacobian.
          const double eps = epsilon_for(xt, d, x);
          if (eps > 0.0) {
            perturb_theta(d, eps);
            xp = x + eps * xt.col(d);
            point.state = xp.data();
            point.parameters = theta_p.data();
            jac.wrt_state = cp.data();
            bool ok = evaluator->Outputs(point, yp.data(), jac);
            if (!forward) {
              xm = x - eps * xt.col(d);
              point.state = xm.data();
              point.parameters = theta_m.data();
              jac.wrt_state = cm.data();
              ok = ok && evaluator->Outputs(point, ym.data(), jac);
            }
            if (!ok) {
              *message = Where(seg, k) + ": the output Jacobian cannot be evaluated";
              return false;
            }
            dc[d] = forward ? Eigen::MatrixXd((cp - c) / eps)
                            : Eigen::MatrixXd((cp - cm) / (2.0 * eps));
          } else {
            dc[d].setZero(ny, nx);
          }
          Eigen::MatrixXd& db = run->covariance_sens[static_cast<size_t>(k) * m + d];
          const Eigen::MatrixXd dcpct = dc[d] * p * c.transpose();
          db.noalias() = c * dp[d] * c.transpose();
          db += dcpct + dcpct.transpose();
          const int sigma_d = d - npf - nff;
          if (sigma_d >= 0 && sigma_d < nsf) {
            const int i = free_sigma[sigma_d];
            db(i, i) += 2.0 * r[i];
          }
          dk[d].noalias() = (dp[d] * c.transpose() + p * dc[d].transpose() - kg * db) * w;
        }
      }
      x.noalias() += kg * nu_k;
      l = identity;
      l.noalias() -= kg * c;
      pf.noalias() = l * p * l.transpose();
      pf.noalias() += kg * r.asDiagonal() * kg.transpose();
      if (derivatives) {
        for (int d = 0; d < m; ++d) {
          xt.col(d).noalias() += dk[d] * nu_k + kg * nut.col(d);
          const Eigen::MatrixXd dl = -(dk[d] * c + kg * dc[d]);
          Eigen::MatrixXd t = dl * p * l.transpose() + dk[d] * r.asDiagonal() * kg.transpose();
          dpf[d].noalias() = l * dp[d] * l.transpose();
          dpf[d] += t + t.transpose();
          const int sigma_d = d - npf - nff;
          if (sigma_d >= 0 && sigma_d < nsf) {
            const int i = free_sigma[sigma_d];
            dpf[d].noalias() += (2.0 * r[i]) * kg.col(i) * kg.col(i).transpose();
          }
        }
      }
      if (!x.allFinite() || !pf.allFinite()) {
        *message = Where(seg, k) + ": the filter diverged: the corrected state is not finite";
        return false;
      }
      if (k + 1 == count) break;

      // Prediction: state, transition and tangents in one stacked RK pass.
      double fail_time = kNaN;
      big.resize(nx, nx + m);
      big.leftCols(nx) = identity;
      if (m > 0) big.rightCols(m) = xt;
      const Eigen::VectorXd x_corrected = x;
      if (!stepper.Step(seg, k, theta.data(), dir_pred.data(), nx + m, &x, &big, &fail_time)) {
        std::ostringstream os;
        os << Where(seg, k) << ": the state equations gave a non-finite value at t = " << fail_time
           << " s";
        *message = os.str();
        return false;
      }
      phi = big.leftCols(nx);
      if (derivatives) {
        for (int d = 0; d < m; ++d) {
          const double eps = epsilon_for(xt, d, x_corrected);
          if (eps > 0.0) {
            perturb_theta(d, eps);
            xp = x_corrected + eps * xt.col(d);
            tp = identity;
            bool ok = curvature_stepper.Step(seg, k, theta_p.data(), none.data(), nx, &xp, &tp,
                                             &fail_time);
            if (!forward) {
              xm = x_corrected - eps * xt.col(d);
              tm = identity;
              ok = ok && curvature_stepper.Step(seg, k, theta_m.data(), none.data(), nx, &xm, &tm,
                                                &fail_time);
            }
            if (!ok) {
              *message = Where(seg, k) + ": the state Jacobian cannot be evaluated";
              return false;
            }
            dphi[d] = forward ? Eigen::MatrixXd((tp - phi) / eps)
                              : Eigen::MatrixXd((tp - tm) / (2.0 * eps));
          } else {
            dphi[d].setZero(nx, nx);
          }
        }
        xt = big.rightCols(m);
      }
      p.noalias() = phi * pf * phi.transpose();
      p.noalias() += dt * fm * fm.transpose();
      if (derivatives) {
        for (int d = 0; d < m; ++d) {
          const Eigen::MatrixXd t = dphi[d] * pf * phi.transpose();
          dp[d].noalias() = phi * dpf[d] * phi.transpose();
          dp[d] += t + t.transpose();
          const int f_d = d - npf;
          if (f_d >= 0 && f_d < nff) AddProcessNoiseDerivative(free_f[f_d], dt, &dp[d]);
        }
      }
      p = 0.5 * (p + p.transpose());
      if (!x.allFinite() || !p.allFinite()) {
        *message = Where(seg, k + 1) + ": the filter diverged: the predicted state is not finite";
        return false;
      }
    }
    return true;
  }

  // The steady-state filter of the exact DARE (Filter::kDiscreteSteadyState) on segment s:
  // Φ = ∂Φ/∂x and C = ∂h/∂x at the segment's first sample, P the stabilising solution of
  //   P = Φ P Φᵀ − Φ P Cᵀ (C P Cᵀ + R)⁻¹ C P Φᵀ + F Fᵀ Δt,
  // B = C P Cᵀ + R and K = P Cᵀ B⁻¹ held over the segment. With `derivatives`, ∂P/∂p
  // solves the Stein equation ∂P = Φ_c ∂P Φ_cᵀ + S (Φ_c = Φ (I − K C); the terms in ∂K
  // cancel at the optimal gain), one solve per direction with one Schur factorisation.
  bool RunSteadySegment(size_t s, bool derivatives, SegmentRun* run, std::string* message) {
    const Segment& seg = segments[s];
    const int count = seg.num_samples();
    const int m = derivatives ? NumDirections(s) : 0;
    const int npf = static_cast<int>(free_theta.size());
    const int nff = static_cast<int>(free_f.size());
    const int nsf = static_cast<int>(free_sigma.size());
    const double dt = seg.sample_time_s;
    StartRun(count, m, true, run);
    std::vector<int> dir_out(np, -1), none(np, -1);
    for (int v = 0; v < npf; ++v) dir_out[free_theta[v]] = v;
    const Eigen::VectorXd r = sigma.cwiseAbs2();
    const Eigen::MatrixXd identity = Eigen::MatrixXd::Identity(nx, nx);
    Eigen::VectorXd x = x0[s], y(ny), nu_k(ny), xp(nx), xm(nx), yp(ny), ym(ny);
    Eigen::MatrixXd c(ny, nx), cp(ny, nx), cm(ny, nx), phi = identity, tp(nx, nx), tm(nx, nx);
    Eigen::MatrixXd xt = Eigen::MatrixXd::Zero(nx, m), yt(ny, m);
    for (size_t a = 0; a < free_x0[s].size() && derivatives; ++a) {
      xt(free_x0[s][a], num_global + static_cast<int>(a)) = 1.0;
    }
    TangentStep stepper(*evaluator, options.integrator, nx);
    ModelPoint point;
    point.constants = seg.constants.size() ? seg.constants.data() : nullptr;
    point.time_s = 0.0;
    ModelJacobians jac;
    double fail_time = kNaN;

    // The linearisation point: the first sample (x_0 and the first interval's inputs), or
    // the chosen (x, u) with the input held over one interval, which does not move with x_0.
    const bool chosen = options.linearization_state.size() > 0;
    Segment chosen_point;
    if (chosen) {
      chosen_point.name = seg.name;
      chosen_point.sample_time_s = dt;
      chosen_point.time_s = Eigen::Vector2d(seg.time_s[0], seg.time_s[0] + dt);
      chosen_point.inputs = options.linearization_input.replicate(1, 2);
      chosen_point.constants = seg.constants;
    }
    const Segment& at_seg = chosen ? chosen_point : seg;
    const Eigen::VectorXd x_lin = chosen ? options.linearization_state : x;
    const Eigen::MatrixXd xt_lin = chosen ? Eigen::MatrixXd::Zero(nx, m) : xt;
    point.input = at_seg.inputs.col(0).data();
    auto linearise = [&](const Eigen::VectorXd& at, const Eigen::VectorXd& th, Eigen::MatrixXd* cc,
                         Eigen::MatrixXd* ph) {
      point.state = at.data();
      point.parameters = th.data();
      jac.wrt_state = cc->data();
      Eigen::VectorXd yy(ny), xx = at;
      if (!evaluator->Outputs(point, yy.data(), jac)) return false;
      *ph = identity;
      return stepper.Step(at_seg, 0, th.data(), none.data(), nx, &xx, ph, &fail_time);
    };
    if (!linearise(x_lin, theta, &c, &phi)) {
      *message = Where(seg, 0) + ": the model cannot be linearised for the steady-state gain";
      return false;
    }
    const Eigen::MatrixXd q = dt * fm * fm.transpose();
    Eigen::MatrixXd p = Eigen::MatrixXd::Zero(nx, nx);
    if (!q.isZero(0.0)) {
      const DiscreteRiccatiSolution dare = SolveDiscreteRiccati(phi, c, q, r.asDiagonal());
      if (!dare.ok()) {
        std::ostringstream os;
        os << Where(seg, 0) << ": no steady-state gain: the discrete Riccati equation "
           << ToString(dare.status) << " (" << dare.message << ")";
        *message = os.str();
        return false;
      }
      p = dare.covariance;
    }
    Eigen::MatrixXd b = c * p * c.transpose();
    b.diagonal() += r;
    Eigen::LLT<Eigen::MatrixXd> llt(b);
    if (llt.info() != Eigen::Success || !b.allFinite()) {
      *message =
          Where(seg, 0) + ": the steady-state innovation covariance is not positive definite";
      return false;
    }
    const Eigen::MatrixXd w = llt.solve(Eigen::MatrixXd::Identity(ny, ny));
    const Eigen::MatrixXd kg = p * c.transpose() * w;
    const double log_det = 2.0 * llt.matrixLLT().diagonal().array().log().sum();

    // Derivatives of P, B and K along every direction.
    std::vector<Eigen::MatrixXd> db(m), dk(m);
    if (derivatives) {
      const Eigen::MatrixXd l = identity - kg * c;
      const Eigen::MatrixXd pf = l * p * l.transpose() + kg * r.asDiagonal() * kg.transpose();
      const Eigen::MatrixXd phic = phi * l;
      std::unique_ptr<LyapunovSolver> stein;
      Eigen::VectorXd theta_p(np), theta_m(np);
      for (int d = 0; d < m; ++d) {
        // ∂C and ∂Φ: central differences of the exact Jacobians along (X_d, e_d).
        double scale = 0.0;
        for (int i = 0; i < nx; ++i) {
          scale = std::max(scale, std::abs(xt_lin(i, d)) / std::max(std::abs(x_lin[i]), 1.0));
        }
        if (d < npf) scale = std::max(scale, 1.0 / std::max(std::abs(theta[free_theta[d]]), 1.0));
        Eigen::MatrixXd dc = Eigen::MatrixXd::Zero(ny, nx), dphi = Eigen::MatrixXd::Zero(nx, nx);
        if (scale > 0.0) {
          const double eps = ext.curvature_step / scale;
          theta_p = theta;
          theta_m = theta;
          if (d < npf) {
            theta_p[free_theta[d]] += eps;
            theta_m[free_theta[d]] -= eps;
          }
          xp = x_lin + eps * xt_lin.col(d);
          xm = x_lin - eps * xt_lin.col(d);
          if (!linearise(xp, theta_p, &cp, &tp) || !linearise(xm, theta_m, &cm, &tm)) {
            *message = Where(seg, 0) + ": the model's Jacobians cannot be evaluated";
            return false;
          }
          dc = (cp - cm) / (2.0 * eps);
          dphi = (tp - tm) / (2.0 * eps);
        }
        Eigen::MatrixXd dr = Eigen::MatrixXd::Zero(ny, ny);
        const int sigma_d = d - npf - nff;
        if (sigma_d >= 0 && sigma_d < nsf) {
          const int i = free_sigma[sigma_d];
          dr(i, i) = 2.0 * r[i];
        }
        Eigen::MatrixXd rhs = Eigen::MatrixXd::Zero(nx, nx);
        const int f_d = d - npf;
        if (f_d >= 0 && f_d < nff) AddProcessNoiseDerivative(free_f[f_d], dt, &rhs);
        const Eigen::MatrixXd t1 = dphi * pf * phi.transpose();
        const Eigen::MatrixXd t2 = kg * dc * p * l.transpose();
        rhs += t1 + t1.transpose() +
               phi * (kg * dr * kg.transpose() - t2 - t2.transpose()) * phi.transpose();
        Eigen::MatrixXd dp = Eigen::MatrixXd::Zero(nx, nx);
        if (!rhs.isZero(0.0)) {
          if (!stein)
            stein = std::make_unique<LyapunovSolver>(LyapunovSolver::Kind::kDiscrete, phic);
          const LyapunovSolution sol = stein->Solve(rhs);
          if (!sol.ok()) {
            *message = Where(seg, 0) + ": the derivative of the steady-state covariance along '" +
                       labels[GlobalIndex(s, d)] + "' cannot be solved for: " + sol.message;
            return false;
          }
          dp = 0.5 * (sol.solution + sol.solution.transpose());
        }
        const Eigen::MatrixXd dcpct = dc * p * c.transpose();
        db[d] = c * dp * c.transpose() + dcpct + dcpct.transpose() + dr;
        dk[d] = (dp * c.transpose() + p * dc.transpose() - kg * db[d]) * w;
        run->covariance_sens[d] = db[d];
      }
    }

    // The filter with the held gain.
    std::vector<int> run_length(ny, 0);
    Eigen::MatrixXd nut(ny, m);
    for (int k = 0; k < count; ++k) {
      point.time_s = seg.time_s[k] - seg.time_s[0];
      point.input = seg.inputs.col(k).data();
      point.state = x.data();
      point.parameters = theta.data();
      jac.wrt_state = nullptr;
      if (!evaluator->Outputs(point, y.data(), jac) ||
          (derivatives &&
           !evaluator->OutputsTangent(point, xt.data(), dir_out.data(), m, y.data(), yt.data()))) {
        *message = Where(seg, k) + ": the output equations gave a non-finite value";
        return false;
      }
      nu_k = seg.measurements.col(k) - y;
      run->outputs.col(k) = y;
      run->innovations.col(k) = nu_k;
      if (!ScoreSample(seg, k, nu_k, b, nu_k.dot(w * nu_k), log_det, &run_length, run, message)) {
        return false;
      }
      if (derivatives) {
        nut = -yt;
        run->innovation_sensitivities.middleRows(static_cast<Eigen::Index>(k) * ny, ny) = nut;
        for (int d = 0; d < m; ++d) xt.col(d).noalias() += dk[d] * nu_k;
        xt.noalias() += kg * nut;
      }
      x.noalias() += kg * nu_k;
      if (k + 1 == count) break;
      if (!stepper.Step(seg, k, theta.data(), derivatives ? dir_out.data() : none.data(), m, &x,
                        &xt, &fail_time)) {
        std::ostringstream os;
        os << Where(seg, k) << ": the state equations gave a non-finite value at t = " << fail_time
           << " s";
        *message = os.str();
        return false;
      }
      if (!x.allFinite()) {
        *message = Where(seg, k + 1) + ": the filter diverged: the predicted state is not finite";
        return false;
      }
    }
    return true;
  }

  bool RunAny(size_t s, bool derivatives, SegmentRun* run, std::string* message) {
    return steady ? RunSteadySegment(s, derivatives, run, message)
                  : RunSegment(s, derivatives, run, message);
  }

  // Central differences of whole runs along each of the segment's directions.
  bool DifferenceSegment(size_t s, const Eigen::VectorXd& pv, SegmentRun* run,
                         std::string* message) {
    const int count = segments[s].num_samples();
    const int m = NumDirections(s);
    run->innovation_sensitivities.resize(static_cast<Eigen::Index>(count) * ny, m);
    run->covariance_sens.resize(static_cast<size_t>(count) * m);
    run->steady = false;
    for (int d = 0; d < m; ++d) {
      const int v = GlobalIndex(s, d);
      const double h = ext.difference_step * std::max(std::abs(pv[v]), 1e-3);
      Eigen::VectorXd q = pv;
      q[v] = pv[v] + h;
      Unpack(q);
      if (!RunAny(s, false, &plus, message)) return false;
      q[v] = pv[v] - h;
      Unpack(q);
      if (!RunAny(s, false, &minus, message)) return false;
      const Eigen::MatrixXd dnu = (plus.innovations - minus.innovations) / (2.0 * h);
      run->innovation_sensitivities.col(d) =
          Eigen::Map<const Eigen::VectorXd>(dnu.data(), dnu.size());
      for (int k = 0; k < count; ++k) {
        run->covariance_sens[static_cast<size_t>(k) * m + d] =
            (plus.covariances[k] - minus.covariances[k]) / (2.0 * h);
      }
    }
    Unpack(pv);
    return true;
  }

  // Adds a segment's gradient and Gauss-Newton information,
  //   g_a = Σ_k [νᵀ B⁻¹ ∂_a ν − ½ νᵀ B⁻¹ ∂_a B B⁻¹ ν + ½ tr(B⁻¹ ∂_a B)],
  //   M_ab = Σ_k [∂_a νᵀ B⁻¹ ∂_b ν + ½ tr(B⁻¹ ∂_a B B⁻¹ ∂_b B)].
  void Accumulate(size_t s, const SegmentRun& run, Eigen::VectorXd* gradient,
                  Eigen::MatrixXd* information) {
    const int count = segments[s].num_samples();
    const int m = NumDirections(s);
    if (run.steady) {
      AccumulateSteady(s, run, gradient, information);
      return;
    }
    Eigen::LLT<Eigen::MatrixXd> llt(ny);
    Eigen::MatrixXd w(ny, ny), wdnu(ny, m), g_local = Eigen::MatrixXd::Zero(m, 1),
                                            m_local = Eigen::MatrixXd::Zero(m, m);
    std::vector<Eigen::MatrixXd> wdb(m);
    Eigen::VectorXd binv_nu(ny);
    for (int k = 0; k < count; ++k) {
      llt.compute(run.covariances[k]);
      w = llt.solve(Eigen::MatrixXd::Identity(ny, ny));
      binv_nu = w * run.innovations.col(k);
      const auto dnu =
          run.innovation_sensitivities.middleRows(static_cast<Eigen::Index>(k) * ny, ny);
      wdnu.noalias() = w * dnu;
      m_local.noalias() += dnu.transpose() * wdnu;
      g_local.noalias() += dnu.transpose() * binv_nu;
      for (int a = 0; a < m; ++a) {
        const Eigen::MatrixXd& db = run.covariance_sens[static_cast<size_t>(k) * m + a];
        wdb[a].noalias() = w * db;
        g_local(a, 0) += 0.5 * (wdb[a].trace() - binv_nu.dot(db * binv_nu));
      }
      for (int a = 0; a < m; ++a) {
        for (int b = 0; b <= a; ++b) {
          const double t = 0.5 * (wdb[a].array() * wdb[b].transpose().array()).sum();
          m_local(a, b) += t;
          if (b != a) m_local(b, a) += t;
        }
      }
    }
    for (int a = 0; a < m; ++a) {
      const int ga = GlobalIndex(s, a);
      (*gradient)[ga] += g_local(a, 0);
      for (int b = 0; b < m; ++b) (*information)(ga, GlobalIndex(s, b)) += m_local(a, b);
    }
  }

  // Accumulate for a constant B: with S = Σ_k ν_k ν_kᵀ and W = B⁻¹,
  //   g_a = Σ_k ∂_a ν_kᵀ W ν_k − ½ tr(W ∂_a B W S) + ½ N tr(W ∂_a B),
  //   M_ab = Σ_k ∂_a ν_kᵀ W ∂_b ν_k + ½ N tr(W ∂_a B W ∂_b B).
  void AccumulateSteady(size_t s, const SegmentRun& run, Eigen::VectorXd* gradient,
                        Eigen::MatrixXd* information) {
    const int count = segments[s].num_samples();
    const int m = NumDirections(s);
    Eigen::LLT<Eigen::MatrixXd> llt(run.covariances[0]);
    const Eigen::MatrixXd w = llt.solve(Eigen::MatrixXd::Identity(ny, ny));
    const Eigen::MatrixXd wnu = w * run.innovations;
    Eigen::MatrixXd sum_nu = run.innovations * run.innovations.transpose();
    Eigen::MatrixXd m_local = Eigen::MatrixXd::Zero(m, m);
    Eigen::VectorXd g_local = Eigen::VectorXd::Zero(m);
    // Whitened sensitivities L⁻¹ ∂ν_k, stacked: M = Σ_k (L⁻¹ ∂ν_k)ᵀ (L⁻¹ ∂ν_k).
    Eigen::MatrixXd white(static_cast<Eigen::Index>(count) * ny, m);
    for (int k = 0; k < count; ++k) {
      const auto dnu =
          run.innovation_sensitivities.middleRows(static_cast<Eigen::Index>(k) * ny, ny);
      g_local.noalias() += dnu.transpose() * wnu.col(k);
      white.middleRows(static_cast<Eigen::Index>(k) * ny, ny) = llt.matrixL().solve(dnu);
    }
    m_local.selfadjointView<Eigen::Lower>().rankUpdate(white.transpose());
    m_local = m_local.selfadjointView<Eigen::Lower>();
    std::vector<Eigen::MatrixXd> wdb(m);
    const Eigen::MatrixXd wsw = w * sum_nu * w;
    for (int a = 0; a < m; ++a) {
      wdb[a].noalias() = w * run.covariance_sens[a];
      g_local[a] +=
          0.5 * (count * wdb[a].trace() - (run.covariance_sens[a].array() * wsw.array()).sum());
    }
    for (int a = 0; a < m; ++a) {
      for (int b = 0; b <= a; ++b) {
        const double t = 0.5 * count * (wdb[a].array() * wdb[b].transpose().array()).sum();
        m_local(a, b) += t;
        if (b != a) m_local(b, a) += t;
      }
    }
    for (int a = 0; a < m; ++a) {
      const int ga = GlobalIndex(s, a);
      (*gradient)[ga] += g_local[a];
      for (int b = 0; b < m; ++b) (*information)(ga, GlobalIndex(s, b)) += m_local(a, b);
    }
  }

  bool Run(const Eigen::VectorXd& pv, bool derivatives, ExtendedFilterErrorEvaluation* out,
           std::string* message, bool keep_covariance_sensitivities) {
    Unpack(pv);
    const bool exact = ext.sensitivities == ExtendedFilterErrorOptions::Sensitivities::kExact;
    out->cost = 0.0;
    out->num_samples = 0;
    out->innovations.resize(segments.size());
    out->predicted_outputs.resize(segments.size());
    out->innovation_covariances.resize(segments.size());
    out->innovation_sensitivities.resize(derivatives ? segments.size() : 0);
    out->covariance_sensitivities.resize(keep_covariance_sensitivities ? segments.size() : 0);
    out->innovation_ratio_exceedances.assign(ny, 0);
    if (derivatives) {
      out->gradient.setZero(n);
      out->information.setZero(n, n);
    }
    double nis = 0.0;
    for (size_t s = 0; s < segments.size(); ++s) {
      SegmentRun& run = runs[s];
      if (!RunAny(s, derivatives && exact, &run, message)) return false;
      if (derivatives && !exact && !DifferenceSegment(s, pv, &run, message)) return false;
      out->cost += run.cost;
      nis += run.nis_sum;
      out->num_samples += segments[s].num_samples();
      for (int i = 0; i < ny; ++i) out->innovation_ratio_exceedances[i] += run.exceedances[i];
      out->innovations[s] = run.innovations;
      out->predicted_outputs[s] = run.outputs;
      out->innovation_covariances[s] = run.covariances;
      if (!derivatives) continue;
      Accumulate(s, run, &out->gradient, &out->information);
      const int m = NumDirections(s);
      const int count = segments[s].num_samples();
      Eigen::MatrixXd& sens = out->innovation_sensitivities[s];
      sens.setZero(static_cast<Eigen::Index>(count) * ny, n);
      for (int d = 0; d < m; ++d) sens.col(GlobalIndex(s, d)) = run.innovation_sensitivities.col(d);
      if (keep_covariance_sensitivities) {
        std::vector<Eigen::MatrixXd>& cs = out->covariance_sensitivities[s];
        cs.assign(static_cast<size_t>(count) * n, Eigen::MatrixXd::Zero(ny, ny));
        for (int k = 0; k < count; ++k) {
          for (int d = 0; d < m; ++d) {
            cs[static_cast<size_t>(k) * n + GlobalIndex(s, d)] =
                run.covariance_sens[run.steady ? d : static_cast<size_t>(k) * m + d];
          }
        }
      }
    }
    out->mean_normalised_innovation_squared = nis / std::max(out->num_samples, 1);
    if (derivatives && (!out->gradient.allFinite() || !out->information.allFinite())) {
      int bad = 0;
      for (int a = 0; a < n; ++a) {
        if (!std::isfinite(out->gradient[a]) || !out->information.col(a).allFinite()) {
          bad = a;
          break;
        }
      }
      *message =
          "the filter-error derivatives with respect to '" + labels[bad] + "' are not finite";
      return false;
    }
    return true;
  }

  // Likelihood interface for MinimizeGaussNewton.
  int num_variables() const override { return n; }
  bool Evaluate(const Eigen::VectorXd& pv, bool derivatives, LikelihoodPoint* out,
                std::string* message) override {
    if (!Run(pv, derivatives, &scratch, message, false)) return false;
    out->cost = scratch.cost;
    // NaN: the optimiser's det R stopping rule is FVSysID's for a relaxed R; here R is a
    // variable (held or estimated), and the run stops on the Newton decrement.
    out->noise_determinant = kNaN;
    if (derivatives) {
      out->gradient = scratch.gradient;
      out->information = scratch.information;
    }
    return true;
  }
  ExtendedFilterErrorEvaluation scratch;

  // Start-up relaxation of the free σ_i at the start values of the other variables, by
  // moment matching: the innovation variance of a consistent filter is
  // E[ν_i²] = (C P⁻ Cᵀ)_ii + R_ii, so R_ii ← mean_k ν_ik² − mean_k (B_k − R)_ii, only
  // upwards (at most 10² per pass), repeated until ln σ moves by less than 10⁻³.
  // Gauss-Newton on ln σ takes steps ½(s²/σ² − 1): from a σ far below the innovations'
  // spread it overshoots by orders of magnitude, which this prevents. Downwards the step is
  // at least −½ and safe; there moment matching would be wrong where the filter's own
  // C P⁻ Cᵀ already exceeds the spread (too much process noise at the start), driving R
  // to 0, so Gauss-Newton, which moves F and R together, is left to it. Returns the
  // passes taken.
  int RelaxStartNoise() {
    if (free_sigma.empty() || ext.start_relaxation_passes == 0) return 0;
    const int nt = static_cast<int>(free_theta.size() + free_f.size());
    ExtendedFilterErrorEvaluation e;
    std::string message;
    int pass = 0;
    for (; pass < ext.start_relaxation_passes; ++pass) {
      if (!Run(start, false, &e, &message, false)) break;
      Eigen::VectorXd nu2 = Eigen::VectorXd::Zero(ny), cpc = Eigen::VectorXd::Zero(ny);
      for (size_t s = 0; s < e.innovations.size(); ++s) {
        nu2 += e.innovations[s].rowwise().squaredNorm();
        for (const Eigen::MatrixXd& b : e.innovation_covariances[s]) cpc += b.diagonal();
      }
      const double count = std::max(e.num_samples, 1);
      double moved = 0.0;
      for (size_t a = 0; a < free_sigma.size(); ++a) {
        const int i = free_sigma[a];
        const double r = sigma[i] * sigma[i];
        const double mean_nu2 = nu2[i] / count, mean_cpc = cpc[i] / count - r;
        const double r_new = std::min(std::max(mean_nu2 - mean_cpc, r), 1e2 * r);
        if (!(r_new > 0.0) || !std::isfinite(r_new)) continue;
        const double rho = 0.5 * std::log(r_new);
        moved = std::max(moved, std::abs(rho - start[nt + static_cast<int>(a)]));
        start[nt + static_cast<int>(a)] = rho;
      }
      if (moved < 1e-3) {
        ++pass;
        break;
      }
    }
    Unpack(start);
    return pass;
  }

  EstimationSummary Estimate(std::chrono::steady_clock::time_point started);
};

ExtendedFilterErrorProblem::ExtendedFilterErrorProblem(const Model& model,
                                                       const ParameterSet& parameters,
                                                       const ParameterSet& process_noise,
                                                       std::vector<Segment> segments,
                                                       const FilterErrorOptions& options)
    : impl_(
          std::make_unique<Impl>(model, parameters, process_noise, std::move(segments), options)) {}
ExtendedFilterErrorProblem::~ExtendedFilterErrorProblem() = default;
Likelihood& ExtendedFilterErrorProblem::likelihood() { return *impl_; }
int ExtendedFilterErrorProblem::num_variables() const { return impl_->n; }
const Eigen::VectorXd& ExtendedFilterErrorProblem::start() const { return impl_->start; }
const Eigen::VectorXd& ExtendedFilterErrorProblem::lower() const { return impl_->lower; }
const Eigen::VectorXd& ExtendedFilterErrorProblem::upper() const { return impl_->upper; }
const std::vector<std::string>& ExtendedFilterErrorProblem::labels() const { return impl_->labels; }
bool ExtendedFilterErrorProblem::Evaluate(const Eigen::VectorXd& p, bool derivatives,
                                          ExtendedFilterErrorEvaluation* out, std::string* message,
                                          bool covariance_sensitivities) {
  std::string local;
  return impl_->Run(p, derivatives, out, message ? message : &local, covariance_sensitivities);
}

EstimationSummary ExtendedFilterErrorProblem::Impl::Estimate(
    std::chrono::steady_clock::time_point started) {
  const ModelSignature& sig = model.signature();
  RelaxStartNoise();
  GaussNewtonSummary gn = MinimizeGaussNewton(*this, start, lower, upper, priors, ext.optimizer);

  EstimationSummary out;
  out.method = "filter error";
  out.termination = gn.termination;
  out.message = gn.message;
  out.iterations = gn.iterations;
  out.initial_cost = gn.initial_cost;
  out.final_cost = gn.final_cost;
  out.log = gn.log;
  out.free_labels = labels;
  out.output_names = sig.outputs;
  for (const Segment& s : segments) out.segment_names.push_back(s.name);
  auto finish = [&] {
    out.wall_time_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    if (!out.converged()) out.warnings.push_back("the estimator did not converge: " + out.message);
    return out;
  };

  // F enters as F Fᵀ: F with a column's sign changed is the same point. Report f_jj ≥ 0
  // where every element of the column is free and its bounds allow the flip.
  const int nf = process_noise.size();
  for (int col = 0; col < nx && gn.solution.size() == n; ++col) {
    std::vector<int> vars;
    bool flippable = true;
    double diagonal = 0.0;
    for (int e = 0; e < nf; ++e) {
      if (f_element[e].second != col) continue;
      const auto at = std::find(free_f.begin(), free_f.end(), e);
      const int var = static_cast<int>(free_theta.size() + (at - free_f.begin()));
      if (at == free_f.end()) {
        flippable = flippable && process_noise[e].value == 0.0;
        continue;
      }
      if (f_element[e].first == col) diagonal = gn.solution[var];
      const double flipped = -gn.solution[var];
      flippable = flippable && flipped >= lower[var] && flipped <= upper[var];
      vars.push_back(var);
    }
    if (diagonal < 0.0 && flippable) {
      for (int var : vars) gn.solution[var] = -gn.solution[var];
    }
  }
  // Re-evaluate at the solution for its innovations, R and information.
  ExtendedFilterErrorEvaluation e;
  std::string message;
  const bool final_ok = gn.termination != TerminationType::kModelFailure &&
                        Run(gn.solution, true, &e, &message, false);
  Unpack(gn.solution.size() == n ? gn.solution : start);

  std::vector<int> row_of(n);
  for (int j = 0; j < np; ++j) {
    ParameterEstimate pe;
    pe.name = parameters[j].name;
    pe.start_value = parameters[j].value;
    pe.value = theta[j];
    pe.free = parameters[j].free;
    pe.lower = parameters[j].lower;
    pe.upper = parameters[j].upper;
    out.parameters.push_back(pe);
  }
  for (int i = 0; i < nf; ++i) {
    ParameterEstimate pe;
    pe.name = process_noise[i].name;
    pe.start_value = process_noise[i].value;
    pe.value = f[i];
    pe.free = process_noise[i].free;
    pe.lower = process_noise[i].lower;
    pe.upper = process_noise[i].upper;
    out.parameters.push_back(pe);
  }
  for (int i = 0; i < ny; ++i) {
    ParameterEstimate pe;
    pe.name = "ln_sigma[" + sig.outputs[i] + "]";
    pe.value = std::log(sigma[i]);
    pe.free = ext.measurement_noise_free.empty() || ext.measurement_noise_free[i];
    out.parameters.push_back(pe);
  }
  int v = 0;
  for (int j : free_theta) row_of[v++] = j;
  for (int i : free_f) row_of[v++] = np + i;
  for (int i : free_sigma) row_of[v++] = np + nf + i;
  for (int v2 = 0; v2 < num_global; ++v2) {
    out.parameters[row_of[v2]].start_value = start[v2];
  }
  for (size_t s = 0; s < segments.size(); ++s) {
    for (int i = 0; i < nx; ++i) {
      ParameterEstimate pe;
      pe.kind = ParameterEstimate::Kind::kInitialState;
      pe.name = sig.states[i];
      pe.segment = segments[s].name;
      pe.start_value = segments[s].initial_state[i];
      pe.value = x0[s][i];
      pe.free = !segments[s].initial_state_free.empty() && segments[s].initial_state_free[i];
      out.initial_states.push_back(pe);
    }
  }
  auto estimate_for = [&](int var) -> ParameterEstimate& {
    if (var < num_global) return out.parameters[row_of[var]];
    for (size_t s = segments.size(); s-- > 0;) {
      if (var >= x0_offset[s]) {
        return out.initial_states[s * nx + free_x0[s][var - x0_offset[s]]];
      }
    }
    return out.parameters.front();  // unreachable
  };
  if (!final_ok) {
    if (out.message.empty() || gn.termination != TerminationType::kModelFailure) {
      out.message += (out.message.empty() ? "" : "; ") + message;
    }
    return finish();
  }
  LikelihoodPoint final_point;
  final_point.gradient = e.gradient;
  final_point.information = e.information;
  AddPriors(priors, gn.solution, true, &final_point);

  out.noise_covariance = Eigen::MatrixXd(sigma.cwiseAbs2().asDiagonal());
  out.noise_determinant = sigma.cwiseAbs2().prod();
  out.model_outputs = e.predicted_outputs;
  out.num_samples = e.num_samples;
  out.information = final_point.information;

  std::vector<int> live;
  for (int a = 0; a < n; ++a) {
    if (!gn.at_bound[a]) {
      live.push_back(a);
    } else {
      estimate_for(a).at_bound = true;
      out.warnings.push_back("'" + labels[a] + "' is held at its " +
                             (gn.solution[a] <= lower[a] ? "lower" : "upper") + " bound " +
                             std::to_string(gn.solution[a]) + "; its σ is not reported");
    }
  }
  const int ml = static_cast<int>(live.size());
  out.information_size = ml;
  Eigen::MatrixXd reduced(ml, ml);
  for (int a = 0; a < ml; ++a) {
    for (int b = 0; b < ml; ++b) reduced(a, b) = final_point.information(live[a], live[b]);
  }
  const InformationInverse inverse = InvertInformation(reduced, ext.optimizer.rank_threshold);
  out.covariance = Eigen::MatrixXd::Zero(n, n);
  std::vector<std::string> live_labels;
  for (int a : live) live_labels.push_back(labels[a]);
  if (!inverse.ok) {
    out.warnings.push_back("information matrix could not be inverted: " + inverse.message);
  } else {
    for (int a = 0; a < ml; ++a) {
      for (int b = 0; b < ml; ++b) out.covariance(live[a], live[b]) = inverse.covariance(a, b);
    }
    out.information_rank = inverse.rank;
    std::vector<bool> unidentifiable(n, false);
    for (const Eigen::VectorXd& d : inverse.dropped_directions) {
      const std::string text = DescribeDirection(d, live_labels);
      out.dropped_directions.push_back(text);
      out.warnings.push_back("the data cannot determine the direction " + text);
      for (int a = 0; a < ml; ++a) {
        if (std::abs(d[a]) >= 0.1) unidentifiable[live[a]] = true;
      }
    }
    for (int a : live) {
      ParameterEstimate& pe = estimate_for(a);
      if (unidentifiable[a]) {
        pe.unidentifiable = true;
      } else {
        pe.cramer_rao_sigma = std::sqrt(out.covariance(a, a));
      }
    }
  }
  for (int a = 0; a < n; ++a) {
    if (gn.at_bound[a] || estimate_for(a).unidentifiable) {
      out.covariance.row(a).setZero();
      out.covariance.col(a).setZero();
    }
  }
  out.correlation = CorrelationFromCovariance(out.covariance);
  for (int a = 0; a < n; ++a) {
    for (int b = a + 1; b < n; ++b) {
      const double rho = out.correlation(a, b);
      if (std::isfinite(rho) && std::abs(rho) > options.correlation_warning) {
        estimate_for(a).highly_correlated = true;
        estimate_for(b).highly_correlated = true;
        char buffer[32];
        std::snprintf(buffer, sizeof(buffer), "%.3f", rho);
        out.high_correlations.push_back(labels[a] + " / " + labels[b] + ": " + buffer);
      }
    }
  }
  const double mean_nis = e.mean_normalised_innovation_squared;
  if (mean_nis > 2.0 * ny || mean_nis < 0.5 * ny) {
    std::ostringstream os;
    os << "the mean normalised innovation squared is " << mean_nis << " (expected " << ny
       << " for a consistent filter)";
    out.warnings.push_back(os.str());
  }
  for (int i = 0; i < ny; ++i) {
    std::vector<Eigen::VectorXd> measured, modelled;
    for (size_t s = 0; s < segments.size(); ++s) {
      measured.push_back(segments[s].measurements.row(i).transpose());
      modelled.push_back(e.predicted_outputs[s].row(i).transpose());
    }
    out.fit.push_back(ComputeOutputFit(sig.outputs[i], measured, modelled, options.fit_max_lag));
  }
  return finish();
}

EstimationSummary EstimateFilterError(const Model& model, const ParameterSet& parameters,
                                      const ParameterSet& process_noise,
                                      const std::vector<Segment>& segments,
                                      const FilterErrorOptions& options) {
  const auto started = std::chrono::steady_clock::now();
  if (EstimatesMeasurementNoise(options.filter)) {
    ExtendedFilterErrorProblem problem(model, parameters, process_noise, segments, options);
    return problem.impl_->Estimate(started);
  }
  FilterErrorProblem problem(model, parameters, process_noise, segments, options);
  FilterErrorProblem::Impl& impl = *problem.impl_;
  const int n = impl.n;
  const int ny = impl.ny;
  const ModelSignature& sig = model.signature();

  EstimationSummary out;
  out.method = "filter error";
  out.free_labels = impl.labels;
  out.output_names = sig.outputs;
  for (const Segment& s : segments) out.segment_names.push_back(s.name);

  auto finish_time = [&] {
    out.wall_time_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  };
  auto clamp = [&](Eigen::VectorXd* p) { *p = p->cwiseMax(impl.lower).cwiseMin(impl.upper); };

  // Initial R: the output-error innovations of the start point (K = 0), FVSysID's default.
  Eigen::VectorXd p = impl.start;
  FilterErrorEvaluation e;
  std::string message;
  std::vector<Eigen::MatrixXd> zero_gains(segments.size(), Eigen::MatrixXd::Zero(impl.nx, ny));
  if (!problem.Evaluate(p, false, &e, &message, &zero_gains) ||
      !(e.innovation_covariance.diagonal().array() > 0.0).all()) {
    out.termination = TerminationType::kModelFailure;
    out.message = message.empty() ? "the output-error innovation covariance is singular" : message;
    finish_time();
    return out;
  }
  problem.set_innovation_covariance(e.innovation_covariance);

  bool stop = false;
  auto record = [&](int iteration, const FilterErrorEvaluation& at, double relative, int halvings,
                    double relative_step) {
    IterationRecord r;
    r.iteration = iteration;
    r.cost = at.cost;
    r.noise_determinant = at.innovation_determinant;
    r.relative_change = relative;
    r.step_halvings = halvings;
    r.relative_step = relative_step;
    out.log.push_back(r);
    if (options.callback && !options.callback(r)) stop = true;
  };

  // The point's filter with its held R; the start point's cost is det R̂ of it.
  if (!problem.Evaluate(p, true, &e, &message)) {
    out.termination = TerminationType::kModelFailure;
    out.message = message;
    finish_time();
    return out;
  }
  out.initial_cost = e.cost;
  record(0, e, std::nan(""), 0, 0.0);
  double previous = e.innovation_determinant;
  int iteration = 0;
  out.termination = TerminationType::kMaxIterations;
  out.message = "the iteration cap was reached";
  Eigen::MatrixXd last_covariance, last_step_information;
  bool retried_after_stall = false;
  while (!stop) {
    if (iteration >= options.max_iterations) break;
    Eigen::VectorXd step;
    last_step_information = e.information;
    if (!SolveStep(e, options, &step, &last_covariance, &message)) {
      out.termination = TerminationType::kNumericalFailure;
      out.message = message;
      break;
    }
    const Eigen::VectorXd p_old = p;
    // The current evaluation is kept (moved, not copied) to restore it on failure.
    FilterErrorEvaluation e_old;
    std::swap(e_old, e);
    p = p_old + step;
    clamp(&p);
    ++iteration;
    // Step halving on det R̂ with the held R.
    int halvings = 0;
    bool ok = problem.Evaluate(p, false, &e, &message);
    while (!ok || e.innovation_determinant > previous) {
      if (halvings == options.max_step_halvings) break;
      p = 0.5 * (p + p_old);
      ++halvings;
      ok = problem.Evaluate(p, false, &e, &message);
    }
    if (!ok || e.innovation_determinant > previous) {
      p = p_old;
      e = std::move(e_old);
      --iteration;
      // Once R is being estimated, a stall usually means the held R is no longer the
      // innovation covariance R̂ of the point (the F compensation moved it). With R = R̂(p)
      // exactly, any decrease of J is a decrease of det R̂ (min_R J = ½N(n_y + ln det R̂)),
      // so one fresh Gauss-Newton step from there is tried before the run gives up.
      const bool estimating_r = options.compensation_start_iteration == 0 ||
                                iteration + 1 >= options.compensation_start_iteration;
      if (estimating_r && !retried_after_stall && ok) {
        retried_after_stall = true;
        problem.set_innovation_covariance(e.innovation_covariance);
        if (!problem.Evaluate(p, true, &e, &message)) {
          out.termination = TerminationType::kNumericalFailure;
          out.message = message;
          break;
        }
        previous = e.innovation_determinant;
        continue;
      }
      out.termination = TerminationType::kNoDescent;
      out.message = "no improvement of det R after " + std::to_string(halvings) + " step halvings" +
                    (ok ? "" : ": " + message);
      break;
    }
    retried_after_stall = false;
    impl.ParkSensitivities(&e_old);  // its buffers serve the next evaluation
    double relative_step = 0.0;
    for (int v = 0; v < n; ++v) {
      relative_step =
          std::max(relative_step, std::abs(p[v] - p_old[v]) / std::max(std::abs(p_old[v]), 1e-8));
    }
    const double relative = RelativeChange(e.innovation_determinant, previous);
    const int start_r = options.compensation_start_iteration;
    const bool relaxing = start_r == 0 || iteration >= start_r;
    if (relaxing && relative < options.noise_determinant_tolerance) {
      if (!problem.Evaluate(p, true, &e, &message)) {
        out.termination = TerminationType::kNumericalFailure;
        out.message = message;
        break;
      }
      record(iteration, e, relative, halvings, relative_step);
      out.termination = TerminationType::kConverged;
      out.message = "relative change of det R below the tolerance";
      break;
    }
    previous = e.innovation_determinant;
    if (relaxing) {
      // R ← R̂ and, with compensation, F adjusted for the new R; up to two halvings of
      // the F change and then a restore when det R̂ rises (FVSysID's ml_fem2).
      const Eigen::MatrixXd r_old = problem.innovation_covariance();
      const Eigen::MatrixXd r_new = e.innovation_covariance;
      const Eigen::VectorXd p_before = p;
      if (start_r > 0) impl.CompensateProcessNoise(&p, e.output_matrices.front(), r_old, r_new);
      clamp(&p);
      problem.set_innovation_covariance(r_new);
      ok = problem.Evaluate(p, true, &e, &message);
      int f_halvings = 0;
      while (!ok || e.innovation_determinant > previous) {
        ++f_halvings;
        if (f_halvings < 3) {
          p = 0.5 * (p + p_before);
        } else if (f_halvings == 3) {
          p = p_before;
          problem.set_innovation_covariance(r_old);
        } else {
          break;
        }
        ok = problem.Evaluate(p, true, &e, &message);
      }
      if (!ok) {
        out.termination = TerminationType::kNumericalFailure;
        out.message = message;
        break;
      }
    } else if (!problem.Evaluate(p, true, &e, &message)) {
      out.termination = TerminationType::kNumericalFailure;
      out.message = message;
      break;
    }
    // The next step is judged against the point as it stands now (after the F
    // compensation, with the new R), as in ml_fem2.
    previous = e.innovation_determinant;
    record(iteration, e, relative, halvings, relative_step);
    if (stop) {
      out.termination = TerminationType::kUserStopped;
      out.message = "stopped by the iteration callback";
    }
  }
  out.iterations = iteration;
  out.final_cost = e.cost;

  // Estimates table: model parameters, then the process-noise elements.
  impl.Unpack(p);
  const int npf = static_cast<int>(impl.free_theta.size());
  std::vector<int> row_of(n);
  for (int j = 0; j < impl.np; ++j) {
    ParameterEstimate pe;
    pe.name = parameters[j].name;
    pe.start_value = parameters[j].value;
    pe.value = impl.theta[j];
    pe.free = parameters[j].free;
    pe.lower = parameters[j].lower;
    pe.upper = parameters[j].upper;
    out.parameters.push_back(pe);
  }
  for (int i = 0; i < impl.nx; ++i) {
    ParameterEstimate pe;
    pe.name = process_noise[i].name;
    pe.start_value = process_noise[i].value;
    pe.value = impl.f[i];
    pe.free = process_noise[i].free;
    pe.lower = process_noise[i].lower;
    pe.upper = process_noise[i].upper;
    out.parameters.push_back(pe);
  }
  for (int v = 0; v < n; ++v) {
    row_of[v] = v < npf ? impl.free_theta[v] : impl.np + impl.free_f[v - npf];
  }
  for (size_t s = 0; s < segments.size(); ++s) {
    for (int i = 0; i < impl.nx; ++i) {
      ParameterEstimate pe;
      pe.kind = ParameterEstimate::Kind::kInitialState;
      pe.name = sig.states[i];
      pe.segment = segments[s].name;
      pe.start_value = pe.value = segments[s].initial_state[i];
      out.initial_states.push_back(pe);
    }
  }
  if (out.termination == TerminationType::kModelFailure || e.information.rows() != n) {
    finish_time();
    return out;
  }
  out.noise_covariance = e.innovation_covariance;
  out.noise_determinant = e.innovation_determinant;
  out.model_outputs = e.predicted_outputs;
  out.num_samples = e.num_samples;
  if (options.covariance_point == FilterErrorOptions::CovariancePoint::kLastStep &&
      last_step_information.rows() == n) {
    e.information = last_step_information;
  }
  out.information = e.information;
  out.information_size = n;
  const InformationInverse inverse = InvertInformation(e.information, options.rank_threshold);
  out.covariance = Eigen::MatrixXd::Zero(n, n);
  if (!inverse.ok) {
    out.warnings.push_back("information matrix could not be inverted: " + inverse.message);
  } else {
    out.covariance = inverse.covariance;
    out.information_rank = inverse.rank;
    std::vector<bool> unidentifiable(n, false);
    for (const Eigen::VectorXd& d : inverse.dropped_directions) {
      const std::string text = DescribeDirection(d, impl.labels);
      out.dropped_directions.push_back(text);
      out.warnings.push_back("the data cannot determine the direction " + text);
      for (int a = 0; a < n; ++a) {
        if (std::abs(d[a]) >= 0.1) unidentifiable[a] = true;
      }
    }
    for (int v = 0; v < n; ++v) {
      ParameterEstimate& pe = out.parameters[row_of[v]];
      if (unidentifiable[v]) {
        pe.unidentifiable = true;
        out.covariance.row(v).setZero();
        out.covariance.col(v).setZero();
      } else {
        pe.cramer_rao_sigma = std::sqrt(out.covariance(v, v));
      }
    }
  }
  out.correlation = CorrelationFromCovariance(out.covariance);
  for (int a = 0; a < n; ++a) {
    for (int b = a + 1; b < n; ++b) {
      const double rho = out.correlation(a, b);
      if (std::isfinite(rho) && std::abs(rho) > options.correlation_warning) {
        out.parameters[row_of[a]].highly_correlated = true;
        out.parameters[row_of[b]].highly_correlated = true;
        char buffer[32];
        std::snprintf(buffer, sizeof(buffer), "%.3f", rho);
        out.high_correlations.push_back(impl.labels[a] + " / " + impl.labels[b] + ": " + buffer);
      }
    }
  }
  for (size_t s = 0; s < segments.size(); ++s) {
    for (int i = 0; i < impl.nx; ++i) {
      if (e.kc_diagonal[s][i] > 1.0 + 1e-9) {
        out.warnings.push_back("segment '" + segments[s].name + "': diag(KC) of state '" +
                               sig.states[i] + "' is " + std::to_string(e.kc_diagonal[s][i]) +
                               " > 1");
      }
    }
  }
  for (int i = 0; i < ny; ++i) {
    std::vector<Eigen::VectorXd> measured, modelled;
    for (size_t s = 0; s < segments.size(); ++s) {
      measured.push_back(segments[s].measurements.row(i).transpose());
      modelled.push_back(e.predicted_outputs[s].row(i).transpose());
    }
    out.fit.push_back(ComputeOutputFit(sig.outputs[i], measured, modelled, options.fit_max_lag));
  }
  if (!out.converged()) out.warnings.push_back("the estimator did not converge: " + out.message);
  finish_time();
  return out;
}

}  // namespace mlid
