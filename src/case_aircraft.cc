// SPDX-License-Identifier: Apache-2.0
// [aircraft] of a case file: the linked aircraft model (aircraft_model.h) of a flight file
// as the model to estimate, instead of a text model: its derivative set's constant terms
// are the parameters, the trim of the flight file is the reference and the default initial
// state, and a reduction takes what it freezes from the measured channels.
#include <algorithm>
#include <cmath>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "case_reader.h"
#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/aircraft/derivative_set_model.h"
#include "mlid/aircraft/flight_case.h"
#include "mlid/aircraft/rig.h"
#include "mlid/aircraft/trim.h"
#include "mlid/error.h"

namespace mlid::internal {

namespace {

bool Longitudinal(aircraft::Coefficient c) {
  using aircraft::Coefficient;
  return c == Coefficient::kCD || c == Coefficient::kCL || c == Coefficient::kCX ||
         c == Coefficient::kCZ || c == Coefficient::kCm;
}

// The mapping of an estimate whose parameters are the constant terms of `set` by their own
// names (so that it links back as a derivative set, LoadEstimateResult).
aircraft::DerivativeSetMapping IdentityMapping(const aircraft::DerivativeSet& set,
                                               const std::string& suffix,
                                               const std::optional<aircraft::MassProperties>& mass,
                                               const std::string& source) {
  aircraft::DerivativeSetMapping mapping;
  mapping.name = set.name + suffix;
  mapping.conventions = set.conventions;
  mapping.condition = set.condition;
  mapping.mass = mass;
  mapping.input_names = set.input_names;
  mapping.source = source;
  for (const aircraft::CoefficientBuildup& b : set.coefficients) {
    for (const aircraft::AeroTerm& t : b.terms) {
      if (!t.value.is_constant()) continue;
      mapping.terms.push_back({t.derivative, b.coefficient, t.derivative, t.regressor, 1.0});
    }
  }
  return mapping;
}

}  // namespace

std::vector<int> CaseReader::ReadOutputRows(const toml::value& section,
                                            const std::vector<std::string>& outputs,
                                            const std::string& table,
                                            const std::string& model) const {
  std::vector<int> rows;
  const std::string key = table + ".outputs";
  if (auto* v = Find(section, "outputs")) {
    if (!v->is_array() || v->as_array().empty()) {
      Fail(*v, key + " must be a non-empty array of the " + model + "'s output names");
    }
    for (const toml::value& n : v->as_array()) {
      const std::string name = String(n, key);
      const int i = IndexOf(outputs, name);
      if (i < 0) {
        std::string known;
        for (const std::string& o : outputs) known += (known.empty() ? "" : ", ") + o;
        Fail(n, key + ": '" + name + "' is not an output of the " + model + " (" + known + ")");
      }
      if (std::find(rows.begin(), rows.end(), i) != rows.end()) {
        Fail(n, key + ": '" + name + "' is listed twice");
      }
      rows.push_back(i);
    }
  } else {
    for (int i = 0; i < static_cast<int>(outputs.size()); ++i) rows.push_back(i);
  }
  return rows;
}

void CaseReader::ReadAircraft(const toml::value& section, CaseDefinition* def) const {
  using aircraft::AircraftReduction;
  const std::string where = "[aircraft]";
  AllowKeys(section,
            {"flight", "reduction", "with_altitude", "with_heading", "frozen_from", "estimate",
             "outputs", "surfaces"},
            where);
  if (!Find(section, "flight")) {
    Fail(section, "[aircraft] needs flight = \"flight.toml\" (a flight file: docs/cli.md)");
  }
  def->model_path = ResolvePath(section.at("flight"), "aircraft.flight");
  aircraft::FlightCase flight;
  try {
    flight = aircraft::LoadFlightCase(def->model_path);
  } catch (const InputError& e) {
    Fail(section.at("flight"), std::string("aircraft.flight: ") + e.what());
  }
  aircraft::AircraftModelOptions options = flight.model_options;
  if (auto* v = Find(section, "reduction")) {
    options.reduction = Choice<AircraftReduction>(
        *v, "aircraft.reduction",
        {{"full", AircraftReduction::kFull},
         {"longitudinal", AircraftReduction::kLongitudinal},
         {"lateral-directional", AircraftReduction::kLateralDirectional}});
  }
  const bool reduced = options.reduction != AircraftReduction::kFull;
  if (auto* v = Find(section, "with_altitude")) {
    if (options.reduction != AircraftReduction::kLongitudinal) {
      Fail(*v, "aircraft.with_altitude applies to reduction = \"longitudinal\"");
    }
    options.longitudinal_with_altitude = Bool(*v, "aircraft.with_altitude");
  }
  if (auto* v = Find(section, "with_heading")) {
    if (options.reduction != AircraftReduction::kLateralDirectional) {
      Fail(*v, "aircraft.with_heading applies to reduction = \"lateral-directional\"");
    }
    options.lateral_with_heading = Bool(*v, "aircraft.with_heading");
  }
  // A reduction takes what it freezes from the measurements by default: frozen at the
  // trim, the missing coupling biases the derivatives (docs/aircraft-model.md, null case).
  options.frozen_source =
      reduced ? aircraft::FrozenSource::kInputs : aircraft::FrozenSource::kReferenceState;
  if (auto* v = Find(section, "frozen_from")) {
    if (!reduced) Fail(*v, "aircraft.frozen_from applies to a reduction");
    options.frozen_source =
        Choice<aircraft::FrozenSource>(*v, "aircraft.frozen_from",
                                       {{"measurements", aircraft::FrozenSource::kInputs},
                                        {"trim", aircraft::FrozenSource::kReferenceState}});
  }
  // The trim of the flight file: the reductions' reference and the default initial state.
  aircraft::AircraftModelOptions full = flight.model_options;
  full.reduction = AircraftReduction::kFull;
  std::shared_ptr<const aircraft::AircraftModel> model;
  aircraft::TrimSummary trim;
  try {
    const aircraft::AircraftModel full_model(flight.aero, full);
    trim = aircraft::Trim(full_model, flight.trim, flight.trim_options);
  } catch (const InputError& e) {
    Fail(section.at("flight"), std::string("aircraft.flight: ") + e.what());
  }
  if (!trim.converged()) {
    Fail(section.at("flight"), "aircraft.flight: the flight file's [trim] has no trim (" +
                                   std::string(aircraft::ToString(trim.status)) +
                                   "): " + trim.message);
  }
  options.reference_state = trim.state;
  try {
    model = std::make_shared<aircraft::AircraftModel>(flight.aero, options);
  } catch (const InputError& e) {
    Fail(section.at("flight"), std::string("aircraft.flight: ") + e.what());
  }
  const aircraft::DerivativeSetModel* set = model->derivative_set_model();
  if (set == nullptr) {
    Fail(section.at("flight"),
         "aircraft.flight: the flight file's aerodynamics are not a derivative set; only a "
         "derivative set's constant terms can be estimated");
  }
  // Which terms are estimated: `estimate`, or every constant term of the coefficients the
  // reduction integrates.
  const ModelSignature& sig = model->signature();
  std::set<std::string> free;
  if (auto* v = Find(section, "estimate")) {
    if (!v->is_array()) Fail(*v, "aircraft.estimate must be an array of derivative names");
    for (const toml::value& n : v->as_array()) {
      const std::string name = String(n, "aircraft.estimate");
      if (IndexOf(sig.parameters, name) < 0) {
        std::string known;
        for (const std::string& p : sig.parameters) known += (known.empty() ? "" : ", ") + p;
        Fail(n, "aircraft.estimate: '" + name + "' is not a constant term of the derivative set (" +
                    known + ")");
      }
      free.insert(name);
    }
  } else {
    for (const aircraft::CoefficientBuildup& b : set->set().coefficients) {
      const bool enters =
          options.reduction == AircraftReduction::kFull ||
          (options.reduction == AircraftReduction::kLongitudinal) == Longitudinal(b.coefficient);
      for (const aircraft::AeroTerm& t : b.terms) {
        if (enters && t.value.is_constant()) free.insert(t.derivative);
      }
    }
  }
  // The outputs the records measure: `outputs`, or all the model has.
  const std::vector<int> rows = ReadOutputRows(section, sig.outputs, "aircraft", "model");
  // The control inputs whose surface positions the records measure too ("<input>_surface").
  std::vector<int> surfaces;
  if (auto* v = Find(section, "surfaces")) {
    if (!v->is_array()) Fail(*v, "aircraft.surfaces must be an array of the model's input names");
    for (const toml::value& n : v->as_array()) {
      const std::string name = String(n, "aircraft.surfaces");
      const int j = IndexOf(sig.inputs, name);
      if (j < 0) {
        std::string known;
        for (const std::string& u : sig.inputs) known += (known.empty() ? "" : ", ") + u;
        Fail(n, "aircraft.surfaces: '" + name + "' is not an input of the model (" + known + ")");
      }
      if (std::find(surfaces.begin(), surfaces.end(), j) != surfaces.end()) {
        Fail(n, "aircraft.surfaces: '" + name + "' is listed twice");
      }
      if (IndexOf(sig.outputs, name + "_surface") >= 0) {
        Fail(n, "aircraft.surfaces: the model has an output named '" + name + "_surface' already");
      }
      surfaces.push_back(j);
    }
  }
  ModelDefinition m;
  m.model = SelectOutputs(model, rows, surfaces);
  m.source = def->model_path;
  const Eigen::VectorXd nominal = model->nominal_parameters();
  for (int j = 0; j < sig.num_parameters(); ++j) {
    Parameter p;
    p.name = sig.parameters[j];
    p.value = nominal[j];
    p.free = free.count(p.name) > 0;
    m.parameters.Add(p);
  }
  m.initial_state = model->ReduceState(trim.state);
  m.initial_state_free.assign(sig.num_states(), false);
  m.input_channels = sig.inputs;
  m.output_channels = m.model->signature().outputs;
  m.state_units.assign(sig.num_states(), "");
  m.input_units.assign(sig.num_inputs(), "");
  m.output_units.assign(m.model->signature().outputs.size(), "");
  def->model = std::move(m);
  // The result names its parameters as the set's derivatives: it carries the identity
  // mapping, so that the estimate links back as a derivative set (LoadEstimateResult).
  def->derivative_set = IdentityMapping(set->set(), " (estimated)", model->mass(), def->model_path);
  def->derivative_set_path = def->model_path;
}

// [rig] of a case file: the 3-DOF wind-tunnel rig (aircraft/rig.h) on a derivative set as
// the model to estimate: the set's constant terms and the joints' viscous and Coulomb
// friction are the parameters (docs/case-file.md, "[rig]").
void CaseReader::ReadRig(const toml::value& section, CaseDefinition* def) const {
  const std::string where = "[rig]";
  AllowKeys(section,
            {"derivative_set", "tunnel_speed", "density", "speed_of_sound", "altitude", "damping",
             "friction", "friction_smoothing", "estimate", "outputs"},
            where);
  if (!Find(section, "derivative_set")) {
    Fail(section, "[rig] needs derivative_set = \"set.toml\" (a derivative-set file)");
  }
  def->model_path = ResolvePath(section.at("derivative_set"), "rig.derivative_set");
  aircraft::DerivativeSet set;
  try {
    set = aircraft::LoadDerivativeSetFile(def->model_path);
  } catch (const InputError& e) {
    Fail(section.at("derivative_set"), std::string("rig.derivative_set: ") + e.what());
  }
  if (!set.mass) {
    Fail(section.at("derivative_set"),
         "rig.derivative_set: the set has no [mass]; the rig needs the model's inertia");
  }
  aircraft::RigOptions options;
  options.mass = *set.mass;
  if (!Find(section, "tunnel_speed")) {
    Fail(section, "[rig] needs tunnel_speed = <m/s> or \"record\" (each record's channel V)");
  }
  const toml::value& speed = section.at("tunnel_speed");
  if (speed.is_string()) {
    const std::string& text = String(speed, "rig.tunnel_speed");
    if (text != "record") {
      Fail(speed,
           "rig.tunnel_speed: expected a speed in m/s or \"record\", found \"" + text + "\"");
    }
    options.tunnel_speed_input = true;
    options.tunnel_speed_mps = 1.0;  // not used: each sample's V is the input
  } else {
    options.tunnel_speed_mps = Number(speed, "rig.tunnel_speed", NumberRange::Positive());
  }
  if (auto* v = Find(section, "density")) {
    options.density_kg_m3 = Number(*v, "rig.density", NumberRange::Positive());
  }
  if (auto* v = Find(section, "speed_of_sound")) {
    options.speed_of_sound_mps = Number(*v, "rig.speed_of_sound", NumberRange::Positive());
  }
  if (auto* v = Find(section, "altitude")) options.altitude_m = Number(*v, "rig.altitude");
  auto joints = [&](const char* key, Eigen::Vector3d* out) {
    const toml::value* v = Find(section, key);
    if (v == nullptr) return;
    const std::string what = std::string("rig.") + key;
    const std::vector<double> x = Numbers(*v, what);
    if (x.size() != 3) {
      Fail(*v, what + ": expected 3 numbers (roll, pitch, yaw joints), found " +
                   std::to_string(x.size()));
    }
    for (int j = 0; j < 3; ++j) {
      if (!(std::isfinite(x[j]) && x[j] >= 0.0)) {
        Fail(*v, what + ": the values must be finite and >= 0, found " + std::to_string(x[j]));
      }
      (*out)[j] = x[j];
    }
  };
  joints("damping", &options.joint_damping_nms_rad);
  joints("friction", &options.joint_friction_nm);
  if (auto* v = Find(section, "friction_smoothing")) {
    options.friction_smoothing_rad_s =
        Number(*v, "rig.friction_smoothing", NumberRange::Positive());
  }
  std::shared_ptr<const aircraft::RigModel> model;
  try {
    model = std::make_shared<aircraft::RigModel>(
        std::make_shared<aircraft::DerivativeSetModel>(set), options);
  } catch (const InputError& e) {
    Fail(section.at("derivative_set"), std::string("rig.derivative_set: ") + e.what());
  }
  const ModelSignature& sig = model->signature();
  // Which terms are estimated: `estimate`, or every constant term of the moments (the rig
  // integrates rotation only).
  std::set<std::string> free;
  if (auto* v = Find(section, "estimate")) {
    if (!v->is_array()) Fail(*v, "rig.estimate must be an array of parameter names");
    for (const toml::value& n : v->as_array()) {
      const std::string name = String(n, "rig.estimate");
      if (IndexOf(sig.parameters, name) < 0) {
        std::string known;
        for (const std::string& p : sig.parameters) known += (known.empty() ? "" : ", ") + p;
        Fail(n, "rig.estimate: '" + name + "' is not a parameter of the rig (" + known + ")");
      }
      free.insert(name);
    }
  } else {
    using aircraft::Coefficient;
    for (const aircraft::CoefficientBuildup& b : set.coefficients) {
      const bool moment = b.coefficient == Coefficient::kCl || b.coefficient == Coefficient::kCm ||
                          b.coefficient == Coefficient::kCn;
      for (const aircraft::AeroTerm& t : b.terms) {
        if (moment && t.value.is_constant()) free.insert(t.derivative);
      }
    }
  }
  const std::vector<int> rows = ReadOutputRows(section, sig.outputs, "rig", "rig");
  ModelDefinition m;
  m.model = SelectOutputs(model, rows);
  m.source = def->model_path;
  const Eigen::VectorXd nominal = model->nominal_parameters();
  for (int j = 0; j < sig.num_parameters(); ++j) {
    Parameter p;
    p.name = sig.parameters[j];
    p.value = nominal[j];
    p.free = free.count(p.name) > 0;
    if (j >= model->num_aero_parameters()) {  // the joints' viscous, then Coulomb friction
      p.unit = j < model->num_aero_parameters() + 3 ? "N*m*s/rad" : "N*m";
    }
    m.parameters.Add(p);
  }
  m.initial_state = Eigen::VectorXd::Zero(sig.num_states());
  m.initial_state_free.assign(sig.num_states(), false);
  m.input_channels = sig.inputs;
  m.output_channels = m.model->signature().outputs;
  m.state_units.assign(sig.num_states(), "");
  m.input_units.assign(sig.num_inputs(), "");
  m.output_units.assign(rows.size(), "");
  def->model = std::move(m);
  // The result links back as the set (the friction is the rig's, not a term of the set).
  def->derivative_set = IdentityMapping(set, " (estimated on the rig)", set.mass, def->model_path);
  def->derivative_set_path = def->model_path;
}

}  // namespace mlid::internal
