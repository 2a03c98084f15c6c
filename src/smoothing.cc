// SPDX-License-Identifier: Apache-2.0
// The work of `mlid smooth`, from tools/mlid/main.cc's Smooth, as a library function so
// that the Python module runs the same code.
#include "mlid/smoothing.h"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include "mlid/error.h"
#include "mlid/filter_error.h"
#include "mlid/model_file.h"
#include "mlid/process_noise_layout.h"
#include "mlid/result_json.h"

namespace mlid {
namespace {

// The measurement-noise covariance of the steady-state filter a filter-error result
// describes, at each segment's linearisation: the diagonal of G Gᵀ = R − C P Cᵀ =
// (I − C K) R (K = P Cᵀ R⁻¹). R is estimated diagonal, so the measurement noise is taken
// uncorrelated; the full R − C P Cᵀ is in general not positive semi-definite.
std::vector<Eigen::MatrixXd> MeasurementNoiseOfResult(const CaseDefinition& c,
                                                      const ParameterSet& process_noise,
                                                      const Eigen::MatrixXd& innovation_covariance,
                                                      const std::string& result) {
  ParameterSet held, held_noise;
  for (Parameter p : c.parameters.parameters()) {
    p.free = false;
    held.Add(p);
  }
  for (Parameter p : process_noise.parameters()) {
    p.free = false;
    held_noise.Add(p);
  }
  // The filter holds x0; so does the smoother (P_0 = 0).
  std::vector<Segment> segments = c.segments;
  for (Segment& s : segments) s.initial_state_free.assign(s.initial_state_free.size(), false);
  FilterErrorProblem problem(*c.estimation_model, held, held_noise, segments,
                             c.filter_error_options);
  problem.set_innovation_covariance(innovation_covariance);
  FilterErrorEvaluation e;
  std::string message;
  if (!problem.Evaluate(Eigen::VectorXd(0), false, &e, &message)) {
    throw InputError(result + ": the steady-state filter of this result fails on " + c.path + ": " +
                     message);
  }
  const ModelSignature& sig = c.estimation_model->signature();
  std::vector<Eigen::MatrixXd> out;
  for (size_t s = 0; s < c.segments.size(); ++s) {
    const int ny = sig.num_outputs();
    const Eigen::MatrixXd full =
        (Eigen::MatrixXd::Identity(ny, ny) - e.output_matrices[s] * e.gains[s]) *
        innovation_covariance;
    Eigen::MatrixXd g = full.diagonal().asDiagonal();
    for (int i = 0; i < ny; ++i) {
      if (!(g(i, i) > 0.0)) {
        throw InputError(result + ": segment '" + c.segments[s].name +
                         "': the measurement-noise variance of output '" + sig.outputs[i] +
                         "', R - C P C^T, is " + std::to_string(g(i, i)) +
                         " (not positive): the filter's gain takes all of it");
      }
    }
    out.push_back(g);
  }
  return out;
}

std::string UnitOf(const Record& r, const std::string& channel) {
  return r.HasChannel(channel) ? r.channel(channel).si_unit : std::string();
}

}  // namespace

std::vector<SmoothedSegment> SmoothCase(CaseDefinition c, const std::string& result) {
  const ResultFile r = ReadResultFile(result);
  if (r.process_noise.empty()) {
    throw InputError(result + ": an \"" + (r.method ? ToString(*r.method) : "") +
                     "\" result has no process noise F; mlid smooth needs a filter-error "
                     "result (method = \"filter-error\" in the case file)");
  }
  for (const auto& p : r.parameters) {
    if (c.parameters.Find(p.first) < 0) {
      throw InputError(result + ": parameter '" + p.first + "' is not in the model " +
                       c.model_path);
    }
    c.parameters.SetValue(p.first, p.second);
  }
  const ModelSignature& sig = c.estimation_model->signature();
  const int nx = sig.num_states(), ny = sig.num_outputs();
  // F and R by name, checked against the model.
  ParameterSet f = c.process_noise;
  if (!ProcessNoiseLayout::IsLayout(f.size(), nx)) {
    // An output-error case file: F takes the case's names for the result's values.
    f = ParameterSet();
    const ProcessNoiseLayout diagonal = ProcessNoiseLayout::Diagonal(nx);
    for (int i = 0; i < nx; ++i) f.Add({diagonal.Name(i, i), 0.0, false, 0.0});
  }
  const ProcessNoiseLayout layout(f.size(), nx);
  std::vector<bool> seen(nx, false);
  for (const auto& [state, value] : r.process_noise) {
    const int i = IndexOf(sig.states, state);
    if (i < 0) {
      throw InputError(result + ": process noise of '" + state +
                       "', which is not a state of the model " + c.model_path);
    }
    if (!(value >= 0.0) || !std::isfinite(value)) {
      throw InputError(result + ": process noise of '" + state + "' is " + std::to_string(value) +
                       "; f_ii must be finite and >= 0");
    }
    f[layout.Index(i, i)].value = value;
    seen[i] = true;
  }
  for (const ResultFile::ProcessNoiseElement& e : r.process_noise_off_diagonal) {
    const int i = IndexOf(sig.states, e.row), j = IndexOf(sig.states, e.column);
    if (i < 0 || j < 0 || j >= i || !std::isfinite(e.value)) {
      throw InputError(result + ": process-noise element (" + e.row + ", " + e.column +
                       ") is not below the diagonal of F over the states of the model " +
                       c.model_path + ", or not finite");
    }
    if (!layout.full()) {
      throw InputError(result + ": the result has a full F (element (" + e.row + ", " + e.column +
                       ")); the case file " + c.path + " gives a diagonal one");
    }
    f[layout.Index(i, j)].value = e.value;
  }
  for (int i = 0; i < nx; ++i) {
    if (!seen[i]) throw InputError(result + ": no process noise for state '" + sig.states[i] + "'");
  }
  if (r.outputs != sig.outputs || r.noise_covariance.rows() != ny) {
    throw InputError(result +
                     ": its outputs and noise_covariance do not match the outputs of the model " +
                     c.model_path);
  }
  // An extended-filter result holds the measurement-noise R itself; a steady-state one
  // the innovation covariance.
  const bool measurement_r = r.filter && EstimatesMeasurementNoise(*r.filter);
  const std::vector<Eigen::MatrixXd> measurement_noise =
      measurement_r ? std::vector<Eigen::MatrixXd>(c.segments.size(), r.noise_covariance)
                    : MeasurementNoiseOfResult(c, f, r.noise_covariance, result);
  const Eigen::MatrixXd process_noise_input = ProcessNoiseMatrix(f.values(), nx);

  // The result's initial states by segment and state name; P_0 as the estimator had it.
  for (const ResultFile::InitialState& x0 : r.initial_states) {
    const int i = IndexOf(sig.states, x0.state);
    for (Segment& seg : c.segments) {
      if (seg.name == x0.segment && i >= 0) seg.initial_state[i] = x0.value;
    }
  }
  const Eigen::MatrixXd initial_covariance =
      r.initial_covariance.rows() == nx ? r.initial_covariance : Eigen::MatrixXd::Zero(nx, nx);
  ExtendedKalmanOptions options;
  options.integrator = c.filter_error_options.integrator;
  options.smooth = true;
  // Records in segment order (a split record gives several).
  std::vector<const Record*> records;
  for (const CaseRecord& cr : c.records) {
    for (const Record& rec : cr.records) records.push_back(&rec);
  }
  std::unique_ptr<ModelEvaluator> evaluator = c.estimation_model->NewEvaluator();
  const Eigen::VectorXd theta = c.parameters.values();
  std::vector<SmoothedSegment> out;
  for (size_t s = 0; s < c.segments.size(); ++s) {
    const Segment& seg = c.segments[s];
    const Record& source = *records[s];
    SmoothedSegment smoothed;
    smoothed.segment = seg.name;
    smoothed.filter = RunExtendedKalmanFilter(*c.estimation_model, seg, theta, process_noise_input,
                                              measurement_noise[s], seg.initial_state,
                                              initial_covariance, options);
    const ExtendedKalmanResult& k = smoothed.filter;
    if (!k.ok() || !k.smoothed) {
      out.push_back(std::move(smoothed));
      continue;
    }
    Record rec(seg.name);
    rec.set_time_s(seg.time_s);
    const int n = seg.num_samples();
    for (int i = 0; i < sig.num_inputs(); ++i) {
      Channel ch;
      ch.name = c.model.input_channels[i];
      ch.si_unit = UnitOf(source, ch.name);
      ch.values = seg.inputs.row(i).transpose();
      rec.AddChannel(ch);
    }
    Eigen::MatrixXd y(ny, n);
    for (int j = 0; j < n; ++j) {
      ModelPoint point;
      point.time_s = seg.time_s[j] - seg.time_s[0];
      const Eigen::VectorXd x = k.smoothed_states.col(j);
      const Eigen::VectorXd u = seg.inputs.col(j);
      point.state = x.data();
      point.input = u.data();
      point.parameters = theta.data();
      point.constants = seg.constants.size() ? seg.constants.data() : nullptr;
      Eigen::VectorXd yj(ny);
      if (!evaluator->Outputs(point, yj.data(), ModelJacobians())) {
        throw InputError("segment '" + seg.name + "': the output equations fail at the " +
                         "smoothed state at t = " + std::to_string(seg.time_s[j]) + " s");
      }
      y.col(j) = yj;
    }
    for (int i = 0; i < ny; ++i) {
      Channel ch;
      ch.name = c.model.output_channels[i];
      ch.si_unit = UnitOf(source, ch.name);
      ch.values = y.row(i).transpose();
      rec.AddChannel(ch);
    }
    for (int i = 0; i < nx; ++i) {
      // A state's unit is that of the output of the same name, when there is one.
      const int o = IndexOf(sig.outputs, sig.states[i]);
      const std::string unit = o >= 0 ? UnitOf(source, c.model.output_channels[o]) : "";
      Channel x, sigma;
      x.name = "state:" + sig.states[i];
      sigma.name = "state_sigma:" + sig.states[i];
      x.si_unit = sigma.si_unit = unit;
      x.values = k.smoothed_states.row(i).transpose();
      sigma.values.resize(n);
      for (int j = 0; j < n; ++j) {
        sigma.values[j] = std::sqrt(std::max(k.smoothed_covariances[j](i, i), 0.0));
      }
      rec.AddChannel(x);
      rec.AddChannel(sigma);
    }
    rec.SetMetadata("parameters_from", result);
    rec.SetMetadata("content",
                    "RTS-smoothed states x(k|N) (state:*), their standard deviations "
                    "(state_sigma:*), outputs h(x(k|N)) and the recorded inputs");
    smoothed.units = LabelRecordUnits(c.model, &rec);
    smoothed.record = std::move(rec);
    out.push_back(std::move(smoothed));
  }
  return out;
}

}  // namespace mlid
