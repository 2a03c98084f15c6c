// SPDX-License-Identifier: Apache-2.0
#include "mlid/option_fields.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>

namespace mlid {

bool OptionRange::Contains(double x) const {
  if (std::isnan(x)) return false;
  const bool above = lower_open ? x > lower : x >= lower;
  const bool below = upper_open ? x < upper : x <= upper;
  return above && below;
}

std::string OptionRange::Describe() const {
  if (std::isinf(upper)) return std::string(lower_open ? "> " : ">= ") + FormatOptionNumber(lower);
  if (std::isinf(lower)) return std::string(upper_open ? "< " : "<= ") + FormatOptionNumber(upper);
  return std::string(lower_open ? "(" : "[") + FormatOptionNumber(lower) + ", " +
         FormatOptionNumber(upper) + (upper_open ? ")" : "]");
}

std::string FormatOptionNumber(double x) {
  if (std::isnan(x)) return "nan";
  if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
  for (int precision = 6; precision <= 17; ++precision) {
    char buf[40];
    std::snprintf(buf, sizeof buf, "%.*g", precision, x);
    if (std::strtod(buf, nullptr) == x) return buf;
  }
  return std::to_string(x);
}

void OptionValidator::Integer(const OptionName& name, int value, int lower, int upper,
                              const char* /*doc*/) {
  if (value >= lower && value <= upper) return;
  Fail(name, prefix_ + name.member + " must lie in [" + std::to_string(lower) + ", " +
                 std::to_string(upper) + "], got " + std::to_string(value));
}

void OptionValidator::Number(const OptionName& name, double value, const OptionRange& range,
                             const char* /*doc*/) {
  if (range.Contains(value)) return;
  const std::string d = range.Describe();
  Fail(name, prefix_ + name.member + " must " + (d[0] == '(' || d[0] == '[' ? "lie in " : "be ") +
                 d + ", got " + FormatOptionNumber(value));
}

void OptionValidator::Require(bool holds, const char* key, const std::string& message) {
  if (!holds) Fail(OptionName(key), prefix_ + message);
}

void OptionValidator::Fail(const OptionName& name, const std::string& message) {
  if (!error_.key.empty()) return;
  error_.key = name.key;
  error_.message = message;
}

bool OptionValidator::Report(std::string* error, std::string* key) const {
  if (valid()) return true;
  if (error) *error = error_.message;
  if (key) *key = error_.key;
  return false;
}

}  // namespace mlid
