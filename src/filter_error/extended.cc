// SPDX-License-Identifier: Apache-2.0
// The time-varying filter (FilterErrorOptions::Filter::kExtended): the continuous-discrete
// EKF on one segment, differentiated in forward mode along the segment's directions, and
// the same recursion with K = 0 and B = R (output error) that gives σ its start values.
#include <sstream>

#include "filter_error/problem.h"

namespace mlid {

// The working set of one EKF run: sized once, then advanced sample by sample by
// Measure → UpdateDerivatives → Correct → Predict.
struct ExtendedFilterErrorProblem::Impl::EkfRun {
  EkfRun(Impl& impl, size_t s, bool derivatives, SegmentRun* run);
  bool Run(std::string* message);
  bool Measure(int k, std::string* message);
  bool UpdateDerivatives(int k, std::string* message);
  bool Correct(int k, std::string* message);
  bool Predict(int k, std::string* message);
  bool TransitionDerivatives(int k, const Eigen::VectorXd& x_corrected, std::string* message);
  double EpsilonFor(const Eigen::MatrixXd& tangent, int d, const Eigen::VectorXd& at) const;
  void PerturbTheta(int d, double eps);

  Impl& impl;
  const Segment& seg;
  SegmentRun* run;
  const bool derivatives;
  const int nx, ny, count, m, npf, nff, nsf;
  const double dt;
  // Forward differences reuse the Jacobians at the point (C_k and Φ_k, computed anyway).
  const bool forward;
  const double step;
  // Parameter directions of the tangent calls: θ_j is column d (outputs) or nx + d
  // (the stacked [I | X] of the prediction).
  // Without derivatives (m = 0) no parameter has a column: a direction ≥ the tangent's
  // width would be written past its end.
  std::vector<int> dir_out, dir_pred, none;
  const Eigen::VectorXd r;
  // Deleted samples: whether the segment has any, and R of sample k's update, whose
  // deleted outputs have R_ii = 1 with their rows of C, ν and ∂ν set to 0.
  const bool deletes;
  Eigen::VectorXd rk;
  const Eigen::MatrixXd identity;
  Eigen::VectorXd x, y, nu_k, binv_nu, xp, xm, yp, ym;
  Eigen::MatrixXd p, c, b, w, kg, l, pf;
  Eigen::MatrixXd cp, cm, big, phi, tp, tm;
  Eigen::MatrixXd xt, yt, nut;
  std::vector<Eigen::MatrixXd> dp, dc, dk, dpf, dphi;
  Eigen::VectorXd theta_p, theta_m;
  Eigen::LLT<Eigen::MatrixXd> llt;
  std::vector<int> run_length;
  StepMap stepper, curvature_stepper;
  ModelPoint point;
  ModelJacobians jac;
  const double t0;
};

ExtendedFilterErrorProblem::Impl::EkfRun::EkfRun(Impl& im, size_t s, bool with_derivatives,
                                                 SegmentRun* segment_run)
    : impl(im),
      seg(im.segments[s]),
      run(segment_run),
      derivatives(with_derivatives),
      nx(im.nx),
      ny(im.ny),
      count(seg.num_samples()),
      m(with_derivatives ? im.NumDirections(s) : 0),
      npf(static_cast<int>(im.free_theta.size())),
      nff(static_cast<int>(im.free_f.size())),
      nsf(static_cast<int>(im.free_sigma.size())),
      dt(seg.sample_time_s),
      forward(im.ext.curvature_difference ==
              ExtendedFilterErrorOptions::CurvatureDifference::kForward),
      step(forward ? im.ext.forward_curvature_step : im.ext.curvature_step),
      dir_out(im.np, -1),
      dir_pred(im.np, -1),
      none(im.np, -1),
      r(im.sigma.cwiseAbs2()),
      deletes(filter_error::DeletesSamples(seg)),
      rk(r),
      identity(Eigen::MatrixXd::Identity(nx, nx)),
      x(im.x0[s]),
      y(ny),
      nu_k(ny),
      binv_nu(ny),
      xp(nx),
      xm(nx),
      yp(ny),
      ym(ny),
      p(im.p0),
      c(ny, nx),
      b(ny, ny),
      w(ny, ny),
      kg(nx, ny),
      l(nx, nx),
      pf(nx, nx),
      cp(ny, nx),
      cm(ny, nx),
      big(nx, nx + m),
      phi(nx, nx),
      tp(nx, nx),
      tm(nx, nx),
      xt(Eigen::MatrixXd::Zero(nx, m)),
      yt(ny, m),
      nut(ny, m),
      dp(m, Eigen::MatrixXd::Zero(nx, nx)),
      dc(m),
      dk(m),
      dpf(m),
      dphi(m),
      theta_p(im.theta),
      theta_m(im.theta),
      llt(ny),
      run_length(ny, 0),
      stepper(im.options.integrator, nx),
      curvature_stepper(im.options.integrator, nx),
      t0(seg.time_s[0]) {
  impl.StartRun(count, m, SegmentRun::Covariance::kPerSample, run);
  for (int v = 0; v < npf && derivatives; ++v) {
    dir_out[impl.free_theta[v]] = v;
    dir_pred[impl.free_theta[v]] = nx + v;
  }
  for (size_t a = 0; a < impl.free_x0[s].size() && derivatives; ++a) {
    xt(impl.free_x0[s][a], impl.num_global + static_cast<int>(a)) = 1.0;
  }
  point.constants = seg.constants.size() ? seg.constants.data() : nullptr;
}

// The relative size of a direction: the perturbation ε (X_d, e_d) has its largest
// component change equal to `step` relative to max(|value|, 1).
double ExtendedFilterErrorProblem::Impl::EkfRun::EpsilonFor(const Eigen::MatrixXd& tangent, int d,
                                                            const Eigen::VectorXd& at) const {
  double scale = 0.0;
  for (int i = 0; i < nx; ++i) {
    scale = std::max(scale, std::abs(tangent(i, d)) / std::max(std::abs(at[i]), 1.0));
  }
  if (d < npf) {
    scale = std::max(scale, 1.0 / std::max(std::abs(impl.theta[impl.free_theta[d]]), 1.0));
  }
  return scale > 0.0 ? step / scale : 0.0;
}

void ExtendedFilterErrorProblem::Impl::EkfRun::PerturbTheta(int d, double eps) {
  theta_p = impl.theta;
  theta_m = impl.theta;
  if (d < npf) {
    theta_p[impl.free_theta[d]] += eps;
    theta_m[impl.free_theta[d]] -= eps;
  }
}

bool ExtendedFilterErrorProblem::Impl::EkfRun::Run(std::string* message) {
  for (int k = 0; k < count; ++k) {
    if (!Measure(k, message)) return false;
    if (derivatives && !UpdateDerivatives(k, message)) return false;
    if (!Correct(k, message)) return false;
    if (k + 1 == count) break;
    if (!Predict(k, message)) return false;
  }
  return true;
}

// ν_k, C_k and B_k = C_k P_k⁻ C_kᵀ + R at sample k, the sample's likelihood term, and the
// gain K_k = P_k⁻ C_kᵀ B_k⁻¹.
bool ExtendedFilterErrorProblem::Impl::EkfRun::Measure(int k, std::string* message) {
  point.time_s = seg.time_s[k] - t0;
  point.input = seg.inputs.col(k).data();
  point.state = x.data();
  point.parameters = impl.theta.data();
  jac.wrt_state = c.data();
  if (!impl.evaluator->Outputs(point, y.data(), jac) ||
      (derivatives &&
       !impl.evaluator->OutputsTangent(point, xt.data(), dir_out.data(), m, y.data(), yt.data()))) {
    *message = impl.Where(seg, k) + ": the output equations gave a non-finite value";
    return false;
  }
  nu_k = seg.measurements.col(k) - y;
  if (deletes) {
    // The update uses the outputs present at k only. A deleted output o gets C_o = 0,
    // ν_o = 0 and R_oo = 1: B is then block-diagonal with B_oo = 1, K's column o is 0,
    // and the sample's term ½ (νᵀ B⁻¹ ν + ln det B) is that of the present outputs
    // alone (docs/filter-error-ekf.md, "Deleted samples").
    rk = r;
    for (int o = 0; o < ny; ++o) {
      if (filter_error::Used(seg, o, k)) continue;
      c.row(o).setZero();
      nu_k[o] = 0.0;
      rk[o] = 1.0;
      if (derivatives) yt.row(o).setZero();
    }
  }
  run->outputs.col(k) = y;
  run->innovations.col(k) = nu_k;
  b.noalias() = c * p * c.transpose();
  b.diagonal() += rk;
  llt.compute(b);
  if (llt.info() != Eigen::Success || !b.allFinite()) {
    int worst = 0;
    b.diagonal().minCoeff(&worst);
    *message = impl.Where(seg, k) +
               ": the filter diverged: the innovation covariance is not "
               "positive definite (channel '" +
               impl.model.signature().outputs[worst] + "')";
    return false;
  }
  binv_nu = llt.solve(nu_k);
  if (!impl.ScoreSample(seg, k, nu_k, b, nu_k.dot(binv_nu),
                        2.0 * llt.matrixLLT().diagonal().array().log().sum(), &run_length, run,
                        message)) {
    return false;
  }
  w = llt.solve(Eigen::MatrixXd::Identity(ny, ny));
  kg.noalias() = p * c.transpose() * w;
  return true;
}

// ∂ν_k, ∂C_k (differences of the exact Jacobian along each direction), ∂B_k and ∂K_k.
bool ExtendedFilterErrorProblem::Impl::EkfRun::UpdateDerivatives(int k, std::string* message) {
  nut = -yt;
  run->innovation_sensitivities.middleRows(static_cast<Eigen::Index>(k) * ny, ny) = nut;
  for (int d = 0; d < m; ++d) {
    const double eps = EpsilonFor(xt, d, x);
    if (eps > 0.0) {
      PerturbTheta(d, eps);
      xp = x + eps * xt.col(d);
      point.state = xp.data();
      point.parameters = theta_p.data();
      jac.wrt_state = cp.data();
      bool ok = impl.evaluator->Outputs(point, yp.data(), jac);
      if (!forward) {
        xm = x - eps * xt.col(d);
        point.state = xm.data();
        point.parameters = theta_m.data();
        jac.wrt_state = cm.data();
        ok = ok && impl.evaluator->Outputs(point, ym.data(), jac);
      }
      if (!ok) {
        *message = impl.Where(seg, k) + ": the output Jacobian cannot be evaluated";
        return false;
      }
      dc[d] = forward ? Eigen::MatrixXd((cp - c) / eps) : Eigen::MatrixXd((cp - cm) / (2.0 * eps));
      for (int o = 0; o < ny && deletes; ++o) {
        if (!filter_error::Used(seg, o, k)) dc[d].row(o).setZero();
      }
    } else {
      dc[d].setZero(ny, nx);
    }
    Eigen::MatrixXd& db = run->covariance_sens[static_cast<size_t>(k) * m + d];
    const Eigen::MatrixXd dcpct = dc[d] * p * c.transpose();
    db.noalias() = c * dp[d] * c.transpose();
    db += dcpct + dcpct.transpose();
    const int sigma_d = d - npf - nff;
    if (sigma_d >= 0 && sigma_d < nsf) {
      const int i = impl.free_sigma[sigma_d];
      if (filter_error::Used(seg, i, k)) db(i, i) += 2.0 * r[i];
    }
    dk[d].noalias() = (dp[d] * c.transpose() + p * dc[d].transpose() - kg * db) * w;
  }
  return true;
}

// x̂_k = x̂_k⁻ + K ν and the Joseph update of P, with their derivatives.
bool ExtendedFilterErrorProblem::Impl::EkfRun::Correct(int k, std::string* message) {
  x.noalias() += kg * nu_k;
  l = identity;
  l.noalias() -= kg * c;
  pf.noalias() = l * p * l.transpose();
  pf.noalias() += kg * rk.asDiagonal() * kg.transpose();
  if (derivatives) {
    for (int d = 0; d < m; ++d) {
      xt.col(d).noalias() += dk[d] * nu_k + kg * nut.col(d);
      const Eigen::MatrixXd dl = -(dk[d] * c + kg * dc[d]);
      Eigen::MatrixXd t = dl * p * l.transpose() + dk[d] * rk.asDiagonal() * kg.transpose();
      dpf[d].noalias() = l * dp[d] * l.transpose();
      dpf[d] += t + t.transpose();
      const int sigma_d = d - npf - nff;
      if (sigma_d >= 0 && sigma_d < nsf) {
        const int i = impl.free_sigma[sigma_d];
        if (filter_error::Used(seg, i, k)) {
          dpf[d].noalias() += (2.0 * r[i]) * kg.col(i) * kg.col(i).transpose();
        }
      }
    }
  }
  if (!x.allFinite() || !pf.allFinite()) {
    *message = impl.Where(seg, k) + ": the filter diverged: the corrected state is not finite";
    return false;
  }
  return true;
}

// Prediction: state, transition and tangents in one stacked RK pass, then
// P_{k+1}⁻ = Φ P Φᵀ + F Fᵀ Δt and its derivatives.
bool ExtendedFilterErrorProblem::Impl::EkfRun::Predict(int k, std::string* message) {
  double fail_time = kNaN;
  big.resize(nx, nx + m);
  big.leftCols(nx) = identity;
  if (m > 0) big.rightCols(m) = xt;
  const Eigen::VectorXd x_corrected = x;
  if (!stepper.Step(*impl.evaluator, seg, k, impl.theta.data(), dir_pred.data(), &x, &big,
                    &fail_time)) {
    std::ostringstream os;
    os << impl.Where(seg, k) << ": the state equations gave a non-finite value at t = " << fail_time
       << " s";
    *message = os.str();
    return false;
  }
  phi = big.leftCols(nx);
  if (derivatives) {
    if (!TransitionDerivatives(k, x_corrected, message)) return false;
    xt = big.rightCols(m);
  }
  p.noalias() = phi * pf * phi.transpose();
  p.noalias() += dt * impl.fm * impl.fm.transpose();
  if (derivatives) {
    for (int d = 0; d < m; ++d) {
      const Eigen::MatrixXd t = dphi[d] * pf * phi.transpose();
      dp[d].noalias() = phi * dpf[d] * phi.transpose();
      dp[d] += t + t.transpose();
      const int f_d = d - npf;
      if (f_d >= 0 && f_d < nff) impl.AddProcessNoiseDerivative(impl.free_f[f_d], dt, &dp[d]);
    }
  }
  p = 0.5 * (p + p.transpose());
  if (!x.allFinite() || !p.allFinite()) {
    *message = impl.Where(seg, k + 1) + ": the filter diverged: the predicted state is not finite";
    return false;
  }
  return true;
}

// ∂Φ_k along each direction, by differences of the transition of the perturbed point.
bool ExtendedFilterErrorProblem::Impl::EkfRun::TransitionDerivatives(
    int k, const Eigen::VectorXd& x_corrected, std::string* message) {
  double fail_time = kNaN;
  for (int d = 0; d < m; ++d) {
    const double eps = EpsilonFor(xt, d, x_corrected);
    if (eps > 0.0) {
      PerturbTheta(d, eps);
      xp = x_corrected + eps * xt.col(d);
      tp = identity;
      bool ok = curvature_stepper.Step(*impl.evaluator, seg, k, theta_p.data(), none.data(), &xp,
                                       &tp, &fail_time);
      if (!forward) {
        xm = x_corrected - eps * xt.col(d);
        tm = identity;
        ok = ok && curvature_stepper.Step(*impl.evaluator, seg, k, theta_m.data(), none.data(), &xm,
                                          &tm, &fail_time);
      }
      if (!ok) {
        *message = impl.Where(seg, k) + ": the state Jacobian cannot be evaluated";
        return false;
      }
      dphi[d] =
          forward ? Eigen::MatrixXd((tp - phi) / eps) : Eigen::MatrixXd((tp - tm) / (2.0 * eps));
    } else {
      dphi[d].setZero(nx, nx);
    }
  }
  return true;
}

// Runs the EKF on segment s at the current values; with `derivatives` the forward-mode
// derivative of every quantity along the segment's directions.
bool ExtendedFilterErrorProblem::Impl::RunExtendedSegment(size_t s, bool derivatives,
                                                          SegmentRun* run, std::string* message) {
  EkfRun ekf(*this, s, derivatives, run);
  return ekf.Run(message);
}

// The recursion with K = 0 and B = R: the output-error simulation from x_0, scored as
// the filter scores its innovations (no derivatives).
bool ExtendedFilterErrorProblem::Impl::RunOpenLoopSegment(size_t s, SegmentRun* run,
                                                          std::string* message) {
  const Segment& seg = segments[s];
  const int count = seg.num_samples();
  StartRun(count, 0, SegmentRun::Covariance::kPerSample, run);
  std::vector<int> none(np, -1);
  const Eigen::VectorXd r = sigma.cwiseAbs2();
  Eigen::VectorXd x = x0[s], y(ny), nu_k(ny), binv_nu(ny);
  Eigen::MatrixXd c(ny, nx), b(ny, ny), big(nx, nx);
  Eigen::LLT<Eigen::MatrixXd> llt(ny);
  std::vector<int> run_length(ny, 0);
  StepMap stepper(options.integrator, nx);
  ModelPoint point;
  point.constants = seg.constants.size() ? seg.constants.data() : nullptr;
  ModelJacobians jac;
  const double t0 = seg.time_s[0];
  for (int k = 0; k < count; ++k) {
    point.time_s = seg.time_s[k] - t0;
    point.input = seg.inputs.col(k).data();
    point.state = x.data();
    point.parameters = theta.data();
    jac.wrt_state = c.data();
    if (!evaluator->Outputs(point, y.data(), jac)) {
      *message = Where(seg, k) + ": the output equations gave a non-finite value";
      return false;
    }
    nu_k = seg.measurements.col(k) - y;
    b = r.asDiagonal();
    for (int o = 0; o < ny; ++o) {
      if (filter_error::Used(seg, o, k)) continue;
      nu_k[o] = 0.0;  // a deleted sample: as in EkfRun::Measure
      b(o, o) = 1.0;
    }
    run->outputs.col(k) = y;
    run->innovations.col(k) = nu_k;
    llt.compute(b);
    if (llt.info() != Eigen::Success || !b.allFinite()) {
      int worst = 0;
      b.diagonal().minCoeff(&worst);
      *message = Where(seg, k) +
                 ": the filter diverged: the innovation covariance is not "
                 "positive definite (channel '" +
                 model.signature().outputs[worst] + "')";
      return false;
    }
    binv_nu = llt.solve(nu_k);
    if (!ScoreSample(seg, k, nu_k, b, nu_k.dot(binv_nu),
                     2.0 * llt.matrixLLT().diagonal().array().log().sum(), &run_length, run,
                     message)) {
      return false;
    }
    if (k + 1 == count) break;
    double fail_time = kNaN;
    big.setZero(nx, 0);
    if (!stepper.Step(*evaluator, seg, k, theta.data(), none.data(), &x, &big, &fail_time)) {
      *message = Where(seg, k) + ": the state equations gave a non-finite value";
      return false;
    }
  }
  return true;
}

}  // namespace mlid
