// SPDX-License-Identifier: Apache-2.0
#include "filter_error/steady_state.h"
#include "summary_builder.h"

namespace mlid {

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

// One run of ml_fem2's Gauss-Newton iteration with R relaxed: the current point, its
// evaluation and the stopping state.
struct FilterErrorProblem::Impl::Iteration {
  // What a Gauss-Newton step with halving came to.
  enum class Step { kTaken, kRetry, kStop };

  Iteration(Impl& im, FilterErrorProblem& pr, EstimationSummary* summary)
      : impl(im), problem(pr), options(im.options), out(*summary) {}
  bool Start();
  void Run();
  Step TakeStep(int* halvings, double* relative_step);
  bool Relax();
  void Summarize();
  void Record(double relative, int halvings, double relative_step);
  void Clamp(Eigen::VectorXd* x) const { *x = x->cwiseMax(impl.lower).cwiseMin(impl.upper); }
  void Fail(TerminationType why) {
    out.termination = why;
    out.message = message;
  }

  Impl& impl;
  FilterErrorProblem& problem;
  const FilterErrorOptions& options;
  EstimationSummary& out;
  Eigen::VectorXd p;
  FilterErrorEvaluation e;
  std::string message;
  bool stop = false;
  double previous = 0.0;
  int iteration = 0;
  Eigen::MatrixXd last_covariance, last_step_information;
  bool retried_after_stall = false;
};

void FilterErrorProblem::Impl::Iteration::Record(double relative, int halvings,
                                                 double relative_step) {
  IterationRecord r;
  r.iteration = iteration;
  r.cost = e.cost;
  r.noise_determinant = e.innovation_determinant;
  r.relative_change = relative;
  r.step_halvings = halvings;
  r.relative_step = relative_step;
  out.log.push_back(r);
  if (options.callback && !options.callback(r)) stop = true;
}

// Initial R: the output-error innovations of the start point (K = 0), FVSysID's default;
// then the start point's filter with that R held, whose det R̂ the first step must lower.
bool FilterErrorProblem::Impl::Iteration::Start() {
  p = impl.start;
  std::vector<Eigen::MatrixXd> zero_gains(impl.segments.size(),
                                          Eigen::MatrixXd::Zero(impl.nx, impl.ny));
  if (!problem.Evaluate(p, false, &e, &message, &zero_gains) ||
      !(e.innovation_covariance.diagonal().array() > 0.0).all()) {
    out.termination = TerminationType::kModelFailure;
    out.message = message.empty() ? "the output-error innovation covariance is singular" : message;
    return false;
  }
  problem.set_innovation_covariance(e.innovation_covariance);
  if (!problem.Evaluate(p, true, &e, &message)) {
    Fail(TerminationType::kModelFailure);
    return false;
  }
  out.initial_cost = e.cost;
  Record(std::nan(""), 0, 0.0);
  previous = e.innovation_determinant;
  out.termination = TerminationType::kMaxIterations;
  out.message = "the iteration cap was reached";
  return true;
}

void FilterErrorProblem::Impl::Iteration::Run() {
  while (!stop) {
    if (iteration >= options.max_iterations) break;
    int halvings = 0;
    double relative_step = 0.0;
    const Step taken = TakeStep(&halvings, &relative_step);
    if (taken == Step::kRetry) continue;
    if (taken == Step::kStop) break;
    const double relative = RelativeChange(e.innovation_determinant, previous);
    const int start_r = options.compensation_start_iteration;
    const bool relaxing = start_r == 0 || iteration >= start_r;
    if (relaxing && relative < options.noise_determinant_tolerance) {
      if (!problem.Evaluate(p, true, &e, &message)) {
        Fail(TerminationType::kNumericalFailure);
        break;
      }
      Record(relative, halvings, relative_step);
      out.termination = TerminationType::kConverged;
      out.message = "relative change of det R below the tolerance";
      break;
    }
    previous = e.innovation_determinant;
    if (relaxing) {
      if (!Relax()) break;
    } else if (!problem.Evaluate(p, true, &e, &message)) {
      Fail(TerminationType::kNumericalFailure);
      break;
    }
    // The next step is judged against the point as it stands now (after the F
    // compensation, with the new R), as in ml_fem2.
    previous = e.innovation_determinant;
    Record(relative, halvings, relative_step);
    if (stop) {
      out.termination = TerminationType::kUserStopped;
      out.message = "stopped by the iteration callback";
    }
  }
}

// A Gauss-Newton step from p with step halving on det R̂ with the held R.
FilterErrorProblem::Impl::Iteration::Step FilterErrorProblem::Impl::Iteration::TakeStep(
    int* halvings_taken, double* relative_step_taken) {
  Eigen::VectorXd step;
  last_step_information = e.information;
  if (!SolveStep(e, options, &step, &last_covariance, &message)) {
    Fail(TerminationType::kNumericalFailure);
    return Step::kStop;
  }
  const Eigen::VectorXd p_old = p;
  // The current evaluation is kept (moved, not copied) to restore it on failure.
  FilterErrorEvaluation e_old;
  std::swap(e_old, e);
  p = p_old + step;
  Clamp(&p);
  ++iteration;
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
        Fail(TerminationType::kNumericalFailure);
        return Step::kStop;
      }
      previous = e.innovation_determinant;
      return Step::kRetry;
    }
    out.termination = TerminationType::kNoDescent;
    out.message = "no improvement of det R after " + std::to_string(halvings) + " step halvings" +
                  (ok ? "" : ": " + message);
    return Step::kStop;
  }
  retried_after_stall = false;
  impl.ParkSensitivities(&e_old);  // its buffers serve the next evaluation
  double relative_step = 0.0;
  for (int v = 0; v < impl.n; ++v) {
    relative_step =
        std::max(relative_step, std::abs(p[v] - p_old[v]) / std::max(std::abs(p_old[v]), 1e-8));
  }
  *halvings_taken = halvings;
  *relative_step_taken = relative_step;
  return Step::kTaken;
}

// R ← R̂ and, with compensation, F adjusted for the new R; up to two halvings of the F
// change and then a restore when det R̂ rises (FVSysID's ml_fem2).
bool FilterErrorProblem::Impl::Iteration::Relax() {
  const Eigen::MatrixXd r_old = problem.innovation_covariance();
  const Eigen::MatrixXd r_new = e.innovation_covariance;
  const Eigen::VectorXd p_before = p;
  if (options.compensation_start_iteration > 0) {
    impl.CompensateProcessNoise(&p, e.output_matrices.front(), r_old, r_new);
  }
  Clamp(&p);
  problem.set_innovation_covariance(r_new);
  bool ok = problem.Evaluate(p, true, &e, &message);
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
    Fail(TerminationType::kNumericalFailure);
    return false;
  }
  return true;
}

EstimationSummary FilterErrorProblem::Impl::Estimate(
    FilterErrorProblem& problem, std::chrono::steady_clock::time_point started) {
  EstimationSummary out;
  out.method = EstimationKind::kFilterError;
  out.noise_covariance_source = NoiseCovarianceSource::kRelaxedInnovation;
  out.free_labels = labels;
  out.output_names = model.signature().outputs;
  for (const Segment& s : segments) out.segment_names.push_back(s.name);
  Iteration iteration(*this, problem, &out);
  if (iteration.Start()) {
    iteration.Run();
    out.iterations = iteration.iteration;
    out.final_cost = iteration.e.cost;
    iteration.Summarize();
  }
  out.wall_time_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  return out;
}

// The estimates table (model parameters, then the process-noise elements), σ at the
// point FilterErrorOptions::covariance_point names, and the warnings.
void FilterErrorProblem::Impl::Iteration::Summarize() {
  const int n = impl.n;
  const ModelSignature& sig = impl.model.signature();
  const std::vector<Segment>& segments = impl.segments;
  const ParameterSet& parameters = impl.parameters;
  const ParameterSet& process_noise = impl.process_noise;
  // Estimates table: model parameters, then the process-noise elements.
  impl.Unpack(p);
  const int npf = static_cast<int>(impl.free_theta.size());
  std::vector<int> row_of(n);
  AppendParameterRows(parameters, impl.theta, &out.parameters);
  AppendParameterRows(process_noise, impl.f, &out.parameters);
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
  if (out.termination == TerminationType::kModelFailure || e.information.rows() != n) return;
  out.noise_covariance = e.innovation_covariance;
  out.noise_determinant = e.innovation_determinant;
  out.model_outputs = e.predicted_outputs;
  out.num_samples = e.num_samples;
  if (options.covariance_point == FilterErrorOptions::CovariancePoint::kLastStep &&
      last_step_information.rows() == n) {
    e.information = last_step_information;
  }
  out.information = e.information;
  const std::vector<bool> held(n, false);
  CramerRaoInputs bounds;
  bounds.information = &e.information;
  bounds.solution = &p;
  bounds.lower = &impl.lower;
  bounds.upper = &impl.upper;
  bounds.at_bound = &held;
  bounds.labels = &impl.labels;
  bounds.rank_threshold = options.rank_threshold;
  bounds.correlation_warning = options.correlation_warning;
  bounds.estimate_for = [&](int v) -> ParameterEstimate& { return out.parameters[row_of[v]]; };
  AddCramerRaoBounds(bounds, &out);
  for (size_t s = 0; s < segments.size(); ++s) {
    for (int i = 0; i < impl.nx; ++i) {
      if (e.kc_diagonal[s][i] > 1.0 + 1e-9) {
        out.warnings.push_back("segment '" + segments[s].name + "': diag(KC) of state '" +
                               sig.states[i] + "' is " + std::to_string(e.kc_diagonal[s][i]) +
                               " > 1");
      }
    }
  }
  AddOutputFit(segments, e.predicted_outputs, sig.outputs, options.fit_max_lag, &out);
  if (!out.converged()) out.warnings.push_back("the estimator did not converge: " + out.message);
}

}  // namespace mlid
