// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/froude.h"

#include <gtest/gtest.h>

#include <cmath>

#include "mlid/error.h"

namespace mlid::aircraft {
namespace {

DerivativeSet FullScale() {
  DerivativeSet s;
  s.name = "full scale";
  s.conventions.reference_area_m2 = 30.097;
  s.conventions.span_m = 14.45;
  s.conventions.chord_m = 2.43;
  s.conventions.moment_reference_m = Eigen::Vector3d(0.2, 0.0, -0.1);
  s.conventions.rate_normalization = RateNormalization::kReferenceSpeed;
  s.conventions.reference_speed_mps = 104.67;
  MassProperties m;
  m.mass_kg = 7472.0;
  m.cg_m = Eigen::Vector3d(0.3, 0.0, 0.05);
  m.ixx_kgm2 = 4.9e4;
  m.iyy_kgm2 = 9.1389e4;
  m.izz_kgm2 = 1.35e5;
  m.ixz_kgm2 = 2.1e3;
  s.mass = m;
  s.condition = {{"altitude_m", 6000.0}, {"qbar_pa", 4400.0}, {"tas_mps", 104.67}};
  s.input_names = {"de"};
  s.coefficients = {
      {Coefficient::kCL,
       {{"CLalpha",
         {"alpha"},
         GriddedTable({"tas_mps"}, {{80.0, 100.0, 120.0}}, {5.0, 5.1, 5.3}, "CLalpha"),
         GriddedTable(0.05)}}},
      {Coefficient::kCm,
       {{"Cmalpha", {"alpha"}, GriddedTable(-1.0), GriddedTable(0.01)},
        {"Cmq",
         {"qhat"},
         GriddedTable({"qbar_pa", "mach"}, {{3000.0, 5000.0}, {0.3, 0.4}}, {-26, -27, -28, -29},
                      "Cmq"),
         GriddedTable(0.3)}}},
  };
  return s;
}

double Rel(double a, double b) { return std::abs(a - b) / std::max(std::abs(b), 1e-300); }

TEST(Froude, RatiosFollowFroudeSimilarity) {
  const FroudeScale s{0.1, 0.8};
  EXPECT_DOUBLE_EQ(s.mass_ratio(), 0.8e-3);
  EXPECT_DOUBLE_EQ(s.inertia_ratio(), 0.8e-5);
  EXPECT_DOUBLE_EQ(s.time_ratio(), std::sqrt(0.1));
  EXPECT_DOUBLE_EQ(s.rate_ratio(), 1.0 / std::sqrt(0.1));
  EXPECT_DOUBLE_EQ(s.speed_ratio() * s.speed_ratio(), 0.1);  // Froude number V²/(g l) kept
  EXPECT_DOUBLE_EQ(s.force_ratio(), s.dynamic_pressure_ratio() * s.area_ratio());
  EXPECT_DOUBLE_EQ(s.moment_ratio(), s.force_ratio() * s.length_ratio);
  std::string error;
  EXPECT_FALSE((FroudeScale{0.0, 1.0}).IsValid(&error));
  EXPECT_NE(error.find("length_ratio"), std::string::npos);
  EXPECT_FALSE((FroudeScale{0.1, -1.0}).IsValid(&error));
  EXPECT_NE(error.find("density_ratio"), std::string::npos);
  EXPECT_THROW(ScaleDerivativeSet(FullScale(), FroudeScale{std::nan(""), 1.0}), InputError);
}

TEST(Froude, ScalesGeometryMassAndConditionButNotTheDerivatives) {
  const DerivativeSet full = FullScale();
  const FroudeScale s{1.0 / 8.0, 1.2};
  const DerivativeSet model = ScaleDerivativeSet(full, s);
  EXPECT_DOUBLE_EQ(model.conventions.reference_area_m2, 30.097 / 64.0);
  EXPECT_DOUBLE_EQ(model.conventions.chord_m, 2.43 / 8.0);
  EXPECT_DOUBLE_EQ(model.conventions.reference_speed_mps, 104.67 / std::sqrt(8.0));
  EXPECT_DOUBLE_EQ(model.mass->mass_kg, 7472.0 * 1.2 / 512.0);
  EXPECT_DOUBLE_EQ(model.mass->iyy_kgm2, 9.1389e4 * 1.2 / 32768.0);
  EXPECT_DOUBLE_EQ(model.condition[2].second, 104.67 / std::sqrt(8.0));
  EXPECT_DOUBLE_EQ(model.condition[1].second, 4400.0 * 1.2 / 8.0);
  EXPECT_EQ(model.condition[0].second, 6000.0);  // altitude is not scaled
  // Non-dimensional derivatives are unchanged; table keys of speed and q̄ scale.
  EXPECT_EQ(model.FindTerm("Cmalpha")->value.at(0), -1.0);
  EXPECT_EQ(model.FindTerm("CLalpha")->value.values(), full.FindTerm("CLalpha")->value.values());
  EXPECT_DOUBLE_EQ(model.FindTerm("CLalpha")->value.breakpoints()[0][1], 100.0 / std::sqrt(8.0));
  EXPECT_DOUBLE_EQ(model.FindTerm("Cmq")->value.breakpoints()[0][0], 3000.0 * 0.15);
  EXPECT_EQ(model.FindTerm("Cmq")->value.breakpoints()[1], (std::vector<double>{0.3, 0.4}));

  // The attitude dynamics are similar: the dimensional pitch stiffness
  // M_α = q̄ S c̄ C_mα / I_y is a rate² and scales by 1/λ; Z_α/V = q̄ S C_Lα/(m V) is a
  // rate and scales by 1/√λ; M_q = q̄ S c̄² C_mq / (2 V0 I_y) too. So the short-period
  // eigenvalues of the model are those of the full-scale aircraft × 1/√λ.
  auto m_alpha = [](const DerivativeSet& d, double qbar) {
    return qbar * d.conventions.reference_area_m2 * d.conventions.chord_m *
           d.FindTerm("Cmalpha")->value.at(0) / d.mass->iyy_kgm2;
  };
  auto z_alpha = [](const DerivativeSet& d, double qbar, double v) {
    return qbar * d.conventions.reference_area_m2 * 5.1 / (d.mass->mass_kg * v);
  };
  auto m_q = [](const DerivativeSet& d, double qbar) {
    const double c = d.conventions.chord_m;
    return qbar * d.conventions.reference_area_m2 * c * c * -27.0 /
           (2.0 * d.conventions.reference_speed_mps * d.mass->iyy_kgm2);
  };
  const double qf = 4400.0, qm = 4400.0 * s.dynamic_pressure_ratio();
  const double vf = 104.67, vm = vf * s.speed_ratio();
  EXPECT_LT(Rel(m_alpha(model, qm), m_alpha(full, qf) * 8.0), 1e-14);
  EXPECT_LT(Rel(z_alpha(model, qm, vm), z_alpha(full, qf, vf) * std::sqrt(8.0)), 1e-14);
  EXPECT_LT(Rel(m_q(model, qm), m_q(full, qf) * std::sqrt(8.0)), 1e-14);
}

TEST(Froude, RoundTripsTo1e12) {
  const DerivativeSet full = FullScale();
  for (const FroudeScale s :
       {FroudeScale{0.1, 1.0}, FroudeScale{1.0 / 7.0, 0.83}, FroudeScale{0.037, 1.21}}) {
    const DerivativeSet back = ScaleDerivativeSet(ScaleDerivativeSet(full, s), s.Inverse());
    EXPECT_LT(Rel(back.conventions.reference_area_m2, full.conventions.reference_area_m2), 1e-12);
    EXPECT_LT(Rel(back.conventions.span_m, full.conventions.span_m), 1e-12);
    EXPECT_LT(Rel(back.conventions.chord_m, full.conventions.chord_m), 1e-12);
    EXPECT_LT((back.conventions.moment_reference_m - full.conventions.moment_reference_m).norm(),
              1e-12);
    EXPECT_LT(Rel(back.conventions.reference_speed_mps, full.conventions.reference_speed_mps),
              1e-12);
    EXPECT_LT(Rel(back.mass->mass_kg, full.mass->mass_kg), 1e-12);
    EXPECT_LT(Rel(back.mass->ixx_kgm2, full.mass->ixx_kgm2), 1e-12);
    EXPECT_LT(Rel(back.mass->iyy_kgm2, full.mass->iyy_kgm2), 1e-12);
    EXPECT_LT(Rel(back.mass->izz_kgm2, full.mass->izz_kgm2), 1e-12);
    EXPECT_LT(Rel(back.mass->ixz_kgm2, full.mass->ixz_kgm2), 1e-12);
    EXPECT_LT((back.mass->cg_m - full.mass->cg_m).norm(), 1e-12);
    for (size_t i = 0; i < full.condition.size(); ++i) {
      EXPECT_LT(Rel(back.condition[i].second, full.condition[i].second), 1e-12);
    }
    for (const char* name : {"CLalpha", "Cmq"}) {
      const GriddedTable& a = full.FindTerm(name)->value;
      const GriddedTable& b = back.FindTerm(name)->value;
      for (size_t k = 0; k < a.breakpoints().size(); ++k) {
        for (size_t j = 0; j < a.breakpoints()[k].size(); ++j) {
          EXPECT_LT(Rel(b.breakpoints()[k][j], a.breakpoints()[k][j]), 1e-12) << name;
        }
      }
      EXPECT_EQ(b.values(), a.values());
    }
  }
}

}  // namespace
}  // namespace mlid::aircraft
