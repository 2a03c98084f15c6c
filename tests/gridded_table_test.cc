// SPDX-License-Identifier: Apache-2.0
#include "mlid/aerodb/gridded_table.h"

#include <gtest/gtest.h>

#include "mlid/error.h"

namespace mlid {
namespace {

// f(x, y) = 1 + 2x − 3y + 0.5xy is bilinear: interpolation on any grid reproduces it.
double Bilinear(double x, double y) { return 1.0 + 2.0 * x - 3.0 * y + 0.5 * x * y; }

GriddedTable BilinearTable() {
  const std::vector<double> xs = {-1.0, 0.0, 2.5, 4.0};
  const std::vector<double> ys = {0.0, 10.0, 30.0};
  std::vector<double> v;
  for (double x : xs) {
    for (double y : ys) v.push_back(Bilinear(x, y));  // last variable fastest
  }
  return GriddedTable({"x", "y"}, {xs, ys}, v, "f");
}

TEST(GriddedTable, ConstantHasNoVariables) {
  const GriddedTable c(3.5);
  EXPECT_TRUE(c.is_constant());
  EXPECT_EQ(c.size(), 1);
  EXPECT_DOUBLE_EQ(c.Evaluate(std::vector<double>{}), 3.5);
}

TEST(GriddedTable, ReproducesBilinearFunctionInsideTheGrid) {
  const GriddedTable t = BilinearTable();
  for (double x : {-1.0, -0.3, 0.0, 1.7, 2.5, 3.99, 4.0}) {
    for (double y : {0.0, 4.0, 10.0, 29.0, 30.0}) {
      EXPECT_NEAR(t.Evaluate({x, y}), Bilinear(x, y), 1e-12) << x << " " << y;
    }
  }
}

TEST(GriddedTable, ClampsOutsideTheGrid) {
  const GriddedTable t = BilinearTable();
  EXPECT_NEAR(t.Evaluate({-5.0, 40.0}), Bilinear(-1.0, 30.0), 1e-12);
  EXPECT_NEAR(t.Evaluate({9.0, -2.0}), Bilinear(4.0, 0.0), 1e-12);
  EXPECT_NEAR(t.Evaluate({1.0, 100.0}), Bilinear(1.0, 30.0), 1e-12);
}

TEST(GriddedTable, FlatIndexHasLastVariableFastest) {
  const GriddedTable t = BilinearTable();
  EXPECT_EQ(t.FlatIndex({1, 2}), 1 * 3 + 2);
  EXPECT_EQ(t.GridIndex(5), (std::vector<int>{1, 2}));
  EXPECT_DOUBLE_EQ(t.at(t.FlatIndex({2, 1})), Bilinear(2.5, 10.0));
}

TEST(GriddedTable, JetCarriesTheCellSlope) {
  using J = ceres::Jet<double, 2>;
  const GriddedTable t = BilinearTable();
  const J x[2] = {J(1.0, 0), J(20.0, 1)};
  const J f = t.Evaluate(x);
  EXPECT_NEAR(f.a, Bilinear(1.0, 20.0), 1e-12);
  EXPECT_NEAR(f.v[0], 2.0 + 0.5 * 20.0, 1e-12);  // ∂f/∂x of a bilinear function
  EXPECT_NEAR(f.v[1], -3.0 + 0.5 * 1.0, 1e-12);
  const J outside[2] = {J(7.0, 0), J(20.0, 1)};
  EXPECT_DOUBLE_EQ(t.Evaluate(outside).v[0], 0.0);  // clamped: no slope
}

TEST(GriddedTable, SingleBreakpointDimensionIsConstantAlongIt) {
  const GriddedTable t({"mach", "alpha"}, {{0.5}, {0.0, 1.0}}, {2.0, 4.0}, "CLa");
  EXPECT_DOUBLE_EQ(t.Evaluate({0.9, 0.25}), 2.5);
}

TEST(GriddedTable, RejectsBadGridsNamingTheTableAndVariable) {
  try {
    GriddedTable({"alpha"}, {{0.0, 0.1, 0.1}}, {1, 2, 3}, "Cmq");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("Cmq"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("alpha"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("increase strictly"), std::string::npos);
  }
  EXPECT_THROW(GriddedTable({"a"}, {{0.0, 1.0}}, {1.0}, "t"), InputError);
  EXPECT_THROW(GriddedTable({"a", "a"}, {{0.0}, {1.0}}, {1.0}, "t"), InputError);
  EXPECT_THROW(GriddedTable({"a"}, {{0.0, 1.0}}, {1.0, std::nan("")}, "t"), InputError);
  EXPECT_THROW(GriddedTable({"a"}, {{}}, {}, "t"), InputError);
}

}  // namespace
}  // namespace mlid
