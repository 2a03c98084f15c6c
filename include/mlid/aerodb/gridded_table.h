// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AERODB_GRIDDED_TABLE_H_
#define MLID_AERODB_GRIDDED_TABLE_H_

#include <ceres/jet.h>

#include <string>
#include <vector>

namespace mlid {

/// The plain value of a scalar: itself for double, the real part for a ceres::Jet.
inline double ScalarPart(double x) { return x; }
template <typename T, int N>
double ScalarPart(const ceres::Jet<T, N>& x) {
  return ScalarPart(x.a);
}

/// A table of values over zero to eight independent variables on a rectangular grid,
/// interpolated multilinearly and clamped (held at the edge value) outside the grid —
/// the semantics of DAVE-ML's `extrapolate="neither"` and of JSBSim's `<table>`.
///
/// Values are stored in row-major order with the LAST variable varying fastest (the
/// DAVE-ML `griddedTableDef` order): for breakpoints b_0 (n_0 points) ... b_{d−1},
/// value(i_0, ..., i_{d−1}) is values[((i_0 · n_1 + i_1) · n_2 + i_2) ...]. A table with no
/// variables is a constant. Variables are named (e.g. "mach", "alpha", "altitude_m"); the
/// caller supplies their values in the same order (units are the caller's convention, as
/// the owning derivative set states them).
///
/// Evaluation is templated on the scalar so that the table can sit inside a model
/// differentiated with ceres::Jet: the cell is chosen from the plain values, the
/// weights carry the derivatives (zero slope outside the grid, the slope of the cell
/// to the right at an interior breakpoint).
class GriddedTable {
 public:
  static constexpr int kMaxDimensions = 8;

  /// The constant 0.
  GriddedTable() : values_(1, 0.0) {}
  /// A constant (no variables).
  explicit GriddedTable(double constant) : values_(1, constant) {}
  /// A table over `variables`. Throws InputError, naming `name` (the table's name in
  /// messages, e.g. "Cmq") and the offending variable, unless: every breakpoint list has at
  /// least one point, all finite and strictly increasing; names are non-empty and
  /// distinct; values.size() is the product of the breakpoint counts; values are finite.
  GriddedTable(std::vector<std::string> variables, std::vector<std::vector<double>> breakpoints,
               std::vector<double> values, const std::string& name = "table");

  int dimensions() const { return static_cast<int>(variables_.size()); }
  bool is_constant() const { return variables_.empty(); }
  const std::vector<std::string>& variables() const { return variables_; }
  const std::vector<std::vector<double>>& breakpoints() const { return breakpoints_; }
  const std::vector<double>& values() const { return values_; }
  /// Number of grid points (1 for a constant).
  int size() const { return static_cast<int>(values_.size()); }
  /// Index of the variable called `name`, or −1.
  int VariableIndex(const std::string& name) const;

  /// Flat index of a grid point (last index fastest); indices must be in range.
  int FlatIndex(const std::vector<int>& index) const;
  /// The grid point of a flat index.
  std::vector<int> GridIndex(int flat) const;
  double at(int flat) const { return values_[flat]; }
  void set(int flat, double value) { values_[flat] = value; }

  /// The interpolated value at x (x[d] is the value of variables()[d]).
  template <typename T>
  T Evaluate(const T* x) const;
  double Evaluate(const std::vector<double>& x) const { return Evaluate<double>(x.data()); }

  /// True when both tables have the same variables and breakpoints (values may differ).
  bool SameGrid(const GriddedTable& other) const;

 private:
  std::vector<std::string> variables_;
  std::vector<std::vector<double>> breakpoints_;
  std::vector<double> values_;
  std::vector<int> strides_;
};

template <typename T>
T GriddedTable::Evaluate(const T* x) const {
  const int d = dimensions();
  if (d == 0) return T(values_[0]);
  // Per dimension: lower corner index and the weight of the upper corner.
  int lower[kMaxDimensions];
  T weight[kMaxDimensions];
  for (int k = 0; k < d; ++k) {
    const std::vector<double>& b = breakpoints_[k];
    const int n = static_cast<int>(b.size());
    const double xv = ScalarPart(x[k]);
    if (n == 1 || xv <= b.front()) {
      lower[k] = 0;
      weight[k] = T(0.0);
    } else if (xv >= b.back()) {
      lower[k] = n - 2;
      weight[k] = T(1.0);
    } else {
      int lo = 0, hi = n - 1;  // b[lo] <= xv < b[hi]
      while (hi - lo > 1) {
        const int mid = (lo + hi) / 2;
        if (b[mid] <= xv) {
          lo = mid;
        } else {
          hi = mid;
        }
      }
      lower[k] = lo;
      weight[k] = (x[k] - b[lo]) / (b[lo + 1] - b[lo]);
    }
  }
  // Sum over the 2^d corners of the cell.
  T result(0.0);
  const int corners = 1 << d;
  for (int c = 0; c < corners; ++c) {
    T w(1.0);
    int flat = 0;
    bool skip = false;
    for (int k = 0; k < d; ++k) {
      const bool upper = (c >> k) & 1;
      const int n = static_cast<int>(breakpoints_[k].size());
      if (upper && n == 1) {
        skip = true;
        break;
      }
      flat += (lower[k] + (upper ? 1 : 0)) * strides_[k];
      w *= upper ? weight[k] : T(1.0) - weight[k];
    }
    if (!skip) result += w * values_[flat];
  }
  return result;
}

}  // namespace mlid

#endif  // MLID_AERODB_GRIDDED_TABLE_H_
