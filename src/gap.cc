// SPDX-License-Identifier: Apache-2.0
#include "mlid/gap.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <utility>

#include "io/input_file.h"
#include "io/toml_reader.h"
#include "mlid/aircraft/control_effects.h"
#include "mlid/error.h"
#include "mlid/instruments.h"
#include "mlid/output_error.h"

namespace mlid {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::vector<Segment> SegmentsOf(const CaseDefinition& c, const std::vector<GapRole>& roles,
                                GapRole role) {
  std::vector<Segment> out;
  for (size_t s = 0; s < c.segments.size(); ++s) {
    if (roles[s] == role) out.push_back(c.segments[s]);
  }
  return out;
}

ParameterSet Held(const ParameterSet& parameters) {
  ParameterSet held;
  for (Parameter p : parameters.parameters()) {
    p.free = false;
    held.Add(p);
  }
  return held;
}

// The per-record, per-channel figures of a model's prediction, in units of `sigma`. Empty
// when the prediction fails (a model that cannot be flown on the records).
std::vector<SegmentFit> Figures(const Model& model, const ParameterSet& parameters,
                                const std::vector<Segment>& segments,
                                const OutputErrorOptions& options, const Eigen::VectorXd& sigma) {
  const EstimationSummary p = PredictOutputError(model, parameters, segments, options);
  std::vector<SegmentFit> fits;
  if (p.model_outputs.size() != segments.size()) return fits;
  const std::vector<std::string>& outputs = model.signature().outputs;
  for (size_t s = 0; s < segments.size(); ++s) {
    const Segment& seg = segments[s];
    const Eigen::MatrixXd v = seg.measurements - p.model_outputs[s];
    for (int i = 0; i < static_cast<int>(outputs.size()); ++i) {
      const Eigen::RowVectorXd used = seg.output_used.rows() > i
                                          ? Eigen::RowVectorXd(seg.output_used.row(i))
                                          : Eigen::RowVectorXd();
      fits.push_back(ComputeSegmentFit(seg.name, outputs[static_cast<size_t>(i)], v.row(i), used,
                                       sigma[i], FitNoiseReference::kIdentification));
    }
  }
  return fits;
}

// G = mean over cells of (RMS/σ)² − 1; NaN when there are no figures.
double GapFigure(const std::vector<SegmentFit>& fits) {
  if (fits.empty()) return kNaN;
  double sum = 0.0;
  for (const SegmentFit& f : fits) sum += f.rms_over_noise * f.rms_over_noise - 1.0;
  return sum / static_cast<double>(fits.size());
}

// A candidate's model, parameters and segments (the effect states appended to the
// initial states, held).
struct Built {
  std::shared_ptr<const Model> model;
  ParameterSet parameters;
  std::vector<Segment> identify, proof;
  std::vector<std::string> fitted;  // the candidate's free parameters
};

void ExtendInitialStates(const aircraft::ControlEffectsModel& model, const Eigen::VectorXd& theta,
                         std::vector<Segment>* segments) {
  for (Segment& s : *segments) {
    const int nx0 = static_cast<int>(s.initial_state.size());
    s.initial_state = model.InitialState(s.initial_state, s.inputs.col(0), theta);
    s.initial_state_free.resize(static_cast<size_t>(model.num_states()), false);
    for (int j = nx0; j < model.num_states(); ++j) s.initial_state_free[j] = false;
  }
}

Built ControlCandidate(const CaseDefinition& c, const std::vector<Segment>& identify,
                       const std::vector<Segment>& proof, aircraft::ControlEffect::Kind kind,
                       const std::string& input) {
  aircraft::ControlEffect effect;
  effect.kind = kind;
  effect.input = input;
  auto model = std::make_shared<aircraft::ControlEffectsModel>(
      c.estimation_model, std::vector<aircraft::ControlEffect>{effect});
  Built b;
  b.model = model;
  b.parameters = Held(c.parameters);
  const double h = identify.front().sample_time_s / c.options.integrator.substeps;
  for (Parameter p : model->EffectParameters(h)) {
    p.free = true;
    p.upper = 1.0;  // [s]: a delay or lag beyond a second is not an unmodelled detail
    b.parameters.Add(p);
    b.fitted.push_back(p.name);
  }
  b.identify = identify;
  b.proof = proof;
  const Eigen::VectorXd theta = b.parameters.values();
  ExtendInitialStates(*model, theta, &b.identify);
  ExtendInitialStates(*model, theta, &b.proof);
  return b;
}

Built BiasCandidate(const CaseDefinition& c, const std::vector<Segment>& identify,
                    const std::vector<Segment>& proof, int output) {
  InstrumentTerm term;
  term.kind = InstrumentTerm::Kind::kBias;
  term.output = output;
  auto model =
      std::make_shared<InstrumentedModel>(c.estimation_model, std::vector<InstrumentTerm>{term});
  Built b;
  b.model = model;
  b.parameters = Held(c.parameters);
  Parameter p;
  p.name = model->signature().parameters.back();
  p.value = 0.0;
  p.free = true;
  p.instrument = true;
  b.parameters.Add(p);
  b.fitted.push_back(p.name);
  b.identify = identify;
  b.proof = proof;
  return b;
}

Built DerivativeCandidate(const CaseDefinition& c, const std::vector<Segment>& identify,
                          const std::vector<Segment>& proof, const std::string& name) {
  Built b;
  b.model = c.estimation_model;
  b.parameters = Held(c.parameters);
  b.parameters[b.parameters.IndexOrThrow(name)].free = true;
  b.fitted.push_back(name);
  b.identify = identify;
  b.proof = proof;
  return b;
}

// A candidate fitted on the identify records: its figures on the proof records wait for σ.
struct Fitted {
  GapCandidate candidate;
  ParameterSet at;              // every parameter at the fit
  Eigen::VectorXd noise_sigma;  // √R̂_ii of the fit (empty when it gave none)
};

Fitted Fit(const Built& b, const std::string& effect, const std::string& target,
           const CaseDefinition& c) {
  Fitted f;
  GapCandidate& k = f.candidate;
  k.effect = effect;
  k.target = target;
  OutputErrorOptions options = c.options;
  options.coloured_residual_correction = false;
  const EstimationSummary s = EstimateOutputError(*b.model, b.parameters, b.identify, options);
  k.converged = s.converged();
  k.cost = s.final_cost;
  if (!k.converged) k.message = s.message;
  ParameterSet at = b.parameters;
  for (const ParameterEstimate& e : s.parameters) {
    if (e.kind != ParameterEstimate::Kind::kParameter) continue;
    at.SetValue(e.name, e.value);
    if (std::find(b.fitted.begin(), b.fitted.end(), e.name) != b.fitted.end()) {
      k.parameters.push_back({e.name, e.value, e.cramer_rao_sigma});
    }
  }
  f.at = at;
  if (s.noise_covariance.rows() == b.model->num_outputs()) {
    f.noise_sigma = s.noise_covariance.diagonal().cwiseSqrt();
  }
  return f;
}

// Whether input j moves in any of the segments.
bool Moves(const std::vector<Segment>& segments, int j) {
  for (const Segment& s : segments) {
    if (s.inputs.cols() > 0 && s.inputs.row(j).maxCoeff() > s.inputs.row(j).minCoeff()) {
      return true;
    }
  }
  return false;
}

std::vector<std::string> Controls(const Model& model, const std::vector<Segment>& identify,
                                  const GapOptions& options) {
  const std::vector<std::string>& inputs = model.signature().inputs;
  if (!options.controls.empty()) {
    for (const std::string& name : options.controls) {
      if (std::find(inputs.begin(), inputs.end(), name) == inputs.end()) {
        std::string list;
        for (const std::string& i : inputs) list += (list.empty() ? "" : ", ") + i;
        throw InputError("gap: control '" + name + "' is no input of the model (inputs: " + list +
                         ")");
      }
    }
    return options.controls;
  }
  std::vector<std::string> out;
  for (int j = 0; j < static_cast<int>(inputs.size()); ++j) {
    const std::string& i = inputs[static_cast<size_t>(j)];
    const bool control = i == "de" || i == "da" || i == "dr" || i == "df" || i == "throttle";
    if (control && Moves(identify, j)) out.push_back(i);  // a still input shows no delay
  }
  return out;
}

std::string Cell(const SegmentFit& f) {
  char line[200];
  std::snprintf(line, sizeof line, "  %-16s %-8s RMS/σ %7.3f  mean/σ %+7.3f  r1 %+6.3f%s\n",
                f.segment.c_str(), f.output.c_str(), f.rms_over_noise, f.mean_residual_over_noise,
                f.autocorrelation_lag1, f.flagged() ? "  *" : "");
  return line;
}

std::string CandidateLine(const GapCandidate& k) {
  std::string params;
  for (const GapParameter& p : k.parameters) {
    char text[120];
    std::snprintf(text, sizeof text, "%s%s = %.5g ± %.2g", params.empty() ? "" : ", ",
                  p.name.c_str(), p.value, p.std_dev);
    params += text;
  }
  char line[400];
  std::snprintf(line, sizeof line, "  %-12s %-10s ΔBIC %10.1f  proof G %8.3f  %s%s%s\n",
                k.effect.c_str(), k.target.c_str(), k.delta_bic, k.proof_gap, params.c_str(),
                k.accepted ? "  accepted" : "", k.converged ? "" : "  (not converged)");
  return line;
}

}  // namespace

bool GapOptions::IsValid(std::string* error) const {
  std::string message;
  if (!(bic_margin > 0.0) || !std::isfinite(bic_margin)) {
    message = "bic_margin must be positive and finite";
  } else if (!(derivative_z_limit > 0.0) || !std::isfinite(derivative_z_limit)) {
    message = "derivative_z_limit must be positive and finite";
  } else {
    for (const std::string& c : controls) {
      if (c.empty()) message = "controls: an empty input name";
    }
  }
  if (error != nullptr) *error = message;
  return message.empty();
}

const char* ToString(GapRole role) { return role == GapRole::kIdentify ? "identify" : "proof"; }

GapSummary DiagnoseGap(const CaseDefinition& c, const std::vector<GapRole>& roles,
                       const GapOptions& options) {
  if (c.method != EstimationMethod::kOutputError) {
    throw InputError("gap: the simulator case '" + c.path + "' must be an output-error case");
  }
  if (!c.estimation_model) throw InputError("gap: the simulator case has no model");
  if (roles.size() != c.segments.size()) {
    throw InputError("gap: " + std::to_string(roles.size()) + " roles for " +
                     std::to_string(c.segments.size()) + " records of the simulator case");
  }
  std::string invalid;
  if (!options.IsValid(&invalid)) throw InputError("gap: " + invalid);
  const std::vector<Segment> identify = SegmentsOf(c, roles, GapRole::kIdentify);
  const std::vector<Segment> proof = SegmentsOf(c, roles, GapRole::kProof);
  if (identify.empty() || proof.empty()) {
    throw InputError("gap: needs at least one identify and one proof record");
  }
  const Model& model = *c.estimation_model;
  const int ny = model.num_outputs();
  GapSummary g;
  g.output_names = model.signature().outputs;
  for (const Segment& s : c.segments) g.segment_names.push_back(s.name);
  g.roles = roles;

  // The derivative fit and the simulator held, on the identify records.
  const EstimationSummary free_fit = EstimateOutputError(model, c.parameters, identify, c.options);
  g.derivative_fit_converged = free_fit.converged();
  const EstimationSummary held = PredictOutputError(model, c.parameters, identify, c.options);
  g.simulator_cost = held.final_cost;
  for (const ParameterEstimate& e : free_fit.parameters) {
    if (e.kind != ParameterEstimate::Kind::kParameter || !e.free) continue;
    GapDerivative d;
    d.name = e.name;
    d.simulator = e.start_value;
    d.identified = e.value;
    d.sigma = e.cramer_rao_sigma;
    d.z = (d.identified - d.simulator) / d.sigma;
    d.differs = std::isfinite(d.z) && std::abs(d.z) > options.derivative_z_limit;
    g.derivatives.push_back(d);
  }
  g.num_data = 0;
  for (const Segment& s : identify) {
    g.num_data +=
        s.output_used.size() > 0 ? static_cast<int>(s.output_used.sum()) : s.num_samples() * ny;
  }

  // The catalogue, fitted on the identify records.
  const double log_n = std::log(static_cast<double>(std::max(g.num_data, 1)));
  std::vector<Fitted> fitted;
  std::vector<Built> built;
  auto add = [&](Built b, const std::string& effect, const std::string& target) {
    Fitted f = Fit(b, effect, target, c);
    f.candidate.score = 2.0 * (g.simulator_cost - f.candidate.cost);
    f.candidate.delta_bic = -f.candidate.score + static_cast<double>(b.fitted.size()) * log_n;
    fitted.push_back(std::move(f));
    built.push_back(std::move(b));
  };
  for (const std::string& u : Controls(model, identify, options)) {
    if (options.time_delay) {
      add(ControlCandidate(c, identify, proof, aircraft::ControlEffect::Kind::kTimeDelay, u),
          "time_delay", u);
    }
    if (options.actuator_lag) {
      add(ControlCandidate(c, identify, proof, aircraft::ControlEffect::Kind::kActuatorLag, u),
          "actuator_lag", u);
    }
  }
  if (options.sensor_bias) {
    for (int i = 0; i < ny; ++i) {
      add(BiasCandidate(c, identify, proof, i), "sensor_bias", g.output_names[i]);
    }
  }
  if (options.derivative) {
    for (const GapDerivative& d : g.derivatives) {
      add(DerivativeCandidate(c, identify, proof, d.name), "derivative", d.name);
    }
  }

  // The noise level σ_i: the smallest √R̂_ii of the fits on the identify records (the
  // simulator held, its derivatives free, each candidate), the best explanation of
  // channel i. A fit that leaves an effect out puts the effect into its R̂.
  g.noise_sigma = held.noise_covariance.rows() == ny
                      ? Eigen::VectorXd(held.noise_covariance.diagonal().cwiseSqrt())
                      : Eigen::VectorXd::Constant(ny, kNaN);
  auto lower = [&](const Eigen::VectorXd& sigma) {
    if (sigma.size() != ny) return;
    for (int i = 0; i < ny; ++i) {
      const bool usable = std::isfinite(sigma[i]) && sigma[i] > 0.0;
      if (usable && !(sigma[i] >= g.noise_sigma[i])) g.noise_sigma[i] = sigma[i];
    }
  };
  if (free_fit.noise_covariance.rows() == ny) {
    lower(free_fit.noise_covariance.diagonal().cwiseSqrt());
  }
  for (const Fitted& f : fitted) {
    if (f.candidate.converged) lower(f.noise_sigma);
  }

  // Where the gap lies: the simulator on every record; each candidate on the proof records.
  g.simulator_fit = Figures(model, c.parameters, c.segments, c.options, g.noise_sigma);
  g.proof_before = Figures(model, c.parameters, proof, c.options, g.noise_sigma);
  g.gap_before = GapFigure(g.proof_before);
  double cell_samples = 0.0;
  for (const SegmentFit& f : g.proof_before) cell_samples += f.num_samples;
  cell_samples /= static_cast<double>(std::max<size_t>(g.proof_before.size(), 1));
  g.gap_limit = std::max(0.1, 5.0 * std::sqrt(2.0 / std::max(cell_samples, 1.0)));
  g.gap_significant = g.gap_before > g.gap_limit;
  for (size_t i = 0; i < fitted.size(); ++i) {
    GapCandidate k = fitted[i].candidate;
    k.proof_fit = Figures(*built[i].model, fitted[i].at, built[i].proof, c.options, g.noise_sigma);
    k.proof_gap = GapFigure(k.proof_fit);
    g.candidates.push_back(std::move(k));
  }
  std::stable_sort(g.candidates.begin(), g.candidates.end(),
                   [](const GapCandidate& a, const GapCandidate& b) {
                     const double x = std::isfinite(a.delta_bic) ? a.delta_bic : 1e300;
                     const double y = std::isfinite(b.delta_bic) ? b.delta_bic : 1e300;
                     return x < y;
                   });

  // Acceptance: the best candidate the test favours whose proof gap shrinks.
  const double shrink = 0.5 * g.gap_limit;
  g.gap_after = g.gap_before;
  g.proof_after = g.proof_before;
  for (size_t i = 0; i < g.candidates.size(); ++i) {
    GapCandidate& k = g.candidates[i];
    if (k.converged && k.delta_bic < -options.bic_margin && std::isfinite(k.proof_gap) &&
        k.proof_gap < g.gap_before - shrink) {
      k.accepted = true;
      g.accepted.push_back(static_cast<int>(i));
      g.gap_after = k.proof_gap;
      g.proof_after = k.proof_fit;
      break;
    }
  }
  if (!g.accepted.empty()) {
    g.verdict = g.candidates[g.accepted.front()].effect == "derivative" ? "derivative" : "effect";
  } else {
    g.verdict = g.gap_significant ? "unexplained" : "none";
  }
  return g;
}

std::string GapSummary::BriefReport() const {
  std::ostringstream out;
  char line[300];
  std::snprintf(line, sizeof line,
                "gap: verdict %s; proof gap G = %.3f before, %.3f after (significant above "
                "%.3f)\n",
                verdict.c_str(), gap_before, gap_after, gap_limit);
  out << line;
  for (int i : accepted) out << "accepted:" << CandidateLine(candidates[i]);
  const size_t shown = std::min<size_t>(candidates.size(), 5);
  out << "best candidates:\n";
  for (size_t i = 0; i < shown; ++i) out << CandidateLine(candidates[i]);
  return out.str();
}

std::string GapSummary::FullReport() const {
  std::ostringstream out;
  out << BriefReport();
  out << "noise σ (the smallest of the fits on the identify records):";
  for (int i = 0; i < noise_sigma.size(); ++i) {
    out << " " << output_names[i] << " " << noise_sigma[i];
  }
  out << "\nthe simulator on every record (* flagged):\n";
  for (const SegmentFit& f : simulator_fit) out << Cell(f);
  out << "derivatives identified on the identify records"
      << (derivative_fit_converged ? "" : " (fit not converged)") << ":\n";
  for (const GapDerivative& d : derivatives) {
    char line[200];
    std::snprintf(
        line, sizeof line, "  %-12s simulator %11.5g  identified %11.5g ± %9.3g  %+7.1f σ%s\n",
        d.name.c_str(), d.simulator, d.identified, d.sigma, d.z, d.differs ? "  differs" : "");
    out << line;
  }
  out << "candidates (ranked):\n";
  for (const GapCandidate& k : candidates) out << CandidateLine(k);
  out << "proof records after:\n";
  for (const SegmentFit& f : proof_after) out << Cell(f);
  return out.str();
}

namespace {

using nlohmann::json;

json Number(double v) {
  if (!std::isfinite(v)) return nullptr;
  return v;
}

json Cells(const std::vector<SegmentFit>& fits) {
  json a = json::array();
  for (const SegmentFit& f : fits) {
    a.push_back({{"record", f.segment},
                 {"channel", f.output},
                 {"samples", f.num_samples},
                 {"rms_over_sigma", Number(f.rms_over_noise)},
                 {"mean_over_sigma", Number(f.mean_residual_over_noise)},
                 {"r1", Number(f.autocorrelation_lag1)},
                 {"excess", Number(f.rms_over_noise * f.rms_over_noise - 1.0)},
                 {"flagged", f.flagged()}});
  }
  return a;
}

json CandidateJson(const GapCandidate& k) {
  json params = json::array();
  for (const GapParameter& p : k.parameters) {
    params.push_back(
        {{"name", p.name}, {"value", Number(p.value)}, {"std_dev", Number(p.std_dev)}});
  }
  json j = {{"effect", k.effect}};
  j[k.effect == "sensor_bias" ? "channel" : (k.effect == "derivative" ? "derivative" : "axis")] =
      k.target;
  j["parameters"] = params;
  j["score"] = Number(k.score);
  j["delta_bic"] = Number(k.delta_bic);
  j["proof_gap"] = Number(k.proof_gap);
  j["converged"] = k.converged;
  j["accepted"] = k.accepted;
  if (!k.message.empty()) j["message"] = k.message;
  return j;
}

}  // namespace

std::string GapJson(const GapSummary& g) {
  json j;
  j["verdict"] = g.verdict;
  json candidates = json::array();
  for (const GapCandidate& k : g.candidates) candidates.push_back(CandidateJson(k));
  j["candidates"] = candidates;
  json accepted = json::array();
  for (int i : g.accepted) accepted.push_back(CandidateJson(g.candidates[i]));
  j["accepted"] = accepted;
  j["gap"] = {{"figure", "mean over proof cells of (RMS/sigma)^2 - 1"},
              {"limit", Number(g.gap_limit)},
              {"significant", g.gap_significant},
              {"before", {{"value", Number(g.gap_before)}, {"cells", Cells(g.proof_before)}}},
              {"after", {{"value", Number(g.gap_after)}, {"cells", Cells(g.proof_after)}}}};
  json records = json::array();
  for (size_t s = 0; s < g.segment_names.size(); ++s) {
    records.push_back({{"name", g.segment_names[s]}, {"role", ToString(g.roles[s])}});
  }
  j["records"] = records;
  json sigma = json::object();
  for (int i = 0; i < g.noise_sigma.size(); ++i)
    sigma[g.output_names[i]] = Number(g.noise_sigma[i]);
  j["noise_sigma"] = {{"source", "smallest sqrt(R_ii) of the fits on the identify records"},
                      {"sigma", sigma}};
  j["simulator"] = Cells(g.simulator_fit);
  json derivatives = json::array();
  for (const GapDerivative& d : g.derivatives) {
    derivatives.push_back({{"name", d.name},
                           {"simulator", Number(d.simulator)},
                           {"identified", Number(d.identified)},
                           {"std_dev", Number(d.sigma)},
                           {"z", Number(d.z)},
                           {"differs", d.differs}});
  }
  j["derivatives"] = derivatives;
  return j.dump(2) + "\n";
}

GapFile ParseGapText(const std::string& text, const std::string& source_name,
                     const std::string& base_directory) {
  internal::TomlReader reader(text, source_name, base_directory);
  const toml::value& root = reader.root();
  reader.AllowKeys(root, {"gap"}, "the gap file");
  const toml::value& gap = reader.Table(reader.Require(root, "gap", "the gap file"), "[gap]");
  reader.AllowKeys(
      gap, {"case", "roles", "controls", "bic_margin", "derivative_z_limit", "catalogue"}, "[gap]");
  GapFile f;
  f.path = source_name;
  std::string case_path = reader.String(reader.Require(gap, "case", "[gap]"), "gap.case");
  if (!case_path.empty() && case_path.front() != '/') case_path = base_directory + "/" + case_path;
  for (const std::string& role :
       reader.Strings(reader.Require(gap, "roles", "[gap]"), "gap.roles")) {
    if (role == "identify") {
      f.roles.push_back(GapRole::kIdentify);
    } else if (role == "proof") {
      f.roles.push_back(GapRole::kProof);
    } else {
      reader.FailAt(gap, "roles",
                    "gap.roles: expected \"identify\" or \"proof\", found \"" + role + "\"");
    }
  }
  if (const toml::value* v = reader.Find(gap, "controls")) {
    f.options.controls = reader.Strings(*v, "gap.controls");
  }
  if (const toml::value* v = reader.Find(gap, "bic_margin")) {
    f.options.bic_margin = reader.Number(*v, "gap.bic_margin", internal::NumberRange::Positive());
  }
  if (const toml::value* v = reader.Find(gap, "derivative_z_limit")) {
    f.options.derivative_z_limit =
        reader.Number(*v, "gap.derivative_z_limit", internal::NumberRange::Positive());
  }
  if (const toml::value* v = reader.Find(gap, "catalogue")) {
    f.options.time_delay = f.options.actuator_lag = f.options.sensor_bias = f.options.derivative =
        false;
    for (const std::string& kind : reader.Strings(*v, "gap.catalogue")) {
      if (kind == "time_delay") {
        f.options.time_delay = true;
      } else if (kind == "actuator_lag") {
        f.options.actuator_lag = true;
      } else if (kind == "sensor_bias") {
        f.options.sensor_bias = true;
      } else if (kind == "derivative") {
        f.options.derivative = true;
      } else {
        reader.FailAt(gap, "catalogue",
                      "gap.catalogue: expected time_delay, actuator_lag, sensor_bias or "
                      "derivative, found \"" +
                          kind + "\"");
      }
    }
  }
  f.simulator = LoadCaseFile(case_path);
  if (f.roles.size() != f.simulator.segments.size()) {
    reader.FailAt(gap, "roles",
                  "gap.roles: " + std::to_string(f.roles.size()) + " roles for the " +
                      std::to_string(f.simulator.segments.size()) + " records of '" + case_path +
                      "' (one per record, in order)");
  }
  return f;
}

GapFile LoadGapFile(const std::string& path) {
  internal::RequireRegularFile(path, "gap file");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot open gap file '" + path + "'");
  std::ostringstream text;
  text << in.rdbuf();
  return ParseGapText(text.str(), path, internal::DirectoryOf(path));
}

}  // namespace mlid
