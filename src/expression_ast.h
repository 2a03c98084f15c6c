// SPDX-License-Identifier: Apache-2.0
// The syntax tree of one expression: what the parser (src/expression_parser.cc)
// hands to the compiler (src/expression_compiler.cc), with the built-in functions
// both know and the located error messages both throw.
#ifndef MLID_SRC_EXPRESSION_AST_H_
#define MLID_SRC_EXPRESSION_AST_H_

#include <string>
#include <vector>

#include "mlid/expression.h"

namespace mlid {
namespace internal {

enum class Function {
  kSin,
  kCos,
  kTan,
  kAsin,
  kAcos,
  kAtan,
  kAtan2,
  kExp,
  kLog,
  kSqrt,
  kAbs,
  kTanh,
  kSign,
  kPow,
  kMin,
  kMax,
  kIf,
};

struct Builtin {
  const char* name;
  Function function;
  int min_args;
  int max_args;  // -1: unlimited
};

inline constexpr Builtin kBuiltins[] = {
    {"sin", Function::kSin, 1, 1},     {"cos", Function::kCos, 1, 1},
    {"tan", Function::kTan, 1, 1},     {"asin", Function::kAsin, 1, 1},
    {"acos", Function::kAcos, 1, 1},   {"atan", Function::kAtan, 1, 1},
    {"atan2", Function::kAtan2, 2, 2}, {"exp", Function::kExp, 1, 1},
    {"log", Function::kLog, 1, 1},     {"sqrt", Function::kSqrt, 1, 1},
    {"abs", Function::kAbs, 1, 1},     {"tanh", Function::kTanh, 1, 1},
    {"sign", Function::kSign, 1, 1},   {"pow", Function::kPow, 2, 2},
    {"min", Function::kMin, 2, -1},    {"max", Function::kMax, 2, -1},
    {"if", Function::kIf, 3, 3},
};

// The built-in function called `name`, or null.
const Builtin* FindBuiltin(const std::string& name);

enum class Tok {
  kNumber,
  kName,
  kPlus,
  kMinus,
  kStar,
  kSlash,
  kCaret,
  kLeftParen,
  kRightParen,
  kComma,
  kLess,
  kLessEqual,
  kGreater,
  kGreaterEqual,
  kEqual,
  kNotEqual,
  kAnd,
  kOr,
  kNot,
  kQuestion,
  kColon,
  kEnd,
};

enum class NodeKind { kNumber, kName, kUnary, kBinary, kCall, kConditional, kAnd, kOr };

struct Node {
  NodeKind kind = NodeKind::kNumber;
  Tok op = Tok::kEnd;  // kUnary, kBinary
  double number = 0.0;
  std::string name;  // kName, kCall
  std::vector<int> args;
  int offset = 0;  // where the node starts (names) or its operator (others)
};

struct Ast {
  std::vector<Node> nodes;
  int root = -1;
};

// Parses `text` (located by `source` for messages) into a tree. Throws InputError
// for a syntax error; names and calls are checked later, by the compiler.
Ast ParseExpression(const std::string& text, const ExpressionSource& source);

// Throws InputError "file:line:column: message in context" for the character at
// `offset` of the expression located by `source`, followed by `hint`.
[[noreturn]] void Fail(const ExpressionSource& source, int offset, const std::string& message,
                       const std::string& hint = "");

// " (did you mean 'x'?)" listing the closest candidates (up to three), or "".
std::string Suggest(const std::string& name, const std::vector<std::string>& candidates);

}  // namespace internal
}  // namespace mlid

#endif  // MLID_SRC_EXPRESSION_AST_H_
