// SPDX-License-Identifier: Apache-2.0
#include "mlid/process_noise_layout.h"

#include "mlid/error.h"

namespace mlid {

bool ProcessNoiseLayout::IsLayout(int count, int nx) {
  return nx >= 0 && (count == nx || (nx > 1 && count == nx * (nx + 1) / 2));
}

ProcessNoiseLayout::ProcessNoiseLayout(int count, int nx) : count_(count), nx_(nx) {
  if (!IsLayout(count, nx)) {
    throw InputError("process noise: " + std::to_string(count) + " elements for " +
                     std::to_string(nx) + " states (expected " + std::to_string(nx) +
                     " for a diagonal F or " + std::to_string(nx * (nx + 1) / 2) +
                     " for a lower-triangular one)");
  }
  full_ = nx > 1 && count == nx * (nx + 1) / 2;
}

std::pair<int, int> ProcessNoiseLayout::Element(int e) const {
  if (!full_) return {e, e};
  int row = 0;
  while ((row + 1) * (row + 2) / 2 <= e) ++row;
  return {row, e - row * (row + 1) / 2};
}

int ProcessNoiseLayout::Index(int row, int col) const {
  if (row < 0 || row >= nx_ || col < 0 || col > row) return -1;
  if (!full_) return row == col ? row : -1;
  return row * (row + 1) / 2 + col;
}

std::string ProcessNoiseLayout::Name(int row, int col) const {
  const std::string r = std::to_string(row + 1), c = std::to_string(col + 1);
  return nx_ < 10 ? "f" + r + c : "f" + r + "_" + c;
}

}  // namespace mlid
