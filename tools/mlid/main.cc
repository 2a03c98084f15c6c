// SPDX-License-Identifier: Apache-2.0
// The mlid command-line tool: parses arguments, calls the library, prints its reports.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "mlid/aerodb/aero_database.h"
#include "mlid/aerodb/daveml.h"
#include "mlid/aerodb/jsbsim.h"
#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/aircraft/flight_case.h"
#include "mlid/batch.h"
#include "mlid/case_file.h"
#include "mlid/equation_error.h"
#include "mlid/error.h"
#include "mlid/extended_kalman.h"
#include "mlid/filter_error.h"
#include "mlid/gap.h"
#include "mlid/io/hash.h"
#include "mlid/io/record_writer.h"
#include "mlid/output_error.h"
#include "mlid/reconstruction.h"
#include "mlid/result_json.h"
#include "mlid/result_mat.h"
#include "mlid/simulation.h"
#include "mlid/simulation_case.h"
#include "mlid/smoothing.h"
#include "mlid/units.h"
#include "mlid/version.h"
#include "montecarlo_command.h"
#include "report_command.h"

namespace {

// Exit codes (docs/cli.md).
// A stream buffer that drops what it is given (-q).
class NullBuffer final : public std::streambuf {
 protected:
  int overflow(int c) override { return traits_type::not_eof(c); }
};

constexpr int kExitOk = 0;
constexpr int kExitInputError = 1;
constexpr int kExitNotConverged = 3;
constexpr int kExitWarnings = 4;

// 3 when the estimate did not converge, 4 when it converged with warnings (a held
// bound, coloured residuals, a regenerated time axis, ...), said on stderr too.
int EstimateStatus(const mlid::EstimationSummary& s) {
  if (!s.converged()) {
    std::cerr << "mlid: estimation did not converge: " << mlid::ToString(s.termination) << " ("
              << s.message << ")\n";
    return kExitNotConverged;
  }
  if (!s.warnings.empty()) {
    std::cerr << "mlid: converged, with " << s.warnings.size()
              << " warning(s) in the summary (exit status 4)\n";
    return kExitWarnings;
  }
  return kExitOk;
}

std::string CommandLine(int argc, char** argv) {
  std::string out;
  for (int i = 0; i < argc; ++i) out += (i ? " " : "") + std::string(argv[i]);
  return out;
}

void PrintResult(const mlid::EstimationSummary& s) {
  std::cout << "\n" << s.BriefReport() << "\n\n" << s.EstimateTable();
  std::string full = s.FullReport();
  // FullReport repeats the log and the table; print only what follows them (the noise
  // covariance, whose label says how it was obtained, the fit and the correlations).
  const std::string table = s.EstimateTable();
  const size_t r = full.find(table);
  if (r != std::string::npos) std::cout << full.substr(r + table.size());
}

// Runs the estimator the case names (its header, iteration log, equation-error start and
// summary printed unless quiet): the one estimate path of `estimate` and `reconstruct`.
mlid::EstimationSummary RunCase(mlid::CaseDefinition& c, bool quiet,
                                std::optional<mlid::EquationErrorSummary>* equation_error) {
  bool first = true;  // outlives the run, which the callbacks below print
  if (!quiet) {
    std::cout << "mlid " << MLID_VERSION_STRING << ": " << (c.name.empty() ? c.path : c.name)
              << "\nmodel " << c.model_path << " (" << c.estimation_model->num_states()
              << " states, " << c.estimation_model->num_parameters() << " parameters, Jacobians by "
              << mlid::ToString(c.estimation_model->jacobian_method()) << "), " << c.segments.size()
              << " segment(s)\n\n";
    auto print = [&first](const mlid::IterationRecord& r) {
      std::cout << mlid::FormatIteration(r, first) << std::flush;
      first = false;
      return true;
    };
    c.options.optimizer.callback = print;
    c.filter_error_options.callback = print;
    c.filter_error_options.extended.optimizer.callback = print;
  }
  // `[options] start = "equation-error"`: the regression's estimate is the start.
  if (c.start == mlid::StartMethod::kEquationError) {
    *equation_error = mlid::StartFromEquationError(*c.estimation_model, c.parameters, c.segments,
                                                   c.equation_error_options);
    if (!quiet) {
      std::cout << "start values from the equation-error regression ([options] start):\n"
                << (*equation_error)->BriefReport() << "\n";
    }
    if (!(*equation_error)->ok) {
      std::cerr << "mlid: warning: the equation-error start formed no estimate ("
                << (*equation_error)->message << "); starting from the given values\n";
    }
    c.parameters = (*equation_error)->parameters;
  }
  const bool filter_error = c.method == mlid::EstimationMethod::kFilterError;
  mlid::EstimationSummary s =
      filter_error
          ? mlid::EstimateFilterError(*c.estimation_model, c.parameters, c.process_noise,
                                      c.segments, c.filter_error_options)
          : mlid::EstimateOutputError(*c.estimation_model, c.parameters, c.segments, c.options);
  // The callbacks print into `first`, which ends here.
  c.options.optimizer.callback = nullptr;
  c.filter_error_options.callback = nullptr;
  c.filter_error_options.extended.optimizer.callback = nullptr;
  mlid::LabelUnits(c.model, &s);
  if (!quiet) PrintResult(s);
  return s;
}

void WriteResult(const std::string& out, const mlid::EstimationSummary& s,
                 const mlid::CaseDefinition& c, const std::string& command,
                 const std::optional<mlid::EquationErrorSummary>& equation_error, bool quiet) {
  mlid::Provenance provenance = mlid::CaseProvenance(c, command);
  provenance.start_method = mlid::ToString(c.start);
  provenance.equation_error = equation_error;
  if (c.method == mlid::EstimationMethod::kFilterError) {
    mlid::WriteResultJson(out, s, c.filter_error_options, c.estimation_model->signature().states,
                          provenance, c.process_noise.size());
  } else {
    mlid::WriteResultJson(out, s, c.options, provenance);
  }
  if (!quiet) std::cout << "\nresult written to " << out << "\n";
}

int Estimate(const std::string& case_path, const std::string& out, const std::string& histories,
             const std::string& mat, const std::string& report, bool quiet,
             const std::string& command) {
  mlid::CaseDefinition c = mlid::LoadCaseFile(case_path);
  // Before the run, so that a typo in a folder does not lose its result.
  if (!out.empty()) mlid::CheckWritableOutput(out, "result file");
  if (!histories.empty()) mlid::CheckWritableOutput(histories, "time histories");
  if (!mat.empty()) mlid::CheckWritableOutput(mat, ".mat result");
  if (!report.empty()) mlid_cli::CheckReportPath(report);
  std::optional<mlid::EquationErrorSummary> equation_error;
  const mlid::EstimationSummary s = RunCase(c, quiet, &equation_error);
  if (!out.empty()) WriteResult(out, s, c, command, equation_error, quiet);
  if (!histories.empty()) {
    mlid::WriteTimeHistoriesCsv(histories, s, c.segments);
    if (!quiet) std::cout << "time histories written to " << histories << "\n";
  }
  if (!mat.empty()) {
    mlid::WriteResultMat(mat, s, c.segments);
    if (!quiet) std::cout << ".mat result written to " << mat << "\n";
  }
  if (!report.empty()) mlid_cli::WriteEstimateReport(report, "estimate", s, c, command, {}, quiet);
  return EstimateStatus(s);
}

// The channels of a record in the units its file gave them (deg stays deg), SI where the
// file gave none or one WriteCsvRecord does not know.
std::map<std::string, std::string> SourceUnits(const mlid::Record& r) {
  std::map<std::string, std::string> units;
  for (const mlid::Channel& ch : r.channels()) {
    mlid::UnitConversion conversion;
    if (ch.source_unit.empty() || ch.si_unit.empty() ||
        !mlid::LookupUnit(ch.source_unit, &conversion) || conversion.si_unit != ch.si_unit) {
      continue;
    }
    units[ch.name] = ch.source_unit;
  }
  return units;
}

// mlid reconstruct: output error on a flight-path reconstruction case, the sensor-error
// report, and the records with the estimated errors removed (reconstruction.h).
int Reconstruct(const std::string& case_path, const std::string& out, const std::string& record,
                bool quiet, const std::string& command) {
  mlid::CaseDefinition c = mlid::LoadCaseFile(case_path);
  if (c.method != mlid::EstimationMethod::kOutputError) {
    throw mlid::InputError("reconstruct " + case_path +
                           ": the reconstruction runs output error (its time delays need it); "
                           "the case asks for method = \"" +
                           mlid::ToString(c.method) + "\"");
  }
  if (!out.empty()) mlid::CheckWritableOutput(out, "result file");
  const auto target = [&](size_t s) {
    return c.segments.size() == 1 ? record : record + "_" + std::to_string(s + 1) + ".csv";
  };
  if (!record.empty()) {
    for (size_t s = 0; s < c.segments.size(); ++s)
      mlid::CheckWritableOutput(target(s), "corrected record");
  }
  std::optional<mlid::EquationErrorSummary> equation_error;
  const mlid::EstimationSummary s = RunCase(c, quiet, &equation_error);
  const std::vector<mlid::SensorError> errors = mlid::SensorErrors(s, c);
  if (!quiet) std::cout << "\n" << mlid::SensorErrorReport(errors);
  if (!out.empty()) WriteResult(out, s, c, command, equation_error, quiet);
  const int status = EstimateStatus(s);
  if (!record.empty()) {
    if (!s.converged()) {
      std::cerr << "mlid: the estimate did not converge; no corrected record written\n";
      return status;
    }
    for (size_t k = 0; k < c.segments.size(); ++k) {
      mlid::Record r = mlid::CorrectRecord(s, c, static_cast<int>(k));
      r.SetMetadata("generated_by", std::string("mlid ") + MLID_VERSION_STRING + " reconstruct");
      r.SetMetadata("command", command);
      mlid::WriteCsvRecord(r, target(k), SourceUnits(r));
      if (!quiet) {
        std::cout << "corrected record written to " << target(k) << ": " << r.num_samples()
                  << " samples\n";
      }
    }
  }
  return status;
}

void ApplyResult(const std::string& result, mlid::CaseDefinition* c) {
  for (const auto& p : mlid::ReadResultParameters(result)) {
    if (c->parameters.Find(p.first) < 0) {
      throw mlid::InputError(result + ": parameter '" + p.first + "' is not in the model " +
                             c->model_path);
    }
    c->parameters.SetValue(p.first, p.second);
  }
}

// The result's initial states of the segments it shares by name with the case (the
// estimated x0 where it was free), so that simulate starts where the estimate did.
void ApplyInitialStates(const std::string& result, mlid::CaseDefinition* c) {
  const mlid::ResultFile r = mlid::ReadResultFile(result);
  const std::vector<std::string>& states = c->model.model->signature().states;
  for (mlid::Segment& seg : c->segments) {
    bool found = false;
    for (const mlid::ResultFile::InitialState& x : r.initial_states) {
      if (x.segment != seg.name) continue;
      const auto at = std::find(states.begin(), states.end(), x.state);
      if (at == states.end() || at - states.begin() >= seg.initial_state.size()) continue;
      seg.initial_state[at - states.begin()] = x.value;
      found = true;
    }
    if (!found) {
      std::cout << "segment '" << seg.name << "': " << result
                << " has no initial state for it; the case file's is used\n";
    }
  }
}

int Predict(const std::string& case_path, const std::string& result, const std::string& out,
            const std::string& histories, const std::string& report, const std::string& command) {
  mlid::CaseDefinition c = mlid::LoadCaseFile(case_path);
  if (!report.empty()) mlid_cli::CheckReportPath(report);
  if (!out.empty()) mlid::CheckWritableOutput(out, "result file");
  if (!histories.empty()) mlid::CheckWritableOutput(histories, "time histories");
  if (!result.empty()) ApplyResult(result, &c);
  mlid::EstimationSummary s =
      mlid::PredictOutputError(*c.estimation_model, c.parameters, c.segments, c.options);
  mlid::LabelUnits(c.model, &s);
  // The per-segment figures in units of the identification's noise: its R, when the
  // result records one (this run's own R would make RMS/sigma 1 by construction).
  std::string noise_note;
  if (!result.empty()) {
    const mlid::ResultFile r = mlid::ReadResultFile(result);
    if (r.noise_covariance.size() == 0) {
      noise_note = result + " records no noise_covariance: sigma is this run's own";
    } else if (mlid::ReferSegmentFitToNoise(r.outputs, r.noise_covariance, &s) <
               static_cast<int>(s.output_names.size())) {
      noise_note = result + " lacks some of the outputs: theirs is this run's own sigma";
    }
    if (r.method == mlid::EstimationKind::kFilterError && r.noise_covariance.size() > 0) {
      const bool innovation = r.filter.value_or(mlid::FilterErrorOptions::Filter::kSteadyState) ==
                              mlid::FilterErrorOptions::Filter::kSteadyState;
      noise_note += std::string(noise_note.empty() ? "" : "; ") + result +
                    " is a filter-error result" +
                    (innovation ? " whose R is the innovation covariance" : "") +
                    ": this simulation's residuals also hold the response to the turbulence "
                    "its filter followed, so rms/sigma exceeds 1 wherever the record is rough";
    }
  }
  std::cout << "mlid " << MLID_VERSION_STRING << ": prediction of "
            << (c.name.empty() ? c.path : c.name) << " with parameters from "
            << (result.empty() ? c.model_path : result) << "\n";
  PrintResult(s);
  std::cout << s.SegmentFitTable();
  if (!noise_note.empty()) std::cout << "note: " << noise_note << "\n";
  if (!out.empty()) mlid::WriteResultJson(out, s, c.options, mlid::CaseProvenance(c, command));
  if (!histories.empty()) mlid::WriteTimeHistoriesCsv(histories, s, c.segments);
  if (!report.empty()) {
    const std::vector<std::string> notes =
        noise_note.empty() ? std::vector<std::string>{} : std::vector<std::string>{noise_note};
    mlid_cli::WriteEstimateReport(report, "predict", s, c, command, notes, false);
  }
  return EstimateStatus(s);
}

// mlid smooth: the library's SmoothCase (smoothing.h), one CSV record per segment.
int Smooth(const std::string& case_path, const std::string& result, const std::string& out,
           const std::string& report, const std::string& command) {
  mlid::CaseDefinition c = mlid::LoadCaseFile(case_path);
  if (result.empty()) {
    throw mlid::InputError("smooth " + case_path +
                           ": --parameters RESULT.json (a filter-error result) is required");
  }
  if (out.empty()) throw mlid::InputError("smooth " + case_path + ": --out FILE.csv is required");
  if (!report.empty()) mlid_cli::CheckReportPath(report);
  std::vector<mlid::SmoothedSegment> smoothed = mlid::SmoothCase(c, result);
  int status = kExitOk;
  std::vector<mlid::ExtendedKalmanResult> runs;  // for the report
  for (size_t s = 0; s < smoothed.size(); ++s) {
    mlid::SmoothedSegment& seg = smoothed[s];
    const mlid::ExtendedKalmanResult& k = seg.filter;
    std::cout << "segment '" << seg.segment << "': " << k.BriefReport() << "\n";
    if (!report.empty()) runs.push_back(k);
    if (!k.ok() || !k.smoothed) {
      std::cerr << "mlid: smoothing segment '" << seg.segment
                << "' failed: " << mlid::ToString(k.status) << " (" << k.message << ")\n";
      status = kExitNotConverged;
      continue;
    }
    const std::string target =
        smoothed.size() == 1 ? out : out + "_" + std::to_string(s + 1) + ".csv";
    seg.record.SetMetadata("generated_by", std::string("mlid ") + MLID_VERSION_STRING + " smooth");
    seg.record.SetMetadata("command", command);
    mlid::WriteCsvRecord(seg.record, target, seg.units);
    std::cout << "wrote " << target << ": " << seg.record.num_samples() << " samples\n";
  }
  if (!report.empty()) mlid_cli::WriteSmoothReport(report, c, runs, result, command);
  return status;
}

bool IsSimulationFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw mlid::InputError("cannot open '" + path + "'");
  std::string line;
  while (std::getline(in, line)) {
    const size_t start = line.find_first_not_of(" \t");
    if (start != std::string::npos && line.compare(start, 12, "[simulation]") == 0) return true;
  }
  return false;
}

int Simulate(const std::string& path, const std::string& out, const std::string& result,
             long long seed, bool states) {
  if (mlid::aircraft::IsFlightCaseFile(path)) {
    // A flight of the 6-DOF aircraft model ([aircraft] table).
    if (!result.empty()) {
      throw mlid::InputError("simulate " + path +
                             ": --parameters is for text models; a flight file takes its "
                             "aerodynamics from [aircraft] aero (a derivative set: mlid estimate "
                             "results load through derivative_set_io)");
    }
    mlid::aircraft::FlightCase f = mlid::aircraft::LoadFlightCase(path);
    if (seed >= 0) f.noise_seed = static_cast<std::uint64_t>(seed);
    f.write_states = f.write_states || states;
    const std::string target = out.empty() ? f.output_path : out;
    if (target.empty())
      throw mlid::InputError(path + ": no output file (simulation.output or --out)");
    mlid::aircraft::FlightCaseResult r = mlid::aircraft::SimulateFlightCase(f);
    r.record.SetMetadata("generated_by",
                         std::string("mlid ") + MLID_VERSION_STRING + " simulate " + path);
    mlid::WriteCsvRecord(r.record, target);
    std::cout << r.trim.BriefReport() << "\nwrote " << target << ": " << r.record.num_samples()
              << " samples, " << r.record.channels().size() << " channels\n";
    return kExitOk;
  }
  if (IsSimulationFile(path)) {
    mlid::SimulationCase sc = mlid::LoadSimulationCase(path);
    if (seed >= 0) sc.noise.seed = static_cast<std::uint64_t>(seed);
    if (!result.empty()) {
      // The result's values replace the file's (model values with its overrides) by name.
      mlid::ParameterSet ps = sc.model.parameters;
      ps.set_values(sc.parameters);
      for (const auto& p : mlid::ReadResultParameters(result)) ps.SetValue(p.first, p.second);
      sc.parameters = ps.values();
    }
    const std::string target = out.empty() ? sc.output_path : out;
    if (target.empty())
      throw mlid::InputError(path + ": no output file (simulation.output or --out)");
    mlid::Record r = mlid::SimulateRecord(*sc.model.model, sc.parameters, sc.segment,
                                          sc.model.input_channels, sc.model.output_channels,
                                          sc.integrator, sc.noise, states || sc.write_states);
    r.SetMetadata("generated_by", std::string("mlid ") + MLID_VERSION_STRING + " simulate " + path);
    r.SetMetadata("noise_seed", std::to_string(sc.noise.seed));
    const mlid::ModelSignature& sig = sc.model.model->signature();
    for (int j = 0; j < sig.num_parameters(); ++j) {
      std::ostringstream v;
      v.precision(17);
      v << sc.parameters[j];
      r.SetMetadata("true " + sig.parameters[j], v.str());
    }
    const std::map<std::string, std::string> units = mlid::LabelRecordUnits(sc.model, &r);
    mlid::WriteCsvRecord(r, target, units);
    std::cout << "wrote " << target << ": " << r.num_samples() << " samples, "
              << r.channels().size() << " channels\n";
    return kExitOk;
  }
  // A case file: simulate every segment on its recorded inputs.
  mlid::CaseDefinition c = mlid::LoadCaseFile(path);
  if (!result.empty()) {
    ApplyResult(result, &c);
    ApplyInitialStates(result, &c);
  }
  if (out.empty())
    throw mlid::InputError("simulate " + path + ": --out PREFIX is required for a case file");
  mlid::MeasurementNoise noise;
  if (seed >= 0) noise.seed = static_cast<std::uint64_t>(seed);
  for (size_t s = 0; s < c.segments.size(); ++s) {
    const std::string target =
        c.segments.size() == 1 ? out : out + "_" + std::to_string(s + 1) + ".csv";
    // With gusts the parameters and initial states are those of the augmented model
    // (its gust states stay at 0 without process noise).
    const mlid::Model& model = c.gusts.empty() ? *c.model.model : *c.estimation_model;
    mlid::Record r =
        mlid::SimulateRecord(model, c.parameters.values(), c.segments[s], c.model.input_channels,
                             c.model.output_channels, c.options.integrator, noise, states);
    const std::map<std::string, std::string> units = mlid::LabelRecordUnits(c.model, &r);
    mlid::WriteCsvRecord(r, target, units);
    std::cout << "wrote " << target << ": " << r.num_samples() << " samples\n";
  }
  return kExitOk;
}

int AeroDb(const std::string& manifest_path, const std::string& jsbsim, const std::string& daveml,
           const std::string& csv, int threads, const std::string& report, bool quiet,
           const std::string& command) {
  mlid::AeroDatabaseManifest m = mlid::LoadAeroDatabaseManifest(manifest_path);
  if (threads < 0) throw mlid::InputError("aerodb: --threads must be >= 0 (0 = all cores)");
  if (threads > 0) m.options.num_threads = threads;
  // Under mpirun every rank estimates its share of the cells; rank 0 reports and writes.
  const bool root = mlid_cli::SilenceOtherRanks();
  m.options.progress = mlid_cli::BatchProgressPrinter("cell", quiet);
  if (!jsbsim.empty() && !m.mapping.mass) {
    throw mlid::InputError(manifest_path +
                           ": --jsbsim needs the aircraft's mass and inertia: "
                           "add a [mass] table to the mapping " +
                           m.mapping.source);
  }
  if (!report.empty()) mlid_cli::CheckReportPath(report);
  const mlid::AeroDatabaseSummary s = mlid::BuildAeroDatabase(m);
  if (!quiet) std::cout << s.FullReport() << "\n";
  if (!report.empty()) mlid_cli::WriteAeroDbReport(report, s, manifest_path, command, quiet);
  // A cell without numbers (failed and not fillable) makes no exportable table.
  for (size_t c = 0; c < s.cells.size(); ++c) {
    for (size_t d = 0; d < s.cells[c].values.size(); ++d) {
      if (!std::isfinite(s.cells[c].values[d]) || !std::isfinite(s.cells[c].sigmas[d])) {
        std::cerr << "mlid: aerodb " << manifest_path << ": cell " << c << " has no value of '"
                  << s.derivatives[d] << "' (" << s.cells[c].failure
                  << ") and could not be filled; nothing exported\n";
        return kExitNotConverged;
      }
    }
  }
  if (!root) return kExitOk;
  if (!jsbsim.empty()) {
    mlid::WriteJsbsim(s.set, jsbsim);
    if (!quiet) std::cout << "wrote " << jsbsim << " (JSBSim aerodynamics)\n";
  }
  if (!daveml.empty()) {
    mlid::WriteDaveMl(s.set, daveml);
    if (!quiet) std::cout << "wrote " << daveml << " (DAVE-ML 2.0)\n";
  }
  if (!csv.empty()) {
    mlid::WriteAeroDatabaseCsv(csv, s);
    if (!quiet) std::cout << "wrote " << csv << " (cells, sigmas, correlations)\n";
  }
  return kExitOk;
}

// mlid gap: the sim-to-real gap diagnosis of a gap file (docs/gap.md).
int Gap(const std::string& gap_path, const std::string& out, const std::string& report,
        const std::string& corrected, int threads, const std::string& command, bool quiet) {
  mlid::GapFile file = mlid::LoadGapFile(gap_path);
  if (threads >= 0) file.options.threads = threads;
  if (!out.empty()) {
    std::ofstream probe(out, std::ios::app);
    if (!probe) throw mlid::InputError("gap: cannot write '" + out + "'");
  }
  if (!report.empty()) mlid_cli::CheckReportPath(report);
  const mlid::GapSummary s = mlid::DiagnoseGap(file.simulator, file.roles, file.options);
  // Under mpirun every rank ran the diagnosis (its candidate fits spread over them);
  // rank 0 prints and writes.
  if (!mlid::IsBatchRoot()) return s.derivative_fit_converged ? kExitOk : kExitNotConverged;
  if (!quiet) std::cout << s.FullReport();
  if (!out.empty()) {
    std::ofstream json(out, std::ios::binary | std::ios::trunc);
    json << mlid::GapJson(s);
    if (!json) throw mlid::InputError("gap: cannot write '" + out + "'");
    if (!quiet) std::cout << "wrote " << out << "\n";
  }
  if (!report.empty()) {
    mlid::WriteGapReport(s, report,
                         {command, "mlid " MLID_VERSION_STRING, "gap file " + gap_path,
                          "simulator case " + file.simulator.path});
    if (!quiet) std::cout << "wrote " << report << " and its Markdown twin\n";
  }
  if (!corrected.empty()) {
    for (const std::string& path : mlid::WriteCorrectedSimulator(s, corrected)) {
      if (!quiet) std::cout << "wrote " << path << "\n";
    }
  }
  if (!s.derivative_fit_converged) {
    std::cerr << "mlid: gap " << gap_path
              << ": the derivative fit on the identify records did not converge (exit status "
                 "3); the figures are written\n";
    return kExitNotConverged;
  }
  return kExitOk;
}

// mlid export: one derivative set (a derivative-set file, an estimate result, or the
// aerodynamics, mass, engine and surface limits of a flight file) to JSBSim / DAVE-ML.
int Export(const std::string& input, const std::string& mapping_path, const std::string& jsbsim,
           const std::string& daveml, const std::string& release, bool quiet) {
  if (jsbsim.empty() && daveml.empty()) {
    throw mlid::InputError("export " + input + ": nothing to write (--jsbsim and/or --daveml)");
  }
  mlid::JsbsimWriteOptions options;
  if (!mlid::ParseJsbsimRelease(release, &options.release)) {
    throw mlid::InputError("export: --release must be alpha, beta or production, not '" + release +
                           "'");
  }
  std::optional<mlid::aircraft::DerivativeSetMapping> mapping;
  if (!mapping_path.empty()) mapping = mlid::aircraft::LoadDerivativeSetMapping(mapping_path);
  mlid::aircraft::DerivativeSet set;
  const bool is_json = input.size() > 5 && input.compare(input.size() - 5, 5, ".json") == 0;
  if (is_json) {
    std::vector<std::string> warnings;
    set = mlid::aircraft::LoadEstimateResult(input, mapping ? &*mapping : nullptr, {}, &warnings);
    for (const std::string& w : warnings) std::cerr << "mlid: warning: " << w << "\n";
  } else if (mlid::aircraft::IsFlightCaseFile(input)) {
    const mlid::aircraft::FlightCase f = mlid::aircraft::LoadFlightCase(input);
    if (f.aero_source != mlid::aircraft::AeroSource::kDerivativeSet) {
      throw mlid::InputError("export " + input + ": its aerodynamics (" + f.aero_path +
                             ") are not a derivative set; only a derivative set is exported");
    }
    set = mlid::aircraft::LoadDerivativeSetFile(f.aero_path);
    options.mass = f.model_options.mass;
    if (f.model_options.engine.max_thrust_n > 0.0) options.engine = f.model_options.engine;
    for (const auto& [name, channel] : f.control) {
      if (std::isfinite(channel.position_min) && std::isfinite(channel.position_max) &&
          channel.position_min < 0.0 && channel.position_max > 0.0) {
        options.surfaces.push_back({name, channel.position_min, channel.position_max, 1.0});
      }
    }
  } else {
    set = mlid::aircraft::LoadDerivativeSetFile(input);
  }
  if (!jsbsim.empty()) {
    mlid::WriteJsbsim(set, jsbsim, options);
    if (!quiet) {
      std::cout << "wrote " << jsbsim << " (JSBSim aircraft, release "
                << mlid::ToString(options.release) << ")\n";
      for (const auto& f : mlid::JsbsimEngineFiles(set, options)) {
        std::cout << "wrote " << f.first << " beside it (JSBSim engine)\n";
      }
    }
  }
  if (!daveml.empty()) {
    mlid::WriteDaveMl(set, daveml);
    if (!quiet) std::cout << "wrote " << daveml << " (DAVE-ML 2.0)\n";
  }
  return kExitOk;
}

// What the command line fills, for whichever subcommand it names.
struct Arguments {
  std::string case_path, out, histories, result, sim_path, mat, report, record_out;
  std::string manifest, jsbsim_out, daveml_out, csv_out, export_input, mapping_path;
  std::string release = "beta", gap_path, corrected;
  bool quiet = false, states = false;
  long long seed = -1;
  int threads = 0, gap_threads = -1;
  mlid_cli::MonteCarloArguments montecarlo;
};

const char* const kReportHelp = "write an HTML report and its Markdown summary (docs/report.md)";

// One subcommand: its name, the function adding it and its options to the parser, and the
// one running it. Only the subcommand named on the command line is built (start-up is a
// measured part of every run, docs/performance.md); `mlid --help` builds them all.
struct Subcommand {
  const char* name;
  void (*add)(CLI::App& app, Arguments* a);
  int (*run)(const Arguments& a, const std::string& command);
};

const Subcommand kSubcommands[] = {
    {"estimate",
     [](CLI::App& app, Arguments* a) {
       CLI::App* c = app.add_subcommand("estimate", "estimate parameters (output or filter error)");
       c->add_option("case", a->case_path, "case file (TOML, docs/case-file.md)")->required();
       c->add_option("--out,-o", a->out, "write the result as JSON");
       c->add_option("--time-histories", a->histories, "write measured and model outputs as CSV");
       c->add_option("--mat", a->mat, "write the result and time histories as a MATLAB .mat file");
       c->add_option("--report", a->report, kReportHelp);
       c->add_flag("--quiet,-q", a->quiet, "print nothing but errors");
     },
     [](const Arguments& a, const std::string& command) {
       return Estimate(a.case_path, a.out, a.histories, a.mat, a.report, a.quiet, command);
     }},
    {"predict",
     [](CLI::App& app, Arguments* a) {
       CLI::App* c = app.add_subcommand("predict", "check a model on records not used to find it");
       c->add_option("case", a->case_path, "case file naming the held-out records")->required();
       c->add_option("--parameters,-p", a->result, "result JSON whose parameter values to use");
       c->add_option("--out,-o", a->out, "write the prediction result as JSON");
       c->add_option("--time-histories", a->histories, "write measured and model outputs as CSV");
       c->add_option("--report", a->report, kReportHelp);
       c->add_flag("--quiet,-q", a->quiet, "print nothing but errors");
     },
     [](const Arguments& a, const std::string& command) {
       return Predict(a.case_path, a.result, a.out, a.histories, a.report, command);
     }},
    {"simulate",
     [](CLI::App& app, Arguments* a) {
       CLI::App* c = app.add_subcommand("simulate", "simulate a model and write a record");
       c->add_option("file", a->sim_path,
                     "flight file ([aircraft]), simulation file ([simulation]) or case file")
           ->required();
       c->add_option("--out,-o", a->out, "record to write (CSV)");
       c->add_option("--parameters,-p", a->result, "result JSON whose parameter values to use");
       c->add_option("--seed", a->seed, "noise seed (overrides the file's)");
       c->add_flag("--states", a->states, "also write the states");
       c->add_flag("--quiet,-q", a->quiet, "print nothing but errors");
     },
     [](const Arguments& a, const std::string&) {
       return Simulate(a.sim_path, a.out, a.result, a.seed, a.states);
     }},
    {"smooth",
     [](CLI::App& app, Arguments* a) {
       CLI::App* c = app.add_subcommand(
           "smooth",
           "reconstruct the states with the EKF and RTS smoother of a filter-error result");
       c->add_option("case", a->case_path, "case file naming the records")->required();
       c->add_option("--parameters,-p", a->result, "filter-error result JSON (θ, F, R)")
           ->required();
       c->add_option("--out,-o", a->out, "record to write (CSV; _N.csv per segment when several)")
           ->required();
       c->add_option("--report", a->report, kReportHelp);
       c->add_flag("--quiet,-q", a->quiet, "print nothing but errors");
     },
     [](const Arguments& a, const std::string& command) {
       return Smooth(a.case_path, a.result, a.out, a.report, command);
     }},
    {"reconstruct",
     [](CLI::App& app, Arguments* a) {
       CLI::App* c = app.add_subcommand(
           "reconstruct",
           "data-compatibility check: estimate the sensor errors of a flight-path "
           "reconstruction case and write the corrected record");
       c->add_option("case", a->case_path,
                     "case file with the kinematic model (docs/reconstruction.md)")
           ->required();
       c->add_option("--out,-o", a->out, "write the result as JSON");
       c->add_option("--record", a->record_out,
                     "write the corrected record (CSV; _N.csv per segment when several)");
       c->add_flag("--quiet,-q", a->quiet, "print nothing but errors");
     },
     [](const Arguments& a, const std::string& command) {
       return Reconstruct(a.case_path, a.out, a.record_out, a.quiet, command);
     }},
    {"aerodb",
     [](CLI::App& app, Arguments* a) {
       CLI::App* c = app.add_subcommand(
           "aerodb", "estimate every flight condition of a manifest and build the aero database");
       c->add_option("manifest", a->manifest,
                     "aero-database manifest (TOML, docs/aero-database.md)")
           ->required();
       c->add_option("--jsbsim", a->jsbsim_out, "write JSBSim aerodynamics (fdm_config XML)");
       c->add_option("--daveml", a->daveml_out, "write a DAVE-ML 2.0 file");
       c->add_option("--csv", a->csv_out, "write the cells as CSV (values, sigmas, correlations)");
       c->add_option("--threads", a->threads,
                     "worker threads (0 = all cores; same output for any)");
       c->add_option("--report", a->report, kReportHelp);
       c->add_flag("--quiet,-q", a->quiet, "print nothing but errors");
     },
     [](const Arguments& a, const std::string& command) {
       return AeroDb(a.manifest, a.jsbsim_out, a.daveml_out, a.csv_out, a.threads, a.report,
                     a.quiet, command);
     }},
    {"export",
     [](CLI::App& app, Arguments* a) {
       CLI::App* c = app.add_subcommand(
           "export",
           "write one derivative set (file, result JSON or flight file) as JSBSim/DAVE-ML");
       c->add_option("input", a->export_input,
                     "derivative-set TOML, estimate result JSON, or flight file ([aircraft])")
           ->required();
       c->add_option("--jsbsim", a->jsbsim_out, "write a JSBSim aircraft (fdm_config XML)");
       c->add_option("--daveml", a->daveml_out, "write a DAVE-ML 2.0 file");
       c->add_option("--mapping", a->mapping_path,
                     "parameter-to-derivative mapping for a result JSON without one");
       c->add_option("--release", a->release,
                     "JSBSim release status: alpha, beta (default) or production");
       c->add_flag("--quiet,-q", a->quiet, "print nothing but errors");
     },
     [](const Arguments& a, const std::string&) {
       return Export(a.export_input, a.mapping_path, a.jsbsim_out, a.daveml_out, a.release,
                     a.quiet);
     }},
    {"montecarlo",
     [](CLI::App& app, Arguments* a) { mlid_cli::AddMonteCarloCommand(app, &a->montecarlo); },
     [](const Arguments& a, const std::string&) {
       return mlid_cli::RunMonteCarloCommand(a.montecarlo);
     }},
    {"gap",
     [](CLI::App& app, Arguments* a) {
       CLI::App* c = app.add_subcommand(
           "gap",
           "sim-to-real gap: locate it and test candidate effects by likelihood (docs/gap.md)");
       c->add_option("gap", a->gap_path, "gap file (TOML, docs/gap.md)")->required();
       c->add_option("--out,-o", a->out, "write gap.json");
       c->add_option("--report", a->report, kReportHelp);
       c->add_option("--corrected", a->corrected,
                     "write the corrected simulator into this directory: derivative_set.toml "
                     "and fixes.toml (docs/gap.md)");
       c->add_option("--threads", a->gap_threads,
                     "threads per process for the candidate fits (0 = all cores; overrides the "
                     "gap file's; same result for any)")
           ->check(CLI::Range(0, 1024));
       c->add_flag("--quiet,-q", a->quiet, "print nothing but errors");
     },
     [](const Arguments& a, const std::string& command) {
       return Gap(a.gap_path, a.out, a.report, a.corrected, a.gap_threads, command, a.quiet);
     }},
};

// Levenshtein distance of two short names.
size_t EditDistance(const std::string& a, const std::string& b) {
  std::vector<size_t> row(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    size_t diagonal = row[0];
    row[0] = i;
    for (size_t j = 1; j <= b.size(); ++j) {
      const size_t substitute = diagonal + (a[i - 1] == b[j - 1] ? 0 : 1);
      diagonal = row[j];
      row[j] = std::min({substitute, row[j] + 1, row[j - 1] + 1});
    }
  }
  return row[b.size()];
}

// "mlid: error: unknown subcommand 'x' (did you mean 'y'? the subcommands are ...)".
int UnknownSubcommand(const std::string& name) {
  std::string names, nearest;
  size_t best = name.size() >= 4 ? 3 : 2;  // closer than this to be suggested
  for (const Subcommand& s : kSubcommands) {
    names += (names.empty() ? "" : ", ") + std::string(s.name);
    const size_t d = EditDistance(name, s.name);
    if (d < best) best = d, nearest = s.name;
  }
  std::cerr << "mlid: error: unknown subcommand '" << name << "' ("
            << (nearest.empty() ? "" : "did you mean '" + nearest + "'? ") << "the subcommands are "
            << names << "; mlid --help)\n";
  return kExitInputError;
}

}  // namespace

int main(int argc, char** argv) {
  // `mlid help [SUBCOMMAND]` is `mlid [SUBCOMMAND] --help`.
  std::vector<char*> args(argv, argv + argc);
  char help_flag[] = "--help";
  if (argc > 1 && std::string(argv[1]) == "help") {
    args.erase(args.begin() + 1);
    args.insert(args.begin() + (args.size() > 1 ? 2 : 1), help_flag);
  }
  const int n = static_cast<int>(args.size());
  // The subcommand argv[1] names, if any; an unknown name fails here.
  const Subcommand* named = nullptr;
  if (n > 1 && args[1][0] != '-') {
    for (const Subcommand& s : kSubcommands) {
      if (std::string(args[1]) == s.name) named = &s;
    }
    if (!named) return UnknownSubcommand(args[1]);
  }
  CLI::App app{"mlid: maximum-likelihood identification of aircraft from flight-test records"};
  app.require_subcommand(1);
  app.set_version_flag("--version", std::string("mlid ") + MLID_VERSION_STRING);
  Arguments a;
  const bool version_only = n == 2 && std::string(args[1]) == "--version";
  for (const Subcommand& s : kSubcommands) {
    if (named ? &s == named : !version_only) s.add(app, &a);
  }
  app.footer(
      "Exit status: 0 done (an estimate converged, nothing to warn of); 1 bad input (a file, "
      "an option or the command line, named in the message); 2 internal error; 3 the estimate "
      "did not converge or converged falsely (the result is still written); 4 the estimate "
      "converged with warnings the summary lists (a held bound, coloured residuals, a "
      "regenerated time axis, ...).");
  try {
    app.parse(n, args.data());
  } catch (const CLI::ParseError& e) {
    // --help and --version exit 0; every malformed command line exits 1, like any
    // other input error (CLI11's own codes are not part of mlid's interface).
    return app.exit(e) == 0 ? kExitOk : kExitInputError;
  }
  for (const Subcommand& s : kSubcommands) {
    if (!named && app.get_subcommand(s.name)->parsed()) named = &s;  // after `--` and the like
  }
  if (!named) return kExitOk;
  // -q: what the subcommands print goes nowhere; errors still go to stderr.
  static NullBuffer discard;  // outlives main: std::cout is flushed after it returns
  if (a.quiet) std::cout.rdbuf(&discard);
  try {
    return named->run(a, CommandLine(argc, argv));
  } catch (const mlid::InputError& e) {
    std::cerr << "mlid: error: " << e.what() << "\n";
    return kExitInputError;
  } catch (const std::exception& e) {
    std::cerr << "mlid: internal error: " << e.what() << "\n";
    return 2;
  }
}
