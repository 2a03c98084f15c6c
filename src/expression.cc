// SPDX-License-Identifier: Apache-2.0
// The tape's evaluator and the text model built on it; the parser and the compiler
// are in expression_parser.cc and expression_compiler.cc.
#include "mlid/expression.h"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "expression_tape.h"
#include "mlid/error.h"

namespace mlid {

namespace {

using internal::Apply;
using internal::CompiledTable;
using internal::IsBinary;
using internal::IsControl;
using internal::kFirstControl;
using internal::Op;
using internal::OpCode;
using internal::TapeProgram;

const char* OpName(OpCode code) {
  switch (code) {
    case OpCode::kCopy:
      return "copy";
    case OpCode::kNeg:
      return "neg";
    case OpCode::kSquare:
      return "square";
    case OpCode::kSin:
      return "sin";
    case OpCode::kCos:
      return "cos";
    case OpCode::kTan:
      return "tan";
    case OpCode::kAsin:
      return "asin";
    case OpCode::kAcos:
      return "acos";
    case OpCode::kAtan:
      return "atan";
    case OpCode::kExp:
      return "exp";
    case OpCode::kLog:
      return "log";
    case OpCode::kSqrt:
      return "sqrt";
    case OpCode::kAbs:
      return "abs";
    case OpCode::kTanh:
      return "tanh";
    case OpCode::kSign:
      return "sign";
    case OpCode::kNot:
      return "not";
    case OpCode::kBool:
      return "bool";
    case OpCode::kTable1:
      return "table1";
    case OpCode::kAdd:
      return "add";
    case OpCode::kSub:
      return "sub";
    case OpCode::kMul:
      return "mul";
    case OpCode::kDiv:
      return "div";
    case OpCode::kPow:
      return "pow";
    case OpCode::kPowConst:
      return "powc";
    case OpCode::kAtan2:
      return "atan2";
    case OpCode::kMin:
      return "min";
    case OpCode::kMax:
      return "max";
    case OpCode::kLess:
      return "lt";
    case OpCode::kLessEqual:
      return "le";
    case OpCode::kGreater:
      return "gt";
    case OpCode::kGreaterEqual:
      return "ge";
    case OpCode::kEqual:
      return "eq";
    case OpCode::kNotEqual:
      return "ne";
    case OpCode::kTable2:
      return "table2";
    case OpCode::kJump:
      return "jump";
    case OpCode::kJumpIfZero:
      return "jz";
    case OpCode::kJumpIfNonZero:
      return "jnz";
  }
  return "?";
}

// Runs the program over registers `v` (inputs and literals loaded) and, when
// kDerivatives, over derivative rows `d` (stride nx + nu + np). A row is written only
// in the columns its register may depend on, so every other entry keeps the 0 it
// was created with and the rows of x, u, θ keep their unit seeds: no row needs
// clearing or seeding per evaluation, and the work is proportional to the number
// of structurally non-zero partial derivatives. Returns false when an operation
// produced a NaN or an infinity.
template <bool kDerivatives>
bool Run(const TapeProgram& p, double* v, double* d) {
  bool finite = true;
  const Op* ops = p.ops.data();
  const int n = static_cast<int>(p.ops.size());
  const CompiledTable* tables = p.tables.data();
  const int* columns = p.dependency_columns.data();
  const ptrdiff_t stride = p.nx + p.nu + p.np;
  for (int pc = 0; pc < n; ++pc) {
    const Op& op = ops[pc];
    if (op.code >= kFirstControl) {
      const bool jump = op.code == OpCode::kJump ||
                        (op.code == OpCode::kJumpIfZero ? v[op.a] == 0.0 : v[op.a] != 0.0);
      if (jump) pc = op.aux - 1;
      continue;
    }
    double pa = 0.0, pb = 0.0;
    const double value = Apply<kDerivatives>(op.code, v[op.a], v[op.b], op.aux, tables, &pa, &pb);
    v[op.dst] = value;
    finite &= std::isfinite(value);
    if constexpr (kDerivatives) {
      if (op.row_dst < 0) continue;
      double* r = d + op.row_dst * stride;
      const int* k = columns + op.columns_begin;
      const int* const end = columns + op.columns_end;
      if (op.row_a >= 0) {
        const double* ra = d + op.row_a * stride;
        if (op.row_b >= 0) {
          const double* rb = d + op.row_b * stride;
          for (; k < end; ++k) r[*k] = pa * ra[*k] + pb * rb[*k];
        } else {
          for (; k < end; ++k) r[*k] = pa * ra[*k];
        }
      } else if (op.row_b >= 0) {
        const double* rb = d + op.row_b * stride;
        for (; k < end; ++k) r[*k] = pb * rb[*k];
      } else {
        for (; k < end; ++k) r[*k] = 0.0;
      }
    }
  }
  return finite;
}

}  // namespace

void InterpolationTable::Validate() const {
  auto fail = [&](const std::string& message) {
    throw InputError(
        Located(source.file, source.line, "table '" + name + "': " + message, source.column));
  };
  if (!IsValidIdentifier(name)) fail("the name is not a valid identifier");
  const int dims = num_dimensions();
  if (dims != 1 && dims != 2) {
    fail("expected 1 or 2 axes of breakpoints, found " + std::to_string(dims));
  }
  size_t expected = 1;
  for (int axis = 0; axis < dims; ++axis) {
    const std::vector<double>& bp = breakpoints[axis];
    const std::string which = dims == 1 ? "" : " of axis " + std::to_string(axis + 1);
    if (bp.size() < 2) {
      fail("needs at least 2 breakpoints" + which + ", found " + std::to_string(bp.size()));
    }
    for (size_t i = 0; i < bp.size(); ++i) {
      if (!std::isfinite(bp[i]))
        fail("breakpoint " + std::to_string(i + 1) + which + " is not finite");
      if (i > 0 && !(bp[i] > bp[i - 1])) {
        std::ostringstream m;
        m.precision(17);
        m << "breakpoints" << which << " must be strictly increasing, but breakpoint " << i + 1
          << " (" << bp[i] << ") follows " << bp[i - 1];
        fail(m.str());
      }
    }
    expected *= bp.size();
  }
  if (values.size() != expected) {
    fail("expected " + std::to_string(expected) + " values for its breakpoints, found " +
         std::to_string(values.size()));
  }
  for (size_t i = 0; i < values.size(); ++i) {
    if (!std::isfinite(values[i])) fail("value " + std::to_string(i + 1) + " is not finite");
  }
}

// ---------------------------------------------------------------------------------
// Tape and workspace.

Tape::Tape() : program_(std::make_shared<TapeProgram>()) {}
Tape::Tape(std::shared_ptr<const TapeProgram> program) : program_(std::move(program)) {}

int Tape::num_results() const { return static_cast<int>(program_->result_registers.size()); }
int Tape::num_states() const { return program_->nx; }
int Tape::num_inputs() const { return program_->nu; }
int Tape::num_parameters() const { return program_->np; }
int Tape::num_constants() const { return program_->nc; }
int Tape::num_operations() const { return static_cast<int>(program_->ops.size()); }
int Tape::num_registers() const { return program_->num_registers; }
int Tape::num_derivative_rows() const { return program_->num_rows; }

std::string Tape::Listing() const {
  const TapeProgram& p = *program_;
  std::ostringstream out;
  out.precision(17);
  auto reg = [&](int r) {
    std::string s = "r" + std::to_string(r);
    if (r < static_cast<int>(p.register_names.size())) s += "(" + p.register_names[r] + ")";
    return s;
  };
  for (const auto& [r, value] : p.literals) out << "      " << reg(r) << " = " << value << "\n";
  for (size_t pc = 0; pc < p.ops.size(); ++pc) {
    const Op& op = p.ops[pc];
    out.width(4);
    out << pc << ": ";
    if (IsControl(op.code)) {
      out << OpName(op.code);
      if (op.code != OpCode::kJump) out << " " << reg(op.a);
      out << " -> " << op.aux << "\n";
      continue;
    }
    out << reg(op.dst) << " = " << OpName(op.code) << " " << reg(op.a);
    if (IsBinary(op.code)) out << ", " << reg(op.b);
    if (op.code == OpCode::kTable1 || op.code == OpCode::kTable2)
      out << " [table " << op.aux << "]";
    if (op.row_dst >= 0) out << "   ; d-row " << op.row_dst;
    out << "\n";
  }
  for (size_t i = 0; i < p.result_registers.size(); ++i) {
    out << "result " << i << " = " << reg(p.result_registers[i]) << "\n";
  }
  return out.str();
}

TapeWorkspace::TapeWorkspace(const Tape& tape)
    : program_(tape.program_),
      values_(program_->num_registers, 0.0),
      derivatives_(
          static_cast<size_t>(program_->num_rows) * (program_->nx + program_->nu + program_->np),
          0.0) {
  for (const auto& [r, value] : program_->literals) values_[r] = value;
  // Unit seeds of the rows of x, u, θ (rows 0 .. nx+nu+np-1); see Run.
  const int nz = program_->nx + program_->nu + program_->np;
  for (int i = 0; i < nz; ++i) derivatives_[static_cast<size_t>(i) * nz + i] = 1.0;
}

bool Tape::Evaluate(const ModelPoint& point, double* results, const ModelJacobians& jacobians,
                    TapeWorkspace* workspace) const {
  const TapeProgram& p = *program_;
  if (workspace == nullptr || workspace->program_.get() != &p) {
    throw std::invalid_argument("Tape::Evaluate: the workspace was made for another tape");
  }
  if ((p.nx > 0 && point.state == nullptr) || (p.nu > 0 && point.input == nullptr) ||
      (p.np > 0 && point.parameters == nullptr) || (p.nc > 0 && point.constants == nullptr) ||
      (!p.result_registers.empty() && results == nullptr)) {
    throw std::invalid_argument("Tape::Evaluate: a required array of the point is null");
  }
  double* v = workspace->values_.data();
  const int nx = p.nx, nu = p.nu, np = p.np, nc = p.nc;
  std::copy(point.state, point.state + nx, v);
  std::copy(point.input, point.input + nu, v + nx);
  std::copy(point.parameters, point.parameters + np, v + nx + nu);
  std::copy(point.constants, point.constants + nc, v + nx + nu + np);
  v[p.time_register()] = point.time_s;
  bool finite = true;
  for (int i = 0; i < p.num_loaded(); ++i) finite &= std::isfinite(v[i]);
  if (!finite) return false;

  const int m = static_cast<int>(p.result_registers.size());
  if (!jacobians.any()) {
    finite = Run<false>(p, v, nullptr);
    for (int i = 0; i < m; ++i) {
      results[i] = v[p.result_registers[i]];
      finite &= std::isfinite(results[i]);
    }
    return finite;
  }

  double* d = workspace->derivatives_.data();
  finite = Run<true>(p, v, d);

  auto write_block = [&](double* jacobian, int offset, int columns) {
    if (jacobian == nullptr) return;
    for (int i = 0; i < m; ++i) {
      const int row = p.row_of_register[p.result_registers[i]];
      if (row < 0) {
        for (int j = 0; j < columns; ++j) jacobian[i + static_cast<size_t>(j) * m] = 0.0;
        continue;
      }
      const double* r = d + static_cast<size_t>(row) * (nx + nu + np) + offset;
      for (int j = 0; j < columns; ++j) {
        jacobian[i + static_cast<size_t>(j) * m] = r[j];
        finite &= std::isfinite(r[j]);
      }
    }
  };
  write_block(jacobians.wrt_state, 0, nx);
  write_block(jacobians.wrt_input, nx, nu);
  write_block(jacobians.wrt_parameters, nx + nu, np);
  for (int i = 0; i < m; ++i) {
    results[i] = v[p.result_registers[i]];
    finite &= std::isfinite(results[i]);
  }
  return finite;
}

// ---------------------------------------------------------------------------------
// TextModel.

namespace {

class TextModelEvaluator : public ModelEvaluator {
 public:
  TextModelEvaluator(Tape dynamics, Tape outputs)
      : dynamics_(std::move(dynamics)),
        outputs_(std::move(outputs)),
        dynamics_workspace_(dynamics_),
        outputs_workspace_(outputs_) {}

  bool Dynamics(const ModelPoint& point, double* state_derivative,
                const ModelJacobians& jacobians) override {
    return dynamics_.Evaluate(point, state_derivative, jacobians, &dynamics_workspace_);
  }

  bool Outputs(const ModelPoint& point, double* output, const ModelJacobians& jacobians) override {
    return outputs_.Evaluate(point, output, jacobians, &outputs_workspace_);
  }

 private:
  Tape dynamics_;
  Tape outputs_;
  TapeWorkspace dynamics_workspace_;
  TapeWorkspace outputs_workspace_;
};

}  // namespace

TextModel::TextModel(ModelSignature signature, Tape dynamics, Tape outputs)
    : signature_(std::move(signature)),
      dynamics_(std::move(dynamics)),
      outputs_(std::move(outputs)) {
  for (const Tape* tape : {&dynamics_, &outputs_}) {
    if (tape->num_states() != signature_.num_states() ||
        tape->num_inputs() != signature_.num_inputs() ||
        tape->num_parameters() != signature_.num_parameters() ||
        tape->num_constants() != signature_.num_constants()) {
      throw std::invalid_argument("TextModel: a tape was compiled for another signature");
    }
  }
  if (dynamics_.num_results() != signature_.num_states()) {
    throw std::invalid_argument("TextModel: the dynamics tape has " +
                                std::to_string(dynamics_.num_results()) + " results for " +
                                std::to_string(signature_.num_states()) + " states");
  }
  if (outputs_.num_results() != signature_.num_outputs()) {
    throw std::invalid_argument("TextModel: the outputs tape has " +
                                std::to_string(outputs_.num_results()) + " results for " +
                                std::to_string(signature_.num_outputs()) + " outputs");
  }
}

std::unique_ptr<ModelEvaluator> TextModel::NewEvaluator() const {
  return std::make_unique<TextModelEvaluator>(dynamics_, outputs_);
}

}  // namespace mlid
