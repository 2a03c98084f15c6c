// SPDX-License-Identifier: Apache-2.0
// The `mlid._mlid` extension module: the library's readers, case files and estimators for
// Python (docs/python.md). Like the CLI it only connects the library's edges: each run
// function does what the matching `mlid` subcommand does in tools/mlid/main.cc, with the
// result handed back as Python objects instead of printed.
#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "mlid/aerodb/aero_database.h"
#include "mlid/aerodb/daveml.h"
#include "mlid/aerodb/jsbsim.h"
#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/aircraft/flight_case.h"
#include "mlid/case_file.h"
#include "mlid/equation_error.h"
#include "mlid/error.h"
#include "mlid/filter_error.h"
#include "mlid/gap.h"
#include "mlid/io/ascii_reader.h"
#include "mlid/io/csv_reader.h"
#include "mlid/io/hash.h"
#include "mlid/io/mat_reader.h"
#include "mlid/io/record_writer.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "mlid/result_json.h"
#include "mlid/result_mat.h"
#include "mlid/simulation.h"
#include "mlid/simulation_case.h"
#include "mlid/smoothing.h"
#include "mlid/version.h"

namespace py = pybind11;

namespace {

// ---------------------------------------------------------------------------------------
// Records

// "csv", "ascii" or "mat" from the file name when the caller gives no format.
std::string FormatOf(const std::string& path, const std::string& format) {
  if (!format.empty()) return format;
  const size_t dot = path.find_last_of('.');
  std::string ext = dot == std::string::npos ? "" : path.substr(dot + 1);
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (ext == "csv") return "csv";
  if (ext == "mat") return "mat";
  if (ext == "asc" || ext == "txt" || ext == "dat") return "ascii";
  throw mlid::InputError("read_record '" + path +
                         "': cannot tell the format from the name; give format=\"csv\", "
                         "\"ascii\" or \"mat\"");
}

// columns={"alpha": (6, "rad"), "q": {"column": 8, "unit": "deg/s"}, "de": 2}
std::vector<mlid::ColumnSpec> Columns(const py::dict& columns, const std::string& path) {
  std::vector<mlid::ColumnSpec> out;
  for (const auto& item : columns) {
    mlid::ColumnSpec c;
    c.name = py::cast<std::string>(item.first);
    const py::handle v = item.second;
    if (py::isinstance<py::dict>(v)) {
      const py::dict d = py::reinterpret_borrow<py::dict>(v);
      if (!d.contains("column")) {
        throw mlid::InputError("read_record '" + path + "': columns['" + c.name +
                               "'] needs a 'column' (1-based)");
      }
      c.column = py::cast<int>(d["column"]);
      if (d.contains("unit")) c.unit = py::cast<std::string>(d["unit"]);
    } else if (py::isinstance<py::tuple>(v) || py::isinstance<py::list>(v)) {
      const py::sequence s = py::reinterpret_borrow<py::sequence>(v);
      if (s.size() < 1 || s.size() > 2) {
        throw mlid::InputError("read_record '" + path + "': columns['" + c.name +
                               "'] is (column, unit), got " + std::to_string(s.size()) + " items");
      }
      c.column = py::cast<int>(s[0]);
      if (s.size() == 2) c.unit = py::cast<std::string>(s[1]);
    } else {
      c.column = py::cast<int>(v);
    }
    out.push_back(c);
  }
  return out;
}

std::vector<mlid::Record> ReadRecords(const std::string& path, const std::string& format_in,
                                      const py::dict& columns, int time_column,
                                      const std::string& time_unit, const std::string& variable,
                                      int skip_lines, const std::string& time_channel,
                                      const std::string& separator, bool split_at_time_jumps,
                                      bool allow_missing_values) {
  const std::string format = FormatOf(path, format_in);
  if (format == "csv") {
    mlid::CsvReadOptions o;
    o.time_channel = time_channel;
    if (separator.size() != 1) {
      throw mlid::InputError("read_record '" + path + "': separator must be one character");
    }
    o.separator = separator[0];
    o.allow_missing_values = allow_missing_values;
    if (split_at_time_jumps) return mlid::ReadCsvSegments(path, o);
    return {mlid::ReadCsvRecord(path, o)};
  }
  if (format == "ascii") {
    mlid::AsciiReadOptions o;
    o.time_column = time_column;
    o.time_unit = time_unit;
    o.columns = Columns(columns, path);
    o.skip_lines = skip_lines;
    o.allow_missing_values = allow_missing_values;
    o.split_at_time_jumps = split_at_time_jumps;
    if (split_at_time_jumps) return mlid::ReadAsciiSegments(path, o);
    return {mlid::ReadAsciiRecord(path, o)};
  }
  if (format == "mat") {
    mlid::MatReadOptions o;
    o.variable = variable;
    o.time_column = time_column;
    o.time_unit = time_unit;
    o.columns = Columns(columns, path);
    o.allow_missing_values = allow_missing_values;
    o.split_at_time_jumps = split_at_time_jumps;
    if (split_at_time_jumps) return mlid::ReadMatSegments(path, o);
    return {mlid::ReadMatRecord(path, o)};
  }
  throw mlid::InputError("read_record '" + path + "': format must be \"csv\", \"ascii\" or " +
                         "\"mat\", not \"" + format + "\"");
}

// ---------------------------------------------------------------------------------------
// Runs: the iteration callback, Ctrl-C and the GIL

// The one callback the optimiser sees during a run from Python. The run itself goes without
// the GIL; at each iteration this takes it, lets Python handle pending signals (Ctrl-C raises
// KeyboardInterrupt there) and calls the user's callback with the iteration record. Either
// raising, or the user's callback returning False, stops the optimiser; an exception is
// raised again once the run has returned (Rethrow).
class RunGuard {
 public:
  explicit RunGuard(py::object callback) : callback_(std::move(callback)) {}

  bool operator()(const mlid::IterationRecord& r) {
    py::gil_scoped_acquire gil;
    if (error_) return false;
    if (PyErr_CheckSignals() != 0) {
      error_.emplace();  // fetches KeyboardInterrupt (or what a signal handler raised)
      return false;
    }
    if (callback_.is_none()) return true;
    try {
      const py::object answer = callback_(r);
      // None (no return statement) continues; a false value stops.
      if (answer.is_none()) return true;
      const int truth = PyObject_IsTrue(answer.ptr());
      if (truth < 0) throw py::error_already_set();
      return truth == 1;
    } catch (py::error_already_set& e) {
      error_.emplace(std::move(e));
      return false;
    }
  }

  // With the GIL held, after the run.
  void Rethrow() {
    if (!error_) return;
    py::error_already_set e = std::move(*error_);
    error_.reset();
    throw e;
  }

  std::function<bool(const mlid::IterationRecord&)> Function() {
    return [this](const mlid::IterationRecord& r) { return (*this)(r); };
  }

 private:
  py::object callback_;
  std::optional<py::error_already_set> error_;
};

// ---------------------------------------------------------------------------------------
// Models and cases

// A case file, or a case text, loaded once; the runs below copy it, so that one case can
// be run again (with other start values) and is never changed by a run.
struct Case {
  std::shared_ptr<mlid::CaseDefinition> definition;
  bool model_from_text = false;  // the model names no file (no fingerprint in provenance)
};

// An estimate, a prediction: the summary with the case as it was run, for writing the
// result JSON, the time histories and the .mat file as the CLI writes them.
struct Result {
  mlid::EstimationSummary summary;
  std::shared_ptr<const mlid::CaseDefinition> run;
  bool model_from_text = false;
  std::optional<mlid::EquationErrorSummary> equation_error;
  std::string command;
};

// One segment's measured and model outputs, as the time-histories CSV has them.
struct TimeHistory {
  std::string segment;
  std::vector<std::string> outputs, output_units, inputs;
  Eigen::VectorXd time_s;
  Eigen::MatrixXd measured, model, residual, input_values, used;
  bool filter = false;
};

// The CLI's MakeProvenance (tools/mlid/main.cc), with the model file's fingerprint only
// when the model came from a file.
mlid::Provenance MakeProvenance(const Result& r) {
  const mlid::CaseDefinition& c = *r.run;
  mlid::Provenance p;
  p.command = r.command;
  p.case_file = c.path;
  p.model_file = c.model_path;
  std::ifstream probe(c.path);
  if (probe) p.input_files.emplace_back(c.path, mlid::Sha256OfFile(c.path));
  if (!r.model_from_text)
    p.input_files.emplace_back(c.model_path, mlid::Sha256OfFile(c.model_path));
  for (const mlid::CaseRecord& rec : c.records) {
    p.input_files.emplace_back(rec.path, mlid::Sha256OfFile(rec.path));
  }
  p.timestamp_utc = mlid::UtcTimestamp();
  p.jacobian_method = mlid::ToString(c.estimation_model->jacobian_method());
  p.derivative_set = c.derivative_set;
  p.derivative_set_path = c.derivative_set_path;
  p.start_method = mlid::ToString(c.start);
  p.equation_error = r.equation_error;
  return p;
}

std::string ResultJson(const Result& r) {
  const mlid::CaseDefinition& c = *r.run;
  const mlid::Provenance p = MakeProvenance(r);
  if (r.summary.method == mlid::EstimationKind::kFilterError) {
    return mlid::SummaryToJson(r.summary, c.filter_error_options,
                               c.estimation_model->signature().states, p, c.process_noise.size());
  }
  return mlid::SummaryToJson(r.summary, c.options, p);
}

void WriteResultJson(const Result& r, const std::string& path) {
  const mlid::CaseDefinition& c = *r.run;
  const mlid::Provenance p = MakeProvenance(r);
  if (r.summary.method == mlid::EstimationKind::kFilterError) {
    mlid::WriteResultJson(path, r.summary, c.filter_error_options,
                          c.estimation_model->signature().states, p, c.process_noise.size());
  } else {
    mlid::WriteResultJson(path, r.summary, c.options, p);
  }
}

std::vector<TimeHistory> TimeHistories(const Result& r) {
  std::vector<TimeHistory> out;
  const mlid::EstimationSummary& s = r.summary;
  const std::vector<mlid::Segment>& segments = r.run->segments;
  const mlid::ModelSignature& sig = r.run->estimation_model->signature();
  for (size_t k = 0; k < segments.size() && k < s.model_outputs.size(); ++k) {
    const mlid::Segment& seg = segments[k];
    TimeHistory h;
    h.segment = seg.name;
    h.outputs = s.output_names;
    h.output_units = s.output_units;
    h.output_units.resize(h.outputs.size());
    h.inputs = sig.inputs;
    h.time_s = seg.time_s;
    h.measured = seg.measurements.transpose();
    h.model = s.model_outputs[k].transpose();
    h.residual = h.measured - h.model;
    h.input_values = seg.inputs.transpose();
    h.used = seg.output_used.size() ? Eigen::MatrixXd(seg.output_used.transpose())
                                    : Eigen::MatrixXd::Ones(h.measured.rows(), h.measured.cols());
    h.filter = s.method == mlid::EstimationKind::kFilterError;
    out.push_back(std::move(h));
  }
  return out;
}

// Parameter values from a result JSON path, a Result or a {name: value} mapping, set by
// name as the CLI's ApplyResult does.
void ApplyParameters(const py::object& parameters, mlid::CaseDefinition* c) {
  std::vector<std::pair<std::string, double>> values;
  std::string from;
  if (py::isinstance<py::str>(parameters)) {
    from = py::cast<std::string>(parameters);
    values = mlid::ReadResultParameters(from);
  } else if (py::isinstance<Result>(parameters)) {
    from = "the result";
    for (const mlid::ParameterEstimate& p : parameters.cast<const Result&>().summary.parameters) {
      values.emplace_back(p.name, p.value);
    }
  } else {
    from = "parameters";
    for (const auto& item : py::cast<py::dict>(parameters)) {
      values.emplace_back(py::cast<std::string>(item.first), py::cast<double>(item.second));
    }
  }
  for (const auto& [name, value] : values) {
    if (c->parameters.Find(name) < 0) {
      throw mlid::InputError(from + ": parameter '" + name + "' is not in the model " +
                             c->model_path);
    }
    c->parameters.SetValue(name, value);
  }
}

// mlid estimate: the CLI's RunCase without printing (tools/mlid/main.cc).
Result Estimate(const Case& input, const py::object& callback, const std::string& command) {
  auto c = std::make_shared<mlid::CaseDefinition>(*input.definition);
  Result r;
  r.model_from_text = input.model_from_text;
  r.command = command;
  RunGuard guard(callback);
  {
    py::gil_scoped_release release;
    c->options.optimizer.callback = guard.Function();
    c->filter_error_options.callback = guard.Function();
    c->filter_error_options.extended.optimizer.callback = guard.Function();
    if (c->start == mlid::StartMethod::kEquationError) {
      r.equation_error = mlid::StartFromEquationError(*c->estimation_model, c->parameters,
                                                      c->segments, c->equation_error_options);
      c->parameters = r.equation_error->parameters;
    }
    r.summary =
        c->method == mlid::EstimationMethod::kFilterError
            ? mlid::EstimateFilterError(*c->estimation_model, c->parameters, c->process_noise,
                                        c->segments, c->filter_error_options)
            : mlid::EstimateOutputError(*c->estimation_model, c->parameters, c->segments,
                                        c->options);
    c->options.optimizer.callback = nullptr;
    c->filter_error_options.callback = nullptr;
    c->filter_error_options.extended.optimizer.callback = nullptr;
    mlid::LabelUnits(c->model, &r.summary);
  }
  guard.Rethrow();
  r.run = c;
  return r;
}

// mlid predict (tools/mlid/main.cc's Predict, without printing): the model at given values,
// the per-segment figures referred to the identification's noise when a result file or
// Result gives one.
Result Predict(const Case& input, const py::object& parameters, const std::string& command) {
  auto c = std::make_shared<mlid::CaseDefinition>(*input.definition);
  Result r;
  r.model_from_text = input.model_from_text;
  r.command = command;
  if (!parameters.is_none()) ApplyParameters(parameters, c.get());
  {
    py::gil_scoped_release release;
    r.summary =
        mlid::PredictOutputError(*c->estimation_model, c->parameters, c->segments, c->options);
    mlid::LabelUnits(c->model, &r.summary);
  }
  std::vector<std::string> outputs;
  Eigen::MatrixXd noise;
  if (py::isinstance<py::str>(parameters)) {
    const mlid::ResultFile f = mlid::ReadResultFile(py::cast<std::string>(parameters));
    outputs = f.outputs;
    noise = f.noise_covariance;
  } else if (py::isinstance<Result>(parameters)) {
    const Result& given = parameters.cast<const Result&>();
    outputs = given.summary.output_names;
    noise = given.summary.noise_covariance;
  }
  if (noise.size() > 0) mlid::ReferSegmentFitToNoise(outputs, noise, &r.summary);
  r.run = c;
  return r;
}

// mlid simulate on a case: every segment on its recorded inputs (Simulate in main.cc).
std::vector<mlid::Record> SimulateCase(const Case& input, const py::object& parameters,
                                       long long seed, bool states) {
  mlid::CaseDefinition c = *input.definition;
  if (!parameters.is_none()) ApplyParameters(parameters, &c);
  if (py::isinstance<py::str>(parameters)) {
    // The result's initial states of the segments it names (main.cc's ApplyInitialStates).
    const mlid::ResultFile r = mlid::ReadResultFile(py::cast<std::string>(parameters));
    const std::vector<std::string>& names = c.model.model->signature().states;
    for (mlid::Segment& seg : c.segments) {
      for (const mlid::ResultFile::InitialState& x : r.initial_states) {
        const auto at = std::find(names.begin(), names.end(), x.state);
        if (x.segment != seg.name || at == names.end() ||
            at - names.begin() >= seg.initial_state.size()) {
          continue;
        }
        seg.initial_state[at - names.begin()] = x.value;
      }
    }
  } else if (py::isinstance<Result>(parameters)) {
    const Result& given = parameters.cast<const Result&>();
    const std::vector<std::string>& names = c.model.model->signature().states;
    for (mlid::Segment& seg : c.segments) {
      for (const mlid::ParameterEstimate& x : given.summary.initial_states) {
        const auto at = std::find(names.begin(), names.end(), x.name);
        if (x.segment != seg.name || at == names.end() ||
            at - names.begin() >= seg.initial_state.size()) {
          continue;
        }
        seg.initial_state[at - names.begin()] = x.value;
      }
    }
  }
  mlid::MeasurementNoise noise;
  if (seed >= 0) noise.seed = static_cast<std::uint64_t>(seed);
  std::vector<mlid::Record> out;
  py::gil_scoped_release release;
  for (const mlid::Segment& seg : c.segments) {
    const mlid::Model& model = c.gusts.empty() ? *c.model.model : *c.estimation_model;
    mlid::Record r =
        mlid::SimulateRecord(model, c.parameters.values(), seg, c.model.input_channels,
                             c.model.output_channels, c.options.integrator, noise, states);
    mlid::LabelRecordUnits(c.model, &r);
    out.push_back(std::move(r));
  }
  return out;
}

// mlid simulate on a simulation file ([simulation]).
mlid::Record SimulateFile(const std::string& path, const py::object& parameters, long long seed,
                          bool states) {
  mlid::SimulationCase sc = mlid::LoadSimulationCase(path);
  if (seed >= 0) sc.noise.seed = static_cast<std::uint64_t>(seed);
  if (!parameters.is_none()) {
    mlid::ParameterSet ps = sc.model.parameters;
    ps.set_values(sc.parameters);
    if (py::isinstance<py::str>(parameters)) {
      for (const auto& p : mlid::ReadResultParameters(py::cast<std::string>(parameters)))
        ps.SetValue(p.first, p.second);
    } else if (py::isinstance<Result>(parameters)) {
      for (const mlid::ParameterEstimate& p : parameters.cast<const Result&>().summary.parameters)
        ps.SetValue(p.name, p.value);
    } else {
      for (const auto& item : py::cast<py::dict>(parameters))
        ps.SetValue(py::cast<std::string>(item.first), py::cast<double>(item.second));
    }
    sc.parameters = ps.values();
  }
  py::gil_scoped_release release;
  mlid::Record r = mlid::SimulateRecord(*sc.model.model, sc.parameters, sc.segment,
                                        sc.model.input_channels, sc.model.output_channels,
                                        sc.integrator, sc.noise, states || sc.write_states);
  r.SetMetadata("noise_seed", std::to_string(sc.noise.seed));
  mlid::LabelRecordUnits(sc.model, &r);
  return r;
}

bool IsSimulationFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw mlid::InputError("cannot open '" + path + "'");
  std::string line;
  while (std::getline(in, line)) {
    const size_t start = line.find_first_not_of(" \t");
    if (start != std::string::npos && line.compare(start, 12, "[simulation]") == 0) return true;
  }
  return false;
}

py::dict Metadata(const mlid::Record& r) {
  py::dict d;
  for (const auto& [k, v] : r.metadata()) d[py::str(k)] = v;
  return d;
}

py::list Terms(const mlid::aircraft::DerivativeSet& set) {
  py::list out;
  for (const mlid::aircraft::CoefficientBuildup& b : set.coefficients) {
    for (const mlid::aircraft::AeroTerm& t : b.terms) {
      py::dict d;
      d["coefficient"] = mlid::aircraft::ToString(b.coefficient);
      d["derivative"] = t.derivative;
      d["regressor"] = t.regressor;
      d["variables"] = t.value.variables();
      d["breakpoints"] = t.value.breakpoints();
      d["value"] = t.value.is_constant() ? py::object(py::float_(t.value.at(0)))
                                         : py::object(py::cast(t.value.values()));
      d["sigma"] = t.sigma.is_constant() ? py::object(py::float_(t.sigma.at(0)))
                                         : py::object(py::cast(t.sigma.values()));
      out.append(d);
    }
  }
  return out;
}

}  // namespace

PYBIND11_MODULE(_mlid, m) {
  m.doc() = "mlid: maximum-likelihood identification of aircraft from flight-test records";
  m.attr("__version__") = MLID_VERSION_STRING;

  // The library's InputError (bad user input: a file, a model text, an option) as
  // mlid.InputError, a ValueError, with the library's message (file, line, key).
  py::register_exception<mlid::InputError>(m, "InputError", PyExc_ValueError);

  // --- records
  py::class_<mlid::Channel>(m, "Channel", "One named channel of a record, in SI units.")
      .def_readonly("name", &mlid::Channel::name)
      .def_readonly("unit", &mlid::Channel::si_unit, "SI unit after conversion")
      .def_readonly("source_unit", &mlid::Channel::source_unit, "unit the file gave")
      .def_property_readonly("values", [](const mlid::Channel& c) { return c.values; })
      .def("__repr__", [](const mlid::Channel& c) {
        return "<mlid.Channel " + c.name + " [" + c.si_unit + "], " +
               std::to_string(c.values.size()) + " samples>";
      });

  py::class_<mlid::Record>(m, "Record", "A flight record: time axis and named SI channels.")
      .def_property_readonly("source", &mlid::Record::source)
      .def_property_readonly(
          "time", [](const mlid::Record& r) { return r.time_s(); }, "time in s (NumPy array)")
      .def_property_readonly("sample_time", &mlid::Record::sample_time_s, "Δt in s")
      .def_property_readonly("num_samples", &mlid::Record::num_samples)
      .def_property_readonly("names",
                             [](const mlid::Record& r) {
                               std::vector<std::string> n;
                               for (const mlid::Channel& c : r.channels()) n.push_back(c.name);
                               return n;
                             })
      .def_property_readonly(
          "units",
          [](const mlid::Record& r) {
            std::map<std::string, std::string> u;
            for (const mlid::Channel& c : r.channels()) u[c.name] = c.si_unit;
            return u;
          },
          "{channel: SI unit}")
      .def_property_readonly(
          "source_units",
          [](const mlid::Record& r) {
            std::map<std::string, std::string> u;
            for (const mlid::Channel& c : r.channels()) u[c.name] = c.source_unit;
            return u;
          },
          "{channel: unit the file gave}")
      .def_property_readonly("channels", &mlid::Record::channels)
      .def_property_readonly("metadata", &Metadata)
      .def("channel", &mlid::Record::channel, py::arg("name"))
      .def("__getitem__",
           [](const mlid::Record& r, const std::string& name) {
             if (name == "time") return Eigen::VectorXd(r.time_s());
             // A missing channel is a KeyError, with the library's message (the names).
             if (!r.HasChannel(name)) {
               try {
                 r.channel(name);
               } catch (const mlid::InputError& e) {
                 throw py::key_error(e.what());
               }
             }
             return Eigen::VectorXd(r.values(name));
           })
      .def("__contains__", &mlid::Record::HasChannel)
      .def("__len__", &mlid::Record::num_samples)
      .def(
          "write_csv",
          [](const mlid::Record& r, const std::string& path) { mlid::WriteCsvRecord(r, path); },
          py::arg("path"), "write as CSV (round-trip exact, SI units)")
      .def("__repr__", [](const mlid::Record& r) {
        return "<mlid.Record " + r.source() + ": " + std::to_string(r.num_samples()) +
               " samples, " + std::to_string(r.channels().size()) + " channels>";
      });

  m.def("read_records", &ReadRecords, py::arg("path"), py::arg("format") = "",
        py::arg("columns") = py::dict(), py::arg("time_column") = 1, py::arg("time_unit") = "s",
        py::arg("variable") = "", py::arg("skip_lines") = 0, py::arg("time_channel") = "time",
        py::arg("separator") = ",", py::arg("split_at_time_jumps") = false,
        py::arg("allow_missing_values") = false,
        "Read a record (CSV, headerless ASCII with columns=, .mat with columns=) into SI "
        "channels; a list of records, one per piece when split_at_time_jumps.");

  // --- models
  py::class_<mlid::Parameter>(m, "Parameter", "A model parameter: value, free flag, bounds.")
      .def_readonly("name", &mlid::Parameter::name)
      .def_readonly("value", &mlid::Parameter::value)
      .def_readonly("free", &mlid::Parameter::free)
      .def_readonly("lower", &mlid::Parameter::lower)
      .def_readonly("upper", &mlid::Parameter::upper)
      .def_readonly("unit", &mlid::Parameter::unit)
      .def_readonly("instrument", &mlid::Parameter::instrument)
      .def("__repr__", [](const mlid::Parameter& p) {
        std::ostringstream o;
        o.precision(10);
        o << "<mlid.Parameter " << p.name << " = " << p.value << (p.free ? " (free)" : " (held)")
          << ">";
        return o.str();
      });

  py::class_<mlid::ModelDefinition>(m, "Model", "A compiled text model (docs/model-file.md).")
      .def_static("load", &mlid::LoadModelFile, py::arg("path"), "load a model file (TOML)")
      .def_static("from_text", &mlid::ParseModelText, py::arg("text"), py::arg("name") = "<python>",
                  "compile a model from text in the model-file language; name labels messages")
      .def_readonly("source", &mlid::ModelDefinition::source)
      .def_property_readonly(
          "states", [](const mlid::ModelDefinition& d) { return d.model->signature().states; })
      .def_property_readonly(
          "inputs", [](const mlid::ModelDefinition& d) { return d.model->signature().inputs; })
      .def_property_readonly(
          "outputs", [](const mlid::ModelDefinition& d) { return d.model->signature().outputs; })
      .def_property_readonly(
          "constants",
          [](const mlid::ModelDefinition& d) { return d.model->signature().constants; })
      .def_property_readonly(
          "parameters", [](const mlid::ModelDefinition& d) { return d.parameters.parameters(); })
      .def_readonly("input_channels", &mlid::ModelDefinition::input_channels)
      .def_readonly("output_channels", &mlid::ModelDefinition::output_channels)
      .def_readonly("state_units", &mlid::ModelDefinition::state_units)
      .def_readonly("input_units", &mlid::ModelDefinition::input_units)
      .def_readonly("output_units", &mlid::ModelDefinition::output_units)
      .def_property_readonly("initial_state",
                             [](const mlid::ModelDefinition& d) { return d.initial_state; })
      .def("__repr__", [](const mlid::ModelDefinition& d) {
        const mlid::ModelSignature& s = d.model->signature();
        return "<mlid.Model " + d.source + ": " + std::to_string(s.num_states()) + " states, " +
               std::to_string(s.num_inputs()) + " inputs, " + std::to_string(s.num_outputs()) +
               " outputs, " + std::to_string(s.num_parameters()) + " parameters>";
      });

  py::class_<mlid::Segment>(m, "Segment", "What the estimator sees of one manoeuvre.")
      .def_readonly("name", &mlid::Segment::name)
      .def_readonly("sample_time", &mlid::Segment::sample_time_s)
      .def_property_readonly("time", [](const mlid::Segment& s) { return s.time_s; })
      .def_property_readonly(
          "inputs", [](const mlid::Segment& s) { return Eigen::MatrixXd(s.inputs.transpose()); },
          "N × nu, the model's units")
      .def_property_readonly(
          "measurements",
          [](const mlid::Segment& s) { return Eigen::MatrixXd(s.measurements.transpose()); },
          "N × ny, the model's units")
      .def_property_readonly("initial_state",
                             [](const mlid::Segment& s) { return s.initial_state; })
      .def_readonly("initial_state_free", &mlid::Segment::initial_state_free)
      .def_readonly("warnings", &mlid::Segment::warnings);

  py::class_<Case>(m, "Case", "A case file: model, records, start values, options.")
      .def_static(
          "load",
          [](const std::string& path) {
            return Case{std::make_shared<mlid::CaseDefinition>(mlid::LoadCaseFile(path)), false};
          },
          py::arg("path"), "load a case file (TOML, docs/case-file.md)")
      .def_static(
          "from_text",
          [](const std::string& text, const std::string& base_directory, const py::object& model,
             const std::string& name) {
            if (model.is_none()) {
              return Case{std::make_shared<mlid::CaseDefinition>(
                              mlid::ParseCaseText(text, name, base_directory)),
                          false};
            }
            const mlid::ModelDefinition def =
                py::isinstance<py::str>(model)
                    ? mlid::ParseModelText(py::cast<std::string>(model), name + " (model)")
                    : model.cast<mlid::ModelDefinition>();
            return Case{std::make_shared<mlid::CaseDefinition>(
                            mlid::ParseCaseText(text, name, base_directory, def)),
                        true};
          },
          py::arg("text"), py::arg("base_directory") = ".", py::arg("model") = py::none(),
          py::arg("name") = "<python>",
          "a case from text; model= a Model or model text replaces [case] model (the text "
          "then names no model file); record paths are relative to base_directory")
      .def_property_readonly("path", [](const Case& c) { return c.definition->path; })
      .def_property_readonly("name", [](const Case& c) { return c.definition->name; })
      .def_property_readonly(
          "method", [](const Case& c) { return std::string(mlid::ToString(c.definition->method)); })
      .def_property_readonly("model", [](const Case& c) { return c.definition->model; })
      .def_property_readonly("model_path", [](const Case& c) { return c.definition->model_path; })
      .def_property_readonly("parameters",
                             [](const Case& c) { return c.definition->parameters.parameters(); })
      .def_property_readonly("segments", [](const Case& c) { return c.definition->segments; })
      .def_property_readonly("records",
                             [](const Case& c) {
                               std::vector<mlid::Record> out;
                               for (const mlid::CaseRecord& r : c.definition->records)
                                 out.insert(out.end(), r.records.begin(), r.records.end());
                               return out;
                             })
      .def(
          "set_parameter",
          [](Case& c, const std::string& name, const py::object& value, const py::object& free) {
            // Copy on write: a Result keeps the case it was run with.
            c.definition = std::make_shared<mlid::CaseDefinition>(*c.definition);
            mlid::Parameter& p =
                c.definition->parameters[c.definition->parameters.IndexOrThrow(name)];
            if (!value.is_none()) p.value = py::cast<double>(value);
            if (!free.is_none()) p.free = py::cast<bool>(free);
          },
          py::arg("name"), py::arg("value") = py::none(), py::arg("free") = py::none(),
          "change a parameter's start value and/or free flag")
      .def(
          "estimate",
          [](const Case& c, const py::object& callback) {
            return Estimate(c, callback, "python: mlid.Case.estimate " + c.definition->path);
          },
          py::arg("callback") = py::none(),
          "mlid estimate: output or filter error as the case says. callback(IterationRecord) "
          "is called at each iteration; returning False stops the run. Ctrl-C stops it and "
          "raises KeyboardInterrupt. The GIL is released during the run.")
      .def(
          "predict",
          [](const Case& c, const py::object& parameters) {
            return Predict(c, parameters, "python: mlid.Case.predict " + c.definition->path);
          },
          py::arg("parameters") = py::none(),
          "mlid predict: the model at the case's values, or at those of a result JSON path, a "
          "Result or a {name: value} dict")
      .def(
          "_smooth",
          [](const Case& c, const std::string& result) {
            mlid::CaseDefinition copy = *c.definition;
            py::gil_scoped_release release;
            return mlid::SmoothCase(std::move(copy), result);
          },
          py::arg("result"))
      .def("simulate", &SimulateCase, py::arg("parameters") = py::none(), py::arg("seed") = -1,
           py::arg("states") = false,
           "mlid simulate CASE: each segment on its recorded inputs; a list of Records")
      .def("__repr__", [](const Case& c) {
        return "<mlid.Case " +
               (c.definition->name.empty() ? c.definition->path : c.definition->name) + ": " +
               std::to_string(c.definition->segments.size()) + " segment(s)>";
      });

  // --- results
  py::class_<mlid::IterationRecord>(m, "IterationRecord", "One iteration of a run.")
      .def_readonly("iteration", &mlid::IterationRecord::iteration)
      .def_readonly("cost", &mlid::IterationRecord::cost)
      .def_readonly("noise_determinant", &mlid::IterationRecord::noise_determinant)
      .def_readonly("relative_change", &mlid::IterationRecord::relative_change)
      .def_readonly("step_halvings", &mlid::IterationRecord::step_halvings)
      .def_readonly("lm_lambda", &mlid::IterationRecord::lm_lambda)
      .def_readonly("relative_step", &mlid::IterationRecord::relative_step)
      .def_readonly("newton_decrement", &mlid::IterationRecord::newton_decrement)
      .def_readonly("sigma_step", &mlid::IterationRecord::sigma_step)
      .def_readonly("active_bounds", &mlid::IterationRecord::active_bounds)
      .def("__repr__", [](const mlid::IterationRecord& r) {
        std::ostringstream o;
        o.precision(8);
        o << "<mlid.IterationRecord " << r.iteration << ": cost " << r.cost << ">";
        return o.str();
      });
  m.def("format_iteration", &mlid::FormatIteration, py::arg("record"), py::arg("header") = false,
        "the CLI's iteration line (with the column header when header=True)");

  py::class_<mlid::ParameterEstimate>(m, "Estimate",
                                      "An estimated parameter or initial state with its σ.")
      .def_readonly("name", &mlid::ParameterEstimate::name)
      .def_readonly("segment", &mlid::ParameterEstimate::segment, "initial states: the segment")
      .def_property_readonly("kind",
                             [](const mlid::ParameterEstimate& p) {
                               return p.kind == mlid::ParameterEstimate::Kind::kParameter
                                          ? "parameter"
                                          : "initial_state";
                             })
      .def_readonly("value", &mlid::ParameterEstimate::value)
      .def_readonly("start_value", &mlid::ParameterEstimate::start_value)
      .def_readonly("free", &mlid::ParameterEstimate::free)
      .def_readonly("lower", &mlid::ParameterEstimate::lower)
      .def_readonly("upper", &mlid::ParameterEstimate::upper)
      .def_readonly("cramer_rao_sigma", &mlid::ParameterEstimate::cramer_rao_sigma)
      .def_readonly("corrected_sigma", &mlid::ParameterEstimate::corrected_sigma,
                    "σ corrected for coloured residuals (NaN when not computed)")
      .def_readonly("at_bound", &mlid::ParameterEstimate::at_bound)
      .def_readonly("unidentifiable", &mlid::ParameterEstimate::unidentifiable)
      .def_readonly("highly_correlated", &mlid::ParameterEstimate::highly_correlated)
      .def_readonly("unit", &mlid::ParameterEstimate::unit)
      .def_readonly("instrument", &mlid::ParameterEstimate::instrument,
                    "an instrument-model parameter ([instruments])")
      .def_property_readonly("label", &mlid::ParameterEstimate::label)
      .def("__repr__", [](const mlid::ParameterEstimate& p) {
        std::ostringstream o;
        o.precision(8);
        o << "<mlid.Estimate " << p.label() << " = " << p.value;
        if (p.free) o << " ± " << p.cramer_rao_sigma;
        if (!p.unit.empty()) o << " " << p.unit;
        o << (p.free ? "" : " (held)") << ">";
        return o.str();
      });

  py::class_<TimeHistory>(m, "TimeHistory", "One segment's measured and model outputs.")
      .def_readonly("segment", &TimeHistory::segment)
      .def_readonly("outputs", &TimeHistory::outputs)
      .def_readonly("output_units", &TimeHistory::output_units)
      .def_readonly("inputs", &TimeHistory::inputs)
      .def_readonly("filter", &TimeHistory::filter,
                    "True for filter error: model is the one-step prediction")
      .def_property_readonly(
          "time", [](const TimeHistory& h) { return h.time_s; }, "N, in s")
      .def_property_readonly(
          "measured", [](const TimeHistory& h) { return h.measured; }, "N × ny")
      .def_property_readonly(
          "model", [](const TimeHistory& h) { return h.model; }, "N × ny")
      .def_property_readonly(
          "residual", [](const TimeHistory& h) { return h.residual; }, "N × ny, measured − model")
      .def_property_readonly(
          "input_values", [](const TimeHistory& h) { return h.input_values; }, "N × nu")
      .def_property_readonly(
          "used", [](const TimeHistory& h) { return h.used; },
          "N × ny, 1 where a sample enters the likelihood, 0 where deleted");

  py::class_<Result>(m, "Result", "The summary of an estimate or a prediction.")
      .def_property_readonly(
          "method", [](const Result& r) { return std::string(mlid::ToString(r.summary.method)); })
      .def_property_readonly(
          "termination",
          [](const Result& r) { return std::string(mlid::ToString(r.summary.termination)); })
      .def_property_readonly("converged", [](const Result& r) { return r.summary.converged(); })
      .def_property_readonly("message", [](const Result& r) { return r.summary.message; })
      .def_property_readonly("iterations", [](const Result& r) { return r.summary.iterations; })
      .def_property_readonly("initial_cost", [](const Result& r) { return r.summary.initial_cost; })
      .def_property_readonly("final_cost", [](const Result& r) { return r.summary.final_cost; })
      .def_property_readonly("log", [](const Result& r) { return r.summary.log; })
      .def_property_readonly("parameters", [](const Result& r) { return r.summary.parameters; })
      .def_property_readonly("initial_states",
                             [](const Result& r) { return r.summary.initial_states; })
      .def_property_readonly("free_labels", [](const Result& r) { return r.summary.free_labels; })
      .def_property_readonly("covariance", [](const Result& r) { return r.summary.covariance; })
      .def_property_readonly("corrected_covariance",
                             [](const Result& r) { return r.summary.corrected_covariance; })
      .def_property_readonly("correlation", [](const Result& r) { return r.summary.correlation; })
      .def_property_readonly("information", [](const Result& r) { return r.summary.information; })
      .def_property_readonly("information_rank",
                             [](const Result& r) { return r.summary.information_rank; })
      .def_property_readonly("outputs", [](const Result& r) { return r.summary.output_names; })
      .def_property_readonly("output_units", [](const Result& r) { return r.summary.output_units; })
      .def_property_readonly(
          "noise_covariance", [](const Result& r) { return r.summary.noise_covariance; }, "R")
      .def_property_readonly("noise_determinant",
                             [](const Result& r) { return r.summary.noise_determinant; })
      .def_property_readonly("warnings", [](const Result& r) { return r.summary.warnings; })
      .def_property_readonly("num_samples", [](const Result& r) { return r.summary.num_samples; })
      .def_property_readonly("segment_names",
                             [](const Result& r) { return r.summary.segment_names; })
      .def_property_readonly("time_histories", &TimeHistories)
      .def("brief_report", [](const Result& r) { return r.summary.BriefReport(); })
      .def("full_report", [](const Result& r) { return r.summary.FullReport(); })
      .def("estimate_table", [](const Result& r) { return r.summary.EstimateTable(); })
      .def("segment_fit_table", [](const Result& r) { return r.summary.SegmentFitTable(); })
      .def("to_json", &ResultJson, "the result JSON text (docs/result-json.md)")
      .def("write_json", &WriteResultJson, py::arg("path"), "as mlid estimate --out")
      .def(
          "write_time_histories",
          [](const Result& r, const std::string& path) {
            mlid::WriteTimeHistoriesCsv(path, r.summary, r.run->segments);
          },
          py::arg("path"), "as mlid estimate --time-histories")
      .def(
          "write_mat",
          [](const Result& r, const std::string& path) {
            mlid::WriteResultMat(path, r.summary, r.run->segments);
          },
          py::arg("path"), "as mlid estimate --mat (MATLAB v5, docs/python.md)")
      .def("__getitem__",
           [](const Result& r, const std::string& name) {
             for (const mlid::ParameterEstimate& p : r.summary.parameters)
               if (p.name == name) return p;
             throw py::key_error("no parameter '" + name + "' in the result");
           })
      .def("__repr__", [](const Result& r) {
        return "<mlid.Result " + std::string(mlid::ToString(r.summary.method)) + ", " +
               mlid::ToString(r.summary.termination) + " after " +
               std::to_string(r.summary.iterations) + " iterations>";
      });

  // --- smoothing
  py::class_<mlid::SmoothedSegment>(m, "SmoothedSegment",
                                    "One segment's states from the EKF and RTS smoother.")
      .def_readonly("segment", &mlid::SmoothedSegment::segment)
      .def_property_readonly(
          "ok", [](const mlid::SmoothedSegment& s) { return s.filter.ok() && s.filter.smoothed; })
      .def_property_readonly("status",
                             [](const mlid::SmoothedSegment& s) {
                               return std::string(mlid::ToString(s.filter.status));
                             })
      .def_property_readonly("message",
                             [](const mlid::SmoothedSegment& s) { return s.filter.message; })
      .def("brief_report", [](const mlid::SmoothedSegment& s) { return s.filter.BriefReport(); })
      .def_property_readonly(
          "record",
          [](const mlid::SmoothedSegment& s) {
            return s.filter.ok() && s.filter.smoothed ? py::cast(s.record) : py::none();
          },
          "inputs, outputs h(x(k|N)), state:<x> and state_sigma:<x> channels; None on failure")
      .def(
          "write_csv",
          [](const mlid::SmoothedSegment& s, const std::string& path) {
            if (!(s.filter.ok() && s.filter.smoothed)) {
              throw mlid::InputError("segment '" + s.segment + "' was not smoothed (" +
                                     s.filter.message + "); nothing to write to '" + path + "'");
            }
            mlid::WriteCsvRecord(s.record, path, s.units);
          },
          py::arg("path"), "as mlid smooth --out (the model's units)");

  // --- simulation
  m.def(
      "simulate_file",
      [](const std::string& path, const py::object& parameters, long long seed, bool states) {
        if (mlid::aircraft::IsFlightCaseFile(path)) {
          if (!parameters.is_none()) {
            throw mlid::InputError("simulate " + path +
                                   ": parameters= is for text models; a flight file takes its "
                                   "aerodynamics from [aircraft] aero");
          }
          mlid::aircraft::FlightCase f = mlid::aircraft::LoadFlightCase(path);
          if (seed >= 0) f.noise_seed = static_cast<std::uint64_t>(seed);
          f.write_states = f.write_states || states;
          py::gil_scoped_release release;
          return mlid::aircraft::SimulateFlightCase(f).record;
        }
        if (!IsSimulationFile(path)) {
          throw mlid::InputError("simulate " + path +
                                 ": neither a flight file ([aircraft]) nor a simulation file "
                                 "([simulation]); for a case file use Case.load(path).simulate()");
        }
        return SimulateFile(path, parameters, seed, states);
      },
      py::arg("path"), py::arg("parameters") = py::none(), py::arg("seed") = -1,
      py::arg("states") = false,
      "mlid simulate FILE for a flight file ([aircraft]) or a simulation file ([simulation])");

  // --- derivative sets and flight files
  py::class_<mlid::aircraft::DerivativeSet>(m, "DerivativeSet",
                                            "Named aerodynamic terms with σ (a derivative set).")
      .def_readonly("name", &mlid::aircraft::DerivativeSet::name)
      .def_readonly("condition", &mlid::aircraft::DerivativeSet::condition)
      .def_readonly("input_names", &mlid::aircraft::DerivativeSet::input_names)
      .def_readonly("provenance", &mlid::aircraft::DerivativeSet::provenance)
      .def_property_readonly("terms", &Terms,
                             "list of {coefficient, derivative, regressor, value, sigma, ...}")
      .def(
          "write_jsbsim",
          [](const mlid::aircraft::DerivativeSet& s, const std::string& path) {
            mlid::WriteJsbsim(s, path);
          },
          py::arg("path"))
      .def(
          "write_daveml",
          [](const mlid::aircraft::DerivativeSet& s, const std::string& path) {
            mlid::WriteDaveMl(s, path);
          },
          py::arg("path"));
  m.def("load_derivative_set", &mlid::aircraft::LoadDerivativeSetFile, py::arg("path"),
        "load a derivative-set file (TOML, docs/derivative-set.md)");
  m.def(
      "load_estimate_result",
      [](const std::string& path, const py::object& mapping) {
        std::optional<mlid::aircraft::DerivativeSetMapping> map;
        if (!mapping.is_none())
          map = mlid::aircraft::LoadDerivativeSetMapping(py::cast<std::string>(mapping));
        std::vector<std::string> warnings;
        mlid::aircraft::DerivativeSet set =
            mlid::aircraft::LoadEstimateResult(path, map ? &*map : nullptr, {}, &warnings);
        return py::make_tuple(set, warnings);
      },
      py::arg("path"), py::arg("mapping") = py::none(),
      "a result JSON as a derivative set: (DerivativeSet, warnings)");

  py::class_<mlid::aircraft::FlightCase>(m, "FlightCase", "A flight file ([aircraft]).")
      .def_readonly("path", &mlid::aircraft::FlightCase::path)
      .def_readonly("name", &mlid::aircraft::FlightCase::name)
      .def_readonly("aero_path", &mlid::aircraft::FlightCase::aero_path)
      .def_readonly("sample_time", &mlid::aircraft::FlightCase::sample_time_s)
      .def_readonly("duration", &mlid::aircraft::FlightCase::duration_s)
      .def_readonly("noise_seed", &mlid::aircraft::FlightCase::noise_seed)
      .def(
          "simulate",
          [](const mlid::aircraft::FlightCase& f, long long seed) {
            mlid::aircraft::FlightCase copy = f;
            if (seed >= 0) copy.noise_seed = static_cast<std::uint64_t>(seed);
            py::gil_scoped_release release;
            mlid::aircraft::FlightCaseResult r = mlid::aircraft::SimulateFlightCase(copy);
            py::gil_scoped_acquire gil;
            return py::make_tuple(r.record, r.BriefReport());
          },
          py::arg("seed") = -1, "trim and fly: (Record, trim report)");
  m.def("load_flight_case", &mlid::aircraft::LoadFlightCase, py::arg("path"));

  // --- aero database and gap
  py::class_<mlid::AeroDatabaseSummary>(m, "AeroDatabase", "The cells of mlid aerodb.")
      .def_readonly("derivatives", &mlid::AeroDatabaseSummary::derivatives)
      .def_readonly("set", &mlid::AeroDatabaseSummary::set)
      .def_readonly("num_threads", &mlid::AeroDatabaseSummary::num_threads)
      .def_property_readonly("grid",
                             [](const mlid::AeroDatabaseSummary& s) {
                               py::list out;
                               for (const mlid::GridVariable& g : s.grid) {
                                 py::dict d;
                                 d["name"] = g.name;
                                 d["breakpoints"] = g.breakpoints;
                                 out.append(d);
                               }
                               return out;
                             })
      .def_property_readonly("cells",
                             [](const mlid::AeroDatabaseSummary& s) {
                               py::list out;
                               for (const mlid::AeroDatabaseCell& c : s.cells) {
                                 py::dict d;
                                 d["condition"] = c.condition;
                                 d["case_files"] = c.case_files;
                                 d["status"] = mlid::ToString(c.status);
                                 d["failure"] = c.failure;
                                 d["iterations"] = c.iterations;
                                 d["values"] = c.values;
                                 d["sigmas"] = c.sigmas;
                                 d["correlation"] = c.correlation;
                                 out.append(d);
                               }
                               return out;
                             })
      .def_property_readonly("flags",
                             [](const mlid::AeroDatabaseSummary& s) {
                               std::vector<std::string> out;
                               for (const mlid::AeroDatabaseFlag& f : s.flags)
                                 out.push_back(f.message);
                               return out;
                             })
      .def("brief_report", &mlid::AeroDatabaseSummary::BriefReport)
      .def("full_report", &mlid::AeroDatabaseSummary::FullReport)
      .def(
          "write_csv",
          [](const mlid::AeroDatabaseSummary& s, const std::string& path) {
            mlid::WriteAeroDatabaseCsv(path, s);
          },
          py::arg("path"));
  m.def(
      "aerodb",
      [](const std::string& manifest, int threads) {
        mlid::AeroDatabaseManifest mf = mlid::LoadAeroDatabaseManifest(manifest);
        if (threads < 0) throw mlid::InputError("aerodb: threads must be >= 0 (0 = all cores)");
        if (threads > 0) mf.options.num_threads = threads;
        py::gil_scoped_release release;
        return mlid::BuildAeroDatabase(mf);
      },
      py::arg("manifest"), py::arg("threads") = 0,
      "mlid aerodb MANIFEST: estimate every cell (GIL released); an AeroDatabase");

  py::class_<mlid::GapSummary>(m, "GapSummary", "The sim-to-real gap diagnosis (docs/gap.md).")
      .def_readonly("verdict", &mlid::GapSummary::verdict)
      .def_readonly("segment_names", &mlid::GapSummary::segment_names)
      .def_readonly("output_names", &mlid::GapSummary::output_names)
      .def_readonly("derivative_fit_converged", &mlid::GapSummary::derivative_fit_converged)
      .def_readonly("gap_before", &mlid::GapSummary::gap_before)
      .def_readonly("gap_after", &mlid::GapSummary::gap_after)
      .def_readonly("gap_limit", &mlid::GapSummary::gap_limit)
      .def_readonly("gap_significant", &mlid::GapSummary::gap_significant)
      .def("brief_report", &mlid::GapSummary::BriefReport)
      .def("full_report", &mlid::GapSummary::FullReport)
      .def(
          "to_json", [](const mlid::GapSummary& s) { return mlid::GapJson(s); }, "gap.json's text");
  m.def(
      "gap",
      [](const std::string& path) {
        const mlid::GapFile file = mlid::LoadGapFile(path);
        py::gil_scoped_release release;
        return mlid::DiagnoseGap(file.simulator, file.roles, file.options);
      },
      py::arg("path"), "mlid gap GAP.toml: the diagnosis (GIL released); a GapSummary");
}
