// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_IO_MAT_READER_H_
#define MLID_IO_MAT_READER_H_

#include <string>
#include <vector>

#include "mlid/io/ascii_reader.h"
#include "mlid/record.h"

namespace mlid {

/// Options for reading columns of a numeric matrix variable from a MATLAB file.
struct MatReadOptions {
  /// Name of the 2-D double matrix variable (samples in rows). Empty: the file must
  /// hold exactly one numeric 2-D variable.
  std::string variable;
  /// 1-based column of time within the matrix.
  int time_column = 1;
  std::string time_unit = "s";
  /// Channels to read (ColumnSpec::column is the 1-based matrix column).
  std::vector<ColumnSpec> columns;
  TimeAxisOptions time_axis;
  bool split_at_time_jumps = false;
  /// Missing samples: with true, NaN in a column other than time is read as NaN (a
  /// missing sample, which MakeSegment deletes from a measured output when its
  /// SegmentOptions ask, and refuses in an input); with false, an error. An infinite
  /// value and a missing time are errors either way.
  bool allow_missing_values = false;
};

/// Reads a MATLAB v4 or v5 file (compressed variables too) with mlid's own reader, or a
/// v7.3 file (HDF5) through matio, opened on first use. Throws InputError naming file,
/// variable and column for a missing variable, a
/// non-numeric or non-2-D variable, a column out of range, NaN samples (unless
/// options.allow_missing_values), infinite samples and time-axis faults, and naming
/// file, variable and byte offset for a damaged file ("f.mat:flight: ... (at byte 312):
/// the file is damaged"); memory is bounded by the bytes the file holds.
///
/// Real double, single and integer matrices are read (converted to double);
/// complex, logical, sparse, char, struct and cell variables are refused. With an
/// empty `variable` the file must hold exactly one numeric 2-D variable with at
/// least two rows (1x1 scalars such as a stored dt are not counted); otherwise the
/// message lists every variable with its size and class. Records are named
/// "<path>:<variable>" (segments "<path>:<variable>#1", ...) and messages give the
/// 1-based matrix row ("row 752: column 1 (time): ...").
std::vector<Record> ReadMatSegments(const std::string& path, const MatReadOptions& options);

/// As ReadMatSegments, but requires a single segment: a time jump is refused
/// whatever options.split_at_time_jumps says.
Record ReadMatRecord(const std::string& path, const MatReadOptions& options);

}  // namespace mlid

#endif  // MLID_IO_MAT_READER_H_
