// SPDX-License-Identifier: Apache-2.0
// [process_noise] of a case file (the f_ii, a full F, the gusts of coloured process
// noise) and the estimation model they and [options] jacobians make of the model.
#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include "case_reader.h"
#include "mlid/autodiff_model.h"
#include "mlid/error.h"
#include "mlid/process_noise_layout.h"
#include "mlid/process_noise_shaping.h"

namespace mlid::internal {
namespace {

// A key's part without surrounding blanks ("q, alpha" names q and alpha).
std::string TrimKey(const std::string& text) {
  const size_t first = text.find_first_not_of(" \t");
  if (first == std::string::npos) return "";
  return text.substr(first, text.find_last_not_of(" \t") - first + 1);
}

// The lower bound of a break frequency not given one [rad/s]: a correlation time of
// 1000 s, longer than any manoeuvre.
constexpr double kDefaultBreakFrequencyLower = 1e-3;

}  // namespace

// One f_ii per state: a bare number is a free start value (SCIDNT option 5), a table
// may hold it (`free = false`, option 6: given, in the filter, not identified) and
// bound it. States not listed have f_ii = 0, fixed.
void CaseReader::ReadProcessNoise(const toml::value* section, CaseDefinition* def) const {
  const ModelSignature& sig = def->model.model->signature();
  // The model's states, then the gust states (their f_g come from the gust tables).
  const int nx = sig.num_states();
  const int n_total = nx + static_cast<int>(def->gusts.size());
  std::vector<Parameter> f(nx);
  for (const Parameter& g : gust_intensities_) f.push_back(g);
  for (int i = 0; i < n_total; ++i) {
    f[i].name = ProcessNoiseLayout::Diagonal(n_total).Name(i, i);
    const std::string state = i < nx ? sig.states[i] : def->gusts[i - nx].name;
    if (def->parameters.Find(f[i].name) >= 0) {
      Fail(section != nullptr ? *section : toml::value(),
           "[process_noise]: the model has a parameter named '" + f[i].name +
               "', the name of the process-noise element of state '" + state +
               "'; rename the parameter");
    }
    if (i >= nx) continue;
    f[i].value = 0.0;
    f[i].free = false;
    f[i].lower = 0.0;
  }
  // Off-diagonal elements "row,column" of a full (lower-triangular) F, by state names.
  struct OffDiagonal {
    int row, col;
    Parameter p;
  };
  std::vector<OffDiagonal> off;
  std::vector<std::string> names = sig.states;
  for (const GustChannel& g : def->gusts) names.push_back(g.name);
  if (section != nullptr) {
    if (!section->is_table()) Fail(*section, "[process_noise] must be a table state = f_ii");
    for (const auto& kv : section->as_table()) {
      // `gusts` as a table is the gust section (ReadGusts); a state of that name takes
      // its f_ii as a bare number.
      if (kv.first == "gusts" && kv.second.is_table()) continue;
      const size_t comma = kv.first.find(',');
      if (comma != std::string::npos) {
        const std::string what = "process_noise.\"" + kv.first + "\"";
        const std::string row = TrimKey(kv.first.substr(0, comma));
        const std::string col = TrimKey(kv.first.substr(comma + 1));
        const int i = IndexOf(names, row), j = IndexOf(names, col);
        if (i < 0 || j < 0) {
          Fail(kv.second, what + ": '" + (i < 0 ? row : col) +
                              "' is not a state (an off-diagonal element of F is "
                              "\"row_state,column_state\")");
        }
        if (i == j) Fail(kv.second, what + ": a diagonal element is named by its state alone");
        if (i < j) {
          Fail(kv.second, what + ": F is lower triangular; write \"" + col + "," + row +
                              "\" (the row's state after the column's in the state order)");
        }
        OffDiagonal e{i, j, Parameter()};
        e.p.free = true;
        if (kv.second.is_table()) {
          AllowKeys(kv.second, {"value", "free", "lower", "upper"}, "[process_noise] " + kv.first);
          if (!Find(kv.second, "value")) Fail(kv.second, what + " needs value = f_ij");
          e.p.value = Number(kv.second.at("value"), what + ".value");
          if (auto* v = Find(kv.second, "free")) e.p.free = Bool(*v, what + ".free");
          if (auto* v = Find(kv.second, "lower")) e.p.lower = Number(*v, what + ".lower", true);
          if (auto* v = Find(kv.second, "upper")) e.p.upper = Number(*v, what + ".upper", true);
          if (!(e.p.lower <= e.p.value && e.p.value <= e.p.upper)) {
            Fail(kv.second.at("value"), what + ": value lies outside its bounds");
          }
        } else {
          e.p.value = Number(kv.second, what);
        }
        off.push_back(e);
        continue;
      }
      for (const GustChannel& g : def->gusts) {
        if (kv.first == g.name) {
          Fail(kv.second, "[process_noise]: '" + kv.first +
                              "' is a gust state; give its f_g as intensity in "
                              "[process_noise.gusts." +
                              kv.first + "]");
        }
      }
      const int i = IndexOf(sig.states, kv.first);
      if (i < 0) {
        std::string known;
        for (const std::string& s : sig.states) known += (known.empty() ? "" : ", ") + s;
        Fail(kv.second,
             "[process_noise]: '" + kv.first + "' is not a state of the model (" + known + ")");
      }
      const std::string what = "process_noise." + kv.first;
      Parameter& p = f[i];
      p.free = true;
      if (kv.second.is_table()) {
        AllowKeys(kv.second, {"value", "free", "lower", "upper"}, "[process_noise] " + kv.first);
        if (!Find(kv.second, "value")) Fail(kv.second, what + " needs value = f_ii");
        p.value = Number(kv.second.at("value"), what + ".value");
        if (auto* v = Find(kv.second, "free")) p.free = Bool(*v, what + ".free");
        if (auto* v = Find(kv.second, "lower")) {
          p.lower = Number(*v, what + ".lower");
          if (p.lower < 0.0) Fail(*v, what + ".lower must be >= 0 (F enters as F F^T)");
        }
        if (auto* v = Find(kv.second, "upper")) p.upper = Number(*v, what + ".upper", true);
      } else {
        p.value = Number(kv.second, what);
      }
      const toml::value& at = kv.second.is_table() ? kv.second.at("value") : kv.second;
      if (p.value < 0.0) {
        Fail(at, what + " = " + FormatNumber(p.value) +
                     " is negative; f_ii is a standard deviation density [state unit/sqrt(s)], "
                     ">= 0");
      }
      if (p.lower > p.upper) {
        Fail(kv.second, what + ": the lower bound " + FormatNumber(p.lower) +
                            " is above the upper bound " + FormatNumber(p.upper));
      }
      if (!(p.lower <= p.value && p.value <= p.upper)) {
        Fail(at, what + ": value " + FormatNumber(p.value) + " lies outside [" +
                     FormatNumber(p.lower) + ", " + FormatNumber(p.upper) + "]");
      }
    }
  }
  if (!off.empty()) {
    // The lower triangle row by row (process_noise_layout.h); elements not
    // given are 0, fixed.
    std::vector<Parameter> full;
    for (int i = 0; i < n_total; ++i) {
      for (int j = 0; j < i; ++j) {
        Parameter p;
        p.name = ProcessNoiseLayout::Full(n_total).Name(i, j);
        p.value = 0.0;
        p.free = false;
        for (const OffDiagonal& e : off) {
          if (e.row == i && e.col == j) {
            p = e.p;
            p.name = ProcessNoiseLayout::Full(n_total).Name(i, j);
          }
        }
        if (def->parameters.Find(p.name) >= 0) {
          Fail(*section, "[process_noise]: the model has a parameter named '" + p.name +
                             "', the name of the element (" + names[i] + ", " + names[j] +
                             ") of F; rename the parameter");
        }
        full.push_back(p);
      }
      full.push_back(f[i]);
    }
    f = full;
  }
  try {
    def->process_noise = ParameterSet(f);
  } catch (const InputError& e) {
    throw InputError(source() + ": " + e.what());
  }
}

// A break frequency or an intensity: a bare number is a free start value, a table
// {value, free, lower, upper} may hold or bound it. `positive`: the value and its lower
// bound must be > 0 (a break frequency), else >= 0 (an intensity).
Parameter CaseReader::ReadGustValue(const toml::value& v, const std::string& what,
                                    const std::string& name, double default_lower,
                                    bool positive) const {
  Parameter p;
  p.name = name;
  p.free = true;
  p.lower = default_lower;
  const toml::value* at = &v;
  if (v.is_table()) {
    AllowKeys(v, {"value", "free", "lower", "upper"}, what);
    if (!Find(v, "value")) Fail(v, what + " needs value = ...");
    at = &v.at("value");
    p.value = Number(*at, what + ".value");
    if (auto* b = Find(v, "free")) p.free = Bool(*b, what + ".free");
    if (auto* b = Find(v, "lower")) {
      p.lower = Number(*b, what + ".lower");
      if (positive && !(p.lower > 0.0))
        Fail(*b, what + ".lower must be > 0 (a break frequency is positive)");
      if (!positive && p.lower < 0.0) Fail(*b, what + ".lower must be >= 0 (F enters as F F^T)");
    }
    if (auto* b = Find(v, "upper")) p.upper = Number(*b, what + ".upper", true);
  } else {
    p.value = Number(v, what);
  }
  if (positive && !(p.value > 0.0)) {
    Fail(*at, what + " = " + FormatNumber(p.value) +
                  " must be > 0: the break frequency omega [rad/s] of the shaping filter "
                  "x_g' = -omega x_g + f_g w");
  }
  if (!positive && p.value < 0.0) {
    Fail(*at, what + " = " + FormatNumber(p.value) +
                  " is negative; the intensity f_g is a standard deviation density [target "
                  "unit/sqrt(s)], >= 0");
  }
  if (p.lower > p.upper) {
    Fail(v, what + ": the lower bound " + FormatNumber(p.lower) + " is above the upper bound " +
                FormatNumber(p.upper));
  }
  if (!(p.lower <= p.value && p.value <= p.upper)) {
    Fail(*at, what + ": value " + FormatNumber(p.value) + " lies outside [" +
                  FormatNumber(p.lower) + ", " + FormatNumber(p.upper) + "]" +
                  (positive && !v.is_table() ? " (give a table with a smaller lower bound)" : ""));
  }
  return p;
}

// `[process_noise.gusts.<name>]`: one first-order shaping filter per table
// (process_noise_shaping.h). The names are checked here, with the table's line, before
// ShapedProcessNoiseModel checks them again.
void CaseReader::ReadGusts(const toml::value& gusts, CaseDefinition* def) {
  const ModelSignature& sig = def->model.model->signature();
  gusts_table_ = &gusts;
  // In the order of the file (a TOML table is not ordered).
  std::vector<std::pair<std::string, const toml::value*>> entries;
  for (const auto& kv : gusts.as_table()) entries.emplace_back(kv.first, &kv.second);
  std::stable_sort(entries.begin(), entries.end(), [](const auto& a, const auto& b) {
    const toml::source_location la = a.second->location(), lb = b.second->location();
    return la.line() != lb.line() ? la.line() < lb.line() : la.column() < lb.column();
  });
  for (const auto& entry : entries) {
    const std::pair<const std::string&, const toml::value&> kv(entry.first, *entry.second);
    const std::string where = "[process_noise.gusts." + kv.first + "]";
    const toml::value& g = kv.second;
    if (!g.is_table()) {
      Fail(g, "process_noise.gusts." + kv.first +
                  " must be a table {target, break_frequency, intensity, enters_outputs}");
    }
    AllowKeys(g, {"target", "enters_outputs", "break_frequency", "intensity"}, where);
    GustChannel channel;
    channel.name = kv.first;
    auto collides = [&](const std::vector<std::string>& names, const char* kind) {
      if (IndexOf(names, kv.first) >= 0) {
        Fail(g, where + ": the gust name '" + kv.first + "' is already " + kind +
                    " of the model; name the gust state differently (e.g. '" + kv.first +
                    "_gust')");
      }
    };
    collides(sig.states, "a state");
    collides(sig.inputs, "an input");
    collides(sig.parameters, "a parameter");
    const std::string omega = "omega_" + kv.first;
    if (IndexOf(sig.parameters, omega) >= 0) {
      Fail(g, where + ": the model has a parameter named '" + omega +
                  "', the name of this gust's break frequency; rename one of them");
    }
    if (!Find(g, "target")) Fail(g, where + " needs target = \"<state or input>\"");
    const toml::value& t = g.at("target");
    channel.target = String(t, "process_noise.gusts." + kv.first + ".target");
    const bool is_state = IndexOf(sig.states, channel.target) >= 0;
    const bool is_input = IndexOf(sig.inputs, channel.target) >= 0;
    if (!is_state && !is_input) {
      std::string known;
      for (const std::string& n : sig.states) known += (known.empty() ? "" : ", ") + n;
      for (const std::string& n : sig.inputs) known += (known.empty() ? "" : ", ") + n;
      Fail(t, "process_noise.gusts." + kv.first + ".target: '" + channel.target +
                  "' is neither a state nor an input of the model (" + known + ")");
    }
    if (is_state && is_input) {
      Fail(t, "process_noise.gusts." + kv.first + ".target: '" + channel.target +
                  "' is both a state and an input of the model; the gust's target is ambiguous");
    }
    if (auto* v = Find(g, "enters_outputs"))
      channel.enters_outputs = Bool(*v, "process_noise.gusts." + kv.first + ".enters_outputs");
    if (!Find(g, "break_frequency"))
      Fail(g, where + " needs break_frequency = omega [rad/s] (its start value)");
    if (!Find(g, "intensity"))
      Fail(g, where + " needs intensity = f_g [target unit/sqrt(s)] (its start value)");
    def->parameters.Add(ReadGustValue(g.at("break_frequency"),
                                      "process_noise.gusts." + kv.first + ".break_frequency", omega,
                                      kDefaultBreakFrequencyLower, true));
    gust_intensities_.push_back(ReadGustValue(
        g.at("intensity"), "process_noise.gusts." + kv.first + ".intensity", "", 0.0, false));
    def->gusts.push_back(channel);
  }
  if (def->gusts.empty()) Fail(gusts, "[process_noise.gusts] names no gust");
}

// The model the estimator sees: the model file's, with central-difference Jacobians when
// asked for, shaped by the gusts; the segments, the linearisation point and P_0 get the
// gust states (0, held).
void CaseReader::AssembleEstimationModel(CaseDefinition* def) const {
  const ModelSignature& sig = def->model.model->signature();
  def->estimation_model = central_differences_
                              ? WithCentralDifferences(def->model.model, central_difference_step_)
                              : def->model.model;
  if (def->gusts.empty()) return;
  try {
    def->estimation_model =
        std::make_shared<ShapedProcessNoiseModel>(def->estimation_model, def->gusts);
  } catch (const InputError& e) {
    Fail(*gusts_table_, std::string("[process_noise.gusts]: ") + e.what());
  }
  // The gust states start at 0, held; the EKF's P_0 (initial_state_std) is 0 on them.
  const int nx = sig.num_states(), ng = static_cast<int>(def->gusts.size());
  for (Segment& s : def->segments) {
    s.initial_state.conservativeResize(nx + ng);
    s.initial_state.tail(ng).setZero();
    s.initial_state_free.resize(nx + ng, false);
  }
  Eigen::VectorXd& point = def->filter_error_options.linearization_state;
  if (point.size() == nx) {
    point.conservativeResize(nx + ng);
    point.tail(ng).setZero();
  }
  Eigen::MatrixXd& p0 = def->filter_error_options.extended.initial_covariance;
  if (p0.rows() == nx) {
    Eigen::MatrixXd padded = Eigen::MatrixXd::Zero(nx + ng, nx + ng);
    padded.topLeftCorner(nx, nx) = p0;
    p0 = padded;
  }
}

}  // namespace mlid::internal
