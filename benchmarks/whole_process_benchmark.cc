// SPDX-License-Identifier: Apache-2.0
// The mlid tool as a whole process (issue 11, docs/performance.md): fork/exec of the built
// CLI on each reference case, from exec to exit with the result written, beside an empty C
// program and `mlid --version` (the start-up), and the same cases' parts in process:
// reading the case (LoadCaseFile: case, model, records), estimating, and writing the
// result (CaseProvenance with the inputs' SHA-256, WriteResultJson). Wall time (the child's
// CPU is not the benchmark's), median of 5 repetitions. The records come from
// ../shared/data/real (MLID_SHARED_DATA_DIR); a case whose record is missing is skipped.
#include <benchmark/benchmark.h>
#include <fcntl.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "mlid/case_file.h"
#include "mlid/filter_error.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "mlid/result_json.h"

extern char** environ;

namespace {

const std::string kSource = MLID_SOURCE_DIR;

struct ReferenceCase {
  const char* name;  // benchmark label
  std::string case_file;
  std::string record;  // the shared record it needs
};

// The four rows of issue 11's table (two filter-error configurations for the third).
const std::vector<ReferenceCase>& Cases() {
  static const std::vector<ReferenceCase> cases = {
      // Reference case 1: 601 samples, 11 derivatives, FVSysID's stopping rule.
      {"Hfb320OutputError", kSource + "/tests/data/hfb320_output_error.toml",
       "fvsysid-flt_data/hfb320_1_10.asc"},
      // Reference case 2: two .mat records, the .mat reader opened on first use.
      {"AttasShortPeriod2Segments", kSource + "/tests/data/attas_short_period.toml",
       "fvsysid-flt_data/fAttasElv1.mat"},
      // Reference case 1 by filter error as FVSysID's ml_fem2 runs it: forward-difference
      // sensitivities, its stopping rule.
      {"Hfb320FilterErrorMlFem2", kSource + "/tests/data/hfb320_filter_error.toml",
       "fvsysid-flt_data/hfb320_1_10.asc"},
      // The example's configuration of the same: exact sensitivities, the default rule.
      {"Hfb320FilterErrorExample", kSource + "/examples/hfb320/estimate_filter_error.toml",
       "fvsysid-flt_data/hfb320_1_10.asc"},
      // SIDPAC's Twin Otter manoeuvre 17: 18 parameters, R estimated to convergence.
      {"TwinOtterLateral", kSource + "/tests/data/twin_otter_017_estimate.toml",
       "sidpac-twin-otter/totter_f1_017_fdata.asc"},
  };
  return cases;
}

// The tool to run: the built one, or MLID_WHOLE_PROCESS_CLI (another build of it, for a
// before/after comparison on the same machine and load).
std::string Cli() {
  const char* other = std::getenv("MLID_WHOLE_PROCESS_CLI");
  return other != nullptr && *other != '\0' ? other : MLID_CLI_PATH;
}

bool HaveRecord(const ReferenceCase& c) {
  struct stat st;
  return stat((std::string(MLID_SHARED_DATA_DIR) + "/" + c.record).c_str(), &st) == 0;
}

std::string OutputPath(const char* name) {
  return "/tmp/mlid_whole_process_" + std::to_string(getpid()) + "_" + name + ".json";
}

// Runs `argv` with standard output and error to /dev/null; returns its exit status, or -1,
// and adds the child's CPU time (user + system) to `*cpu_s`: on a shared machine the wall
// time also holds the waits for a core, the CPU time does not.
int Run(const std::vector<std::string>& argv, double* cpu_s) {
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 1, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_addopen(&actions, 2, "/dev/null", O_WRONLY, 0);
  pid_t pid = 0;
  const int spawned = posix_spawn(&pid, args[0], &actions, nullptr, args.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (spawned != 0) return -1;
  int status = 0;
  rusage usage{};
  if (wait4(pid, &status, 0, &usage) != pid || !WIFEXITED(status)) return -1;
  *cpu_s += static_cast<double>(usage.ru_utime.tv_sec + usage.ru_stime.tv_sec) +
            1e-6 * static_cast<double>(usage.ru_utime.tv_usec + usage.ru_stime.tv_usec);
  return WEXITSTATUS(status);
}

void RunProcess(benchmark::State& state, const std::vector<std::string>& argv,
                std::vector<int> accepted_status) {
  double cpu_s = 0.0;
  for (auto _ : state) {
    const int status = Run(argv, &cpu_s);
    bool ok = false;
    for (int a : accepted_status) ok = ok || status == a;
    if (!ok) {
      state.SkipWithError(("exit status " + std::to_string(status) + " of " + argv[0]).c_str());
      break;
    }
  }
  // The child's CPU time per run, in ms (the "CPU" column is the benchmark's own).
  state.counters["child_cpu_ms"] =
      benchmark::Counter(1e3 * cpu_s, benchmark::Counter::kAvgIterations);
}

void BM_EmptyCProgram(benchmark::State& state) {
  RunProcess(state, {MLID_EMPTY_PROGRAM_PATH}, {0});
}

void BM_MlidVersion(benchmark::State& state) { RunProcess(state, {Cli(), "--version"}, {0}); }

// `mlid estimate <case> --out <file> -q`: converged (0) or converged with warnings (4).
void BM_WholeProcess(benchmark::State& state, const ReferenceCase& c) {
  if (!HaveRecord(c)) return state.SkipWithError("reference data missing");
  const std::string out = OutputPath(c.name);
  RunProcess(state, {Cli(), "estimate", c.case_file, "--out", out, "-q"}, {0, 4});
  std::remove(out.c_str());
}

void BM_InProcessRead(benchmark::State& state, const ReferenceCase& c) {
  if (!HaveRecord(c)) return state.SkipWithError("reference data missing");
  for (auto _ : state) {
    mlid::CaseDefinition d = mlid::LoadCaseFile(c.case_file);
    benchmark::DoNotOptimize(d.segments.data());
  }
}

// What `mlid estimate` runs between reading and writing (tools/mlid/main.cc RunCase).
mlid::EstimationSummary Estimate(const mlid::CaseDefinition& d) {
  mlid::EstimationSummary s =
      d.method == mlid::EstimationMethod::kFilterError
          ? mlid::EstimateFilterError(*d.estimation_model, d.parameters, d.process_noise,
                                      d.segments, d.filter_error_options)
          : mlid::EstimateOutputError(*d.estimation_model, d.parameters, d.segments, d.options);
  mlid::LabelUnits(d.model, &s);
  return s;
}

void BM_InProcessEstimate(benchmark::State& state, const ReferenceCase& c) {
  if (!HaveRecord(c)) return state.SkipWithError("reference data missing");
  const mlid::CaseDefinition d = mlid::LoadCaseFile(c.case_file);
  int iterations = 0;
  for (auto _ : state) {
    const mlid::EstimationSummary s = Estimate(d);
    iterations = s.iterations;
    benchmark::DoNotOptimize(s.final_cost);
  }
  state.counters["iterations"] = iterations;
}

void BM_InProcessWrite(benchmark::State& state, const ReferenceCase& c) {
  if (!HaveRecord(c)) return state.SkipWithError("reference data missing");
  const mlid::CaseDefinition d = mlid::LoadCaseFile(c.case_file);
  const mlid::EstimationSummary s = Estimate(d);
  const std::string out = OutputPath(c.name);
  for (auto _ : state) {
    mlid::Provenance p = mlid::CaseProvenance(d, "mlid estimate " + c.case_file);
    p.start_method = mlid::ToString(d.start);
    if (d.method == mlid::EstimationMethod::kFilterError) {
      mlid::WriteResultJson(out, s, d.filter_error_options, d.estimation_model->signature().states,
                            p, d.process_noise.size());
    } else {
      mlid::WriteResultJson(out, s, d.options, p);
    }
  }
  std::remove(out.c_str());
}

// The two halves of writing: the provenance (the inputs' SHA-256) and the JSON text.
void BM_InProcessProvenance(benchmark::State& state, const ReferenceCase& c) {
  if (!HaveRecord(c)) return state.SkipWithError("reference data missing");
  const mlid::CaseDefinition d = mlid::LoadCaseFile(c.case_file);
  for (auto _ : state) {
    mlid::Provenance p = mlid::CaseProvenance(d, "mlid estimate " + c.case_file);
    benchmark::DoNotOptimize(p.input_files.data());
  }
}

void BM_InProcessJsonText(benchmark::State& state, const ReferenceCase& c) {
  if (!HaveRecord(c)) return state.SkipWithError("reference data missing");
  const mlid::CaseDefinition d = mlid::LoadCaseFile(c.case_file);
  const mlid::EstimationSummary s = Estimate(d);
  const mlid::Provenance p = mlid::CaseProvenance(d, "mlid estimate " + c.case_file);
  for (auto _ : state) {
    const std::string text =
        d.method == mlid::EstimationMethod::kFilterError
            ? mlid::SummaryToJson(s, d.filter_error_options, d.estimation_model->signature().states,
                                  p, d.process_noise.size())
            : mlid::SummaryToJson(s, d.options, p);
    benchmark::DoNotOptimize(text.data());
  }
}

}  // namespace

int main(int argc, char** argv) {
  setenv("MLID_SHARED_DATA", MLID_SHARED_DATA_DIR, 1);
  auto configure = [](benchmark::internal::Benchmark* b) {
    b->Unit(benchmark::kMillisecond)->UseRealTime()->Repetitions(5)->ReportAggregatesOnly(true);
  };
  configure(benchmark::RegisterBenchmark("BM_EmptyCProgram", BM_EmptyCProgram));
  configure(benchmark::RegisterBenchmark("BM_MlidVersion", BM_MlidVersion));
  for (const ReferenceCase& c : Cases()) {
    configure(benchmark::RegisterBenchmark((std::string("BM_WholeProcess/") + c.name).c_str(),
                                           BM_WholeProcess, c));
  }
  for (const ReferenceCase& c : Cases()) {
    configure(benchmark::RegisterBenchmark((std::string("BM_InProcessRead/") + c.name).c_str(),
                                           BM_InProcessRead, c));
    configure(benchmark::RegisterBenchmark((std::string("BM_InProcessEstimate/") + c.name).c_str(),
                                           BM_InProcessEstimate, c));
    configure(benchmark::RegisterBenchmark((std::string("BM_InProcessWrite/") + c.name).c_str(),
                                           BM_InProcessWrite, c));
    configure(benchmark::RegisterBenchmark(
        (std::string("BM_InProcessProvenance/") + c.name).c_str(), BM_InProcessProvenance, c));
    configure(benchmark::RegisterBenchmark((std::string("BM_InProcessJsonText/") + c.name).c_str(),
                                           BM_InProcessJsonText, c));
  }
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
