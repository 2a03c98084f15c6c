// SPDX-License-Identifier: Apache-2.0
// The expression compiler: resolves the names of parsed expressions and emits them
// as a tape (constant folding, common subexpressions, derivative rows).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <iterator>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <tuple>
#include <unordered_map>
#include <utility>
#include <vector>

#include "expression_ast.h"
#include "expression_tape.h"
#include "mlid/error.h"
#include "mlid/expression.h"

namespace mlid {

namespace {

using internal::Apply;
using internal::Ast;
using internal::Builtin;
using internal::CompiledTable;
using internal::Fail;
using internal::FindBuiltin;
using internal::Function;
using internal::IsBinary;
using internal::IsControl;
using internal::kBuiltins;
using internal::KillsDerivative;
using internal::Node;
using internal::NodeKind;
using internal::Op;
using internal::OpCode;
using internal::ParseExpression;
using internal::Suggest;
using internal::TapeProgram;
using internal::Tok;

constexpr double kPi = 3.14159265358979323846;

OpCode UnaryOpOf(Function f) {
  switch (f) {
    case Function::kSin:
      return OpCode::kSin;
    case Function::kCos:
      return OpCode::kCos;
    case Function::kTan:
      return OpCode::kTan;
    case Function::kAsin:
      return OpCode::kAsin;
    case Function::kAcos:
      return OpCode::kAcos;
    case Function::kAtan:
      return OpCode::kAtan;
    case Function::kExp:
      return OpCode::kExp;
    case Function::kLog:
      return OpCode::kLog;
    case Function::kSqrt:
      return OpCode::kSqrt;
    case Function::kAbs:
      return OpCode::kAbs;
    case Function::kTanh:
      return OpCode::kTanh;
    case Function::kSign:
      return OpCode::kSign;
    default:
      return OpCode::kCopy;
  }
}

struct Symbol {
  enum class Kind { kState, kInput, kParameter, kConstant, kTime, kPi, kTable, kVariable };
  Kind kind;
  int index = 0;
};

const char* KindName(Symbol::Kind kind) {
  switch (kind) {
    case Symbol::Kind::kState:
      return "a state";
    case Symbol::Kind::kInput:
      return "an input";
    case Symbol::Kind::kParameter:
      return "a parameter";
    case Symbol::Kind::kConstant:
      return "a constant";
    case Symbol::Kind::kTime:
      return "the time";
    case Symbol::Kind::kPi:
      return "the number pi";
    case Symbol::Kind::kTable:
      return "a table";
    case Symbol::Kind::kVariable:
      return "a variable";
  }
  return "a name";
}

// Everything the compiler knows: the names in scope and the variables.
struct CompilerData {
  struct Variable {
    std::string name;
    ExpressionText text;
    ExpressionSource name_source;
    Ast ast;
  };

  ModelSignature signature;
  std::vector<InterpolationTable> tables;
  std::unordered_map<std::string, Symbol> symbols;
  std::vector<Variable> variables;

  void Declare(const std::string& name, Symbol symbol, const std::string& what) {
    if (!IsValidIdentifier(name)) {
      throw InputError(what + " name '" + name +
                       "' is not a valid name (a letter or '_' followed by letters, digits, '_')");
    }
    if (IsReservedName(name)) {
      throw InputError(what + " name '" + name + "' is reserved by the expression language");
    }
    const auto [it, inserted] = symbols.emplace(name, symbol);
    if (!inserted) {
      throw InputError(what + " name '" + name + "' is already " + KindName(it->second.kind));
    }
  }

  std::vector<std::string> AllNames(bool functions) const {
    std::vector<std::string> names;
    for (const auto& [name, symbol] : symbols) {
      if ((symbol.kind == Symbol::Kind::kTable) == functions) names.push_back(name);
    }
    if (functions) {
      for (const Builtin& b : kBuiltins) names.push_back(b.name);
    } else {
      names.push_back("t");
      names.push_back("pi");
    }
    std::sort(names.begin(), names.end());
    return names;
  }

  // Checks the names, calls and argument counts of `ast`; variables with index >=
  // `limit` are not yet defined. Appends the variables it uses to `uses`. The walk keeps
  // its own stack (a 15,000-term sum is a tree 15,000 deep) and visits the nodes in the
  // order they are written, so the first error in the text is the one reported.
  void Resolve(const Ast& ast, int root, const ExpressionSource& source, int limit,
               std::vector<int>* uses) const {
    std::vector<int> pending = {root};
    while (!pending.empty()) {
      const Node& n = ast.nodes[pending.back()];
      pending.pop_back();
      ResolveNode(n, source, limit, uses);
      pending.insert(pending.end(), n.args.rbegin(), n.args.rend());
    }
  }

  // The checks of one node, without its arguments.
  void ResolveNode(const Node& n, const ExpressionSource& source, int limit,
                   std::vector<int>* uses) const {
    switch (n.kind) {
      case NodeKind::kName: {
        if (n.name == "t" || n.name == "pi") return;
        if (FindBuiltin(n.name)) {
          Fail(source, n.offset, "'" + n.name + "' is a function; call it as " + n.name + "(...)");
        }
        const auto it = symbols.find(n.name);
        if (it == symbols.end()) {
          Fail(source, n.offset, "unknown name '" + n.name + "'", Suggest(n.name, AllNames(false)));
        }
        const Symbol& s = it->second;
        if (s.kind == Symbol::Kind::kTable) {
          Fail(source, n.offset, "'" + n.name + "' is a table; call it as " + n.name + "(...)");
        }
        if (s.kind == Symbol::Kind::kVariable) {
          if (s.index == limit) {
            Fail(source, n.offset, "variable '" + n.name + "' refers to itself");
          }
          if (s.index > limit) {
            const ExpressionSource& where = variables[s.index].name_source;
            std::string at;
            if (where.line > 0) at = " (line " + std::to_string(where.line) + ")";
            Fail(source, n.offset,
                 "variable '" + n.name + "' is used before its definition" + at +
                     "; a variable may use only variables defined above it");
          }
          uses->push_back(s.index);
        }
        return;
      }
      case NodeKind::kCall: {
        const int count = static_cast<int>(n.args.size());
        if (const Builtin* b = FindBuiltin(n.name)) {
          if (count < b->min_args || (b->max_args >= 0 && count > b->max_args)) {
            std::string expected = std::to_string(b->min_args);
            if (b->max_args < 0) expected = "at least " + expected;
            Fail(source, n.offset,
                 std::string(b->name) + " expects " + expected + " argument" +
                     (b->min_args == 1 && b->max_args == 1 ? "" : "s") + ", found " +
                     std::to_string(count));
          }
          return;
        }
        const auto it = symbols.find(n.name);
        if (it == symbols.end()) {
          Fail(source, n.offset, "unknown function '" + n.name + "'",
               Suggest(n.name, AllNames(true)));
        }
        if (it->second.kind != Symbol::Kind::kTable) {
          Fail(source, n.offset,
               "'" + n.name + "' is " + KindName(it->second.kind) + ", not a function or table");
        }
        const int dims = tables[it->second.index].num_dimensions();
        if (count != dims) {
          Fail(source, n.offset,
               "table '" + n.name + "' has " + std::to_string(dims) + " ax" +
                   (dims == 1 ? "is" : "es") + " and expects " + std::to_string(dims) +
                   " argument" + (dims == 1 ? "" : "s") + ", found " + std::to_string(count));
        }
        return;
      }
      default:
        return;
    }
  }
};

// Emits operations for resolved expressions into a program.
class Codegen {
 public:
  Codegen(const CompilerData& impl, TapeProgram* program) : impl_(impl), p_(*program) {
    const ModelSignature& s = impl.signature;
    p_.nx = s.num_states();
    p_.nu = s.num_inputs();
    p_.np = s.num_parameters();
    p_.nc = s.num_constants();
    p_.num_registers = p_.num_loaded();
    is_literal_.assign(p_.num_registers, 0);
    literal_.assign(p_.num_registers, 0.0);
    for (const auto* names : {&s.states, &s.inputs, &s.parameters, &s.constants}) {
      p_.register_names.insert(p_.register_names.end(), names->begin(), names->end());
    }
    p_.register_names.push_back("t");
    variable_register_.assign(impl.variables.size(), -1);
    for (const InterpolationTable& t : impl.tables) {
      CompiledTable c;
      c.x1 = t.breakpoints[0];
      if (t.num_dimensions() == 2) c.x2 = t.breakpoints[1];
      c.f = t.values;
      c.extrapolation = t.extrapolation;
      p_.tables.push_back(std::move(c));
    }
  }

  void EmitVariable(int index) {
    const CompilerData::Variable& var = impl_.variables[index];
    variable_register_[index] = Emit(var.ast, var.ast.root);
  }

  // The operations of the subtree at `node`. A chain of binary operators (a + b + c ...,
  // a && b && c ...) is a left-deep tree as deep as the chain is long: its left spine is
  // walked in a loop, and only the right operands, whose depth the parser bounds, are
  // emitted recursively. The operations come out in the order of the recursive walk.
  int Emit(const Ast& ast, int node) {
    std::vector<const Node*> spine;
    while (IsChainLink(ast.nodes[node])) {
      spine.push_back(&ast.nodes[node]);
      node = ast.nodes[node].args[0];
    }
    int r = EmitLeaf(ast, ast.nodes[node]);
    for (auto link = spine.rbegin(); link != spine.rend(); ++link) {
      const Node& n = **link;
      r = n.kind == NodeKind::kBinary ? EmitBinary(n.op, r, Emit(ast, n.args[1]))
                                      : EmitLogical(ast, n.kind == NodeKind::kAnd, r, n.args[1]);
    }
    return r;
  }

  // Fixes which registers carry derivative rows, and the columns of z = (x, u, θ)
  // each may depend on, and records them in the operations.
  void Finish() {
    const int nz = p_.nx + p_.nu + p_.np;
    std::vector<std::vector<int>> depends(p_.num_registers);
    for (int i = 0; i < nz; ++i) depends[i] = {i};
    auto merge = [](std::vector<int>* into, const std::vector<int>& from) {
      std::vector<int> merged;
      std::set_union(into->begin(), into->end(), from.begin(), from.end(),
                     std::back_inserter(merged));
      into->swap(merged);
    };
    // A conditional's result is written in both branches: its columns are the union.
    for (const Op& op : p_.ops) {
      if (IsControl(op.code) || KillsDerivative(op.code)) continue;
      merge(&depends[op.dst], depends[op.a]);
      if (IsBinary(op.code)) merge(&depends[op.dst], depends[op.b]);
    }
    p_.row_of_register.assign(p_.num_registers, -1);
    int rows = 0;
    for (int r = 0; r < p_.num_registers; ++r) {
      if (!depends[r].empty()) p_.row_of_register[r] = rows++;
    }
    p_.num_rows = rows;
    for (Op& op : p_.ops) {
      if (IsControl(op.code) || KillsDerivative(op.code)) continue;
      op.row_dst = p_.row_of_register[op.dst];
      if (op.row_dst < 0) continue;
      op.row_a = p_.row_of_register[op.a];
      op.row_b = IsBinary(op.code) ? p_.row_of_register[op.b] : -1;
      op.columns_begin = static_cast<int>(p_.dependency_columns.size());
      p_.dependency_columns.insert(p_.dependency_columns.end(), depends[op.dst].begin(),
                                   depends[op.dst].end());
      op.columns_end = static_cast<int>(p_.dependency_columns.size());
    }
    // sin and cos of one register share a cache (SinCos).
    std::map<int, std::pair<bool, bool>> trigonometric;  // argument: (sin taken, cos taken)
    for (const Op& op : p_.ops) {
      if (op.code == OpCode::kSin) trigonometric[op.a].first = true;
      if (op.code == OpCode::kCos) trigonometric[op.a].second = true;
    }
    std::map<int, int> cache_of;
    for (const auto& [argument, taken] : trigonometric) {
      if (!taken.first || !taken.second) continue;
      cache_of[argument] = p_.num_registers;
      p_.sincos_caches.push_back(p_.num_registers);
      p_.num_registers += 3;
    }
    for (Op& op : p_.ops) {
      if (op.code != OpCode::kSin && op.code != OpCode::kCos) continue;
      const auto cache = cache_of.find(op.a);
      if (cache != cache_of.end()) op.aux = cache->second;
    }
    p_.row_of_register.resize(p_.num_registers, -1);
    // The rows of EvaluateTangent: registers that depend on a state or a parameter.
    const int first_parameter = p_.nx + p_.nu;
    auto has_tangent_row = [&](int r) {
      return !depends[r].empty() &&
             (depends[r].front() < p_.nx || depends[r].back() >= first_parameter);
    };
    p_.tangent_ops.assign(p_.ops.size(), internal::TangentOp());
    for (size_t i = 0; i < p_.ops.size(); ++i) {
      const Op& op = p_.ops[i];
      internal::TangentOp& t = p_.tangent_ops[i];
      if (op.row_dst < 0 || !has_tangent_row(op.dst)) continue;
      t.dst = op.row_dst;
      t.a = op.row_a >= 0 && has_tangent_row(op.a) ? op.row_a : -1;
      t.b = op.row_b >= 0 && has_tangent_row(op.b) ? op.row_b : -1;
      t.chunks_begin = static_cast<int>(p_.tangent_chunks.size());
      for (int c : depends[op.dst]) {
        if (c >= p_.nx && c < first_parameter) continue;  // an input
        const int column = c < p_.nx ? c : c - p_.nu;
        const int chunk = column / internal::kTangentLanes * internal::kTangentLanes;
        if (p_.tangent_chunks.size() == static_cast<size_t>(t.chunks_begin) ||
            p_.tangent_chunks.back() != chunk) {
          p_.tangent_chunks.push_back(chunk);
        }
      }
      t.chunks_end = static_cast<int>(p_.tangent_chunks.size());
    }
  }

 private:
  static bool IsChainLink(const Node& n) {
    return n.kind == NodeKind::kBinary || n.kind == NodeKind::kAnd || n.kind == NodeKind::kOr;
  }

  // A node that is not a chain link.
  int EmitLeaf(const Ast& ast, const Node& n) {
    switch (n.kind) {
      case NodeKind::kNumber:
        return Literal(n.number);
      case NodeKind::kName:
        return NameRegister(n.name);
      case NodeKind::kUnary: {
        const int a = Emit(ast, n.args[0]);
        return EmitOp(n.op == Tok::kMinus ? OpCode::kNeg : OpCode::kNot, a);
      }
      case NodeKind::kConditional:
        return EmitConditional(ast, n.args[0], n.args[1], n.args[2]);
      case NodeKind::kCall:
        return EmitCall(ast, n);
      default:
        break;
    }
    throw std::logic_error("expression compiler: unexpected node");
  }

  int EmitBinary(Tok op, int a, int b) {
    switch (op) {
      case Tok::kPlus:
        return EmitOp(OpCode::kAdd, a, b);
      case Tok::kMinus:
        return EmitOp(OpCode::kSub, a, b);
      case Tok::kStar:
        return EmitOp(OpCode::kMul, a, b);
      case Tok::kSlash:
        return EmitOp(OpCode::kDiv, a, b);
      case Tok::kCaret:
        return EmitPower(a, b);
      case Tok::kLess:
        return EmitOp(OpCode::kLess, a, b);
      case Tok::kLessEqual:
        return EmitOp(OpCode::kLessEqual, a, b);
      case Tok::kGreater:
        return EmitOp(OpCode::kGreater, a, b);
      case Tok::kGreaterEqual:
        return EmitOp(OpCode::kGreaterEqual, a, b);
      case Tok::kEqual:
        return EmitOp(OpCode::kEqual, a, b);
      case Tok::kNotEqual:
        return EmitOp(OpCode::kNotEqual, a, b);
      default:
        break;
    }
    throw std::logic_error("expression compiler: unexpected binary operator");
  }

  int NewRegister() {
    is_literal_.push_back(0);
    literal_.push_back(0.0);
    return p_.num_registers++;
  }

  int Literal(double value) {
    std::uint64_t bits;
    std::memcpy(&bits, &value, sizeof bits);
    const auto it = literal_register_.find(bits);
    if (it != literal_register_.end()) return it->second;
    const int r = NewRegister();
    is_literal_[r] = 1;
    literal_[r] = value;
    p_.literals.emplace_back(r, value);
    literal_register_.emplace(bits, r);
    return r;
  }

  int NameRegister(const std::string& name) {
    if (name == "t") return p_.time_register();
    if (name == "pi") return Literal(kPi);
    const Symbol& s = impl_.symbols.at(name);
    switch (s.kind) {
      case Symbol::Kind::kState:
        return s.index;
      case Symbol::Kind::kInput:
        return p_.nx + s.index;
      case Symbol::Kind::kParameter:
        return p_.nx + p_.nu + s.index;
      case Symbol::Kind::kConstant:
        return p_.nx + p_.nu + p_.np + s.index;
      case Symbol::Kind::kVariable:
        return variable_register_.at(s.index);
      default:
        break;
    }
    throw std::logic_error("expression compiler: '" + name + "' has no register");
  }

  // Emits `code` on a (and b), folding it when all operands are literals.
  int EmitOp(OpCode code, int a, int b = -1, int aux = -1) {
    if (b < 0) b = a;
    if (is_literal_[a] && is_literal_[b]) {
      double pa, pb;
      const double v =
          Apply<false>(code, literal_[a], literal_[b], aux, p_.tables.data(), &pa, &pb);
      if (std::isfinite(v)) return Literal(v);
    }
    if (IsCommutative(code) && b < a) std::swap(a, b);
    const std::tuple<OpCode, int, int, int> key(code, a, b, aux);
    for (auto scope = scopes_.rbegin(); scope != scopes_.rend(); ++scope) {
      const auto it = scope->find(key);
      if (it != scope->end()) return it->second;
    }
    const int dst = NewRegister();
    EmitInto(code, dst, a, b, aux);
    scopes_.back().emplace(key, dst);
    return dst;
  }

  // Common subexpressions: operations already emitted, per conditional scope (an
  // operation inside a branch may be reused only inside that branch).
  static bool IsCommutative(OpCode code) {
    return code == OpCode::kAdd || code == OpCode::kMul || code == OpCode::kEqual ||
           code == OpCode::kNotEqual;
  }
  void EnterScope() { scopes_.emplace_back(); }
  void LeaveScope() { scopes_.pop_back(); }

  void EmitInto(OpCode code, int dst, int a, int b = -1, int aux = -1) {
    Op op;
    op.code = code;
    op.dst = dst;
    op.a = a;
    op.b = b < 0 ? a : b;
    op.aux = aux;
    p_.ops.push_back(op);
  }

  int EmitJump(OpCode code, int condition) {
    Op op;
    op.code = code;
    op.a = condition;
    op.b = condition;
    p_.ops.push_back(op);
    return static_cast<int>(p_.ops.size()) - 1;
  }

  void Land(int jump) { p_.ops[jump].aux = static_cast<int>(p_.ops.size()); }

  int EmitPower(int base, int exponent) {
    if (is_literal_[exponent]) {
      const double e = literal_[exponent];
      if (e == 1.0) return base;
      if (e == 2.0) return EmitOp(OpCode::kSquare, base);
      return EmitOp(OpCode::kPowConst, base, exponent);
    }
    return EmitOp(OpCode::kPow, base, exponent);
  }

  int EmitConditional(const Ast& ast, int condition, int then_node, int else_node) {
    const int c = Emit(ast, condition);
    if (is_literal_[c]) return Emit(ast, literal_[c] != 0.0 ? then_node : else_node);
    const int dst = NewRegister();
    const int to_else = EmitJump(OpCode::kJumpIfZero, c);
    EnterScope();
    EmitInto(OpCode::kCopy, dst, Emit(ast, then_node));
    LeaveScope();
    const int to_end = EmitJump(OpCode::kJump, c);
    Land(to_else);
    EnterScope();
    EmitInto(OpCode::kCopy, dst, Emit(ast, else_node));
    LeaveScope();
    Land(to_end);
    return dst;
  }

  // a && b, a || b with short-circuit evaluation, `a` already emitted; the result is 1
  // or 0.
  int EmitLogical(const Ast& ast, bool is_and, int a, int rhs) {
    if (is_literal_[a]) {
      const bool decided = is_and ? literal_[a] == 0.0 : literal_[a] != 0.0;
      if (decided) return Literal(is_and ? 0.0 : 1.0);
      return EmitOp(OpCode::kBool, Emit(ast, rhs));
    }
    const int dst = NewRegister();
    EmitInto(OpCode::kBool, dst, a);
    const int skip = EmitJump(is_and ? OpCode::kJumpIfZero : OpCode::kJumpIfNonZero, dst);
    EnterScope();
    EmitInto(OpCode::kBool, dst, Emit(ast, rhs));
    LeaveScope();
    Land(skip);
    return dst;
  }

  int EmitCall(const Ast& ast, const Node& n) {
    if (const Builtin* b = FindBuiltin(n.name)) {
      switch (b->function) {
        case Function::kIf:
          return EmitConditional(ast, n.args[0], n.args[1], n.args[2]);
        case Function::kAtan2:
          return EmitOp(OpCode::kAtan2, Emit(ast, n.args[0]), Emit(ast, n.args[1]));
        case Function::kPow:
          return EmitPower(Emit(ast, n.args[0]), Emit(ast, n.args[1]));
        case Function::kMin:
        case Function::kMax: {
          const OpCode code = b->function == Function::kMin ? OpCode::kMin : OpCode::kMax;
          int r = Emit(ast, n.args[0]);
          for (size_t k = 1; k < n.args.size(); ++k) r = EmitOp(code, r, Emit(ast, n.args[k]));
          return r;
        }
        default:
          return EmitOp(UnaryOpOf(b->function), Emit(ast, n.args[0]));
      }
    }
    const int table = impl_.symbols.at(n.name).index;
    if (n.args.size() == 1) return EmitOp(OpCode::kTable1, Emit(ast, n.args[0]), -1, table);
    const int x = Emit(ast, n.args[0]);
    const int y = Emit(ast, n.args[1]);
    return EmitOp(OpCode::kTable2, x, y, table);
  }

  const CompilerData& impl_;
  TapeProgram& p_;
  std::vector<char> is_literal_;
  std::vector<double> literal_;
  std::unordered_map<std::uint64_t, int> literal_register_;
  std::vector<int> variable_register_;
  std::vector<std::map<std::tuple<OpCode, int, int, int>, int>> scopes_ = {{}};
};

}  // namespace

struct ExpressionCompiler::Impl : CompilerData {};

ExpressionCompiler::ExpressionCompiler(ModelSignature signature,
                                       std::vector<InterpolationTable> tables)
    : impl_(std::make_unique<Impl>()) {
  impl_->signature = std::move(signature);
  impl_->tables = std::move(tables);
  const ModelSignature& s = impl_->signature;
  using Kind = Symbol::Kind;
  for (size_t i = 0; i < s.states.size(); ++i)
    impl_->Declare(s.states[i], {Kind::kState, static_cast<int>(i)}, "state");
  for (size_t i = 0; i < s.inputs.size(); ++i)
    impl_->Declare(s.inputs[i], {Kind::kInput, static_cast<int>(i)}, "input");
  for (size_t i = 0; i < s.parameters.size(); ++i)
    impl_->Declare(s.parameters[i], {Kind::kParameter, static_cast<int>(i)}, "parameter");
  for (size_t i = 0; i < s.constants.size(); ++i)
    impl_->Declare(s.constants[i], {Kind::kConstant, static_cast<int>(i)}, "constant");
  for (size_t i = 0; i < impl_->tables.size(); ++i) {
    const InterpolationTable& t = impl_->tables[i];
    t.Validate();
    impl_->Declare(t.name, {Kind::kTable, static_cast<int>(i)}, "table");
  }
}

ExpressionCompiler::~ExpressionCompiler() = default;
ExpressionCompiler::ExpressionCompiler(ExpressionCompiler&&) noexcept = default;
ExpressionCompiler& ExpressionCompiler::operator=(ExpressionCompiler&&) noexcept = default;

const ModelSignature& ExpressionCompiler::signature() const { return impl_->signature; }

void ExpressionCompiler::AddVariable(const std::string& name, const ExpressionText& text,
                                     const ExpressionSource& name_source) {
  auto fail = [&](const std::string& message) {
    throw InputError(Located(name_source.file, name_source.line, message, name_source.column));
  };
  if (!IsValidIdentifier(name)) {
    fail("'" + name +
         "' is not a valid variable name (a letter or '_' followed by letters, digits, '_')");
  }
  if (IsReservedName(name)) {
    fail("variable name '" + name + "' is reserved by the expression language");
  }
  const auto it = impl_->symbols.find(name);
  if (it != impl_->symbols.end()) {
    std::string where;
    if (it->second.kind == Symbol::Kind::kVariable) {
      const ExpressionSource& first = impl_->variables[it->second.index].name_source;
      if (first.line > 0) where = " (line " + std::to_string(first.line) + ")";
    }
    fail("variable '" + name + "' is already defined as " + KindName(it->second.kind) + where);
  }
  Impl::Variable var;
  var.name = name;
  var.text = text;
  var.name_source = name_source;
  var.ast = ParseExpression(var.text.text, var.text.source);
  impl_->symbols.emplace(
      name, Symbol{Symbol::Kind::kVariable, static_cast<int>(impl_->variables.size())});
  impl_->variables.push_back(std::move(var));
}

Tape ExpressionCompiler::Compile(const std::vector<ExpressionText>& results) const {
  const Impl& im = *impl_;
  const int nv = static_cast<int>(im.variables.size());
  std::vector<std::vector<int>> uses(nv);
  for (int j = 0; j < nv; ++j) {
    const Impl::Variable& var = im.variables[j];
    im.Resolve(var.ast, var.ast.root, var.text.source, j, &uses[j]);
  }
  std::vector<Ast> asts;
  std::vector<char> needed(nv, 0);
  for (const ExpressionText& r : results) {
    asts.push_back(ParseExpression(r.text, r.source));
    std::vector<int> used;
    im.Resolve(asts.back(), asts.back().root, r.source, nv, &used);
    for (int j : used) needed[j] = 1;
  }
  for (int j = nv - 1; j >= 0; --j) {
    if (!needed[j]) continue;
    for (int k : uses[j]) needed[k] = 1;
  }

  auto program = std::make_shared<TapeProgram>();
  Codegen codegen(im, program.get());
  for (int j = 0; j < nv; ++j) {
    if (needed[j]) codegen.EmitVariable(j);
  }
  for (const Ast& ast : asts) program->result_registers.push_back(codegen.Emit(ast, ast.root));
  codegen.Finish();
  return Tape(std::move(program));
}

}  // namespace mlid
