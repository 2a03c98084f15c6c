// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_RESULT_JSON_H_
#define MLID_RESULT_JSON_H_

#include <Eigen/Core>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/equation_error.h"
#include "mlid/estimation.h"
#include "mlid/filter_error.h"
#include "mlid/output_error.h"
#include "mlid/segment.h"

namespace mlid {

/// Where a result came from: enough to reproduce it (docs/result-json.md).
struct Provenance {
  /// The mlid version (MLID_VERSION_STRING) is filled in by the writer.
  /// The command line that produced the result.
  std::string command;
  /// Case and model files.
  std::string case_file;
  std::string model_file;
  /// Every input file with its SHA-256 (hex), in the order read.
  std::vector<std::pair<std::string, std::string>> input_files;
  /// UTC time of the run, ISO 8601.
  std::string timestamp_utc;
  /// How the model's Jacobians were obtained (Model::jacobian_method, as text).
  std::string jacobian_method;
  /// The case's derivative-set mapping (CaseDefinition::derivative_set) and its file,
  /// written as the result's "derivative_set" object (docs/result-json.md) so that
  /// aircraft::LoadEstimateResult loads the result without a mapping file. The writer
  /// records what it is given and reads no case file: the caller passes the mapping it
  /// loaded with the case (CaseDefinition::derivative_set, derivative_set_path). The
  /// object also names the mapping file ("file") and its SHA-256 ("sha256") when the
  /// path is known.
  std::optional<aircraft::DerivativeSetMapping> derivative_set;
  std::string derivative_set_path;
  /// Where the estimator's start values came from, written as the result's "start"
  /// object: "given" (the case's values) or "equation-error" (the case file's
  /// `[options] start`, StartFromEquationError). With "equation-error", the regression's
  /// summary: whether it formed an estimate, its message, equations with their residual
  /// RMS, the undetermined parameters, and per free parameter the given value, the start
  /// it produced and its standard error. The parameters' "start_value" is that start.
  std::string start_method = "given";
  std::optional<EquationErrorSummary> equation_error;
};

/// The current UTC time as "2026-12-12T08:30:00Z".
std::string UtcTimestamp();

/// Serialises an estimation summary, its options and provenance as JSON (schema
/// "mlid-result/1", docs/result-json.md): converged, termination, iterations, the
/// iteration log, parameters as a list of {name, value, std_dev, corrected_std_dev,
/// start_value, free, at_bound, unidentifiable, ...} (std_dev null where not
/// reported), initial states, the correlation matrix with its labels, R, fit figures,
/// dropped directions, warnings, "derivative_set" (the case's mapping, see
/// Provenance::derivative_set), "start" (Provenance::start_method) and provenance. Numbers are
/// written with 17 significant digits so that values round-trip.
std::string SummaryToJson(const EstimationSummary& summary, const OutputErrorOptions& options,
                          const Provenance& provenance);

/// The same for a filter-error summary (EstimateFilterError), whose `parameters` end
/// with the nx process-noise elements f_ii of `states` (in the model's state order):
/// "parameters" then lists the model parameters only, "process_noise" the f_ii as
/// {state, name, value, std_dev, ...} [state unit / √s], "noise_covariance" is the
/// innovation covariance R, and "options" the filter-error options. With the filters
/// that estimate R (Filter::kExtended, kDiscreteSteadyState) the summary's parameters
/// end with ny entries ln σ_i of R = diag(σ²) after the F elements, written as
/// "measurement_noise" {output, name, value (ln σ_i), std_dev, ...}, and
/// "noise_covariance" is R itself. `process_noise_elements` is the number of F elements
/// in the summary: nx (−1, the default: a diagonal F) or nx (nx + 1) / 2 for a full F
/// (ProcessNoiseMatrix), whose off-diagonal entries carry "column" besides "state" (the
/// row's state).
std::string SummaryToJson(const EstimationSummary& summary, const FilterErrorOptions& options,
                          const std::vector<std::string>& states, const Provenance& provenance,
                          int process_noise_elements = -1);

/// Writes SummaryToJson to a file; throws InputError when it cannot be written.
void WriteResultJson(const std::string& path, const EstimationSummary& summary,
                     const OutputErrorOptions& options, const Provenance& provenance);
void WriteResultJson(const std::string& path, const EstimationSummary& summary,
                     const FilterErrorOptions& options, const std::vector<std::string>& states,
                     const Provenance& provenance, int process_noise_elements = -1);

/// Parameter values of a result file: (name, value) pairs in file order (model
/// parameters only; a filter-error result's f_ii are in ResultFile::process_noise).
/// Throws InputError naming the file for malformed JSON or a missing "parameters" list.
std::vector<std::pair<std::string, double>> ReadResultParameters(const std::string& path);

/// What `mlid smooth` needs of a result file.
struct ResultFile {
  /// The file's "method" (ToString(EstimationKind)); nullopt when the file has none.
  std::optional<EstimationKind> method;
  /// A filter-error result's options' "filter" ("steady-state", "extended",
  /// "discrete-steady-state"); nullopt when the file has none.
  std::optional<FilterErrorOptions::Filter> filter;
  /// Model parameters (name, value), in file order.
  std::vector<std::pair<std::string, double>> parameters;
  /// Process-noise elements (state name, f_ii) [state unit / √s]; empty for an
  /// output-error result.
  std::vector<std::pair<std::string, double>> process_noise;
  /// Off-diagonal elements of a full F: (row state, column state, f_ij).
  struct ProcessNoiseElement {
    std::string row, column;
    double value = 0.0;
  };
  std::vector<ProcessNoiseElement> process_noise_off_diagonal;
  /// Output names and the noise covariance R in their order (ny × ny, SI): the
  /// measurement-noise covariance of an output-error or extended filter-error result,
  /// the innovation covariance of a steady-state filter-error one. Empty when the file
  /// has none.
  std::vector<std::string> outputs;
  Eigen::MatrixXd noise_covariance;
  /// Initial states as (segment name, state name, value), fixed ones too.
  struct InitialState {
    std::string segment, state;
    double value = 0.0;
  };
  std::vector<InitialState> initial_states;
  /// An extended filter-error result's P_0 (options.initial_covariance, nx × nx);
  /// empty when not given (P_0 = 0).
  Eigen::MatrixXd initial_covariance;
};

/// Reads a result file (schema "mlid-result/1"). Throws InputError naming the file for
/// malformed JSON, a missing "parameters" list, a malformed entry, and a "method" or
/// options.filter other than those mlid writes.
ResultFile ReadResultFile(const std::string& path);

/// Throws InputError naming `path` and why when a file cannot be written there (the
/// folder is missing or not writable, or the path is a folder); `what` names the file
/// ("result file"). The CLI checks its outputs with it before a run, and the writers
/// above write whole files through a temporary beside the target.
void CheckWritableOutput(const std::string& path, const std::string& what);

/// Writes measured and modelled time histories of every segment as one CSV file:
/// columns "segment" (1-based index), "time [s]", then for each output
/// "<name> measured", "<name> model", "<name> residual" (SI units; the model's outputs
/// carry no unit names). 17 significant digits. For a filter-error summary the model
/// columns are the filter's predicted outputs h(x̃_k) and are named
/// "<name> predicted" and "<name> innovation" (ν_k = z_k − h(x̃_k)).
void WriteTimeHistoriesCsv(const std::string& path, const EstimationSummary& summary,
                           const std::vector<Segment>& segments);

}  // namespace mlid

#endif  // MLID_RESULT_JSON_H_
