// SPDX-License-Identifier: Apache-2.0
// The lexer and parser of the expression language, and its located messages.
#include <algorithm>
#include <charconv>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include "expression_ast.h"
#include "mlid/error.h"
#include "mlid/expression.h"

namespace mlid {
namespace internal {

const Builtin* FindBuiltin(const std::string& name) {
  for (const Builtin& b : kBuiltins) {
    if (name == b.name) return &b;
  }
  return nullptr;
}

// ---------------------------------------------------------------------------------
// Messages.

namespace {

std::pair<int, int> PositionOf(const ExpressionSource& source, int offset) {
  if (!source.positions.empty()) {
    const int n = static_cast<int>(source.positions.size());
    if (offset < n) return source.positions[std::max(offset, 0)];
    const std::pair<int, int> last = source.positions.back();
    return {last.first, last.second + (offset - n + 1)};
  }
  if (source.line <= 0) return {0, 0};
  return {source.line, source.column > 0 ? source.column + offset : 0};
}

int EditDistance(const std::string& a, const std::string& b) {
  std::vector<int> row(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) row[j] = static_cast<int>(j);
  for (size_t i = 1; i <= a.size(); ++i) {
    int diagonal = row[0];
    row[0] = static_cast<int>(i);
    for (size_t j = 1; j <= b.size(); ++j) {
      const int up = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diagonal + (a[i - 1] == b[j - 1] ? 0 : 1)});
      diagonal = up;
    }
  }
  return row[b.size()];
}

}  // namespace

[[noreturn]] void Fail(const ExpressionSource& source, int offset, const std::string& message,
                       const std::string& hint) {
  const std::pair<int, int> at = PositionOf(source, offset);
  std::string text = message;
  if (!source.context.empty()) text += " in " + source.context;
  if (at.first <= 0) text += " (at character " + std::to_string(offset + 1) + ")";
  text += hint;
  throw InputError(Located(source.file, at.first, text, at.second));
}

// " (did you mean 'x'?)" listing the closest candidates (up to three), or "".
std::string Suggest(const std::string& name, const std::vector<std::string>& candidates) {
  const int limit = name.size() >= 4 ? 2 : 1;
  int best = limit + 1;
  std::vector<std::string> closest;
  for (const std::string& c : candidates) {
    const int d = EditDistance(name, c);
    if (d < best) {
      best = d;
      closest.clear();
    }
    if (d == best && closest.size() < 3) closest.push_back(c);
  }
  if (closest.empty()) return "";
  std::string list;
  for (size_t i = 0; i < closest.size(); ++i) {
    list += (i == 0 ? "" : (i + 1 == closest.size() ? " or " : ", ")) + ("'" + closest[i] + "'");
  }
  return " (did you mean " + list + "?)";
}

// ---------------------------------------------------------------------------------
// Lexer and parser.

namespace {

struct Token {
  Tok kind = Tok::kEnd;
  int begin = 0;
  int end = 0;
  double number = 0.0;
};

bool IsNameStart(char c) { return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || c == '_'; }
bool IsNameChar(char c) { return IsNameStart(c) || (c >= '0' && c <= '9'); }
bool IsDigit(char c) { return c >= '0' && c <= '9'; }

class Parser {
 public:
  Parser(const std::string& text, const ExpressionSource& source) : text_(text), source_(source) {}

  Ast Parse() {
    Next();
    if (token_.kind == Tok::kEnd) Fail(source_, 0, "empty expression");
    ast_.root = ParseExpression();
    if (token_.kind != Tok::kEnd) {
      Fail(source_, token_.begin,
           "unexpected " + Describe(token_) + " after a complete expression (missing operator?)");
    }
    return std::move(ast_);
  }

 private:
  // Parentheses, unary operators, '?' branches and '^' (right-associative) each nest one
  // level; a chain of '+', '*', '&&', ... does not (it is parsed, and compiled, as a loop).
  static constexpr int kMaxDepth = 200;

  void Enter() {
    if (++depth_ > kMaxDepth) {
      Fail(source_, token_.begin,
           "expression nested too deeply (more than " + std::to_string(kMaxDepth) +
               " levels of parentheses, unary operators, '?' and '^')");
    }
  }

  std::string Describe(const Token& t) const {
    if (t.kind == Tok::kEnd) return "end of expression";
    const std::string s = text_.substr(t.begin, t.end - t.begin);
    if (t.kind == Tok::kName) return "name '" + s + "'";
    if (t.kind == Tok::kNumber) return "number '" + s + "'";
    return "'" + s + "'";
  }

  void Next() {
    const int n = static_cast<int>(text_.size());
    int i = pos_;
    while (i < n && (text_[i] == ' ' || text_[i] == '\t' || text_[i] == '\n' || text_[i] == '\r')) {
      ++i;
    }
    token_ = Token();
    token_.begin = i;
    if (i >= n) {
      token_.kind = Tok::kEnd;
      token_.end = pos_ = n;
      return;
    }
    const char c = text_[i];
    const char c1 = i + 1 < n ? text_[i + 1] : '\0';
    auto single = [&](Tok kind, int length) {
      token_.kind = kind;
      token_.end = pos_ = i + length;
    };
    if (IsDigit(c) || (c == '.' && IsDigit(c1))) {
      int j = i;
      while (j < n && IsDigit(text_[j])) ++j;
      if (j < n && text_[j] == '.') {
        ++j;
        while (j < n && IsDigit(text_[j])) ++j;
      }
      if (j < n && (text_[j] == 'e' || text_[j] == 'E')) {
        int k = j + 1;
        if (k < n && (text_[k] == '+' || text_[k] == '-')) ++k;
        if (k >= n || !IsDigit(text_[k])) {
          Fail(source_, i,
               "malformed number '" + text_.substr(i, k - i) + "' (exponent without digits)");
        }
        while (k < n && IsDigit(text_[k])) ++k;
        j = k;
      }
      double value = 0.0;
      const auto result = std::from_chars(text_.data() + i, text_.data() + j, value);
      if (result.ec != std::errc() || result.ptr != text_.data() + j || !std::isfinite(value)) {
        Fail(source_, i, "number '" + text_.substr(i, j - i) + "' is not a finite double");
      }
      token_.kind = Tok::kNumber;
      token_.number = value;
      token_.end = pos_ = j;
      return;
    }
    if (IsNameStart(c)) {
      int j = i;
      while (j < n && IsNameChar(text_[j])) ++j;
      token_.kind = Tok::kName;
      token_.end = pos_ = j;
      return;
    }
    switch (c) {
      case '+':
        return single(Tok::kPlus, 1);
      case '-':
        return single(Tok::kMinus, 1);
      case '*':
        if (c1 == '*') Fail(source_, i, "'**' is not an operator; write '^' for a power");
        return single(Tok::kStar, 1);
      case '/':
        return single(Tok::kSlash, 1);
      case '^':
        return single(Tok::kCaret, 1);
      case '(':
        return single(Tok::kLeftParen, 1);
      case ')':
        return single(Tok::kRightParen, 1);
      case ',':
        return single(Tok::kComma, 1);
      case '?':
        return single(Tok::kQuestion, 1);
      case ':':
        return single(Tok::kColon, 1);
      case '<':
        return c1 == '=' ? single(Tok::kLessEqual, 2) : single(Tok::kLess, 1);
      case '>':
        return c1 == '=' ? single(Tok::kGreaterEqual, 2) : single(Tok::kGreater, 1);
      case '=':
        if (c1 == '=') return single(Tok::kEqual, 2);
        Fail(source_, i, "unexpected '=' (write '==' to compare)");
      case '!':
        return c1 == '=' ? single(Tok::kNotEqual, 2) : single(Tok::kNot, 1);
      case '&':
        if (c1 == '&') return single(Tok::kAnd, 2);
        Fail(source_, i, "unexpected '&' (write '&&' for a logical and)");
      case '|':
        if (c1 == '|') return single(Tok::kOr, 2);
        Fail(source_, i, "unexpected '|' (write '||' for a logical or)");
      default:
        break;
    }
    const unsigned char uc = static_cast<unsigned char>(c);
    if (uc >= 0x80) {
      Fail(source_, i, "unexpected non-ASCII character (names are ASCII letters, digits, '_')");
    }
    Fail(source_, i, std::string("unexpected character '") + c + "'");
  }

  int Add(Node node) {
    ast_.nodes.push_back(std::move(node));
    return static_cast<int>(ast_.nodes.size()) - 1;
  }
  int AddUnary(Tok op, int offset, int operand) {
    Node n;
    n.kind = NodeKind::kUnary;
    n.op = op;
    n.offset = offset;
    n.args = {operand};
    return Add(std::move(n));
  }
  int AddBinary(NodeKind kind, Tok op, int offset, int lhs, int rhs) {
    Node n;
    n.kind = kind;
    n.op = op;
    n.offset = offset;
    n.args = {lhs, rhs};
    return Add(std::move(n));
  }

  void Expect(Tok kind, const std::string& what) {
    if (token_.kind != kind) {
      Fail(source_, token_.begin, "expected " + what + ", found " + Describe(token_));
    }
    Next();
  }

  std::string ColumnOf(int offset) const {
    const std::pair<int, int> at = PositionOf(source_, offset);
    if (at.first > 0 && at.second > 0) {
      return "line " + std::to_string(at.first) + ", column " + std::to_string(at.second);
    }
    return "character " + std::to_string(offset + 1);
  }

  int ParseExpression() {
    Enter();
    const int condition = ParseOr();
    int result = condition;
    if (token_.kind == Tok::kQuestion) {
      const int offset = token_.begin;
      Next();
      const int then_value = ParseExpression();
      if (token_.kind != Tok::kColon) {
        Fail(source_, token_.begin,
             "expected ':' of the '?' at " + ColumnOf(offset) + ", found " + Describe(token_));
      }
      Next();
      const int else_value = ParseExpression();
      Node n;
      n.kind = NodeKind::kConditional;
      n.offset = offset;
      n.args = {condition, then_value, else_value};
      result = Add(std::move(n));
    }
    --depth_;
    return result;
  }

  int ParseOr() {
    int lhs = ParseAnd();
    while (token_.kind == Tok::kOr) {
      const int offset = token_.begin;
      Next();
      lhs = AddBinary(NodeKind::kOr, Tok::kOr, offset, lhs, ParseAnd());
    }
    return lhs;
  }

  int ParseAnd() {
    int lhs = ParseEquality();
    while (token_.kind == Tok::kAnd) {
      const int offset = token_.begin;
      Next();
      lhs = AddBinary(NodeKind::kAnd, Tok::kAnd, offset, lhs, ParseEquality());
    }
    return lhs;
  }

  static bool IsEquality(Tok t) { return t == Tok::kEqual || t == Tok::kNotEqual; }
  static bool IsRelation(Tok t) {
    return t == Tok::kLess || t == Tok::kLessEqual || t == Tok::kGreater || t == Tok::kGreaterEqual;
  }

  int ParseEquality() {
    int lhs = ParseRelation();
    if (IsEquality(token_.kind)) {
      const Token op = token_;
      Next();
      lhs = AddBinary(NodeKind::kBinary, op.kind, op.begin, lhs, ParseRelation());
      if (IsEquality(token_.kind)) {
        Fail(source_, token_.begin, "chained comparison; use parentheses and '&&'");
      }
    }
    return lhs;
  }

  int ParseRelation() {
    int lhs = ParseSum();
    if (IsRelation(token_.kind)) {
      const Token op = token_;
      Next();
      lhs = AddBinary(NodeKind::kBinary, op.kind, op.begin, lhs, ParseSum());
      if (IsRelation(token_.kind)) {
        Fail(source_, token_.begin,
             "chained comparison; write (a < b) && (b < c) for a range test");
      }
    }
    return lhs;
  }

  int ParseSum() {
    int lhs = ParseProduct();
    while (token_.kind == Tok::kPlus || token_.kind == Tok::kMinus) {
      const Token op = token_;
      Next();
      lhs = AddBinary(NodeKind::kBinary, op.kind, op.begin, lhs, ParseProduct());
    }
    return lhs;
  }

  int ParseProduct() {
    int lhs = ParseUnary();
    while (token_.kind == Tok::kStar || token_.kind == Tok::kSlash) {
      const Token op = token_;
      Next();
      lhs = AddBinary(NodeKind::kBinary, op.kind, op.begin, lhs, ParseUnary());
    }
    return lhs;
  }

  int ParseUnary() {
    if (token_.kind == Tok::kMinus || token_.kind == Tok::kPlus || token_.kind == Tok::kNot) {
      Enter();
      const Token op = token_;
      Next();
      const int operand = ParseUnary();
      --depth_;
      if (op.kind == Tok::kPlus) return operand;
      return AddUnary(op.kind, op.begin, operand);
    }
    return ParsePower();
  }

  int ParsePower() {
    const int base = ParsePrimary();
    if (token_.kind != Tok::kCaret) return base;
    const int offset = token_.begin;
    Enter();
    Next();
    const int exponent = ParseUnary();
    --depth_;
    return AddBinary(NodeKind::kBinary, Tok::kCaret, offset, base, exponent);
  }

  int ParsePrimary() {
    const Token t = token_;
    switch (t.kind) {
      case Tok::kNumber: {
        Next();
        Node n;
        n.kind = NodeKind::kNumber;
        n.number = t.number;
        n.offset = t.begin;
        return Add(std::move(n));
      }
      case Tok::kName: {
        Next();
        Node n;
        n.kind = NodeKind::kName;
        n.name = text_.substr(t.begin, t.end - t.begin);
        n.offset = t.begin;
        if (token_.kind != Tok::kLeftParen) return Add(std::move(n));
        n.kind = NodeKind::kCall;
        const int open = token_.begin;
        Next();
        if (token_.kind != Tok::kRightParen) {
          while (true) {
            n.args.push_back(ParseExpression());
            if (token_.kind == Tok::kComma) {
              Next();
              continue;
            }
            if (token_.kind == Tok::kRightParen) break;
            Fail(source_, token_.begin,
                 "expected ',' or ')' to close the '(' of " + n.name + " at " + ColumnOf(open) +
                     ", found " + Describe(token_));
          }
        }
        Next();
        return Add(std::move(n));
      }
      case Tok::kLeftParen: {
        Next();
        const int inner = ParseExpression();
        if (token_.kind != Tok::kRightParen) {
          Fail(source_, token_.begin,
               "expected ')' to close the '(' at " + ColumnOf(t.begin) + ", found " +
                   Describe(token_));
        }
        Next();
        return inner;
      }
      default:
        Fail(source_, t.begin, "expected a number, a name or '(', found " + Describe(t));
    }
  }

  const std::string& text_;
  const ExpressionSource& source_;
  Ast ast_;
  Token token_;
  int pos_ = 0;
  int depth_ = 0;
};

}  // namespace

Ast ParseExpression(const std::string& text, const ExpressionSource& source) {
  return Parser(text, source).Parse();
}

}  // namespace internal

// ---------------------------------------------------------------------------------
// Public helpers.

bool IsValidIdentifier(const std::string& name) {
  if (name.empty() || !internal::IsNameStart(name[0])) return false;
  return std::all_of(name.begin(), name.end(), internal::IsNameChar);
}

bool IsReservedName(const std::string& name) {
  return name == "t" || name == "pi" || internal::FindBuiltin(name) != nullptr;
}

}  // namespace mlid
