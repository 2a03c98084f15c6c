// SPDX-License-Identifier: Apache-2.0
// Many manoeuvres estimated together, each with its own initial state and its own
// instrument bias (per-manoeuvre nuisance variables) and shared aerodynamic parameters:
// the time of one Gauss-Newton iteration (the likelihood with derivatives, then the
// step) for 10, 30, 100 and 300 manoeuvres, with the sparse step (CHOLMOD on the arrow
// matrix) and the dense one, and the extra cost of an instrument time delay.
#include <benchmark/benchmark.h>

#include <Eigen/Cholesky>
#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "mlid/instruments.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "mlid/simulation.h"
#include "mlid/sparse_solve.h"
#include "mlid/statistics.h"
#include "short_period_model.h"

namespace {

const char* const kModel = mlid::testing_models::kShortPeriodModel;

struct Problem {
  std::shared_ptr<const mlid::Model> model;
  mlid::ParameterSet parameters;
  std::vector<mlid::Segment> segments;
};

// `count` manoeuvres of 10 s at 50 Hz, each with free x0 and its own a_z bias; with
// `delay`, a shared time delay on alpha too.
Problem MakeProblem(int count, bool delay) {
  const mlid::ModelDefinition def = mlid::ParseModelText(kModel, "short_period.toml");
  using K = mlid::InstrumentTerm::Kind;
  std::vector<mlid::InstrumentTerm> terms;
  std::vector<std::string> names;
  for (int m = 0; m < count; ++m) {
    terms.push_back({K::kBias, 2, m});
    names.push_back("m" + std::to_string(m));
  }
  if (delay) terms.push_back({K::kDelay, 0});
  Problem p;
  p.model = std::make_shared<mlid::InstrumentedModel>(def.model, terms, names);
  p.parameters = def.parameters;
  for (int j = def.model->num_parameters(); j < p.model->num_parameters(); ++j) {
    mlid::Parameter q;
    q.name = p.model->signature().parameters[j];
    q.value = delay && j == p.model->num_parameters() - 1 ? 0.02 : 0.0;
    p.parameters.Add(q);
  }
  std::mt19937_64 rng(1);
  std::normal_distribution<double> noise(0.0, 1.0);
  mlid::Simulator simulator(*p.model, mlid::IntegratorOptions());
  for (int m = 0; m < count; ++m) {
    mlid::Segment s;
    s.name = names[m];
    s.sample_time_s = 0.02;
    const int n = 500;
    s.time_s = Eigen::VectorXd::LinSpaced(n, 0.0, 0.02 * (n - 1));
    s.inputs.resize(1, n);
    for (int k = 0; k < n; ++k) {
      const double t = s.time_s[k];
      s.inputs(0, k) = 0.03 * std::sin(2.0 * M_PI * (0.3 + 0.01 * m) * t) +
                       0.02 * std::sin(2.0 * M_PI * 1.1 * t + m);
    }
    s.constants = Eigen::VectorXd::Constant(1, m);
    s.initial_state = Eigen::VectorXd::Zero(2);
    s.initial_state_free = {true, true};
    (void)simulator.Simulate(s, p.parameters.values(), s.initial_state, &s.measurements);
    for (int k = 0; k < n; ++k) {
      for (int i = 0; i < 3; ++i) s.measurements(i, k) += (i == 2 ? 0.08 : 2e-3) * noise(rng);
    }
    p.segments.push_back(std::move(s));
  }
  return p;
}

// One iteration: the likelihood with derivatives at the start, then the step by CHOLMOD
// (sparse) or by a dense Cholesky factorisation of the same M.
void Iteration(benchmark::State& state, bool sparse, bool delay) {
  const Problem p = MakeProblem(static_cast<int>(state.range(0)), delay);
  mlid::OutputErrorProblem problem(*p.model, p.parameters, p.segments, mlid::OutputErrorOptions());
  mlid::LikelihoodPoint point;
  std::string message;
  Eigen::VectorXd step;
  for (auto _ : state) {
    if (!problem.likelihood().Evaluate(problem.start(), true, &point, &message)) {
      state.SkipWithError(message.c_str());
      break;
    }
    if (sparse) {
      if (!mlid::SparseCholeskySolve(point.information, -point.gradient, 1e-14, &step, &message)) {
        state.SkipWithError(message.c_str());
        break;
      }
    } else {
      step = point.information.llt().solve(-point.gradient);
    }
    benchmark::DoNotOptimize(step.data());
  }
  state.counters["variables"] = static_cast<double>(problem.start().size());
}

// The Cramér-Rao covariance of the same M: from the sparse factorisation
// (SparseInformationInverse, all columns of M⁻¹) or by the dense rank-truncating
// eigen-decomposition (InvertInformation), as the summary computes it.
void Covariance(benchmark::State& state, bool sparse) {
  const Problem p = MakeProblem(static_cast<int>(state.range(0)), false);
  mlid::OutputErrorProblem problem(*p.model, p.parameters, p.segments, mlid::OutputErrorOptions());
  mlid::LikelihoodPoint point;
  std::string message;
  if (!problem.likelihood().Evaluate(problem.start(), true, &point, &message)) {
    state.SkipWithError(message.c_str());
    return;
  }
  mlid::InformationInverse inverse;
  for (auto _ : state) {
    if (sparse) {
      if (!mlid::SparseInformationInverse(point.information, 1e-10, &inverse, &message)) {
        state.SkipWithError(message.c_str());
        break;
      }
    } else {
      inverse = mlid::InvertInformation(point.information, 1e-10);
    }
    benchmark::DoNotOptimize(inverse.covariance.data());
  }
  state.counters["variables"] = static_cast<double>(problem.start().size());
}

void BM_ManoeuvresSparseCovariance(benchmark::State& state) { Covariance(state, true); }
void BM_ManoeuvresDenseCovariance(benchmark::State& state) { Covariance(state, false); }

void BM_ManoeuvresSparseIteration(benchmark::State& state) { Iteration(state, true, false); }
void BM_ManoeuvresDenseIteration(benchmark::State& state) { Iteration(state, false, false); }
void BM_ManoeuvresSparseIterationWithDelay(benchmark::State& state) {
  Iteration(state, true, true);
}

BENCHMARK(BM_ManoeuvresSparseIteration)
    ->Arg(10)
    ->Arg(30)
    ->Arg(100)
    ->Arg(300)
    ->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ManoeuvresDenseIteration)
    ->Arg(10)
    ->Arg(30)
    ->Arg(100)
    ->Arg(300)
    ->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ManoeuvresSparseCovariance)
    ->Arg(10)
    ->Arg(30)
    ->Arg(100)
    ->Arg(300)
    ->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ManoeuvresDenseCovariance)
    ->Arg(10)
    ->Arg(30)
    ->Arg(100)
    ->Arg(300)
    ->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ManoeuvresSparseIterationWithDelay)->Arg(10)->Arg(100)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
