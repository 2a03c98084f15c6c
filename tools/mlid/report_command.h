// SPDX-License-Identifier: Apache-2.0
// --report PATH.html of the CLI's commands (docs/report.md): the library's report builders
// (mlid/report/run_reports.h) fed from what each command has at hand.
#ifndef MLID_TOOLS_REPORT_COMMAND_H_
#define MLID_TOOLS_REPORT_COMMAND_H_

#include <string>
#include <vector>

#include "mlid/aerodb/aero_database.h"
#include "mlid/case_file.h"
#include "mlid/estimation.h"
#include "mlid/extended_kalman.h"

namespace mlid_cli {

/// Before a run: throws InputError when PATH or its Markdown twin cannot be written or the
/// dygraphs files the HTML embeds are missing, so that a long run does not end in an error.
void CheckReportPath(const std::string& path);

/// The report of `mlid estimate` / `mlid predict` (`command` is the command line; `notes`
/// go among the status lines). Prints "report written to ..." unless quiet.
void WriteEstimateReport(const std::string& path, const std::string& verb,
                         const mlid::EstimationSummary& summary, const mlid::CaseDefinition& c,
                         const std::string& command, const std::vector<std::string>& notes,
                         bool quiet);

/// The report of `mlid smooth`: results[s] is the filter and smoother run of c.segments[s].
void WriteSmoothReport(const std::string& path, const mlid::CaseDefinition& c,
                       const std::vector<mlid::ExtendedKalmanResult>& results,
                       const std::string& parameters_from, const std::string& command);

/// The report of `mlid aerodb`.
void WriteAeroDbReport(const std::string& path, const mlid::AeroDatabaseSummary& summary,
                       const std::string& manifest_path, const std::string& command, bool quiet);

}  // namespace mlid_cli

#endif  // MLID_TOOLS_REPORT_COMMAND_H_
