// SPDX-License-Identifier: Apache-2.0
// The case-file reader (include/mlid/case_file.h), one class in five rooms:
//   case_file.cc           [case], [parameters], [[priors]], the whole file's order
//   case_options.cc        [options] and [options.equation_error] (the option table)
//   case_records.cc        [[records]]: the record files, windows and segments
//   case_process_noise.cc  [process_noise], its gusts, and the estimation model
//   case_stabilisation.cc  [stabilisation]: stabilised output error's gain
// Internal: not installed.
#ifndef MLID_SRC_CASE_READER_H_
#define MLID_SRC_CASE_READER_H_

#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include "io/toml_reader.h"
#include "mlid/case_file.h"
#include "mlid/channel_screening.h"
#include "mlid/error.h"
#include "mlid/instruments.h"
#include "mlid/option_fields.h"

namespace mlid::internal {

/// Which estimator (and filter) an [options] key applies to.
enum OptionContext : int {
  kOutputErrorContext = 1,
  kSteadyStateContext = 2,  // filter error, filter = "steady-state" (ml_fem2)
  kExtendedContext = 4,     // filter error, filter = "extended" (EKF)
  kDiscreteContext = 8,     // filter error, filter = "discrete-steady-state"
  kEstimatedRContext = kExtendedContext | kDiscreteContext,
  kFilterErrorContext = kSteadyStateContext | kEstimatedRContext,
  kAnyContext = kOutputErrorContext | kFilterErrorContext,
};

/// "method = "output-error"" or "... or ..." for the contexts in `contexts`.
std::string DescribeContexts(int contexts);

/// What [options] fills: both option sets (a filter-error case also gives the keys it
/// shares with output error to OutputErrorOptions, for its output-error start) and the
/// case's own choices.
struct CaseOptionState {
  int context = kOutputErrorContext;  // of this case: exactly one bit
  const ModelSignature* signature = nullptr;
  OutputErrorOptions output_error;
  FilterErrorOptions filter_error;
  StartMethod start = StartMethod::kGiven;
  bool central_differences = false;
  double central_difference_step = 1e-6;

  bool filter_error_case() const { return (context & kFilterErrorContext) != 0; }
  bool estimates_r() const { return (context & kEstimatedRContext) != 0; }
};

/// One key of [options]: its name, the contexts it applies to, its one-line meaning,
/// and how it is read into the state of the context.
struct CaseOptionRow {
  using Read = void (*)(const TomlReader& reader, const toml::value& value, const std::string& what,
                        CaseOptionState* state);
  const char* key;
  int contexts;
  const char* doc;
  /// How the value is read. Null for a field OutputErrorOptions::VisitFields declares
  /// (`declared`), which is read by its declared type and range into output_error, and
  /// in a filter-error case handed on to the filter's options by `share`. A declared
  /// row with `read` is read by it in a filter-error case instead (its own choices or
  /// range).
  Read read = nullptr;
  void (*share)(CaseOptionState* state) = nullptr;
  bool declared = false;
  /// Declared rows: "string", "integer", "number" or "bool"; the admissible values
  /// ("\"rk4\", \"heun\"", "[1, 1000]", ">= 0", "" for a bool); the default as the
  /// case file writes it ("\"rk4\"", "50", "0.0001", "true").
  std::string type{}, valid{}, default_value{};
  /// A field of FilterErrorOptions::VisitFields (or of its `extended`), read by its
  /// declared type and range into filter_error.
  bool filter_declared = false;
};

/// The keys of [options] in the order they are applied: the filter, the fields of
/// OutputErrorOptions::VisitFields, then the keys read by hand (docs/case-file.md lists
/// the same keys, with the declared rows' types, defaults and ranges;
/// tests/case_options_test.cc checks that).
const std::vector<CaseOptionRow>& CaseOptionTable();
/// The scalar keys of [options.equation_error], from EquationErrorOptions::VisitFields
/// (declared rows; state_outputs is read by hand).
const std::vector<CaseOptionRow>& EquationErrorOptionTable();
/// The declared rows of FilterErrorOptions::VisitFields (or, with `extended`, of
/// ExtendedFilterErrorOptions::VisitFields) with their defaults, for the docs check.
std::vector<CaseOptionRow> FilterOptionRows(bool extended);

/// The visitor that reads the one field whose key is `key` by its declared type and
/// range (of an Options struct's VisitFields, option_fields.h): "options.max_iterations must lie in
/// [0, 10000], got -1" at the value.
class FieldReader {
 public:
  FieldReader(const TomlReader& reader, const toml::value& value, const char* key, std::string what)
      : r_(reader), v_(value), key_(key), what_(std::move(what)) {}
  template <class E>
  void Choice(const OptionName& name, E& value, OptionChoices<E> choices, const char*) {
    if (Is(name)) value = r_.Choice(v_, what_, std::vector<std::pair<const char*, E>>(choices));
  }
  void Integer(const OptionName& name, int& value, int lower, int upper, const char*) {
    if (Is(name)) value = r_.Integer(v_, what_, lower, upper);
  }
  void Number(const OptionName& name, double& value, const OptionRange& range, const char*) {
    if (!Is(name)) return;
    // ±inf only where the range closes on it (divergence_ratio's (1, inf]).
    const bool infinite = (std::isinf(range.upper) && !range.upper_open) ||
                          (std::isinf(range.lower) && !range.lower_open);
    value = r_.Number(v_, what_, infinite);
    if (!range.Contains(value)) {
      const std::string d = range.Describe();
      r_.Fail(v_, what_ + " must " + (d[0] == '(' || d[0] == '[' ? "lie in " : "be ") + d +
                      ", got " + FormatOptionNumber(value));
    }
  }
  void Bool(const OptionName& name, bool& value, const char*) {
    if (Is(name)) value = r_.Bool(v_, what_);
  }
  template <class S>
  void Nested(const char*, S& sub) {
    S::VisitFields(sub, *this);
  }

 private:
  bool Is(const OptionName& name) const { return name.case_file && std::string(name.key) == key_; }
  const TomlReader& r_;
  const toml::value& v_;
  const char* key_;
  std::string what_;
};

class CaseReader : private TomlReader {
 public:
  CaseReader(const std::string& text, const std::string& source, const std::string& base)
      : TomlReader(text, source, base) {}
  /// The model to estimate given as a value (ParseCaseText's overload); `[case] model`
  /// must then be absent.
  CaseReader(const std::string& text, const std::string& source, const std::string& base,
             const ModelDefinition* given_model)
      : TomlReader(text, source, base), given_model_(given_model) {}

  CaseDefinition Read();

  /// The resolved path of `[case] derivative_set`, or "" when the case has none.
  std::string DerivativeSetPath() const;

 private:
  const ModelDefinition* given_model_ = nullptr;  // not owned; outlives Read()

  // case_file.cc
  void ReadCase(const toml::value& c, CaseDefinition* def);
  void ReadDerivativeSet(const toml::value& v, const ModelSignature& sig,
                         CaseDefinition* def) const;
  void ReadParameters(const toml::value& section, const toml::value* priors, CaseDefinition* def);
  std::vector<GaussianPrior> ReadPriors(const toml::value& priors,
                                        const ParameterSet& original) const;
  void CheckSteadyStateRules(const toml::value& root, const CaseDefinition& def,
                             const std::vector<int>& record_of) const;

  // case_options.cc
  void ReadOptions(const toml::value& options, CaseDefinition* def);
  void ApplyOptions(const toml::value& options, CaseOptionState* state) const;
  void ReadEquationErrorOptions(const toml::value& options, CaseDefinition* def) const;

  // case_records.cc
  void ReadRecord(const toml::value& entry, int index, CaseDefinition* def);
  void ReadRecordFile(const toml::value& entry, const std::string& where, CaseRecord* cr) const;
  void SelectSamples(const toml::value& entry, const std::string& where, CaseRecord* cr) const;
  void MakeSegments(const toml::value& entry, const std::string& where, CaseRecord* cr,
                    CaseDefinition* def) const;
  // Failed-channel deletion of a [[records]] entry: missing_samples, delete_channels,
  // screen and its options, against the entry's output channels.
  struct DeletionWindowKey {
    int output = -1;
    double from_s = 0.0;
    double to_s = 0.0;
    const toml::value* at = nullptr;  // the window's table, for messages
  };
  struct RecordDeletions {
    SegmentOptions segment;
    std::vector<DeletionWindowKey> windows;
    bool screen = false;
    ChannelScreeningOptions screening;
    std::vector<SaturationLimits> limits;  // per output, or empty
  };
  RecordDeletions ReadDeletions(const toml::value& entry, const std::string& where,
                                const ModelSignature& sig,
                                const std::vector<std::string>& out_channels) const;
  int OutputOfChannel(const toml::value& at, const std::string& what, const std::string& name,
                      const ModelSignature& sig,
                      const std::vector<std::string>& out_channels) const;
  // Runs `read`, which reads or uses a record; its InputError (naming the record
  // file) is rethrown at the [[records]] entry's `file`, so that the message names
  // the case file and line too.
  template <typename F>
  void InRecord(const toml::value& entry, const std::string& where, F&& read) const {
    try {
      read();
    } catch (const InputError& e) {
      FailAt(entry, "file", where + ": " + e.what());
    }
  }

  // case_stabilisation.cc
  void ReadStabilisation(const toml::value& section, CaseDefinition* def) const;

  // case_process_noise.cc
  void ReadProcessNoise(const toml::value* section, CaseDefinition* def) const;
  void ReadGusts(const toml::value& gusts, CaseDefinition* def);
  Parameter ReadGustValue(const toml::value& v, const std::string& what, const std::string& name,
                          double default_lower, bool positive) const;
  void AssembleEstimationModel(CaseDefinition* def) const;

  // case_records.cc: state deletion, after the records
  void AssembleFrozenStates(CaseDefinition* def) const;

  // case_aircraft.cc
  void ReadAircraft(const toml::value& section, CaseDefinition* def) const;
  void ReadRig(const toml::value& section, CaseDefinition* def) const;
  // The rows `<table>.outputs` names among `outputs` (all of them without the key);
  // `model` names the model in messages ("model", "rig").
  std::vector<int> ReadOutputRows(const toml::value& section,
                                  const std::vector<std::string>& outputs, const std::string& table,
                                  const std::string& model) const;

  // case_instruments.cc
  void ReadInstruments(const toml::value& section, const CaseDefinition& def);
  Parameter ReadInstrumentValue(const toml::value& v, const std::string& what, bool* per_segment,
                                GaussianPrior* prior) const;
  void ReadSensorPosition(const toml::value& table, const std::string& where,
                          const std::string& output, const CaseDefinition& def);
  void CheckSignalUnits(const toml::value& position, const std::string& what,
                        InstrumentTerm::Sensor sensor, const SensorSignals& signals,
                        const CaseDefinition& def) const;
  void AssembleInstruments(CaseDefinition* def) const;

  bool central_differences_ = false;
  double central_difference_step_ = 1e-6;
  // The instrument terms of [instruments], as read, until the segments are known.
  struct PendingInstrument {
    InstrumentTerm term;
    Parameter parameter;
    bool per_segment = false;
    GaussianPrior prior;
    const toml::value* where = nullptr;
  };
  std::vector<PendingInstrument> pending_instruments_;
  // Per segment, the states it freezes ([[records]] freeze_states), and where the first
  // was named.
  std::vector<std::vector<std::string>> frozen_states_;
  const toml::value* freeze_at_ = nullptr;
  // The signal names of [instruments.<output>] position.rates, checked against the
  // estimation model when it is assembled.
  struct PendingSignal {
    const toml::value* where = nullptr;
    std::string name, what;
  };
  std::vector<PendingSignal> pending_signal_names_;
  const toml::value* instruments_table_ = nullptr;
  // The gusts' intensities f_g (their process-noise elements, named when F is built)
  // and the `[process_noise.gusts]` table they came from.
  std::vector<Parameter> gust_intensities_;
  const toml::value* gusts_table_ = nullptr;
};

}  // namespace mlid::internal

#endif  // MLID_SRC_CASE_READER_H_
