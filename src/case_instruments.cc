// SPDX-License-Identifier: Apache-2.0
// [instruments] of a case file: the instrument model of each measured output (bias, per
// segment or shared, scale factor, time delay, sensor position), appended to the estimation model
// as an InstrumentedModel (instruments.h).
#include <cmath>
#include <string>
#include <vector>

#include "case_reader.h"
#include "mlid/error.h"
#include "mlid/instruments.h"
#include "mlid/units.h"

namespace mlid::internal {

// One term: a number (its start value, free) or a table {value, free, lower, upper,
// prior = {mean, sigma}} and, for a bias, per_segment.
Parameter CaseReader::ReadInstrumentValue(const toml::value& v, const std::string& what,
                                          bool* per_segment, GaussianPrior* prior) const {
  Parameter p;
  p.instrument = true;
  *per_segment = false;
  if (!v.is_table()) {
    p.value = Number(v, what);
    return p;
  }
  if (per_segment != nullptr && what.size() > 5 && what.compare(what.size() - 5, 5, ".bias") == 0) {
    AllowKeys(v, {"value", "free", "lower", "upper", "prior", "per_segment"}, what);
  } else {
    AllowKeys(v, {"value", "free", "lower", "upper", "prior"}, what);
  }
  if (auto* x = Find(v, "value")) p.value = Number(*x, what + ".value");
  if (auto* x = Find(v, "free")) p.free = Bool(*x, what + ".free");
  if (auto* x = Find(v, "lower")) p.lower = Number(*x, what + ".lower", true);
  if (auto* x = Find(v, "upper")) p.upper = Number(*x, what + ".upper", true);
  if (auto* x = Find(v, "per_segment")) *per_segment = Bool(*x, what + ".per_segment");
  if (p.lower > p.upper) {
    Fail(v, what + ": the lower bound " + FormatNumber(p.lower) + " is above the upper bound " +
                FormatNumber(p.upper));
  }
  if (!(p.lower <= p.value && p.value <= p.upper)) {
    Fail(v, what + ": value " + FormatNumber(p.value) + " lies outside [" + FormatNumber(p.lower) +
                ", " + FormatNumber(p.upper) + "]");
  }
  if (auto* x = Find(v, "prior")) {
    AllowKeys(*x, {"mean", "sigma"}, what + ".prior");
    if (!Find(*x, "mean") || !Find(*x, "sigma")) Fail(*x, what + ".prior needs mean and sigma");
    const double s = Number(x->at("sigma"), what + ".prior.sigma");
    if (!(s > 0.0) || !std::isfinite(s)) Fail(x->at("sigma"), what + ".prior.sigma must be > 0");
    prior->mean = Eigen::VectorXd::Constant(1, Number(x->at("mean"), what + ".prior.mean"));
    prior->covariance = Eigen::MatrixXd::Constant(1, 1, s * s);
  }
  return p;
}

// `[instruments.<output>]` with bias, scale and delay; remembered until the segments are
// known (AssembleEstimationModel appends the terms after every other parameter).
void CaseReader::ReadInstruments(const toml::value& section, const CaseDefinition& def) {
  instruments_table_ = &section;
  if (!section.is_table()) Fail(section, "[instruments] must be a table of model outputs");
  const ModelSignature& sig = def.model.model->signature();
  AllowKeys(section, sig.outputs, "[instruments] (the model's outputs)");
  for (const auto& [output, table] : Entries(section)) {
    const std::string where = "instruments." + output;
    if (!table->is_table()) {
      Fail(*table, where + " must be a table: [instruments." + output + "] bias = 0.0");
    }
    AllowKeys(*table, {"bias", "scale", "delay", "position", "sensor"}, "[" + where + "]");
    const struct {
      const char* key;
      InstrumentTerm::Kind kind;
    } kinds[] = {{"bias", InstrumentTerm::Kind::kBias},
                 {"scale", InstrumentTerm::Kind::kScale},
                 {"delay", InstrumentTerm::Kind::kDelay}};
    for (const auto& k : kinds) {
      const toml::value* v = Find(*table, k.key);
      if (v == nullptr) continue;
      PendingInstrument term;
      term.term.kind = k.kind;
      term.term.output = IndexOf(sig.outputs, output);
      term.prior.names.clear();
      term.parameter = ReadInstrumentValue(*v, where + "." + k.key, &term.per_segment, &term.prior);
      term.where = v;
      // A delay with method "filter-error" is the time-varying filter's (filter =
      // "extended"); the estimator refuses it for the steady-state filters, naming that.
      pending_instruments_.push_back(term);
    }
    ReadSensorPosition(*table, where, output, def);
    if (Find(*table, "bias") == nullptr && Find(*table, "scale") == nullptr &&
        Find(*table, "delay") == nullptr && Find(*table, "position") == nullptr) {
      Fail(*table, "[" + where + "] gives no term: bias, scale, delay or position");
    }
  }
}

// `position = { x = 2.0, z = {value = 0.1, free = false}, rates = { q = "q_body" } }` and
// `sensor`: the sensor's position relative to the CG (body axes: x forward, y right,
// z down) [m], one term per component given.
void CaseReader::ReadSensorPosition(const toml::value& table, const std::string& where,
                                    const std::string& output, const CaseDefinition& def) {
  using Sensor = InstrumentTerm::Sensor;
  const toml::value* position = Find(table, "position");
  const toml::value* sensor_value = Find(table, "sensor");
  if (position == nullptr) {
    if (sensor_value != nullptr) {
      Fail(*sensor_value, where + ".sensor is given without a position (position = { x = ... })");
    }
    return;
  }
  const std::vector<std::pair<const char*, Sensor>> sensors = {
      {"alpha-vane", Sensor::kAlphaVane},
      {"beta-vane", Sensor::kBetaVane},
      {"accelerometer-x", Sensor::kAccelerometerX},
      {"accelerometer-y", Sensor::kAccelerometerY},
      {"accelerometer-z", Sensor::kAccelerometerZ}};
  Sensor sensor = Sensor::kNone;
  if (sensor_value != nullptr) {
    sensor = Choice(*sensor_value, where + ".sensor", sensors);
  } else {
    const std::vector<std::pair<const char*, Sensor>> by_name = {{"alpha", Sensor::kAlphaVane},
                                                                 {"beta", Sensor::kBetaVane},
                                                                 {"ax", Sensor::kAccelerometerX},
                                                                 {"ay", Sensor::kAccelerometerY},
                                                                 {"az", Sensor::kAccelerometerZ}};
    for (const auto& [name, s] : by_name) {
      if (output == name) sensor = s;
    }
    if (sensor == Sensor::kNone) {
      Fail(*position, where +
                          ".position needs sensor = \"alpha-vane\", \"beta-vane\", "
                          "\"accelerometer-x\", \"accelerometer-y\" or \"accelerometer-z\" "
                          "(only the outputs alpha, beta, ax, ay and az say it by their name)");
    }
  }
  const std::string what = where + ".position";
  if (!position->is_table()) {
    Fail(*position, what +
                        " must be a table of the sensor's position relative to the CG [m] "
                        "(body axes: x forward, y right, z down): position = { x = 2.0 }");
  }
  AllowKeys(*position, {"x", "y", "z", "rates"}, what);
  // An output's declared unit must be the SI one the correction is written in.
  const bool vane = sensor == Sensor::kAlphaVane || sensor == Sensor::kBetaVane;
  const int o = IndexOf(def.model.model->signature().outputs, output);
  if (o >= 0 && o < static_cast<int>(def.model.output_units.size()) &&
      !def.model.output_units[o].empty()) {
    UnitConversion u;
    const std::string& unit = def.model.output_units[o];
    const std::string si = vane ? "rad" : "m/s^2";
    if (!LookupUnit(unit, &u) || u.si_unit != si || u.scale != 1.0 || u.offset != 0.0) {
      Fail(*position, what + ": the output '" + output + "' is in '" + unit +
                          "'; a sensor position needs it in " + si +
                          " (the lever-arm correction is written in SI units)");
    }
  }
  SensorSignals signals;
  if (const toml::value* rates = Find(*position, "rates")) {
    const std::string rwhat = what + ".rates";
    AllowKeys(*rates, {"p", "q", "r", "V", "pdot", "qdot", "rdot"}, rwhat);
    const std::pair<const char*, std::string*> fields[] = {
        {"p", &signals.p},        {"q", &signals.q},        {"r", &signals.r},
        {"V", &signals.airspeed}, {"pdot", &signals.p_dot}, {"qdot", &signals.q_dot},
        {"rdot", &signals.r_dot}};
    for (const auto& [key, field] : fields) {
      if (const toml::value* v = Find(*rates, key)) {
        *field = String(*v, rwhat + "." + key);
        pending_signal_names_.push_back({v, *field, rwhat + "." + key});
      }
    }
  }
  CheckSignalUnits(*position, what, sensor, signals, def);
  const struct {
    const char* key;
    InstrumentTerm::Kind kind;
  } components[] = {{"x", InstrumentTerm::Kind::kPositionX},
                    {"y", InstrumentTerm::Kind::kPositionY},
                    {"z", InstrumentTerm::Kind::kPositionZ}};
  bool any = false;
  for (const auto& c : components) {
    const toml::value* v = Find(*position, c.key);
    if (v == nullptr) continue;
    any = true;
    PendingInstrument term;
    term.term.kind = c.kind;
    term.term.output = IndexOf(def.model.model->signature().outputs, output);
    term.term.sensor = sensor;
    term.term.signals = signals;
    term.prior.names.clear();
    bool per_segment = false;
    term.parameter = ReadInstrumentValue(*v, what + "." + c.key, &per_segment, &term.prior);
    term.where = v;
    // The small-angle vane forms have no α-vane z and no β-vane y: such a component
    // records the geometry but cannot be estimated.
    const bool inert =
        (sensor == Sensor::kAlphaVane && c.kind == InstrumentTerm::Kind::kPositionZ) ||
        (sensor == Sensor::kBetaVane && c.kind == InstrumentTerm::Kind::kPositionY);
    if (inert && term.parameter.free) {
      Fail(*v, what + "." + c.key + ": " +
                   (sensor == Sensor::kAlphaVane ? "an alpha vane's z does not enter "
                                                   "alpha_s = alpha + (-x q + y p)/V"
                                                 : "a beta vane's y does not enter "
                                                   "beta_s = beta + (x r - z p)/V") +
                   " (small angles), so it cannot be estimated; give it as { value = ..., free "
                   "= false } or leave it out");
    }
    pending_instruments_.push_back(term);
  }
  if (!any) Fail(*position, what + " gives no component: x, y or z [m]");
}

// The declared units of the signals the given components read must be the SI ones the
// correction is written in (rad/s, m/s, rad/s^2); a signal without a declared unit, or a
// constant, is taken as SI.
void CaseReader::CheckSignalUnits(const toml::value& position, const std::string& what,
                                  InstrumentTerm::Sensor sensor, const SensorSignals& signals,
                                  const CaseDefinition& def) const {
  const ModelSignature& sig = def.model.model->signature();
  const auto unit_of = [&](const std::string& name, std::string* unit) {
    const struct {
      const std::vector<std::string>* names;
      const std::vector<std::string>* units;
    } lists[] = {{&sig.outputs, &def.model.output_units},
                 {&sig.states, &def.model.state_units},
                 {&sig.inputs, &def.model.input_units}};
    for (const auto& l : lists) {
      const int i = IndexOf(*l.names, name);
      if (i < 0) continue;
      *unit = i < static_cast<int>(l.units->size()) ? (*l.units)[i] : std::string();
      return true;
    }
    return false;
  };
  const std::pair<const char*, const std::string*> named[] = {
      {"p", &signals.p},        {"q", &signals.q},        {"r", &signals.r},
      {"V", &signals.airspeed}, {"pdot", &signals.p_dot}, {"qdot", &signals.q_dot},
      {"rdot", &signals.r_dot}};
  const auto name_of = [&](const std::string& key) {
    for (const auto& [k, n] : named) {
      if (key == k) return n->empty() ? key : *n;
    }
    return key;
  };
  for (const char* c : {"x", "y", "z"}) {
    if (Find(position, c) == nullptr) continue;
    const InstrumentTerm::Kind kind = c[0] == 'x'   ? InstrumentTerm::Kind::kPositionX
                                      : c[0] == 'y' ? InstrumentTerm::Kind::kPositionY
                                                    : InstrumentTerm::Kind::kPositionZ;
    for (const std::string& key : PositionSignals(sensor, kind)) {
      std::string name = name_of(key), unit;
      std::string si = key == "V" ? "m/s" : key.size() == 4 ? "rad/s^2" : "rad/s";
      if (!unit_of(name, &unit) && key.size() == 4 && name == key) {
        // ṗ, q̇, ṙ from the state equation of the rate: the rate's unit decides.
        name = name_of(key.substr(0, 1));
        si = "rad/s";
        if (!unit_of(name, &unit)) continue;
      }
      if (unit.empty()) continue;
      UnitConversion u;
      if (!LookupUnit(unit, &u) || u.si_unit != si || u.scale != 1.0 || u.offset != 0.0) {
        Fail(position, what + ": the signal " + key + " ('" + name + "') is in '" + unit +
                           "'; a sensor position needs it in " + si +
                           " (the lever-arm correction is written in SI units)");
      }
    }
  }
}

// Wraps the estimation model in the instrument model and appends the terms' parameters
// (and each segment's number, when a bias is per segment).
void CaseReader::AssembleInstruments(CaseDefinition* def) const {
  if (pending_instruments_.empty()) return;
  std::vector<InstrumentTerm> terms;
  std::vector<Parameter> parameters;
  std::vector<GaussianPrior> priors;
  std::vector<std::string> names;
  for (const Segment& s : def->segments) names.push_back(s.name);
  for (size_t a = 0; a < names.size(); ++a) {
    for (size_t b = 0; b < a; ++b) {
      if (names[a] != names[b]) continue;
      for (const PendingInstrument& p : pending_instruments_) {
        if (p.per_segment) {
          Fail(*p.where, "a per-segment bias needs segments with distinct names; two are named '" +
                             names[a] + "' ([[records]] name)");
        }
      }
    }
  }
  const ModelSignature& sig = def->estimation_model->signature();
  // A signal named in position.rates must be a name of the model (nearest spelling).
  for (const PendingSignal& s : pending_signal_names_) {
    std::vector<std::string> names = sig.outputs;
    for (const auto* list : {&sig.states, &sig.inputs, &sig.constants}) {
      names.insert(names.end(), list->begin(), list->end());
    }
    if (IndexOf(names, s.name) >= 0) continue;
    const std::string near = NearestSpelling(s.name, names);
    Fail(*s.where, s.what + " = \"" + s.name +
                       "\" is not an output, state, input or constant of the model" +
                       (near.empty() ? std::string() : " (did you mean '" + near + "'?)"));
  }
  // Each output's position terms alone, so that a signal the model lacks fails at them.
  for (const PendingInstrument& p : pending_instruments_) {
    if (!IsPosition(p.term.kind)) continue;
    try {
      InstrumentedModel(def->estimation_model, {p.term});
    } catch (const InputError& e) {
      Fail(*p.where, std::string("[instruments]: ") + e.what());
    }
  }
  for (const PendingInstrument& p : pending_instruments_) {
    const int copies = p.per_segment ? static_cast<int>(def->segments.size()) : 1;
    for (int s = 0; s < copies; ++s) {
      InstrumentTerm t = p.term;
      t.segment = p.per_segment ? s : -1;
      Parameter q = p.parameter;
      q.name = InstrumentParameterName(sig.outputs[t.output], t.kind,
                                       p.per_segment ? names[s] : std::string());
      if (t.kind == InstrumentTerm::Kind::kDelay) {
        q.unit = "s";
      } else if (IsPosition(t.kind)) {
        q.unit = "m";
      } else if (t.kind == InstrumentTerm::Kind::kScale) {
        q.unit = "1";
      } else if (!def->model.output_units.empty()) {
        q.unit = def->model.output_units[t.output];
      }
      if (p.prior.mean.size() == 1) {
        GaussianPrior g = p.prior;
        g.names = {q.name};
        priors.push_back(g);
      }
      terms.push_back(t);
      parameters.push_back(q);
    }
  }
  try {
    def->estimation_model =
        std::make_shared<InstrumentedModel>(def->estimation_model, terms, names);
    for (const Parameter& q : parameters) def->parameters.Add(q);
    for (const GaussianPrior& g : priors) def->parameters.AddPrior(g);
  } catch (const InputError& e) {
    Fail(*instruments_table_, std::string("[instruments]: ") + e.what());
  }
  const auto* model = static_cast<const InstrumentedModel*>(def->estimation_model.get());
  if (model->has_segment_constant()) {
    for (size_t s = 0; s < def->segments.size(); ++s) {
      Eigen::VectorXd& c = def->segments[s].constants;
      c.conservativeResize(c.size() + 1);
      c[c.size() - 1] = static_cast<double>(s);
    }
  }
}

}  // namespace mlid::internal
