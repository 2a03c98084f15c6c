// SPDX-License-Identifier: Apache-2.0
// `mlid montecarlo CASE --seeds N`: the seeded Monte Carlo study of a case
// (include/mlid/monte_carlo.h, docs/montecarlo.md), and the progress lines that it and
// `mlid aerodb` print.
#include "montecarlo_command.h"

#include <unistd.h>

#include <cstdio>
#include <iostream>
#include <streambuf>

#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/monte_carlo.h"
#include "mlid/result_json.h"

namespace mlid_cli {
namespace {

class DiscardBuffer final : public std::streambuf {
 protected:
  int overflow(int c) override { return traits_type::not_eof(c); }
};

}  // namespace

bool SilenceOtherRanks() {
  if (mlid::IsBatchRoot()) return true;
  static DiscardBuffer discard;  // outlives main, as std::cout does
  std::cout.rdbuf(&discard);
  return false;
}

std::function<void(const mlid::BatchProgress&)> BatchProgressPrinter(const std::string& what,
                                                                     bool quiet) {
  if (quiet || !mlid::IsBatchRoot()) return {};
  const bool terminal = isatty(STDERR_FILENO) == 1;
  return [what, terminal](const mlid::BatchProgress& p) {
    const std::string line = mlid::FormatBatchProgress(what, p);
    if (terminal) {
      // Rewritten in place; the last one stays, ended by a newline.
      std::fprintf(stderr, "\r%s\033[K%s", line.c_str(), p.finished == p.total ? "\n" : "");
    } else {
      std::fprintf(stderr, "%s\n", line.c_str());
    }
    std::fflush(stderr);
  };
}

CLI::App* AddMonteCarloCommand(CLI::App& app, MonteCarloArguments* a) {
  CLI::App* mc = app.add_subcommand(
      "montecarlo",
      "seeded Monte Carlo study of a case: bias, Cramér-Rao σ, s/σ and coverage per parameter");
  mc->add_option("case", a->case_path, "output-error case file (TOML, docs/case-file.md)")
      ->required();
  mc->add_option("--seeds", a->seeds, "number of seeds N (>= 2)")->required();
  mc->add_option("--first-seed", a->first_seed, "first seed (default 1): seeds S … S+N−1");
  mc->add_option("--parameters,-p", a->parameters,
                 "result JSON: its parameters are the truth and √diag R the noise σ");
  mc->add_option("--noise-time-constant", a->noise_time_constant_s,
                 "τ [s] of first-order coloured noise (default 0: white)");
  mc->add_option("--coverage-sigma", a->coverage_sigma_multiple,
                 "k of the coverage |θ̂ − θ| ≤ k σ̂ (default 2)");
  mc->add_option("--out,-o", a->out, "write the study as JSON (docs/montecarlo.md)");
  mc->add_option("--threads", a->threads, "worker threads per rank (0 = all cores; same output)");
  mc->add_flag("--quiet,-q", a->quiet, "print nothing but errors");
  return mc;
}

int RunMonteCarloCommand(const MonteCarloArguments& a) {
  if (a.threads < 0) throw mlid::InputError("montecarlo: --threads must be >= 0 (0 = all cores)");
  if (a.seeds < 2) {
    throw mlid::InputError("montecarlo: --seeds must be >= 2 (the standard deviation needs two)");
  }
  if (!(a.noise_time_constant_s >= 0.0)) {
    throw mlid::InputError("montecarlo: --noise-time-constant must be >= 0");
  }
  if (!(a.coverage_sigma_multiple > 0.0)) {
    throw mlid::InputError("montecarlo: --coverage-sigma must be > 0");
  }
  static DiscardBuffer discard;  // -q: the report goes nowhere; errors still go to stderr
  if (a.quiet) std::cout.rdbuf(&discard);
  const bool root = SilenceOtherRanks();
  const mlid::CaseDefinition c = mlid::LoadCaseFile(a.case_path);
  if (root && !a.out.empty()) mlid::CheckWritableOutput(a.out, "Monte Carlo JSON");
  mlid::MonteCarloProblem problem = mlid::MonteCarloProblemFromCase(c, a.parameters);
  problem.noise_time_constant_s = a.noise_time_constant_s;
  mlid::MonteCarloOptions options;
  options.num_seeds = a.seeds;
  options.first_seed = a.first_seed;
  options.num_threads = a.threads;
  options.coverage_sigma_multiple = a.coverage_sigma_multiple;
  options.progress = BatchProgressPrinter("seed", a.quiet);
  const mlid::MonteCarloSummary s = mlid::RunMonteCarlo(problem, options);
  std::cout << s.FullReport();
  if (root && !a.out.empty()) {
    mlid::WriteMonteCarloJson(a.out, s);
    std::cout << "wrote " << a.out << "\n";
  }
  if (s.num_failed > 0) {
    if (root) {
      std::cerr << "mlid: montecarlo: " << s.num_failed << " of " << s.num_seeds
                << " seeds did not converge (exit status 3; listed in the report"
                << (a.out.empty() ? "" : " and the JSON") << ")\n";
    }
    return 3;
  }
  return 0;
}

}  // namespace mlid_cli
