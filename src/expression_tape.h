// SPDX-License-Identifier: Apache-2.0
// The tape's program and the semantics of its operations: shared by the compiler
// (src/expression_compiler.cc, which folds constants with Apply) and the evaluator
// (src/expression.cc), so that the two cannot disagree.
#ifndef MLID_SRC_EXPRESSION_TAPE_H_
#define MLID_SRC_EXPRESSION_TAPE_H_

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>
#include <utility>
#include <vector>

#include "mlid/expression.h"

namespace mlid {
namespace internal {

// Operation codes. Operands are registers a (and b); unary operations store b = a
// so that the evaluation loop may read both without a branch.
enum class OpCode : std::uint8_t {
  // Unary.
  kCopy,
  kNeg,
  kSquare,
  kSin,
  kCos,
  kTan,
  kAsin,
  kAcos,
  kAtan,
  kExp,
  kLog,
  kSqrt,
  kAbs,
  kTanh,
  kSign,
  kNot,
  kBool,
  kTable1,
  // Binary.
  kAdd,
  kSub,
  kMul,
  kDiv,
  kPow,
  kPowConst,  // exponent does not depend on x, u, θ: no ∂/∂exponent
  kAtan2,
  kMin,
  kMax,
  kLess,
  kLessEqual,
  kGreater,
  kGreaterEqual,
  kEqual,
  kNotEqual,
  kTable2,
  // Control flow (forward jumps only); `aux` is the target operation.
  kJump,
  kJumpIfZero,
  kJumpIfNonZero,
};

constexpr OpCode kFirstBinary = OpCode::kAdd;
constexpr OpCode kFirstControl = OpCode::kJump;

struct Op {
  OpCode code;
  int dst = -1;
  int a = 0;
  int b = 0;
  // Table index, jump target, or for sin and cos of a register whose sine and cosine are
  // both taken, the first of three registers caching (argument, sin, cos): see SinCos.
  int aux = -1;
  // Derivative rows of dst, a and b; -1 where the register does not depend on
  // (x, u, θ) or the operand does not exist.
  int row_dst = -1;
  int row_a = -1;
  int row_b = -1;
  // The columns of z = (x, u, θ) on which dst may depend:
  // dependency_columns[columns_begin, columns_end).
  int columns_begin = 0;
  int columns_end = 0;
};

// The rows of Tape::EvaluateTangent: the derivative rows restricted to the columns of x
// and θ (the inputs are not varied), z' = (x, θ), in chunks of kTangentLanes columns (the
// last one padded), so that a row operation is a whole number of vector operations. An
// operation writes the chunks holding a column its register may depend on,
// tangent_chunks[chunks_begin, chunks_end), every other entry of its row staying 0. A
// register that depends on neither a state nor a parameter has no row (-1).
constexpr int kTangentLanes = 4;

struct TangentOp {
  int dst = -1;
  int a = -1;
  int b = -1;
  int chunks_begin = 0;
  int chunks_end = 0;
};

struct CompiledTable {
  std::vector<double> x1, x2;  // breakpoints (x2 empty for 1-D)
  std::vector<double> f;       // values, row-major
  TableExtrapolation extrapolation = TableExtrapolation::kClamp;
};

struct TapeProgram {
  int nx = 0, nu = 0, np = 0, nc = 0;
  int num_registers = 1;  // the time register at least
  std::vector<Op> ops;
  std::vector<std::pair<int, double>> literals;  // register, value
  std::vector<int> result_registers;
  std::vector<int> row_of_register;  // -1 when inactive
  int num_rows = 0;
  std::vector<int> dependency_columns;
  std::vector<TangentOp> tangent_ops;   // parallel to ops
  std::vector<int> tangent_chunks;      // first columns of chunks, multiples of kTangentLanes
  std::vector<int> tangent_parameters;  // parameter indices 0 .. np-1
  std::vector<CompiledTable> tables;
  std::vector<int> sincos_caches;  // the first registers of the (argument, sin, cos) caches
  std::vector<std::string> register_names;  // for Listing()

  int num_loaded() const { return nx + nu + np + nc + 1; }
  int time_register() const { return nx + nu + np + nc; }
};

// The evaluation loop must inline the per-operation switch (a call per operation
// costs as much as the arithmetic).
#if defined(__GNUC__) || defined(__clang__)
#define MLID_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define MLID_ALWAYS_INLINE inline
#endif

inline bool IsBinary(OpCode code) { return code >= kFirstBinary && code < kFirstControl; }
inline bool IsControl(OpCode code) { return code >= kFirstControl; }

// Operations whose result has derivative 0 everywhere it has one.
inline bool KillsDerivative(OpCode code) {
  switch (code) {
    case OpCode::kSign:
    case OpCode::kNot:
    case OpCode::kBool:
    case OpCode::kLess:
    case OpCode::kLessEqual:
    case OpCode::kGreater:
    case OpCode::kGreaterEqual:
    case OpCode::kEqual:
    case OpCode::kNotEqual:
      return true;
    default:
      return false;
  }
}

// ---------------------------------------------------------------------------------
// Tables.

// The cell i (0 <= i <= n-2) with bp[i] <= x < bp[i+1]; the last cell also holds
// bp[n-1]. x must lie in [bp[0], bp[n-1]] or beyond the end cells.
inline int FindCell(const double* bp, int n, double x) {
  if (x < bp[1]) return 0;
  if (x >= bp[n - 2]) return n - 2;
  return static_cast<int>(std::upper_bound(bp + 1, bp + n - 1, x) - bp) - 1;
}

// Fraction r of x in its cell and dr/dx. False for NaN or a refused extrapolation.
inline bool LocateOnAxis(const std::vector<double>& axis, double x, TableExtrapolation mode,
                         int* cell, double* r, double* dr_dx) {
  if (std::isnan(x)) return false;
  const int n = static_cast<int>(axis.size());
  const double* bp = axis.data();
  double xe = x;
  bool moves = true;
  if (x < bp[0] || x > bp[n - 1]) {
    if (mode == TableExtrapolation::kError) return false;
    if (mode == TableExtrapolation::kClamp) {
      xe = x < bp[0] ? bp[0] : bp[n - 1];
      moves = false;
    }
  }
  const int i = FindCell(bp, n, xe);
  const double h = bp[i + 1] - bp[i];
  *cell = i;
  *r = (xe - bp[i]) / h;
  *dr_dx = moves ? 1.0 / h : 0.0;
  return true;
}

inline double Interpolate1(const CompiledTable& t, double x, double* slope) {
  int i;
  double r, dr;
  if (!LocateOnAxis(t.x1, x, t.extrapolation, &i, &r, &dr)) return std::nan("");
  const double f0 = t.f[i], f1 = t.f[i + 1];
  *slope = (f1 - f0) * dr;
  return f0 + r * (f1 - f0);
}

inline double Interpolate2(const CompiledTable& t, double x, double y, double* px, double* py) {
  int i, j;
  double r, s, dr, ds;
  if (!LocateOnAxis(t.x1, x, t.extrapolation, &i, &r, &dr) ||
      !LocateOnAxis(t.x2, y, t.extrapolation, &j, &s, &ds)) {
    return std::nan("");
  }
  const size_t n2 = t.x2.size();
  const double f00 = t.f[i * n2 + j], f01 = t.f[i * n2 + j + 1];
  const double f10 = t.f[(i + 1) * n2 + j], f11 = t.f[(i + 1) * n2 + j + 1];
  *px = dr * ((1 - s) * (f10 - f00) + s * (f11 - f01));
  *py = ds * ((1 - r) * (f01 - f00) + r * (f11 - f10));
  return (1 - r) * ((1 - s) * f00 + s * f01) + r * ((1 - s) * f10 + s * f11);
}

// sin or cos (`code`) of x with its partial, through the cache (argument, sin, cos) that
// the sin and the cos of one register share: one sincos for both (the bits of sin and cos
// alone). The cache is keyed by the argument's bits, so it is right whichever of the two
// ran first, or whether one was skipped by a conditional. Created as NaNs.
inline double SinCos(OpCode code, double x, double* cache, double* partial) {
  if (std::memcmp(&x, cache, sizeof x) != 0) {
    cache[0] = x;
    cache[1] = std::sin(x);
    cache[2] = std::cos(x);
  }
  if (code == OpCode::kSin) {
    *partial = cache[2];
    return cache[1];
  }
  *partial = -cache[1];
  return cache[2];
}

// ---------------------------------------------------------------------------------
// The semantics of one operation: its value and, when kPartials, the partial
// derivatives with respect to its operands. Shared by evaluation and constant
// folding so that the two cannot disagree.
template <bool kPartials>
MLID_ALWAYS_INLINE double Apply(OpCode code, double x, double y, int aux,
                                const CompiledTable* tables, double* pa, double* pb) {
  switch (code) {
    case OpCode::kCopy:
      if (kPartials) *pa = 1.0;
      return x;
    case OpCode::kNeg:
      if (kPartials) *pa = -1.0;
      return -x;
    case OpCode::kSquare:
      if (kPartials) *pa = 2.0 * x;
      return x * x;
    case OpCode::kSin:
      if (kPartials) *pa = std::cos(x);
      return std::sin(x);
    case OpCode::kCos:
      if (kPartials) *pa = -std::sin(x);
      return std::cos(x);
    case OpCode::kTan: {
      const double v = std::tan(x);
      if (kPartials) *pa = 1.0 + v * v;
      return v;
    }
    case OpCode::kAsin:
      if (kPartials) *pa = 1.0 / std::sqrt(1.0 - x * x);
      return std::asin(x);
    case OpCode::kAcos:
      if (kPartials) *pa = -1.0 / std::sqrt(1.0 - x * x);
      return std::acos(x);
    case OpCode::kAtan:
      if (kPartials) *pa = 1.0 / (1.0 + x * x);
      return std::atan(x);
    case OpCode::kExp: {
      const double v = std::exp(x);
      if (kPartials) *pa = v;
      return v;
    }
    case OpCode::kLog:
      if (kPartials) *pa = 1.0 / x;
      return std::log(x);
    case OpCode::kSqrt: {
      const double v = std::sqrt(x);
      if (kPartials) *pa = 0.5 / v;
      return v;
    }
    case OpCode::kAbs:
      if (kPartials) *pa = x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : 0.0);
      return std::fabs(x);
    case OpCode::kTanh: {
      const double v = std::tanh(x);
      if (kPartials) *pa = 1.0 - v * v;
      return v;
    }
    case OpCode::kSign:
      return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : (x == 0.0 ? 0.0 : x));
    case OpCode::kNot:
      return x == 0.0 ? 1.0 : 0.0;
    case OpCode::kBool:
      return x != 0.0 ? 1.0 : 0.0;
    case OpCode::kTable1: {
      double slope;
      const double v = Interpolate1(tables[aux], x, &slope);
      if (kPartials) *pa = slope;
      return v;
    }
    case OpCode::kAdd:
      if (kPartials) *pa = 1.0, *pb = 1.0;
      return x + y;
    case OpCode::kSub:
      if (kPartials) *pa = 1.0, *pb = -1.0;
      return x - y;
    case OpCode::kMul:
      if (kPartials) *pa = y, *pb = x;
      return x * y;
    case OpCode::kDiv: {
      const double v = x / y;
      if (kPartials) *pa = 1.0 / y, *pb = -v / y;
      return v;
    }
    case OpCode::kPow: {
      const double v = std::pow(x, y);
      if (kPartials) *pa = y * std::pow(x, y - 1.0), *pb = v == 0.0 ? 0.0 : v * std::log(x);
      return v;
    }
    case OpCode::kPowConst:
      if (kPartials) *pa = y * std::pow(x, y - 1.0);
      return std::pow(x, y);
    case OpCode::kAtan2: {
      const double r2 = x * x + y * y;
      if (kPartials) *pa = y / r2, *pb = -x / r2;
      return std::atan2(x, y);
    }
    case OpCode::kMin:
      if (y < x) {
        if (kPartials) *pa = 0.0, *pb = 1.0;
        return y;
      }
      if (kPartials) *pa = 1.0, *pb = 0.0;
      return x;
    case OpCode::kMax:
      if (y > x) {
        if (kPartials) *pa = 0.0, *pb = 1.0;
        return y;
      }
      if (kPartials) *pa = 1.0, *pb = 0.0;
      return x;
    case OpCode::kLess:
      return x < y ? 1.0 : 0.0;
    case OpCode::kLessEqual:
      return x <= y ? 1.0 : 0.0;
    case OpCode::kGreater:
      return x > y ? 1.0 : 0.0;
    case OpCode::kGreaterEqual:
      return x >= y ? 1.0 : 0.0;
    case OpCode::kEqual:
      return x == y ? 1.0 : 0.0;
    case OpCode::kNotEqual:
      return x != y ? 1.0 : 0.0;
    case OpCode::kTable2: {
      double px, py;
      const double v = Interpolate2(tables[aux], x, y, &px, &py);
      if (kPartials) *pa = px, *pb = py;
      return v;
    }
    case OpCode::kJump:
    case OpCode::kJumpIfZero:
    case OpCode::kJumpIfNonZero:
      break;
  }
  return std::nan("");
}

}  // namespace internal
}  // namespace mlid

#endif  // MLID_SRC_EXPRESSION_TAPE_H_
