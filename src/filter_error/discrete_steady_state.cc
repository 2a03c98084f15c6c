// SPDX-License-Identifier: Apache-2.0
#include "filter_error/problem.h"

namespace mlid {

// The steady-state filter of the exact DARE (Filter::kDiscreteSteadyState) on segment s:
// Φ = ∂Φ/∂x and C = ∂h/∂x at the segment's first sample, P the stabilising solution of
//   P = Φ P Φᵀ − Φ P Cᵀ (C P Cᵀ + R)⁻¹ C P Φᵀ + F Fᵀ Δt,
// B = C P Cᵀ + R and K = P Cᵀ B⁻¹ held over the segment. With `derivatives`, ∂P/∂p
// solves the Stein equation ∂P = Φ_c ∂P Φ_cᵀ + S (Φ_c = Φ (I − K C); the terms in ∂K
// cancel at the optimal gain), one solve per direction with one Schur factorisation.
bool ExtendedFilterErrorProblem::Impl::RunDiscreteSteadyStateSegment(size_t s, bool derivatives,
                                                                     SegmentRun* run,
                                                                     std::string* message) {
  const Segment& seg = segments[s];
  const int count = seg.num_samples();
  const int m = derivatives ? NumDirections(s) : 0;
  const int npf = static_cast<int>(free_theta.size());
  const int nff = static_cast<int>(free_f.size());
  const int nsf = static_cast<int>(free_sigma.size());
  const double dt = seg.sample_time_s;
  StartRun(count, m, SegmentRun::Covariance::kConstant, run);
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
  StepMap stepper(options.integrator, nx);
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
    return stepper.Step(*evaluator, at_seg, 0, th.data(), none.data(), &xx, ph, &fail_time);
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
    *message = Where(seg, 0) + ": the steady-state innovation covariance is not positive definite";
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
        if (!stein) stein = std::make_unique<LyapunovSolver>(LyapunovSolver::Kind::kDiscrete, phic);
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
    if (!stepper.Step(*evaluator, seg, k, theta.data(), derivatives ? dir_out.data() : none.data(),
                      &x, &xt, &fail_time)) {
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

}  // namespace mlid
