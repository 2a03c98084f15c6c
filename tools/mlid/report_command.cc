// SPDX-License-Identifier: Apache-2.0
#include "report_command.h"

#include <iostream>

#include "mlid/report.h"
#include "mlid/report/run_reports.h"
#include "mlid/result_json.h"
#include "mlid/version.h"

namespace mlid_cli {
namespace {

std::vector<std::string> Lines(const std::string& command) {
  return {"mlid " + std::string(MLID_VERSION_STRING) + ", " + mlid::UtcTimestamp(),
          "command: " + command};
}

void Written(const std::string& path, bool quiet) {
  if (!quiet) {
    std::cout << "report written to " << path << " (and " << mlid::report::MarkdownPath(path)
              << ")\n";
  }
}

}  // namespace

void CheckReportPath(const std::string& path) {
  mlid::CheckWritableOutput(path, "report");
  mlid::CheckWritableOutput(mlid::report::MarkdownPath(path), "report summary (Markdown)");
  mlid::report::RenderHtml(mlid::report::Document{});  // the dygraphs files are readable
}

void WriteEstimateReport(const std::string& path, const std::string& verb,
                         const mlid::EstimationSummary& summary, const mlid::CaseDefinition& c,
                         const std::string& command, const std::vector<std::string>& notes,
                         bool quiet) {
  mlid::report::RunInfo info;
  info.title = "mlid " + verb + ": " + (c.name.empty() ? c.path : c.name);
  info.lines = Lines(command);
  info.lines.push_back("case " + c.path + ", model " + c.model_path);
  info.input_names = c.estimation_model->signature().inputs;
  info.input_units = c.model.input_units;
  info.notes = notes;
  mlid::report::WriteReport(mlid::report::EstimationReport(summary, c.segments, info), path);
  Written(path, quiet);
}

void WriteSmoothReport(const std::string& path, const mlid::CaseDefinition& c,
                       const std::vector<mlid::ExtendedKalmanResult>& results,
                       const std::string& parameters_from, const std::string& command) {
  const mlid::ModelSignature& sig = c.estimation_model->signature();
  mlid::report::SmootherNames names;
  names.states = sig.states;
  names.outputs = sig.outputs;
  names.state_units = c.model.state_units;
  names.output_units = c.model.output_units;
  names.state_units.resize(sig.states.size());  // gust states: no unit
  names.output_units.resize(sig.outputs.size());
  mlid::report::RunInfo info;
  info.title = "mlid smooth: " + (c.name.empty() ? c.path : c.name);
  info.lines = Lines(command);
  info.lines.push_back("case " + c.path + ", parameters, F and R from " + parameters_from);
  mlid::report::WriteReport(mlid::report::SmootherReport(c.segments, results, names, info), path);
  Written(path, false);
}

void WriteAeroDbReport(const std::string& path, const mlid::AeroDatabaseSummary& summary,
                       const std::string& manifest_path, const std::string& command, bool quiet) {
  mlid::report::RunInfo info;
  info.title = "mlid aerodb: " + manifest_path;
  info.lines = Lines(command);
  mlid::report::WriteReport(mlid::report::AeroDatabaseReport(summary, info), path);
  Written(path, quiet);
}

}  // namespace mlid_cli
