// SPDX-License-Identifier: Apache-2.0
#include "mlid/aerodb/daveml.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <ctime>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <mutex>
#include <sstream>

#include "aerodb/dependency_order.h"
#include "mlid/aerodb/xml.h"
#include "mlid/error.h"

namespace mlid {
namespace {

using aircraft::AeroLoads;
using aircraft::AeroState;
using aircraft::AeroTerm;
using aircraft::AngleUnit;
using aircraft::Coefficient;
using aircraft::CoefficientBuildup;
using aircraft::DerivativeSet;
using aircraft::ForceAxes;
using aircraft::RateNormalization;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kPi = 3.14159265358979323846;

std::string Trim(const std::string& s) { return xml::TrimSpace(s); }

// ---------------------------------------------------------------- MathML expressions

enum class Op {
  kConst,
  kVar,
  kPlus,
  kMinus,
  kTimes,
  kDivide,
  kQuotient,
  kRem,
  kPower,
  kAbs,
  kFloor,
  kCeiling,
  kMin,
  kMax,
  kSin,
  kCos,
  kTan,
  kAsin,
  kAcos,
  kAtan,
  kAtan2,
  kExp,
  kLn,
  kLog10,
  kSqrt,
  kPiecewise,
  kEq,
  kNeq,
  kLt,
  kLeq,
  kGt,
  kGeq,
  kAnd,
  kOr,
  kXor,
  kNot,
};

struct Expr {
  Op op = Op::kConst;
  double value = 0.0;
  int var = -1;
  // kPiecewise: (value, condition) pairs, then the otherwise value when has_otherwise.
  bool has_otherwise = false;
  std::vector<Expr> args;
};

double EvalExpr(const Expr& e, const std::vector<double>& v) {
  auto a = [&](int i) { return EvalExpr(e.args[i], v); };
  const int n = static_cast<int>(e.args.size());
  switch (e.op) {
    case Op::kConst:
      return e.value;
    case Op::kVar:
      return v[e.var];
    case Op::kPlus: {
      double s = 0.0;
      for (int i = 0; i < n; ++i) s += a(i);
      return s;
    }
    case Op::kMinus:
      return n == 1 ? -a(0) : a(0) - a(1);
    case Op::kTimes: {
      double p = 1.0;
      for (int i = 0; i < n; ++i) p *= a(i);
      return p;
    }
    case Op::kDivide:
      return a(0) / a(1);
    case Op::kQuotient:
      // The published DAVE-ML check cases (basic_functions.dml: quotient(6, 5) = 1.2)
      // define quotient as plain division, not MathML's integer part.
      return a(0) / a(1);
    case Op::kRem:
      return std::fmod(a(0), a(1));
    case Op::kPower:
      return std::pow(a(0), a(1));
    case Op::kAbs:
      return std::fabs(a(0));
    case Op::kFloor:
      return std::floor(a(0));
    case Op::kCeiling:
      return std::ceil(a(0));
    case Op::kMin: {
      double m = a(0);
      for (int i = 1; i < n; ++i) m = std::min(m, a(i));
      return m;
    }
    case Op::kMax: {
      double m = a(0);
      for (int i = 1; i < n; ++i) m = std::max(m, a(i));
      return m;
    }
    case Op::kSin:
      return std::sin(a(0));
    case Op::kCos:
      return std::cos(a(0));
    case Op::kTan:
      return std::tan(a(0));
    case Op::kAsin:
      return std::asin(a(0));
    case Op::kAcos:
      return std::acos(a(0));
    case Op::kAtan:
      return std::atan(a(0));
    case Op::kAtan2:
      return std::atan2(a(0), a(1));
    case Op::kExp:
      return std::exp(a(0));
    case Op::kLn:
      return std::log(a(0));
    case Op::kLog10:
      return std::log10(a(0));
    case Op::kSqrt:
      return std::sqrt(a(0));
    case Op::kPiecewise: {
      const int pieces = e.has_otherwise ? (n - 1) / 2 : n / 2;
      for (int i = 0; i < pieces; ++i) {
        if (a(2 * i + 1) != 0.0) return a(2 * i);
      }
      return e.has_otherwise ? a(n - 1) : kNaN;
    }
    case Op::kEq:
      return a(0) == a(1) ? 1.0 : 0.0;
    case Op::kNeq:
      return a(0) != a(1) ? 1.0 : 0.0;
    case Op::kLt:
      return a(0) < a(1) ? 1.0 : 0.0;
    case Op::kLeq:
      return a(0) <= a(1) ? 1.0 : 0.0;
    case Op::kGt:
      return a(0) > a(1) ? 1.0 : 0.0;
    case Op::kGeq:
      return a(0) >= a(1) ? 1.0 : 0.0;
    case Op::kAnd: {
      for (int i = 0; i < n; ++i) {
        if (a(i) == 0.0) return 0.0;
      }
      return 1.0;
    }
    case Op::kOr: {
      for (int i = 0; i < n; ++i) {
        if (a(i) != 0.0) return 1.0;
      }
      return 0.0;
    }
    case Op::kXor: {
      int count = 0;
      for (int i = 0; i < n; ++i) count += a(i) != 0.0 ? 1 : 0;
      return count % 2 == 1 ? 1.0 : 0.0;
    }
    case Op::kNot:
      return a(0) == 0.0 ? 1.0 : 0.0;
  }
  return kNaN;
}

void CollectVars(const Expr& e, std::vector<int>* vars) {
  if (e.op == Op::kVar) vars->push_back(e.var);
  for (const Expr& c : e.args) CollectVars(c, vars);
}

struct OperatorInfo {
  Op op;
  int min_args, max_args;  // max −1: any
};

const std::map<std::string, OperatorInfo>& Operators() {
  static const std::map<std::string, OperatorInfo> table = {
      {"plus", {Op::kPlus, 1, -1}},
      {"minus", {Op::kMinus, 1, 2}},
      {"times", {Op::kTimes, 1, -1}},
      {"divide", {Op::kDivide, 2, 2}},
      {"quotient", {Op::kQuotient, 2, 2}},
      {"rem", {Op::kRem, 2, 2}},
      {"power", {Op::kPower, 2, 2}},
      {"abs", {Op::kAbs, 1, 1}},
      {"floor", {Op::kFloor, 1, 1}},
      {"ceiling", {Op::kCeiling, 1, 1}},
      {"min", {Op::kMin, 1, -1}},
      {"max", {Op::kMax, 1, -1}},
      {"sin", {Op::kSin, 1, 1}},
      {"cos", {Op::kCos, 1, 1}},
      {"tan", {Op::kTan, 1, 1}},
      {"arcsin", {Op::kAsin, 1, 1}},
      {"arccos", {Op::kAcos, 1, 1}},
      {"arctan", {Op::kAtan, 1, 1}},
      {"exp", {Op::kExp, 1, 1}},
      {"ln", {Op::kLn, 1, 1}},
      {"log", {Op::kLog10, 1, 1}},
      {"root", {Op::kSqrt, 1, 1}},
      {"eq", {Op::kEq, 2, 2}},
      {"neq", {Op::kNeq, 2, 2}},
      {"lt", {Op::kLt, 2, 2}},
      {"leq", {Op::kLeq, 2, 2}},
      {"gt", {Op::kGt, 2, 2}},
      {"geq", {Op::kGeq, 2, 2}},
      {"and", {Op::kAnd, 1, -1}},
      {"or", {Op::kOr, 1, -1}},
      {"xor", {Op::kXor, 1, -1}},
      {"not", {Op::kNot, 1, 1}},
  };
  return table;
}

// ---------------------------------------------------------------- tables

enum class Extrapolate { kNeither, kMin, kMax, kBoth };
enum class Interpolate { kLinear, kDiscrete, kFloor, kCeiling };

struct GriddedData {
  std::vector<std::vector<double>> breakpoints;
  std::vector<double> values;
  std::vector<double> sigma;  // additive 1σ per point when given (may be empty)
  int line = 0;
};

struct UngriddedData {
  int dims = 0;
  std::vector<Eigen::VectorXd> points;
  std::vector<double> values;
  Eigen::VectorXd lower, upper;  // bounding box
  int line = 0;
  // Delaunay simplices (indices into points), built on first use.
  mutable std::once_flag once;
  mutable std::vector<std::vector<int>> simplices;
  mutable std::vector<Eigen::MatrixXd> inverse;  // barycentric map per simplex
  void Triangulate() const;
  double Interpolate(const Eigen::VectorXd& x) const;
};

// Lower convex hull of the lifted points (x, |x|² + tiny index-dependent perturbation,
// which breaks the ties of co-spherical points deterministically): its facets are the
// Delaunay simplices. Brute force over all (d+1)-subsets: ungridded aero tables are small.
void UngriddedData::Triangulate() const {
  const int n = static_cast<int>(points.size());
  const int d = dims;
  double zmax = 1.0;
  std::vector<double> z(n);
  for (int i = 0; i < n; ++i) {
    z[i] = points[i].squaredNorm();
    zmax = std::max(zmax, std::fabs(z[i]));
  }
  for (int i = 0; i < n; ++i) z[i] -= 1e-9 * zmax * i / std::max(1, n);
  std::vector<int> idx(d + 1);
  for (int i = 0; i <= d; ++i) idx[i] = i;
  if (n < d + 1) return;
  while (true) {
    Eigen::MatrixXd a(d + 1, d + 1);
    Eigen::VectorXd rhs(d + 1);
    for (int r = 0; r <= d; ++r) {
      a.row(r).head(d) = points[idx[r]].transpose();
      a(r, d) = 1.0;
      rhs(r) = z[idx[r]];
    }
    Eigen::FullPivLU<Eigen::MatrixXd> lu(a);
    if (lu.isInvertible() && std::fabs(lu.determinant()) > 1e-12 * std::pow(zmax, 0.5 * d)) {
      const Eigen::VectorXd plane = lu.solve(rhs);
      bool lower_facet = true;
      for (int j = 0; j < n && lower_facet; ++j) {
        if (std::find(idx.begin(), idx.end(), j) != idx.end()) continue;
        const double on_plane = points[j].dot(plane.head(d)) + plane(d);
        if (z[j] <= on_plane) lower_facet = false;
      }
      if (lower_facet) {
        simplices.push_back(idx);
        // Barycentric coordinates λ = M⁻¹ [x; 1] with M's columns [p_i; 1].
        Eigen::MatrixXd m(d + 1, d + 1);
        for (int c = 0; c <= d; ++c) {
          m.col(c).head(d) = points[idx[c]];
          m(d, c) = 1.0;
        }
        inverse.push_back(m.inverse());
      }
    }
    // Next combination.
    int k = d;
    while (k >= 0 && idx[k] == n - d - 1 + k) --k;
    if (k < 0) break;
    ++idx[k];
    for (int j = k + 1; j <= d; ++j) idx[j] = idx[j - 1] + 1;
  }
}

double UngriddedData::Interpolate(const Eigen::VectorXd& x_in) const {
  std::call_once(once, [this] { Triangulate(); });
  Eigen::VectorXd x = x_in.cwiseMax(lower).cwiseMin(upper);
  Eigen::VectorXd xh(dims + 1);
  xh.head(dims) = x;
  xh(dims) = 1.0;
  int best = -1;
  double best_min = -std::numeric_limits<double>::infinity();
  Eigen::VectorXd best_lambda;
  for (size_t s = 0; s < simplices.size(); ++s) {
    const Eigen::VectorXd lambda = inverse[s] * xh;
    const double m = lambda.minCoeff();
    if (m > best_min) {
      best_min = m;
      best = static_cast<int>(s);
      best_lambda = lambda;
      if (m >= -1e-12) break;
    }
  }
  if (best < 0) return kNaN;
  if (best_min < 0.0) {  // outside the hull: the nearest simplex, weights clipped
    best_lambda = best_lambda.cwiseMax(0.0);
    best_lambda /= best_lambda.sum();
  }
  double result = 0.0;
  for (int c = 0; c <= dims; ++c) result += best_lambda(c) * values[simplices[best][c]];
  return result;
}

struct FunctionDef {
  std::vector<int> inputs;
  std::vector<double> min, max;  // NaN: none
  std::vector<Extrapolate> extrapolate;
  std::vector<Interpolate> interpolate;
  int output = -1;
  std::shared_ptr<const GriddedData> gridded;
  std::shared_ptr<const UngriddedData> ungridded;
  std::string name;
};

double LookupGridded(const FunctionDef& f, const std::vector<double>& v) {
  const GriddedData& g = *f.gridded;
  const int d = static_cast<int>(g.breakpoints.size());
  std::vector<int> lower(d);
  std::vector<double> weight(d);
  std::vector<int> strides(d, 1);
  for (int k = d - 2; k >= 0; --k) strides[k] = strides[k + 1] * g.breakpoints[k + 1].size();
  for (int k = 0; k < d; ++k) {
    double x = v[f.inputs[k]];
    if (!std::isnan(f.min[k])) x = std::max(x, f.min[k]);
    if (!std::isnan(f.max[k])) x = std::min(x, f.max[k]);
    const std::vector<double>& b = g.breakpoints[k];
    const int n = static_cast<int>(b.size());
    if (n == 1) {
      lower[k] = 0;
      weight[k] = 0.0;
      continue;
    }
    int lo;
    if (x <= b.front()) {
      lo = 0;
    } else if (x >= b.back()) {
      lo = n - 2;
    } else {
      lo = static_cast<int>(std::upper_bound(b.begin(), b.end(), x) - b.begin()) - 1;
    }
    double w = (x - b[lo]) / (b[lo + 1] - b[lo]);
    const bool extrapolate_low =
        f.extrapolate[k] == Extrapolate::kMin || f.extrapolate[k] == Extrapolate::kBoth;
    const bool extrapolate_high =
        f.extrapolate[k] == Extrapolate::kMax || f.extrapolate[k] == Extrapolate::kBoth;
    if (w < 0.0 && !extrapolate_low) w = 0.0;
    if (w > 1.0 && !extrapolate_high) w = 1.0;
    switch (f.interpolate[k]) {
      case Interpolate::kLinear:
        break;
      case Interpolate::kDiscrete:
        w = w < 0.5 ? 0.0 : 1.0;
        break;
      case Interpolate::kFloor:
        w = w < 1.0 ? 0.0 : 1.0;
        break;
      case Interpolate::kCeiling:
        w = w > 0.0 ? 1.0 : 0.0;
        break;
    }
    lower[k] = lo;
    weight[k] = w;
  }
  double result = 0.0;
  const int corners = 1 << d;
  for (int c = 0; c < corners; ++c) {
    double w = 1.0;
    int flat = 0;
    bool skip = false;
    for (int k = 0; k < d; ++k) {
      const bool upper = (c >> k) & 1;
      if (upper && g.breakpoints[k].size() == 1) {
        skip = true;
        break;
      }
      flat += (lower[k] + (upper ? 1 : 0)) * strides[k];
      w *= upper ? weight[k] : 1.0 - weight[k];
    }
    if (!skip && w != 0.0) result += w * g.values[flat];
  }
  return result;
}

struct CheckSignal {
  int var = -1;
  double value = 0.0;
  double tolerance = -1.0;
  std::string label;
};
struct CheckShot {
  std::string name;
  std::vector<CheckSignal> inputs, outputs;
};

}  // namespace

struct DaveModel::Impl {
  std::string file;
  std::vector<DaveVariable> variables;
  std::map<std::string, int> index;
  std::vector<std::optional<Expr>> calculation;  // per variable
  std::vector<int> function_of;                  // per variable: function index or −1
  std::vector<FunctionDef> functions;
  std::vector<int> order;                    // computed variables in evaluation order
  std::vector<std::vector<int>> depends_on;  // per variable: the variables it reads
  std::vector<CheckShot> shots;

  std::string Where(int line, const std::string& message) const {
    return Located(file, line, message);
  }
  int VarOrThrow(const std::string& id, int line, const std::string& what) const {
    auto it = index.find(Trim(id));
    if (it == index.end()) {
      throw InputError(
          Where(line, what + " refers to varID '" + Trim(id) + "', which no variableDef defines"));
    }
    return it->second;
  }
  Expr ParseMath(const xml::Node& node) const;

  // The tables of a file by id (bpID, gtID, utID), while it is read.
  struct TableDefs {
    std::map<std::string, std::vector<double>> breakpoints;
    std::map<std::string, std::shared_ptr<const GriddedData>> gridded;
    std::map<std::string, std::shared_ptr<const UngriddedData>> ungridded;
  };
  // Reading, in the order of the steps of Parse.
  void Parse(const xml::Document& doc);
  void ParseVariableDefs(const std::vector<xml::Node>& defs);
  void ParseCalculations(const std::vector<xml::Node>& defs);
  void ParseBreakpointDefs(const xml::Node& root, TableDefs* tables) const;
  void ParseTableDefs(const xml::Node& root, TableDefs* tables) const;
  std::shared_ptr<const GriddedData> ParseGriddedTable(const xml::Node& table,
                                                       const TableDefs& tables) const;
  std::shared_ptr<const UngriddedData> ParseUngriddedTable(const xml::Node& table) const;
  void ParseFunction(const xml::Node& fn, const TableDefs& tables);
  void AddFunctionInput(const xml::Node& ref, FunctionDef* f) const;
  // The two forms of a function's table; each returns the dependent-variable element.
  xml::Node ParseSimpleFunction(const xml::Node& fn, FunctionDef* f) const;
  xml::Node ParseTableFunction(const xml::Node& fn, const TableDefs& tables, FunctionDef* f) const;
  void OrderByDependency();
  void ParseCheckData(const xml::Node& check);
  int MatchSignal(const xml::Node& signal, bool is_input) const;
};

Expr DaveModel::Impl::ParseMath(const xml::Node& node) const {
  const std::string name = node.name();
  Expr e;
  if (name == "cn") {
    const std::string type = node.AttributeOr("type", "real");
    if (type != "real" && type != "integer") {
      throw InputError(
          Where(node.line(), "<cn type=\"" + type + "\"> is not supported (use real or integer)"));
    }
    e.op = Op::kConst;
    e.value = xml::ParseNumber(node.Text(), file, node.line(), "<cn>");
    return e;
  }
  if (name == "ci") {
    e.op = Op::kVar;
    e.var = VarOrThrow(node.Text(), node.line(), "<ci>");
    return e;
  }
  if (name == "pi" || name == "exponentiale" || name == "true" || name == "false") {
    e.op = Op::kConst;
    e.value = name == "pi" ? kPi : name == "exponentiale" ? std::exp(1.0) : name == "true";
    return e;
  }
  if (name == "piecewise") {
    e.op = Op::kPiecewise;
    for (const xml::Node& c : node.Children()) {
      std::vector<xml::Node> parts = c.Children();
      if (c.name() == "piece" && parts.size() == 2) {
        e.args.push_back(ParseMath(parts[0]));
        e.args.push_back(ParseMath(parts[1]));
      } else if (c.name() == "otherwise" && parts.size() == 1 && !e.has_otherwise) {
        e.args.push_back(ParseMath(parts[0]));
        e.has_otherwise = true;
      } else {
        throw InputError(Where(c.line(),
                               "<piecewise> holds <piece> (value, condition) and one "
                               "<otherwise> (value); found <" +
                                   c.name() + ">"));
      }
    }
    return e;
  }
  if (name == "apply") {
    std::vector<xml::Node> children = node.Children();
    if (children.empty()) throw InputError(Where(node.line(), "<apply> without an operator"));
    const std::string op = children[0].name();
    if (op == "piecewise" && children.size() == 1) return ParseMath(children[0]);
    const int nargs = static_cast<int>(children.size()) - 1;
    OperatorInfo info{Op::kConst, 0, 0};
    if (op == "csymbol") {
      const std::string url = children[0].AttributeOr("definitionURL", "");
      if (url.size() >= 6 && url.compare(url.size() - 6, 6, "#atan2") == 0) {
        info = {Op::kAtan2, 2, 2};
      } else {
        throw InputError(Where(children[0].line(), "unsupported <csymbol definitionURL=\"" + url +
                                                       "\"> (only #atan2 is defined)"));
      }
    } else {
      auto it = Operators().find(op);
      if (it == Operators().end()) {
        throw InputError(Where(children[0].line(), "unsupported MathML operator <" + op + ">"));
      }
      info = it->second;
      if (op == "root" && children.size() > 1 && children[1].name() == "degree") {
        throw InputError(Where(children[1].line(), "<root> with a <degree> is not supported"));
      }
      if (op == "log" && children.size() > 1 && children[1].name() == "logbase") {
        throw InputError(Where(children[1].line(), "<log> with a <logbase> is not supported"));
      }
    }
    xml::CheckArgumentCount(op, info.min_args, info.max_args, nargs, file, node.line());
    e.op = info.op;
    for (int i = 1; i <= nargs; ++i) e.args.push_back(ParseMath(children[i]));
    return e;
  }
  throw InputError(Where(node.line(), "unsupported MathML element <" + name + ">"));
}

namespace {

std::vector<double> IncreasingOrThrow(const xml::Node& node, const std::string& file,
                                      const std::string& what) {
  std::vector<double> b = xml::ParseNumberList(node.Text(), file, node.line(), what);
  if (b.empty()) throw InputError(Located(file, node.line(), what + " is empty"));
  xml::CheckIncreasing(b, file, {node.line()}, what);
  return b;
}

Extrapolate ParseExtrapolate(const std::string& text, const std::string& file, int line) {
  if (text == "neither") return Extrapolate::kNeither;
  if (text == "min") return Extrapolate::kMin;
  if (text == "max") return Extrapolate::kMax;
  if (text == "both") return Extrapolate::kBoth;
  throw InputError(
      Located(file, line, "extrapolate=\"" + text + "\": expected neither, min, max or both"));
}

Interpolate ParseInterpolate(const std::string& text, const std::string& file, int line) {
  if (text == "linear") return Interpolate::kLinear;
  if (text == "discrete") return Interpolate::kDiscrete;
  if (text == "floor") return Interpolate::kFloor;
  if (text == "ceiling") return Interpolate::kCeiling;
  throw InputError(Located(file, line,
                           "interpolate=\"" + text +
                               "\" is not supported (linear, discrete, floor, "
                               "ceiling)"));
}

std::optional<double> OptionalNumber(const xml::Node& node, const char* attribute,
                                     const std::string& file) {
  std::optional<std::string> text = node.Attribute(attribute);
  if (!text || Trim(*text).empty()) return std::nullopt;
  return xml::ParseNumber(*text, file, node.line(), std::string(attribute) + "=");
}

// σ per grid point of an additive normalPDF uncertainty (σ = bound / numSigmas), when the
// table has one; other uncertainty forms are accepted and ignored.
std::vector<double> ParseSigma(const xml::Node& table, size_t count, const std::string& file) {
  xml::Node uncertainty = table.Child("uncertainty");
  if (!uncertainty || uncertainty.AttributeOr("effect", "") != "additive") return {};
  xml::Node pdf = uncertainty.Child("normalPDF");
  if (!pdf) return {};
  const double sigmas =
      xml::ParseNumber(pdf.AttributeOr("numSigmas", "1"), file, pdf.line(), "numSigmas");
  xml::Node bounds = pdf.Child("bounds");
  if (!bounds) return {};
  xml::Node data = bounds.Child("dataTable");
  std::vector<double> values = xml::ParseNumberList(data ? data.Text() : bounds.Text(), file,
                                                    bounds.line(), "uncertainty bounds");
  if (values.size() == 1 && count > 1) values.assign(count, values[0]);
  if (values.size() != count) {
    throw InputError(Located(file, bounds.line(),
                             "uncertainty bounds: expected " + std::to_string(count) +
                                 " values, found " + std::to_string(values.size())));
  }
  for (double& v : values) v /= sigmas;
  return values;
}

}  // namespace

void DaveModel::Impl::Parse(const xml::Document& doc) {
  const xml::Node root = doc.root();
  if (root.name() != "DAVEfunc") {
    throw InputError(
        Where(root.line(), "expected a <DAVEfunc> document, found <" + root.name() + ">"));
  }
  const std::vector<xml::Node> defs = root.Children("variableDef");
  ParseVariableDefs(defs);
  ParseCalculations(defs);
  TableDefs tables;
  ParseBreakpointDefs(root, &tables);
  ParseTableDefs(root, &tables);
  for (const xml::Node& fn : root.Children("function")) ParseFunction(fn, tables);
  OrderByDependency();
  if (xml::Node check = root.Child("checkData")) ParseCheckData(check);
}

void DaveModel::Impl::ParseVariableDefs(const std::vector<xml::Node>& defs) {
  for (const xml::Node& v : defs) {
    DaveVariable var;
    var.line = v.line();
    var.var_id = Trim(v.AttributeOr("varID", ""));
    var.name = v.AttributeOr("name", "");
    var.units = v.AttributeOr("units", "");
    if (var.var_id.empty()) throw InputError(Where(v.line(), "variableDef without a varID"));
    if (index.count(var.var_id) > 0) {
      throw InputError(
          Where(v.line(), "varID '" + var.var_id + "' is defined twice (first at line " +
                              std::to_string(variables[index[var.var_id]].line) + ")"));
    }
    var.is_input = static_cast<bool>(v.Child("isInput"));
    var.is_output = static_cast<bool>(v.Child("isOutput"));
    var.is_std_aiaa = static_cast<bool>(v.Child("isStdAIAA"));
    var.initial_value = OptionalNumber(v, "initialValue", file);
    var.min_value = OptionalNumber(v, "minValue", file);
    var.max_value = OptionalNumber(v, "maxValue", file);
    index[var.var_id] = static_cast<int>(variables.size());
    variables.push_back(var);
  }
  calculation.resize(variables.size());
  function_of.assign(variables.size(), -1);
}

void DaveModel::Impl::ParseCalculations(const std::vector<xml::Node>& defs) {
  for (size_t i = 0; i < defs.size(); ++i) {
    xml::Node calc = defs[i].Child("calculation");
    if (!calc) continue;
    xml::Node math = calc.Child("math");
    std::vector<xml::Node> content = math ? math.Children() : std::vector<xml::Node>();
    if (content.size() != 1) {
      throw InputError(Where(calc.line(), "<calculation> of '" + variables[i].var_id +
                                              "' must hold one <math> with one expression"));
    }
    calculation[i] = ParseMath(content[0]);
    variables[i].is_computed = true;
  }
}

void DaveModel::Impl::ParseBreakpointDefs(const xml::Node& root, TableDefs* tables) const {
  for (const xml::Node& b : root.Children("breakpointDef")) {
    const std::string id = Trim(b.AttributeOr("bpID", ""));
    xml::Node vals = xml::RequiredChild(b, "bpVals", file, "breakpointDef '" + id + "'");
    tables->breakpoints[id] = IncreasingOrThrow(vals, file, "breakpointDef '" + id + "'");
  }
}

void DaveModel::Impl::ParseTableDefs(const xml::Node& root, TableDefs* tables) const {
  for (const xml::Node& t : root.Children("griddedTableDef")) {
    tables->gridded[Trim(t.AttributeOr("gtID", ""))] = ParseGriddedTable(t, *tables);
  }
  for (const xml::Node& t : root.Children("ungriddedTableDef")) {
    tables->ungridded[Trim(t.AttributeOr("utID", ""))] = ParseUngriddedTable(t);
  }
}

std::shared_ptr<const GriddedData> DaveModel::Impl::ParseGriddedTable(
    const xml::Node& t, const TableDefs& tables) const {
  auto g = std::make_shared<GriddedData>();
  g->line = t.line();
  const std::string id = Trim(t.AttributeOr("gtID", ""));
  size_t count = 1;
  for (const xml::Node& r : t.Child("breakpointRefs").Children("bpRef")) {
    const std::string bp = Trim(r.AttributeOr("bpID", ""));
    auto it = tables.breakpoints.find(bp);
    if (it == tables.breakpoints.end()) {
      throw InputError(
          Where(r.line(), "bpRef refers to bpID '" + bp + "', which no breakpointDef defines"));
    }
    g->breakpoints.push_back(it->second);
    count *= it->second.size();
  }
  xml::Node data = xml::RequiredChild(t, "dataTable", file, "griddedTableDef '" + id + "'");
  g->values = xml::ParseNumberList(data.Text(), file, data.line(), "dataTable");
  if (g->values.size() != count) {
    throw InputError(Where(data.line(), "griddedTableDef '" + id + "': expected " +
                                            std::to_string(count) +
                                            " values (the product of the breakpoint counts), "
                                            "found " +
                                            std::to_string(g->values.size())));
  }
  g->sigma = ParseSigma(t, count, file);
  return std::shared_ptr<const GriddedData>(g);
}

std::shared_ptr<const UngriddedData> DaveModel::Impl::ParseUngriddedTable(
    const xml::Node& t) const {
  auto u = std::make_shared<UngriddedData>();
  u->line = t.line();
  for (const xml::Node& p : t.Children("dataPoint")) {
    std::vector<double> row = xml::ParseNumberList(p.Text(), file, p.line(), "dataPoint");
    if (row.size() < 2) throw InputError(Where(p.line(), "dataPoint needs inputs and a value"));
    if (u->dims == 0) u->dims = static_cast<int>(row.size()) - 1;
    if (static_cast<int>(row.size()) != u->dims + 1) {
      throw InputError(Where(p.line(), "dataPoint has " + std::to_string(row.size()) +
                                           " numbers, the first had " +
                                           std::to_string(u->dims + 1)));
    }
    u->points.push_back(Eigen::Map<Eigen::VectorXd>(row.data(), u->dims));
    u->values.push_back(row.back());
  }
  if (static_cast<int>(u->points.size()) < u->dims + 1) {
    throw InputError(Where(t.line(), "ungriddedTableDef needs at least dims + 1 dataPoints"));
  }
  u->lower = u->points[0];
  u->upper = u->points[0];
  for (const Eigen::VectorXd& p : u->points) {
    u->lower = u->lower.cwiseMin(p);
    u->upper = u->upper.cwiseMax(p);
  }
  return std::shared_ptr<const UngriddedData>(u);
}

void DaveModel::Impl::ParseFunction(const xml::Node& fn, const TableDefs& tables) {
  FunctionDef f;
  f.name = fn.AttributeOr("name", "");
  const xml::Node dep = fn.Child("independentVarPts") ? ParseSimpleFunction(fn, &f)
                                                      : ParseTableFunction(fn, tables, &f);
  f.output = VarOrThrow(dep.AttributeOr("varID", ""), dep.line(), "dependent var");
  if (variables[f.output].is_computed) {
    throw InputError(Where(fn.line(), "variable '" + variables[f.output].var_id +
                                          "' is computed twice (calculation or function)"));
  }
  variables[f.output].is_computed = true;
  function_of[f.output] = static_cast<int>(functions.size());
  functions.push_back(std::move(f));
}

void DaveModel::Impl::AddFunctionInput(const xml::Node& ref, FunctionDef* f) const {
  f->inputs.push_back(VarOrThrow(ref.AttributeOr("varID", ""), ref.line(), "independent var"));
  std::optional<double> lo = OptionalNumber(ref, "min", file);
  std::optional<double> hi = OptionalNumber(ref, "max", file);
  f->min.push_back(lo ? *lo : kNaN);
  f->max.push_back(hi ? *hi : kNaN);
  f->extrapolate.push_back(
      ParseExtrapolate(ref.AttributeOr("extrapolate", "neither"), file, ref.line()));
  f->interpolate.push_back(
      ParseInterpolate(ref.AttributeOr("interpolate", "linear"), file, ref.line()));
}

xml::Node DaveModel::Impl::ParseSimpleFunction(const xml::Node& fn, FunctionDef* f) const {
  const xml::Node pts = fn.Child("independentVarPts");
  AddFunctionInput(pts, f);
  xml::Node dep = xml::RequiredChild(fn, "dependentVarPts", file, "function");
  auto g = std::make_shared<GriddedData>();
  g->line = pts.line();
  g->breakpoints.push_back(IncreasingOrThrow(pts, file, "independentVarPts"));
  g->values = xml::ParseNumberList(dep.Text(), file, dep.line(), "dependentVarPts");
  if (g->values.size() != g->breakpoints[0].size()) {
    throw InputError(Where(
        dep.line(), "dependentVarPts has " + std::to_string(g->values.size()) + " values for " +
                        std::to_string(g->breakpoints[0].size()) + " independentVarPts"));
  }
  f->gridded = g;
  return dep;
}

xml::Node DaveModel::Impl::ParseTableFunction(const xml::Node& fn, const TableDefs& tables,
                                              FunctionDef* f) const {
  for (const xml::Node& ref : fn.Children("independentVarRef")) AddFunctionInput(ref, f);
  xml::Node dep = xml::RequiredChild(fn, "dependentVarRef", file, "function");
  xml::Node defn = xml::RequiredChild(fn, "functionDefn", file, "function");
  for (const xml::Node& c : defn.Children()) {
    const std::string n = c.name();
    // griddedTable / ungriddedTable: the DAVE-ML 1.x names, still in published files.
    if (n == "griddedTableDef" || n == "griddedTable") {
      f->gridded = ParseGriddedTable(c, tables);
    } else if (n == "ungriddedTableDef" || n == "ungriddedTable") {
      f->ungridded = ParseUngriddedTable(c);
    } else if (n == "griddedTableRef" || n == "ungriddedTableRef") {
      // Some published files point a griddedTableRef at an ungridded table: accept
      // either reference for either kind.
      const std::string id = Trim(c.AttributeOr(n == "griddedTableRef" ? "gtID" : "utID", ""));
      if (tables.gridded.count(id) > 0) {
        f->gridded = tables.gridded.at(id);
      } else if (tables.ungridded.count(id) > 0) {
        f->ungridded = tables.ungridded.at(id);
      } else {
        throw InputError(Where(
            c.line(), n + " refers to table '" + id + "', which no table definition defines"));
      }
    } else if (n != "description" && n != "provenance" && n != "provenanceRef") {
      throw InputError(Where(c.line(), "unsupported <" + n + "> in <functionDefn>"));
    }
  }
  if (!f->gridded && !f->ungridded) {
    throw InputError(Where(defn.line(), "functionDefn without a table"));
  }
  const size_t dims =
      f->gridded ? f->gridded->breakpoints.size() : static_cast<size_t>(f->ungridded->dims);
  if (dims != f->inputs.size()) {
    throw InputError(Where(fn.line(), "function '" + f->name + "' has " +
                                          std::to_string(f->inputs.size()) +
                                          " independent variables for a " + std::to_string(dims) +
                                          "-dimensional table"));
  }
  return dep;
}

// Dependency order (depth-first; a cycle is an error naming the variable).
void DaveModel::Impl::OrderByDependency() {
  depends_on.assign(variables.size(), {});
  internal::VisitInDependencyOrder(
      static_cast<int>(variables.size()),
      [&](int i, const std::function<void(int)>& visit) {
        std::vector<int>& deps = depends_on[i];
        if (calculation[i]) CollectVars(*calculation[i], &deps);
        if (function_of[i] >= 0) deps = functions[function_of[i]].inputs;
        for (int d : deps) visit(d);
      },
      [&](int i) {
        if (variables[i].is_computed) order.push_back(i);
      },
      [&](int i) {
        return Where(variables[i].line, "variable '" + variables[i].var_id + "' depends on itself");
      });
}

int DaveModel::Impl::MatchSignal(const xml::Node& signal, bool is_input) const {
  if (xml::Node id = signal.Child("varID")) return VarOrThrow(id.Text(), id.line(), "signal");
  xml::Node name = signal.Child("signalName");
  if (!name) throw InputError(Where(signal.line(), "signal without varID or signalName"));
  const std::string wanted = Trim(name.Text());
  int best = -1, best_score = -1;
  for (int i = 0; i < static_cast<int>(variables.size()); ++i) {
    if (Trim(variables[i].name) != wanted) continue;
    const DaveVariable& v = variables[i];
    const int score = is_input ? (!v.is_computed ? 2 : 0) + (v.is_input ? 1 : 0)
                               : (v.is_output ? 2 : 0) + (v.is_computed ? 1 : 0);
    if (score > best_score) {
      best = i;
      best_score = score;
    }
  }
  if (best < 0) {
    throw InputError(Where(name.line(), "signalName '" + wanted + "' names no variableDef"));
  }
  return best;
}

void DaveModel::Impl::ParseCheckData(const xml::Node& check) {
  for (const xml::Node& shot : check.Children("staticShot")) {
    CheckShot s;
    s.name = shot.AttributeOr("name", "shot " + std::to_string(shots.size() + 1));
    for (const char* part : {"checkInputs", "checkOutputs"}) {
      const bool is_input = std::string(part) == "checkInputs";
      for (const xml::Node& signal : shot.Child(part).Children("signal")) {
        CheckSignal cs;
        cs.var = MatchSignal(signal, is_input);
        xml::Node value = xml::RequiredChild(signal, "signalValue", file, "signal");
        cs.value = xml::ParseNumber(value.Text(), file, value.line(), "signalValue");
        if (xml::Node tol = signal.Child("tol")) {
          cs.tolerance = xml::ParseNumber(tol.Text(), file, tol.line(), "tol");
        }
        cs.label = variables[cs.var].var_id;
        (is_input ? s.inputs : s.outputs).push_back(cs);
      }
    }
    shots.push_back(std::move(s));
  }
}

DaveModel::DaveModel() : impl_(std::make_unique<Impl>()) {}
DaveModel::DaveModel(DaveModel&&) noexcept = default;
DaveModel& DaveModel::operator=(DaveModel&&) noexcept = default;
DaveModel::~DaveModel() = default;

DaveModel DaveModel::ReadFile(const std::string& path) {
  DaveModel model;
  model.impl_->file = path;
  model.impl_->Parse(xml::Document::ParseFile(path));
  return model;
}

DaveModel DaveModel::ReadString(const std::string& text, const std::string& name) {
  DaveModel model;
  model.impl_->file = name;
  model.impl_->Parse(xml::Document::ParseString(text, name));
  return model;
}

const std::string& DaveModel::file() const { return impl_->file; }
const std::vector<DaveVariable>& DaveModel::variables() const { return impl_->variables; }
int DaveModel::Find(const std::string& var_id) const {
  auto it = impl_->index.find(var_id);
  return it == impl_->index.end() ? -1 : it->second;
}
int DaveModel::check_shot_count() const { return static_cast<int>(impl_->shots.size()); }

std::optional<GriddedTable> DaveModel::Table(const std::string& var_id) const {
  const int i = Find(var_id);
  if (i < 0 || impl_->function_of[i] < 0) return std::nullopt;
  const FunctionDef& f = impl_->functions[impl_->function_of[i]];
  if (!f.gridded) return std::nullopt;
  std::vector<std::string> names;
  for (int v : f.inputs) names.push_back(impl_->variables[v].var_id);
  return GriddedTable(names, f.gridded->breakpoints, f.gridded->values, var_id);
}

std::optional<GriddedTable> DaveModel::SigmaTable(const std::string& var_id) const {
  std::optional<GriddedTable> table = Table(var_id);
  if (!table) return std::nullopt;
  const GriddedData& g = *impl_->functions[impl_->function_of[Find(var_id)]].gridded;
  if (g.sigma.empty()) return std::nullopt;
  return GriddedTable(table->variables(), g.breakpoints, g.sigma, var_id + " sigma");
}

std::vector<double> DaveModel::InitialValues() const {
  std::vector<double> values(impl_->variables.size(), kNaN);
  for (size_t i = 0; i < values.size(); ++i) {
    if (impl_->variables[i].initial_value) values[i] = *impl_->variables[i].initial_value;
  }
  return values;
}

bool DaveModel::Evaluate(std::vector<double>* values, std::string* message) const {
  const Impl& m = *impl_;
  std::vector<double>& v = *values;
  if (v.size() != m.variables.size()) {
    if (message) *message = m.file + ": Evaluate needs one value per variable";
    return false;
  }
  for (int i : m.order) {
    for (int d : m.depends_on[i]) {
      if (std::isnan(v[d])) {
        if (message) {
          *message = m.file + ": '" + m.variables[i].var_id + "' needs '" + m.variables[d].var_id +
                     "', which is not set (NaN)";
        }
        return false;
      }
    }
    double x;
    if (m.calculation[i]) {
      x = EvalExpr(*m.calculation[i], v);
    } else {
      const FunctionDef& f = m.functions[m.function_of[i]];
      if (f.gridded) {
        x = LookupGridded(f, v);
      } else {
        Eigen::VectorXd point(f.inputs.size());
        for (size_t k = 0; k < f.inputs.size(); ++k) {
          double xi = v[f.inputs[k]];
          if (!std::isnan(f.min[k])) xi = std::max(xi, f.min[k]);
          if (!std::isnan(f.max[k])) xi = std::min(xi, f.max[k]);
          point(k) = xi;
        }
        x = f.ungridded->Interpolate(point);
      }
    }
    const DaveVariable& var = m.variables[i];
    if (var.min_value) x = std::max(x, *var.min_value);
    if (var.max_value) x = std::min(x, *var.max_value);
    if (!std::isfinite(x)) {
      if (message) *message = m.file + ": '" + var.var_id + "' evaluates to " + std::to_string(x);
      return false;
    }
    v[i] = x;
  }
  return true;
}

double DaveModel::Evaluate(const std::vector<std::pair<std::string, double>>& inputs,
                           const std::string& output) const {
  std::vector<double> values = InitialValues();
  for (const auto& [id, value] : inputs) {
    const int i = Find(id);
    if (i < 0) throw InputError(impl_->file + ": no variable '" + id + "'");
    values[i] = value;
  }
  const int out = Find(output);
  if (out < 0) throw InputError(impl_->file + ": no variable '" + output + "'");
  std::string message;
  if (!Evaluate(&values, &message)) throw InputError(message);
  return values[out];
}

std::string DaveCheckSummary::Report() const {
  std::ostringstream out;
  out << shots << " static shots, " << signals << " outputs compared, " << failures
      << " outside tolerance; worst |error|/tol = " << worst_ratio;
  for (const std::string& f : failure_messages) out << "\n  " << f;
  return out.str();
}

DaveCheckSummary DaveModel::RunCheckData() const {
  DaveCheckSummary summary;
  for (const CheckShot& shot : impl_->shots) {
    ++summary.shots;
    std::vector<double> values = InitialValues();
    for (const CheckSignal& s : shot.inputs) values[s.var] = s.value;
    std::string message;
    const bool ok = Evaluate(&values, &message);
    for (const CheckSignal& s : shot.outputs) {
      ++summary.signals;
      const double tol =
          s.tolerance >= 0.0 ? s.tolerance : 1e-6 * std::max(1.0, std::fabs(s.value));
      const double computed = ok ? values[s.var] : kNaN;
      const double error = std::fabs(computed - s.value);
      const double ratio = tol > 0.0 ? error / tol : (error == 0.0 ? 0.0 : HUGE_VAL);
      if (std::isfinite(ratio)) summary.worst_ratio = std::max(summary.worst_ratio, ratio);
      if (!ok || !(error <= tol)) {
        ++summary.failures;
        std::ostringstream line;
        line << "shot '" << shot.name << "': " << s.label << " expected " << s.value
             << ", computed " << (ok ? xml::FormatExact(computed) : message) << ", tol " << tol;
        summary.failure_messages.push_back(line.str());
      }
    }
  }
  return summary;
}

}  // namespace mlid
