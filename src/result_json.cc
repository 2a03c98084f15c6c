// SPDX-License-Identifier: Apache-2.0
#include "mlid/result_json.h"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <sstream>

#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/error.h"
#include "mlid/io/hash.h"
#include "mlid/process_noise_layout.h"
#include "mlid/version.h"

namespace mlid {
namespace {

// Writes a file whole or not at all: the text goes to a temporary file beside the target,
// which is renamed over it once complete, so that a failed write leaves neither half a
// result nor a destroyed earlier one.
void WriteWhole(const std::string& path, const std::string& text, const std::string& what) {
  CheckWritableOutput(path, what);
  const std::string temporary = path + ".tmp-" + std::to_string(::getpid());
  {
    std::ofstream out(temporary, std::ios::binary);
    if (!out) throw InputError("cannot write " + what + " '" + path + "'");
    out << text;
    out.close();
    if (!out) {
      std::error_code ignored;
      std::filesystem::remove(temporary, ignored);
      throw InputError("error while writing " + what + " '" + path + "'");
    }
  }
  std::error_code error;
  std::filesystem::rename(temporary, path, error);
  if (error) {
    std::error_code ignored;
    std::filesystem::remove(temporary, ignored);
    throw InputError("cannot write " + what + " '" + path + "': " + error.message());
  }
}

using nlohmann::json;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

json Number(double v) {
  if (!std::isfinite(v)) return nullptr;
  return v;
}

// A unit, or null when unknown.
json Unit(const std::string& unit) {
  if (unit.empty()) return nullptr;
  return unit;
}

// The unit of output i, or null.
json OutputUnit(const EstimationSummary& s, size_t i) {
  return Unit(i < s.output_units.size() ? s.output_units[i] : std::string());
}

json Matrix(const Eigen::MatrixXd& m) {
  json rows = json::array();
  for (int i = 0; i < m.rows(); ++i) {
    json row = json::array();
    for (int j = 0; j < m.cols(); ++j) row.push_back(Number(m(i, j)));
    rows.push_back(row);
  }
  return rows;
}

json Estimate(const ParameterEstimate& e) {
  json j;
  j["name"] = e.name;
  if (e.kind == ParameterEstimate::Kind::kInitialState) j["segment"] = e.segment;
  j["value"] = e.value;
  j["std_dev"] = Number(e.cramer_rao_sigma);
  j["corrected_std_dev"] = Number(e.corrected_sigma);
  j["start_value"] = e.start_value;
  j["free"] = e.free;
  j["lower"] = Number(e.lower);
  j["upper"] = Number(e.upper);
  j["at_bound"] = e.at_bound;
  j["unidentifiable"] = e.unidentifiable;
  j["highly_correlated"] = e.highly_correlated;
  j["unit"] = Unit(e.unit);
  if (e.instrument) j["instrument"] = true;
  if (!std::isnan(e.sigma_without_deletion)) {
    j["std_dev_without_deletion"] = Number(e.sigma_without_deletion);
  }
  return j;
}

// The visitor of option_fields.h that writes every case-file option of a struct by its
// key and case-file spelling.
class OptionWriter {
 public:
  explicit OptionWriter(json* j) : j_(j) {}
  template <class E>
  void Choice(const OptionName& name, const E& value, OptionChoices<E> choices, const char*) {
    for (const auto& c : choices) {
      if (name.case_file && c.second == value) (*j_)[name.key] = c.first;
    }
  }
  void Integer(const OptionName& name, int value, int, int, const char*) { Write(name, value); }
  void Number(const OptionName& name, double value, const OptionRange&, const char*) {
    Write(name, mlid::Number(value));
  }
  void Bool(const OptionName& name, bool value, const char*) { Write(name, value); }
  template <class S>
  void Nested(const char*, const S& sub) {
    S::VisitFields(sub, *this);
  }

 private:
  void Write(const OptionName& name, json value) {
    if (name.case_file) (*j_)[name.key] = std::move(value);
  }
  json* j_;
};

json Options(const OutputErrorOptions& o) {
  json j = json::object();
  OptionWriter writer(&j);
  OutputErrorOptions::VisitFields(o, writer);
  if (o.noise == NoiseCovariance::kGiven) j["noise_covariance"] = Matrix(o.noise_covariance);
  return j;
}

// The options' "filter", written and read back by this one spelling.
const char* ToText(FilterErrorOptions::Filter f) {
  switch (f) {
    case FilterErrorOptions::Filter::kSteadyState:
      return "steady-state";
    case FilterErrorOptions::Filter::kExtended:
      return "extended";
    case FilterErrorOptions::Filter::kDiscreteSteadyState:
      return "discrete-steady-state";
  }
  return "?";
}

json Options(const FilterErrorOptions& o) {
  json j = json::object();
  OptionWriter writer(&j);
  const bool extended = o.filter == FilterErrorOptions::Filter::kExtended;
  if (!extended && o.linearization_state.size() > 0) {
    j["linearization_state"] = std::vector<double>(
        o.linearization_state.data(), o.linearization_state.data() + o.linearization_state.size());
    j["linearization_input"] = std::vector<double>(
        o.linearization_input.data(), o.linearization_input.data() + o.linearization_input.size());
  }
  if (!EstimatesMeasurementNoise(o.filter)) {
    FilterErrorOptions::VisitFields(o, writer);  // the steady-state filter's and the shared ones
    return j;
  }
  // The filters with R estimated: the shared options, then their own optimiser, R, P_0 and
  // sensitivities.
  const ExtendedFilterErrorOptions& x = o.extended;
  j["filter"] = ToText(o.filter);
  IntegratorOptions::VisitFields(o.integrator, writer);
  ExtendedFilterErrorOptions::VisitFields(x, writer);
  j.erase("noise_determinant_tolerance");  // of the optimiser, but not a key of these filters
  if (!extended) {                         // the EKF's alone
    j.erase("curvature_difference");
    j.erase("forward_curvature_step");
  }
  j["measurement_noise_std"] = x.measurement_noise_sigma;
  j["measurement_noise_free"] = x.measurement_noise_free;
  if (extended) j["initial_covariance"] = Matrix(x.initial_covariance);
  j["correlation_warning"] = o.correlation_warning;
  j["fit_max_lag"] = o.fit_max_lag;
  return j;
}

// Everything but the options, which differ by method.
json SummaryBody(const EstimationSummary& s, const Provenance& provenance) {
  json j;
  j["schema"] = "mlid-result/1";
  j["method"] = ToString(s.method);
  j["converged"] = s.converged();
  j["termination"] = ToString(s.termination);
  j["message"] = s.message;
  j["iterations"] = s.iterations;
  j["initial_cost"] = Number(s.initial_cost);
  j["final_cost"] = Number(s.final_cost);
  json log = json::array();
  for (const IterationRecord& r : s.log) {
    log.push_back({{"iteration", r.iteration},
                   {"cost", Number(r.cost)},
                   {"noise_determinant", Number(r.noise_determinant)},
                   {"relative_change", Number(r.relative_change)},
                   {"step_halvings", r.step_halvings},
                   {"lm_lambda", r.lm_lambda},
                   {"relative_step", Number(r.relative_step)},
                   {"sigma_step", Number(r.sigma_step)},
                   {"active_bounds", r.active_bounds.size()}});
  }
  j["log"] = log;
  json parameters = json::array();
  for (const ParameterEstimate& e : s.parameters) parameters.push_back(Estimate(e));
  j["parameters"] = parameters;
  json states = json::array();
  for (const ParameterEstimate& e : s.initial_states) states.push_back(Estimate(e));
  j["initial_states"] = states;
  j["free_labels"] = s.free_labels;
  j["covariance"] = Matrix(s.covariance);
  j["corrected_covariance"] = Matrix(s.corrected_covariance);
  j["correlation"] = Matrix(s.correlation);
  j["information_rank"] = s.information_rank;
  j["dropped_directions"] = s.dropped_directions;
  j["high_correlations"] = s.high_correlations;
  j["outputs"] = s.output_names;
  if (s.stabilisation_gain.size() > 0) {
    // Stabilised output error's K by state and output: {"alpha": {"alpha": 0.2}, ...}.
    json gain = json::object();
    for (Eigen::Index i = 0; i < s.stabilisation_gain.rows(); ++i) {
      json row = json::object();
      for (Eigen::Index k = 0; k < s.stabilisation_gain.cols(); ++k) {
        row[s.output_names.at(k)] = s.stabilisation_gain(i, k);
      }
      gain[s.stabilisation_states.at(i)] = row;
    }
    j["stabilisation_gain"] = gain;
  }
  json output_units = json::array();
  for (size_t i = 0; i < s.output_names.size(); ++i) output_units.push_back(OutputUnit(s, i));
  j["output_units"] = output_units;
  j["noise_covariance"] = Matrix(s.noise_covariance);
  j["noise_determinant"] = Number(s.noise_determinant);
  json fit = json::array();
  for (size_t i = 0; i < s.fit.size(); ++i) {
    const OutputFit& f = s.fit[i];
    fit.push_back({{"name", f.name},
                   {"unit", OutputUnit(s, i)},
                   {"residual_rms", Number(f.residual_rms)},
                   {"theil_inequality", Number(f.theil_inequality)},
                   {"coefficient_of_determination", Number(f.coefficient_of_determination)},
                   {"autocorrelation_lag1", Number(f.autocorrelation_lag1)},
                   {"autocorrelation_outside_band", Number(f.autocorrelation_outside_band)},
                   {"max_lag", f.max_lag},
                   {"num_samples", f.num_samples}});
  }
  j["fit"] = fit;
  json segment_fit = json::array();
  for (const SegmentFit& f : s.segment_fit) {
    const auto at = std::find(s.output_names.begin(), s.output_names.end(), f.output);
    segment_fit.push_back(
        {{"segment", f.segment},
         {"output", f.output},
         {"unit", at == s.output_names.end()
                      ? json(nullptr)
                      : OutputUnit(s, static_cast<size_t>(at - s.output_names.begin()))},
         {"num_samples", f.num_samples},
         {"residual_rms", Number(f.residual_rms)},
         {"mean_residual", Number(f.mean_residual)},
         {"noise_sigma", Number(f.noise_sigma)},
         {"noise_reference", ToString(f.noise_reference)},
         {"rms_over_noise", Number(f.rms_over_noise)},
         {"mean_residual_over_noise", Number(f.mean_residual_over_noise)},
         {"autocorrelation_lag1", Number(f.autocorrelation_lag1)},
         {"flagged", f.flagged()}});
  }
  j["segment_fit"] = segment_fit;
  j["segments"] = s.segment_names;
  json deleted = json::array();
  for (const EstimationSummary::Deletion& d : s.deletions) {
    deleted.push_back({{"segment", d.segment},
                       {"channel", d.samples.channel},
                       {"output", d.samples.output >= 0 &&
                                          d.samples.output < static_cast<int>(s.output_names.size())
                                      ? json(s.output_names[d.samples.output])
                                      : json(nullptr)},
                       {"reason", d.samples.reason},
                       {"begin_s", d.samples.begin_s},
                       {"end_s", d.samples.end_s},
                       {"samples", d.samples.samples}});
  }
  j["deleted"] = deleted;
  j["num_samples"] = s.num_samples;
  j["warnings"] = s.warnings;
  j["wall_time_s"] = s.wall_time_s;
  json p;
  p["mlid_version"] = MLID_VERSION_STRING;
  p["command"] = provenance.command;
  p["case_file"] = provenance.case_file;
  p["model_file"] = provenance.model_file;
  json files = json::array();
  for (const auto& f : provenance.input_files)
    files.push_back({{"path", f.first}, {"sha256", f.second}});
  // The estimate -> derivative-set link: the case's mapping (given, or named by the
  // case file's [case] derivative_set) travels with the numbers it maps.
  const std::optional<aircraft::DerivativeSetMapping>& mapping = provenance.derivative_set;
  const std::string& mapping_path = provenance.derivative_set_path;
  if (mapping) {
    json d = json::parse(aircraft::MappingToJson(*mapping));
    // The mapping file, beside the object it gave (input_files lists what the
    // estimation read; the reader of "derivative_set" ignores these two keys).
    if (!mapping_path.empty()) {
      d["file"] = mapping_path;
      d["sha256"] = Sha256OfFile(mapping_path);
    }
    j["derivative_set"] = d;
  }
  // Where the start values came from.
  json start;
  start["method"] = provenance.start_method;
  if (provenance.equation_error) {
    const EquationErrorSummary& e = *provenance.equation_error;
    start["formed"] = e.ok;
    start["message"] = e.message;
    start["iterations"] = e.iterations;
    json equations = json::array();
    for (size_t i = 0; i < e.equations.size(); ++i) {
      equations.push_back(
          {{"equation", e.equations[i]},
           {"residual_rms",
            Number(static_cast<Eigen::Index>(i) < e.residual_rms.size() ? e.residual_rms[i]
                                                                        : kNaN)}});
    }
    start["equations"] = equations;
    start["undetermined"] = e.undetermined;
    json values = json::array();
    for (int i = 0; i < e.parameters.size(); ++i) {
      const Parameter& q = e.parameters[i];
      if (!q.free) continue;
      values.push_back(
          {{"name", q.name},
           {"given", Number(i < e.start_values.size() ? e.start_values[i] : kNaN)},
           {"start", Number(q.value)},
           {"std_error", Number(i < e.standard_error.size() ? e.standard_error[i] : kNaN)}});
    }
    start["parameters"] = values;
  }
  j["start"] = start;
  p["input_files"] = files;
  p["timestamp_utc"] = provenance.timestamp_utc;
  p["jacobian_method"] = provenance.jacobian_method;
  j["provenance"] = p;
  return j;
}

json ReadJson(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw InputError("cannot open result file '" + path + "'");
  json j;
  try {
    in >> j;
  } catch (const json::parse_error& e) {
    throw InputError(path + ": not valid JSON: " + e.what());
  }
  if (!j.is_object() || !j.contains("parameters") || !j["parameters"].is_array()) {
    throw InputError(path + ": no \"parameters\" list (is this an mlid result file?)");
  }
  return j;
}

std::vector<std::pair<std::string, double>> NamedValues(const json& list, const std::string& path,
                                                        const char* list_name,
                                                        const char* name_key) {
  std::vector<std::pair<std::string, double>> out;
  for (const json& p : list) {
    if (!p.is_object() || !p.contains(name_key) || !p[name_key].is_string() ||
        !p.contains("value") || !p["value"].is_number()) {
      throw InputError(path + ": a \"" + list_name + "\" entry lacks a string " + name_key +
                       " or numeric value");
    }
    out.emplace_back(p[name_key].get<std::string>(), p["value"].get<double>());
  }
  return out;
}

}  // namespace

std::string UtcTimestamp() {
  const std::time_t now = std::time(nullptr);
  std::tm utc{};
  gmtime_r(&now, &utc);
  char buffer[32];
  std::strftime(buffer, sizeof(buffer), "%Y-%m-%dT%H:%M:%SZ", &utc);
  return buffer;
}

std::string SummaryToJson(const EstimationSummary& s, const OutputErrorOptions& options,
                          const Provenance& provenance) {
  json j = SummaryBody(s, provenance);
  j["options"] = Options(options);
  // 17 significant digits: nlohmann writes doubles round-trippable by default.
  return j.dump(2) + "\n";
}

std::string SummaryToJson(const EstimationSummary& s, const FilterErrorOptions& options,
                          const std::vector<std::string>& states, const Provenance& provenance,
                          int process_noise_elements) {
  // The summary's parameters: θ, the F elements (nx f_ii, or the lower triangle of a
  // full F) and, for the filters that estimate R, the ny ln σ_i of R.
  const bool extended = EstimatesMeasurementNoise(options.filter);
  const int n_states = static_cast<int>(states.size());
  const int n_f = process_noise_elements < 0 ? n_states : process_noise_elements;
  if (!ProcessNoiseLayout::IsLayout(n_f, n_states)) {
    throw InputError("result JSON: " + std::to_string(n_f) + " process-noise elements for " +
                     std::to_string(n_states) + " states");
  }
  const ProcessNoiseLayout layout(n_f, n_states);
  const size_t nx = static_cast<size_t>(n_f), nr = extended ? s.output_names.size() : 0;
  // A run that failed before its first evaluation (a model failure at the start values)
  // has no estimates; its result is written with empty lists.
  const bool failed_at_start = s.parameters.empty();
  if (!failed_at_start && s.parameters.size() < nx + nr) {
    throw InputError("result JSON: the summary has " + std::to_string(s.parameters.size()) +
                     " parameters, fewer than the " + std::to_string(nx) +
                     " process-noise elements" +
                     (extended ? " and " + std::to_string(nr) + " noise levels" : ""));
  }
  json j = SummaryBody(s, provenance);
  const size_t np = failed_at_start ? 0 : s.parameters.size() - nx - nr;
  json parameters = json::array(), process_noise = json::array(), noise = json::array();
  auto labelled = [](const char* key, const std::string& value, const json& e) {
    json out;
    out[key] = value;
    for (auto it = e.begin(); it != e.end(); ++it) out[it.key()] = it.value();
    return out;
  };
  for (size_t i = 0; i < s.parameters.size(); ++i) {
    const json e = Estimate(s.parameters[i]);
    if (i < np) {
      parameters.push_back(e);
    } else if (i < np + nx) {
      const auto [row, col] = layout.Element(static_cast<int>(i - np));
      json entry = labelled("state", states[row], e);
      if (col != row) entry["column"] = states[col];
      process_noise.push_back(entry);
    } else {
      noise.push_back(labelled("output", s.output_names[i - np - nx], e));
    }
  }
  j["parameters"] = parameters;
  j["process_noise"] = process_noise;
  if (extended) j["measurement_noise"] = noise;
  j["options"] = Options(options);
  return j.dump(2) + "\n";
}

void CheckWritableOutput(const std::string& path, const std::string& what) {
  namespace fs = std::filesystem;
  std::error_code error;
  if (fs::is_directory(path, error)) {
    throw InputError("cannot write " + what + " '" + path + "': it is a directory");
  }
  const fs::path parent = fs::path(path).parent_path();
  const std::string folder = parent.empty() ? "." : parent.string();
  if (!fs::is_directory(folder, error)) {
    throw InputError("cannot write " + what + " '" + path + "': the folder '" + folder +
                     "' does not exist");
  }
  if (::access(folder.c_str(), W_OK) != 0) {
    throw InputError("cannot write " + what + " '" + path + "': the folder '" + folder +
                     "' is not writable");
  }
}

void WriteResultJson(const std::string& path, const EstimationSummary& summary,
                     const OutputErrorOptions& options, const Provenance& provenance) {
  WriteWhole(path, SummaryToJson(summary, options, provenance), "result file");
}

void WriteResultJson(const std::string& path, const EstimationSummary& summary,
                     const FilterErrorOptions& options, const std::vector<std::string>& states,
                     const Provenance& provenance, int process_noise_elements) {
  WriteWhole(path, SummaryToJson(summary, options, states, provenance, process_noise_elements),
             "result file");
}

std::vector<std::pair<std::string, double>> ReadResultParameters(const std::string& path) {
  return NamedValues(ReadJson(path)["parameters"], path, "parameters", "name");
}

ResultFile ReadResultFile(const std::string& path) {
  const json j = ReadJson(path);
  ResultFile r;
  if (j.contains("method") && j["method"].is_string()) {
    const std::string text = j["method"].get<std::string>();
    r.method = ParseEstimationKind(text);
    if (!r.method) throw InputError(path + ": unknown \"method\" \"" + text + "\"");
  }
  if (j.contains("options") && j["options"].is_object() && j["options"].contains("filter") &&
      j["options"]["filter"].is_string()) {
    const std::string text = j["options"]["filter"].get<std::string>();
    for (FilterErrorOptions::Filter f :
         {FilterErrorOptions::Filter::kSteadyState, FilterErrorOptions::Filter::kExtended,
          FilterErrorOptions::Filter::kDiscreteSteadyState}) {
      if (text == ToText(f)) r.filter = f;
    }
    if (!r.filter) throw InputError(path + ": unknown options.filter \"" + text + "\"");
  }
  r.parameters = NamedValues(j["parameters"], path, "parameters", "name");
  if (j.contains("process_noise")) {
    if (!j["process_noise"].is_array())
      throw InputError(path + ": \"process_noise\" must be a list");
    for (const json& e : j["process_noise"]) {
      if (e.is_object() && e.contains("column")) {
        if (!e["column"].is_string() || !e.contains("state") || !e["state"].is_string() ||
            !e.contains("value") || !e["value"].is_number()) {
          throw InputError(path +
                           ": a \"process_noise\" entry with a column lacks a string state and "
                           "column or a numeric value");
        }
        r.process_noise_off_diagonal.push_back({e["state"].get<std::string>(),
                                                e["column"].get<std::string>(),
                                                e["value"].get<double>()});
      } else {
        const auto one = NamedValues(json::array({e}), path, "process_noise", "state");
        r.process_noise.push_back(one.front());
      }
    }
  }
  if (j.contains("initial_states") && j["initial_states"].is_array()) {
    for (const json& e : j["initial_states"]) {
      if (!e.is_object() || !e.contains("segment") || !e["segment"].is_string() ||
          !e.contains("name") || !e["name"].is_string() || !e.contains("value") ||
          !e["value"].is_number()) {
        throw InputError(path +
                         ": an \"initial_states\" entry lacks a string segment and name or a "
                         "numeric value");
      }
      r.initial_states.push_back({e["segment"].get<std::string>(), e["name"].get<std::string>(),
                                  e["value"].get<double>()});
    }
  }
  if (r.filter == FilterErrorOptions::Filter::kExtended &&
      j["options"].contains("initial_covariance")) {
    const json& rows = j["options"]["initial_covariance"];
    const int n = rows.is_array() ? static_cast<int>(rows.size()) : -1;
    if (n < 0) throw InputError(path + ": options.initial_covariance must be a list of rows");
    r.initial_covariance.resize(n, n);
    for (int a = 0; a < n; ++a) {
      for (int b = 0; b < n; ++b) {
        if (!rows[a].is_array() || static_cast<int>(rows[a].size()) != n ||
            !rows[a][b].is_number()) {
          throw InputError(path + ": options.initial_covariance must be " + std::to_string(n) +
                           " rows of " + std::to_string(n) + " numbers");
        }
        r.initial_covariance(a, b) = rows[a][b].get<double>();
      }
    }
  }
  if (j.contains("outputs") && j.contains("noise_covariance")) {
    const json& names = j["outputs"];
    const json& rows = j["noise_covariance"];
    if (!names.is_array() || !rows.is_array()) {
      throw InputError(path + ": \"outputs\" and \"noise_covariance\" must be lists");
    }
    for (const json& n : names) {
      if (!n.is_string()) throw InputError(path + ": \"outputs\" must hold strings");
      r.outputs.push_back(n.get<std::string>());
    }
    const int ny = static_cast<int>(r.outputs.size());
    if (!rows.empty()) {
      if (static_cast<int>(rows.size()) != ny) {
        throw InputError(path + ": \"noise_covariance\" has " + std::to_string(rows.size()) +
                         " rows for " + std::to_string(ny) + " outputs");
      }
      r.noise_covariance.resize(ny, ny);
      for (int a = 0; a < ny; ++a) {
        if (!rows[a].is_array() || static_cast<int>(rows[a].size()) != ny) {
          throw InputError(path + ": \"noise_covariance\" row " + std::to_string(a + 1) +
                           " must hold " + std::to_string(ny) + " numbers");
        }
        for (int b = 0; b < ny; ++b) {
          if (!rows[a][b].is_number()) {
            throw InputError(path + ": \"noise_covariance\" row " + std::to_string(a + 1) +
                             " holds a non-number (null: not estimated)");
          }
          r.noise_covariance(a, b) = rows[a][b].get<double>();
        }
      }
    }
  }
  return r;
}

void WriteTimeHistoriesCsv(const std::string& path, const EstimationSummary& summary,
                           const std::vector<Segment>& segments) {
  CheckWritableOutput(path, "time histories");
  std::ostringstream out;
  // A filter's model outputs are its one-step predictions, and the residuals its
  // innovations.
  const bool filter = summary.method == EstimationKind::kFilterError;
  const char* model = filter ? " predicted" : " model";
  const char* residual = filter ? " innovation" : " residual";
  out << "segment,time [s]";
  for (size_t i = 0; i < summary.output_names.size(); ++i) {
    const std::string& name = summary.output_names[i];
    // "alpha measured [deg]": the unit the model works in, when it declares one.
    const std::string unit = i < summary.output_units.size() && !summary.output_units[i].empty()
                                 ? " [" + summary.output_units[i] + "]"
                                 : "";
    out << "," << name << " measured" << unit << "," << name << model << unit << "," << name
        << residual << unit;
  }
  out << "\n";
  char buffer[40];
  for (size_t s = 0; s < segments.size() && s < summary.model_outputs.size(); ++s) {
    const Segment& seg = segments[s];
    const Eigen::MatrixXd& y = summary.model_outputs[s];
    for (int k = 0; k < seg.num_samples(); ++k) {
      out << s + 1;
      std::snprintf(buffer, sizeof(buffer), ",%.17g", seg.time_s[k]);
      out << buffer;
      for (int i = 0; i < y.rows(); ++i) {
        const double z = seg.measurements(i, k), m = y(i, k);
        std::snprintf(buffer, sizeof(buffer), ",%.17g", z);
        out << buffer;
        std::snprintf(buffer, sizeof(buffer), ",%.17g", m);
        out << buffer;
        std::snprintf(buffer, sizeof(buffer), ",%.17g", z - m);
        out << buffer;
      }
      out << "\n";
    }
  }
  WriteWhole(path, out.str(), "time histories");
}

}  // namespace mlid
