// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_SMOOTHING_H_
#define MLID_SMOOTHING_H_

#include <map>
#include <string>
#include <vector>

#include "mlid/case_file.h"
#include "mlid/extended_kalman.h"
#include "mlid/record.h"

namespace mlid {

/// One segment smoothed by SmoothCase.
struct SmoothedSegment {
  /// The segment's name (its record file, or the case's name for it).
  std::string segment;
  /// The extended Kalman filter and RTS smoother's run: status, message, BriefReport().
  ExtendedKalmanResult filter;
  /// When filter.ok() and smoothed: the recorded inputs, the outputs h(x(k|N)) at the
  /// smoothed states, the smoothed states x(k|N) as channels "state:<name>" and their
  /// standard deviations √P(k|N)_ii as "state_sigma:<name>", on the segment's time axis, in
  /// SI units (a state takes the unit of the record channel of the output of its name).
  /// Empty when the smoother failed on this segment.
  Record record;
  /// The units to write `record` in (LabelRecordUnits: the model's declared units).
  std::map<std::string, std::string> units;
};

/// What `mlid smooth CASE --parameters RESULT` computes (docs/cli.md, `mlid smooth`): the
/// states of every segment of the case reconstructed by the extended Kalman filter and RTS
/// smoother (extended_kalman.h) at the parameters, process noise F, measurement noise and
/// initial states of a filter-error result file. θ, F and x0 are taken by name; the
/// measurement-noise covariance is the result's R for filter = "extended" and, for the
/// steady-state filters (whose R is the innovation covariance), the diagonal of
/// (I − C K) R from the library's steady-state filter at the result's point (Jategaonkar
/// 2015, ch. 5). `case_definition` is taken by value: the result's values are set in the copy.
///
/// Throws InputError naming `result_path` when the result has no process noise (not a
/// filter-error result), names a parameter or state the model lacks, lacks the noise of a
/// state, has outputs or a noise covariance that do not match the model, or when the
/// steady-state filter fails at its point. A segment on which the smoother fails is
/// reported in its SmoothedSegment (filter.status, empty record), not thrown.
std::vector<SmoothedSegment> SmoothCase(CaseDefinition case_definition,
                                        const std::string& result_path);

}  // namespace mlid

#endif  // MLID_SMOOTHING_H_
