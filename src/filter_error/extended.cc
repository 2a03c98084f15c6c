// SPDX-License-Identifier: Apache-2.0
#include "filter_error/problem.h"

namespace mlid {

// Runs the EKF on segment s at the current values; with `derivatives` the forward-mode
// derivative of every quantity along the segment's directions.
bool ExtendedFilterErrorProblem::Impl::RunSegment(size_t s, bool derivatives, SegmentRun* run,
                                                  std::string* message, bool output_error) {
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
  std::vector<Eigen::MatrixXd> dp(m, Eigen::MatrixXd::Zero(nx, nx)), dc(m), dk(m), dpf(m), dphi(m);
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
          dc[d] =
              forward ? Eigen::MatrixXd((cp - c) / eps) : Eigen::MatrixXd((cp - cm) / (2.0 * eps));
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
          bool ok =
              curvature_stepper.Step(seg, k, theta_p.data(), none.data(), nx, &xp, &tp, &fail_time);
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

}  // namespace mlid
