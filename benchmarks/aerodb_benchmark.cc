// SPDX-License-Identifier: Apache-2.0
// `mlid aerodb` on a 10 × 5 Mach × altitude grid (50 flight conditions) of simulated
// short-period records, 400 samples and 4 free derivatives each: the wall time of the
// whole database build (estimations, fill, jump test, tables) at 1 and 2 threads. The
// speed-up over one core is the ratio of the two real times (docs/performance.md).
#include <benchmark/benchmark.h>

#include <cmath>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "mlid/aerodb/aero_database.h"
#include "mlid/io/record_writer.h"
#include "mlid/simulation.h"
#include "mlid/simulation_case.h"

namespace {

namespace fs = std::filesystem;

constexpr int kNumMach = 10;
constexpr int kNumAltitude = 5;

double Mach(int i) { return 0.3 + 0.04 * i; }
double Altitude(int j) { return 1000.0 + 2000.0 * j; }

constexpr char kModel[] = R"([constants]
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
name = "benchmark"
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

std::string Num(double x) {
  std::ostringstream o;
  o.precision(17);
  o << x;
  return o.str();
}

void Write(const fs::path& p, const std::string& text) { std::ofstream(p) << text; }

// Writes the 50 cells once and returns the loaded manifest.
const mlid::AeroDatabaseManifest& Manifest() {
  static const mlid::AeroDatabaseManifest manifest = [] {
    const fs::path dir = fs::temp_directory_path() / "mlid_aerodb_benchmark";
    fs::remove_all(dir);
    fs::create_directories(dir);
    Write(dir / "mapping.toml", kMapping);
    std::ostringstream m;
    m << "[aerodb]\nname = \"benchmark\"\nmapping = \"mapping.toml\"\n\n[[grid]]\nvariable = "
         "\"mach\"\nbreakpoints = [";
    for (int i = 0; i < kNumMach; ++i) m << (i ? ", " : "") << Num(Mach(i));
    m << "]\n\n[[grid]]\nvariable = \"altitude_m\"\nbreakpoints = [";
    for (int j = 0; j < kNumAltitude; ++j) m << (j ? ", " : "") << Num(Altitude(j));
    m << "]\n";
    for (int i = 0; i < kNumMach; ++i) {
      for (int j = 0; j < kNumAltitude; ++j) {
        const std::string tag = std::to_string(i) + "_" + std::to_string(j);
        const double h = Altitude(j);
        const double t = 288.15 - 0.0065 * h;
        const double v = Mach(i) * std::sqrt(1.4 * 287.05287 * t);
        const double rho = 1.225 * std::pow(t / 288.15, 4.255876);
        std::string model = kModel;
        model.replace(model.find("@V@"), 3, Num(v));
        model.replace(model.find("@QBAR@"), 6, Num(0.5 * rho * v * v));
        Write(dir / ("model_" + tag + ".toml"), model);
        std::ostringstream sim;
        sim << "[simulation]\nmodel = \"model_" << tag << ".toml\"\noutput = \"r.csv\"\n"
            << "sample_time_s = 0.05\nduration_s = 20.0\nseed = " << 7 + 11 * i + j
            << "\n[parameters]\nCLa = " << Num(4.6 + 0.1 * Mach(i))
            << "\nCma = " << Num(-0.8 - 0.2 * Mach(i)) << "\nCmq = -18.0\nCmde = -1.2\n"
            << "[inputs.de]\nshape = \"3211\"\namplitude = 0.02\nstart_s = 1.0\npulse_s = 0.7\n"
            << "[noise]\nalpha = 0.001\nq = 0.002\naz = 0.05\n";
        Write(dir / ("sim_" + tag + ".toml"), sim.str());
        mlid::SimulationCase sc =
            mlid::LoadSimulationCase((dir / ("sim_" + tag + ".toml")).string());
        mlid::WriteCsvRecord(mlid::SimulateRecord(*sc.model.model, sc.parameters, sc.segment,
                                                  sc.model.input_channels, sc.model.output_channels,
                                                  sc.integrator, sc.noise),
                             (dir / ("record_" + tag + ".csv")).string());
        Write(dir / ("case_" + tag + ".toml"),
              "[case]\nmodel = \"model_" + tag +
                  ".toml\"\n[options]\nnoise = "
                  "\"estimated-diagonal\"\n[[records]]\nfile = \"record_" +
                  tag + ".csv\"\n");
        m << "\n[[cells]]\ncondition = { mach = " << Num(Mach(i)) << ", altitude_m = " << Num(h)
          << " }\ncase = \"case_" << tag << ".toml\"\n";
      }
    }
    Write(dir / "aerodb.toml", m.str());
    return mlid::LoadAeroDatabaseManifest((dir / "aerodb.toml").string());
  }();
  return manifest;
}

void BM_AeroDatabase50Conditions(benchmark::State& state) {
  mlid::AeroDatabaseManifest m = Manifest();
  m.options.num_threads = static_cast<int>(state.range(0));
  int estimated = 0;
  const std::clock_t cpu_start = std::clock();  // process CPU time: every thread
  for (auto _ : state) {
    const mlid::AeroDatabaseSummary s = mlid::BuildAeroDatabase(m);
    estimated = 0;
    for (const mlid::AeroDatabaseCell& c : s.cells)
      estimated += c.status == mlid::CellStatus::kEstimated;
    benchmark::DoNotOptimize(s.set.coefficients.data());
  }
  // CPU seconds of the whole process per build; real time / this shows the share of the
  // cores the run actually got on a shared machine.
  state.counters["process_cpu_ms"] = 1e3 * static_cast<double>(std::clock() - cpu_start) /
                                     CLOCKS_PER_SEC / static_cast<double>(state.iterations());
  state.counters["cells"] = static_cast<double>(m.num_cells());
  state.counters["estimated"] = estimated;
}
BENCHMARK(BM_AeroDatabase50Conditions)
    ->Arg(1)
    ->Arg(2)
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
