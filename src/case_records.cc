// SPDX-License-Identifier: Apache-2.0
// [[records]] of a case file: the record file in its format and time axis, the window of
// samples, and the segments with their channels, constants and initial states.
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "case_reader.h"
#include "mlid/channel_screening.h"
#include "mlid/error.h"
#include "mlid/io/ascii_reader.h"
#include "mlid/io/csv_reader.h"
#include "mlid/io/mat_reader.h"
#include "mlid/state_deletion.h"

namespace mlid::internal {
namespace {

// The case-file keys of ChannelScreeningOptions' fields (its VisitFields).
class KeyLister {
 public:
  void Bool(const OptionName& name, bool&, const char*) { keys.push_back(name.key); }
  void Integer(const OptionName& name, int&, int, int, const char*) { keys.push_back(name.key); }
  void Number(const OptionName& name, double&, const OptionRange&, const char*) {
    keys.push_back(name.key);
  }
  std::vector<std::string> keys;
};

std::vector<std::string> ScreeningKeys() {
  ChannelScreeningOptions o;
  KeyLister lister;
  ChannelScreeningOptions::VisitFields(o, lister);
  return lister.keys;
}

}  // namespace

void CaseReader::ReadRecord(const toml::value& entry, int index, CaseDefinition* def) {
  const std::string where = "[[records]] #" + std::to_string(index + 1);
  std::vector<std::string> keys = {"file",
                                   "format",
                                   "name",
                                   "time_channel",
                                   "separator",
                                   "time_column",
                                   "time_unit",
                                   "columns",
                                   "skip_lines",
                                   "variable",
                                   "split_at_time_jumps",
                                   "regenerate_time_axis",
                                   "time_step_tolerance",
                                   "jump_factor",
                                   "channels",
                                   "initial_state",
                                   "initial_state_from",
                                   "estimate_initial_state",
                                   "constants",
                                   "first_sample",
                                   "num_samples",
                                   "missing_samples",
                                   "delete_channels",
                                   "screen",
                                   "saturation_limits",
                                   "freeze_states"};
  for (const std::string& key : ScreeningKeys()) keys.push_back(key);
  AllowKeys(entry, keys, where);
  if (!Find(entry, "file")) Fail(entry, where + " needs file = \"...\"");
  CaseRecord cr;
  cr.file = String(entry.at("file"), where + ".file");
  cr.path = ResolvePath(entry.at("file"), where + ".file");
  ReadRecordFile(entry, where, &cr);
  SelectSamples(entry, where, &cr);
  const size_t first_segment = def->segments.size();
  MakeSegments(entry, where, &cr, def);
  def->records.push_back(std::move(cr));
  // State deletion: the states this record's segments freeze to their measurements.
  frozen_states_.resize(def->segments.size());
  if (auto* v = Find(entry, "freeze_states")) {
    if (!v->is_array()) Fail(*v, where + ".freeze_states must be an array of state names");
    const ModelSignature& sig = def->model.model->signature();
    for (const toml::value& n : v->as_array()) {
      const std::string name = String(n, where + ".freeze_states");
      if (IndexOf(sig.states, name) < 0) {
        const std::string near = NearestSpelling(name, sig.states);
        std::string list;
        for (const std::string& st : sig.states) list += (list.empty() ? "" : ", ") + st;
        Fail(n, where + ".freeze_states: '" + name + "' is not a state of the model (" +
                    (near.empty() ? "" : "did you mean '" + near + "'? ") + "states: " + list +
                    ")");
      }
      if (IndexOf(sig.outputs, name) < 0) {
        Fail(n, where + ".freeze_states: state '" + name +
                    "' has no output of the same name, whose measurement would replace it");
      }
      for (size_t s = first_segment; s < def->segments.size(); ++s) {
        frozen_states_[s].push_back(name);
      }
      if (freeze_at_ == nullptr) freeze_at_ = &n;
    }
  }
}

// State deletion: wraps the estimation model in a FrozenStatesModel over every state some
// segment freezes; each segment gets the states' measurements as inputs and its freeze
// flags as constants, and its summary a line saying what it froze.
void CaseReader::AssembleFrozenStates(CaseDefinition* def) const {
  std::vector<std::string> names;
  for (const std::vector<std::string>& list : frozen_states_) {
    for (const std::string& n : list) {
      if (IndexOf(names, n) < 0) names.push_back(n);
    }
  }
  if (names.empty()) return;
  try {
    def->estimation_model = std::make_shared<FrozenStatesModel>(def->estimation_model, names);
  } catch (const InputError& e) {
    Fail(*freeze_at_, std::string("freeze_states: ") + e.what());
  }
  const ModelSignature& sig = def->model.model->signature();
  for (size_t s = 0; s < def->segments.size(); ++s) {
    Segment& seg = def->segments[s];
    const int nu = static_cast<int>(seg.inputs.rows()), nc = static_cast<int>(seg.constants.size());
    seg.inputs.conservativeResize(nu + static_cast<int>(names.size()), Eigen::NoChange);
    seg.constants.conservativeResize(nc + static_cast<int>(names.size()));
    for (size_t k = 0; k < names.size(); ++k) {
      const int o = IndexOf(sig.outputs, names[k]);
      const bool frozen = IndexOf(frozen_states_[s], names[k]) >= 0;
      seg.constants[nc + static_cast<int>(k)] = frozen ? 1.0 : 0.0;
      seg.inputs.row(nu + static_cast<int>(k)) = seg.measurements.row(o);
      if (!frozen) continue;
      if (seg.output_used.size() != 0 && (seg.output_used.row(o).array() == 0.0).any()) {
        Fail(*freeze_at_, "freeze_states: segment '" + seg.name + "' freezes state '" + names[k] +
                              "', but samples of its measurement are deleted");
      }
      // The output now repeats its measurement: it leaves the fit (a zero residual would
      // make its R singular), as a deletion of the whole channel.
      if (seg.output_used.size() == 0) {
        seg.output_used = Eigen::MatrixXd::Ones(seg.measurements.rows(), seg.num_samples());
      }
      seg.output_used.row(o).setZero();
      seg.measurements.row(o).setZero();
      DeletedSamples d;
      d.channel = def->model.output_channels[o];
      d.output = o;
      d.reason = "frozen state";
      d.begin_s = seg.time_s[0];
      d.end_s = seg.time_s[seg.num_samples() - 1];
      d.samples = seg.num_samples();
      seg.deleted.push_back(d);
      seg.warnings.push_back("segment '" + seg.name + "': state '" + names[k] +
                             "' frozen to its measurement (state deletion): its equation is not "
                             "integrated, its output leaves the fit");
    }
  }
}

// The record file in its format (given, or from the extension), with the format's keys
// and the time axis; split at time jumps when asked.
void CaseReader::ReadRecordFile(const toml::value& entry, const std::string& where,
                                CaseRecord* cr) const {
  std::string format;
  if (auto* v = Find(entry, "format")) {
    format = Choice<std::string>(*v, where + ".format",
                                 {{"csv", "csv"}, {"ascii", "ascii"}, {"mat", "mat"}});
  } else {
    const size_t dot = cr->path.find_last_of('.');
    const std::string ext = dot == std::string::npos ? "" : cr->path.substr(dot + 1);
    format = ext == "csv" ? "csv" : ext == "mat" ? "mat" : "ascii";
  }
  // Keys of another record format are refused, not ignored.
  const std::vector<std::pair<const char*, const char*>> format_keys = {
      {"time_channel", "csv"},    {"separator", "csv"},    {"time_column", "ascii mat"},
      {"time_unit", "ascii mat"}, {"skip_lines", "ascii"}, {"variable", "mat"}};
  for (const auto& fk : format_keys) {
    if (Find(entry, fk.first) && std::string(fk.second).find(format) == std::string::npos) {
      FailAt(entry, fk.first,
             where + "." + fk.first + " applies to " + fk.second + " records, not to this " +
                 format + " record");
    }
  }
  // With missing_samples = "delete", a record's missing samples are read as NaN, and
  // MakeSegment deletes them from the outputs (an input's is an error there).
  const bool allow_missing =
      Find(entry, "missing_samples") != nullptr &&
      Choice<MissingOutputSamples>(
          entry.at("missing_samples"), where + ".missing_samples",
          {{"error", MissingOutputSamples::kError}, {"delete", MissingOutputSamples::kDelete}}) ==
          MissingOutputSamples::kDelete;
  TimeAxisOptions axis;
  if (auto* v = Find(entry, "time_step_tolerance")) {
    axis.relative_step_tolerance =
        Number(*v, where + ".time_step_tolerance", NumberRange::Open(0.0, 0.5));
  }
  if (auto* v = Find(entry, "jump_factor"))
    axis.jump_factor = Number(*v, where + ".jump_factor", NumberRange::Above(1.0));
  const bool split_pieces =
      Find(entry, "split_at_time_jumps")
          ? Bool(entry.at("split_at_time_jumps"), where + ".split_at_time_jumps")
          : false;
  // A regenerated axis is read split (each piece checked on its own) and joined again.
  const bool regenerate =
      Find(entry, "regenerate_time_axis")
          ? Bool(entry.at("regenerate_time_axis"), where + ".regenerate_time_axis")
          : false;
  if (split_pieces && regenerate)
    FailAt(entry, "regenerate_time_axis",
           where +
               ": split_at_time_jumps and regenerate_time_axis exclude each other (one "
               "segment per manoeuvre, or one segment on a regenerated time axis)");
  const bool split = split_pieces || regenerate;

  std::vector<ColumnSpec> columns;
  if (auto* v = Find(entry, "columns")) {
    if (!v->is_table()) Fail(*v, where + ".columns must be a table channel = column");
    for (const auto& kv : v->as_table()) {
      ColumnSpec c;
      c.name = kv.first;
      if (kv.second.is_table()) {
        AllowKeys(kv.second, {"column", "unit"}, where + ".columns." + kv.first);
        if (!Find(kv.second, "column"))
          Fail(kv.second, where + ".columns." + kv.first + " needs column = N");
        c.column = Integer(kv.second.at("column"), where + ".columns." + kv.first + ".column");
        if (auto* u = Find(kv.second, "unit"))
          c.unit = String(*u, where + ".columns." + kv.first + ".unit");
      } else {
        c.column = Integer(kv.second, where + ".columns." + kv.first);
      }
      if (c.column < 1)
        Fail(kv.second, where + ".columns." + kv.first + ": column numbers start at 1");
      columns.push_back(c);
    }
  }
  if (format != "csv" && columns.empty())
    Fail(entry,
         where + ": a " + format + " record needs a columns table (channel = column number)");
  if (format == "csv" && Find(entry, "columns"))
    FailAt(entry, "columns",
           where +
               ": a CSV record names its channels in its header; columns is for ascii and mat "
               "records");

  if (format == "csv") {
    CsvReadOptions o;
    o.time_axis = axis;
    o.allow_missing_values = allow_missing;
    if (auto* v = Find(entry, "time_channel")) o.time_channel = String(*v, where + ".time_channel");
    if (auto* v = Find(entry, "separator")) {
      const std::string s = String(*v, where + ".separator");
      if (s.size() != 1) Fail(*v, where + ".separator must be one character");
      o.separator = s[0];
    }
    // Split while reading, so that the tolerance applies to each piece.
    InRecord(entry, where, [&] {
      if (split) {
        cr->records = ReadCsvSegments(cr->path, o);
      } else {
        cr->records.push_back(ReadCsvRecord(cr->path, o));
      }
    });
  } else if (format == "ascii") {
    AsciiReadOptions o;
    o.time_axis = axis;
    o.allow_missing_values = allow_missing;
    o.columns = columns;
    o.split_at_time_jumps = split;
    if (auto* v = Find(entry, "time_column")) o.time_column = Integer(*v, where + ".time_column");
    if (auto* v = Find(entry, "time_unit")) o.time_unit = String(*v, where + ".time_unit");
    if (auto* v = Find(entry, "skip_lines")) o.skip_lines = Integer(*v, where + ".skip_lines");
    InRecord(entry, where, [&] { cr->records = ReadAsciiSegments(cr->path, o); });
  } else {
    MatReadOptions o;
    o.time_axis = axis;
    o.allow_missing_values = allow_missing;
    o.columns = columns;
    o.split_at_time_jumps = split;
    if (auto* v = Find(entry, "variable")) o.variable = String(*v, where + ".variable");
    if (auto* v = Find(entry, "time_column")) o.time_column = Integer(*v, where + ".time_column");
    if (auto* v = Find(entry, "time_unit")) o.time_unit = String(*v, where + ".time_unit");
    InRecord(entry, where, [&] { cr->records = ReadMatSegments(cr->path, o); });
  }
  if (regenerate && cr->records.size() > 1) {
    const std::string source = cr->records[0].source();
    InRecord(entry, where, [&] {
      cr->records = {JoinOnRegeneratedTimeAxis(cr->records, source.substr(0, source.rfind('#')))};
    });
  }
}

// The optional window of samples (first_sample, num_samples) of an unsplit record.
void CaseReader::SelectSamples(const toml::value& entry, const std::string& where,
                               CaseRecord* cr) const {
  if (Find(entry, "first_sample") || Find(entry, "num_samples")) {
    if (cr->records.size() != 1)
      FailAt(entry, "first_sample", where + ": first_sample/num_samples need an unsplit record");
    const int first = Find(entry, "first_sample")
                          ? Integer(entry.at("first_sample"), where + ".first_sample")
                          : 1;
    const int total = cr->records[0].num_samples();
    // In 64 bits: first_sample and num_samples may each be anything an int holds.
    const std::int64_t count = Find(entry, "num_samples")
                                   ? Integer(entry.at("num_samples"), where + ".num_samples")
                                   : std::int64_t{total} - first + 1;
    const std::int64_t last = std::int64_t{first} - 1 + count;
    std::string why;
    if (first < 1) {
      why = "first_sample must be at least 1";
    } else if (count < 2) {
      why = "at least 2 samples are needed";
    } else if (last > total) {
      why = "the window ends after the record's last sample";
    }
    if (!why.empty()) {
      FailAt(entry, Find(entry, "first_sample") ? "first_sample" : "num_samples",
             where + ": samples " + std::to_string(first) + ".." + std::to_string(last) +
                 " are not within the record's 1.." + std::to_string(total) + " (" + why + ")");
    }
    cr->records[0] = cr->records[0].Slice(first - 1, static_cast<int>(count));
  }
}

// One segment per record piece: the channel map, constants, free initial states and x0
// (given, measured, or from an earlier segment).
void CaseReader::MakeSegments(const toml::value& entry, const std::string& where, CaseRecord* cr,
                              CaseDefinition* def) const {
  const ModelSignature& sig = def->model.model->signature();
  std::vector<std::string> in_channels = def->model.input_channels;
  std::vector<std::string> out_channels = def->model.output_channels;
  if (auto* v = Find(entry, "channels")) {
    if (!v->is_table()) Fail(*v, where + ".channels must be a table model_name = \"channel\"");
    for (const auto& kv : v->as_table()) {
      const std::string ch = String(kv.second, where + ".channels." + kv.first);
      const int i = IndexOf(sig.inputs, kv.first);
      const int o = IndexOf(sig.outputs, kv.first);
      if (i < 0 && o < 0)
        Fail(kv.second, where + ".channels: '" + kv.first +
                            "' is neither an input nor an output of the model");
      if (i >= 0) in_channels[i] = ch;
      if (o >= 0) out_channels[o] = ch;
    }
  }
  Eigen::VectorXd constants = def->model.constants;
  if (auto* v = Find(entry, "constants")) {
    if (!v->is_table()) Fail(*v, where + ".constants must be a table");
    for (const auto& kv : v->as_table()) {
      const int c = IndexOf(sig.constants, kv.first);
      if (c < 0)
        Fail(kv.second, where + ".constants: '" + kv.first + "' is not a constant of the model");
      constants[c] = Number(kv.second, where + ".constants." + kv.first);
    }
  }
  std::vector<bool> free = def->model.initial_state_free;
  if (free.empty()) free.assign(sig.num_states(), false);
  if (auto* v = Find(entry, "estimate_initial_state")) {
    if (v->is_boolean()) {
      free.assign(sig.num_states(), v->as_boolean());
    } else if (v->is_array()) {
      free.assign(sig.num_states(), false);
      for (const toml::value& n : v->as_array()) {
        const int i = IndexOf(sig.states, String(n, where + ".estimate_initial_state"));
        if (i < 0)
          Fail(n, where + ".estimate_initial_state: '" + n.as_string().str + "' is not a state");
        free[i] = true;
      }
    } else {
      Fail(*v, where + ".estimate_initial_state must be true, false or a list of state names");
    }
  }

  const RecordDeletions deletions = ReadDeletions(entry, where, sig, out_channels);
  std::vector<int> window_samples(deletions.windows.size(), 0);
  for (size_t piece = 0; piece < cr->records.size(); ++piece) {
    Record& record = cr->records[piece];
    if (auto* v = Find(entry, "name")) {
      const std::string n = String(*v, where + ".name");
      record.set_source(cr->records.size() > 1 ? n + "#" + std::to_string(piece + 1) : n);
    }
    Eigen::VectorXd x0 = def->model.initial_state;
    auto measured = [&](const Record& from, int state, const toml::value& at) {
      const int o = IndexOf(sig.outputs, sig.states[state]);
      if (o < 0) {
        Fail(at, where + ": initial state '" + sig.states[state] +
                     "' = \"measured\" needs a model output of the same name");
      }
      double x = 0.0;
      InRecord(entry, where, [&] {
        std::string ignored;  // MakeSegment warns of the same channel
        const std::vector<std::string>& units = def->model.output_units;
        x = ChannelInModelUnit(from, out_channels[o],
                               o < static_cast<int>(units.size()) ? units[o] : "",
                               "output '" + sig.outputs[o] + "'", &ignored)[0];
      });
      if (!std::isfinite(x)) {
        Fail(at, where + ": initial state '" + sig.states[state] +
                     "' = \"measured\", but the first sample of channel '" + out_channels[o] +
                     "' is missing (not finite); give its value instead");
      }
      return x;
    };
    if (auto* v = Find(entry, "initial_state")) {
      if (v->is_string()) {
        if (v->as_string().str != "measured")
          Fail(*v, where + ".initial_state must be \"measured\" or a table");
        // Every state measured by an output of the same name; the others keep the
        // model's initial value.
        int found = 0;
        for (int i = 0; i < sig.num_states(); ++i) {
          if (IndexOf(sig.outputs, sig.states[i]) >= 0) {
            x0[i] = measured(record, i, *v);
            ++found;
          }
        }
        if (found == 0)
          Fail(
              *v,
              where + ": initial_state = \"measured\" but no state has an output of the same name");
      } else if (v->is_table()) {
        for (const auto& kv : v->as_table()) {
          const int i = IndexOf(sig.states, kv.first);
          if (i < 0) Fail(kv.second, where + ".initial_state: '" + kv.first + "' is not a state");
          if (kv.second.is_string()) {
            if (kv.second.as_string().str != "measured")
              Fail(kv.second,
                   where + ".initial_state." + kv.first + " must be a number or \"measured\"");
            x0[i] = measured(record, i, kv.second);
          } else {
            x0[i] = Number(kv.second, where + ".initial_state." + kv.first);
          }
        }
      } else {
        Fail(*v, where + ".initial_state must be \"measured\" or a table");
      }
    }
    if (auto* v = Find(entry, "initial_state_from")) {
      const int from = Integer(*v, where + ".initial_state_from");
      if (from < 1 || from > static_cast<int>(def->segments.size())) {
        Fail(*v, where + ".initial_state_from = " + std::to_string(from) +
                     " must name an earlier segment (1.." + std::to_string(def->segments.size()) +
                     ")");
      }
      const Segment& earlier = def->segments[from - 1];
      for (int i = 0; i < sig.num_states(); ++i) {
        const int o = IndexOf(sig.outputs, sig.states[i]);
        if (o < 0)
          Fail(*v, where + ".initial_state_from: state '" + sig.states[i] +
                       "' has no output of the same name");
        if (earlier.output_used.size() != 0 && earlier.output_used(o, 0) == 0.0)
          Fail(*v, where + ".initial_state_from: the first sample of output '" + sig.outputs[o] +
                       "' of segment " + std::to_string(from) + " is deleted");
        x0[i] = earlier.measurements(o, 0);
      }
    }
    InRecord(entry, where, [&] {
      def->segments.push_back(MakeSegment(record, sig, in_channels, out_channels, constants, x0,
                                          free, def->model.input_units, def->model.output_units,
                                          deletions.segment));
    });
    // The user's windows first (their samples are reported as the case file's), then
    // the screening of what is left.
    Segment& segment = def->segments.back();
    std::vector<SampleStretch> windows;
    for (size_t w = 0; w < deletions.windows.size(); ++w) {
      const DeletionWindowKey& key = deletions.windows[w];
      windows.push_back(DeletionWindow(segment, key.output, key.from_s, key.to_s));
      window_samples[w] += windows.back().num_samples;
    }
    ApplyDeletions(windows, out_channels, &segment);
    if (deletions.screen) {
      ApplyDeletions(ScreenSegment(segment, deletions.screening, deletions.limits), out_channels,
                     &segment);
    }
  }
  for (size_t w = 0; w < deletions.windows.size(); ++w) {
    if (window_samples[w] > 0) continue;
    const Eigen::VectorXd& first = cr->records.front().time_s();
    const Eigen::VectorXd& last = cr->records.back().time_s();
    Fail(*deletions.windows[w].at,
         where + ".delete_channels[" + std::to_string(w + 1) +
             "]: no sample of the record lies in " + FormatNumber(deletions.windows[w].from_s) +
             " .. " + FormatNumber(deletions.windows[w].to_s) + " s (its time axis runs from " +
             FormatNumber(first[0]) + " to " + FormatNumber(last[last.size() - 1]) + " s)");
  }
}

// The output of the model that `name` names: a record channel that feeds one of the
// model's outputs (its channel map), or the output's own name.
int CaseReader::OutputOfChannel(const toml::value& at, const std::string& what,
                                const std::string& name, const ModelSignature& sig,
                                const std::vector<std::string>& out_channels) const {
  const int by_channel = IndexOf(out_channels, name);
  if (by_channel >= 0) return by_channel;
  const int by_output = IndexOf(sig.outputs, name);
  if (by_output >= 0) return by_output;
  std::vector<std::string> names = out_channels;
  for (const std::string& o : sig.outputs) {
    if (IndexOf(names, o) < 0) names.push_back(o);
  }
  const std::string near = NearestSpelling(name, names);
  std::string list;
  for (const std::string& n : names) list += (list.empty() ? "" : ", ") + n;
  Fail(at, what + ": '" + name + "' is not a measured output channel of this record" +
               (near.empty() ? " (" : " (did you mean '" + near + "'? ") + "outputs: " + list +
               ")");
}

// missing_samples, delete_channels, screen with its options and saturation_limits.
CaseReader::RecordDeletions CaseReader::ReadDeletions(
    const toml::value& entry, const std::string& where, const ModelSignature& sig,
    const std::vector<std::string>& out_channels) const {
  RecordDeletions d;
  if (auto* v = Find(entry, "missing_samples")) {
    d.segment.missing_output_samples = Choice<MissingOutputSamples>(
        *v, where + ".missing_samples",
        {{"error", MissingOutputSamples::kError}, {"delete", MissingOutputSamples::kDelete}});
  }
  if (auto* v = Find(entry, "delete_channels")) {
    const toml::array& list = Array(*v, where + ".delete_channels");
    for (size_t i = 0; i < list.size(); ++i) {
      const std::string w = where + ".delete_channels[" + std::to_string(i + 1) + "]";
      const toml::value& t = Table(list[i], w);
      AllowKeys(t, {"channel", "from", "to"}, w);
      const toml::value& channel = Require(t, "channel", w);
      DeletionWindowKey key;
      key.at = &t;
      key.output = OutputOfChannel(channel, w + ".channel", String(channel, w + ".channel"), sig,
                                   out_channels);
      key.from_s = -std::numeric_limits<double>::infinity();
      key.to_s = std::numeric_limits<double>::infinity();
      if (auto* f = Find(t, "from")) key.from_s = Number(*f, w + ".from");
      if (auto* f = Find(t, "to")) key.to_s = Number(*f, w + ".to");
      if (key.from_s > key.to_s)
        FailAt(t, "to",
               w + ": from = " + FormatNumber(key.from_s) +
                   " s is after to = " + FormatNumber(key.to_s) + " s (a window runs from <= to)");
      d.windows.push_back(key);
    }
  }
  if (auto* v = Find(entry, "screen")) d.screen = Bool(*v, where + ".screen");
  // The screening's keys apply to screen = true; without it they are refused, not ignored.
  std::vector<std::string> screening_keys = ScreeningKeys();
  screening_keys.push_back("saturation_limits");
  for (const std::string& key : screening_keys) {
    if (!Find(entry, key)) continue;
    if (!d.screen)
      FailAt(entry, key,
             where + "." + key + " applies to screened records; add screen = true to this entry");
    if (key == "saturation_limits") continue;
    FieldReader reader(*this, entry.at(key), key.c_str(), where + "." + key);
    ChannelScreeningOptions::VisitFields(d.screening, reader);
  }
  if (auto* v = Find(entry, "saturation_limits")) {
    const std::string w = where + ".saturation_limits";
    if (!v->is_table()) Fail(*v, w + " must be a table channel = [lower, upper]");
    d.limits.assign(sig.num_outputs(), SaturationLimits{});
    for (const auto& [name, value] : Entries(*v)) {
      const int o = OutputOfChannel(*value, w, name, sig, out_channels);
      const std::vector<double> pair = Numbers(*value, w + "." + name);
      if (pair.size() != 2 || !(pair[0] < pair[1]))
        Fail(*value, w + "." + name + " must be [lower, upper] with lower < upper");
      d.limits[o] = {pair[0], pair[1]};
    }
  }
  return d;
}

}  // namespace mlid::internal
