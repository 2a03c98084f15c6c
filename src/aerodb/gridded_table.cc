// SPDX-License-Identifier: Apache-2.0
#include "mlid/aerodb/gridded_table.h"

#include <cmath>
#include <set>
#include <utility>

#include "mlid/error.h"

namespace mlid {

GriddedTable::GriddedTable(std::vector<std::string> variables,
                           std::vector<std::vector<double>> breakpoints, std::vector<double> values,
                           const std::string& name)
    : variables_(std::move(variables)),
      breakpoints_(std::move(breakpoints)),
      values_(std::move(values)) {
  const std::string where = "table '" + name + "'";
  if (variables_.size() != breakpoints_.size()) {
    throw InputError(where + ": " + std::to_string(variables_.size()) + " variables but " +
                     std::to_string(breakpoints_.size()) + " breakpoint lists");
  }
  if (variables_.size() > static_cast<size_t>(kMaxDimensions)) {
    throw InputError(where + ": " + std::to_string(variables_.size()) +
                     " independent variables, at most " + std::to_string(kMaxDimensions) +
                     " are supported");
  }
  std::set<std::string> seen;
  size_t expected = 1;
  for (size_t k = 0; k < variables_.size(); ++k) {
    const std::string& v = variables_[k];
    if (v.empty())
      throw InputError(where + ": independent variable " + std::to_string(k + 1) + " has no name");
    if (!seen.insert(v).second) {
      throw InputError(where + ": independent variable '" + v + "' appears twice");
    }
    const std::vector<double>& b = breakpoints_[k];
    if (b.empty()) throw InputError(where + ": variable '" + v + "' has no breakpoints");
    for (size_t i = 0; i < b.size(); ++i) {
      if (!std::isfinite(b[i])) {
        throw InputError(where + ": breakpoint " + std::to_string(i + 1) + " of '" + v +
                         "' is not finite");
      }
      if (i > 0 && !(b[i] > b[i - 1])) {
        throw InputError(where + ": breakpoints of '" + v + "' must increase strictly (" +
                         std::to_string(b[i - 1]) + " then " + std::to_string(b[i]) +
                         " at position " + std::to_string(i + 1) + ")");
      }
    }
    expected *= b.size();
  }
  if (values_.size() != expected) {
    throw InputError(where + ": " + std::to_string(values_.size()) + " values for a grid of " +
                     std::to_string(expected) + " points");
  }
  for (size_t i = 0; i < values_.size(); ++i) {
    if (!std::isfinite(values_[i])) {
      throw InputError(where + ": value " + std::to_string(i + 1) + " is not finite");
    }
  }
  strides_.assign(variables_.size(), 1);
  for (int k = static_cast<int>(variables_.size()) - 2; k >= 0; --k) {
    strides_[k] = strides_[k + 1] * static_cast<int>(breakpoints_[k + 1].size());
  }
}

int GriddedTable::VariableIndex(const std::string& name) const {
  for (size_t k = 0; k < variables_.size(); ++k) {
    if (variables_[k] == name) return static_cast<int>(k);
  }
  return -1;
}

int GriddedTable::FlatIndex(const std::vector<int>& index) const {
  int flat = 0;
  for (size_t k = 0; k < variables_.size(); ++k) flat += index[k] * strides_[k];
  return flat;
}

std::vector<int> GriddedTable::GridIndex(int flat) const {
  std::vector<int> index(variables_.size(), 0);
  for (size_t k = 0; k < variables_.size(); ++k) {
    index[k] = flat / strides_[k];
    flat -= index[k] * strides_[k];
  }
  return index;
}

bool GriddedTable::SameGrid(const GriddedTable& other) const {
  return variables_ == other.variables_ && breakpoints_ == other.breakpoints_;
}

}  // namespace mlid
