// SPDX-License-Identifier: Apache-2.0
#include "mlid/aerodb/aero_database.h"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "mlid/aerodb/daveml.h"
#include "mlid/aerodb/jsbsim.h"
#include "mlid/aerodb/xml.h"
#include "mlid/aircraft/atmosphere.h"
#include "mlid/error.h"
#include "mlid/io/record_writer.h"
#include "mlid/simulation.h"
#include "mlid/simulation_case.h"
#include "shared_schemas.h"

namespace mlid {
namespace {

namespace fs = std::filesystem;

// A 3 × 3 grid of simulated short-period records (Mach × altitude), whose true
// derivatives vary linearly over the grid; every cell's constants (V, q̄) follow from
// its Mach number and ISA altitude.
const std::vector<double> kMach = {0.3, 0.45, 0.6};
const std::vector<double> kAltitude = {2000.0, 5000.0, 8000.0};
const char* const kDerivatives[] = {"CLalpha", "Cmalpha", "Cmq", "Cmde"};
const char* const kParameters[] = {"CLa", "Cma", "Cmq", "Cmde"};

// Truth of derivative i at (Mach, altitude): linear, changing by about 0.6 σ per grid step
// (more would make the k = 3 jump test fire on the smooth truth itself).
double Truth(int i, double mach, double altitude_m) {
  const double x = (mach - 0.45) / 0.15, y = (altitude_m - 5000.0) / 3000.0;
  switch (i) {
    case 0:
      return 4.6 + 0.01 * x - 0.008 * y;
    case 1:
      return -0.80 - 0.0006 * x + 0.0005 * y;
    case 2:
      return -18.0 - 0.06 * x + 0.05 * y;
    default:
      return -1.20 - 0.002 * x - 0.0015 * y;
  }
}

// The cells fly in the atmosphere the library converts their speeds with (atmosphere.h).
aircraft::AtmosphereSample<double> Isa(double h) {
  aircraft::AtmosphereSample<double> air;
  if (!aircraft::IsaAtmosphere(h, &air)) throw std::invalid_argument("altitude outside the ISA");
  return air;
}
double IsaDensity(double h) { return Isa(h).density_kg_m3; }
double IsaSound(double h) { return Isa(h).speed_of_sound_mps; }

constexpr char kModelTemplate[] = R"([model]
name = "short period cell"

[constants]
V = @V@
qbar = @QBAR@
S = 30.0
m = 7000.0
cbar = 2.4
Iy = 90000.0

[parameters]
CLa = 4.0
Cma = -0.7
Cmq = -15.0
Cmde = -1.0

[states]
alpha = { initial = 0.0, free = false }
q = { initial = 0.0, free = false }

[inputs]
de = { channel = "de" }

[variables]
CL = "CLa * alpha"
Cm = "Cma * alpha + Cmq * q * cbar / (2 * V) + Cmde * de"

[dynamics]
alpha = "q - qbar * S / (m * V) * CL"
q = "qbar * S * cbar / Iy * Cm"

[outputs]
alpha = "alpha"
q = "q"
az = { equation = "-qbar * S / m * CL", channel = "az" }
)";

constexpr char kMapping[] = R"([derivative_set]
name = "short-period database"
inputs = ["de"]

[conventions]
reference_area_m2 = 30.0
span_m = 14.0
chord_m = 2.4
rate_normalization = "true_airspeed"
angle_unit = "rad"
force_axes = "stability"

[[coefficients.CL]]
derivative = "CLalpha"
parameter = "CLa"
regressor = ["alpha"]

[[coefficients.Cm]]
derivative = "Cmalpha"
parameter = "Cma"
regressor = ["alpha"]
[[coefficients.Cm]]
derivative = "Cmq"
parameter = "Cmq"
regressor = ["qhat"]
[[coefficients.Cm]]
derivative = "Cmde"
parameter = "Cmde"
regressor = ["de"]
)";

std::string Replace(std::string s, const std::string& from, const std::string& to) {
  const size_t at = s.find(from);
  return at == std::string::npos ? s : s.replace(at, from.size(), to);
}

std::string Num(double x) {
  std::ostringstream o;
  o.precision(17);
  o << x;
  return o.str();
}

void WriteText(const fs::path& path, const std::string& text) {
  std::ofstream out(path);
  out << text;
}

const fs::path& DataDir() {
  static const fs::path dir = fs::path(::testing::TempDir()) / "mlid_aero_database_test";
  return dir;
}

// Writes model, record and case file of a cell; `shift` is added to the true Cmalpha.
std::string MakeCell(const std::string& tag, double mach, double h, double cma_shift, int seed) {
  const fs::path& dir = DataDir();
  const double v = mach * IsaSound(h);
  const double qbar = 0.5 * IsaDensity(h) * v * v;
  const std::string model = Replace(Replace(kModelTemplate, "@V@", Num(v)), "@QBAR@", Num(qbar));
  WriteText(dir / ("model_" + tag + ".toml"), model);
  std::ostringstream sim;
  sim << "[simulation]\nname = \"" << tag << "\"\nmodel = \"model_" << tag
      << ".toml\"\noutput = \"record_" << tag << ".csv\"\nsample_time_s = 0.05\n"
      << "duration_s = 20.0\nseed = " << seed << "\n\n[parameters]\n";
  for (int i = 0; i < 4; ++i) {
    sim << kParameters[i] << " = " << Num(Truth(i, mach, h) + (i == 1 ? cma_shift : 0.0)) << "\n";
  }
  sim << "\n[inputs.de]\nshape = \"3211\"\ntrim = 0.0\namplitude = 0.02\nstart_s = 1.0\n"
      << "pulse_s = 0.7\n\n[noise]\nalpha = 0.001\nq = 0.002\naz = 0.05\n";
  WriteText(dir / ("sim_" + tag + ".toml"), sim.str());
  SimulationCase sc = LoadSimulationCase((dir / ("sim_" + tag + ".toml")).string());
  const Record r =
      SimulateRecord(*sc.model.model, sc.parameters, sc.segment, sc.model.input_channels,
                     sc.model.output_channels, sc.integrator, sc.noise);
  WriteCsvRecord(r, (dir / ("record_" + tag + ".csv")).string());
  const std::string case_file = "case_" + tag + ".toml";
  WriteText(dir / case_file, "[case]\nname = \"" + tag + "\"\nmodel = \"model_" + tag +
                                 ".toml\"\n\n[options]\nnoise = \"estimated-diagonal\"\n"
                                 "max_iterations = 30\n\n[[records]]\nfile = \"record_" +
                                 tag + ".csv\"\n");
  return case_file;
}

// Cell tag of (i, j); the records are made once.
std::string Tag(int i, int j) { return "m" + std::to_string(i) + "h" + std::to_string(j); }

void MakeAllCells() {
  static const bool made = [] {
    fs::remove_all(DataDir());
    fs::create_directories(DataDir());
    WriteText(DataDir() / "mapping.toml", kMapping);
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) MakeCell(Tag(i, j), kMach[i], kAltitude[j], 0.0, 100 + 3 * i + j);
    }
    // The (0, 0) condition flown a second time (another noise seed).
    MakeCell("m0h0b", kMach[0], kAltitude[0], 0.0, 999);
    // The (2, 1) cell once more, with Cmalpha shifted by 0.05 (about 20 σ).
    MakeCell("jump", kMach[2], kAltitude[1], 0.05, 100 + 3 * 2 + 1);
    return true;
  }();
  (void)made;
}

// A manifest over the grid; `case_of(i, j)` gives the cell's case file ("" = no case).
std::string WriteManifest(const std::string& name,
                          const std::function<std::string(int, int)>& case_of,
                          const std::string& extra = "") {
  MakeAllCells();
  std::ostringstream m;
  m << "[aerodb]\nname = \"" << name << "\"\nmapping = \"mapping.toml\"\n"
    << extra << "\n"
    << "[[grid]]\nvariable = \"mach\"\nbreakpoints = [0.3, 0.45, 0.6]\n\n"
    << "[[grid]]\nvariable = \"altitude_m\"\nbreakpoints = [2000.0, 5000.0, 8000.0]\n";
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      const std::string c = case_of(i, j);
      m << "\n[[cells]]\ncondition = { mach = " << Num(kMach[i])
        << ", altitude_m = " << Num(kAltitude[j]) << " }\n";
      if (!c.empty()) m << "case = \"" << c << "\"\n";
    }
  }
  const fs::path path = DataDir() / (name + ".toml");
  WriteText(path, m.str());
  return path.string();
}

std::string AllCells(int i, int j) { return "case_" + Tag(i, j) + ".toml"; }

int Flat(int i, int j) { return 3 * i + j; }

TEST(AeroDatabase, RecoversSmoothTruthWithinCramerRaoBoundsOnEveryThreadCount) {
  AeroDatabaseManifest m = LoadAeroDatabaseManifest(WriteManifest("smooth", AllCells));
  m.options.num_threads = 1;
  const AeroDatabaseSummary one = BuildAeroDatabase(m);
  m.options.num_threads = 2;
  const AeroDatabaseSummary two = BuildAeroDatabase(m);
  EXPECT_EQ(one.num_threads, 1);
  EXPECT_EQ(two.num_threads, 2);
  // Bit-identical for any thread count.
  EXPECT_EQ(AeroDatabaseCsv(one), AeroDatabaseCsv(two));
  ASSERT_EQ(one.cells.size(), 9u);
  double chi2 = 0.0, mahalanobis = 0.0;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      const AeroDatabaseCell& c = one.cells[Flat(i, j)];
      ASSERT_EQ(c.status, CellStatus::kEstimated) << c.failure;
      EXPECT_EQ(c.condition, (std::vector<double>{kMach[i], kAltitude[j]}));
      for (int d = 0; d < 4; ++d) {
        const double delta = c.values[d] - Truth(d, kMach[i], kAltitude[j]);
        EXPECT_LT(std::abs(delta), 3.0 * c.sigmas[d])
            << kDerivatives[d] << " at cell " << Flat(i, j) << ": " << c.values[d] << " ± "
            << c.sigmas[d] << ", truth " << Truth(d, kMach[i], kAltitude[j]);
        chi2 += (delta / c.sigmas[d]) * (delta / c.sigmas[d]);
        EXPECT_EQ(two.cells[Flat(i, j)].values[d], c.values[d]);
      }
      EXPECT_DOUBLE_EQ(c.correlation(1, 1), 1.0);
      EXPECT_LE(std::abs(c.correlation(1, 2)), 1.0);
      // With the cell's correlations: Δᵀ P⁻¹ Δ, P = diag(σ) ρ diag(σ).
      Eigen::Vector4d delta;
      Eigen::Matrix4d covariance;
      for (int a = 0; a < 4; ++a) {
        delta(a) = c.values[a] - Truth(a, kMach[i], kAltitude[j]);
        for (int b = 0; b < 4; ++b)
          covariance(a, b) = c.sigmas[a] * c.correlation(a, b) * c.sigmas[b];
      }
      const Eigen::LDLT<Eigen::Matrix4d> ldlt(covariance);
      ASSERT_EQ(ldlt.info(), Eigen::Success);
      mahalanobis += delta.dot(ldlt.solve(delta));
    }
  }
  // 36 estimates: Σ(Δ/σ)² and, with the correlations within each cell, Σ Δᵀ P⁻¹ Δ below
  // the χ²(36) 99 % point 58.62 (the latter is χ²(36) distributed when the bounds hold).
  EXPECT_LT(chi2, 58.62);
  EXPECT_LT(mahalanobis, 58.62);
  std::cout << "sum (delta/sigma)^2 of 36 estimates: " << chi2
            << ", with the correlations: " << mahalanobis << "\n"
            << one.FullReport();
  for (const AeroDatabaseFlag& f : one.flags) ADD_FAILURE() << "unexpected flag: " << f.message;
  // The set: table-valued terms over (mach, altitude_m) that reproduce each cell.
  const aircraft::AeroTerm* cma = one.set.FindTerm("Cmalpha");
  ASSERT_NE(cma, nullptr);
  EXPECT_EQ(cma->value.variables(), (std::vector<std::string>{"mach", "altitude_m"}));
  EXPECT_EQ(cma->regressor, (std::vector<std::string>{"alpha"}));
  EXPECT_EQ(cma->value.Evaluate({0.45, 5000.0}), one.cells[4].values[1]);
  EXPECT_EQ(cma->sigma.Evaluate({0.6, 8000.0}), one.cells[8].sigmas[1]);
  std::string error;
  EXPECT_TRUE(one.set.IsValid(&error)) << error;
  // The CSV: header and one row per cell, with 17-digit numbers that read back exactly.
  const std::string csv = AeroDatabaseCsv(one);
  WriteAeroDatabaseCsv((DataDir() / "smooth.csv").string(), one);
  std::ifstream written(DataDir() / "smooth.csv");
  EXPECT_EQ(std::string(std::istreambuf_iterator<char>(written), {}), csv);
  EXPECT_EQ(csv.substr(0, csv.find('\n')),
            "mach,altitude_m,status,iterations,CLalpha,CLalpha sigma,Cmalpha,Cmalpha sigma,Cmq,"
            "Cmq sigma,Cmde,Cmde sigma,corr CLalpha/Cmalpha,corr CLalpha/Cmq,corr CLalpha/Cmde,"
            "corr Cmalpha/Cmq,corr Cmalpha/Cmde,corr Cmq/Cmde,failure");
  std::istringstream rows(csv);
  std::string line;
  std::getline(rows, line);
  std::getline(rows, line);
  std::vector<std::string> fields;
  std::stringstream ls(line);
  for (std::string f; std::getline(ls, f, ',');) fields.push_back(f);
  ASSERT_GE(fields.size(), 8u);
  EXPECT_EQ(std::stod(fields[6]), one.cells[0].values[1]);
  EXPECT_EQ(std::stod(fields[7]), one.cells[0].sigmas[1]);
}

TEST(AeroDatabase, ExportedSetReadsBackAndEvaluatesLikeTheDatabase) {
  const AeroDatabaseSummary db =
      BuildAeroDatabase(LoadAeroDatabaseManifest(WriteManifest("export", AllCells)));
  const fs::path file = DataDir() / "export_set.toml";
  aircraft::WriteDerivativeSetFile(file.string(), db.set);
  const aircraft::DerivativeSet back = aircraft::LoadDerivativeSetFile(file.string());
  // At breakpoints, between them and outside the grid (clamped), value and σ.
  const std::vector<std::vector<double>> points = {{0.3, 2000.0},  {0.6, 8000.0},  {0.45, 5000.0},
                                                   {0.37, 3100.0}, {0.52, 7400.0}, {0.2, 5000.0},
                                                   {0.7, 9000.0},  {0.5, 500.0},   {0.1, 12000.0}};
  for (int d = 0; d < 4; ++d) {
    const char* name = kDerivatives[d];
    const aircraft::AeroTerm* a = db.set.FindTerm(name);
    const aircraft::AeroTerm* b = back.FindTerm(name);
    ASSERT_NE(b, nullptr) << name;
    EXPECT_EQ(b->regressor, a->regressor);
    for (const std::vector<double>& x : points) {
      const double va = a->value.Evaluate(x), vb = b->value.Evaluate(x);
      EXPECT_LE(std::abs(vb - va), 1e-9 * std::abs(va)) << name << " at " << x[0] << ", " << x[1];
      EXPECT_LE(std::abs(b->sigma.Evaluate(x) - a->sigma.Evaluate(x)), 1e-9 * a->sigma.Evaluate(x));
    }
    // Clamped outside: the corner value.
    EXPECT_EQ(a->value.Evaluate({0.1, 12000.0}), db.cells[Flat(0, 2)].values[d]);
  }
}

TEST(AeroDatabase, ExportsValidJsbsimAndDaveMl) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  const AeroDatabaseSummary db =
      BuildAeroDatabase(LoadAeroDatabaseManifest(WriteManifest("export", AllCells)));
  const std::string schemas = std::string(MLID_SOURCE_DIR) + "/../shared/schemas";
  // The mapping has no [mass]: JSBSim cannot fly the database without weight and inertia
  // (an empty <mass_balance/> stopped it with SIGFPE), so the export is refused by name.
  ASSERT_FALSE(db.set.mass.has_value());
  try {
    JsbsimText(db.set);
    ADD_FAILURE() << "a database without mass was exported to JSBSim";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("no mass properties"), std::string::npos) << e.what();
  }
  AeroDatabaseSummary with_mass = db;
  with_mass.set.mass =
      aircraft::MassProperties{9000.0, Eigen::Vector3d::Zero(), 3.0e4, 8.0e4, 1.0e5, 2.0e3};
  const xml::ValidationResult jsbsim = xml::ValidateSchema(
      JsbsimText(with_mass.set), schemas + "/jsbsim/JSBSim.xsd", true, "db.xml");
  EXPECT_TRUE(jsbsim.valid) << jsbsim.Message();
  const xml::ValidationResult daveml =
      xml::ValidateDtd(DaveMlText(db.set), schemas + "/daveml/DAVEfunc.dtd",
                       schemas + "/daveml/catalog.xml", true, "db.dml");
  EXPECT_TRUE(daveml.valid) << daveml.Message();
}

TEST(AeroDatabase, RateNormalisationConvertsWithEachCellsSpeed) {
  const AeroDatabaseSummary db =
      BuildAeroDatabase(LoadAeroDatabaseManifest(WriteManifest("convert", AllCells)));
  aircraft::AeroConventions v0 = db.set.conventions;
  v0.rate_normalization = aircraft::RateNormalization::kReferenceSpeed;
  v0.reference_speed_mps = 150.0;
  const aircraft::DerivativeSet c = aircraft::ConvertConventions(db.set, v0);
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      // Cmq per q c̄/(2 V0) = Cmq per q c̄/(2V) × V0/V, V = M a(h) of the cell.
      const double v = kMach[i] * IsaSound(kAltitude[j]);
      EXPECT_NEAR(c.FindTerm("Cmq")->value.at(Flat(i, j)),
                  db.cells[Flat(i, j)].values[2] * 150.0 / v,
                  1e-12 * std::abs(db.cells[Flat(i, j)].values[2]));
      EXPECT_EQ(c.FindTerm("Cmalpha")->value.at(Flat(i, j)), db.cells[Flat(i, j)].values[1]);
    }
  }
}

TEST(AeroDatabase, FillsEmptyAndFailedCellsFromNeighboursAndFlagsThem) {
  // The centre cell has no case; the corner (0, 0) has one whose record is missing.
  MakeAllCells();
  WriteText(DataDir() / "case_broken.toml",
            "[case]\nmodel = \"model_m0h0.toml\"\n[[records]]\nfile = \"no_such_record.csv\"\n");
  const std::string path = WriteManifest("holes", [](int i, int j) -> std::string {
    if (i == 1 && j == 1) return "";
    if (i == 0 && j == 0) return "case_broken.toml";
    return AllCells(i, j);
  });
  AeroDatabaseManifest m = LoadAeroDatabaseManifest(path);
  m.options.num_threads = 2;
  const AeroDatabaseSummary s = BuildAeroDatabase(m);
  WriteAeroDatabaseCsv((DataDir() / "holes.csv").string(), s);
  const AeroDatabaseCell& centre = s.cells[Flat(1, 1)];
  const AeroDatabaseCell& corner = s.cells[Flat(0, 0)];
  EXPECT_EQ(centre.status, CellStatus::kFilled);
  EXPECT_EQ(centre.failure, "no case file");
  EXPECT_EQ(corner.status, CellStatus::kFilled);
  EXPECT_NE(corner.failure.find("no_such_record.csv"), std::string::npos) << corner.failure;
  int filled_flags = 0;
  for (const AeroDatabaseFlag& f : s.flags) {
    if (f.kind == AeroDatabaseFlag::Kind::kFilled) {
      ++filled_flags;
      EXPECT_TRUE(f.cell == Flat(1, 1) || f.cell == Flat(0, 0)) << f.message;
    }
  }
  EXPECT_EQ(filled_flags, 2);
  // The centre has estimated neighbours on both sides in both variables: an affine
  // σ-weighted fit, unbiased for the linear truth, and its σ is below the neighbours'.
  for (int d = 0; d < 4; ++d) {
    const double truth = Truth(d, kMach[1], kAltitude[1]);
    EXPECT_LT(std::abs(centre.values[d] - truth), 3.0 * centre.sigmas[d])
        << kDerivatives[d] << ": filled " << centre.values[d] << " ± " << centre.sigmas[d]
        << ", truth " << truth;
    // Closed form: with neighbours at ±1 step in both variables and a free slope in
    // each, each opposite pair fixes its slope and contributes its midpoint
    // m = (θ₁ + θ₂)/2 with variance v = (σ₁² + σ₂²)/4; the intercept is the
    // inverse-variance mean of the two midpoints.
    auto pair = [&](int a, int b, double* m, double* v) {
      *m = 0.5 * (s.cells[a].values[d] + s.cells[b].values[d]);
      *v = 0.25 * (std::pow(s.cells[a].sigmas[d], 2) + std::pow(s.cells[b].sigmas[d], 2));
    };
    double mx, vx, my, vy;
    pair(Flat(0, 1), Flat(2, 1), &mx, &vx);
    pair(Flat(1, 0), Flat(1, 2), &my, &vy);
    EXPECT_NEAR(centre.values[d], (mx / vx + my / vy) / (1 / vx + 1 / vy),
                1e-12 * std::abs(centre.values[d]));
    EXPECT_NEAR(centre.sigmas[d], 1.0 / std::sqrt(1 / vx + 1 / vy), 1e-12 * centre.sigmas[d]);
    EXPECT_TRUE(std::isnan(centre.correlation(0, 1)));
  }
  // The corner's two neighbours lie on one side each: a σ-weighted mean of them.
  for (int d = 0; d < 4; ++d) {
    const AeroDatabaseCell& a = s.cells[Flat(1, 0)];
    const AeroDatabaseCell& b = s.cells[Flat(0, 1)];
    const double wa = 1.0 / (a.sigmas[d] * a.sigmas[d]), wb = 1.0 / (b.sigmas[d] * b.sigmas[d]);
    EXPECT_NEAR(corner.values[d], (wa * a.values[d] + wb * b.values[d]) / (wa + wb),
                1e-12 * std::abs(corner.values[d]));
    EXPECT_NEAR(corner.sigmas[d], 1.0 / std::sqrt(wa + wb), 1e-12 * corner.sigmas[d]);
  }
  // The database tables hold the filled values.
  EXPECT_EQ(s.set.FindTerm("Cmq")->value.Evaluate({0.45, 5000.0}), centre.values[2]);
  EXPECT_NE(s.FullReport().find("filled from cell(s) 1, 3, 5, 7"), std::string::npos)
      << s.FullReport();
}

TEST(AeroDatabase, CombinesSeveralCaseFilesOfACellByTheirInformation) {
  MakeAllCells();
  WriteText(DataDir() / "case_broken.toml",
            "[case]\nmodel = \"model_m0h0.toml\"\n[[records]]\nfile = \"no_such_record.csv\"\n");
  // Cell (0, 0) has both records of its condition; (0, 1) and (0, 2) hold each alone so
  // that the combination can be checked; (1, 0) has one good and one broken case.
  std::ostringstream m;
  m << "[aerodb]\nmapping = \"mapping.toml\"\n[[grid]]\nvariable = \"mach\"\n"
    << "breakpoints = [0.3, 0.45]\n[[grid]]\nvariable = \"altitude_m\"\n"
    << "breakpoints = [2000.0, 5000.0, 8000.0]\n"
    << "[[cells]]\ncondition = { mach = 0.3, altitude_m = 2000.0 }\n"
    << "cases = [\"case_m0h0.toml\", \"case_m0h0b.toml\"]\n"
    << "[[cells]]\ncondition = { mach = 0.3, altitude_m = 5000.0 }\ncase = \"case_m0h0.toml\"\n"
    << "[[cells]]\ncondition = { mach = 0.3, altitude_m = 8000.0 }\ncase = \"case_m0h0b.toml\"\n"
    << "[[cells]]\ncondition = { mach = 0.45, altitude_m = 2000.0 }\n"
    << "cases = [\"case_m1h0.toml\", \"case_broken.toml\"]\n"
    << "[[cells]]\ncondition = { mach = 0.45, altitude_m = 5000.0 }\ncase = \"case_m1h0.toml\"\n";
  const AeroDatabaseSummary s =
      BuildAeroDatabase(ParseAeroDatabaseManifest(m.str(), "multi.toml", DataDir().string()));
  const AeroDatabaseCell& both = s.cells[0];
  const AeroDatabaseCell& a = s.cells[1];
  const AeroDatabaseCell& b = s.cells[2];
  ASSERT_EQ(both.status, CellStatus::kEstimated) << both.failure;
  EXPECT_EQ(both.case_files.size(), 2u);
  EXPECT_EQ(both.iterations, a.iterations + b.iterations);
  // θ = (P_a⁻¹ + P_b⁻¹)⁻¹ (P_a⁻¹ θ_a + P_b⁻¹ θ_b), by hand.
  auto covariance = [](const AeroDatabaseCell& c) {
    Eigen::MatrixXd p(4, 4);
    for (int i = 0; i < 4; ++i) {
      for (int j = 0; j < 4; ++j) p(i, j) = c.sigmas[i] * c.correlation(i, j) * c.sigmas[j];
    }
    return p;
  };
  auto vec = [](const std::vector<double>& x) {
    return Eigen::Map<const Eigen::VectorXd>(x.data(), 4);
  };
  const Eigen::MatrixXd ia = covariance(a).inverse(), ib = covariance(b).inverse();
  const Eigen::MatrixXd p = (ia + ib).inverse();
  const Eigen::VectorXd theta = p * (ia * vec(a.values) + ib * vec(b.values));
  for (int d = 0; d < 4; ++d) {
    EXPECT_NEAR(both.values[d], theta(d), 1e-10 * std::abs(theta(d))) << kDerivatives[d];
    EXPECT_NEAR(both.sigmas[d], std::sqrt(p(d, d)), 1e-10 * std::sqrt(p(d, d))) << kDerivatives[d];
    EXPECT_LT(both.sigmas[d], std::min(a.sigmas[d], b.sigmas[d]));
    const double truth = Truth(d, kMach[0], kAltitude[0]);
    EXPECT_LT(std::abs(both.values[d] - truth), 3.0 * both.sigmas[d]) << kDerivatives[d];
  }
  EXPECT_NEAR(both.correlation(1, 2), p(1, 2) / std::sqrt(p(1, 1) * p(2, 2)), 1e-10);
  // One good and one broken case: estimated from the good one, the failure reported.
  const AeroDatabaseCell& partly = s.cells[3];
  EXPECT_EQ(partly.status, CellStatus::kEstimated);
  EXPECT_EQ(partly.failure.rfind("partly estimated; ", 0), 0u) << partly.failure;
  EXPECT_NE(partly.failure.find("no_such_record.csv"), std::string::npos) << partly.failure;
  EXPECT_EQ(partly.values, s.cells[4].values);
  // cells = [] and case + cases together are refused.
  EXPECT_THROW(ParseAeroDatabaseManifest(
                   "[aerodb]\nmapping = \"mapping.toml\"\n[[grid]]\nvariable = \"mach\"\n"
                   "breakpoints = [0.3]\n[[cells]]\ncondition = { mach = 0.3 }\ncase = \"a\"\n"
                   "cases = [\"b\"]\n",
                   "x.toml", DataDir().string()),
               InputError);
}

TEST(AeroDatabase, FlagsAnInjectedJump) {
  const std::string path = WriteManifest("jump", [](int i, int j) -> std::string {
    return (i == 2 && j == 1) ? "case_jump.toml" : AllCells(i, j);
  });
  AeroDatabaseManifest m = LoadAeroDatabaseManifest(path);
  m.options.num_threads = 2;
  const AeroDatabaseSummary s = BuildAeroDatabase(m);
  const int jumped = Flat(2, 1);
  // Its three neighbours: (1, 1), (2, 0), (2, 2).
  std::vector<int> partners;
  for (const AeroDatabaseFlag& f : s.flags) {
    ASSERT_EQ(f.kind, AeroDatabaseFlag::Kind::kJump) << f.message;
    EXPECT_EQ(f.derivative, "Cmalpha") << f.message;
    EXPECT_TRUE(f.cell == jumped || f.other_cell == jumped) << f.message;
    EXPECT_GT(std::abs(f.difference), f.bound);
    partners.push_back(f.cell == jumped ? f.other_cell : f.cell);
  }
  std::sort(partners.begin(), partners.end());
  EXPECT_EQ(partners, (std::vector<int>{Flat(1, 1), Flat(2, 0), Flat(2, 2)}));
  // With k large enough nothing is flagged.
  m.options.jump_sigma_multiple = 1000.0;
  EXPECT_TRUE(BuildAeroDatabase(m).flags.empty());
}

TEST(AeroDatabaseManifest, BadInputIsLocated) {
  MakeAllCells();
  auto expect_error = [](const std::string& text, const std::string& fragment) {
    try {
      ParseAeroDatabaseManifest(text, "db.toml", DataDir().string());
      ADD_FAILURE() << "no error; expected '" << fragment << "'";
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  const std::string head = "[aerodb]\nmapping = \"mapping.toml\"\n";
  const std::string grid = "[[grid]]\nvariable = \"mach\"\nbreakpoints = [0.3, 0.45, 0.6]\n";
  expect_error(head + "jump_sigma = 3\n" + grid,
               "db.toml:3:1: unknown key 'jump_sigma' in [aerodb]");
  expect_error(head + "jump_sigma_multiple = -1\n" + grid, "jump_sigma_multiple must be positive");
  expect_error(head + "[[grid]]\nvariable = \"mahc\"\nbreakpoints = [0.3]\n",
               "db.toml:4:12: grid variable 'mahc' is neither a state variable");
  expect_error(head + "[[grid]]\nvariable = \"mach\"\nbreakpoints = [0.3, 0.3]\n",
               "breakpoints of mach must increase strictly");
  expect_error(head + grid + "[[cells]]\ncondition = { mach = 0.35 }\ncase = \"x.toml\"\n",
               "cell condition mach = 0.35 is not one of the grid's breakpoints");
  expect_error(head + grid +
                   "[[cells]]\ncondition = { mach = 0.3 }\n[[cells]]\ncondition = { mach = 0.3 }\n",
               "listed twice");
  expect_error("[aerodb]\nmapping = \"none.toml\"\n" + grid,
               "cannot open derivative-set mapping file");
  expect_error(head, "needs [[grid]]");
  // A manifest whose every cell fails is refused as a whole.
  AeroDatabaseManifest m = ParseAeroDatabaseManifest(
      head + grid + "[[cells]]\ncondition = { mach = 0.3 }\ncase = \"case_broken_too.toml\"\n",
      "db.toml", DataDir().string());
  try {
    BuildAeroDatabase(m);
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("no cell could be estimated"), std::string::npos)
        << e.what();
  }
}

}  // namespace
}  // namespace mlid
