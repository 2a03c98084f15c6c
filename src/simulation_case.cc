// SPDX-License-Identifier: Apache-2.0
#include "mlid/simulation_case.h"

#include <cmath>
#include <fstream>
#include <random>
#include <set>
#include <sstream>
#include <toml.hpp>

#include "mlid/error.h"
#include "mlid/result_json.h"
#include "mlid/simulation.h"

namespace mlid {

namespace {

std::string Directory(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  return slash == std::string::npos ? std::string(".") : path.substr(0, slash);
}

class SimReader {
 public:
  explicit SimReader(std::string source) : source_(std::move(source)) {}

  [[noreturn]] void Fail(const toml::value& v, const std::string& m) const {
    const toml::source_location l = v.location();
    throw InputError(Located(source_, static_cast<int>(l.line()), m, static_cast<int>(l.column())));
  }
  void AllowKeys(const toml::value& t, std::initializer_list<const char*> allowed,
                 const std::string& where) const {
    if (!t.is_table()) Fail(t, where + " must be a table");
    for (const auto& kv : t.as_table()) {
      bool ok = false;
      for (const char* a : allowed) ok = ok || kv.first == a;
      if (!ok) {
        std::string list;
        for (const char* a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
        Fail(kv.second, "unknown key '" + kv.first + "' in " + where + " (allowed: " + list + ")");
      }
    }
  }
  const toml::value* Find(const toml::value& t, const std::string& k) const {
    return t.is_table() && t.contains(k) ? &t.at(k) : nullptr;
  }
  double Number(const toml::value& v, const std::string& what) const {
    if (v.is_floating()) {
      if (std::isnan(v.as_floating())) Fail(v, what + " is NaN");
      return v.as_floating();
    }
    if (v.is_integer()) return static_cast<double>(v.as_integer());
    Fail(v, what + " must be a number");
  }
  std::string String(const toml::value& v, const std::string& what) const {
    if (!v.is_string()) Fail(v, what + " must be a string");
    return v.as_string().str;
  }

  SimulationCase Read(const toml::value& root) {
    AllowKeys(root, {"simulation", "parameters", "initial_state", "constants", "inputs", "noise"},
              "the simulation file");
    SimulationCase sc;
    sc.path = source_;
    const std::string base = Directory(source_);
    auto resolve = [&](const std::string& p) {
      return p.empty() || p[0] == '/' ? p : base + "/" + p;
    };
    if (!Find(root, "simulation")) Fail(root, "a simulation file needs a [simulation] table");
    const toml::value& s = root.at("simulation");
    AllowKeys(s,
              {"name", "model", "output", "seed", "parameters", "sample_time_s", "duration_s",
               "integrator", "substeps", "write_states"},
              "[simulation]");
    if (!Find(s, "model")) Fail(s, "[simulation] needs model = \"...\"");
    sc.model = LoadModelFile(resolve(String(s.at("model"), "simulation.model")));
    const ModelSignature& sig = sc.model.model->signature();
    sc.name = Find(s, "name") ? String(s.at("name"), "simulation.name") : source_;
    if (auto* v = Find(s, "output")) sc.output_path = resolve(String(*v, "simulation.output"));
    if (auto* v = Find(s, "seed")) {
      if (!v->is_integer() || v->as_integer() < 0)
        Fail(*v, "simulation.seed must be a non-negative integer");
      sc.noise.seed = static_cast<std::uint64_t>(v->as_integer());
    }
    if (auto* v = Find(s, "write_states")) {
      if (!v->is_boolean()) Fail(*v, "simulation.write_states must be true or false");
      sc.write_states = v->as_boolean();
    }
    if (auto* v = Find(s, "integrator")) {
      const std::string m = String(*v, "simulation.integrator");
      if (m == "rk4")
        sc.integrator.method = IntegratorOptions::Method::kRungeKutta4;
      else if (m == "heun")
        sc.integrator.method = IntegratorOptions::Method::kHeun;
      else if (m == "euler")
        sc.integrator.method = IntegratorOptions::Method::kEuler;
      else
        Fail(*v, "simulation.integrator must be \"rk4\", \"heun\" or \"euler\"");
    }
    if (auto* v = Find(s, "substeps")) {
      if (!v->is_integer()) Fail(*v, "simulation.substeps must be an integer");
      sc.integrator.substeps = static_cast<int>(v->as_integer());
      std::string e;
      if (!sc.integrator.IsValid(&e)) Fail(*v, e);
    }
    if (!Find(s, "sample_time_s") || !Find(s, "duration_s")) {
      Fail(s, "[simulation] needs sample_time_s and duration_s");
    }
    const double dt = Number(s.at("sample_time_s"), "simulation.sample_time_s");
    const double duration = Number(s.at("duration_s"), "simulation.duration_s");
    if (!(dt > 0.0 && dt < 1e3))
      Fail(s.at("sample_time_s"), "simulation.sample_time_s must lie in (0, 1000)");
    if (!(duration >= 2 * dt && duration / dt < 1e8))
      Fail(s.at("duration_s"),
           "simulation.duration_s must cover at least 2 samples and fewer than 1e8");

    // Parameters: model values, a result file, then overrides.
    ParameterSet ps = sc.model.parameters;
    if (auto* v = Find(s, "parameters")) {
      for (const auto& p : ReadResultParameters(resolve(String(*v, "simulation.parameters")))) {
        if (ps.Find(p.first) < 0)
          Fail(*v, "result file parameter '" + p.first + "' is not in the model");
        ps.SetValue(p.first, p.second);
      }
    }
    if (auto* t = Find(root, "parameters")) {
      if (!t->is_table()) Fail(*t, "[parameters] must be a table");
      for (const auto& kv : t->as_table()) {
        if (ps.Find(kv.first) < 0)
          Fail(kv.second, "[parameters]: '" + kv.first + "' is not a parameter of the model");
        ps.SetValue(kv.first, Number(kv.second, "parameters." + kv.first));
      }
    }
    sc.parameters = ps.values();

    const int n = static_cast<int>(std::floor(duration / dt + 1e-9)) + 1;
    Segment& seg = sc.segment;
    seg.name = sc.name;
    seg.sample_time_s = dt;
    seg.time_s.resize(n);
    for (int k = 0; k < n; ++k) seg.time_s[k] = k * dt;
    seg.initial_state = sc.model.initial_state;
    seg.constants = sc.model.constants;
    seg.measurements = Eigen::MatrixXd::Zero(sig.num_outputs(), n);
    seg.inputs.resize(sig.num_inputs(), n);
    if (auto* t = Find(root, "initial_state")) {
      if (!t->is_table()) Fail(*t, "[initial_state] must be a table");
      for (const auto& kv : t->as_table()) {
        const int i = IndexOf(sig.states, kv.first);
        if (i < 0)
          Fail(kv.second, "[initial_state]: '" + kv.first + "' is not a state of the model");
        seg.initial_state[i] = Number(kv.second, "initial_state." + kv.first);
      }
    }
    if (auto* t = Find(root, "constants")) {
      if (!t->is_table()) Fail(*t, "[constants] must be a table");
      for (const auto& kv : t->as_table()) {
        const int i = IndexOf(sig.constants, kv.first);
        if (i < 0)
          Fail(kv.second, "[constants]: '" + kv.first + "' is not a constant of the model");
        seg.constants[i] = Number(kv.second, "constants." + kv.first);
      }
    }
    sc.signals.assign(sig.num_inputs(), InputSignal());
    if (auto* t = Find(root, "inputs")) {
      if (!t->is_table()) Fail(*t, "[inputs] must be a table of input signals");
      for (const auto& kv : t->as_table()) {
        const int i = IndexOf(sig.inputs, kv.first);
        if (i < 0) Fail(kv.second, "[inputs]: '" + kv.first + "' is not an input of the model");
        const std::string w = "inputs." + kv.first;
        AllowKeys(kv.second,
                  {"shape", "trim", "amplitude", "start_s", "pulse_s", "sweep_start_hz",
                   "sweep_end_hz", "sweep_duration_s", "sweep_exponential", "sine_frequency_hz",
                   "sine_cycles", "ramp_s", "hold_s"},
                  "[" + w + "]");
        InputSignal& sgn = sc.signals[i];
        if (auto* v = Find(kv.second, "shape")) {
          if (!ParseShape(String(*v, w + ".shape"), &sgn.shape)) {
            Fail(*v, w + ".shape must be one of constant, step, pulse, doublet, 3211, sweep, sine, "
                         "stick-pumping, ramp-hold");
          }
        }
        if (auto* v = Find(kv.second, "trim")) sgn.trim = Number(*v, w + ".trim");
        if (auto* v = Find(kv.second, "amplitude")) sgn.amplitude = Number(*v, w + ".amplitude");
        if (auto* v = Find(kv.second, "start_s")) sgn.start_s = Number(*v, w + ".start_s");
        if (auto* v = Find(kv.second, "pulse_s")) sgn.pulse_s = Number(*v, w + ".pulse_s");
        if (auto* v = Find(kv.second, "sweep_start_hz"))
          sgn.sweep_start_hz = Number(*v, w + ".sweep_start_hz");
        if (auto* v = Find(kv.second, "sweep_end_hz"))
          sgn.sweep_end_hz = Number(*v, w + ".sweep_end_hz");
        if (auto* v = Find(kv.second, "sweep_duration_s"))
          sgn.sweep_duration_s = Number(*v, w + ".sweep_duration_s");
        if (auto* v = Find(kv.second, "sine_frequency_hz"))
          sgn.sine_frequency_hz = Number(*v, w + ".sine_frequency_hz");
        if (auto* v = Find(kv.second, "sine_cycles"))
          sgn.sine_cycles = Number(*v, w + ".sine_cycles");
        if (auto* v = Find(kv.second, "ramp_s")) sgn.ramp_s = Number(*v, w + ".ramp_s");
        if (auto* v = Find(kv.second, "hold_s")) sgn.hold_s = Number(*v, w + ".hold_s");
        if (auto* v = Find(kv.second, "sweep_exponential")) {
          if (!v->is_boolean()) Fail(*v, w + ".sweep_exponential must be true or false");
          sgn.sweep_exponential = v->as_boolean();
        }
        std::string e;
        if (!sgn.IsValid(&e)) {
          // At the key the message names (the longest match), else at the table.
          const toml::value* at = &kv.second;
          size_t length = 0;
          for (const auto& field : kv.second.as_table()) {
            if (e.find(field.first) != std::string::npos && field.first.size() > length) {
              at = &field.second;
              length = field.first.size();
            }
          }
          Fail(*at, w + ": " + e);
        }
      }
    }
    for (int i = 0; i < sig.num_inputs(); ++i) {
      seg.inputs.row(i) = GenerateSignal(sc.signals[i], seg.time_s).transpose();
    }
    sc.noise.std_dev = Eigen::VectorXd::Zero(sig.num_outputs());
    if (auto* t = Find(root, "noise")) {
      if (!t->is_table()) Fail(*t, "[noise] must be a table output = standard deviation");
      for (const auto& kv : t->as_table()) {
        if (kv.first == "time_constant_s") {
          sc.noise.time_constant_s = Number(kv.second, "noise.time_constant_s");
          if (!(sc.noise.time_constant_s >= 0.0))
            Fail(kv.second, "noise.time_constant_s must be >= 0");
          continue;
        }
        const int i = IndexOf(sig.outputs, kv.first);
        if (i < 0) Fail(kv.second, "[noise]: '" + kv.first + "' is not an output of the model");
        const double sd = Number(kv.second, "noise." + kv.first);
        if (!(sd >= 0.0) || !std::isfinite(sd))
          Fail(kv.second, "noise." + kv.first + " must be a finite number >= 0");
        sc.noise.std_dev[i] = sd;
      }
    }
    return sc;
  }

 private:
  std::string source_;
};

}  // namespace

SimulationCase LoadSimulationCase(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot open simulation file '" + path + "'");
  std::ostringstream text;
  text << in.rdbuf();
  toml::value root;
  try {
    std::istringstream is(text.str());
    root = toml::parse(is, path);
  } catch (const toml::exception& e) {
    const toml::source_location l = e.location();
    std::string what = e.what();
    throw InputError(Located(path, static_cast<int>(l.line()),
                             "invalid TOML: " + what.substr(0, what.find('\n')),
                             static_cast<int>(l.column())));
  }
  return SimReader(path).Read(root);
}

}  // namespace mlid
