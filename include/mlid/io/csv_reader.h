// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_IO_CSV_READER_H_
#define MLID_IO_CSV_READER_H_

#include <string>
#include <vector>

#include "mlid/record.h"

namespace mlid {

/// Options for reading a CSV flight record.
struct CsvReadOptions {
  /// Name of the time channel in the header (matched without its unit; when no
  /// field matches exactly, a unique match ignoring case is taken, so JSBSim's
  /// "Time" is found). Its unit must be a time unit (s, sec, ms); none means s.
  /// The time channel becomes the record's time axis, not a channel.
  std::string time_channel = "time";
  /// Field separator; ',' by default. ';' and '\t' are also common.
  char separator = ',';
  /// Tolerances for the time axis.
  TimeAxisOptions time_axis;
  /// Missing samples: with true, an empty field or NaN in a channel other than time is
  /// read as NaN (a missing sample, which MakeSegment deletes from a measured output
  /// when its SegmentOptions ask, and refuses in an input); with false, an error. An
  /// infinite value and a missing time are errors either way.
  bool allow_missing_values = false;
};

/// Reads a CSV record: optional leading "# key: value" metadata lines, one header
/// line of channel names with units ("alpha [deg]", "q (deg/s)", "alpha-rad"),
/// then numeric rows. Every value is converted to SI once, here.
///
/// Throws InputError naming file, line and channel for: a missing time channel,
/// an unknown unit, a row with a different number of fields, an empty or
/// non-numeric field, NaN (unless options.allow_missing_values) or infinite samples,
/// non-increasing time, or a step
/// outside the time-axis tolerance. Nothing is silently dropped.
///
/// Metadata lines split at the first ':' (key and value trimmed); other '#' lines,
/// and '#' lines after the header, are comments. Blank lines are skipped; CRLF line
/// ends are accepted; header fields may be in double quotes; fields are trimmed.
/// Lines in messages are 1-based file lines, comments and blank lines counted.
///
/// A time jump (a step longer than time_axis.jump_factor times the median step) is
/// refused here; ReadCsvSegments splits the file there instead.
Record ReadCsvRecord(const std::string& path, const CsvReadOptions& options = {});

/// As ReadCsvRecord, but a file that joins several manoeuvres is split at its time
/// jumps into one record per segment (see SplitAtTimeJumps); each segment must then
/// be uniform within the tolerance. A file without jumps gives one record.
std::vector<Record> ReadCsvSegments(const std::string& path, const CsvReadOptions& options = {});

}  // namespace mlid

#endif  // MLID_IO_CSV_READER_H_
