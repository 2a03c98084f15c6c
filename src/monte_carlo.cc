// SPDX-License-Identifier: Apache-2.0
// Seeded Monte Carlo studies of the output-error estimator (include/mlid/monte_carlo.h).
#include "mlid/monte_carlo.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <sstream>

#include "mlid/error.h"
#include "mlid/result_json.h"
#include "mlid/simulation.h"

namespace mlid {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr std::uint64_t kSegmentSeedStride = 0x9E3779B97F4A7C15ull;

// Indices into θ of the studied parameters: the free ones of the start set.
std::vector<int> StudiedParameters(const MonteCarloProblem& p) {
  std::vector<int> studied;
  for (int j = 0; j < p.start.size(); ++j) {
    if (p.start[j].free) studied.push_back(j);
  }
  return studied;
}

void CheckProblem(const MonteCarloProblem& p) {
  if (!p.model) throw InputError("montecarlo: no model");
  const ModelSignature& sig = p.model->signature();
  p.start.CheckAgainst(sig.parameters);
  if (p.truth.size() != sig.num_parameters()) {
    throw InputError("montecarlo: " + std::to_string(p.truth.size()) + " true values for " +
                     std::to_string(sig.num_parameters()) + " parameters");
  }
  if (p.noise_std_dev.size() != sig.num_outputs() || !(p.noise_std_dev.array() >= 0.0).all()) {
    throw InputError("montecarlo: the noise needs one σ >= 0 per output (" +
                     std::to_string(sig.num_outputs()) + ")");
  }
  if (!(p.noise_time_constant_s >= 0.0)) {
    throw InputError("montecarlo: the noise time constant must be >= 0");
  }
  if (p.segments.empty()) throw InputError("montecarlo: no segments");
  if (StudiedParameters(p).empty()) {
    throw InputError("montecarlo: no free parameter to study in " + p.name);
  }
}

std::string SerialiseRun(const MonteCarloRun& r) {
  BatchWriter out;
  out.Int(static_cast<std::int64_t>(r.seed));
  out.Int(r.converged ? 1 : 0);
  out.String(r.message);
  out.Int(r.iterations);
  for (const Eigen::VectorXd* v : {&r.value, &r.cramer_rao_sigma, &r.corrected_sigma}) {
    out.Doubles(std::vector<double>(v->data(), v->data() + v->size()));
  }
  return out.Take();
}

MonteCarloRun DeserialiseRun(const std::string& bytes) {
  BatchReader in(bytes);
  MonteCarloRun r;
  r.seed = static_cast<std::uint64_t>(in.Int());
  r.converged = in.Int() != 0;
  r.message = in.String();
  r.iterations = static_cast<int>(in.Int());
  for (Eigen::VectorXd* v : {&r.value, &r.cramer_rao_sigma, &r.corrected_sigma}) {
    const std::vector<double> x = in.Doubles();
    *v = Eigen::Map<const Eigen::VectorXd>(x.data(), static_cast<Eigen::Index>(x.size()));
  }
  return r;
}

MonteCarloRun RunSeed(const MonteCarloProblem& p, const std::vector<int>& studied,
                      std::uint64_t seed) {
  MonteCarloRun run;
  run.seed = seed;
  const Eigen::Index n = static_cast<Eigen::Index>(studied.size());
  run.value = run.cramer_rao_sigma = run.corrected_sigma = Eigen::VectorXd::Constant(n, kNaN);
  try {
    const EstimationSummary s = EstimateMonteCarloSeed(p, seed);
    run.iterations = s.iterations;
    const std::vector<std::string>& names = p.model->signature().parameters;
    for (Eigen::Index j = 0; j < n; ++j) {
      for (const ParameterEstimate& e : s.parameters) {
        if (e.kind != ParameterEstimate::Kind::kParameter || e.name != names[studied[j]]) continue;
        run.value[j] = e.value;
        run.cramer_rao_sigma[j] = e.cramer_rao_sigma;
        run.corrected_sigma[j] = e.corrected_sigma;
      }
    }
    if (!s.converged()) {
      run.message = std::string(ToString(s.termination)) + " (" + s.message + ")";
    } else if (!run.value.allFinite() || !run.cramer_rao_sigma.allFinite()) {
      run.message =
          "converged, but a studied parameter has no finite value or σ (at a bound "
          "or unidentifiable)";
    } else {
      run.converged = true;
    }
  } catch (const std::exception& e) {
    run.message = e.what();
  }
  return run;
}

std::string Number(double x, const char* format) {
  if (!std::isfinite(x)) return "nan";
  char text[64];
  std::snprintf(text, sizeof(text), format, x);
  return text;
}

nlohmann::json JsonNumber(double x) {
  return std::isfinite(x) ? nlohmann::json(x) : nlohmann::json(nullptr);
}

nlohmann::json JsonVector(const Eigen::VectorXd& v) {
  nlohmann::json a = nlohmann::json::array();
  for (Eigen::Index i = 0; i < v.size(); ++i) a.push_back(JsonNumber(v[i]));
  return a;
}

}  // namespace

bool MonteCarloOptions::IsValid(std::string* error) const {
  std::string why;
  if (num_seeds < 2) {
    why = "num_seeds must be >= 2 (the standard deviation needs two), got " +
          std::to_string(num_seeds);
  } else if (!(coverage_sigma_multiple > 0.0)) {
    why = "coverage_sigma_multiple must be > 0";
  } else if (num_threads < 0) {
    why = "num_threads must be >= 0 (0 = all cores), got " + std::to_string(num_threads);
  }
  if (error) *error = why;
  return why.empty();
}

MonteCarloProblem MonteCarloProblemFromCase(const CaseDefinition& c,
                                            const std::string& result_path) {
  if (c.method != EstimationMethod::kOutputError) {
    throw InputError("montecarlo " + c.path +
                     ": the Monte Carlo study runs output-error cases; the case asks for "
                     "method = \"" +
                     ToString(c.method) + "\"");
  }
  MonteCarloProblem p;
  p.name = c.name.empty() ? c.path : c.name;
  p.model = c.estimation_model;
  p.start = c.parameters;
  p.segments = c.segments;
  p.options = c.options;
  p.options.optimizer.callback = nullptr;
  const ModelSignature& sig = p.model->signature();
  p.truth = c.parameters.values();
  if (!result_path.empty()) {
    const ResultFile r = ReadResultFile(result_path);
    for (const auto& [name, value] : r.parameters) {
      const int j = c.parameters.Find(name);
      if (j < 0) {
        throw InputError(result_path + ": parameter '" + name + "' is not in the model " +
                         c.model_path);
      }
      p.truth[j] = value;
    }
    for (Segment& seg : p.segments) {
      for (const ResultFile::InitialState& x : r.initial_states) {
        if (x.segment != seg.name) continue;
        const auto at = std::find(sig.states.begin(), sig.states.end(), x.state);
        if (at != sig.states.end() && at - sig.states.begin() < seg.initial_state.size()) {
          seg.initial_state[at - sig.states.begin()] = x.value;
        }
      }
    }
    p.truth_source = "result " + result_path;
    if (r.noise_covariance.size() == 0) {
      throw InputError(result_path + ": no noise_covariance to simulate the noise with");
    }
    p.noise_std_dev.resize(sig.num_outputs());
    for (int i = 0; i < sig.num_outputs(); ++i) {
      const auto at = std::find(r.outputs.begin(), r.outputs.end(), sig.outputs[i]);
      if (at == r.outputs.end()) {
        throw InputError(result_path + ": the noise covariance has no output '" + sig.outputs[i] +
                         "' of the model " + c.model_path);
      }
      const Eigen::Index k = at - r.outputs.begin();
      p.noise_std_dev[i] = std::sqrt(std::max(0.0, r.noise_covariance(k, k)));
    }
    p.noise_source = "√diag R of result " + result_path;
  } else {
    p.truth_source = "the case's start values";
    // The maximum-likelihood R at the truth: mean squared residual over the used samples.
    Eigen::VectorXd sum = Eigen::VectorXd::Zero(sig.num_outputs());
    Eigen::VectorXd count = Eigen::VectorXd::Zero(sig.num_outputs());
    Simulator simulator(*p.model, p.options.integrator);
    for (const Segment& seg : p.segments) {
      Eigen::MatrixXd y;
      const SimulationStatus status = simulator.Simulate(seg, p.truth, seg.initial_state, &y);
      if (!status.ok) {
        throw InputError("montecarlo " + c.path +
                         ": the simulation at the truth failed: " + status.message);
      }
      for (int i = 0; i < sig.num_outputs(); ++i) {
        for (int k = 0; k < seg.num_samples(); ++k) {
          if (seg.output_used.size() != 0 && seg.output_used(i, k) == 0.0) continue;
          const double e = seg.measurements(i, k) - y(i, k);
          sum[i] += e * e;
          count[i] += 1.0;
        }
      }
    }
    p.noise_std_dev = (sum.array() / count.array().max(1.0)).sqrt();
    p.noise_source = "RMS of the case's records minus the simulation at the truth";
  }
  return p;
}

EstimationSummary EstimateMonteCarloSeed(const MonteCarloProblem& p, std::uint64_t seed,
                                         std::vector<Segment>* noisy_segments) {
  const ModelSignature& sig = p.model->signature();
  std::vector<std::string> inputs, outputs;
  for (const std::string& n : sig.inputs) inputs.push_back("u:" + n);
  for (const std::string& n : sig.outputs) outputs.push_back("y:" + n);
  std::vector<Segment> segments = p.segments;
  for (size_t k = 0; k < segments.size(); ++k) {
    MeasurementNoise noise;
    noise.std_dev = p.noise_std_dev;
    noise.time_constant_s = p.noise_time_constant_s;
    noise.seed = seed + kSegmentSeedStride * k;
    const Record record = SimulateRecord(*p.model, p.truth, segments[k], inputs, outputs,
                                         p.options.integrator, noise);
    for (int i = 0; i < sig.num_outputs(); ++i) {
      segments[k].measurements.row(i) = record.values(outputs[i]).transpose();
      if (segments[k].output_used.size() != 0) {
        segments[k].measurements.row(i) =
            segments[k].measurements.row(i).cwiseProduct(segments[k].output_used.row(i));
      }
    }
  }
  OutputErrorOptions options = p.options;
  options.optimizer.callback = nullptr;
  EstimationSummary s = EstimateOutputError(*p.model, p.start, segments, options);
  if (noisy_segments) *noisy_segments = std::move(segments);
  return s;
}

std::vector<MonteCarloParameter> SummariseMonteCarloRuns(const std::vector<std::string>& names,
                                                         const Eigen::VectorXd& truth,
                                                         const std::vector<MonteCarloRun>& runs,
                                                         double k) {
  std::vector<MonteCarloParameter> out(names.size());
  for (size_t j = 0; j < names.size(); ++j) {
    MonteCarloParameter& m = out[j];
    m.name = names[j];
    m.truth = truth[static_cast<Eigen::Index>(j)];
    double sum = 0.0, sum_sigma = 0.0, covered = 0.0;
    int n = 0;
    for (const MonteCarloRun& r : runs) {
      if (!r.converged) continue;
      const Eigen::Index i = static_cast<Eigen::Index>(j);
      sum += r.value[i];
      sum_sigma += r.cramer_rao_sigma[i];
      covered += std::abs(r.value[i] - m.truth) <= k * r.cramer_rao_sigma[i] ? 1.0 : 0.0;
      ++n;
    }
    m.mean = n > 0 ? sum / n : kNaN;
    m.bias = m.mean - m.truth;
    m.mean_sigma = n > 0 ? sum_sigma / n : kNaN;
    m.coverage = n > 0 ? covered / n : kNaN;
    double squares = 0.0;
    for (const MonteCarloRun& r : runs) {
      if (r.converged) squares += std::pow(r.value[static_cast<Eigen::Index>(j)] - m.mean, 2);
    }
    m.std_dev = n > 1 ? std::sqrt(squares / (n - 1)) : kNaN;
    m.bias_score = m.bias / (m.std_dev / std::sqrt(double(n)));
    m.ratio = m.std_dev / m.mean_sigma;
  }
  return out;
}

MonteCarloSummary RunMonteCarlo(const MonteCarloProblem& p, const MonteCarloOptions& options) {
  std::string message;
  if (!options.IsValid(&message)) throw InputError("montecarlo: options: " + message);
  CheckProblem(p);
  const std::vector<int> studied = StudiedParameters(p);
  BatchOptions batch;
  batch.num_threads = options.num_threads;
  batch.progress = options.progress;
  const BatchSummary done = RunBatch(
      options.num_seeds,
      [&](int i) { return SerialiseRun(RunSeed(p, studied, options.first_seed + i)); }, batch);

  MonteCarloSummary s;
  s.name = p.name;
  s.truth_source = p.truth_source;
  s.noise_source = p.noise_source;
  s.outputs = p.model->signature().outputs;
  s.noise_std_dev = p.noise_std_dev;
  s.noise_time_constant_s = p.noise_time_constant_s;
  s.first_seed = options.first_seed;
  s.num_seeds = options.num_seeds;
  s.coverage_sigma_multiple = options.coverage_sigma_multiple;
  s.num_threads = done.num_threads;
  s.num_ranks = done.num_ranks;
  s.wall_time_s = done.wall_time_s;
  for (const std::string& bytes : done.results) s.runs.push_back(DeserialiseRun(bytes));
  for (const MonteCarloRun& r : s.runs) (r.converged ? s.num_converged : s.num_failed)++;
  std::vector<std::string> names;
  Eigen::VectorXd truth(static_cast<Eigen::Index>(studied.size()));
  for (size_t j = 0; j < studied.size(); ++j) {
    names.push_back(p.start[studied[j]].name);
    truth[static_cast<Eigen::Index>(j)] = p.truth[studied[j]];
  }
  s.parameters = SummariseMonteCarloRuns(names, truth, s.runs, options.coverage_sigma_multiple);
  for (size_t j = 0; j < studied.size(); ++j) s.parameters[j].unit = p.start[studied[j]].unit;
  return s;
}

std::string MonteCarloSummary::BriefReport() const {
  std::ostringstream o;
  o << "Monte Carlo '" << name << "': " << num_seeds << " seeds (" << first_seed << "…"
    << first_seed + static_cast<std::uint64_t>(num_seeds) - 1 << "), " << num_converged
    << " converged, " << num_failed << " not; " << num_threads << " thread(s)";
  if (num_ranks > 1) o << " × " << num_ranks << " MPI ranks";
  o << ", " << Number(wall_time_s, "%.3g") << " s";
  return o.str();
}

std::string MonteCarloSummary::Table() const {
  std::ostringstream o;
  char line[512];
  std::snprintf(line, sizeof(line), "%-12s %13s %13s %11s %7s %11s %11s %6s %8s\n", "parameter",
                "truth", "mean", "bias", "bias/σm", "mean σ_CR", "s", "s/σ", "coverage");
  o << line;
  for (const MonteCarloParameter& m : parameters) {
    std::snprintf(line, sizeof(line), "%-12s %13s %13s %11s %7s %11s %11s %6s %8s\n",
                  m.name.c_str(), Number(m.truth, "%.6g").c_str(), Number(m.mean, "%.6g").c_str(),
                  Number(m.bias, "%.3g").c_str(), Number(m.bias_score, "%.2f").c_str(),
                  Number(m.mean_sigma, "%.4g").c_str(), Number(m.std_dev, "%.4g").c_str(),
                  Number(m.ratio, "%.3f").c_str(), Number(100.0 * m.coverage, "%.1f%%").c_str());
    o << line;
  }
  const double nominal = std::erf(coverage_sigma_multiple / std::sqrt(2.0));
  o << "(bias/σm: (mean − truth)/(s/√N), N = " << num_converged << " converged seeds; s/σ: "
    << "empirical std over the mean Cramér-Rao σ; coverage: seeds with |θ̂ − θ| ≤ "
    << Number(coverage_sigma_multiple, "%g") << " σ̂, nominal " << Number(100.0 * nominal, "%.1f")
    << "%)\n";
  return o.str();
}

std::string MonteCarloSummary::FullReport() const {
  std::ostringstream o;
  o << BriefReport() << "\ntruth: " << truth_source << "\nnoise: " << noise_source;
  if (noise_time_constant_s > 0.0) o << ", coloured with τ = " << noise_time_constant_s << " s";
  o << "\n ";
  for (size_t i = 0; i < outputs.size(); ++i) {
    o << (i ? ", " : " ") << "σ(" << outputs[i]
      << ") = " << Number(noise_std_dev[static_cast<Eigen::Index>(i)], "%.4g");
  }
  o << "\n\n" << Table();
  if (num_failed > 0) {
    o << "\nnot converged (left out of the statistics):\n";
    for (const MonteCarloRun& r : runs) {
      if (!r.converged) o << "  seed " << r.seed << ": " << r.message << "\n";
    }
  }
  return o.str();
}

std::string MonteCarloJson(const MonteCarloSummary& s) {
  nlohmann::json j;
  j["schema"] = "mlid-montecarlo/1";
  j["name"] = s.name;
  j["truth_source"] = s.truth_source;
  j["noise"] = {{"source", s.noise_source},
                {"time_constant_s", s.noise_time_constant_s},
                {"outputs", s.outputs},
                {"std_dev", JsonVector(s.noise_std_dev)}};
  j["seeds"] = {{"first", s.first_seed}, {"count", s.num_seeds}};
  j["num_converged"] = s.num_converged;
  j["num_failed"] = s.num_failed;
  j["coverage_sigma_multiple"] = s.coverage_sigma_multiple;
  nlohmann::json parameters = nlohmann::json::array();
  for (const MonteCarloParameter& m : s.parameters) {
    parameters.push_back({{"name", m.name},
                          {"unit", m.unit},
                          {"truth", JsonNumber(m.truth)},
                          {"mean", JsonNumber(m.mean)},
                          {"bias", JsonNumber(m.bias)},
                          {"bias_score", JsonNumber(m.bias_score)},
                          {"mean_cramer_rao_sigma", JsonNumber(m.mean_sigma)},
                          {"std_dev", JsonNumber(m.std_dev)},
                          {"ratio", JsonNumber(m.ratio)},
                          {"coverage", JsonNumber(m.coverage)}});
  }
  j["parameters"] = parameters;
  nlohmann::json runs = nlohmann::json::array();
  for (const MonteCarloRun& r : s.runs) {
    runs.push_back({{"seed", r.seed},
                    {"converged", r.converged},
                    {"message", r.message},
                    {"iterations", r.iterations},
                    {"values", JsonVector(r.value)},
                    {"cramer_rao_sigma", JsonVector(r.cramer_rao_sigma)},
                    {"corrected_sigma", JsonVector(r.corrected_sigma)}});
  }
  j["runs"] = runs;
  return j.dump(2) + "\n";
}

void WriteMonteCarloJson(const std::string& path, const MonteCarloSummary& summary) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw InputError(path + ": cannot write the Monte Carlo JSON");
  out << MonteCarloJson(summary);
  if (!out) throw InputError(path + ": writing the Monte Carlo JSON failed");
}

}  // namespace mlid
