// SPDX-License-Identifier: Apache-2.0
#include "io/toml_reader.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>
#include <tuple>

#include "mlid/error.h"
#include "mlid/option_fields.h"

namespace mlid::internal {
namespace {

// The length of the well-formed UTF-8 sequence starting at text[i], or 0 (RFC 3629,
// table 3-7 of the Unicode standard: no overlong forms, no surrogates, <= U+10FFFF).
size_t Utf8SequenceLength(const std::string& text, size_t i) {
  auto byte = [&](size_t k) { return static_cast<unsigned char>(text[k]); };
  const unsigned char b0 = byte(i);
  if (b0 < 0x80) return 1;
  size_t n = 0;
  unsigned char lo = 0x80, hi = 0xBF;  // admissible range of the second byte
  if (b0 >= 0xC2 && b0 <= 0xDF) {
    n = 2;
  } else if (b0 >= 0xE0 && b0 <= 0xEF) {
    n = 3;
    if (b0 == 0xE0) lo = 0xA0;
    if (b0 == 0xED) hi = 0x9F;
  } else if (b0 >= 0xF0 && b0 <= 0xF4) {
    n = 4;
    if (b0 == 0xF0) lo = 0x90;
    if (b0 == 0xF4) hi = 0x8F;
  } else {
    return 0;
  }
  if (i + n > text.size()) return 0;
  if (byte(i + 1) < lo || byte(i + 1) > hi) return 0;
  for (size_t k = 2; k < n; ++k) {
    if (byte(i + k) < 0x80 || byte(i + k) > 0xBF) return 0;
  }
  return n;
}

std::string Hex(unsigned char b) {
  char buf[8];
  std::snprintf(buf, sizeof buf, "0x%02X", static_cast<unsigned>(b));
  return buf;
}

// Optimal string alignment distance (edits: insert, delete, substitute, swap two
// neighbours).
size_t EditDistance(const std::string& a, const std::string& b) {
  const size_t n = a.size(), m = b.size();
  std::vector<std::vector<size_t>> d(n + 1, std::vector<size_t>(m + 1));
  for (size_t i = 0; i <= n; ++i) d[i][0] = i;
  for (size_t j = 0; j <= m; ++j) d[0][j] = j;
  for (size_t i = 1; i <= n; ++i) {
    for (size_t j = 1; j <= m; ++j) {
      const size_t cost = a[i - 1] == b[j - 1] ? 0 : 1;
      d[i][j] = std::min({d[i - 1][j] + 1, d[i][j - 1] + 1, d[i - 1][j - 1] + cost});
      if (i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1]) {
        d[i][j] = std::min(d[i][j], d[i - 2][j - 2] + 1);
      }
    }
  }
  return d[n][m];
}

}  // namespace

void CheckUtf8(const std::string& text, const std::string& source) {
  int line = 1;
  size_t line_start = 0;
  for (size_t i = 0; i < text.size();) {
    const size_t n = Utf8SequenceLength(text, i);
    if (n == 0) {
      const int column = static_cast<int>(i - line_start) + 1;
      throw InputError(Located(source, line,
                               "invalid TOML: byte " + Hex(static_cast<unsigned char>(text[i])) +
                                   " at offset " + std::to_string(i) + " (line " +
                                   std::to_string(line) + ", byte " + std::to_string(column) +
                                   " of the line) is not UTF-8; a TOML file must be UTF-8 "
                                   "(save it as UTF-8, not Latin-1 or another code page)",
                               column));
    }
    if (text[i] == '\n') {
      ++line;
      line_start = i + 1;
    }
    i += n;
  }
}

toml::value ParseToml(const std::string& text, const std::string& source) {
  CheckUtf8(text, source);
  try {
    std::istringstream in(text);
    return toml::parse(in, source);
  } catch (const toml::exception& error) {
    // toml11's first line without its "[error] toml::parse_xxx: " prefix, then its
    // excerpt of the offending line.
    const std::string what = error.what();
    const size_t newline = what.find('\n');
    std::string first = what.substr(0, newline);
    const std::string tag = "[error] ";
    if (first.compare(0, tag.size(), tag) == 0) first = first.substr(tag.size());
    if (first.compare(0, 6, "toml::") == 0) {
      const size_t colon = first.find(": ");
      if (colon != std::string::npos) first = first.substr(colon + 2);
    }
    const toml::source_location l = error.location();
    throw InputError(Located(source, static_cast<int>(l.line()), "invalid TOML: " + first,
                             static_cast<int>(l.column())) +
                     (newline == std::string::npos ? "" : what.substr(newline)));
  } catch (const std::exception& error) {
    throw InputError(Located(source, 0, std::string("invalid TOML: ") + error.what()));
  }
}

std::string DirectoryOf(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  return slash == std::string::npos ? std::string(".") : path.substr(0, slash);
}

std::string NearestSpelling(const std::string& key, const std::vector<std::string>& allowed) {
  std::string best;
  size_t best_distance = 3;
  for (const std::string& a : allowed) {
    const size_t d = EditDistance(key, a);
    if (d < best_distance && 2 * d < std::max(key.size(), a.size())) {
      best = a;
      best_distance = d;
    }
  }
  return best;
}

bool NumberRange::Contains(double x) const {
  const bool above = lower_open ? x > lower : x >= lower;
  const bool below = upper_open ? x < upper : x <= upper;
  return above && below;
}

std::string NumberRange::Describe() const {
  if (std::isinf(upper)) return std::string(lower_open ? "> " : ">= ") + FormatNumber(lower);
  if (std::isinf(lower)) return std::string(upper_open ? "< " : "<= ") + FormatNumber(upper);
  return std::string(lower_open ? "(" : "[") + FormatNumber(lower) + ", " + FormatNumber(upper) +
         (upper_open ? ")" : "]");
}

std::string FormatNumber(double x) { return FormatOptionNumber(x); }

TomlReader::TomlReader(const std::string& text, std::string source, std::string base_directory)
    : source_(std::move(source)), base_(std::move(base_directory)) {
  root_ = ParseToml(text, source_);
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    lines_.push_back(line);
  }
}

const char* TomlReader::TypeName(const toml::value& v) {
  switch (v.type()) {
    case toml::value_t::boolean:
      return "a boolean";
    case toml::value_t::integer:
      return "an integer";
    case toml::value_t::floating:
      return "a float";
    case toml::value_t::string:
      return "a string";
    case toml::value_t::array:
      return "an array";
    case toml::value_t::table:
      return "a table";
    case toml::value_t::empty:
      return "nothing";
    default:
      return "a date or time";
  }
}

void TomlReader::FailAtPosition(int line, int column, const std::string& message) const {
  throw InputError(Located(source_, line, message, column));
}

void TomlReader::Fail(const toml::value& v, const std::string& message) const {
  const toml::source_location l = v.location();
  FailAtPosition(static_cast<int>(l.line()), static_cast<int>(l.column()), message);
}

void TomlReader::FailAt(const toml::value& table, const std::string& key,
                        const std::string& message) const {
  if (table.is_table() && table.contains(key)) Fail(table.at(key), message);
  Fail(table, message);
}

std::pair<int, int> TomlReader::KeyPosition(const toml::value& v, const std::string& key) const {
  const toml::source_location l = v.location();
  const int line_number = static_cast<int>(l.line()), column = static_cast<int>(l.column());
  if (line_number < 1 || line_number > static_cast<int>(lines_.size()) || key.empty()) {
    return {line_number, column};
  }
  const std::string& line = lines_[line_number - 1];
  auto is_name = [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-';
  };
  // The last whole-word occurrence before `limit`.
  auto find_in = [&](size_t limit) -> int {
    int found = -1;
    for (size_t pos = line.find(key); pos != std::string::npos && pos < limit;
         pos = line.find(key, pos + 1)) {
      const bool left = pos == 0 || !is_name(line[pos - 1]);
      const bool right = pos + key.size() >= line.size() || !is_name(line[pos + key.size()]);
      if (left && right) found = static_cast<int>(pos);
    }
    return found;
  };
  int pos = find_in(column > 0 ? static_cast<size_t>(column - 1) : line.size());
  if (pos < 0) pos = find_in(line.size());
  if (pos < 0) return {line_number, column};
  return {line_number, pos + 1};
}

std::vector<std::pair<std::string, const toml::value*>> TomlReader::Entries(
    const toml::value& table) {
  std::vector<std::pair<std::string, const toml::value*>> entries;
  if (!table.is_table()) return entries;
  for (const auto& [key, value] : table.as_table()) entries.emplace_back(key, &value);
  std::sort(entries.begin(), entries.end(), [](const auto& a, const auto& b) {
    const toml::source_location la = a.second->location(), lb = b.second->location();
    return std::make_tuple(la.line(), la.column(), a.first) <
           std::make_tuple(lb.line(), lb.column(), b.first);
  });
  return entries;
}

void TomlReader::AllowKeys(const toml::value& table, const std::vector<std::string>& allowed,
                           const std::string& what) const {
  Table(table, what);
  for (const auto& [key, value] : Entries(table)) {
    if (std::find(allowed.begin(), allowed.end(), key) != allowed.end()) continue;
    std::string list;
    for (const std::string& a : allowed) list += (list.empty() ? "" : ", ") + a;
    const std::string near = NearestSpelling(key, allowed);
    const auto [line, column] = KeyPosition(*value, key);
    FailAtPosition(line, column,
                   "unknown key '" + key + "' in " + what + " (" +
                       (near.empty() ? "" : "did you mean '" + near + "'? ") + "allowed: " + list +
                       ")");
  }
}

void TomlReader::AllowKeys(const toml::value& table, std::initializer_list<const char*> allowed,
                           const std::string& what) const {
  AllowKeys(table, std::vector<std::string>(allowed.begin(), allowed.end()), what);
}

const toml::value* TomlReader::Find(const toml::value& table, const std::string& key) {
  if (!table.is_table() || !table.contains(key)) return nullptr;
  return &table.at(key);
}

const toml::value& TomlReader::Require(const toml::value& table, const std::string& key,
                                       const std::string& where) const {
  const toml::value* v = Find(table, key);
  if (v == nullptr) Fail(table, where + " needs " + key);
  return *v;
}

const toml::value& TomlReader::Table(const toml::value& v, const std::string& what) const {
  if (!v.is_table()) Fail(v, what + " must be a table, found " + TypeName(v));
  return v;
}

double TomlReader::Number(const toml::value& v, const std::string& what,
                          bool allow_infinite) const {
  if (v.is_integer()) return static_cast<double>(v.as_integer());
  if (!v.is_floating()) Fail(v, what + " must be a number, found " + TypeName(v));
  const double x = v.as_floating();
  if (std::isnan(x)) Fail(v, what + " is NaN");
  if (std::isinf(x) && !allow_infinite) {
    Fail(v, what + " must be finite, got " + (x > 0 ? "inf" : "-inf"));
  }
  return x;
}

double TomlReader::Number(const toml::value& v, const std::string& what,
                          const NumberRange& range) const {
  const double x = Number(v, what);
  if (!range.Contains(x)) {
    const std::string d = range.Describe();
    Fail(v, what + " must " + (d[0] == '(' || d[0] == '[' ? "lie in " : "be ") + d + ", got " +
                FormatNumber(x));
  }
  return x;
}

int TomlReader::Integer(const toml::value& v, const std::string& what, int lower, int upper) const {
  if (!v.is_integer()) Fail(v, what + " must be an integer, found " + TypeName(v));
  const std::int64_t x = v.as_integer();
  if (x < lower || x > upper) {
    if (lower == std::numeric_limits<int>::min() && upper == std::numeric_limits<int>::max()) {
      Fail(v, what + " = " + std::to_string(x) + " is out of range");
    }
    const std::string range =
        upper == std::numeric_limits<int>::max()
            ? "be >= " + std::to_string(lower)
            : "lie in [" + std::to_string(lower) + ", " + std::to_string(upper) + "]";
    Fail(v, what + " must " + range + ", got " + std::to_string(x));
  }
  return static_cast<int>(x);
}

std::int64_t TomlReader::Integer64(const toml::value& v, const std::string& what,
                                   std::int64_t lower) const {
  if (!v.is_integer()) Fail(v, what + " must be an integer, found " + TypeName(v));
  const std::int64_t x = v.as_integer();
  if (x < lower) {
    Fail(v, what + " must be >= " + std::to_string(lower) + ", got " + std::to_string(x));
  }
  return x;
}

bool TomlReader::Bool(const toml::value& v, const std::string& what) const {
  if (!v.is_boolean()) Fail(v, what + " must be true or false, found " + TypeName(v));
  return v.as_boolean();
}

const std::string& TomlReader::String(const toml::value& v, const std::string& what) const {
  if (!v.is_string()) Fail(v, what + " must be a string, found " + TypeName(v));
  return v.as_string().str;
}

int TomlReader::ChoiceIndex(const toml::value& v, const std::string& what,
                            const std::vector<std::string>& names) const {
  std::string list;
  for (const std::string& n : names) list += (list.empty() ? "\"" : ", \"") + n + "\"";
  if (!v.is_string()) Fail(v, what + " must be one of " + list + ", found " + TypeName(v));
  const std::string& s = v.as_string().str;
  for (size_t i = 0; i < names.size(); ++i) {
    if (s == names[i]) return static_cast<int>(i);
  }
  Fail(v, what + " = \"" + s + "\" is not one of " + list);
}

const toml::array& TomlReader::Array(const toml::value& v, const std::string& what) const {
  if (!v.is_array()) Fail(v, what + " must be an array, found " + TypeName(v));
  return v.as_array();
}

std::vector<double> TomlReader::Numbers(const toml::value& v, const std::string& what) const {
  if (!v.is_array()) Fail(v, what + " must be an array of numbers, found " + TypeName(v));
  std::vector<double> out;
  for (const toml::value& x : v.as_array()) {
    out.push_back(Number(x, what + "[" + std::to_string(out.size() + 1) + "]"));
  }
  return out;
}

std::vector<std::string> TomlReader::Strings(const toml::value& v, const std::string& what) const {
  if (!v.is_array()) Fail(v, what + " must be an array of strings, found " + TypeName(v));
  std::vector<std::string> out;
  for (const toml::value& x : v.as_array()) {
    out.push_back(String(x, what + "[" + std::to_string(out.size() + 1) + "]"));
  }
  return out;
}

std::string TomlReader::ResolvePath(const toml::value& v, const std::string& what) const {
  const std::string& raw = String(v, what);
  if (raw.empty()) Fail(v, what + " is empty (a file path)");
  std::string out;
  for (size_t i = 0; i < raw.size(); ++i) {
    if (raw[i] == '$' && i + 1 < raw.size() && raw[i + 1] == '{') {
      const size_t end = raw.find('}', i);
      if (end == std::string::npos) Fail(v, what + ": unterminated ${...} in '" + raw + "'");
      const std::string name = raw.substr(i + 2, end - i - 2);
      if (name.empty()) Fail(v, what + ": empty ${} in '" + raw + "'");
      const char* value = std::getenv(name.c_str());
      if (value == nullptr) {
        Fail(v, what + ": environment variable '" + name + "' is not set (used in '" + raw + "')");
      }
      out += value;
      i = end;
    } else {
      out += raw[i];
    }
  }
  if (!out.empty() && out[0] != '/' && !base_.empty()) out = base_ + "/" + out;
  return out;
}

}  // namespace mlid::internal
