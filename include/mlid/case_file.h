// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_CASE_FILE_H_
#define MLID_CASE_FILE_H_

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/equation_error.h"
#include "mlid/filter_error.h"
#include "mlid/model.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "mlid/parameters.h"
#include "mlid/process_noise_shaping.h"
#include "mlid/record.h"
#include "mlid/result_json.h"
#include "mlid/segment.h"

namespace mlid {

/// One record named by a case file, as read.
struct CaseRecord {
  /// The file as written in the case file, and resolved to a path.
  std::string file;
  std::string path;
  /// The records read (several when the file is split at time jumps).
  std::vector<Record> records;
};

/// The estimation method a case file asks for (`[case] method`).
enum class EstimationMethod {
  /// Output error (output_error.h): no process noise; the default.
  kOutputError,
  /// Filter error (filter_error.h): process noise F w on the states, a Kalman filter
  /// in the likelihood (Jategaonkar 2015, ch. 5).
  kFilterError,
};

/// "output-error" or "filter-error", as written in a case file.
const char* ToString(EstimationMethod method);

/// Where the estimator's start values come from (`[options] start`).
enum class StartMethod {
  /// The values of the model file with the case's `[parameters]` overrides; the default.
  kGiven,
  /// The equation-error regression from those values (StartFromEquationError,
  /// equation_error.h), run before the estimator with `[options.equation_error]`.
  kEquationError,
};

/// "given" or "equation-error", as written in a case file.
const char* ToString(StartMethod start);

/// Everything an estimation case file defines (format: docs/case-file.md): the model
/// (a text model file), parameter overrides and priors, the records with their
/// channel mapping, each segment's initial state and constants, the method, the
/// process noise (filter error), and the estimator options.
struct CaseDefinition {
  /// The case file and its `name`.
  std::string path;
  std::string name;
  /// `[case] method`.
  EstimationMethod method = EstimationMethod::kOutputError;
  /// The compiled text model with the case's parameter overrides applied.
  ModelDefinition model;
  /// The model the estimator uses: `model.model`, or its central-difference wrapper
  /// when the case asks for `jacobians = "central-difference"`; with `gusts`, that model
  /// wrapped in a ShapedProcessNoiseModel (states x then the gust states, parameters θ
  /// then the break frequencies "omega_<gust>").
  std::shared_ptr<const Model> estimation_model;
  /// Parameters (model's, with overrides and priors from the case), followed by one
  /// break frequency ω_g [rad/s] per gust, in `gusts` order.
  ParameterSet parameters;
  /// `[process_noise.gusts.<name>]` (method kFilterError only): the first-order
  /// shaping filters ẋ_g = −ω_g x_g + f_g w of coloured process noise
  /// (process_noise_shaping.h), in the order of the case file. Empty without gusts.
  std::vector<GustChannel> gusts;
  /// One segment per record (or per piece of a split record), in case-file order. With
  /// gusts, each initial state ends with one 0 per gust (held: initial_state_free false).
  std::vector<Segment> segments;
  /// The records as read, per [[records]] entry.
  std::vector<CaseRecord> records;
  /// Output-error options (method kOutputError; with kFilterError only the keys the
  /// methods share are read into it, and it is not used for estimation). The
  /// `[stabilisation]` section gives its stabilisation_gain (nx × ny, the elements not
  /// written 0; method kOutputError only).
  OutputErrorOptions options;
  /// `[options] start` and `[options.equation_error]` (both methods): the start-up
  /// step the CLI runs before the estimator. EquationErrorOptions::state_outputs has
  /// one entry per state of `estimation_model` when given ("" for a gust state).
  StartMethod start = StartMethod::kGiven;
  EquationErrorOptions equation_error_options;
  /// Filter-error options (method kFilterError; defaults otherwise). `[options]`
  /// `filter` chooses FilterErrorOptions::filter; with Filter::kExtended the optimiser
  /// keys (max_iterations, tolerances, ...) go to `extended.optimizer` and the EKF's own
  /// keys to `extended`, with kSteadyState to the fields of ml_fem2's filter. Keys of the
  /// other method or filter are refused. Callbacks are left empty.
  FilterErrorOptions filter_error_options;
  /// The diagonal of the process-noise matrix F = diag(f_11 ... f_nn) with one entry
  /// per state of `estimation_model`, in its state order [state unit / √s] (method
  /// kFilterError; empty otherwise): the model's states, then the gust states, whose
  /// f_g is the gust's `intensity`. Named "f11", "f22", ... ("f10_10" from the tenth
  /// state on, counting the gust states); states not listed in `[process_noise]` have
  /// f_ii = 0, fixed.
  ParameterSet process_noise;
  /// Path of the model file (with `[aircraft]` the flight file, with `[rig]` the rig's
  /// derivative-set file).
  std::string model_path;
  /// `[case] derivative_set`: the mapping file (docs/derivative-set.md § 3) that says
  /// which parameter is which derivative and under which conventions the model is
  /// written; empty path and no value when the case has none. Loaded at case-load time;
  /// the result JSON carries it as its "derivative_set" object (result_json.h), so that
  /// aircraft::LoadEstimateResult needs no mapping file.
  std::string derivative_set_path;
  std::optional<aircraft::DerivativeSetMapping> derivative_set;
};

/// Reads a case file and everything it names (model, records). Relative paths are
/// relative to the case file; "${NAME}" in a path is replaced by the environment
/// variable NAME (an unset variable is an error). Throws InputError naming the file,
/// line and key for unknown keys, wrong types, out-of-range options, unknown channel,
/// parameter or state names (`[process_noise]`), a negative f_ii, an unknown method, a
/// key of another method or filter, priors or free initial states with the steady-state
/// filter, a gust with an unknown target, a name that collides with a state, input or
/// parameter, a negative intensity or a break frequency (or its lower bound) that is not
/// positive, gusts with method "output-error", a `[stabilisation]` gain with method
/// "filter-error" or naming a state or output the model lacks, an unknown `[options] start` or
/// `[options.equation_error]` key or value, a `derivative_set` mapping file that fails to load (its
/// file:line message follows the case file's), has no conventions or maps a parameter the model
/// lacks, and every error of the record readers and the model compiler.
CaseDefinition LoadCaseFile(const std::string& path);

/// The resolved path of a case file's `[case] derivative_set` ("" when it has none),
/// reading only the case file itself (not the model, records or mapping). Throws
/// InputError when the file cannot be read or is not valid TOML.
std::string CaseDerivativeSetPath(const std::string& path);

/// As LoadCaseFile, from text; relative paths are resolved against `base_directory`.
CaseDefinition ParseCaseText(const std::string& text, const std::string& source_name,
                             const std::string& base_directory);

/// As ParseCaseText, with the model to estimate given as a value (a model defined in text,
/// ParseModelText) instead of a `[case] model` file: the case text names no model file
/// and has no `[aircraft]` or `[rig]` table (InputError at the key otherwise), and may leave out
/// `[case]` (name and method) altogether. CaseDefinition::model_path
/// is then `model.source` (the name ParseModelText was given), which names no file.
CaseDefinition ParseCaseText(const std::string& text, const std::string& source_name,
                             const std::string& base_directory, const ModelDefinition& model);

/// The provenance of a result of case `c` (result_json.h): `command`, the case and model
/// files, every input file (case, model, records) with its SHA-256 in the order read, each
/// distinct file hashed once however many records name it, the UTC time, the model's
/// Jacobian method and the case's derivative-set mapping as loaded with the case. Throws
/// InputError naming a file that can no longer be read.
Provenance CaseProvenance(const CaseDefinition& c, const std::string& command);

}  // namespace mlid

#endif  // MLID_CASE_FILE_H_
