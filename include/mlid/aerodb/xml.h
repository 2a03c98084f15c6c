// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AERODB_XML_H_
#define MLID_AERODB_XML_H_

#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace mlid::xml {

/// A small read-only view of XML through libxml2, for the JSBSim and DAVE-ML readers and
/// for validating what the writers produce (libxml2 parses and validates XSD and DTD
/// in-process, so tests validate without shelling out to xmllint). libxml2 stays an
/// implementation detail: no libxml2 type appears here.

class Document;

/// An element of a parsed Document: a non-owning handle, valid while its Document lives.
/// Default-constructed (or returned by a failed lookup) it is null: `bool(node)` is false.
class Node {
 public:
  Node() = default;
  explicit operator bool() const { return node_ != nullptr; }
  /// Local name of the element, without namespace prefix ("function", "apply").
  std::string name() const;
  /// Line of the element's start tag in its file (1-based; 0 when unknown).
  int line() const;
  /// The attribute's value, or nullopt when absent.
  std::optional<std::string> Attribute(const char* name) const;
  /// The attribute's value, or `fallback` when absent.
  std::string AttributeOr(const char* name, const std::string& fallback) const;
  /// Text content of this element and all its descendants, concatenated (comments
  /// excluded).
  std::string Text() const;
  /// Element children, in document order (text, comments and processing instructions
  /// are skipped).
  std::vector<Node> Children() const;
  /// Element children called `name`.
  std::vector<Node> Children(const char* name) const;
  /// The first element child called `name`, or a null Node.
  Node Child(const char* name) const;

 private:
  friend class Document;
  explicit Node(void* node) : node_(node) {}
  void* node_ = nullptr;
};

/// A parsed XML document (owns the libxml2 tree). Movable, not copyable.
class Document {
 public:
  /// Parses a file. Throws InputError "file:line: ..." with libxml2's message when the
  /// file cannot be read or is not well-formed. No network access; the DOCTYPE's DTD is
  /// not loaded (use ValidateDtd to validate).
  static Document ParseFile(const std::string& path);
  /// Parses text; `name` stands for the file in messages.
  static Document ParseString(const std::string& text, const std::string& name);

  Document(Document&&) noexcept;
  Document& operator=(Document&&) noexcept;
  ~Document();

  /// The root element.
  Node root() const;
  /// The file name (or `name`) messages use.
  const std::string& file() const { return file_; }

 private:
  Document() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  std::string file_;
};

/// Outcome of a validation: valid, or every message libxml2 gave ("file:line: ...").
struct ValidationResult {
  bool valid = false;
  std::vector<std::string> errors;
  /// The errors joined by newlines.
  std::string Message() const;
};

/// Validates the XML file (or text, when `is_text`) against a W3C XML Schema (XSD)
/// file, e.g. JSBSim.xsd. Never throws for an invalid document: the errors are returned.
/// Throws InputError when the schema itself cannot be loaded.
ValidationResult ValidateSchema(const std::string& xml, const std::string& xsd_path,
                                bool is_text = false, const std::string& name = "<text>");

/// Validates the XML file (or text) against a DTD file, e.g. DAVEfunc.dtd, whatever the
/// document's DOCTYPE says. `catalog_path`, when not empty, is an OASIS XML catalog that
/// maps public identifiers the DTD pulls in (the MathML 2 DTD) to local files; it is
/// loaded once per process. No network access. Throws InputError when the DTD cannot be
/// loaded.
ValidationResult ValidateDtd(const std::string& xml, const std::string& dtd_path,
                             const std::string& catalog_path, bool is_text = false,
                             const std::string& name = "<text>");

/// `text` with &, <, >, " and ' escaped for use in element text and attribute values.
std::string Escape(const std::string& text);

/// `text` without leading and trailing white space (attribute values, element text).
std::string TrimSpace(const std::string& text);

/// Parses the whitespace- and/or comma-separated numbers of a text (a JSBSim tableData
/// line, a DAVE-ML bpVals or dataTable). Throws InputError "file:line: ..." naming the
/// first token that is not a finite number; `what` names the element in the message.
std::vector<double> ParseNumberList(const std::string& text, const std::string& file, int line,
                                    const std::string& what);

/// Parses one finite number (surrounding whitespace allowed). Throws InputError as above.
double ParseNumber(const std::string& text, const std::string& file, int line,
                   const std::string& what);

/// Throws InputError "file:line: <what>: breakpoints must be strictly increasing; b
/// follows a" at the first value of `values` that is not above the one before it (NaN
/// included). `lines[i]` is the line of values[i]; a single entry is the line of all.
void CheckIncreasing(const std::vector<double>& values, const std::string& file,
                     const std::vector<int>& lines, const std::string& what);

/// Throws InputError "file:line: <element> takes min[ or more] arguments, found n" unless
/// min_args <= found and, when max_args >= 0, found <= max_args (an operator element of
/// MathML or of JSBSim's function language; "or more" whenever max_args differs from
/// min_args).
void CheckArgumentCount(const std::string& element, int min_args, int max_args, int found,
                        const std::string& file, int line);

/// The first element child of `parent` called `name`; throws InputError
/// "file:line: <what> without <name>" at the parent's line when there is none.
Node RequiredChild(const Node& parent, const char* name, const std::string& file,
                   const std::string& what);

/// Formats a double with 17 significant digits (round-trip exact), e.g. "0.10000000000000001".
std::string FormatExact(double value);

}  // namespace mlid::xml

#endif  // MLID_AERODB_XML_H_
