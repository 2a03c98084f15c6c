// SPDX-License-Identifier: Apache-2.0
#include "mlid/io/ascii_reader.h"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string_view>
#include <utility>

#include "io/text_input.h"
#include "mlid/error.h"
#include "mlid/units.h"

namespace mlid {
namespace {

using internal::ParseNumber;
using internal::ReadWholeFile;

constexpr const char* kMissingHint =
    " (a missing sample? allow_missing_values, or missing_samples = \"delete\" in a case "
    "file's [[records]], reads it as one)";

bool IsBlank(char c) { return c == ' ' || c == '\t' || c == '\v' || c == '\f'; }

// Parses a whole whitespace-free token as a finite double; on failure says why.

void SplitWhitespace(std::string_view line, std::vector<std::string_view>* fields) {
  fields->clear();
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && IsBlank(line[i])) ++i;
    if (i == line.size()) break;
    const size_t start = i;
    while (i < line.size() && !IsBlank(line[i])) ++i;
    fields->push_back(line.substr(start, i - start));
  }
}

// For a fault on the first data row: a hint when the row is one field that holds a
// ';' or ',' (a file with another separator), or looks like a text header.
std::string HeaderHint(const std::vector<std::string_view>& fields) {
  if (fields.size() == 1) {
    if (const char other = internal::FindSeparator(fields[0], ";,")) {
      return " (the row is one column when split at blanks and tabs, but it holds " +
             internal::SeparatorName(other) +
             ": a file separated by it is read as a CSV record, format = \"csv\" with "
             "separator = \"" +
             std::string(1, other) + "\" and a header line)";
    }
  }
  double value = 0.0;
  std::string why;
  if (ParseNumber(fields[0], &value, &why)) return "";
  return " (is this a text header line? skip it with AsciiReadOptions::skip_lines)";
}

struct MappedColumn {
  int column = 0;  // 1-based
  std::string name;
  std::string unit;
  UnitConversion conversion;
  bool is_time = false;
};

// "column 13 ('alpha')", or "column 1 (time)" for the time axis.
std::string Label(const MappedColumn& c) {
  if (c.is_time) return "column " + std::to_string(c.column) + " (time)";
  return "column " + std::to_string(c.column) + " ('" + c.name + "')";
}

struct ParsedAscii {
  Record record;
  SampleOrigin origin;
};

// Reads and converts the mapped columns; the time axis is checked by the caller.
ParsedAscii ParseAscii(const std::string& path, const AsciiReadOptions& options) {
  // The column map first: it is the caller's, so its faults are named as options.
  if (options.time_column < 1) {
    throw InputError(Located(path, 0,
                             "AsciiReadOptions::time_column is " +
                                 std::to_string(options.time_column) +
                                 ", expected a 1-based column number"));
  }
  if (options.skip_lines < 0) {
    throw InputError(Located(path, 0, "AsciiReadOptions::skip_lines is negative"));
  }
  MappedColumn time;
  time.column = options.time_column;
  time.name = "time";
  time.is_time = true;
  time.unit = options.time_unit;
  time.conversion = UnitOrThrow(options.time_unit, Located(path, 0, Label(time)));
  if (time.conversion.si_unit != "s") {
    throw InputError(Located(path, 0,
                             Label(time) +
                                 ": AsciiReadOptions::time_unit must be a time unit "
                                 "(s, sec, ms), found '" +
                                 options.time_unit + "'"));
  }
  std::vector<MappedColumn> columns;
  for (const ColumnSpec& spec : options.columns) {
    MappedColumn c;
    c.column = spec.column;
    c.name = spec.name;
    c.unit = spec.unit;
    if (c.column < 1) {
      throw InputError(Located(path, 0,
                               "column map: channel '" + c.name + "' has column " +
                                   std::to_string(c.column) +
                                   ", expected a 1-based column number"));
    }
    if (c.name.empty()) {
      throw InputError(Located(
          path, 0, "column map: column " + std::to_string(c.column) + " has no channel name"));
    }
    for (const MappedColumn& other : columns) {
      if (other.name == c.name) {
        throw InputError(Located(path, 0,
                                 "column map: channel '" + c.name + "' is given twice (columns " +
                                     std::to_string(other.column) + " and " +
                                     std::to_string(c.column) + ")"));
      }
    }
    c.conversion = UnitOrThrow(c.unit, Located(path, 0, Label(c)));
    columns.push_back(std::move(c));
  }
  int max_column = time.column;
  for (const MappedColumn& c : columns) max_column = std::max(max_column, c.column);

  const std::string text = ReadWholeFile(path);
  ParsedAscii out;
  out.record.set_source(path);
  const int width = static_cast<int>(columns.size()) + 1;  // time first
  std::vector<double> samples;                             // row-major, `width` per row
  samples.reserve((std::count(text.begin(), text.end(), '\n') + 1) * width);
  std::vector<std::string_view> fields;
  int num_fields = -1;
  int first_data_line = 0;

  int line_no = 0;
  size_t pos = 0;
  while (pos < text.size()) {
    size_t eol = text.find('\n', pos);
    if (eol == std::string::npos) eol = text.size();
    std::string_view line(text.data() + pos, eol - pos);
    pos = eol + 1;
    ++line_no;
    if (line_no <= options.skip_lines) continue;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    SplitWhitespace(line, &fields);
    if (fields.empty()) continue;
    if (fields[0].front() == '#' || fields[0].front() == '%') continue;

    const int n = static_cast<int>(fields.size());
    if (num_fields < 0) {
      num_fields = n;
      first_data_line = line_no;
      const MappedColumn* beyond = time.column > n ? &time : nullptr;
      for (const MappedColumn& c : columns) {
        if (beyond == nullptr && c.column > n) beyond = &c;
      }
      if (beyond != nullptr) {
        throw InputError(Located(path, line_no,
                                 Label(*beyond) + " does not exist: the row has only " +
                                     std::to_string(n) + " columns" + HeaderHint(fields)));
      }
    } else if (n != num_fields) {
      std::string detail;
      if (n < num_fields) {
        detail = "column " + std::to_string(n + 1) + " is missing";
        for (const MappedColumn& c : columns) {
          if (c.column == n + 1) detail += " (channel '" + c.name + "')";
        }
        if (time.column == n + 1) detail += " (time)";
      } else {
        detail = "column " + std::to_string(num_fields + 1) + " is extra";
      }
      throw InputError(Located(path, line_no,
                               "row has " + std::to_string(n) + " columns but line " +
                                   std::to_string(first_data_line) + " (the first data row) has " +
                                   std::to_string(num_fields) + ": " + detail));
    }
    for (int i = 0; i < width; ++i) {
      const MappedColumn& c = i == 0 ? time : columns[i - 1];
      double value = 0.0;
      std::string why;
      if (!ParseNumber(fields[c.column - 1], &value, &why)) {
        if (std::isnan(value) && i > 0 && options.allow_missing_values) {
          samples.push_back(value);
          continue;
        }
        if (std::isnan(value) && i > 0) why += kMissingHint;
        const bool first_row = out.origin.lines.empty();
        throw InputError(
            Located(path, line_no, Label(c) + ": " + why + (first_row ? HeaderHint(fields) : "")));
      }
      samples.push_back(c.conversion.ToSi(value));
    }
    out.origin.lines.push_back(line_no);
  }
  if (out.origin.lines.empty()) {
    throw InputError(Located(path, 0,
                             "no data rows (after " + std::to_string(options.skip_lines) +
                                 " skipped lines, comments and blank lines)"));
  }

  const int rows = static_cast<int>(out.origin.lines.size());
  const Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>
      table(samples.data(), rows, width);
  out.record.set_time_s(table.col(0));
  for (int i = 1; i < width; ++i) {
    const MappedColumn& c = columns[i - 1];
    Channel ch;
    ch.name = c.name;
    ch.source_unit = c.unit;
    ch.si_unit = c.conversion.si_unit;
    ch.values = table.col(i);
    out.record.AddChannel(std::move(ch));
  }
  out.origin.time_label = Label(time);
  return out;
}

}  // namespace

Record ReadAsciiRecord(const std::string& path, const AsciiReadOptions& options) {
  ParsedAscii parsed = ParseAscii(path, options);
  CheckTimeAxis(parsed.record, options.time_axis, parsed.origin);
  return std::move(parsed.record);
}

std::vector<Record> ReadAsciiSegments(const std::string& path, const AsciiReadOptions& options) {
  ParsedAscii parsed = ParseAscii(path, options);
  if (!options.split_at_time_jumps) {
    CheckTimeAxis(parsed.record, options.time_axis, parsed.origin);
    return {std::move(parsed.record)};
  }
  return SplitAtTimeJumps(parsed.record, options.time_axis, parsed.origin);
}

}  // namespace mlid
