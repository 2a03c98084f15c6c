// SPDX-License-Identifier: Apache-2.0
// `mlid montecarlo` and the progress lines of the batch commands (tools/mlid/main.cc).
#ifndef MLID_TOOLS_MLID_MONTECARLO_COMMAND_H_
#define MLID_TOOLS_MLID_MONTECARLO_COMMAND_H_

#include <CLI/CLI.hpp>
#include <cstdint>
#include <functional>
#include <string>

#include "mlid/batch.h"

namespace mlid_cli {

struct MonteCarloArguments {
  std::string case_path, parameters, out;
  int seeds = 0;
  std::uint64_t first_seed = 1;
  int threads = 0;
  double noise_time_constant_s = 0.0;
  double coverage_sigma_multiple = 2.0;
  bool quiet = false;
};

/// Adds the `montecarlo` subcommand, whose options fill `args`.
CLI::App* AddMonteCarloCommand(CLI::App& app, MonteCarloArguments* args);
/// Runs it; returns the exit status (0, or 3 when a seed did not converge).
int RunMonteCarloCommand(const MonteCarloArguments& args);

/// The progress callback of a batch command: on rank 0 and unless quiet, one line per
/// finished item on stderr, rewritten in place ("\r") on a terminal and one plain line
/// each when stderr is not one. Empty when quiet or not rank 0.
std::function<void(const mlid::BatchProgress&)> BatchProgressPrinter(const std::string& what,
                                                                     bool quiet);

/// Sends std::cout nowhere on the ranks other than 0 (they compute, rank 0 reports), and
/// returns whether this process is rank 0.
bool SilenceOtherRanks();

}  // namespace mlid_cli

#endif  // MLID_TOOLS_MLID_MONTECARLO_COMMAND_H_
