// SPDX-License-Identifier: Apache-2.0
#include "mlid/simulation_case.h"

#include <cmath>
#include <fstream>
#include <random>
#include <set>
#include <sstream>
#include <toml.hpp>

#include "io/input_file.h"
#include "io/toml_reader.h"
#include "mlid/error.h"
#include "mlid/result_json.h"
#include "mlid/simulation.h"

namespace mlid {

namespace {

// The number field of an [inputs.<name>] key (every allowed key but shape and
// sweep_exponential).
double InputSignal::*SignalNumber(const std::string& key) {
  static const std::pair<const char*, double InputSignal::*> kFields[] = {
      {"trim", &InputSignal::trim},
      {"amplitude", &InputSignal::amplitude},
      {"start_s", &InputSignal::start_s},
      {"pulse_s", &InputSignal::pulse_s},
      {"sweep_start_hz", &InputSignal::sweep_start_hz},
      {"sweep_end_hz", &InputSignal::sweep_end_hz},
      {"sweep_duration_s", &InputSignal::sweep_duration_s},
      {"sine_frequency_hz", &InputSignal::sine_frequency_hz},
      {"sine_cycles", &InputSignal::sine_cycles},
      {"ramp_s", &InputSignal::ramp_s},
      {"hold_s", &InputSignal::hold_s}};
  for (const auto& [name, field] : kFields) {
    if (key == name) return field;
  }
  throw std::logic_error("SignalNumber: no field " + key);
}

class SimReader : private internal::TomlReader {
 public:
  SimReader(const std::string& text, const std::string& source)
      : TomlReader(text, source, internal::DirectoryOf(source)) {}

  SimulationCase Read() { return Read(root()); }

 private:
  SimulationCase Read(const toml::value& root) {
    AllowKeys(root, {"simulation", "parameters", "initial_state", "constants", "inputs", "noise"},
              "the simulation file");
    SimulationCase sc;
    sc.path = source();
    if (!Find(root, "simulation")) Fail(root, "a simulation file needs a [simulation] table");
    const toml::value& s = root.at("simulation");
    AllowKeys(s,
              {"name", "model", "output", "seed", "parameters", "sample_time_s", "duration_s",
               "integrator", "substeps", "write_states"},
              "[simulation]");
    if (!Find(s, "model")) Fail(s, "[simulation] needs model = \"...\"");
    sc.model = LoadModelFile(ResolvePath(s.at("model"), "simulation.model"));
    const ModelSignature& sig = sc.model.model->signature();
    sc.name = Find(s, "name") ? String(s.at("name"), "simulation.name") : source();
    if (auto* v = Find(s, "output")) sc.output_path = ResolvePath(*v, "simulation.output");
    if (auto* v = Find(s, "seed")) {
      sc.noise.seed = static_cast<std::uint64_t>(Integer64(*v, "simulation.seed", 0));
    }
    if (auto* v = Find(s, "write_states")) {
      sc.write_states = Bool(*v, "simulation.write_states");
    }
    if (auto* v = Find(s, "integrator")) {
      sc.integrator.method =
          Choice<IntegratorOptions::Method>(*v, "simulation.integrator",
                                            {{"rk4", IntegratorOptions::Method::kRungeKutta4},
                                             {"heun", IntegratorOptions::Method::kHeun},
                                             {"euler", IntegratorOptions::Method::kEuler}});
    }
    if (auto* v = Find(s, "substeps")) {
      sc.integrator.substeps = Integer(*v, "simulation.substeps");
      std::string e;
      if (!sc.integrator.IsValid(&e)) Fail(*v, e);
    }
    if (!Find(s, "sample_time_s") || !Find(s, "duration_s")) {
      Fail(s, "[simulation] needs sample_time_s and duration_s");
    }
    const double dt = Number(s.at("sample_time_s"), "simulation.sample_time_s",
                             internal::NumberRange::Open(0.0, 1e3));
    const double duration = Number(s.at("duration_s"), "simulation.duration_s");
    if (!(duration >= 2 * dt && duration / dt < 1e8))
      Fail(s.at("duration_s"),
           "simulation.duration_s must cover at least 2 samples and fewer than 1e8");

    // Parameters: model values, a result file, then overrides.
    ParameterSet ps = sc.model.parameters;
    if (auto* v = Find(s, "parameters")) {
      for (const auto& p : ReadResultParameters(ResolvePath(*v, "simulation.parameters"))) {
        if (ps.Find(p.first) < 0)
          Fail(*v, "result file parameter '" + p.first + "' is not in the model");
        ps.SetValue(p.first, p.second);
      }
    }
    if (auto* t = Find(root, "parameters")) {
      Table(*t, "[parameters]");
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
      Table(*t, "[initial_state]");
      for (const auto& kv : t->as_table()) {
        const int i = IndexOf(sig.states, kv.first);
        if (i < 0)
          Fail(kv.second, "[initial_state]: '" + kv.first + "' is not a state of the model");
        seg.initial_state[i] = Number(kv.second, "initial_state." + kv.first);
      }
    }
    if (auto* t = Find(root, "constants")) {
      Table(*t, "[constants]");
      for (const auto& kv : t->as_table()) {
        const int i = IndexOf(sig.constants, kv.first);
        if (i < 0)
          Fail(kv.second, "[constants]: '" + kv.first + "' is not a constant of the model");
        seg.constants[i] = Number(kv.second, "constants." + kv.first);
      }
    }
    sc.signals.assign(sig.num_inputs(), InputSignal());
    if (auto* t = Find(root, "inputs")) {
      Table(*t, "[inputs] (a table of input signals)");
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
        const InputSignal initial = sgn;
        auto apply = [&](const std::string& key, const toml::value& v, InputSignal* signal) {
          if (key == "shape") {
            if (!ParseShape(String(v, w + ".shape"), &signal->shape)) {
              Fail(v, w + ".shape must be one of constant, step, pulse, doublet, 3211, sweep, "
                          "sine, stick-pumping, ramp-hold");
            }
          } else if (key == "sweep_exponential") {
            signal->sweep_exponential = Bool(v, w + ".sweep_exponential");
          } else {
            signal->*SignalNumber(key) = Number(v, w + "." + key);
          }
        };
        for (const auto& [key, v] : Entries(kv.second)) apply(key, *v, &sgn);
        auto check = [](const InputSignal& signal) {
          std::string e;
          return signal.IsValid(&e) ? std::string() : e;
        };
        const std::string e = check(sgn);
        if (!e.empty()) Fail(OffendingEntry(kv.second, initial, apply, check, e), w + ": " + e);
      }
    }
    for (int i = 0; i < sig.num_inputs(); ++i) {
      seg.inputs.row(i) = GenerateSignal(sc.signals[i], seg.time_s).transpose();
    }
    sc.noise.std_dev = Eigen::VectorXd::Zero(sig.num_outputs());
    if (auto* t = Find(root, "noise")) {
      Table(*t, "[noise] (output = standard deviation)");
      for (const auto& kv : t->as_table()) {
        if (kv.first == "time_constant_s") {
          sc.noise.time_constant_s =
              Number(kv.second, "noise.time_constant_s", internal::NumberRange::NonNegative());
          continue;
        }
        const int i = IndexOf(sig.outputs, kv.first);
        if (i < 0) Fail(kv.second, "[noise]: '" + kv.first + "' is not an output of the model");
        sc.noise.std_dev[i] =
            Number(kv.second, "noise." + kv.first, internal::NumberRange::NonNegative());
      }
    }
    return sc;
  }
};

}  // namespace

SimulationCase LoadSimulationCase(const std::string& path) {
  internal::RequireRegularFile(path, "simulation file");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot open simulation file '" + path + "'");
  std::ostringstream text;
  text << in.rdbuf();
  return SimReader(text.str(), path).Read();
}

}  // namespace mlid
