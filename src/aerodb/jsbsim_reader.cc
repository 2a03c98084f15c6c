// SPDX-License-Identifier: Apache-2.0
// JsbsimAeroModel: reads and evaluates the aerodynamics of a JSBSim fdm_config.
#include <algorithm>
#include <cmath>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <set>
#include <sstream>

#include "aerodb/jsbsim_units.h"
#include "mlid/aerodb/gridded_table.h"
#include "mlid/aerodb/jsbsim.h"
#include "mlid/aerodb/xml.h"
#include "mlid/error.h"

namespace mlid {
namespace {

using aircraft::AeroLoads;
using aircraft::AeroState;

using internal::jsbsim::kDegPerRad;
using internal::jsbsim::kFt;
using internal::jsbsim::kIn;
using internal::jsbsim::kLbf;
using internal::jsbsim::kLbm;
using internal::jsbsim::kPi;
using internal::jsbsim::kPsf;
using internal::jsbsim::kSlugFt2;
using internal::jsbsim::kSlugFt3;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string Trim(const std::string& s) { return xml::TrimSpace(s); }

// ------------------------------------------------------------------ state properties

enum class StateProperty {
  kQbarPsf,
  kQbarArea,
  kSw,
  kBw,
  kCbarw,
  kCi2vel,
  kBi2vel,
  kAlphaRad,
  kAlphaDeg,
  kBetaRad,
  kBetaDeg,
  kMagBetaRad,
  kMagBetaDeg,
  kAlphadotRad,
  kAlphadotDeg,
  kBetadotRad,
  kBetadotDeg,
  kP,
  kQ,
  kR,
  kVt,
  kMach,
  kU,
  kV,
  kW,
  kRho,
  kHslFt,
  kHslM,
  kHaglFt,
  kHoverB,
};

const std::map<std::string, StateProperty>& StateProperties() {
  static const std::map<std::string, StateProperty> table = {
      {"aero/qbar-psf", StateProperty::kQbarPsf},
      {"aero/qbar-area", StateProperty::kQbarArea},
      {"metrics/Sw-sqft", StateProperty::kSw},
      {"metrics/bw-ft", StateProperty::kBw},
      {"metrics/cbarw-ft", StateProperty::kCbarw},
      {"aero/ci2vel", StateProperty::kCi2vel},
      {"aero/bi2vel", StateProperty::kBi2vel},
      {"aero/alpha-rad", StateProperty::kAlphaRad},
      {"aero/alpha-deg", StateProperty::kAlphaDeg},
      {"aero/beta-rad", StateProperty::kBetaRad},
      {"aero/beta-deg", StateProperty::kBetaDeg},
      {"aero/mag-beta-rad", StateProperty::kMagBetaRad},
      {"aero/mag-beta-deg", StateProperty::kMagBetaDeg},
      {"aero/alphadot-rad_sec", StateProperty::kAlphadotRad},
      {"aero/alphadot-deg_sec", StateProperty::kAlphadotDeg},
      {"aero/betadot-rad_sec", StateProperty::kBetadotRad},
      {"aero/betadot-deg_sec", StateProperty::kBetadotDeg},
      {"velocities/p-aero-rad_sec", StateProperty::kP},
      {"velocities/q-aero-rad_sec", StateProperty::kQ},
      {"velocities/r-aero-rad_sec", StateProperty::kR},
      {"velocities/p-rad_sec", StateProperty::kP},
      {"velocities/q-rad_sec", StateProperty::kQ},
      {"velocities/r-rad_sec", StateProperty::kR},
      {"velocities/vt-fps", StateProperty::kVt},
      {"velocities/mach", StateProperty::kMach},
      {"velocities/u-aero-fps", StateProperty::kU},
      {"velocities/v-aero-fps", StateProperty::kV},
      {"velocities/w-aero-fps", StateProperty::kW},
      {"atmosphere/rho-slugs_ft3", StateProperty::kRho},
      {"position/h-sl-ft", StateProperty::kHslFt},
      {"position/h-sl-meters", StateProperty::kHslM},
      {"position/h-agl-ft", StateProperty::kHaglFt},
      {"aero/h_b-cg-ft", StateProperty::kHoverB},
      {"aero/h_b-mac-ft", StateProperty::kHoverB},
  };
  return table;
}

// ------------------------------------------------------------------ function language

enum class FOp {
  kValue,
  kSlot,
  kTable,
  kProduct,
  kSum,
  kDifference,
  kQuotient,
  kPow,
  kSqrt,
  kAbs,
  kSign,
  kSin,
  kCos,
  kTan,
  kAsin,
  kAcos,
  kAtan,
  kAtan2,
  kExp,
  kLn,
  kLog2,
  kLog10,
  kToRadians,
  kToDegrees,
  kMin,
  kMax,
  kAvg,
  kFraction,
  kInteger,
  kMod,
  kFloor,
  kCeil,
  kLt,
  kLe,
  kGt,
  kGe,
  kEq,
  kNq,
  kAnd,
  kOr,
  kNot,
  kIfThen,
  kSwitch,
  kInterpolate1d,
};

struct FNode {
  FOp op = FOp::kValue;
  double value = 0.0;  // kValue; kSlot: the sign (−1 for "-name")
  int index = -1;      // kSlot: slot; kTable: table
  std::vector<FNode> args;
};

struct FOpInfo {
  FOp op;
  int min_args, max_args;  // −1: any
};

const std::map<std::string, FOpInfo>& FunctionOperators() {
  static const std::map<std::string, FOpInfo> table = {
      {"product", {FOp::kProduct, 1, -1}},
      {"sum", {FOp::kSum, 1, -1}},
      {"difference", {FOp::kDifference, 1, -1}},
      {"quotient", {FOp::kQuotient, 2, 2}},
      {"pow", {FOp::kPow, 2, 2}},
      {"sqrt", {FOp::kSqrt, 1, 1}},
      {"abs", {FOp::kAbs, 1, 1}},
      {"sign", {FOp::kSign, 1, 1}},
      {"sin", {FOp::kSin, 1, 1}},
      {"cos", {FOp::kCos, 1, 1}},
      {"tan", {FOp::kTan, 1, 1}},
      {"asin", {FOp::kAsin, 1, 1}},
      {"acos", {FOp::kAcos, 1, 1}},
      {"atan", {FOp::kAtan, 1, 1}},
      {"atan2", {FOp::kAtan2, 2, 2}},
      {"exp", {FOp::kExp, 1, 1}},
      {"ln", {FOp::kLn, 1, 1}},
      {"log2", {FOp::kLog2, 1, 1}},
      {"log10", {FOp::kLog10, 1, 1}},
      {"toradians", {FOp::kToRadians, 1, 1}},
      {"todegrees", {FOp::kToDegrees, 1, 1}},
      {"min", {FOp::kMin, 1, -1}},
      {"max", {FOp::kMax, 1, -1}},
      {"avg", {FOp::kAvg, 1, -1}},
      {"fraction", {FOp::kFraction, 1, 1}},
      {"integer", {FOp::kInteger, 1, 1}},
      {"mod", {FOp::kMod, 2, 2}},
      {"fmod", {FOp::kMod, 2, 2}},
      {"floor", {FOp::kFloor, 1, 1}},
      {"ceil", {FOp::kCeil, 1, 1}},
      {"lt", {FOp::kLt, 2, 2}},
      {"le", {FOp::kLe, 2, 2}},
      {"gt", {FOp::kGt, 2, 2}},
      {"ge", {FOp::kGe, 2, 2}},
      {"eq", {FOp::kEq, 2, 2}},
      {"nq", {FOp::kNq, 2, 2}},
      {"and", {FOp::kAnd, 1, -1}},
      {"or", {FOp::kOr, 1, -1}},
      {"not", {FOp::kNot, 1, 1}},
      {"ifthen", {FOp::kIfThen, 3, 3}},
      {"switch", {FOp::kSwitch, 2, -1}},
      {"interpolate1d", {FOp::kInterpolate1d, 3, -1}},
  };
  return table;
}

// A JSBSim table: 1-D and 2-D as one GriddedTable ([row] or [row, column]); 3-D as 2-D
// subtables at the `table` breakpoints, each interpolated on its own grid and then
// linearly across them (JSBSim allows each subtable its own breakpoints).
struct JTable {
  std::vector<int> slots;  // row, column, table
  GriddedTable grid;
  std::vector<double> table_breakpoints;
  std::vector<GriddedTable> subtables;
  int line = 0;
};

enum class SlotKind { kState, kInput, kInputMagnitude, kConstant, kFunction };
struct Slot {
  std::string name;
  SlotKind kind = SlotKind::kConstant;
  StateProperty state = StateProperty::kQbarPsf;
  int input = -1;
  double scale = 1.0;
  double constant = 0.0;
  int function = -1;
};

struct JFunction {
  std::string name;
  FNode body;
  int line = 0;
  int slot = -1;
  // The functions the body reads (directly or as a table's independent variable), each
  // once: the edges of the walks that order evaluation and find cycles without recursion
  // (a chain of thousands of functions must not overflow the stack).
  std::vector<int> uses;
};

enum class AxisName { kDrag, kSide, kLift, kX, kY, kZ, kRoll, kPitch, kYaw };

struct Axis {
  AxisName name;
  bool stability = false;      // X/Y/Z frame="STABILITY"
  std::vector<int> functions;  // slots of the axis's functions
};

}  // namespace

struct JsbsimAeroModel::Impl {
  std::string file;
  std::vector<std::string> input_names;
  double area_sqft = 0.0, span_ft = 0.0, chord_ft = 0.0;
  Eigen::Vector3d aerorp_m = Eigen::Vector3d::Zero();
  std::vector<Slot> slots;
  std::map<std::string, int> slot_of;
  std::vector<JFunction> functions;
  std::vector<JTable> tables;
  std::vector<Axis> axes;

  std::string Where(int line, const std::string& message) const {
    return Located(file, line, message);
  }

  // ------------------------------------------------------------ parsing
  int SlotOrThrow(const std::string& raw, int line) const {
    std::string name = Trim(raw);
    auto it = slot_of.find(name);
    if (it == slot_of.end()) {
      throw InputError(Where(line, "unknown property '" + name +
                                       "': not a state property, an input binding, a "
                                       "constant, nor a function of this file"));
    }
    return it->second;
  }

  FNode ParsePropertyRef(const xml::Node& node) const {
    FNode n;
    n.op = FOp::kSlot;
    std::string name = Trim(node.Text());
    n.value = 1.0;
    if (!name.empty() && name[0] == '-') {
      n.value = -1.0;
      name = name.substr(1);
    }
    n.index = SlotOrThrow(name, node.line());
    return n;
  }

  FNode ParseExpression(const xml::Node& node) {
    const std::string name = node.name();
    FNode n;
    if (name == "value" || name == "v") {
      n.op = FOp::kValue;
      n.value = xml::ParseNumber(node.Text(), file, node.line(), "<" + name + ">");
      return n;
    }
    if (name == "property" || name == "p") return ParsePropertyRef(node);
    if (name == "pi") {
      n.value = kPi;
      return n;
    }
    if (name == "table" || name == "t") {
      n.op = FOp::kTable;
      n.index = ParseTable(node);
      return n;
    }
    auto it = FunctionOperators().find(name);
    if (it == FunctionOperators().end()) {
      throw InputError(Where(node.line(), "unknown function element <" + name + ">"));
    }
    n.op = it->second.op;
    for (const xml::Node& c : node.Children()) {
      if (c.name() == "description" || c.name() == "documentation") continue;
      n.args.push_back(ParseExpression(c));
    }
    const int count = static_cast<int>(n.args.size());
    xml::CheckArgumentCount(name, it->second.min_args, it->second.max_args, count, file,
                            node.line());
    if (n.op == FOp::kInterpolate1d && count % 2 != 1) {
      throw InputError(Where(node.line(), "<interpolate1d> takes an argument and (x, y) pairs"));
    }
    return n;
  }

  // Parses the lines of a tableData: 1-D rows "x y"; 2-D a header of column breakpoints,
  // then rows "row v_1 ... v_n". Returns a GriddedTable over `vars`.
  GriddedTable ParseTableData(const xml::Node& data, int dims, const std::vector<std::string>& vars,
                              const std::string& what) const {
    std::vector<std::vector<double>> rows;
    std::vector<int> lines;
    const std::string text = data.Text();
    int line = data.line();
    size_t start = 0;
    while (start <= text.size()) {
      size_t end = text.find('\n', start);
      if (end == std::string::npos) end = text.size();
      const std::string piece = text.substr(start, end - start);
      std::vector<double> row = xml::ParseNumberList(piece, file, line, what);
      if (!row.empty()) {
        rows.push_back(row);
        lines.push_back(line);
      }
      ++line;
      start = end + 1;
    }
    std::vector<double> row_bp, values, column_bp;
    if (dims == 1) {
      for (size_t r = 0; r < rows.size(); ++r) {
        if (rows[r].size() != 2) {
          throw InputError(Where(lines[r], what + ": a 1-D table row holds 2 numbers, found " +
                                               std::to_string(rows[r].size())));
        }
        row_bp.push_back(rows[r][0]);
        values.push_back(rows[r][1]);
      }
      if (row_bp.empty()) throw InputError(Where(data.line(), what + ": no rows"));
      xml::CheckIncreasing(row_bp, file, lines, what);
      return GriddedTable(vars, {row_bp}, values, what);
    }
    if (rows.size() < 2) throw InputError(Where(data.line(), what + ": no rows"));
    column_bp = rows[0];
    xml::CheckIncreasing(column_bp, file, {lines[0]}, what);
    for (size_t r = 1; r < rows.size(); ++r) {
      if (rows[r].size() != column_bp.size() + 1) {
        throw InputError(Where(lines[r], what + ": a row holds its breakpoint and " +
                                             std::to_string(column_bp.size()) + " values, found " +
                                             std::to_string(rows[r].size()) + " numbers"));
      }
      row_bp.push_back(rows[r][0]);
      values.insert(values.end(), rows[r].begin() + 1, rows[r].end());
    }
    xml::CheckIncreasing(row_bp, file, std::vector<int>(lines.begin() + 1, lines.end()), what);
    return GriddedTable(vars, {row_bp, column_bp}, values, what);
  }

  int ParseTable(const xml::Node& node) {
    JTable t;
    t.line = node.line();
    int row = -1, column = -1, table = -1;
    for (const xml::Node& v : node.Children("independentVar")) {
      const std::string lookup = v.AttributeOr("lookup", "row");
      const int slot = SlotOrThrow(v.Text(), v.line());
      int* target = lookup == "row"      ? &row
                    : lookup == "column" ? &column
                    : lookup == "table"  ? &table
                                         : nullptr;
      if (target == nullptr || *target >= 0) {
        throw InputError(Where(v.line(), "independentVar lookup=\"" + lookup +
                                             "\": expected one each of row, column, table"));
      }
      *target = slot;
    }
    if (row < 0 || (table >= 0 && column < 0)) {
      throw InputError(Where(node.line(),
                             "<table> needs a row (and for 3-D a column) "
                             "independentVar"));
    }
    const int dims = table >= 0 ? 3 : column >= 0 ? 2 : 1;
    t.slots = {row};
    if (column >= 0) t.slots.push_back(column);
    if (table >= 0) t.slots.push_back(table);
    std::vector<std::string> vars = {slots[row].name};
    if (column >= 0) vars.push_back(slots[column].name);
    const std::vector<xml::Node> data = node.Children("tableData");
    if (data.empty()) throw InputError(Where(node.line(), "<table> without <tableData>"));
    if (dims < 3) {
      if (data.size() != 1) {
        throw InputError(
            Where(data[1].line(), "a " + std::to_string(dims) + "-D table holds one <tableData>"));
      }
      t.grid = ParseTableData(data[0], dims, vars, "tableData");
    } else {
      for (const xml::Node& d : data) {
        std::optional<std::string> bp = d.Attribute("breakPoint");
        if (!bp) throw InputError(Where(d.line(), "3-D tableData without breakPoint"));
        const double b = xml::ParseNumber(*bp, file, d.line(), "breakPoint");
        if (!t.table_breakpoints.empty() && !(b > t.table_breakpoints.back())) {
          throw InputError(Where(d.line(),
                                 "tableData breakPoint values must be strictly "
                                 "increasing; " +
                                     xml::FormatExact(b) + " follows " +
                                     xml::FormatExact(t.table_breakpoints.back())));
        }
        t.table_breakpoints.push_back(b);
        t.subtables.push_back(ParseTableData(d, 2, vars, "tableData"));
      }
    }
    tables.push_back(std::move(t));
    return static_cast<int>(tables.size()) - 1;
  }

  // The <function> elements of <aerodynamics> in document order (axis functions where their
  // axis stands), and the axis each axis function adds to.
  struct FunctionNodes {
    std::vector<xml::Node> all;
    std::vector<std::pair<xml::Node, int>> of_axis;  // (node, axis index)
  };

  void Parse(const xml::Document& doc, const JsbsimReadOptions& options) {
    const xml::Node root = doc.root();
    if (root.name() != "fdm_config") {
      throw InputError(Where(root.line(), "expected a JSBSim <fdm_config> aircraft file, found <" +
                                              root.name() + ">"));
    }
    ParseMetrics(root);
    const xml::Node aero = AerodynamicsOrThrow(root);
    // Slots: state properties, inputs, constants, then the file's functions.
    AddStateAndOptionSlots(options);
    const FunctionNodes function_nodes = ScanAerodynamics(aero);
    ParseFunctions(function_nodes.all);
    for (const auto& [node, axis] : function_nodes.of_axis) {
      axes[axis].functions.push_back(slot_of[Trim(node.AttributeOr("name", ""))]);
    }
    CheckFunctionCycles();
  }

  // <metrics>: wing area, span, chord and the AERORP location.
  void ParseMetrics(const xml::Node& root) {
    const xml::Node metrics = root.Child("metrics");
    if (!metrics) throw InputError(Where(root.line(), "no <metrics>: the reference geometry"));
    ParseLength(metrics, "wingarea", &area_sqft);
    ParseLength(metrics, "wingspan", &span_ft);
    ParseLength(metrics, "chord", &chord_ft);
    for (const xml::Node& loc : metrics.Children("location")) {
      if (loc.AttributeOr("name", "") != "AERORP") continue;
      const std::string unit = loc.AttributeOr("unit", "IN");
      const double to_m = unit == "IN" ? kIn : unit == "FT" ? kFt : unit == "M" ? 1.0 : kNaN;
      if (std::isnan(to_m)) {
        throw InputError(Where(loc.line(), "location unit=\"" + unit + "\" is not supported"));
      }
      double xyz[3];
      const char* names[3] = {"x", "y", "z"};
      for (int k = 0; k < 3; ++k) {
        xml::Node c = loc.Child(names[k]);
        xyz[k] = c ? xml::ParseNumber(c.Text(), file, c.line(), names[k]) * to_m : 0.0;
      }
      aerorp_m = Eigen::Vector3d(-xyz[0], xyz[1], -xyz[2]);
    }
  }

  // A length (or, for wingarea, an area) of <metrics> in feet (square feet).
  void ParseLength(const xml::Node& metrics, const char* element, double* feet) const {
    xml::Node n = xml::RequiredChild(metrics, element, file, "<metrics>");
    const std::string unit = n.AttributeOr("unit", "FT");
    double v = xml::ParseNumber(n.Text(), file, n.line(), element);
    if (unit == "FT") {
    } else if (unit == "M") {
      v /= kFt;
    } else if (unit == "IN") {
      v *= kIn / kFt;
    } else if (unit == "FT2") {
    } else if (unit == "M2") {
      v /= kFt * kFt;
    } else {
      throw InputError(Where(n.line(), std::string("<") + element + "> unit=\"" + unit +
                                           "\" is not supported (FT, M, IN; FT2, M2)"));
    }
    if (!(v > 0.0)) throw InputError(Where(n.line(), std::string("<") + element + "> must be > 0"));
    *feet = v;
  }

  xml::Node AerodynamicsOrThrow(const xml::Node& root) const {
    const xml::Node aero = root.Child("aerodynamics");
    if (!aero) throw InputError(Where(root.line(), "no <aerodynamics> section"));
    if (aero.Attribute("file")) {
      throw InputError(Where(aero.line(),
                             "<aerodynamics file=...> (an external file) is not "
                             "supported; read that file instead"));
    }
    if (xml::Node shift = aero.Child("aero_ref_pt_shift_x")) {
      throw InputError(Where(shift.line(), "<aero_ref_pt_shift_x> is not supported"));
    }
    return aero;
  }

  void AddSlot(Slot s, int line) {
    if (slot_of.count(s.name) > 0) {
      throw InputError(Where(line, "property '" + s.name + "' is defined twice"));
    }
    slot_of[s.name] = static_cast<int>(slots.size());
    slots.push_back(std::move(s));
  }

  // The state properties, the options' input bindings (with fcs/mag- for fcs/ inputs) and
  // the options' constants.
  void AddStateAndOptionSlots(const JsbsimReadOptions& options) {
    for (const auto& [name, id] : StateProperties()) {
      Slot s;
      s.name = name;
      s.kind = SlotKind::kState;
      s.state = id;
      AddSlot(s, 0);
    }
    for (size_t i = 0; i < options.inputs.size(); ++i) {
      const JsbsimInputBinding& b = options.inputs[i];
      input_names.push_back(b.input);
      Slot s;
      s.name = b.property;
      s.kind = SlotKind::kInput;
      s.input = static_cast<int>(i);
      s.scale = b.scale;
      AddSlot(s, 0);
      if (b.property.rfind("fcs/", 0) == 0) {
        Slot m = s;
        m.name = "fcs/mag-" + b.property.substr(4);
        m.kind = SlotKind::kInputMagnitude;
        if (slot_of.count(m.name) == 0) AddSlot(m, 0);
      }
    }
    for (const auto& [name, value] : options.constants) {
      Slot s;
      s.name = name;
      s.kind = SlotKind::kConstant;
      s.constant = value;
      AddSlot(s, 0);
    }
  }

  // The children of <aerodynamics>: functions and axes are collected, <property>
  // constants become slots, the rest is skipped or refused.
  FunctionNodes ScanAerodynamics(const xml::Node& aero) {
    FunctionNodes found;
    for (const xml::Node& c : aero.Children()) {
      const std::string n = c.name();
      if (n == "function") {
        found.all.push_back(c);
      } else if (n == "axis") {
        const Axis axis = ParseAxis(c);
        for (const xml::Node& f : c.Children("function")) {
          found.all.push_back(f);
          found.of_axis.push_back({f, static_cast<int>(axes.size())});
        }
        axes.push_back(axis);
      } else if (n == "alphalimits" || n == "hysteresis_limits" || n == "description" ||
                 n == "documentation") {
        // Stall hysteresis limits drive JSBSim's aero/stall-hyst-norm, which here is a
        // constant of the options (docs/jsbsim.md).
      } else if (n == "property") {
        Slot s;
        s.name = Trim(c.Text());
        s.kind = SlotKind::kConstant;
        s.constant =
            xml::ParseNumber(c.AttributeOr("value", "0"), file, c.line(), "<property value>");
        if (slot_of.count(s.name) == 0) AddSlot(s, c.line());
      } else {
        throw InputError(Where(c.line(), "unsupported element <" + n + "> in <aerodynamics>"));
      }
    }
    return found;
  }

  // An <axis>'s name and frame (its functions are collected by ScanAerodynamics).
  Axis ParseAxis(const xml::Node& c) const {
    Axis axis;
    const std::string name = c.AttributeOr("name", "");
    const std::string frame = c.AttributeOr("frame", "BODY");
    static const std::map<std::string, AxisName> kAxes = {
        {"DRAG", AxisName::kDrag}, {"SIDE", AxisName::kSide},   {"LIFT", AxisName::kLift},
        {"X", AxisName::kX},       {"Y", AxisName::kY},         {"Z", AxisName::kZ},
        {"ROLL", AxisName::kRoll}, {"PITCH", AxisName::kPitch}, {"YAW", AxisName::kYaw}};
    auto it = kAxes.find(name);
    if (it == kAxes.end()) {
      throw InputError(Where(c.line(), "unknown axis name=\"" + name + "\""));
    }
    axis.name = it->second;
    const bool force_xyz =
        axis.name == AxisName::kX || axis.name == AxisName::kY || axis.name == AxisName::kZ;
    if (frame == "STABILITY" && force_xyz) {
      axis.stability = true;
    } else if (frame != "BODY" && !(frame == "WIND" && !force_xyz && axis.name != AxisName::kRoll &&
                                    axis.name != AxisName::kPitch && axis.name != AxisName::kYaw)) {
      throw InputError(Where(c.line(), "axis " + name + " with frame=\"" + frame +
                                           "\" is not supported (forces X/Y/Z: BODY or "
                                           "STABILITY; moments: BODY)"));
    }
    return axis;
  }

  // Every function gets its slot first (so that functions may name each other in any
  // order), then its body is parsed.
  void ParseFunctions(const std::vector<xml::Node>& function_nodes) {
    for (const xml::Node& f : function_nodes) {
      const std::string name = Trim(f.AttributeOr("name", ""));
      if (name.empty()) throw InputError(Where(f.line(), "<function> without a name"));
      Slot s;
      s.name = name;
      s.kind = SlotKind::kFunction;
      s.function = static_cast<int>(functions.size());
      AddSlot(s, f.line());
      JFunction jf;
      jf.name = name;
      jf.line = f.line();
      jf.slot = slot_of[name];
      functions.push_back(jf);
    }
    for (size_t i = 0; i < function_nodes.size(); ++i) {
      std::vector<xml::Node> body;
      for (const xml::Node& c : function_nodes[i].Children()) {
        if (c.name() != "description" && c.name() != "documentation") body.push_back(c);
      }
      if (body.size() != 1) {
        throw InputError(
            Where(function_nodes[i].line(), "<function name=\"" + functions[i].name +
                                                "\"> must hold exactly one operation, found " +
                                                std::to_string(body.size())));
      }
      functions[i].body = ParseExpression(body[0]);
      std::set<int> seen;
      VisitFunctionsUsed(functions[i].body, [&](int g) {
        if (seen.insert(g).second) functions[i].uses.push_back(g);
      });
    }
  }

  // Cycles are found at load time: one depth-first walk of the dependency graph with an
  // explicit stack (its depth is the length of the longest chain of functions).
  void CheckFunctionCycles() const {
    const int n = static_cast<int>(functions.size());
    std::vector<char> state(n, 0);              // 0 new, 1 on the stack, 2 finished
    std::vector<std::pair<int, size_t>> stack;  // (function, next use)
    for (int root = 0; root < n; ++root) {
      if (state[root] != 0) continue;
      state[root] = 1;
      stack.push_back({root, 0});
      while (!stack.empty()) {
        const int f = stack.back().first;
        const size_t k = stack.back().second;
        if (k == functions[f].uses.size()) {
          state[f] = 2;
          stack.pop_back();
          continue;
        }
        ++stack.back().second;
        const int g = functions[f].uses[k];
        if (state[g] == 1) {
          throw InputError(
              Where(functions[g].line, "function '" + functions[g].name + "' depends on itself"));
        }
        if (state[g] == 0) {
          state[g] = 1;
          stack.push_back({g, 0});
        }
      }
    }
  }

  // Calls visit(function) for each function an expression reads, directly or as a table's
  // independent variable, in the order the expression names them.
  void VisitFunctionsUsed(const FNode& n, const std::function<void(int)>& visit) const {
    if (n.op == FOp::kSlot && slots[n.index].kind == SlotKind::kFunction) {
      visit(slots[n.index].function);
    }
    if (n.op == FOp::kTable) {
      for (int s : tables[n.index].slots) {
        if (slots[s].kind == SlotKind::kFunction) visit(slots[s].function);
      }
    }
    for (const FNode& c : n.args) VisitFunctionsUsed(c, visit);
  }

  // ------------------------------------------------------------ evaluation
  struct Work {
    const AeroState<double>* state = nullptr;
    std::vector<double> value;
    std::vector<char> done;
    std::vector<std::pair<int, size_t>> stack;  // FunctionValue's walk (capacity reused)
  };

  double StateValue(StateProperty p, const AeroState<double>& s) const {
    const double v_fps = s.true_airspeed_mps / kFt;
    switch (p) {
      case StateProperty::kQbarPsf:
        return s.dynamic_pressure_pa / kPsf;
      case StateProperty::kQbarArea:
        return s.dynamic_pressure_pa / kPsf * area_sqft;
      case StateProperty::kSw:
        return area_sqft;
      case StateProperty::kBw:
        return span_ft;
      case StateProperty::kCbarw:
        return chord_ft;
      case StateProperty::kCi2vel:
        return v_fps > 0.0 ? chord_ft / (2.0 * v_fps) : 0.0;
      case StateProperty::kBi2vel:
        return v_fps > 0.0 ? span_ft / (2.0 * v_fps) : 0.0;
      case StateProperty::kAlphaRad:
        return s.alpha_rad;
      case StateProperty::kAlphaDeg:
        return s.alpha_rad * kDegPerRad;
      case StateProperty::kBetaRad:
        return s.beta_rad;
      case StateProperty::kBetaDeg:
        return s.beta_rad * kDegPerRad;
      case StateProperty::kMagBetaRad:
        return std::fabs(s.beta_rad);
      case StateProperty::kMagBetaDeg:
        return std::fabs(s.beta_rad) * kDegPerRad;
      case StateProperty::kAlphadotRad:
        return s.alpha_dot_rad_s;
      case StateProperty::kAlphadotDeg:
        return s.alpha_dot_rad_s * kDegPerRad;
      case StateProperty::kBetadotRad:
        return s.beta_dot_rad_s;
      case StateProperty::kBetadotDeg:
        return s.beta_dot_rad_s * kDegPerRad;
      case StateProperty::kP:
        return s.p_rad_s;
      case StateProperty::kQ:
        return s.q_rad_s;
      case StateProperty::kR:
        return s.r_rad_s;
      case StateProperty::kVt:
        return v_fps;
      case StateProperty::kMach:
        return s.mach;
      case StateProperty::kU:
        return v_fps * std::cos(s.alpha_rad) * std::cos(s.beta_rad);
      case StateProperty::kV:
        return v_fps * std::sin(s.beta_rad);
      case StateProperty::kW:
        return v_fps * std::sin(s.alpha_rad) * std::cos(s.beta_rad);
      case StateProperty::kRho:
        return s.density_kg_m3 / kSlugFt3;
      case StateProperty::kHslFt:
        return s.altitude_m / kFt;
      case StateProperty::kHslM:
        return s.altitude_m;
      case StateProperty::kHaglFt:
        return s.height_above_ground_m / kFt;
      case StateProperty::kHoverB:
        return s.height_above_ground_m / kFt / span_ft;
    }
    return kNaN;
  }

  double SlotValue(int i, Work* w) const {
    if (w->done[i]) return w->value[i];
    const Slot& s = slots[i];
    double v = kNaN;
    switch (s.kind) {
      case SlotKind::kState:
        v = StateValue(s.state, *w->state);
        break;
      case SlotKind::kInput:
        v = s.input < w->state->inputs.size() ? s.scale * w->state->inputs[s.input] : kNaN;
        break;
      case SlotKind::kInputMagnitude:
        v = s.input < w->state->inputs.size() ? std::fabs(s.scale * w->state->inputs[s.input])
                                              : kNaN;
        break;
      case SlotKind::kConstant:
        v = s.constant;
        break;
      case SlotKind::kFunction:
        v = FunctionValue(s.function, w);
        break;
    }
    w->value[i] = v;
    w->done[i] = 1;
    return v;
  }

  // A function's value, its uses evaluated first by an explicit walk, so that Eval of a
  // body only meets functions already done (no recursion from one function to the next).
  // The load-time cycle check guarantees the walk ends.
  double FunctionValue(int function, Work* w) const {
    std::vector<std::pair<int, size_t>>& stack = w->stack;
    const size_t base = stack.size();
    stack.push_back({function, 0});
    while (stack.size() > base) {
      const int f = stack.back().first;
      const size_t k = stack.back().second;
      if (k < functions[f].uses.size()) {
        ++stack.back().second;
        const int g = functions[f].uses[k];
        if (!w->done[functions[g].slot]) stack.push_back({g, 0});
        continue;
      }
      stack.pop_back();
      const int slot = functions[f].slot;
      if (f != function && !w->done[slot]) {
        w->value[slot] = Eval(functions[f].body, w);
        w->done[slot] = 1;
      }
    }
    return Eval(functions[function].body, w);
  }

  double Lookup(const JTable& t, Work* w) const {
    double x[3];
    for (size_t k = 0; k < t.slots.size(); ++k) x[k] = SlotValue(t.slots[k], w);
    if (t.slots.size() < 3) return t.grid.Evaluate<double>(x);
    const std::vector<double>& b = t.table_breakpoints;
    const int n = static_cast<int>(b.size());
    if (n == 1 || x[2] <= b.front()) return t.subtables.front().Evaluate<double>(x);
    if (x[2] >= b.back()) return t.subtables.back().Evaluate<double>(x);
    const int lo = static_cast<int>(std::upper_bound(b.begin(), b.end(), x[2]) - b.begin()) - 1;
    const double f = (x[2] - b[lo]) / (b[lo + 1] - b[lo]);
    return (1.0 - f) * t.subtables[lo].Evaluate<double>(x) +
           f * t.subtables[lo + 1].Evaluate<double>(x);
  }

  double Eval(const FNode& n, Work* w) const {
    auto a = [&](size_t i) { return Eval(n.args[i], w); };
    const size_t count = n.args.size();
    switch (n.op) {
      case FOp::kValue:
        return n.value;
      case FOp::kSlot:
        return n.value * SlotValue(n.index, w);
      case FOp::kTable:
        return Lookup(tables[n.index], w);
      case FOp::kProduct: {
        double p = 1.0;
        for (size_t i = 0; i < count; ++i) p *= a(i);
        return p;
      }
      case FOp::kSum: {
        double s = 0.0;
        for (size_t i = 0; i < count; ++i) s += a(i);
        return s;
      }
      case FOp::kDifference: {
        double d = a(0);
        for (size_t i = 1; i < count; ++i) d -= a(i);
        return d;
      }
      case FOp::kQuotient:
        return a(0) / a(1);
      case FOp::kPow:
        return std::pow(a(0), a(1));
      case FOp::kSqrt:
        return std::sqrt(a(0));
      case FOp::kAbs:
        return std::fabs(a(0));
      case FOp::kSign:
        return a(0) < 0.0 ? -1.0 : 1.0;
      case FOp::kSin:
        return std::sin(a(0));
      case FOp::kCos:
        return std::cos(a(0));
      case FOp::kTan:
        return std::tan(a(0));
      case FOp::kAsin:
        return std::asin(a(0));
      case FOp::kAcos:
        return std::acos(a(0));
      case FOp::kAtan:
        return std::atan(a(0));
      case FOp::kAtan2:
        return std::atan2(a(0), a(1));
      case FOp::kExp:
        return std::exp(a(0));
      case FOp::kLn:
        return std::log(a(0));
      case FOp::kLog2:
        return std::log2(a(0));
      case FOp::kLog10:
        return std::log10(a(0));
      case FOp::kToRadians:
        return a(0) / kDegPerRad;
      case FOp::kToDegrees:
        return a(0) * kDegPerRad;
      case FOp::kMin: {
        double m = a(0);
        for (size_t i = 1; i < count; ++i) m = std::min(m, a(i));
        return m;
      }
      case FOp::kMax: {
        double m = a(0);
        for (size_t i = 1; i < count; ++i) m = std::max(m, a(i));
        return m;
      }
      case FOp::kAvg: {
        double s = 0.0;
        for (size_t i = 0; i < count; ++i) s += a(i);
        return s / static_cast<double>(count);
      }
      case FOp::kFraction: {
        double ip;
        return std::modf(a(0), &ip);
      }
      case FOp::kInteger: {
        double ip;
        std::modf(a(0), &ip);
        return ip;
      }
      case FOp::kMod:
        return std::fmod(a(0), a(1));
      case FOp::kFloor:
        return std::floor(a(0));
      case FOp::kCeil:
        return std::ceil(a(0));
      case FOp::kLt:
        return a(0) < a(1) ? 1.0 : 0.0;
      case FOp::kLe:
        return a(0) <= a(1) ? 1.0 : 0.0;
      case FOp::kGt:
        return a(0) > a(1) ? 1.0 : 0.0;
      case FOp::kGe:
        return a(0) >= a(1) ? 1.0 : 0.0;
      case FOp::kEq:
        return a(0) == a(1) ? 1.0 : 0.0;
      case FOp::kNq:
        return a(0) != a(1) ? 1.0 : 0.0;
      case FOp::kAnd: {
        for (size_t i = 0; i < count; ++i) {
          if (a(i) == 0.0) return 0.0;
        }
        return 1.0;
      }
      case FOp::kOr: {
        for (size_t i = 0; i < count; ++i) {
          if (a(i) != 0.0) return 1.0;
        }
        return 0.0;
      }
      case FOp::kNot:
        return a(0) == 0.0 ? 1.0 : 0.0;
      case FOp::kIfThen:
        return a(0) != 0.0 ? a(1) : a(2);
      case FOp::kSwitch: {
        // JSBSim: the first argument selects (rounded down) one of the others; out of
        // range holds the last.
        const double s = a(0);
        long k = static_cast<long>(std::floor(s));
        k = std::max(0L, std::min(k, static_cast<long>(count) - 2));
        return a(static_cast<size_t>(k) + 1);
      }
      case FOp::kInterpolate1d: {
        const double x = a(0);
        const size_t pairs = (count - 1) / 2;
        double x0 = a(1), y0 = a(2);
        if (x <= x0) return y0;
        for (size_t i = 1; i < pairs; ++i) {
          const double x1 = a(1 + 2 * i), y1 = a(2 + 2 * i);
          if (x <= x1) return y0 + (y1 - y0) * (x - x0) / (x1 - x0);
          x0 = x1;
          y0 = y1;
        }
        return y0;
      }
    }
    return kNaN;
  }
};

JsbsimAeroModel::JsbsimAeroModel(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
JsbsimAeroModel::~JsbsimAeroModel() = default;

std::shared_ptr<const JsbsimAeroModel> JsbsimAeroModel::ReadFile(const std::string& path,
                                                                 const JsbsimReadOptions& options) {
  auto impl = std::make_unique<Impl>();
  impl->file = path;
  impl->Parse(xml::Document::ParseFile(path), options);
  return std::shared_ptr<const JsbsimAeroModel>(new JsbsimAeroModel(std::move(impl)));
}

std::shared_ptr<const JsbsimAeroModel> JsbsimAeroModel::ReadString(
    const std::string& text, const std::string& name, const JsbsimReadOptions& options) {
  auto impl = std::make_unique<Impl>();
  impl->file = name;
  impl->Parse(xml::Document::ParseString(text, name), options);
  return std::shared_ptr<const JsbsimAeroModel>(new JsbsimAeroModel(std::move(impl)));
}

const std::vector<std::string>& JsbsimAeroModel::input_names() const { return impl_->input_names; }
Eigen::Vector3d JsbsimAeroModel::moment_reference_m() const { return impl_->aerorp_m; }
double JsbsimAeroModel::reference_area_m2() const { return impl_->area_sqft * kFt * kFt; }
double JsbsimAeroModel::span_m() const { return impl_->span_ft * kFt; }
double JsbsimAeroModel::chord_m() const { return impl_->chord_ft * kFt; }

bool JsbsimAeroModel::EvaluateProperty(const AeroState<double>& state, const std::string& property,
                                       double* value, std::string* message) const {
  auto it = impl_->slot_of.find(property);
  if (it == impl_->slot_of.end()) {
    if (message) *message = impl_->file + ": unknown property '" + property + "'";
    return false;
  }
  thread_local Impl::Work w;
  w.state = &state;
  w.value.assign(impl_->slots.size(), kNaN);
  w.done.assign(impl_->slots.size(), 0);
  *value = impl_->SlotValue(it->second, &w);
  if (!std::isfinite(*value)) {
    if (message) *message = impl_->file + ": property '" + property + "' is not finite";
    return false;
  }
  return true;
}

bool JsbsimAeroModel::Evaluate(const AeroState<double>& state, AeroLoads<double>* loads,
                               std::string* message) const {
  const Impl& m = *impl_;
  if (state.inputs.size() < static_cast<Eigen::Index>(m.input_names.size())) {
    if (message) {
      *message = m.file + ": the state carries " + std::to_string(state.inputs.size()) +
                 " inputs, the model reads " + std::to_string(m.input_names.size());
    }
    return false;
  }
  // Scratch per thread: assign() reuses the capacity, so a warm call does not allocate.
  thread_local Impl::Work w;
  w.state = &state;
  w.value.assign(m.slots.size(), kNaN);
  w.done.assign(m.slots.size(), 0);
  double sum[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};  // by AxisName
  double stability_xyz[3] = {0, 0, 0};
  for (const Axis& axis : m.axes) {
    for (int slot : axis.functions) {
      const int f = m.slots[slot].function;
      const double v = m.SlotValue(slot, &w);
      if (!std::isfinite(v)) {
        if (message) {
          *message = Located(m.file, m.functions[f].line,
                             "function '" + m.functions[f].name + "' is not finite");
        }
        return false;
      }
      if (axis.stability) {
        stability_xyz[static_cast<int>(axis.name) - static_cast<int>(AxisName::kX)] += v;
      } else {
        sum[static_cast<int>(axis.name)] += v;
      }
    }
  }
  const double ca = std::cos(state.alpha_rad), sa = std::sin(state.alpha_rad);
  const double cb = std::cos(state.beta_rad), sb = std::sin(state.beta_rad);
  const double d = sum[0], s = sum[1], l = sum[2];
  // Wind axes (−D, S, −L) to body: the transpose of T_bw.
  Eigen::Vector3d f(-d * ca * cb - s * ca * sb + l * sa, -d * sb + s * cb,
                    -d * sa * cb - s * sa * sb - l * ca);
  f += Eigen::Vector3d(sum[3], sum[4], sum[5]);
  // Stability axes with X aft and Z up: (−X, Y, −Z) rotated by α.
  f += Eigen::Vector3d(-stability_xyz[0] * ca + stability_xyz[2] * sa, stability_xyz[1],
                       -stability_xyz[0] * sa - stability_xyz[2] * ca);
  loads->force_body_n = f * kLbf;
  loads->moment_body_nm = Eigen::Vector3d(sum[6], sum[7], sum[8]) * (kLbf * kFt);
  return true;
}

namespace {

// <mass_balance> of an fdm_config (docs/jsbsim.md, "Mass and inertia").
aircraft::MassProperties ParseMassBalance(const xml::Document& doc) {
  const std::string& file = doc.file();
  const xml::Node root = doc.root();
  auto where = [&](int line, const std::string& m) { return Located(file, line, m); };
  if (root.name() != "fdm_config") {
    throw InputError(where(
        root.line(), "expected a JSBSim <fdm_config> aircraft file, found <" + root.name() + ">"));
  }
  const xml::Node mb = root.Child("mass_balance");
  if (!mb) throw InputError(where(root.line(), "no <mass_balance>"));
  if (mb.Attribute("file")) {
    throw InputError(where(mb.line(), "<mass_balance file=...> is not supported"));
  }
  if (xml::Node p = mb.Child("pointmass")) {
    throw InputError(where(p.line(),
                           "<pointmass> is not supported: the mass properties would leave it "
                           "out (fold it into emptywt, the CG and the inertias)"));
  }
  // JSBSim reads only the literal "false" as false (FGMassBalance); other spellings of an
  // XSD boolean would mean "true" to it and are refused rather than guessed.
  const std::string negated = mb.AttributeOr("negated_crossproduct_inertia", "true");
  if (negated != "true" && negated != "false") {
    throw InputError(where(mb.line(), "negated_crossproduct_inertia=\"" + negated +
                                          "\": expected \"true\" or \"false\" (JSBSim "
                                          "reads anything but \"false\" as true)"));
  }
  auto inertia = [&](const char* name, bool required) {
    const xml::Node n = mb.Child(name);
    if (!n) {
      if (required)
        throw InputError(where(mb.line(), std::string("<mass_balance> without <") + name + ">"));
      return 0.0;
    }
    const std::string unit = n.AttributeOr("unit", "SLUG*FT2");
    const double v = xml::ParseNumber(n.Text(), file, n.line(), std::string("<") + name + ">");
    if (unit == "SLUG*FT2") return v * kSlugFt2;
    if (unit == "KG*M2") return v;
    throw InputError(where(n.line(), std::string("<") + name + "> unit=\"" + unit +
                                         "\" is not supported (SLUG*FT2, KG*M2)"));
  };
  aircraft::MassProperties m;
  m.ixx_kgm2 = inertia("ixx", true);
  m.iyy_kgm2 = inertia("iyy", true);
  m.izz_kgm2 = inertia("izz", true);
  const double ixz_file = inertia("ixz", false);
  m.ixz_kgm2 = negated == "false" ? ixz_file : -ixz_file;
  for (const char* name : {"ixy", "iyz"}) {
    if (inertia(name, false) != 0.0) {
      throw InputError(where(mb.Child(name).line(),
                             std::string("<") + name +
                                 "> is not zero: mlid's aircraft is symmetric about its x-z "
                                 "plane (Ixy = Iyz = 0)"));
    }
  }
  const xml::Node w = xml::RequiredChild(mb, "emptywt", file, "<mass_balance>");
  const std::string wunit = w.AttributeOr("unit", "LBS");
  const double weight = xml::ParseNumber(w.Text(), file, w.line(), "<emptywt>");
  if (wunit == "LBS") {
    m.mass_kg = weight * kLbm;
  } else if (wunit == "KG") {
    m.mass_kg = weight;
  } else {
    throw InputError(
        where(w.line(), "<emptywt> unit=\"" + wunit + "\" is not supported (LBS, KG)"));
  }
  for (const xml::Node& loc : mb.Children("location")) {
    if (loc.AttributeOr("name", "") != "CG") continue;
    const std::string unit = loc.AttributeOr("unit", "IN");
    const double to_m = unit == "IN" ? kIn : unit == "FT" ? kFt : unit == "M" ? 1.0 : kNaN;
    if (std::isnan(to_m)) {
      throw InputError(where(loc.line(), "location unit=\"" + unit + "\" is not supported"));
    }
    double xyz[3];
    const char* names[3] = {"x", "y", "z"};
    for (int k = 0; k < 3; ++k) {
      xml::Node c = loc.Child(names[k]);
      xyz[k] = c ? xml::ParseNumber(c.Text(), file, c.line(), names[k]) * to_m : 0.0;
    }
    m.cg_m = Eigen::Vector3d(-xyz[0], xyz[1], -xyz[2]);
  }
  std::string error;
  if (!m.IsValid(&error)) throw InputError(where(mb.line(), "<mass_balance>: " + error));
  return m;
}

}  // namespace

aircraft::MassProperties ReadJsbsimMassBalanceFile(const std::string& path) {
  return ParseMassBalance(xml::Document::ParseFile(path));
}

aircraft::MassProperties ReadJsbsimMassBalanceString(const std::string& text,
                                                     const std::string& name) {
  return ParseMassBalance(xml::Document::ParseString(text, name));
}

}  // namespace mlid
