// SPDX-License-Identifier: Apache-2.0
// The one TOML reader behind every TOML input (case, model, simulation, flight,
// derivative-set and aero-database files): the text checked as UTF-8, then parsed,
// and typed access whose errors all read "file:line:column: <key path> <problem>".
// Internal: not installed.
#ifndef MLID_SRC_IO_TOML_READER_H_
#define MLID_SRC_IO_TOML_READER_H_

#include <cstdint>
#include <initializer_list>
#include <limits>
#include <string>
#include <toml.hpp>
#include <utility>
#include <vector>

namespace mlid::internal {

/// Throws InputError "source:line:column: invalid TOML: byte 0xFF at offset N is not
/// UTF-8 ..." at the first byte of `text` that does not belong to a well-formed UTF-8
/// sequence (overlong forms, surrogates and code points above U+10FFFF included).
/// toml11 3.7.1 reads past the end of a single-quoted string holding such a byte.
void CheckUtf8(const std::string& text, const std::string& source);

/// Checks `text` with CheckUtf8, then parses it; a syntax error throws InputError
/// "source:line:column: invalid TOML: <toml11's first line>" followed by its excerpt.
toml::value ParseToml(const std::string& text, const std::string& source);

/// The folder of a file's path ("." for a bare file name).
std::string DirectoryOf(const std::string& path);

/// The nearest spelling to `key` among `allowed` (at most two edits, and fewer than
/// half of the key's letters), or "" when none is close.
std::string NearestSpelling(const std::string& key, const std::vector<std::string>& allowed);

/// A closed, open or half-open interval of admissible numbers.
struct NumberRange {
  double lower = -std::numeric_limits<double>::infinity();
  double upper = std::numeric_limits<double>::infinity();
  bool lower_open = false;
  bool upper_open = false;

  static NumberRange Positive() { return {0.0, std::numeric_limits<double>::infinity(), true}; }
  static NumberRange NonNegative() { return {0.0, std::numeric_limits<double>::infinity()}; }
  static NumberRange Open(double a, double b) { return {a, b, true, true}; }
  static NumberRange Closed(double a, double b) { return {a, b, false, false}; }
  static NumberRange Above(double a) { return {a, std::numeric_limits<double>::infinity(), true}; }

  bool Contains(double x) const;
  /// "(0, 0.1)", "[0, 2]", "> 1" or ">= 0".
  std::string Describe() const;
};

/// Shortest text that reads back as the same double ("0.1", "1e-06", "inf").
std::string FormatNumber(double x);

/// A parsed TOML document and typed access to its values. Every failure throws
/// InputError located at the value (or, for an unknown key, at the key itself) in the
/// source file. `what` names the value by its key path ("options.max_iterations").
class TomlReader {
 public:
  /// Parses `text` (ParseToml); relative paths resolve against `base_directory`.
  TomlReader(const std::string& text, std::string source, std::string base_directory);

  const toml::value& root() const { return root_; }
  const std::string& source() const { return source_; }
  const std::string& base_directory() const { return base_; }
  /// The text's lines (without their line ends), for locating keys and characters.
  const std::vector<std::string>& lines() const { return lines_; }

  /// "a string", "an integer", "a table", ... for messages.
  static const char* TypeName(const toml::value& v);

  // --- locations and messages -----------------------------------------------------

  [[noreturn]] void FailAtPosition(int line, int column, const std::string& message) const;
  [[noreturn]] void Fail(const toml::value& v, const std::string& message) const;
  /// At table.key when it exists, else at the table.
  [[noreturn]] void FailAt(const toml::value& table, const std::string& key,
                           const std::string& message) const;
  /// Where `key` is written on the line of its value `v` (toml11 locates values, not
  /// keys); the value's own location when the key is not found there.
  std::pair<int, int> KeyPosition(const toml::value& v, const std::string& key) const;

  // --- tables ---------------------------------------------------------------------

  /// `table` must be a table ("<what> must be a table, found ...") whose keys are all
  /// in `allowed`; the first other key in file order fails at the key with
  /// "unknown key 'k' in <what> (did you mean 'x'? allowed: a, b, ...)".
  void AllowKeys(const toml::value& table, const std::vector<std::string>& allowed,
                 const std::string& what) const;
  void AllowKeys(const toml::value& table, std::initializer_list<const char*> allowed,
                 const std::string& what) const;
  /// The value of `key`, or nullptr when `table` is not a table or lacks it.
  static const toml::value* Find(const toml::value& table, const std::string& key);
  /// The value of `key`; fails "<where> needs <key>" when it is absent.
  const toml::value& Require(const toml::value& table, const std::string& key,
                             const std::string& where) const;
  /// `v` itself; fails "<what> must be a table, found ..." otherwise.
  const toml::value& Table(const toml::value& v, const std::string& what) const;
  /// The entries of a table in file order (toml11 keeps them in a hash map).
  static std::vector<std::pair<std::string, const toml::value*>> Entries(const toml::value& table);

  // --- scalars --------------------------------------------------------------------

  /// A number (an integer is taken as a double). NaN always fails; ±inf fails
  /// unless `allow_infinite` (bounds).
  double Number(const toml::value& v, const std::string& what, bool allow_infinite = false) const;
  /// A finite number within `range`: "<what> must lie in (0, 0.1), got 0.5".
  double Number(const toml::value& v, const std::string& what, const NumberRange& range) const;
  /// An integer in [lower, upper] (by default that of int: 4294967297 is not 1).
  int Integer(const toml::value& v, const std::string& what,
              int lower = std::numeric_limits<int>::min(),
              int upper = std::numeric_limits<int>::max()) const;
  std::int64_t Integer64(const toml::value& v, const std::string& what,
                         std::int64_t lower = std::numeric_limits<std::int64_t>::min()) const;
  bool Bool(const toml::value& v, const std::string& what) const;
  const std::string& String(const toml::value& v, const std::string& what) const;

  /// One of a set of strings: "<what> = "x" is not one of "a", "b"".
  template <typename E>
  E Choice(const toml::value& v, const std::string& what,
           const std::vector<std::pair<const char*, E>>& choices) const {
    std::vector<std::string> names;
    for (const auto& c : choices) names.push_back(c.first);
    const int i = ChoiceIndex(v, what, names);
    return choices[static_cast<size_t>(i)].second;
  }
  /// The index of `v` among `names` (fails as Choice does).
  int ChoiceIndex(const toml::value& v, const std::string& what,
                  const std::vector<std::string>& names) const;

  // --- arrays ---------------------------------------------------------------------

  /// An array; elements are named "<what>[i]" (1-based) in messages.
  const toml::array& Array(const toml::value& v, const std::string& what) const;
  std::vector<double> Numbers(const toml::value& v, const std::string& what) const;
  std::vector<std::string> Strings(const toml::value& v, const std::string& what) const;

  // --- the key an Options message is about -----------------------------------------

  /// The value, among the entries of `table` in file order, after whose application
  /// (`apply(key, value, &options)`, entry by entry, to a copy of `initial`) `check`
  /// (the Options' IsValid message, "" when valid) first returns `error`: the key a
  /// message is about, found without searching the message for key names. The table
  /// itself when no entry does.
  template <typename Options, typename Apply, typename Check>
  const toml::value& OffendingEntry(const toml::value& table, const Options& initial, Apply&& apply,
                                    Check&& check, const std::string& error) const {
    Options partial = initial;
    for (const auto& [key, value] : Entries(table)) {
      apply(key, *value, &partial);
      if (check(partial) == error) return *value;
    }
    return table;
  }

  // --- paths ----------------------------------------------------------------------

  /// A file path: ${NAME} replaced by the environment variable NAME (an unset one
  /// fails naming it), then a relative path taken relative to the file's folder.
  std::string ResolvePath(const toml::value& v, const std::string& what) const;

 private:
  std::string source_;
  std::string base_;
  std::vector<std::string> lines_;
  toml::value root_;
};

}  // namespace mlid::internal

#endif  // MLID_SRC_IO_TOML_READER_H_
