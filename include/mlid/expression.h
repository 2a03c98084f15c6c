// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_EXPRESSION_H_
#define MLID_EXPRESSION_H_

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "mlid/model.h"

namespace mlid {

/// The expression language of text models (docs/model-file.md, "Expressions").
///
/// An expression such as `-S_m*qbar*CD + Fe/m*cos(alpha + sigma_T)` is parsed once
/// and compiled into a flat program over registers (a "tape"). Evaluating the tape
/// is one pass over an array of operations with a switch per operation: no tree,
/// no virtual call per node, no allocation. The same pass propagates exact
/// forward-mode derivatives: every register that depends on a state, input or
/// parameter carries a row of partial derivatives
///
///   ∂r/∂z,  z = (x, u, θ) restricted to the blocks the caller asked for,
///
/// and each operation r = φ(a, b) updates it by the chain rule
/// ∂r/∂z = φ_a ∂a/∂z + φ_b ∂b/∂z. The result equals the derivative of the
/// evaluated expression to rounding, except at the points listed under
/// "Derivative conventions" below, where the function has no derivative.
///
/// Grammar, lowest precedence first (all binary operators left-associative except
/// `^` and `?:`):
///
///   expression  := or [ '?' expression ':' expression ]
///   or          := and { '||' and }
///   and         := equality { '&&' equality }
///   equality    := relation [ ('==' | '!=') relation ]        (not chained)
///   relation    := sum [ ('<' | '<=' | '>' | '>=') sum ]      (not chained)
///   sum         := product { ('+' | '-') product }
///   product     := unary { ('*' | '/') unary }
///   unary       := ('-' | '+' | '!') unary | power
///   power       := primary [ '^' unary ]                      (-x^2 = -(x^2))
///   primary     := number | name | name '(' arguments ')' | '(' expression ')'
///
/// Names are states, inputs, parameters, constants, intermediate variables, `t`
/// (time [s] from the start of the segment) and `pi`. Functions: sin cos tan asin
/// acos atan atan2(y, x) exp log (natural) sqrt abs tanh sign pow(a, b) min(a, b,
/// ...) max(a, b, ...) if(condition, a, b), and every interpolation table by its
/// name (one argument per axis). Comparisons and `!`, `&&`, `||` yield 1 or 0;
/// a condition is true when it is not 0. `&&`, `||`, `?:` and `if` evaluate only
/// the operands they need, so `x > 0 ? sqrt(x) : 0` is safe for negative x.
///
/// Derivative conventions (where the function has no derivative):
///   - abs'(0) = 0 and sign' = 0 everywhere (sign(0) = 0);
///   - min(a, b) and max(a, b) take the derivative of the argument they return;
///     on a tie that is the first one (min(a, b) = b only when b < a);
///   - a conditional has the derivative of the branch it takes; comparisons and
///     logical operators have derivative 0;
///   - a table's derivative is the slope of the segment (cell) containing the
///     point; at an interior breakpoint the segment to its right, at the last
///     breakpoint the last segment; outside the table 0 when clamped, the end
///     segment's slope when extrapolated linearly.
///
/// Evaluation fails (Tape::Evaluate returns false) when any operation on the
/// evaluated path yields a NaN or an infinity (sqrt of a negative number, log of
/// a number <= 0, asin or acos beyond ±1, division by zero, overflow), when a
/// table that refuses extrapolation is read outside its breakpoints, or when a
/// requested derivative is not finite (sqrt'(0), asin'(±1), atan2 at (0, 0)).

/// How an interpolation table answers outside its breakpoints.
enum class TableExtrapolation {
  kClamp,   ///< hold the end value (derivative 0 outside); the default
  kLinear,  ///< extend the end segment linearly
  kError,   ///< refuse: the evaluation fails (returns false)
};

/// Where an expression's text came from, for messages "file:line:column: ...".
struct ExpressionSource {
  /// The file (or other source) name used in messages.
  std::string file;
  /// Line and column (1-based, in bytes) of the expression's first character;
  /// 0 when unknown.
  int line = 0;
  int column = 0;
  /// Optional (line, column) of every character of the text, for text that does
  /// not sit verbatim on one line (multi-line or escaped TOML strings). When empty,
  /// character k is taken to be at (line, column + k).
  std::vector<std::pair<int, int>> positions;
  /// What the expression defines, for messages: "variable 'qbar'",
  /// "the equation of state 'V'".
  std::string context;
};

/// A 1-D or 2-D table of values with linear (bilinear) interpolation between
/// strictly increasing breakpoints. Called in expressions by name with one argument
/// per axis: `CL_tab(alpha)`, `Cm_tab(alpha, de)`.
///
/// 1-D: f(x) = v_i + (x − x_i)/(x_{i+1} − x_i) · (v_{i+1} − v_i) for x_i ≤ x ≤ x_{i+1}.
/// 2-D: bilinear in the cell [x_i, x_{i+1}] × [y_j, y_{j+1}].
struct InterpolationTable {
  /// The name expressions call it by (an identifier, unique among all names).
  std::string name;
  /// One (1-D) or two (2-D) axes; each has at least two finite, strictly
  /// increasing breakpoints, in the unit of the argument.
  std::vector<std::vector<double>> breakpoints;
  /// Values, row-major: values[i] (1-D) or values[i * n2 + j] = f(x_i, y_j) (2-D),
  /// with n2 the number of breakpoints of the second axis.
  std::vector<double> values;
  /// Behaviour outside the breakpoints (each axis separately).
  TableExtrapolation extrapolation = TableExtrapolation::kClamp;
  /// Where the table was defined, for messages.
  ExpressionSource source;

  int num_dimensions() const { return static_cast<int>(breakpoints.size()); }

  /// Throws InputError naming the table when it is not as described above.
  void Validate() const;
};

/// An expression to compile, with where it came from.
struct ExpressionText {
  std::string text;
  ExpressionSource source;
};

/// True for a valid name: a letter or '_' followed by letters, digits, '_'.
bool IsValidIdentifier(const std::string& name);

/// True for names the language reserves: the built-in functions, `if`, `t`, `pi`.
bool IsReservedName(const std::string& name);

namespace internal {
struct TapeProgram;
}  // namespace internal

class TapeWorkspace;

/// A compiled program computing m results r(t, x, u, θ; c) with exact forward-mode
/// derivatives ∂r/∂x (m × nx), ∂r/∂u (m × nu), ∂r/∂θ (m × np). Immutable and cheap
/// to copy (it shares its program); evaluate it from any number of threads, each
/// with its own TapeWorkspace. Built by ExpressionCompiler::Compile.
class Tape {
 public:
  /// An empty tape (no results); ExpressionCompiler::Compile makes real ones.
  Tape();

  /// Computes the results (num_results()) at `point` and, for each non-null pointer
  /// in `jacobians`, the corresponding Jacobian (column-major, num_results() rows).
  /// Does not allocate. Returns false when the evaluation fails (see the language
  /// description above); the outputs are then unspecified. `workspace` must have
  /// been made for this tape (or a copy of it); throws std::invalid_argument if not.
  bool Evaluate(const ModelPoint& point, double* results, const ModelJacobians& jacobians,
                TapeWorkspace* workspace) const;

  /// The results r and their directional derivatives along `num_directions` (ns)
  /// tangents at once, R = ∂r/∂x · X + ∂r/∂θ · E (m × ns, column-major), as
  /// ModelEvaluator::DynamicsTangent defines X (`state_tangent`, nx × ns) and E
  /// (`parameter_direction`, np entries). The tape propagates only the derivative
  /// columns of x and θ, in dense rows of a width the CPU's vector unit takes whole
  /// (chosen at run time); the products are those of ModelEvaluator's default in the
  /// same order, so the result is bit-identical to forming the Jacobians with Evaluate
  /// and multiplying. Allocates on its first call only. Returns false as Evaluate.
  bool EvaluateTangent(const ModelPoint& point, const double* state_tangent,
                       const int* parameter_direction, int num_directions, double* results,
                       double* tangent, TapeWorkspace* workspace) const;

  /// The number of results m.
  int num_results() const;
  /// Sizes of the inputs the tape reads (nx, nu, np, nc).
  int num_states() const;
  int num_inputs() const;
  int num_parameters() const;
  int num_constants() const;
  /// The number of operations, registers, and registers carrying a derivative row.
  int num_operations() const;
  int num_registers() const;
  int num_derivative_rows() const;

  /// A readable listing of the program, one operation per line, for debugging.
  std::string Listing() const;

 private:
  friend class ExpressionCompiler;
  friend class TapeWorkspace;
  explicit Tape(std::shared_ptr<const internal::TapeProgram> program);
  std::shared_ptr<const internal::TapeProgram> program_;
};

/// Scratch memory to evaluate one tape: register values and derivative rows
/// (num_derivative_rows() × (nx + nu + np) doubles), allocated once. One per thread.
class TapeWorkspace {
 public:
  explicit TapeWorkspace(const Tape& tape);

 private:
  friend class Tape;
  std::shared_ptr<const internal::TapeProgram> program_;
  std::vector<double> values_;
  std::vector<double> derivatives_;
  // EvaluateTangent: the x and θ columns of the derivative rows (num_derivative_rows()
  // × tangent_width_, the states' and parameters' unit seeds set once) and the
  // Jacobians ∂r/∂x, ∂r/∂θ (m rounded up to the vector width × (nx + np)).
  int tangent_width_ = 0;
  std::vector<double> tangent_rows_;
  std::vector<double> jacobian_;
  std::vector<double> tangent_products_;  // R with m rounded up to the vector width
};

/// Compiles expressions over a model signature into tapes.
///
/// Names visible to an expression: the signature's states, inputs, parameters and
/// constants, `t`, `pi`, the tables, and the intermediate variables added with
/// AddVariable. A variable may use only variables added before it (so there can be
/// no cycle); result expressions may use every variable. A tape contains only the
/// variables its results need, evaluated in the order they were added.
///
/// Literal subexpressions are folded (`0.5 * 1.215 / 104.67` is one number) and a
/// subexpression that occurs twice is computed once.
///
/// Errors throw InputError "file:line:column: message" located at the offending
/// character and naming it: syntax errors, unknown names and functions, wrong
/// argument counts, use of a variable before its definition, duplicate names.
class ExpressionCompiler {
 public:
  /// Throws InputError for an invalid, reserved or repeated name among the
  /// signature's states, inputs, parameters, constants and the tables, or an
  /// invalid table.
  explicit ExpressionCompiler(ModelSignature signature,
                              std::vector<InterpolationTable> tables = {});
  ~ExpressionCompiler();
  ExpressionCompiler(ExpressionCompiler&&) noexcept;
  ExpressionCompiler& operator=(ExpressionCompiler&&) noexcept;

  /// Adds the intermediate variable `name = text`. Parses the text now (throwing
  /// for syntax errors); its names are resolved by Compile. `name_source` locates
  /// the name (for duplicate-name messages), `source` the text.
  void AddVariable(const std::string& name, const ExpressionText& text,
                   const ExpressionSource& name_source);

  /// Checks every variable, then compiles `results` (in order) into one tape.
  Tape Compile(const std::vector<ExpressionText>& results) const;

  const ModelSignature& signature() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// A Model whose f and h are tapes: f's results are ẋ (nx, in the signature's state
/// order), h's are y (ny). Jacobians are exact (JacobianMethod::kAutomatic).
class TextModel : public Model {
 public:
  /// Throws std::invalid_argument when the tapes' sizes do not match the signature.
  TextModel(ModelSignature signature, Tape dynamics, Tape outputs);

  const ModelSignature& signature() const override { return signature_; }
  std::unique_ptr<ModelEvaluator> NewEvaluator() const override;
  JacobianMethod jacobian_method() const override { return JacobianMethod::kAutomatic; }

  const Tape& dynamics_tape() const { return dynamics_; }
  const Tape& outputs_tape() const { return outputs_; }

 private:
  ModelSignature signature_;
  Tape dynamics_;
  Tape outputs_;
};

}  // namespace mlid

#endif  // MLID_EXPRESSION_H_
