// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_PROCESS_NOISE_LAYOUT_H_
#define MLID_PROCESS_NOISE_LAYOUT_H_

#include <string>
#include <utility>

namespace mlid {

/// Where the elements of the process-noise matrix F (nx × nx, [state unit / √s]) sit in
/// a process-noise ParameterSet, and what they are called: the one statement of that
/// layout, shared by the case reader, the filter-error estimators (ProcessNoiseMatrix,
/// filter_error.h), the result writer and `mlid smooth`.
///
/// A diagonal F has nx elements f_ii in state order. A full F is lower triangular
/// (F Fᵀ any positive semi-definite matrix; filter_error.h, ProcessNoiseMatrix) and has
/// nx (nx + 1) / 2 elements, row by row: f_11; f_21, f_22; f_31, f_32, f_33; … so that
/// element e holds (row i, column j) with e = i (i + 1) / 2 + j, j ≤ i (0-based). With
/// one state both layouts are the same and the layout is diagonal.
class ProcessNoiseLayout {
 public:
  /// The layout of `count` elements over nx ≥ 0 states: nx give a diagonal F,
  /// nx (nx + 1) / 2 (nx > 1) a full one. Throws InputError naming both counts otherwise.
  ProcessNoiseLayout(int count, int nx);
  static ProcessNoiseLayout Diagonal(int nx) { return ProcessNoiseLayout(nx, nx); }
  static ProcessNoiseLayout Full(int nx) { return ProcessNoiseLayout(nx * (nx + 1) / 2, nx); }
  /// Whether `count` elements are a layout over nx states (diagonal or full).
  static bool IsLayout(int count, int nx);

  int num_states() const { return nx_; }
  int num_elements() const { return count_; }
  /// A lower-triangular F (nx > 1 and nx (nx + 1) / 2 elements).
  bool full() const { return full_; }

  /// Row and column (0-based) of element e, 0 ≤ e < num_elements().
  std::pair<int, int> Element(int e) const;
  /// The element holding (row, col), 0-based; −1 when the layout has none there
  /// (above the diagonal, or off the diagonal of a diagonal F).
  int Index(int row, int col) const;
  /// The name of element (row, col), 0-based, as case files and results spell it:
  /// "f21" below ten states, "f10_2" from ten on.
  std::string Name(int row, int col) const;

 private:
  int count_ = 0, nx_ = 0;
  bool full_ = false;
};

}  // namespace mlid

#endif  // MLID_PROCESS_NOISE_LAYOUT_H_
