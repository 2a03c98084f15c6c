// SPDX-License-Identifier: Apache-2.0
#include "io/text_input.h"

#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string_view>

#include "io/input_file.h"
#include "mlid/error.h"

namespace mlid::internal {

// One read of the whole file (streaming through rdbuf() is ten times slower).
std::string ReadWholeFile(const std::string& path) {
  RequireRegularFile(path, "record");
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) {
    throw InputError(
        Located(path, 0, std::string("cannot open the record: ") + std::strerror(errno)));
  }
  const std::streamoff size = in.tellg();
  if (size < 0) throw InputError(Located(path, 0, "cannot read the record: its size is unknown"));
  std::string text(static_cast<size_t>(size), '\0');
  in.seekg(0);
  in.read(text.data(), size);
  if (!in) throw InputError(Located(path, 0, "cannot read the record"));
  constexpr std::string_view kByteOrderMark = "\xEF\xBB\xBF";
  if (text.compare(0, kByteOrderMark.size(), kByteOrderMark) == 0) {
    text.erase(0, kByteOrderMark.size());
  }
  return text;
}

char FindSeparator(std::string_view line, std::string_view candidates) {
  for (char c : candidates) {
    if (line.find(c) != std::string_view::npos) return c;
  }
  return '\0';
}

std::string SeparatorName(char separator) {
  if (separator == '\t') return "tab";
  return std::string("'") + separator + "'";
}

bool ParseNumber(std::string_view s, double* value, std::string* why) {
  const char* first = s.data();
  const char* last = s.data() + s.size();
  if (first != last && *first == '+') ++first;
  auto [ptr, ec] = std::from_chars(first, last, *value);
  if (ec == std::errc::result_out_of_range && ptr == last) {
    // from_chars refuses underflow as well as overflow; strtod tells them apart.
    *value = std::strtod(std::string(s).c_str(), nullptr);
  } else if (ec != std::errc() || ptr != last) {
    *why = "'" + std::string(s) + "' is not a number";
    return false;
  }
  if (std::isnan(*value)) {
    *why = "the value is NaN ('" + std::string(s) + "'), expected a finite number";
    return false;
  }
  if (std::isinf(*value)) {
    *why = "the value is infinite ('" + std::string(s) + "'), expected a finite number";
    return false;
  }
  return true;
}

}  // namespace mlid::internal
