// SPDX-License-Identifier: Apache-2.0
#include "mlid/aerodb/xml.h"

#include <libxml/catalog.h>
#include <libxml/globals.h>
#include <libxml/parser.h>
#include <libxml/tree.h>
#include <libxml/valid.h>
#include <libxml/xmlerror.h>
#include <libxml/xmlschemas.h>

#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <set>

#include "dynamic_library.h"
#include "io/input_file.h"
#include "mlid/error.h"

namespace mlid::xml {
namespace {

// libxml2 (with ICU) is opened the first time XML is parsed or validated, not at start-up
// (src/dynamic_library.h). The error handler and xmlFree are per-thread or global
// variables in libxml2; their accessor functions are looked up like the rest.
struct LibXml2Api {
  decltype(&::xmlDocGetRootElement) DocGetRootElement;
  decltype(&::xmlFreeDoc) FreeDoc;
  decltype(&::xmlFreeDtd) FreeDtd;
  decltype(&::xmlFreeValidCtxt) FreeValidCtxt;
  decltype(&::xmlGetLineNo) GetLineNo;
  decltype(&::xmlGetProp) GetProp;
  decltype(&::xmlLoadCatalog) LoadCatalog;
  decltype(&::xmlNewValidCtxt) NewValidCtxt;
  decltype(&::xmlParseDTD) ParseDTD;
  decltype(&::xmlReadFile) ReadFile;
  decltype(&::xmlReadMemory) ReadMemory;
  decltype(&::xmlSchemaFree) SchemaFree;
  decltype(&::xmlSchemaFreeParserCtxt) SchemaFreeParserCtxt;
  decltype(&::xmlSchemaFreeValidCtxt) SchemaFreeValidCtxt;
  decltype(&::xmlSchemaNewParserCtxt) SchemaNewParserCtxt;
  decltype(&::xmlSchemaNewValidCtxt) SchemaNewValidCtxt;
  decltype(&::xmlSchemaParse) SchemaParse;
  decltype(&::xmlSchemaValidateDoc) SchemaValidateDoc;
  decltype(&::xmlSetStructuredErrorFunc) SetStructuredErrorFunc;
  decltype(&::xmlValidateDtd) ValidateDtd;
  decltype(&::__xmlStructuredError) StructuredError;
  decltype(&::__xmlStructuredErrorContext) StructuredErrorContext;
  xmlFreeFunc* Free;
};

const LibXml2Api& LibXml2() {
  static const LibXml2Api api = [] {
    const mlid::internal::DynamicLibrary library = mlid::internal::DynamicLibrary::Open(
        {MLID_LIBXML2_LIBRARY}, "to read and validate JSBSim and DAVE-ML XML");
    LibXml2Api a;
    library.Bind(&a.DocGetRootElement, "xmlDocGetRootElement");
    library.Bind(&a.FreeDoc, "xmlFreeDoc");
    library.Bind(&a.FreeDtd, "xmlFreeDtd");
    library.Bind(&a.FreeValidCtxt, "xmlFreeValidCtxt");
    library.Bind(&a.GetLineNo, "xmlGetLineNo");
    library.Bind(&a.GetProp, "xmlGetProp");
    library.Bind(&a.LoadCatalog, "xmlLoadCatalog");
    library.Bind(&a.NewValidCtxt, "xmlNewValidCtxt");
    library.Bind(&a.ParseDTD, "xmlParseDTD");
    library.Bind(&a.ReadFile, "xmlReadFile");
    library.Bind(&a.ReadMemory, "xmlReadMemory");
    library.Bind(&a.SchemaFree, "xmlSchemaFree");
    library.Bind(&a.SchemaFreeParserCtxt, "xmlSchemaFreeParserCtxt");
    library.Bind(&a.SchemaFreeValidCtxt, "xmlSchemaFreeValidCtxt");
    library.Bind(&a.SchemaNewParserCtxt, "xmlSchemaNewParserCtxt");
    library.Bind(&a.SchemaNewValidCtxt, "xmlSchemaNewValidCtxt");
    library.Bind(&a.SchemaParse, "xmlSchemaParse");
    library.Bind(&a.SchemaValidateDoc, "xmlSchemaValidateDoc");
    library.Bind(&a.SetStructuredErrorFunc, "xmlSetStructuredErrorFunc");
    library.Bind(&a.ValidateDtd, "xmlValidateDtd");
    library.Bind(&a.StructuredError, "__xmlStructuredError");
    library.Bind(&a.StructuredErrorContext, "__xmlStructuredErrorContext");
    a.Free = static_cast<xmlFreeFunc*>(library.Symbol("xmlFree"));
    return a;
  }();
  return api;
}

xmlNodePtr AsNode(void* p) { return static_cast<xmlNodePtr>(p); }

// Collects libxml2's structured errors as "file:line: message" while alive. libxml2 keeps
// the handler per thread, so concurrent parses on other threads are not disturbed.
class ErrorCollector {
 public:
  explicit ErrorCollector(std::string file)
      : file_(std::move(file)),
        previous_(*LibXml2().StructuredError()),
        previous_context_(*LibXml2().StructuredErrorContext()) {
    LibXml2().SetStructuredErrorFunc(this, &ErrorCollector::Handle);
  }
  // Puts back whatever handler the application had installed.
  ~ErrorCollector() { LibXml2().SetStructuredErrorFunc(previous_context_, previous_); }
  ErrorCollector(const ErrorCollector&) = delete;
  ErrorCollector& operator=(const ErrorCollector&) = delete;

  const std::vector<std::string>& errors() const { return errors_; }
  int first_line() const { return first_line_; }

 private:
  static void Handle(void* self, xmlErrorPtr error) {
    auto* collector = static_cast<ErrorCollector*>(self);
    if (error == nullptr || error->level == XML_ERR_WARNING) return;
    std::string message = error->message != nullptr ? error->message : "unknown XML error";
    while (!message.empty() && (message.back() == '\n' || message.back() == ' ')) {
      message.pop_back();
    }
    const std::string file =
        error->file != nullptr && std::strlen(error->file) > 0 ? error->file : collector->file_;
    if (collector->first_line_ == 0 && error->line > 0) collector->first_line_ = error->line;
    collector->errors_.push_back(Located(file, error->line, message));
  }
  std::string file_;
  xmlStructuredErrorFunc previous_;
  void* previous_context_;
  std::vector<std::string> errors_;
  int first_line_ = 0;
};

constexpr int kParseOptions = XML_PARSE_NONET | XML_PARSE_NOCDATA | XML_PARSE_BIG_LINES;

void LoadCatalogOnce(const std::string& catalog_path) {
  static std::mutex mutex;
  static std::set<std::string> loaded;
  std::lock_guard<std::mutex> lock(mutex);
  if (catalog_path.empty() || loaded.count(catalog_path) > 0) return;
  if (LibXml2().LoadCatalog(catalog_path.c_str()) != 0) {
    throw InputError(Located(catalog_path, 0, "cannot load the XML catalog"));
  }
  loaded.insert(catalog_path);
}

xmlDocPtr ParseForValidation(const std::string& xml, bool is_text, const std::string& name,
                             ErrorCollector* collector) {
  (void)collector;
  if (is_text) {
    return LibXml2().ReadMemory(xml.data(), static_cast<int>(xml.size()), name.c_str(), nullptr,
                                kParseOptions);
  }
  return LibXml2().ReadFile(xml.c_str(), nullptr, kParseOptions);
}

}  // namespace

std::string Node::name() const {
  if (node_ == nullptr) return {};
  return reinterpret_cast<const char*>(AsNode(node_)->name);
}

int Node::line() const {
  if (node_ == nullptr) return 0;
  return static_cast<int>(LibXml2().GetLineNo(AsNode(node_)));
}

std::optional<std::string> Node::Attribute(const char* name) const {
  if (node_ == nullptr) return std::nullopt;
  xmlChar* value = LibXml2().GetProp(AsNode(node_), reinterpret_cast<const xmlChar*>(name));
  if (value == nullptr) return std::nullopt;
  std::string result(reinterpret_cast<const char*>(value));
  (*LibXml2().Free)(value);
  return result;
}

std::string Node::AttributeOr(const char* name, const std::string& fallback) const {
  std::optional<std::string> value = Attribute(name);
  return value ? *value : fallback;
}

std::string Node::Text() const {
  if (node_ == nullptr) return {};
  std::string result;
  // Depth-first over text nodes only (xmlNodeGetContent would include nothing else
  // either, but this keeps comments out explicitly).
  std::vector<xmlNodePtr> stack;
  for (xmlNodePtr c = AsNode(node_)->last; c != nullptr; c = c->prev) stack.push_back(c);
  while (!stack.empty()) {
    xmlNodePtr n = stack.back();
    stack.pop_back();
    if (n->type == XML_TEXT_NODE || n->type == XML_CDATA_SECTION_NODE) {
      if (n->content != nullptr) result += reinterpret_cast<const char*>(n->content);
    } else if (n->type == XML_ELEMENT_NODE) {
      for (xmlNodePtr c = n->last; c != nullptr; c = c->prev) stack.push_back(c);
    }
  }
  return result;
}

std::vector<Node> Node::Children() const {
  std::vector<Node> result;
  if (node_ == nullptr) return result;
  for (xmlNodePtr c = AsNode(node_)->children; c != nullptr; c = c->next) {
    if (c->type == XML_ELEMENT_NODE) result.push_back(Node(c));
  }
  return result;
}

std::vector<Node> Node::Children(const char* name) const {
  std::vector<Node> result;
  for (const Node& c : Children()) {
    if (c.name() == name) result.push_back(c);
  }
  return result;
}

Node Node::Child(const char* name) const {
  if (node_ == nullptr) return Node();
  for (xmlNodePtr c = AsNode(node_)->children; c != nullptr; c = c->next) {
    if (c->type == XML_ELEMENT_NODE &&
        std::strcmp(reinterpret_cast<const char*>(c->name), name) == 0) {
      return Node(c);
    }
  }
  return Node();
}

struct Document::Impl {
  xmlDocPtr doc = nullptr;
  ~Impl() {
    if (doc != nullptr) LibXml2().FreeDoc(doc);
  }
};

Document::Document(Document&&) noexcept = default;
Document& Document::operator=(Document&&) noexcept = default;
Document::~Document() = default;

Document Document::ParseFile(const std::string& path) {
  Document document;
  document.file_ = path;
  document.impl_ = std::make_unique<Impl>();
  {
    mlid::internal::RequireRegularFile(path, "XML file");
    FILE* probe = std::fopen(path.c_str(), "rb");
    if (probe == nullptr) {
      throw InputError(Located(path, 0, std::string("cannot open: ") + std::strerror(errno)));
    }
    std::fclose(probe);
  }
  ErrorCollector collector(path);
  document.impl_->doc = LibXml2().ReadFile(path.c_str(), nullptr, kParseOptions);
  if (document.impl_->doc == nullptr) {
    throw InputError(collector.errors().empty() ? Located(path, 0, "not well-formed XML")
                                                : collector.errors().front());
  }
  return document;
}

Document Document::ParseString(const std::string& text, const std::string& name) {
  Document document;
  document.file_ = name;
  document.impl_ = std::make_unique<Impl>();
  ErrorCollector collector(name);
  document.impl_->doc = LibXml2().ReadMemory(text.data(), static_cast<int>(text.size()),
                                             name.c_str(), nullptr, kParseOptions);
  if (document.impl_->doc == nullptr) {
    throw InputError(collector.errors().empty() ? Located(name, 0, "not well-formed XML")
                                                : collector.errors().front());
  }
  return document;
}

Node Document::root() const {
  if (!impl_ || impl_->doc == nullptr) return Node();
  return Node(LibXml2().DocGetRootElement(impl_->doc));
}

std::string ValidationResult::Message() const {
  std::string result;
  for (const std::string& e : errors) {
    if (!result.empty()) result += '\n';
    result += e;
  }
  return result;
}

ValidationResult ValidateSchema(const std::string& xml, const std::string& xsd_path, bool is_text,
                                const std::string& name) {
  ValidationResult result;
  const std::string file = is_text ? name : xml;
  xmlSchemaPtr schema = nullptr;
  {
    ErrorCollector schema_errors(xsd_path);
    xmlSchemaParserCtxtPtr parser = LibXml2().SchemaNewParserCtxt(xsd_path.c_str());
    if (parser != nullptr) {
      schema = LibXml2().SchemaParse(parser);
      LibXml2().SchemaFreeParserCtxt(parser);
    }
    if (schema == nullptr) {
      throw InputError(schema_errors.errors().empty()
                           ? Located(xsd_path, 0, "cannot load the XML schema")
                           : schema_errors.errors().front());
    }
  }
  ErrorCollector collector(file);
  xmlDocPtr doc = ParseForValidation(xml, is_text, name, &collector);
  if (doc != nullptr) {
    xmlSchemaValidCtxtPtr validator = LibXml2().SchemaNewValidCtxt(schema);
    const int status = LibXml2().SchemaValidateDoc(validator, doc);
    LibXml2().SchemaFreeValidCtxt(validator);
    LibXml2().FreeDoc(doc);
    result.valid = status == 0;
  }
  LibXml2().SchemaFree(schema);
  result.errors = collector.errors();
  if (!result.valid && result.errors.empty()) {
    result.errors.push_back(Located(file, 0, "does not validate against " + xsd_path));
  }
  return result;
}

ValidationResult ValidateDtd(const std::string& xml, const std::string& dtd_path,
                             const std::string& catalog_path, bool is_text,
                             const std::string& name) {
  LoadCatalogOnce(catalog_path);
  ValidationResult result;
  const std::string file = is_text ? name : xml;
  xmlDtdPtr dtd = nullptr;
  {
    ErrorCollector dtd_errors(dtd_path);
    dtd = LibXml2().ParseDTD(nullptr, reinterpret_cast<const xmlChar*>(dtd_path.c_str()));
    if (dtd == nullptr) {
      throw InputError(dtd_errors.errors().empty() ? Located(dtd_path, 0, "cannot load the DTD")
                                                   : dtd_errors.errors().front());
    }
  }
  ErrorCollector collector(file);
  xmlDocPtr doc = ParseForValidation(xml, is_text, name, &collector);
  if (doc != nullptr) {
    xmlValidCtxtPtr validator = LibXml2().NewValidCtxt();
    result.valid = LibXml2().ValidateDtd(validator, doc, dtd) == 1;
    LibXml2().FreeValidCtxt(validator);
    LibXml2().FreeDoc(doc);
  }
  LibXml2().FreeDtd(dtd);
  result.errors = collector.errors();
  if (!result.valid && result.errors.empty()) {
    result.errors.push_back(Located(file, 0, "does not validate against " + dtd_path));
  }
  return result;
}

std::string Escape(const std::string& text) {
  std::string result;
  result.reserve(text.size());
  for (char c : text) {
    switch (c) {
      case '&':
        result += "&amp;";
        break;
      case '<':
        result += "&lt;";
        break;
      case '>':
        result += "&gt;";
        break;
      case '"':
        result += "&quot;";
        break;
      case '\'':
        result += "&apos;";
        break;
      default:
        result += c;
    }
  }
  return result;
}

std::vector<double> ParseNumberList(const std::string& text, const std::string& file, int line,
                                    const std::string& what) {
  std::vector<double> values;
  size_t i = 0;
  const size_t n = text.size();
  int token_line = line;
  while (i < n) {
    const char c = text[i];
    if (c == '\n') {
      ++token_line;
      ++i;
      continue;
    }
    if (c == ' ' || c == '\t' || c == '\r' || c == ',' || c == ';') {
      ++i;
      continue;
    }
    size_t j = i;
    while (j < n && !(text[j] == ' ' || text[j] == '\t' || text[j] == '\r' || text[j] == '\n' ||
                      text[j] == ',' || text[j] == ';')) {
      ++j;
    }
    const std::string token = text.substr(i, j - i);
    char* end = nullptr;
    errno = 0;
    const double value = std::strtod(token.c_str(), &end);
    if (end == token.c_str() || *end != '\0' || !std::isfinite(value)) {
      throw InputError(
          Located(file, token_line, what + ": expected a finite number, found '" + token + "'"));
    }
    values.push_back(value);
    i = j;
  }
  return values;
}

double ParseNumber(const std::string& text, const std::string& file, int line,
                   const std::string& what) {
  std::vector<double> values = ParseNumberList(text, file, line, what);
  if (values.size() != 1) {
    throw InputError(Located(file, line, what + ": expected one number, found '" + text + "'"));
  }
  return values[0];
}

void CheckIncreasing(const std::vector<double>& values, const std::string& file,
                     const std::vector<int>& lines, const std::string& what) {
  for (size_t i = 1; i < values.size(); ++i) {
    if (!(values[i] > values[i - 1])) {
      throw InputError(Located(file, lines.size() == 1 ? lines[0] : lines[i],
                               what + ": breakpoints must be strictly increasing; " +
                                   FormatExact(values[i]) + " follows " +
                                   FormatExact(values[i - 1])));
    }
  }
}

void CheckArgumentCount(const std::string& element, int min_args, int max_args, int found,
                        const std::string& file, int line) {
  if (found < min_args || (max_args >= 0 && found > max_args)) {
    throw InputError(Located(file, line,
                             "<" + element + "> takes " + std::to_string(min_args) +
                                 (max_args == min_args ? "" : " or more") + " arguments, found " +
                                 std::to_string(found)));
  }
}

Node RequiredChild(const Node& parent, const char* name, const std::string& file,
                   const std::string& what) {
  Node child = parent.Child(name);
  if (!child) throw InputError(Located(file, parent.line(), what + " without <" + name + ">"));
  return child;
}

std::string FormatExact(double value) {
  char buffer[40];
  for (int digits = 15; digits <= 17; ++digits) {
    std::snprintf(buffer, sizeof(buffer), "%.*g", digits, value);
    if (std::strtod(buffer, nullptr) == value) break;
  }
  return buffer;
}

std::string TrimSpace(const std::string& text) {
  size_t b = 0, e = text.size();
  while (b < e && std::isspace(static_cast<unsigned char>(text[b]))) ++b;
  while (e > b && std::isspace(static_cast<unsigned char>(text[e - 1]))) --e;
  return text.substr(b, e - b);
}

}  // namespace mlid::xml
