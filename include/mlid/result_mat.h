// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_RESULT_MAT_H_
#define MLID_RESULT_MAT_H_

#include <string>
#include <vector>

#include "mlid/estimation.h"
#include "mlid/segment.h"

namespace mlid {

/// Writes an estimate (or a prediction) and its time histories as a MATLAB v5 .mat file
/// (uncompressed, by mlid's own writer), for MATLAB and Octave users: `r = load('result.mat')`.
/// The variables (docs/python.md, "The .mat result"), all top-level and named as in the
/// result JSON where it has the same quantity:
///
/// - `method`, `termination` (char), `converged` (logical), `iterations`, `initial_cost`,
///   `final_cost` (double scalars);
/// - `parameter_names`, `parameter_units` (n×1 cell of char), `parameter_values`,
///   `parameter_start_values`, `parameter_cramer_rao_sigma`, `parameter_corrected_sigma`
///   (n×1 double, σ NaN for a held parameter), `parameter_free`, `parameter_instrument`
///   (n×1 logical): every model parameter in model order, values in the model's units;
/// - `initial_state_segments`, `initial_state_names`, `initial_state_values`,
///   `initial_state_cramer_rao_sigma`, `initial_state_corrected_sigma`, `initial_state_free`:
///   the same for x0 of every segment;
/// - `free_labels` (m×1 cell: the rows of the matrices below), `covariance` (m×m, the
///   Cramér-Rao bound M⁻¹), `corrected_covariance` (m×m, coloured-residual correction; 0×0
///   when not computed), `correlation` (m×m), `information` (m×m, M);
/// - `output_names`, `output_units` (ny×1 cell), `R` (ny×ny, the noise covariance of the
///   summary: the measurement noise of output error, the innovation covariance of the
///   steady-state filter);
/// - `segment_names` (S×1 cell), `time_history_columns` (1×(1+2·ny) cell: "time [s]", then
///   "<output> measured", then "<output> model" — "predicted" for filter error), and for
///   segment s = 1…S a matrix `time_histories_<s>` (N_s × (1+2·ny)): time in s, the
///   measured outputs, the model outputs (a filter's one-step predictions), in the units of
///   the result JSON's time histories.
///
/// Throws InputError naming `path` when the file cannot be created or written.
void WriteResultMat(const std::string& path, const EstimationSummary& summary,
                    const std::vector<Segment>& segments);

}  // namespace mlid

#endif  // MLID_RESULT_MAT_H_
