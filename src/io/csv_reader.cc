// SPDX-License-Identifier: Apache-2.0
#include "mlid/io/csv_reader.h"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>
#include <string_view>
#include <utility>

#include "io/text_input.h"
#include "mlid/error.h"
#include "mlid/units.h"

namespace mlid {
namespace {

using internal::ReadWholeFile;

std::string_view Trim(std::string_view s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.front()))) s.remove_prefix(1);
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.remove_suffix(1);
  return s;
}

constexpr const char* kMissingHint =
    " (a missing sample? allow_missing_values, or missing_samples = \"delete\" in a case "
    "file's [[records]], reads it as one)";

// Parses a whole field as a finite double; on failure returns why, for the message.
bool ParseField(std::string_view field, double* value, std::string* why) {
  const std::string_view s = Trim(field);
  if (s.empty()) {
    *why = "the field is empty, expected a number";
    return false;
  }
  return internal::ParseNumber(s, value, why);
}

void SplitFields(std::string_view line, char separator, std::vector<std::string_view>* fields) {
  fields->clear();
  size_t start = 0;
  while (true) {
    const size_t end = line.find(separator, start);
    if (end == std::string_view::npos) {
      fields->push_back(line.substr(start));
      return;
    }
    fields->push_back(line.substr(start, end - start));
    start = end + 1;
  }
}

std::string_view Unquote(std::string_view s) {
  s = Trim(s);
  if (s.size() >= 2 && s.front() == '"' && s.back() == '"') s = s.substr(1, s.size() - 2);
  return s;
}

bool EqualsIgnoringCase(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i) {
    if (std::tolower(static_cast<unsigned char>(a[i])) !=
        std::tolower(static_cast<unsigned char>(b[i]))) {
      return false;
    }
  }
  return true;
}

// A separator other than the one in use that `line` holds, or '\0'.
char ForeignSeparator(std::string_view line, char separator) {
  std::string candidates = ";\t,";
  candidates.erase(std::remove(candidates.begin(), candidates.end(), separator), candidates.end());
  return internal::FindSeparator(line, candidates);
}

// "the header is one field when split at ',', but it holds ';': for a ';'-separated
// file set separator = ";" ..."
std::string SeparatorMessage(const std::string& what, char other, const CsvReadOptions& options) {
  const std::string written = other == '\t' ? "\"\\t\"" : "\"" + std::string(1, other) + "\"";
  return what + " is one field when split at " + internal::SeparatorName(options.separator) +
         ", but it holds " + internal::SeparatorName(other) + ": for a file separated by " +
         internal::SeparatorName(other) + " set separator = " + written +
         " in the case file's [[records]] entry (CsvReadOptions::separator)";
}

struct HeaderChannel {
  std::string name;
  std::string unit;
  UnitConversion conversion;
};

struct ParsedCsv {
  Record record;
  SampleOrigin origin;
};

// Reads and converts the whole file; the time axis is checked by the caller.
ParsedCsv ParseCsv(const std::string& path, const CsvReadOptions& options) {
  if (options.separator == '\n' || options.separator == '\r' || options.separator == '#' ||
      options.separator == '\0') {
    throw InputError(
        Located(path, 0, "CsvReadOptions::separator must not be a line break, '#' or NUL"));
  }
  const std::string text = ReadWholeFile(path);
  ParsedCsv out;
  out.record.set_source(path);

  std::vector<HeaderChannel> header;
  int time_index = -1;
  int header_line = 0;
  std::vector<double> samples;  // row-major, header.size() per row
  std::vector<std::string_view> fields;

  int line_no = 0;
  size_t pos = 0;
  while (pos < text.size()) {
    size_t eol = text.find('\n', pos);
    if (eol == std::string::npos) eol = text.size();
    std::string_view line(text.data() + pos, eol - pos);
    pos = eol + 1;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    const std::string_view trimmed = Trim(line);
    if (trimmed.empty()) continue;

    if (trimmed.front() == '#') {
      // "# key: value" before the header is metadata; other '#' lines are comments.
      if (header_line == 0) {
        const std::string_view body = Trim(trimmed.substr(1));
        const size_t colon = body.find(':');
        if (colon != std::string_view::npos && colon > 0) {
          out.record.SetMetadata(std::string(Trim(body.substr(0, colon))),
                                 std::string(Trim(body.substr(colon + 1))));
        }
      }
      continue;
    }

    if (header_line == 0) {
      header_line = line_no;
      SplitFields(line, options.separator, &fields);
      if (fields.size() == 1) {
        // One field: no time and channels apart, so most likely another separator.
        if (const char other = ForeignSeparator(line, options.separator)) {
          throw InputError(Located(path, line_no, SeparatorMessage("the header", other, options)));
        }
      }
      for (size_t i = 0; i < fields.size(); ++i) {
        HeaderChannel ch;
        SplitNameAndUnit(std::string(Unquote(fields[i])), &ch.name, &ch.unit);
        if (ch.name.empty()) {
          throw InputError(Located(path, line_no,
                                   "header field " + std::to_string(i + 1) +
                                       " is empty, expected a channel name such as "
                                       "'alpha [deg]'"));
        }
        for (size_t j = 0; j < i; ++j) {
          if (header[j].name == ch.name) {
            throw InputError(Located(path, line_no,
                                     "channel '" + ch.name +
                                         "' appears twice in the header "
                                         "(fields " +
                                         std::to_string(j + 1) + " and " + std::to_string(i + 1) +
                                         ")"));
          }
        }
        ch.conversion = UnitOrThrow(ch.unit, Located(path, line_no, "channel '" + ch.name + "'"));
        header.push_back(std::move(ch));
      }
      samples.reserve(
          (std::count(text.begin() + std::min(pos, text.size()), text.end(), '\n') + 1) *
          header.size());
      continue;
    }

    SplitFields(line, options.separator, &fields);
    if (fields.size() != header.size()) {
      std::string detail;
      if (fields.size() < header.size()) {
        detail = "channel '" + header[fields.size()].name + "' (field " +
                 std::to_string(fields.size() + 1) + ") and after are missing";
      } else {
        detail = "field " + std::to_string(header.size() + 1) +
                 " and after have no channel in the header";
      }
      if (fields.size() == 1) {
        if (const char other = ForeignSeparator(line, options.separator)) {
          throw InputError(Located(path, line_no, SeparatorMessage("the row", other, options)));
        }
      }
      throw InputError(Located(path, line_no,
                               "row has " + std::to_string(fields.size()) +
                                   " fields but the header (line " + std::to_string(header_line) +
                                   ") names " + std::to_string(header.size()) +
                                   " channels: " + detail));
    }
    for (size_t i = 0; i < fields.size(); ++i) {
      double value = 0.0;
      std::string why;
      if (!ParseField(fields[i], &value, &why)) {
        // A missing sample; a missing time is refused below, once the time channel is known.
        if (options.allow_missing_values && (Trim(fields[i]).empty() || std::isnan(value))) {
          samples.push_back(std::numeric_limits<double>::quiet_NaN());
          continue;
        }
        const bool missing = Trim(fields[i]).empty() || std::isnan(value);
        throw InputError(Located(path, line_no,
                                 "channel '" + header[i].name + "' (field " +
                                     std::to_string(i + 1) + "): " + why +
                                     (missing ? kMissingHint : "")));
      }
      samples.push_back(header[i].conversion.ToSi(value));
    }
    out.origin.lines.push_back(line_no);
  }

  if (header_line == 0) {
    throw InputError(Located(path, 0,
                             "no header line: expected channel names with units, such as "
                             "'time [s],alpha [deg]'"));
  }
  for (size_t i = 0; i < header.size(); ++i) {
    if (header[i].name == options.time_channel) time_index = static_cast<int>(i);
  }
  if (time_index < 0) {
    // JSBSim writes "Time": accept a unique match that differs only in case.
    for (size_t i = 0; i < header.size(); ++i) {
      if (EqualsIgnoringCase(header[i].name, options.time_channel)) {
        if (time_index >= 0) {
          time_index = -2;
          break;
        }
        time_index = static_cast<int>(i);
      }
    }
  }
  if (time_index < 0) {
    std::string names;
    for (const HeaderChannel& ch : header) names += (names.empty() ? "'" : ", '") + ch.name + "'";
    throw InputError(Located(path, header_line,
                             "no time channel '" + options.time_channel +
                                 "' in the header (channels: " + names +
                                 "); set CsvReadOptions::time_channel"));
  }
  const HeaderChannel& time = header[time_index];
  // A time channel without a unit (JSBSim's "Time") is in seconds.
  if (!time.unit.empty() && time.conversion.si_unit != "s") {
    throw InputError(Located(path, header_line,
                             "channel '" + time.name +
                                 "': time needs a time unit (s, sec, ms), found '" + time.unit +
                                 "'"));
  }
  if (out.origin.lines.empty()) {
    throw InputError(Located(path, header_line, "no data rows after the header"));
  }

  const int rows = static_cast<int>(out.origin.lines.size());
  const int cols = static_cast<int>(header.size());
  const Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>
      table(samples.data(), rows, cols);
  for (int r = 0; r < rows; ++r) {
    if (std::isnan(table(r, time_index))) {
      throw InputError(Located(path, out.origin.lines[r],
                               "channel '" + time.name + "' (field " +
                                   std::to_string(time_index + 1) +
                                   "): the time is missing, expected a number (only the "
                                   "channels other than time may miss samples)"));
    }
  }
  out.record.set_time_s(table.col(time_index));
  for (int i = 0; i < cols; ++i) {
    if (i == time_index) continue;
    Channel ch;
    ch.name = header[i].name;
    ch.source_unit = header[i].unit;
    ch.si_unit = header[i].conversion.si_unit;
    ch.values = table.col(i);
    out.record.AddChannel(std::move(ch));
  }
  out.origin.time_label = "channel '" + time.name + "'";
  return out;
}

}  // namespace

Record ReadCsvRecord(const std::string& path, const CsvReadOptions& options) {
  ParsedCsv parsed = ParseCsv(path, options);
  CheckTimeAxis(parsed.record, options.time_axis, parsed.origin);
  return std::move(parsed.record);
}

std::vector<Record> ReadCsvSegments(const std::string& path, const CsvReadOptions& options) {
  ParsedCsv parsed = ParseCsv(path, options);
  return SplitAtTimeJumps(parsed.record, options.time_axis, parsed.origin);
}

}  // namespace mlid
