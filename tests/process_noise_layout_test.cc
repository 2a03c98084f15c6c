// SPDX-License-Identifier: Apache-2.0
#include "mlid/process_noise_layout.h"

#include <gtest/gtest.h>

#include <Eigen/Core>
#include <string>
#include <utility>

#include "mlid/error.h"
#include "mlid/filter_error.h"

namespace mlid {
namespace {

TEST(ProcessNoiseLayout, AFullFIsTheLowerTriangleRowByRow) {
  const ProcessNoiseLayout f = ProcessNoiseLayout::Full(3);
  EXPECT_TRUE(f.full());
  EXPECT_EQ(f.num_elements(), 6);
  const std::pair<int, int> expected[] = {{0, 0}, {1, 0}, {1, 1}, {2, 0}, {2, 1}, {2, 2}};
  for (int e = 0; e < 6; ++e) {
    EXPECT_EQ(f.Element(e), expected[e]) << e;
    EXPECT_EQ(f.Index(expected[e].first, expected[e].second), e) << e;
  }
  EXPECT_EQ(f.Index(0, 1), -1);
  EXPECT_EQ(f.Index(3, 0), -1);
  EXPECT_EQ(f.Name(2, 1), "f32");
}

TEST(ProcessNoiseLayout, ADiagonalFHoldsOnlyTheDiagonal) {
  const ProcessNoiseLayout f = ProcessNoiseLayout::Diagonal(4);
  EXPECT_FALSE(f.full());
  for (int i = 0; i < 4; ++i) {
    EXPECT_EQ(f.Element(i), std::make_pair(i, i));
    EXPECT_EQ(f.Index(i, i), i);
  }
  EXPECT_EQ(f.Index(2, 1), -1);
  // One state: both counts are 1, and the layout is diagonal.
  EXPECT_FALSE(ProcessNoiseLayout(1, 1).full());
  EXPECT_EQ(ProcessNoiseLayout::Full(1).Index(0, 0), 0);
}

TEST(ProcessNoiseLayout, NamesTakeAnUnderscoreFromTenStatesOn) {
  EXPECT_EQ(ProcessNoiseLayout::Diagonal(9).Name(8, 8), "f99");
  EXPECT_EQ(ProcessNoiseLayout::Full(12).Name(9, 0), "f10_1");
  EXPECT_EQ(ProcessNoiseLayout::Diagonal(10).Name(0, 0), "f1_1");
}

TEST(ProcessNoiseLayout, OtherCountsAreRefusedNamingThem) {
  EXPECT_FALSE(ProcessNoiseLayout::IsLayout(5, 3));
  EXPECT_TRUE(ProcessNoiseLayout::IsLayout(0, 0));  // no states, an empty F
  EXPECT_FALSE(ProcessNoiseLayout::IsLayout(2, 1));
  EXPECT_TRUE(ProcessNoiseLayout::IsLayout(3, 3));
  EXPECT_TRUE(ProcessNoiseLayout::IsLayout(6, 3));
  try {
    const ProcessNoiseLayout bad(5, 3);
    ADD_FAILURE() << bad.num_elements() << "5 elements for 3 states accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("5 elements for 3 states"), std::string::npos) << e.what();
  }
}

// The layout is the one ProcessNoiseMatrix builds F with, element by element.
TEST(ProcessNoiseLayout, AgreesWithProcessNoiseMatrix) {
  for (int nx = 1; nx <= 12; ++nx) {
    for (const ProcessNoiseLayout& f :
         {ProcessNoiseLayout::Diagonal(nx), ProcessNoiseLayout::Full(nx)}) {
      Eigen::VectorXd elements(f.num_elements());
      for (int e = 0; e < f.num_elements(); ++e) elements[e] = e + 1.0;
      const Eigen::MatrixXd m = ProcessNoiseMatrix(elements, nx);
      for (int i = 0; i < nx; ++i) {
        for (int j = 0; j < nx; ++j) {
          const int e = f.Index(i, j);
          EXPECT_EQ(m(i, j), e < 0 ? 0.0 : elements[e]) << nx << " " << i << " " << j;
          if (e >= 0) {
            EXPECT_EQ(f.Element(e), std::make_pair(i, j));
          }
        }
      }
    }
  }
}

}  // namespace
}  // namespace mlid
