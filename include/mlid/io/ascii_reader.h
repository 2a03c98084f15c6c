// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_IO_ASCII_READER_H_
#define MLID_IO_ASCII_READER_H_

#include <string>
#include <vector>

#include "mlid/record.h"

namespace mlid {

/// One column of a headerless whitespace-separated file, mapped to a channel.
struct ColumnSpec {
  /// 1-based column number in the file.
  int column = 0;
  /// Channel name in the resulting record.
  std::string name;
  /// Unit of the file's values (see LookupUnit); converted to SI on reading.
  std::string unit;
};

/// Options for a whitespace-separated ASCII record (the reference data format).
struct AsciiReadOptions {
  /// 1-based column of time [unit in time_unit]. Required (>= 1).
  int time_column = 1;
  /// Unit of the time column.
  std::string time_unit = "s";
  /// Channels to read. Columns not listed are ignored; every listed column must exist.
  std::vector<ColumnSpec> columns;
  /// Leading lines to skip (text headers). Lines starting with '#' or '%' are always
  /// skipped as comments.
  int skip_lines = 0;
  /// Tolerances for the time axis.
  TimeAxisOptions time_axis;
  /// When true, a time jump splits the file (ReadAsciiSegments); ReadAsciiRecord
  /// always refuses a jump.
  bool split_at_time_jumps = false;
  /// Missing samples: with true, NaN in a mapped column other than time is read as NaN
  /// (a missing sample, which MakeSegment deletes from a measured output when its
  /// SegmentOptions ask, and refuses in an input); with false, an error. An infinite
  /// value and a missing time are errors either way.
  bool allow_missing_values = false;
};

/// Reads a whitespace-separated numeric file with the given column map. Throws
/// InputError naming file, line and column for rows of different lengths, a column
/// number beyond the row, non-numeric, NaN (unless options.allow_missing_values) or infinite
/// values, and time-axis faults.
///
/// The first data row fixes the number of columns; every later row must have as
/// many. Only mapped columns are parsed (an unmapped column may hold anything).
/// skip_lines counts physical lines from the top; blank lines are skipped anywhere.
/// The time axis is not a channel (map its column again to have it as one).
/// Messages give the 1-based file line and "column 13 ('alpha')" or
/// "column 1 (time)"; a bad column map (column < 1, empty or repeated name,
/// unknown unit, time_unit not a time unit) is refused before the file is read.
Record ReadAsciiRecord(const std::string& path, const AsciiReadOptions& options);

/// As ReadAsciiRecord, but splits at time jumps when options.split_at_time_jumps is
/// set (each piece is one segment); otherwise returns one record.
std::vector<Record> ReadAsciiSegments(const std::string& path, const AsciiReadOptions& options);

}  // namespace mlid

#endif  // MLID_IO_ASCII_READER_H_
