// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_OPTION_FIELDS_H_
#define MLID_OPTION_FIELDS_H_

#include <initializer_list>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>

namespace mlid {

/// Declarative option tables. An Options struct describes each of its fields once, in a
/// static member template
///
///   template <class Self, class V> static void VisitFields(Self& o, V& v);
///
/// (Self is the struct or its const), by calling for every field one of
///
///   v.Choice(name, o.member, {{"text", Enum::kValue}, ...}, doc);
///   v.Integer(name, o.member, lower, upper, doc);        // [lower, upper]
///   v.Number(name, o.member, OptionRange::..., doc);
///   v.Bool(name, o.member, doc);
///   v.Nested("member", o.member);                         // a struct with its own VisitFields
///
/// That one description drives the range checks of IsValid (OptionValidator), the
/// options object of the result JSON (result_json.h), the case-file reader's types and
/// ranges (case_file.h) and the check of the option tables of docs/case-file.md. Rules
/// between fields, which no range expresses, stay in IsValid and name their key through
/// OptionValidator::Require.

/// The admissible values of a numeric option: an interval, closed, open or half-open at
/// each end. NaN is never admissible; ±∞ only at a closed infinite end.
struct OptionRange {
  double lower = -std::numeric_limits<double>::infinity();
  double upper = std::numeric_limits<double>::infinity();
  bool lower_open = false;
  bool upper_open = false;

  /// [a, b]
  static constexpr OptionRange Closed(double a, double b) { return {a, b, false, false}; }
  /// (a, b)
  static constexpr OptionRange Open(double a, double b) { return {a, b, true, true}; }
  /// [a, b)
  static constexpr OptionRange ClosedOpen(double a, double b) { return {a, b, false, true}; }
  /// (a, b]
  static constexpr OptionRange OpenClosed(double a, double b) { return {a, b, true, false}; }
  /// [a, ∞): finite numbers ≥ a.
  static constexpr OptionRange AtLeast(double a) {
    return {a, std::numeric_limits<double>::infinity(), false, true};
  }

  bool Contains(double x) const;
  /// "[0, 1)", "(0, 0.1]", ">= 0" (for [a, ∞)), "> 1" (for (a, ∞)).
  std::string Describe() const;
};

/// Shortest text that reads back as the same double ("0.1", "1e-06", "inf").
std::string FormatOptionNumber(double x);

/// The names of one field: `member`, its name in the struct (messages about the struct
/// name it, "optimizer.max_iterations"), and `key`, its name in the case file's
/// [options] table and in the result JSON ("max_iterations"; usually the same).
struct OptionName {
  OptionName(const char* name) : member(name), key(name) {}  // NOLINT: implicit on purpose
  OptionName(const char* member_name, const char* option_key)
      : member(member_name), key(option_key) {}
  /// A field of the library alone: checked by IsValid, but not a case-file key and not
  /// written to the result JSON.
  static OptionName LibraryOnly(const char* name) {
    OptionName n(name);
    n.case_file = false;
    return n;
  }

  const char* member;
  const char* key;
  bool case_file = true;
};

/// The spellings of an enum option and the values they stand for.
template <class E>
using OptionChoices = std::initializer_list<std::pair<const char*, E>>;

/// Why a set of options is invalid: the key of the first offending option (as
/// OptionName::key; "" when the options are valid) and a message naming its member path
/// and range ("optimizer.max_iterations must lie in [0, 10000], got -1").
struct OptionError {
  std::string key;
  std::string message;
};

/// The visitor behind IsValid: keeps the first field out of its declared range, and the
/// first broken rule given to Require.
class OptionValidator {
 public:
  /// `prefix` goes before every member name in messages ("integrator.").
  explicit OptionValidator(std::string prefix = "") : prefix_(std::move(prefix)) {}

  template <class E>
  void Choice(const OptionName& name, const E& value, OptionChoices<std::remove_const_t<E>> choices,
              const char* /*doc*/) {
    for (const auto& c : choices) {
      if (c.second == value) return;
    }
    Fail(name, prefix_ + name.member + " has a value that is none of its choices");
  }
  void Integer(const OptionName& name, int value, int lower, int upper, const char* doc);
  void Number(const OptionName& name, double value, const OptionRange& range, const char* doc);
  void Bool(const OptionName& /*name*/, bool /*value*/, const char* /*doc*/) {}
  template <class S>
  void Nested(const char* member, const S& sub) {
    const std::string outer = prefix_;
    prefix_ += std::string(member) + ".";
    S::VisitFields(sub, *this);
    prefix_ = outer;
  }

  /// A rule between fields: when `holds` is false (and nothing failed before), the
  /// options are invalid for `key`, with `message` (prefixed by the member path).
  void Require(bool holds, const char* key, const std::string& message);

  bool valid() const { return error_.key.empty(); }
  const OptionError& error() const { return error_; }
  /// The IsValid convention: true when valid, else false with *error (and *key) set.
  bool Report(std::string* error, std::string* key) const;

 private:
  void Fail(const OptionName& name, const std::string& message);

  std::string prefix_;
  OptionError error_;
};

/// IsValid of an Options struct whose fields VisitFields describes fully.
template <class Options>
bool ValidateFields(const Options& options, std::string* error, std::string* key,
                    const std::string& prefix = "") {
  OptionValidator v(prefix);
  Options::VisitFields(options, v);
  return v.Report(error, key);
}

}  // namespace mlid

#endif  // MLID_OPTION_FIELDS_H_
