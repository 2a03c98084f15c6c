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
    const double value =
        (op.code == OpCode::kSin || op.code == OpCode::kCos) && op.aux >= 0
            ? internal::SinCos(op.code, v[op.a], v + op.aux, &pa)
            : Apply<kDerivatives>(op.code, v[op.a], v[op.b], op.aux, tables, &pa, &pb);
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

// The rows of Tape::EvaluateTangent are the x and θ columns of the derivative rows,
// padded to a multiple of kLanes, so that every row operation is a whole number of vector
// operations: AVX2 where the CPU has it (chosen at run time), SSE2 otherwise. Each entry
// is the same expression as in Run<true> (pa · a + pb · b), with no contraction into FMA
// on either path (the clone does not enable it): the same bits.
constexpr int kLanes = internal::kTangentLanes;
typedef double Lanes
    __attribute__((vector_size(kLanes * sizeof(double)), aligned(sizeof(double)), may_alias));

#if defined(__GNUC__) && defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__) && \
    !defined(__clang__)
#define MLID_TANGENT_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define MLID_TANGENT_CLONES
#endif

// As Run<true> over the rows `t` (`width` doubles each) of EvaluateTangent, in the
// chunks of columns each register may depend on (TangentOp); the other entries of a row
// keep the 0 they were created with, as in Run<true>. Registers without a row
// (TangentOp::dst < 0) have partials no one reads: only their values are computed.
MLID_TANGENT_CLONES
bool RunTangent(const TapeProgram& p, double* v, double* t, int width) {
  bool finite = true;
  const Op* ops = p.ops.data();
  const internal::TangentOp* tangent_ops = p.tangent_ops.data();
  const int* chunks = p.tangent_chunks.data();
  const int n = static_cast<int>(p.ops.size());
  const CompiledTable* tables = p.tables.data();
  for (int pc = 0; pc < n; ++pc) {
    const Op& op = ops[pc];
    if (op.code >= kFirstControl) {
      const bool jump = op.code == OpCode::kJump ||
                        (op.code == OpCode::kJumpIfZero ? v[op.a] == 0.0 : v[op.a] != 0.0);
      if (jump) pc = op.aux - 1;
      continue;
    }
    const internal::TangentOp& to = tangent_ops[pc];
    const bool cached_trigonometric =
        (op.code == OpCode::kSin || op.code == OpCode::kCos) && op.aux >= 0;
    if (to.dst < 0) {
      double unused;
      const double value =
          cached_trigonometric
              ? internal::SinCos(op.code, v[op.a], v + op.aux, &unused)
              : Apply<false>(op.code, v[op.a], v[op.b], op.aux, tables, nullptr, nullptr);
      v[op.dst] = value;
      finite &= std::isfinite(value);
      continue;
    }
    double pa = 0.0, pb = 0.0, value;
    const double x = v[op.a];
    if (cached_trigonometric) {
      value = internal::SinCos(op.code, x, v + op.aux, &pa);
    } else if (op.code == OpCode::kDiv && to.b < 0) {
      // Division by a register without a row (a constant): ∂/∂b is not needed.
      value = x / v[op.b];
      pa = 1.0 / v[op.b];
    } else {
      value = Apply<true>(op.code, x, v[op.b], op.aux, tables, &pa, &pb);
    }
    v[op.dst] = value;
    finite &= std::isfinite(value);
    double* r = t + static_cast<ptrdiff_t>(to.dst) * width;
    const int* k = chunks + to.chunks_begin;
    const int* const end = chunks + to.chunks_end;
    const Lanes va = {pa, pa, pa, pa}, vb = {pb, pb, pb, pb};
    if (to.a >= 0) {
      const double* ra = t + static_cast<ptrdiff_t>(to.a) * width;
      if (to.b >= 0) {
        const double* rb = t + static_cast<ptrdiff_t>(to.b) * width;
        for (; k < end; ++k) {
          const Lanes x = *reinterpret_cast<const Lanes*>(ra + *k);
          const Lanes y = *reinterpret_cast<const Lanes*>(rb + *k);
          *reinterpret_cast<Lanes*>(r + *k) = va * x + vb * y;
        }
      } else {
        for (; k < end; ++k) {
          *reinterpret_cast<Lanes*>(r + *k) = va * *reinterpret_cast<const Lanes*>(ra + *k);
        }
      }
    } else if (to.b >= 0) {
      const double* rb = t + static_cast<ptrdiff_t>(to.b) * width;
      for (; k < end; ++k) {
        *reinterpret_cast<Lanes*>(r + *k) = vb * *reinterpret_cast<const Lanes*>(rb + *k);
      }
    } else {
      for (; k < end; ++k) std::fill(r + *k, r + *k + kLanes, 0.0);
    }
  }
  return finite;
}

// R = J_x · X + J_θ · E (ModelEvaluator::Tangent's products, each element summed in its
// order: 0 + Σ_c J(i, c) X(c, d), then + J_θ(i, j) for the parameters j of direction d in
// ascending j), four rows i at a time. `jac` is mp × (nx + np), column-major, mp = m
// rounded up to kLanes with zero rows; `out` is mp × ns.
MLID_TANGENT_CLONES
void TangentProducts(const double* jac, int mp, int nx, int np, const double* x_tangent,
                     const int* parameter_direction, int ns, double* out) {
  for (int d = 0; d < ns; ++d) {
    double* col = out + static_cast<ptrdiff_t>(d) * mp;
    const double* xd = x_tangent + static_cast<ptrdiff_t>(d) * nx;
    for (int i = 0; i < mp; i += kLanes) {
      Lanes acc = {0.0, 0.0, 0.0, 0.0};
      for (int c = 0; c < nx; ++c) {
        const Lanes xb = {xd[c], xd[c], xd[c], xd[c]};
        acc = acc + *reinterpret_cast<const Lanes*>(jac + i + static_cast<ptrdiff_t>(c) * mp) * xb;
      }
      *reinterpret_cast<Lanes*>(col + i) = acc;
    }
  }
  for (int j = 0; j < np; ++j) {
    const int d = parameter_direction[j];
    if (d < 0) continue;
    double* col = out + static_cast<ptrdiff_t>(d) * mp;
    const double* jc = jac + static_cast<ptrdiff_t>(nx + j) * mp;
    for (int i = 0; i < mp; i += kLanes) {
      *reinterpret_cast<Lanes*>(col + i) =
          *reinterpret_cast<const Lanes*>(col + i) + *reinterpret_cast<const Lanes*>(jc + i);
    }
  }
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
  for (int r : program_->sincos_caches) std::fill_n(values_.begin() + r, 3, std::nan(""));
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

bool Tape::EvaluateTangent(const ModelPoint& point, const double* state_tangent,
                           const int* parameter_direction, int num_directions, double* results,
                           double* tangent, TapeWorkspace* workspace) const {
  const TapeProgram& p = *program_;
  if (workspace == nullptr || workspace->program_.get() != &p) {
    throw std::invalid_argument("Tape::EvaluateTangent: the workspace was made for another tape");
  }
  const int nx = p.nx, nu = p.nu, np = p.np, nc = p.nc, ns = num_directions;
  if ((p.nx > 0 && point.state == nullptr) || (p.nu > 0 && point.input == nullptr) ||
      (p.np > 0 && point.parameters == nullptr) || (p.nc > 0 && point.constants == nullptr) ||
      (!p.result_registers.empty() && results == nullptr) ||
      (ns > 0 &&
       ((nx > 0 && state_tangent == nullptr) || (np > 0 && parameter_direction == nullptr) ||
        (!p.result_registers.empty() && tangent == nullptr)))) {
    throw std::invalid_argument("Tape::EvaluateTangent: a required array is null");
  }
  TapeWorkspace& w = *workspace;
  const int nxp = nx + np;
  const int m = static_cast<int>(p.result_registers.size());
  if (w.tangent_rows_.empty() && p.num_rows > 0) {
    // The rows, with the unit seeds of x and θ (rows 0 .. nx-1 and nx+nu .. nx+nu+np-1,
    // see Run) in their columns 0 .. nx+np-1; the inputs' rows stay 0.
    w.tangent_width_ = std::max(kLanes, (nxp + kLanes - 1) / kLanes * kLanes);
    w.tangent_rows_.assign(static_cast<size_t>(p.num_rows) * w.tangent_width_, 0.0);
    for (int i = 0; i < nx; ++i)
      w.tangent_rows_[static_cast<size_t>(i) * w.tangent_width_ + i] = 1.0;
    for (int j = 0; j < np; ++j) {
      w.tangent_rows_[static_cast<size_t>(nx + nu + j) * w.tangent_width_ + nx + j] = 1.0;
    }
    w.jacobian_.assign(static_cast<size_t>((m + kLanes - 1) / kLanes * kLanes) * nxp, 0.0);
  }

  double* v = w.values_.data();
  std::copy(point.state, point.state + nx, v);
  std::copy(point.input, point.input + nu, v + nx);
  std::copy(point.parameters, point.parameters + np, v + nx + nu);
  std::copy(point.constants, point.constants + nc, v + nx + nu + np);
  v[p.time_register()] = point.time_s;
  bool finite = true;
  for (int i = 0; i < p.num_loaded(); ++i) finite &= std::isfinite(v[i]);
  if (!finite) return false;
  const int width = w.tangent_width_;
  const double* t = w.tangent_rows_.data();
  finite =
      p.num_rows > 0 ? RunTangent(p, v, w.tangent_rows_.data(), width) : Run<false>(p, v, nullptr);

  // J = [∂r/∂x, ∂r/∂θ] column-major (mp × (nx + np)), as Evaluate writes it.
  const int mp = (m + kLanes - 1) / kLanes * kLanes;
  double* jac = w.jacobian_.data();
  for (int i = 0; i < m; ++i) {
    const int reg = p.result_registers[i];
    results[i] = v[reg];
    finite &= std::isfinite(results[i]);
    const int row = p.row_of_register.empty() ? -1 : p.row_of_register[reg];
    if (row < 0) {
      for (int c = 0; c < nxp; ++c) jac[i + static_cast<size_t>(c) * mp] = 0.0;
      continue;
    }
    const double* r = t + static_cast<size_t>(row) * width;
    for (int c = 0; c < nxp; ++c) {
      jac[i + static_cast<size_t>(c) * mp] = r[c];
      finite &= std::isfinite(r[c]);
    }
  }
  if (!finite || ns <= 0 || m == 0) return finite;
  if (mp == m) {
    TangentProducts(jac, mp, nx, np, state_tangent, parameter_direction, ns, tangent);
    return true;
  }
  if (w.tangent_products_.size() < static_cast<size_t>(mp) * ns) {
    w.tangent_products_.resize(static_cast<size_t>(mp) * ns);
  }
  double* out = w.tangent_products_.data();
  TangentProducts(jac, mp, nx, np, state_tangent, parameter_direction, ns, out);
  for (int d = 0; d < ns; ++d) {
    std::copy(out + static_cast<size_t>(d) * mp, out + static_cast<size_t>(d) * mp + m,
              tangent + static_cast<size_t>(d) * m);
  }
  return true;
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

  // The tapes' directional mode: no Jacobians formed, no products.
  bool DynamicsTangent(const ModelPoint& point, const double* state_tangent,
                       const int* parameter_direction, int num_directions, double* state_derivative,
                       double* state_derivative_tangent) override {
    return dynamics_.EvaluateTangent(point, state_tangent, parameter_direction, num_directions,
                                     state_derivative, state_derivative_tangent,
                                     &dynamics_workspace_);
  }

  bool OutputsTangent(const ModelPoint& point, const double* state_tangent,
                      const int* parameter_direction, int num_directions, double* output,
                      double* output_tangent) override {
    return outputs_.EvaluateTangent(point, state_tangent, parameter_direction, num_directions,
                                    output, output_tangent, &outputs_workspace_);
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
