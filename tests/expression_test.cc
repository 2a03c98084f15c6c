// SPDX-License-Identifier: Apache-2.0
#include "mlid/expression.h"

#include <gtest/gtest.h>

#include <array>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <functional>
#include <limits>
#include <new>
#include <string>
#include <vector>

#include "mlid/error.h"

// Counts heap allocations so that a test can prove that evaluation does not allocate.
namespace {
std::atomic<long> g_allocations{0};
}  // namespace

// The replaced global operator new and delete count allocations with malloc and free;
// GCC's -Wmismatched-new-delete sees the free() of memory from (this) operator new through
// inlining and warns wherever a delete is inlined in this file.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#endif
void* operator new(std::size_t size) {
  ++g_allocations;
  if (void* p = std::malloc(size == 0 ? 1 : size)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

namespace mlid {
namespace {

// States (x, y), input u, parameter p, constant c: every expression below is over
// z = (x, y, u, p).
ModelSignature TestSignature() {
  ModelSignature s;
  s.states = {"x", "y"};
  s.inputs = {"u"};
  s.parameters = {"p"};
  s.constants = {"c"};
  return s;
}

ExpressionText Text(const std::string& text, int line = 0, int column = 0) {
  ExpressionText e;
  e.text = text;
  e.source.file = "test.toml";
  e.source.line = line;
  e.source.column = column;
  e.source.context = "the test expression";
  return e;
}

// A point z = (x, y, u, p) with constant c and time t.
struct Point {
  double x[2] = {0.3, -0.7};
  double u[1] = {0.25};
  double p[1] = {1.5};
  double c[1] = {2.0};
  double t = 0.5;

  ModelPoint model_point() const {
    ModelPoint m;
    m.time_s = t;
    m.state = x;
    m.input = u;
    m.parameters = p;
    m.constants = c;
    return m;
  }
  double& z(int k) { return k < 2 ? x[k] : (k == 2 ? u[0] : p[0]); }
};

Tape Compile(const std::vector<std::string>& results, std::vector<InterpolationTable> tables = {}) {
  ExpressionCompiler compiler(TestSignature(), std::move(tables));
  std::vector<ExpressionText> texts;
  for (const std::string& r : results) texts.push_back(Text(r));
  return compiler.Compile(texts);
}

// Evaluates result 0 (no Jacobians); returns NaN when the evaluation fails.
double Value(const Tape& tape, const Point& point) {
  TapeWorkspace ws(tape);
  std::vector<double> r(tape.num_results());
  if (!tape.Evaluate(point.model_point(), r.data(), {}, &ws)) return std::nan("");
  return r[0];
}

// Full Jacobian of all results w.r.t. z = (x, y, u, p), row-major m × 4.
struct Derivatives {
  bool ok = false;
  std::vector<double> values;
  std::vector<double> dz;  // dz[i * 4 + k]
};

Derivatives Differentiate(const Tape& tape, const Point& point) {
  const int m = tape.num_results();
  TapeWorkspace ws(tape);
  std::vector<double> jx(m * 2), ju(m), jp(m);
  Derivatives d;
  d.values.resize(m);
  ModelJacobians j;
  j.wrt_state = jx.data();
  j.wrt_input = ju.data();
  j.wrt_parameters = jp.data();
  d.ok = tape.Evaluate(point.model_point(), d.values.data(), j, &ws);
  d.dz.resize(m * 4);
  for (int i = 0; i < m; ++i) {
    d.dz[i * 4 + 0] = jx[i + 0 * m];
    d.dz[i * 4 + 1] = jx[i + 1 * m];
    d.dz[i * 4 + 2] = ju[i];
    d.dz[i * 4 + 3] = jp[i];
  }
  return d;
}

// Central differences of result 0 w.r.t. z_k.
double CentralDifference(const Tape& tape, Point point, int k) {
  const double h = 1e-6 * std::max(1.0, std::fabs(point.z(k)));
  const double z = point.z(k);
  point.z(k) = z + h;
  const double plus = Value(tape, point);
  point.z(k) = z - h;
  const double minus = Value(tape, point);
  return (plus - minus) / (2 * h);
}

void ExpectJacobianMatchesCentralDifferences(const std::string& expression, const Point& point) {
  SCOPED_TRACE(expression);
  const Tape tape = Compile({expression});
  const Derivatives d = Differentiate(tape, point);
  ASSERT_TRUE(d.ok);
  for (int k = 0; k < 4; ++k) {
    const double fd = CentralDifference(tape, point, k);
    EXPECT_NEAR(d.dz[k], fd, 1e-7 * std::max(1.0, std::fabs(fd))) << "d/dz" << k;
  }
}

// Expects Compile(expression) to throw an InputError whose message starts with
// `prefix` and contains `fragment`.
void ExpectCompileError(const std::string& expression, const std::string& prefix,
                        const std::string& fragment) {
  SCOPED_TRACE(expression);
  try {
    ExpressionCompiler compiler(TestSignature());
    compiler.Compile({Text(expression, 7, 10)});
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    const std::string message = e.what();
    EXPECT_EQ(message.substr(0, prefix.size()), prefix) << message;
    EXPECT_NE(message.find(fragment), std::string::npos) << message;
  }
}

// --- values -------------------------------------------------------------------------

TEST(ExpressionTest, OperatorsAndFunctionsMatchTheStandardLibrary) {
  Point pt;
  const double x = pt.x[0], y = pt.x[1], u = pt.u[0], p = pt.p[0], c = pt.c[0], t = pt.t;
  const std::vector<std::pair<std::string, double>> cases = {
      {"x + y", x + y},
      {"x - y", x - y},
      {"x * y", x * y},
      {"x / y", x / y},
      {"p ^ u", std::pow(p, u)},
      {"x ^ 2", x * x},
      {"x ^ 3", std::pow(x, 3)},
      {"pow(p, y)", std::pow(p, y)},
      {"-x", -x},
      {"+x", x},
      {"sin(x)", std::sin(x)},
      {"cos(y)", std::cos(y)},
      {"tan(u)", std::tan(u)},
      {"asin(y)", std::asin(y)},
      {"acos(x)", std::acos(x)},
      {"atan(p)", std::atan(p)},
      {"atan2(y, x)", std::atan2(y, x)},
      {"exp(y)", std::exp(y)},
      {"log(p)", std::log(p)},
      {"sqrt(p)", std::sqrt(p)},
      {"abs(y)", std::fabs(y)},
      {"tanh(x)", std::tanh(x)},
      {"sign(y)", -1.0},
      {"sign(x)", 1.0},
      {"sign(x - x)", 0.0},
      {"min(x, y)", std::min(x, y)},
      {"max(x, y)", std::max(x, y)},
      {"min(x, y, u, -3)", -3.0},
      {"max(x, y, u, p)", p},
      {"x < y", 0.0},
      {"x <= x", 1.0},
      {"x > y", 1.0},
      {"y >= x", 0.0},
      {"x == x", 1.0},
      {"x != x", 0.0},
      {"!(x > y)", 0.0},
      {"x > 0 && y > 0", 0.0},
      {"x > 0 || y > 0", 1.0},
      {"c * t", c * t},
      {"pi", M_PI},
      {"2 * pi * t", 2 * M_PI * t},
      {"1.5e-3 * x + .5 + 2.", 1.5e-3 * x + 0.5 + 2.0},
  };
  for (const auto& [text, expected] : cases) {
    EXPECT_DOUBLE_EQ(Value(Compile({text}), pt), expected) << text;
  }
}

TEST(ExpressionTest, PrecedenceAndAssociativity) {
  Point pt;
  pt.x[0] = 3.0;
  const std::vector<std::pair<std::string, double>> cases = {
      {"-x^2", -9.0},
      {"(-x)^2", 9.0},
      {"2^3^2", 512.0},
      {"2^-1", 0.5},
      {"1 - 2 - 3", -4.0},
      {"8 / 4 / 2", 1.0},
      {"2 * 3 + 4 * 5", 26.0},
      {"2 + 3 * 4 ^ 2", 50.0},
      {"1 + 2 < 4", 1.0},
      {"1 < 2 == 1", 1.0},
      {"0 ? 1 : 0 ? 2 : 3", 3.0},
      {"1 ? 0 ? 4 : 5 : 6", 5.0},
      {"x > 2 ? x : -x", 3.0},
      {"if(x < 2, 1, 2) * 10", 20.0},
      {"1 || 0 && 0", 1.0},
      {"--x", 3.0},
  };
  for (const auto& [text, expected] : cases) {
    EXPECT_DOUBLE_EQ(Value(Compile({text}), pt), expected) << text;
  }
}

TEST(ExpressionTest, ConstantsAndTimeComeFromThePoint) {
  const Tape tape = Compile({"c * t + x"});
  Point pt;
  EXPECT_DOUBLE_EQ(Value(tape, pt), 2.0 * 0.5 + 0.3);
  pt.c[0] = -4.0;
  pt.t = 3.0;
  EXPECT_DOUBLE_EQ(Value(tape, pt), -12.0 + 0.3);
  const Derivatives d = Differentiate(tape, pt);
  ASSERT_TRUE(d.ok);
  EXPECT_EQ(d.dz[0], 1.0);
  EXPECT_EQ(d.dz[1], 0.0);
  EXPECT_EQ(d.dz[2], 0.0);
  EXPECT_EQ(d.dz[3], 0.0);
}

// --- derivatives --------------------------------------------------------------------

TEST(ExpressionTest, EveryOperationsDerivativeMatchesCentralDifferences) {
  Point pt;
  for (const std::string e : {"x + y * u - p",
                              "x * y / (u + p)",
                              "p ^ (u * y)",
                              "(x + 2) ^ 2.5",
                              "x ^ 3",
                              "pow(p, x)",
                              "-(x * y)",
                              "sin(x * p)",
                              "cos(y + u)",
                              "tan(x)",
                              "asin(y * 0.9)",
                              "acos(x * u)",
                              "atan(p * y)",
                              "atan2(y, x + u)",
                              "exp(x - y)",
                              "log(p + u)",
                              "sqrt(p * x)",
                              "abs(y * p)",
                              "tanh(x + y)",
                              "min(x, y * p)",
                              "max(x * u, y)",
                              "sign(y) * x",
                              "x > 0 ? x * p : y",
                              "if(y > 0, x, y * u * p)",
                              "c * t * x + pi * y",
                              "max(x, y, u * p) + min(x * x, y * y, p)"}) {
    ExpectJacobianMatchesCentralDifferences(e, pt);
  }
}

TEST(ExpressionTest, DerivativesAreExactForKnownClosedForms) {
  Point pt;
  const double x = pt.x[0], y = pt.x[1], u = pt.u[0], p = pt.p[0];
  const Derivatives d = Differentiate(Compile({"x * sin(p * y) + exp(u) / p"}), pt);
  ASSERT_TRUE(d.ok);
  EXPECT_DOUBLE_EQ(d.dz[0], std::sin(p * y));
  EXPECT_DOUBLE_EQ(d.dz[1], x * std::cos(p * y) * p);
  EXPECT_DOUBLE_EQ(d.dz[2], std::exp(u) / p);
  EXPECT_DOUBLE_EQ(d.dz[3], x * std::cos(p * y) * y - std::exp(u) / (p * p));
}

TEST(ExpressionTest, SubgradientConventions) {
  Point pt;
  pt.x[0] = 0.0;
  pt.x[1] = 0.0;
  Derivatives d = Differentiate(Compile({"abs(x)", "sign(x + y)", "min(x, y)", "max(y, x)"}), pt);
  ASSERT_TRUE(d.ok);
  EXPECT_EQ(d.dz[0 * 4 + 0], 0.0);  // abs'(0) = 0
  EXPECT_EQ(d.dz[1 * 4 + 0], 0.0);  // sign' = 0
  EXPECT_EQ(d.dz[1 * 4 + 1], 0.0);
  EXPECT_EQ(d.dz[2 * 4 + 0], 1.0);  // min on a tie: the first argument
  EXPECT_EQ(d.dz[2 * 4 + 1], 0.0);
  EXPECT_EQ(d.dz[3 * 4 + 0], 0.0);  // max on a tie: the first argument (y)
  EXPECT_EQ(d.dz[3 * 4 + 1], 1.0);
  pt.x[0] = -2.0;
  d = Differentiate(Compile({"abs(x)"}), pt);
  EXPECT_EQ(d.dz[0], -1.0);
}

TEST(ExpressionTest, ConditionalHasTheDerivativeOfTheTakenBranch) {
  const Tape tape = Compile({"x > 0 ? p * x : 7", "if(x > 0, 3, y * u)"});
  Point pt;
  pt.x[0] = 2.0;
  Derivatives d = Differentiate(tape, pt);
  ASSERT_TRUE(d.ok);
  EXPECT_EQ(d.values[0], 1.5 * 2.0);
  EXPECT_EQ(d.dz[0], 1.5);
  EXPECT_EQ(d.dz[3], 2.0);
  EXPECT_EQ(d.dz[4 + 1], 0.0);  // the constant branch: no derivative
  pt.x[0] = -2.0;
  d = Differentiate(tape, pt);
  ASSERT_TRUE(d.ok);
  EXPECT_EQ(d.values[0], 7.0);
  EXPECT_EQ(d.dz[0], 0.0);
  EXPECT_EQ(d.dz[3], 0.0);
  EXPECT_EQ(d.values[1], -0.7 * 0.25);
  EXPECT_EQ(d.dz[4 + 1], 0.25);
  EXPECT_EQ(d.dz[4 + 2], -0.7);
}

TEST(ExpressionTest, RequestedBlocksOnlyAndColumnMajorLayout) {
  // Two results so that the column-major layout is visible.
  const Tape tape = Compile({"2 * x + 3 * y + 5 * u + 7 * p", "11 * x + 13 * y"});
  TapeWorkspace ws(tape);
  Point pt;
  double r[2];
  double jx[4] = {-1, -1, -1, -1}, jp[2] = {-1, -1};
  ModelJacobians j;
  j.wrt_state = jx;
  ASSERT_TRUE(tape.Evaluate(pt.model_point(), r, j, &ws));
  EXPECT_EQ(jx[0], 2.0);   // ∂r0/∂x
  EXPECT_EQ(jx[1], 11.0);  // ∂r1/∂x
  EXPECT_EQ(jx[2], 3.0);   // ∂r0/∂y
  EXPECT_EQ(jx[3], 13.0);  // ∂r1/∂y
  j = ModelJacobians();
  j.wrt_parameters = jp;
  ASSERT_TRUE(tape.Evaluate(pt.model_point(), r, j, &ws));
  EXPECT_EQ(jp[0], 7.0);
  EXPECT_EQ(jp[1], 0.0);
}

// --- tables -------------------------------------------------------------------------

InterpolationTable Table1(TableExtrapolation mode) {
  InterpolationTable t;
  t.name = "tab";
  t.breakpoints = {{0.0, 1.0, 3.0}};
  t.values = {1.0, 3.0, 2.0};
  t.extrapolation = mode;
  return t;
}

TEST(ExpressionTest, OneDimensionalTableInterpolatesAndClampsByDefault) {
  const Tape tape = Compile({"tab(x)"}, {Table1(TableExtrapolation::kClamp)});
  Point pt;
  const std::vector<std::array<double, 3>> cases = {
      // x, value, slope
      {0.0, 1.0, 2.0},  {0.25, 1.5, 2.0}, {1.0, 3.0, -0.5},  // right segment at a breakpoint
      {2.0, 2.5, -0.5}, {3.0, 2.0, -0.5},                    // last breakpoint: last segment
      {-1.0, 1.0, 0.0}, {5.0, 2.0, 0.0},                     // clamped
  };
  for (const auto& [x, value, slope] : cases) {
    pt.x[0] = x;
    const Derivatives d = Differentiate(tape, pt);
    ASSERT_TRUE(d.ok) << x;
    EXPECT_DOUBLE_EQ(d.values[0], value) << x;
    EXPECT_DOUBLE_EQ(d.dz[0], slope) << x;
  }
}

TEST(ExpressionTest, OneDimensionalTableExtrapolatesOrRefusesWhenAsked) {
  const Tape linear = Compile({"tab(x)"}, {Table1(TableExtrapolation::kLinear)});
  const Tape refuse = Compile({"tab(x)"}, {Table1(TableExtrapolation::kError)});
  Point pt;
  pt.x[0] = -1.0;
  Derivatives d = Differentiate(linear, pt);
  ASSERT_TRUE(d.ok);
  EXPECT_DOUBLE_EQ(d.values[0], -1.0);
  EXPECT_DOUBLE_EQ(d.dz[0], 2.0);
  pt.x[0] = 5.0;
  d = Differentiate(linear, pt);
  EXPECT_DOUBLE_EQ(d.values[0], 1.0);
  EXPECT_DOUBLE_EQ(d.dz[0], -0.5);
  EXPECT_TRUE(std::isnan(Value(refuse, pt)));
  pt.x[0] = 3.0;
  EXPECT_DOUBLE_EQ(Value(refuse, pt), 2.0);
}

TEST(ExpressionTest, TwoDimensionalTableIsBilinear) {
  InterpolationTable t;
  t.name = "grid";
  t.breakpoints = {{0.0, 1.0, 2.0}, {-1.0, 1.0}};
  t.values = {0.0, 1.0,   // x = 0
              2.0, 5.0,   // x = 1
              4.0, 3.0};  // x = 2
  const Tape tape = Compile({"grid(x, y)"}, {t});
  Point pt;
  pt.x[0] = 1.5;
  pt.x[1] = 0.5;
  // Cell [1, 2] × [-1, 1], r = 0.5, s = 0.75.
  const double f = 0.5 * (0.25 * 2.0 + 0.75 * 5.0) + 0.5 * (0.25 * 4.0 + 0.75 * 3.0);
  const Derivatives d = Differentiate(tape, pt);
  ASSERT_TRUE(d.ok);
  EXPECT_DOUBLE_EQ(d.values[0], f);
  EXPECT_DOUBLE_EQ(d.dz[0], 0.25 * (4.0 - 2.0) + 0.75 * (3.0 - 5.0));
  EXPECT_DOUBLE_EQ(d.dz[1], (0.5 * (5.0 - 2.0) + 0.5 * (3.0 - 4.0)) / 2.0);
  for (double x : {0.3, 1.7}) {
    for (double y : {-0.4, 0.9}) {
      pt.x[0] = x;
      pt.x[1] = y;
      const Tape scaled = Compile({"grid(x * p, y + u)"}, {t});
      const Derivatives e = Differentiate(scaled, pt);
      ASSERT_TRUE(e.ok);
      for (int k = 0; k < 4; ++k) {
        EXPECT_NEAR(e.dz[k], CentralDifference(scaled, pt, k), 1e-7) << x << " " << y << " " << k;
      }
    }
  }
  pt.x[0] = 9.0;  // clamped on axis 1: no derivative along it
  pt.x[1] = 0.0;
  const Derivatives c = Differentiate(tape, pt);
  EXPECT_DOUBLE_EQ(c.values[0], 3.5);
  EXPECT_EQ(c.dz[0], 0.0);
  EXPECT_DOUBLE_EQ(c.dz[1], -0.5);
}

TEST(ExpressionTest, TablesAreValidated) {
  InterpolationTable t = Table1(TableExtrapolation::kClamp);
  t.source.file = "m.toml";
  t.source.line = 4;
  t.source.column = 1;
  t.breakpoints = {{0.0, 1.0, 1.0}};
  try {
    Compile({"tab(x)"}, {t});
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("m.toml:4:1: table 'tab'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("strictly increasing"), std::string::npos) << e.what();
  }
  t = Table1(TableExtrapolation::kClamp);
  t.values.pop_back();
  EXPECT_THROW(Compile({"tab(x)"}, {t}), InputError);
  t = Table1(TableExtrapolation::kClamp);
  t.breakpoints = {{0.0}};
  t.values = {1.0};
  EXPECT_THROW(Compile({"tab(x)"}, {t}), InputError);
}

// --- failure of an evaluation -------------------------------------------------------

TEST(ExpressionTest, DomainErrorsAndNonFiniteResultsFailTheEvaluation) {
  Point pt;  // x = 0.3, y = -0.7
  for (const std::string e :
       {"sqrt(y)", "log(y)", "log(x - x)", "asin(y - 1)", "acos(2 + x)", "x / (y - y)",
        "pow(y, 0.5)", "y ^ p", "exp(3000 * x)", "1 + sqrt(y) * 0", "(sqrt(y) > 0) + 1"}) {
    EXPECT_TRUE(std::isnan(Value(Compile({e}), pt))) << e;
  }
  // Only the evaluated branch counts.
  EXPECT_EQ(Value(Compile({"y > 0 ? sqrt(y) : 0"}), pt), 0.0);
  EXPECT_EQ(Value(Compile({"y > 0 && log(y) > 0"}), pt), 0.0);
  EXPECT_EQ(Value(Compile({"y < 0 || log(y) > 0"}), pt), 1.0);
}

TEST(ExpressionTest, InfiniteDerivativeFailsOnlyWhenDerivativesAreRequested) {
  const Tape tape = Compile({"sqrt(x)"});
  Point pt;
  pt.x[0] = 0.0;
  EXPECT_EQ(Value(tape, pt), 0.0);
  EXPECT_FALSE(Differentiate(tape, pt).ok);
}

TEST(ExpressionTest, NonFiniteInputFailsTheEvaluation) {
  const Tape tape = Compile({"x > 0 ? 1 : 2", "sign(u)"});
  Point pt;
  pt.u[0] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_TRUE(std::isnan(Value(tape, pt)));
  pt = Point();
  pt.c[0] = std::numeric_limits<double>::infinity();
  EXPECT_TRUE(std::isnan(Value(Compile({"x"}), pt)));
}

// --- compilation --------------------------------------------------------------------

TEST(ExpressionTest, VariablesAreSharedAndOnlyTheNeededOnesAreCompiled) {
  ExpressionCompiler compiler(TestSignature());
  compiler.AddVariable("a", Text("x * p"), {});
  compiler.AddVariable("b", Text("a + sin(y)"), {});
  compiler.AddVariable("unused", Text("exp(x) * cos(y) * tan(u)"), {});
  const Tape tape = compiler.Compile({Text("b * b"), Text("a")});
  EXPECT_EQ(tape.num_operations(), 4) << tape.Listing();  // mul, sin, add, mul
  Point pt;
  const Derivatives d = Differentiate(tape, pt);
  ASSERT_TRUE(d.ok);
  const double b = 0.3 * 1.5 + std::sin(-0.7);
  EXPECT_DOUBLE_EQ(d.values[0], b * b);
  EXPECT_DOUBLE_EQ(d.values[1], 0.3 * 1.5);
  EXPECT_DOUBLE_EQ(d.dz[0], 2 * b * 1.5);
  EXPECT_DOUBLE_EQ(d.dz[1], 2 * b * std::cos(-0.7));
  EXPECT_DOUBLE_EQ(d.dz[3], 2 * b * 0.3);
}

TEST(ExpressionTest, LiteralSubexpressionsAreFoldedAtCompileTime) {
  const Tape tape = Compile({"0.5 * 1.215 / 104.67 * x + sqrt(4) * (pi > 3 ? 1 : sin(y))"});
  EXPECT_EQ(tape.num_operations(), 2) << tape.Listing();  // mul, add
  Point pt;
  EXPECT_DOUBLE_EQ(Value(tape, pt), 0.5 * 1.215 / 104.67 * 0.3 + 2.0);
}

TEST(ExpressionTest, ErrorsNameTheOffenderAndItsLineAndColumn) {
  // The expression text starts at line 7, column 10.
  ExpectCompileError("x + zz", "test.toml:7:14: ", "unknown name 'zz' in the test expression");
  ExpectCompileError("x + pp", "test.toml:7:14: ", "(did you mean 'p' or 'pi'?)");
  ExpectCompileError("sinn(x)", "test.toml:7:10: ", "unknown function 'sinn'");
  ExpectCompileError("sinn(x)", "test.toml:7:10: ", "(did you mean 'sign' or 'sin'?)");
  ExpectCompileError("2 * sin(x, y)", "test.toml:7:14: ", "sin expects 1 argument, found 2");
  ExpectCompileError("atan2(x)", "test.toml:7:10: ", "atan2 expects 2 arguments, found 1");
  ExpectCompileError("min(x)", "test.toml:7:10: ", "min expects at least 2 arguments");
  ExpectCompileError("if(x, y)", "test.toml:7:10: ", "if expects 3 arguments, found 2");
  ExpectCompileError("x * sin", "test.toml:7:14: ", "'sin' is a function");
  ExpectCompileError("x(2)", "test.toml:7:10: ", "'x' is a state, not a function");
  ExpectCompileError("(x + y",
                     "test.toml:7:16: ", "expected ')' to close the '(' at line 7, column 10");
  ExpectCompileError("x + ", "test.toml:7:14: ", "expected a number, a name or '(', found end");
  ExpectCompileError("x y", "test.toml:7:12: ", "unexpected name 'y' after a complete expression");
  ExpectCompileError("2x", "test.toml:7:11: ", "unexpected name 'x'");
  ExpectCompileError("x = y", "test.toml:7:12: ", "write '==' to compare");
  ExpectCompileError("x ** 2", "test.toml:7:12: ", "write '^' for a power");
  ExpectCompileError("x # y", "test.toml:7:12: ", "unexpected character '#'");
  ExpectCompileError("1e+ * x", "test.toml:7:10: ", "malformed number '1e+'");
  ExpectCompileError("x > 0 ? 1",
                     "test.toml:7:19: ", "expected ':' of the '?' at line 7, column 16");
  ExpectCompileError("0 < x < 1", "test.toml:7:16: ", "chained comparison");
  ExpectCompileError("", "test.toml:7:10: ", "empty expression");
  ExpectCompileError("min(x,, y)", "test.toml:7:16: ", "expected a number, a name or '('");
  ExpectCompileError(std::string(300, '(') + "x" + std::string(300, ')'),
                     "test.toml:7:", "nested too deeply");
}

// A chain of n operands joined by `op` (a left-deep tree n deep), e.g. "x + p + p".
std::string Chain(const std::string& first, const std::string& op, const std::string& next, int n) {
  std::string text = first;
  for (int i = 1; i < n; ++i) text += op + next;
  return text;
}

// Sums, products and logical chains are loops in the parser and the compiler: 15,000
// terms (the model file of issue 15 had 14,700 and overflowed the stack) compile and
// evaluate exactly, with their derivatives.
TEST(ExpressionTest, LongFlatChainsCompile) {
  const int n = 15000;
  Point pt;
  const Tape sum = Compile({Chain("x", " + ", "p", n)});
  const Derivatives d = Differentiate(sum, pt);
  ASSERT_TRUE(d.ok);
  EXPECT_NEAR(d.values[0], pt.x[0] + (n - 1) * pt.p[0], 1e-9 * n);
  EXPECT_EQ(d.dz[0], 1.0);
  EXPECT_EQ(d.dz[3], n - 1.0);
  EXPECT_NEAR(Value(Compile({Chain("x", " - ", "y", n)}), pt), pt.x[0] - (n - 1) * pt.x[1],
              1e-9 * n);
  EXPECT_EQ(Value(Compile({Chain("p", " * ", "1", n)}), pt), pt.p[0]);
  EXPECT_EQ(Value(Compile({Chain("x > 0", " && ", "u > 0", n)}), pt), 1.0);
  EXPECT_EQ(Value(Compile({Chain("x < 0", " || ", "u < 0", n)}), pt), 0.0);
  // A left-deep chain whose right operands are themselves chains.
  EXPECT_NEAR(Value(Compile({Chain("x", " + ", "2 * p * 1", n)}), pt),
              pt.x[0] + 2.0 * (n - 1) * pt.p[0], 1e-9 * n);
}

// A '^' chain is right-associative, so it nests: it counts against the nesting limit and
// a deep one is refused by name instead of overflowing the stack.
TEST(ExpressionTest, DeepPowerChainIsRefusedByName) {
  Point pt;
  EXPECT_EQ(Value(Compile({Chain("p", " ^ ", "1", 150)}), pt), pt.p[0]);
  ExpectCompileError(Chain("x", "^", "x", 15000), "test.toml:7:",
                     "expression nested too deeply (more than 200 levels of parentheses, unary "
                     "operators, '?' and '^') in the test expression");
  ExpectCompileError(Chain("x", "^", "-x", 300), "test.toml:7:", "nested too deeply");
}

TEST(ExpressionTest, PositionsMapCharactersOfMultiLineText) {
  ExpressionText e = Text("x +\n zz");
  e.source.positions = {{3, 5}, {3, 6}, {3, 7}, {3, 8}, {4, 1}, {4, 2}, {4, 3}};
  try {
    ExpressionCompiler(TestSignature()).Compile({e});
    ADD_FAILURE() << "no error";
  } catch (const InputError& error) {
    EXPECT_EQ(std::string(error.what()).substr(0, 15), "test.toml:4:2: ") << error.what();
  }
}

TEST(ExpressionTest, VariableErrors) {
  auto name_at = [](int line) {
    ExpressionSource s;
    s.file = "m.toml";
    s.line = line;
    s.column = 1;
    return s;
  };
  ExpressionCompiler compiler(TestSignature());
  compiler.AddVariable("a", Text("b + 1", 3, 5), name_at(3));
  compiler.AddVariable("b", Text("x", 4, 5), name_at(4));
  try {
    compiler.Compile({Text("b")});
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    EXPECT_EQ(std::string(e.what()),
              "test.toml:3:5: variable 'b' is used before its definition (line 4); a variable "
              "may use only variables defined above it in the test expression");
  }
  ExpressionCompiler self(TestSignature());
  self.AddVariable("a", Text("a * 2", 3, 5), name_at(3));
  EXPECT_THROW(self.Compile({Text("x")}), InputError);  // checked even when unused
  EXPECT_THROW(compiler.AddVariable("a", Text("1"), name_at(9)), InputError);
  EXPECT_THROW(compiler.AddVariable("x", Text("1"), name_at(9)), InputError);
  EXPECT_THROW(compiler.AddVariable("sin", Text("1"), name_at(9)), InputError);
  EXPECT_THROW(compiler.AddVariable("t", Text("1"), name_at(9)), InputError);
  EXPECT_THROW(compiler.AddVariable("2a", Text("1"), name_at(9)), InputError);
  try {
    compiler.AddVariable("a", Text("1"), name_at(9));
  } catch (const InputError& e) {
    EXPECT_EQ(std::string(e.what()),
              "m.toml:9:1: variable 'a' is already defined as a variable (line 3)");
  }
}

TEST(ExpressionTest, SignatureNamesAreChecked) {
  ModelSignature s = TestSignature();
  s.constants.push_back("x");
  EXPECT_THROW(ExpressionCompiler{s}, InputError);
  s = TestSignature();
  s.parameters.push_back("exp");
  EXPECT_THROW(ExpressionCompiler{s}, InputError);
  s = TestSignature();
  s.inputs.push_back("a-b");
  EXPECT_THROW(ExpressionCompiler{s}, InputError);
  EXPECT_TRUE(IsValidIdentifier("_a1"));
  EXPECT_FALSE(IsValidIdentifier("1a"));
  EXPECT_FALSE(IsValidIdentifier(""));
  EXPECT_TRUE(IsReservedName("atan2"));
  EXPECT_TRUE(IsReservedName("pi"));
  EXPECT_FALSE(IsReservedName("alpha"));
}

// --- workspace, model, allocation ---------------------------------------------------

TEST(ExpressionTest, WorkspaceMustBelongToTheTape) {
  const Tape a = Compile({"x"});
  const Tape b = Compile({"y"});
  TapeWorkspace ws(a);
  Point pt;
  double r;
  EXPECT_THROW(b.Evaluate(pt.model_point(), &r, {}, &ws), std::invalid_argument);
  const Tape copy = a;
  EXPECT_TRUE(copy.Evaluate(pt.model_point(), &r, {}, &ws));
  EXPECT_EQ(r, 0.3);
}

TEST(ExpressionTest, TextModelEvaluatesBothTapes) {
  ModelSignature s = TestSignature();
  s.outputs = {"sum"};
  ExpressionCompiler compiler(s);
  const Tape f = compiler.Compile({Text("y"), Text("-p * x + u")});
  const Tape h = compiler.Compile({Text("x + y")});
  const TextModel model(s, f, h);
  EXPECT_EQ(model.jacobian_method(), Model::JacobianMethod::kAutomatic);
  auto evaluator = model.NewEvaluator();
  Point pt;
  double xdot[2], y[1], a[4];
  ModelJacobians j;
  j.wrt_state = a;
  ASSERT_TRUE(evaluator->Dynamics(pt.model_point(), xdot, j));
  EXPECT_EQ(xdot[0], -0.7);
  EXPECT_EQ(xdot[1], -1.5 * 0.3 + 0.25);
  EXPECT_EQ(a[0], 0.0);
  EXPECT_EQ(a[1], -1.5);
  EXPECT_EQ(a[2], 1.0);
  EXPECT_EQ(a[3], 0.0);
  ASSERT_TRUE(evaluator->Outputs(pt.model_point(), y, {}));
  EXPECT_EQ(y[0], 0.3 - 0.7);
  EXPECT_THROW(TextModel(s, h, h), std::invalid_argument);
}

TEST(ExpressionTest, EvaluationDoesNotAllocate) {
  InterpolationTable t = Table1(TableExtrapolation::kClamp);
  const Tape tape = Compile({"tab(x) * sin(p * y) + (u > 0 ? exp(u) : 0)", "x ^ p"}, {t});
  TapeWorkspace ws(tape);
  Point pt;
  double r[2], jx[4], ju[2], jp[2];
  ModelJacobians j;
  j.wrt_state = jx;
  j.wrt_input = ju;
  j.wrt_parameters = jp;
  const long before = g_allocations.load();
  bool ok = true;
  for (int i = 0; i < 100; ++i) {
    pt.x[0] = 0.01 * i;
    ok &= tape.Evaluate(pt.model_point(), r, j, &ws);
    ok &= tape.Evaluate(pt.model_point(), r, {}, &ws);
  }
  EXPECT_EQ(g_allocations.load() - before, 0);
  EXPECT_TRUE(ok);
  // The counter works: a workspace allocates.
  { TapeWorkspace other(tape); }
  EXPECT_GT(g_allocations.load() - before, 0);
}

// EvaluateTangent against forming the Jacobians with Evaluate and multiplying in
// ModelEvaluator::Tangent's order: the same bits, for every kind of operation, parameters
// without a direction, state-only and parameter-only subexpressions, inputs, conditionals
// both ways, tables, and direction counts that do and do not fill the vector width.
TEST(ExpressionTest, TangentEqualsJacobianProductsBitForBit) {
  ModelSignature s;
  s.states = {"x0", "x1", "x2"};
  s.inputs = {"u0", "u1"};
  s.parameters = {"a", "b", "c", "d", "e", "f"};
  s.constants = {"k"};
  InterpolationTable t = Table1(TableExtrapolation::kLinear);
  t.name = "tab";
  ExpressionCompiler compiler(s, {t});
  compiler.AddVariable("q", Text("0.5 * k * x0^2"), {});
  compiler.AddVariable("w", Text("a * b / k + sin(c) * cos(c)"), {});  // parameters only
  const std::vector<std::string> texts = {
      "-q * (a + b * x0 / k) + u0 / k * cos(x1 + f) + sqrt(x2 * x2 + 1)",
      "x1 > 0 ? w * exp(-x1) + tab(x0) : atan2(x2, x0) * d",
      "x2",
      "u1 * u0",  // inputs only: no tangent
      "pow(abs(x0) + 1, e) - min(x1, c) * max(x2, 0.1) + tanh(u1 * f) / x0",
      "w + e * d",
      "x0 > 0.8 ? sin(x2) : cos(x2) * sin(x2 * u1)",  // sin and cos of x2 in two branches
      "1.25"};
  std::vector<ExpressionText> results;
  for (const std::string& r : texts) results.push_back(Text(r));
  const Tape tape = compiler.Compile(results);
  const int nx = 3, np = 6, m = tape.num_results();
  TapeWorkspace ws(tape), jacobian_ws(tape);
  double x[3], u[2], theta[6] = {0.7, -1.3, 0.4, 2.1, 0.6, -0.2}, k = 1.7;
  ModelPoint point;
  point.state = x;
  point.input = u;
  point.parameters = theta;
  point.constants = &k;
  // Directions: (initial-state directions after the parameters, as the simulator seeds
  // them) for 1, 4, 5 and 9 directions; parameter 2 has none.
  for (int ns : {5, 1, 4, 9, 5}) {
    std::vector<int> direction(np, -1);
    int next = 0;
    for (int j = 0; j < np && next < ns; ++j) {
      if (j != 2) direction[j] = next++;
    }
    for (int trial = 0; trial < 20; ++trial) {
      x[0] = 0.3 + 0.1 * trial;
      x[1] = trial % 2 ? -0.4 : 0.5 + 0.01 * trial;
      x[2] = -0.9 + 0.07 * trial;
      u[0] = 0.25 - 0.03 * trial;
      u[1] = 1.5;
      std::vector<double> state_tangent(static_cast<size_t>(nx) * ns);
      for (size_t i = 0; i < state_tangent.size(); ++i) {
        state_tangent[i] = std::sin(1.0 + 0.37 * static_cast<double>(i) + trial);
      }
      std::vector<double> values(m), tangent(static_cast<size_t>(m) * ns, -99.0);
      ASSERT_TRUE(tape.EvaluateTangent(point, state_tangent.data(), direction.data(), ns,
                                       values.data(), tangent.data(), &ws));
      std::vector<double> expected_values(m), jx(static_cast<size_t>(m) * nx),
          jp(static_cast<size_t>(m) * np);
      ModelJacobians j;
      j.wrt_state = jx.data();
      j.wrt_parameters = jp.data();
      ASSERT_TRUE(tape.Evaluate(point, expected_values.data(), j, &jacobian_ws));
      for (int i = 0; i < m; ++i) {
        EXPECT_EQ(values[i], expected_values[i]) << "result " << i;
        for (int d = 0; d < ns; ++d) {
          double sum = 0.0;
          for (int c = 0; c < nx; ++c) sum += jx[i + c * m] * state_tangent[c + d * nx];
          for (int p = 0; p < np; ++p) {
            if (direction[p] == d) sum += jp[i + p * m];
          }
          EXPECT_EQ(tangent[i + d * m], sum)
              << "result " << i << ", direction " << d << ", ns " << ns << ", trial " << trial;
        }
      }
    }
  }
  // Evaluation after the first does not allocate, and a failing point fails: sqrt'(0).
  const Tape root = Compile({"sqrt(x) * p"});
  TapeWorkspace root_ws(root);
  Point pt;
  double r, rt[2], xt[4] = {1.0, 0.0, 0.0, 1.0};
  const int dir[1] = {0};
  ASSERT_TRUE(root.EvaluateTangent(pt.model_point(), xt, dir, 2, &r, rt, &root_ws));
  const long before = g_allocations.load();
  EXPECT_TRUE(root.EvaluateTangent(pt.model_point(), xt, dir, 2, &r, rt, &root_ws));
  EXPECT_EQ(g_allocations.load() - before, 0);
  // Direction 0 is x and p together, direction 1 is y.
  EXPECT_DOUBLE_EQ(rt[0], 1.5 * 0.5 / std::sqrt(0.3) + std::sqrt(0.3));
  EXPECT_EQ(rt[1], 0.0);
  pt.x[0] = 0.0;
  EXPECT_FALSE(root.EvaluateTangent(pt.model_point(), xt, dir, 2, &r, rt, &root_ws));
}

// sin and cos of one register share one sincos through a cache keyed by the argument
// (SinCos): right in either branch, whichever ran before, and with and without derivatives.
TEST(ExpressionTest, SineAndCosineOfOneArgumentShareACache) {
  const Tape tape = Compile({"x > 0 ? sin(y) * p : cos(y) + sin(p)", "cos(y) - sin(x) * cos(x)"});
  TapeWorkspace ws(tape);
  Point pt;
  for (double x : {0.3, -0.2, 0.5, -0.4, -0.4}) {
    for (double y : {-0.7, 0.1, 0.1}) {
      pt.x[0] = x;
      pt.x[1] = y;
      double r[2], jx[4], ju[2], jp[2];
      ModelJacobians j;
      j.wrt_state = jx;
      j.wrt_input = ju;
      j.wrt_parameters = jp;
      for (bool derivatives : {true, false}) {
        ASSERT_TRUE(tape.Evaluate(pt.model_point(), r, derivatives ? j : ModelJacobians(), &ws));
        EXPECT_EQ(r[0], x > 0 ? std::sin(y) * 1.5 : std::cos(y) + std::sin(1.5));
        EXPECT_EQ(r[1], std::cos(y) - std::sin(x) * std::cos(x));
      }
      EXPECT_EQ(jx[2], x > 0 ? std::cos(y) * 1.5 : -std::sin(y));  // ∂r0/∂y
      EXPECT_EQ(jx[3], -std::sin(y));                              // ∂r1/∂y
    }
  }
}

}  // namespace
}  // namespace mlid
