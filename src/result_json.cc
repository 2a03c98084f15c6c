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
#include <type_traits>
#include <utility>
#include <vector>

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

// The result is written as text in one pass (issue 11: building nlohmann's tree and dumping
// it took most of the writing), laid out exactly as nlohmann::json::dump(2) lays out its own:
// two-space indent, the members of every object sorted by key, doubles by nlohmann's
// shortest round-trip formatting, non-finite numbers as null. The files are byte-identical
// to those written through the tree (result_json_test checks it); they are read back with
// nlohmann.

std::string NumberText(double v) {
  if (!std::isfinite(v)) return "null";
  char buffer[64];
  const char* end = nlohmann::detail::to_chars(buffer, buffer + sizeof(buffer), v);
  return std::string(buffer, static_cast<size_t>(end - buffer));
}

std::string IntegerText(long long v) { return std::to_string(v); }
std::string BoolText(bool v) { return v ? "true" : "false"; }

// A JSON string: quotes, and the escapes nlohmann writes (\" \\ \b \f \n \r \t, \u00xx for
// the other control characters); UTF-8 passes through.
std::string Quoted(const std::string& text) {
  std::string out;
  out.reserve(text.size() + 2);
  out += '"';
  for (const char c : text) {
    switch (c) {
      case '"':
        out += "\\\"";
        break;
      case '\\':
        out += "\\\\";
        break;
      case '\b':
        out += "\\b";
        break;
      case '\f':
        out += "\\f";
        break;
      case '\n':
        out += "\\n";
        break;
      case '\r':
        out += "\\r";
        break;
      case '\t':
        out += "\\t";
        break;
      default:
        if (static_cast<unsigned char>(c) < 0x20) {
          char escape[8];
          std::snprintf(escape, sizeof(escape), "\\u%04x", static_cast<unsigned>(c));
          out += escape;
        } else {
          out += c;
        }
    }
  }
  out += '"';
  return out;
}

// An array whose elements are at depth `depth` + 1 (the top-level value is at depth 0).
class ArrayText {
 public:
  explicit ArrayText(int depth) : depth_(depth) {}
  int inner() const { return depth_ + 1; }
  void Add(std::string value) { elements_.push_back(std::move(value)); }
  std::string Close() const {
    if (elements_.empty()) return "[]";
    const std::string indent(2 * static_cast<size_t>(inner()), ' ');
    std::string out = "[\n";
    for (size_t i = 0; i < elements_.size(); ++i) {
      out += indent;
      out += elements_[i];
      out += i + 1 < elements_.size() ? ",\n" : "\n";
    }
    out.append(2 * static_cast<size_t>(depth_), ' ');
    out += ']';
    return out;
  }

 private:
  int depth_;
  std::vector<std::string> elements_;
};

// An object whose member values are at depth `depth` + 1; Set replaces a member of the same
// key, as assigning to a key of nlohmann's tree does, and Close sorts the members by key.
class ObjectText {
 public:
  explicit ObjectText(int depth) : depth_(depth) {}
  int inner() const { return depth_ + 1; }
  void Set(const std::string& key, std::string value) {
    for (auto& member : members_) {
      if (member.first == key) {
        member.second = std::move(value);
        return;
      }
    }
    members_.emplace_back(key, std::move(value));
  }
  void Erase(const std::string& key) {
    members_.erase(std::remove_if(members_.begin(), members_.end(),
                                  [&key](const auto& m) { return m.first == key; }),
                   members_.end());
  }
  void Number(const std::string& key, double v) { Set(key, NumberText(v)); }
  void Integer(const std::string& key, long long v) { Set(key, IntegerText(v)); }
  void Bool(const std::string& key, bool v) { Set(key, BoolText(v)); }
  void String(const std::string& key, const std::string& v) { Set(key, Quoted(v)); }
  std::string Close() {
    if (members_.empty()) return "{}";
    std::sort(members_.begin(), members_.end(),
              [](const auto& a, const auto& b) { return a.first < b.first; });
    const std::string indent(2 * static_cast<size_t>(inner()), ' ');
    std::string out = "{\n";
    for (size_t i = 0; i < members_.size(); ++i) {
      out += indent;
      out += Quoted(members_[i].first);
      out += ": ";
      out += members_[i].second;
      out += i + 1 < members_.size() ? ",\n" : "\n";
    }
    out.append(2 * static_cast<size_t>(depth_), ' ');
    out += '}';
    return out;
  }

 private:
  int depth_;
  std::vector<std::pair<std::string, std::string>> members_;
};

// A unit, or null when unknown.
std::string UnitText(const std::string& unit) { return unit.empty() ? "null" : Quoted(unit); }

// The unit of output i, or null.
std::string OutputUnit(const EstimationSummary& s, size_t i) {
  return UnitText(i < s.output_units.size() ? s.output_units[i] : std::string());
}

std::string StringsText(const std::vector<std::string>& values, int depth) {
  ArrayText a(depth);
  for (const std::string& v : values) a.Add(Quoted(v));
  return a.Close();
}

template <typename Number>
std::string NumbersText(const std::vector<Number>& values, int depth) {
  ArrayText a(depth);
  for (const Number v : values) {
    if constexpr (std::is_same_v<Number, bool>) {
      a.Add(BoolText(v));
    } else if constexpr (std::is_integral_v<Number>) {
      a.Add(IntegerText(static_cast<long long>(v)));
    } else {
      a.Add(NumberText(v));
    }
  }
  return a.Close();
}

std::string MatrixText(const Eigen::MatrixXd& m, int depth) {
  ArrayText rows(depth);
  for (Eigen::Index i = 0; i < m.rows(); ++i) {
    ArrayText row(rows.inner());
    for (Eigen::Index j = 0; j < m.cols(); ++j) row.Add(NumberText(m(i, j)));
    rows.Add(row.Close());
  }
  return rows.Close();
}

// nlohmann's dump(2) of a tree placed at `depth`: its lines after the first indented by
// the depth (a JSON text holds no raw newline inside a string).
std::string Nested(const json& value, int depth) {
  const std::string text = value.dump(2);
  const std::string indent(2 * static_cast<size_t>(depth), ' ');
  std::string out;
  out.reserve(text.size() + text.size() / 8);
  for (const char c : text) {
    out += c;
    if (c == '\n') out += indent;
  }
  return out;
}

// An estimate's members (not closed: the filter-error writer adds its state or output).
ObjectText Estimate(const ParameterEstimate& e, int depth) {
  ObjectText j(depth);
  j.String("name", e.name);
  if (e.kind == ParameterEstimate::Kind::kInitialState) j.String("segment", e.segment);
  j.Number("value", e.value);
  j.Number("std_dev", e.cramer_rao_sigma);
  j.Number("corrected_std_dev", e.corrected_sigma);
  j.Number("start_value", e.start_value);
  j.Bool("free", e.free);
  j.Number("lower", e.lower);
  j.Number("upper", e.upper);
  j.Bool("at_bound", e.at_bound);
  j.Bool("unidentifiable", e.unidentifiable);
  j.Bool("highly_correlated", e.highly_correlated);
  j.Set("unit", UnitText(e.unit));
  if (e.instrument) j.Bool("instrument", true);
  if (!std::isnan(e.sigma_without_deletion)) {
    j.Number("std_dev_without_deletion", e.sigma_without_deletion);
  }
  return j;
}

// The visitor of option_fields.h that writes every case-file option of a struct by its
// key and case-file spelling.
class OptionWriter {
 public:
  explicit OptionWriter(ObjectText* j) : j_(j) {}
  template <class E>
  void Choice(const OptionName& name, const E& value, OptionChoices<E> choices, const char*) {
    for (const auto& c : choices) {
      if (name.case_file && c.second == value) j_->String(name.key, c.first);
    }
  }
  void Integer(const OptionName& name, int value, int, int, const char*) {
    Write(name, IntegerText(value));
  }
  void Number(const OptionName& name, double value, const OptionRange&, const char*) {
    Write(name, NumberText(value));
  }
  void Bool(const OptionName& name, bool value, const char*) { Write(name, BoolText(value)); }
  template <class S>
  void Nested(const char*, const S& sub) {
    S::VisitFields(sub, *this);
  }

 private:
  void Write(const OptionName& name, std::string value) {
    if (name.case_file) j_->Set(name.key, std::move(value));
  }
  ObjectText* j_;
};

// The "options" object, at depth 1.
std::string Options(const OutputErrorOptions& o) {
  ObjectText j(1);
  OptionWriter writer(&j);
  OutputErrorOptions::VisitFields(o, writer);
  if (o.noise == NoiseCovariance::kGiven) {
    j.Set("noise_covariance", MatrixText(o.noise_covariance, j.inner()));
  }
  return j.Close();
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

std::string VectorText(const Eigen::VectorXd& v, int depth) {
  return NumbersText(std::vector<double>(v.data(), v.data() + v.size()), depth);
}

std::string Options(const FilterErrorOptions& o) {
  ObjectText j(1);
  OptionWriter writer(&j);
  const bool extended = o.filter == FilterErrorOptions::Filter::kExtended;
  if (!extended && o.linearization_state.size() > 0) {
    j.Set("linearization_state", VectorText(o.linearization_state, j.inner()));
    j.Set("linearization_input", VectorText(o.linearization_input, j.inner()));
  }
  if (!EstimatesMeasurementNoise(o.filter)) {
    FilterErrorOptions::VisitFields(o, writer);  // the steady-state filter's and the shared ones
    return j.Close();
  }
  // The filters with R estimated: the shared options, then their own optimiser, R, P_0 and
  // sensitivities.
  const ExtendedFilterErrorOptions& x = o.extended;
  j.String("filter", ToText(o.filter));
  IntegratorOptions::VisitFields(o.integrator, writer);
  ExtendedFilterErrorOptions::VisitFields(x, writer);
  j.Erase("noise_determinant_tolerance");  // of the optimiser, but not a key of these filters
  if (!extended) {                         // the EKF's alone
    j.Erase("curvature_difference");
    j.Erase("forward_curvature_step");
  }
  j.Set("measurement_noise_std", NumbersText(x.measurement_noise_sigma, j.inner()));
  j.Set("measurement_noise_free", NumbersText(x.measurement_noise_free, j.inner()));
  if (extended) j.Set("initial_covariance", MatrixText(x.initial_covariance, j.inner()));
  j.Number("correlation_warning", o.correlation_warning);
  j.Integer("fit_max_lag", o.fit_max_lag);
  return j.Close();
}

// Everything but the options, which differ by method, into the top-level object `j`.
void SummaryBody(const EstimationSummary& s, const Provenance& provenance, ObjectText* out) {
  ObjectText& j = *out;
  const int d = j.inner();  // depth of the top-level members' values
  j.String("schema", "mlid-result/1");
  j.String("method", ToString(s.method));
  j.Bool("converged", s.converged());
  j.String("termination", ToString(s.termination));
  j.String("message", s.message);
  j.Integer("iterations", s.iterations);
  j.Number("initial_cost", s.initial_cost);
  j.Number("final_cost", s.final_cost);
  ArrayText log(d);
  for (const IterationRecord& r : s.log) {
    ObjectText e(log.inner());
    e.Integer("iteration", r.iteration);
    e.Number("cost", r.cost);
    e.Number("noise_determinant", r.noise_determinant);
    e.Number("relative_change", r.relative_change);
    e.Integer("step_halvings", r.step_halvings);
    e.Number("lm_lambda", r.lm_lambda);
    e.Number("relative_step", r.relative_step);
    e.Number("sigma_step", r.sigma_step);
    e.Integer("active_bounds", static_cast<long long>(r.active_bounds.size()));
    log.Add(e.Close());
  }
  j.Set("log", log.Close());
  ArrayText parameters(d);
  for (const ParameterEstimate& e : s.parameters) {
    parameters.Add(Estimate(e, parameters.inner()).Close());
  }
  j.Set("parameters", parameters.Close());
  ArrayText states(d);
  for (const ParameterEstimate& e : s.initial_states) {
    states.Add(Estimate(e, states.inner()).Close());
  }
  j.Set("initial_states", states.Close());
  j.Set("free_labels", StringsText(s.free_labels, d));
  j.Set("covariance", MatrixText(s.covariance, d));
  j.Set("corrected_covariance", MatrixText(s.corrected_covariance, d));
  j.Set("correlation", MatrixText(s.correlation, d));
  j.Integer("information_rank", s.information_rank);
  j.Set("dropped_directions", StringsText(s.dropped_directions, d));
  j.Set("high_correlations", StringsText(s.high_correlations, d));
  j.Set("outputs", StringsText(s.output_names, d));
  if (s.stabilisation_gain.size() > 0) {
    // Stabilised output error's K by state and output: {"alpha": {"alpha": 0.2}, ...}.
    ObjectText gain(d);
    for (Eigen::Index i = 0; i < s.stabilisation_gain.rows(); ++i) {
      ObjectText row(gain.inner());
      for (Eigen::Index k = 0; k < s.stabilisation_gain.cols(); ++k) {
        row.Number(s.output_names.at(k), s.stabilisation_gain(i, k));
      }
      gain.Set(s.stabilisation_states.at(i), row.Close());
    }
    j.Set("stabilisation_gain", gain.Close());
  }
  ArrayText output_units(d);
  for (size_t i = 0; i < s.output_names.size(); ++i) output_units.Add(OutputUnit(s, i));
  j.Set("output_units", output_units.Close());
  j.Set("noise_covariance", MatrixText(s.noise_covariance, d));
  j.Number("noise_determinant", s.noise_determinant);
  ArrayText fit(d);
  for (size_t i = 0; i < s.fit.size(); ++i) {
    const OutputFit& f = s.fit[i];
    ObjectText e(fit.inner());
    e.String("name", f.name);
    e.Set("unit", OutputUnit(s, i));
    e.Number("residual_rms", f.residual_rms);
    e.Number("theil_inequality", f.theil_inequality);
    e.Number("coefficient_of_determination", f.coefficient_of_determination);
    e.Number("autocorrelation_lag1", f.autocorrelation_lag1);
    e.Number("autocorrelation_outside_band", f.autocorrelation_outside_band);
    e.Integer("max_lag", f.max_lag);
    e.Integer("num_samples", f.num_samples);
    fit.Add(e.Close());
  }
  j.Set("fit", fit.Close());
  ArrayText segment_fit(d);
  for (const SegmentFit& f : s.segment_fit) {
    const auto at = std::find(s.output_names.begin(), s.output_names.end(), f.output);
    ObjectText e(segment_fit.inner());
    e.String("segment", f.segment);
    e.String("output", f.output);
    e.Set("unit", at == s.output_names.end()
                      ? std::string("null")
                      : OutputUnit(s, static_cast<size_t>(at - s.output_names.begin())));
    e.Integer("num_samples", f.num_samples);
    e.Number("residual_rms", f.residual_rms);
    e.Number("mean_residual", f.mean_residual);
    e.Number("noise_sigma", f.noise_sigma);
    e.String("noise_reference", ToString(f.noise_reference));
    e.Number("rms_over_noise", f.rms_over_noise);
    e.Number("mean_residual_over_noise", f.mean_residual_over_noise);
    e.Number("autocorrelation_lag1", f.autocorrelation_lag1);
    e.Bool("flagged", f.flagged());
    segment_fit.Add(e.Close());
  }
  j.Set("segment_fit", segment_fit.Close());
  j.Set("segments", StringsText(s.segment_names, d));
  ArrayText deleted(d);
  for (const EstimationSummary::Deletion& x : s.deletions) {
    ObjectText e(deleted.inner());
    e.String("segment", x.segment);
    e.String("channel", x.samples.channel);
    e.Set("output",
          x.samples.output >= 0 && x.samples.output < static_cast<int>(s.output_names.size())
              ? Quoted(s.output_names[x.samples.output])
              : std::string("null"));
    e.String("reason", x.samples.reason);
    e.Number("begin_s", x.samples.begin_s);
    e.Number("end_s", x.samples.end_s);
    e.Integer("samples", x.samples.samples);
    deleted.Add(e.Close());
  }
  j.Set("deleted", deleted.Close());
  j.Integer("num_samples", s.num_samples);
  j.Set("warnings", StringsText(s.warnings, d));
  j.Number("wall_time_s", s.wall_time_s);
  ObjectText p(d);
  p.String("mlid_version", MLID_VERSION_STRING);
  p.String("command", provenance.command);
  p.String("case_file", provenance.case_file);
  p.String("model_file", provenance.model_file);
  ArrayText files(p.inner());
  for (const auto& f : provenance.input_files) {
    ObjectText e(files.inner());
    e.String("path", f.first);
    e.String("sha256", f.second);
    files.Add(e.Close());
  }
  // The estimate -> derivative-set link: the case's mapping (given, or named by the
  // case file's [case] derivative_set) travels with the numbers it maps.
  const std::optional<aircraft::DerivativeSetMapping>& mapping = provenance.derivative_set;
  const std::string& mapping_path = provenance.derivative_set_path;
  if (mapping) {
    json m = json::parse(aircraft::MappingToJson(*mapping));
    // The mapping file, beside the object it gave (input_files lists what the
    // estimation read; the reader of "derivative_set" ignores these two keys).
    if (!mapping_path.empty()) {
      m["file"] = mapping_path;
      m["sha256"] = Sha256OfFile(mapping_path);
    }
    j.Set("derivative_set", Nested(m, d));
  }
  // Where the start values came from.
  ObjectText start(d);
  start.String("method", provenance.start_method);
  if (provenance.equation_error) {
    const EquationErrorSummary& e = *provenance.equation_error;
    start.Bool("formed", e.ok);
    start.String("message", e.message);
    start.Integer("iterations", e.iterations);
    ArrayText equations(start.inner());
    for (size_t i = 0; i < e.equations.size(); ++i) {
      ObjectText q(equations.inner());
      q.String("equation", e.equations[i]);
      q.Number("residual_rms",
               static_cast<Eigen::Index>(i) < e.residual_rms.size() ? e.residual_rms[i] : kNaN);
      equations.Add(q.Close());
    }
    start.Set("equations", equations.Close());
    start.Set("undetermined", StringsText(e.undetermined, start.inner()));
    ArrayText values(start.inner());
    for (int i = 0; i < e.parameters.size(); ++i) {
      const Parameter& q = e.parameters[i];
      if (!q.free) continue;
      ObjectText v(values.inner());
      v.String("name", q.name);
      v.Number("given", i < e.start_values.size() ? e.start_values[i] : kNaN);
      v.Number("start", q.value);
      v.Number("std_error", i < e.standard_error.size() ? e.standard_error[i] : kNaN);
      values.Add(v.Close());
    }
    start.Set("parameters", values.Close());
  }
  j.Set("start", start.Close());
  p.Set("input_files", files.Close());
  p.String("timestamp_utc", provenance.timestamp_utc);
  p.String("jacobian_method", provenance.jacobian_method);
  j.Set("provenance", p.Close());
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
  ObjectText j(0);
  SummaryBody(s, provenance, &j);
  j.Set("options", Options(options));
  return j.Close() + "\n";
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
  ObjectText j(0);
  SummaryBody(s, provenance, &j);
  const size_t np = failed_at_start ? 0 : s.parameters.size() - nx - nr;
  const int d = j.inner();
  ArrayText parameters(d), process_noise(d), noise(d);
  for (size_t i = 0; i < s.parameters.size(); ++i) {
    ObjectText e = Estimate(s.parameters[i], d + 1);
    if (i < np) {
      parameters.Add(e.Close());
    } else if (i < np + nx) {
      const auto [row, col] = layout.Element(static_cast<int>(i - np));
      e.String("state", states[row]);
      if (col != row) e.String("column", states[col]);
      process_noise.Add(e.Close());
    } else {
      e.String("output", s.output_names[i - np - nx]);
      noise.Add(e.Close());
    }
  }
  j.Set("parameters", parameters.Close());
  j.Set("process_noise", process_noise.Close());
  if (extended) j.Set("measurement_noise", noise.Close());
  j.Set("options", Options(options));
  return j.Close() + "\n";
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
