// SPDX-License-Identifier: Apache-2.0
#include "mlid/aerodb/aero_database.h"

#include <Eigen/Dense>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iomanip>
#include <limits>
#include <set>
#include <sstream>
#include <toml.hpp>

#include "io/input_file.h"
#include "io/toml_reader.h"
#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/filter_error.h"
#include "mlid/output_error.h"

namespace mlid {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string Number17(double x) {
  // The shortest of 15, 16, 17 significant digits that reads back to the same double.
  char buf[32];
  for (int digits = 15; digits <= 17; ++digits) {
    std::snprintf(buf, sizeof(buf), "%.*g", digits, x);
    if (std::strtod(buf, nullptr) == x) break;
  }
  std::string s = buf;
  return s;
}

std::string Short(double x) {
  std::ostringstream out;
  out << std::setprecision(6) << x;
  return out.str();
}

class ManifestReader : private internal::TomlReader {
 public:
  ManifestReader(const std::string& text, const std::string& source, const std::string& base)
      : TomlReader(text, source, base) {}

  AeroDatabaseManifest Read() const { return Read(root()); }

 private:
  AeroDatabaseManifest Read(const toml::value& root) const;
};

AeroDatabaseManifest ManifestReader::Read(const toml::value& root) const {
  AllowKeys(root, {"aerodb", "grid", "cells"}, "the manifest's top level");
  AeroDatabaseManifest m;
  m.path = source();
  const toml::value* a = Find(root, "aerodb");
  if (a == nullptr) Fail(root, "the manifest needs an [aerodb] table with mapping = \"...\"");
  AllowKeys(*a, {"name", "mapping", "jump_sigma_multiple", "threads", "use_corrected_sigma"},
            "[aerodb]");
  if (auto* v = Find(*a, "name")) m.name = String(*v, "aerodb.name");
  const toml::value* mapping = Find(*a, "mapping");
  if (mapping == nullptr)
    Fail(*a, "[aerodb] needs mapping = \"mapping.toml\" (docs/derivative-set.md)");
  try {
    m.mapping = aircraft::LoadDerivativeSetMapping(ResolvePath(*mapping, "aerodb.mapping"));
  } catch (const InputError& e) {
    Fail(*mapping, std::string("aerodb.mapping: ") + e.what());
  }
  if (!m.mapping.conventions) {
    Fail(*mapping, "aerodb.mapping: the mapping needs [conventions] for a database");
  }
  if (auto* v = Find(*a, "jump_sigma_multiple")) {
    m.options.jump_sigma_multiple = Number(*v, "aerodb.jump_sigma_multiple");
  }
  if (auto* v = Find(*a, "threads")) {
    m.options.num_threads = Integer(*v, "aerodb.threads");
    if (m.options.num_threads < 0 || m.options.num_threads > 4096) {
      Fail(*v, "aerodb.threads must lie in [0, 4096] (0 = all cores), got " +
                   std::to_string(m.options.num_threads));
    }
  }
  if (auto* v = Find(*a, "use_corrected_sigma")) {
    m.options.link.use_corrected_sigma = Bool(*v, "aerodb.use_corrected_sigma");
  }
  std::string message;
  if (!m.options.IsValid(&message)) Fail(*a, "[aerodb]: " + message);

  const toml::value* grid = Find(root, "grid");
  if (grid == nullptr || !grid->is_array() || grid->as_array().empty()) {
    Fail(root, "the manifest needs [[grid]] tables (variable, breakpoints)");
  }
  if (grid->as_array().size() > 3) {
    Fail(*grid,
         "at most 3 grid variables (JSBSim tables have at most three independent "
         "variables)");
  }
  std::set<std::string> seen;
  for (const toml::value& g : grid->as_array()) {
    AllowKeys(g, {"variable", "breakpoints"}, "[[grid]]");
    GridVariable gv;
    const toml::value* var = Find(g, "variable");
    if (var == nullptr) Fail(g, "[[grid]] needs variable = \"mach\" (or altitude_m, ...)");
    gv.name = String(*var, "grid.variable");
    const bool known = aircraft::IsStateVariableName(gv.name) ||
                       std::find(m.mapping.input_names.begin(), m.mapping.input_names.end(),
                                 gv.name) != m.mapping.input_names.end();
    if (!known) {
      Fail(*var, "grid variable '" + gv.name +
                     "' is neither a state variable (mach, altitude_m, tas_mps, qbar_pa, alpha, "
                     "beta, ...) nor an input of the mapping");
    }
    if (!seen.insert(gv.name).second) Fail(*var, "grid variable '" + gv.name + "' appears twice");
    const toml::value* b = Find(g, "breakpoints");
    if (b == nullptr || !b->is_array() || b->as_array().empty()) {
      Fail(g, "grid variable '" + gv.name + "' needs breakpoints = [...]");
    }
    for (const toml::value& x : b->as_array()) {
      gv.breakpoints.push_back(Number(x, "breakpoints of " + gv.name));
      const size_t n = gv.breakpoints.size();
      if (n > 1 && !(gv.breakpoints[n - 1] > gv.breakpoints[n - 2])) {
        Fail(x, "breakpoints of " + gv.name + " must increase strictly (" +
                    Short(gv.breakpoints[n - 2]) + " then " + Short(gv.breakpoints[n - 1]) + ")");
      }
    }
    for (const auto& c : m.mapping.condition) {
      if (c.first == gv.name) {
        Fail(*var, "grid variable '" + gv.name + "' is also in the mapping's [condition]");
      }
    }
    m.grid.push_back(gv);
  }
  m.case_files.assign(m.num_cells(), {});
  std::vector<bool> listed(m.num_cells(), false);
  if (const toml::value* cells = Find(root, "cells")) {
    if (!cells->is_array()) Fail(*cells, "cells must be [[cells]] tables");
    for (const toml::value& c : cells->as_array()) {
      AllowKeys(c, {"condition", "case", "cases"}, "[[cells]]");
      const toml::value* cond = Find(c, "condition");
      if (cond == nullptr || !cond->is_table()) {
        Fail(c, "[[cells]] needs condition = { " + m.grid[0].name + " = ..., ... }");
      }
      int flat = 0;
      for (const auto& kv : cond->as_table()) {
        bool ok = false;
        for (const GridVariable& g : m.grid) ok = ok || g.name == kv.first;
        if (!ok) Fail(kv.second, "cell condition names '" + kv.first + "', not a grid variable");
      }
      for (const GridVariable& g : m.grid) {
        const toml::value* x = Find(*cond, g.name);
        if (x == nullptr) Fail(*cond, "cell condition lacks grid variable '" + g.name + "'");
        const double value = Number(*x, "condition." + g.name);
        int index = -1;
        for (size_t i = 0; i < g.breakpoints.size(); ++i) {
          const double scale = std::max(1.0, std::abs(g.breakpoints[i]));
          if (std::abs(g.breakpoints[i] - value) <= 1e-12 * scale) index = static_cast<int>(i);
        }
        if (index < 0) {
          Fail(*x, "cell condition " + g.name + " = " + Short(value) +
                       " is not one of the grid's breakpoints");
        }
        flat = flat * static_cast<int>(g.breakpoints.size()) + index;
      }
      if (listed[flat]) Fail(c, "this cell's condition is listed twice");
      listed[flat] = true;
      const toml::value* one = Find(c, "case");
      const toml::value* many = Find(c, "cases");
      if (one != nullptr && many != nullptr) Fail(*many, "give case or cases, not both");
      if (one != nullptr) m.case_files[flat].push_back(ResolvePath(*one, "cells.case"));
      if (many != nullptr) {
        if (!many->is_array() || many->as_array().empty()) {
          Fail(*many, "cells.cases must be a non-empty array of case-file paths");
        }
        for (const toml::value& k : many->as_array()) {
          m.case_files[flat].push_back(ResolvePath(k, "cells.cases entry"));
        }
      }
    }
  }
  return m;
}

struct CellWork {
  AeroDatabaseCell cell;
  bool ok = false;
};

// One case's estimate of the mapped derivatives.
struct CaseEstimate {
  bool ok = false;
  std::string failure;
  int iterations = 0;
  Eigen::VectorXd values, sigmas;
  Eigen::MatrixXd correlation;
};

// Estimates one case file; never throws.
CaseEstimate EstimateCase(const AeroDatabaseManifest& m, const std::string& path,
                          const std::vector<std::string>& names) {
  const int n = static_cast<int>(names.size());
  CaseEstimate e;
  e.values = Eigen::VectorXd::Constant(n, kNaN);
  e.sigmas = Eigen::VectorXd::Constant(n, kNaN);
  e.correlation = Eigen::MatrixXd::Constant(n, n, kNaN);
  try {
    CaseDefinition c = LoadCaseFile(path);
    const bool fe = c.method == EstimationMethod::kFilterError;
    c.options.optimizer.callback = nullptr;
    c.filter_error_options.callback = nullptr;
    const EstimationSummary s =
        fe ? EstimateFilterError(*c.estimation_model, c.parameters, c.process_noise, c.segments,
                                 c.filter_error_options)
           : EstimateOutputError(*c.estimation_model, c.parameters, c.segments, c.options);
    e.iterations = s.iterations;
    if (!s.converged() && m.options.link.require_converged) {
      e.failure = path + ": estimation did not converge: " + ToString(s.termination) + " (" +
                  s.message + ")";
      return e;
    }
    const aircraft::DerivativeSet set =
        aircraft::DerivativeSetFromEstimates(s.parameters, m.mapping, path, m.options.link);
    std::vector<int> free_index(n, -1);
    for (int i = 0; i < n; ++i) {
      const aircraft::AeroTerm* t = set.FindTerm(names[i]);
      e.values(i) = t->value.at(0);
      e.sigmas(i) = t->sigma.at(0);
      const std::string& parameter = m.mapping.terms[i].parameter;
      for (size_t j = 0; j < s.free_labels.size(); ++j) {
        if (s.free_labels[j] == parameter) free_index[i] = static_cast<int>(j);
      }
    }
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        if (free_index[i] >= 0 && free_index[j] >= 0 && s.correlation.rows() > 0) {
          const double sign =
              (m.mapping.terms[i].scale < 0) != (m.mapping.terms[j].scale < 0) ? -1 : 1;
          e.correlation(i, j) = sign * s.correlation(free_index[i], free_index[j]);
        }
      }
    }
    e.ok = true;
  } catch (const std::exception& ex) {
    e.failure = ex.what();
  }
  return e;
}

// Estimates a cell from its case files: one estimate as it is, several combined by their
// information, θ = (Σ P_i⁻¹)⁻¹ Σ P_i⁻¹ θ_i with P_i = diag(σ_i) ρ_i diag(σ_i). Never throws.
CellWork EstimateCell(const AeroDatabaseManifest& m, int flat,
                      const std::vector<std::string>& names) {
  CellWork w;
  w.cell.condition = m.CellCondition(flat);
  w.cell.case_files = m.case_files[flat];
  const int n = static_cast<int>(names.size());
  w.cell.values.assign(n, kNaN);
  w.cell.sigmas.assign(n, kNaN);
  w.cell.correlation = Eigen::MatrixXd::Constant(n, n, kNaN);
  w.cell.status = CellStatus::kFilled;
  if (w.cell.case_files.empty()) {
    w.cell.failure = "no case file";
    return w;
  }
  std::vector<CaseEstimate> ok;
  std::string failures;
  for (const std::string& path : w.cell.case_files) {
    CaseEstimate e = EstimateCase(m, path, names);
    w.cell.iterations += e.iterations;
    if (e.ok) {
      ok.push_back(std::move(e));
    } else {
      failures += (failures.empty() ? "" : "; ") + e.failure;
    }
  }
  if (ok.empty()) {
    w.cell.failure = failures;
    return w;
  }
  if (ok.size() == 1) {
    const CaseEstimate& e = ok[0];
    for (int i = 0; i < n; ++i) {
      w.cell.values[i] = e.values(i);
      w.cell.sigmas[i] = e.sigmas(i);
    }
    w.cell.correlation = e.correlation;
  } else {
    Eigen::MatrixXd information = Eigen::MatrixXd::Zero(n, n);
    Eigen::VectorXd weighted = Eigen::VectorXd::Zero(n);
    for (size_t k = 0; k < ok.size(); ++k) {
      const CaseEstimate& e = ok[k];
      if (!(e.sigmas.array() > 0.0).all() || !e.correlation.allFinite()) {
        w.cell.failure = "case " + w.cell.case_files[k] +
                         ": a mapped derivative has no σ or correlation (fixed, at a bound or "
                         "unidentifiable), so the cell's estimates cannot be combined";
        return w;
      }
      const Eigen::MatrixXd covariance =
          e.sigmas.asDiagonal() * e.correlation * e.sigmas.asDiagonal();
      Eigen::LDLT<Eigen::MatrixXd> ldlt(covariance);
      if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().array() > 0.0).all()) {
        w.cell.failure = "the covariance of the estimates of " + w.cell.case_files[k] +
                         " is not positive definite; the cell's estimates cannot be combined";
        return w;
      }
      const Eigen::MatrixXd inverse = ldlt.solve(Eigen::MatrixXd::Identity(n, n));
      information += inverse;
      weighted += inverse * e.values;
    }
    Eigen::LDLT<Eigen::MatrixXd> ldlt(information);
    if (ldlt.info() != Eigen::Success) {
      w.cell.failure = "the combined information matrix of the cell is singular";
      return w;
    }
    const Eigen::VectorXd theta = ldlt.solve(weighted);
    const Eigen::MatrixXd covariance = ldlt.solve(Eigen::MatrixXd::Identity(n, n));
    for (int i = 0; i < n; ++i) {
      w.cell.values[i] = theta(i);
      w.cell.sigmas[i] = std::sqrt(covariance(i, i));
    }
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        w.cell.correlation(i, j) = covariance(i, j) / (w.cell.sigmas[i] * w.cell.sigmas[j]);
      }
    }
  }
  // Cases that failed beside ones that did not are reported, not hidden.
  if (!failures.empty()) w.cell.failure = "partly estimated; " + failures;
  w.cell.status = CellStatus::kEstimated;
  w.ok = true;
  return w;
}

bool FaceNeighbours(const std::vector<int>& a, const std::vector<int>& b) {
  int d = 0;
  for (size_t k = 0; k < a.size(); ++k) d += std::abs(a[k] - b[k]);
  return d == 1;
}

}  // namespace

bool AeroDatabaseOptions::IsValid(std::string* error) const {
  if (num_threads < 0) {
    if (error)
      *error = "num_threads must be >= 0 (0 = all cores), got " + std::to_string(num_threads);
    return false;
  }
  if (!(jump_sigma_multiple > 0.0) || !std::isfinite(jump_sigma_multiple)) {
    if (error)
      *error = "jump_sigma_multiple must be positive and finite, got " + Short(jump_sigma_multiple);
    return false;
  }
  return true;
}

int AeroDatabaseManifest::num_cells() const {
  int n = 1;
  for (const GridVariable& g : grid) n *= static_cast<int>(g.breakpoints.size());
  return n;
}

std::vector<double> AeroDatabaseManifest::CellCondition(int cell) const {
  std::vector<double> out(grid.size());
  for (int k = static_cast<int>(grid.size()) - 1; k >= 0; --k) {
    const int nk = static_cast<int>(grid[k].breakpoints.size());
    out[k] = grid[k].breakpoints[cell % nk];
    cell /= nk;
  }
  return out;
}

AeroDatabaseManifest ParseAeroDatabaseManifest(const std::string& text,
                                               const std::string& source_name,
                                               const std::string& base_directory) {
  return ManifestReader(text, source_name, base_directory).Read();
}

AeroDatabaseManifest LoadAeroDatabaseManifest(const std::string& path) {
  internal::RequireRegularFile(path, "aero-database manifest");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path + ": cannot open the aero-database manifest");
  std::ostringstream s;
  s << in.rdbuf();
  return ParseAeroDatabaseManifest(s.str(), path, internal::DirectoryOf(path));
}

const char* ToString(CellStatus status) {
  return status == CellStatus::kEstimated ? "estimated" : "filled";
}

namespace {

// A cell's estimation as RunBatch carries it between ranks: every number bit for bit.
std::string SerialiseCell(const CellWork& w) {
  BatchWriter out;
  const AeroDatabaseCell& c = w.cell;
  out.Int(w.ok ? 1 : 0);
  out.Doubles(c.condition);
  out.Int(static_cast<std::int64_t>(c.case_files.size()));
  for (const std::string& f : c.case_files) out.String(f);
  out.Int(c.status == CellStatus::kEstimated ? 0 : 1);
  out.String(c.failure);
  out.Int(c.iterations);
  out.Doubles(c.values);
  out.Doubles(c.sigmas);
  out.Int(c.correlation.rows());
  out.Doubles(
      std::vector<double>(c.correlation.data(), c.correlation.data() + c.correlation.size()));
  return out.Take();
}

CellWork DeserialiseCell(const std::string& bytes) {
  BatchReader in(bytes);
  CellWork w;
  AeroDatabaseCell& c = w.cell;
  w.ok = in.Int() != 0;
  c.condition = in.Doubles();
  c.case_files.resize(static_cast<size_t>(in.Int()));
  for (std::string& f : c.case_files) f = in.String();
  c.status = in.Int() == 0 ? CellStatus::kEstimated : CellStatus::kFilled;
  c.failure = in.String();
  c.iterations = static_cast<int>(in.Int());
  c.values = in.Doubles();
  c.sigmas = in.Doubles();
  const Eigen::Index n = in.Int();
  const std::vector<double> correlation = in.Doubles();
  c.correlation = Eigen::Map<const Eigen::MatrixXd>(correlation.data(), n, n);
  return w;
}

// 1-2. The estimations, spread over threads and MPI ranks by RunBatch; every rank gets
// every cell back, in cell order.
std::vector<CellWork> EstimateCells(const AeroDatabaseManifest& m,
                                    const std::vector<std::string>& derivatives,
                                    AeroDatabaseSummary* out) {
  const int num_cells = m.num_cells();
  BatchOptions batch;
  batch.num_threads = m.options.num_threads;
  batch.progress = m.options.progress;
  const BatchSummary done = RunBatch(
      num_cells, [&](int i) { return SerialiseCell(EstimateCell(m, i, derivatives)); }, batch);
  out->num_threads = done.num_threads;
  out->num_ranks = done.num_ranks;
  std::vector<CellWork> work;
  work.reserve(num_cells);
  for (const std::string& bytes : done.results) work.push_back(DeserialiseCell(bytes));
  return work;
}

// Where the cells lie on the grid: the breakpoint index of each cell along each variable
// (the last variable runs fastest) and each variable's breakpoint range.
struct GridLayout {
  std::vector<std::vector<int>> index;
  std::vector<double> range;
};

GridLayout LayOut(const AeroDatabaseManifest& m) {
  const int num_cells = m.num_cells();
  const int dims = static_cast<int>(m.grid.size());
  GridLayout g;
  g.index.assign(num_cells, std::vector<int>(dims));
  for (int c = 0; c < num_cells; ++c) {
    int rest = c;
    for (int k = dims - 1; k >= 0; --k) {
      const int nk = static_cast<int>(m.grid[k].breakpoints.size());
      g.index[c][k] = rest % nk;
      rest /= nk;
    }
  }
  g.range.assign(dims, 1.0);
  for (int k = 0; k < dims; ++k) {
    const std::vector<double>& b = m.grid[k].breakpoints;
    if (b.size() > 1) g.range[k] = b.back() - b.front();
  }
  return g;
}

// The estimated cells nearest to cell c (grid steps, city-block), all at the same distance.
std::vector<int> NearestEstimated(const std::vector<CellWork>& work, const GridLayout& g, int c) {
  const int num_cells = static_cast<int>(work.size());
  const int dims = static_cast<int>(g.range.size());
  int best = std::numeric_limits<int>::max();
  for (int o = 0; o < num_cells; ++o) {
    if (!work[o].ok) continue;
    int d = 0;
    for (int k = 0; k < dims; ++k) d += std::abs(g.index[o][k] - g.index[c][k]);
    best = std::min(best, d);
  }
  std::vector<int> near;
  for (int o = 0; o < num_cells; ++o) {
    if (!work[o].ok) continue;
    int d = 0;
    for (int k = 0; k < dims; ++k) d += std::abs(g.index[o][k] - g.index[c][k]);
    if (d == best) near.push_back(o);
  }
  return near;
}

// 3. Cell c, which has no estimate of its own, filled from its nearest estimated
// neighbours by a σ-weighted fit (a slope along each variable on which they lie on both
// sides, else their weighted mean); the flag that says so goes to `flags`.
void FillCell(const AeroDatabaseManifest& m, const GridLayout& g, int c,
              std::vector<CellWork>& work, std::vector<AeroDatabaseFlag>* flags) {
  const int dims = static_cast<int>(g.range.size());
  const std::vector<int> near = NearestEstimated(work, g, c);
  std::vector<int> slopes;
  for (int k = 0; k < dims; ++k) {
    bool below = false, above = false;
    for (int o : near) {
      below = below || g.index[o][k] < g.index[c][k];
      above = above || g.index[o][k] > g.index[c][k];
    }
    if (below && above) slopes.push_back(k);
  }
  AeroDatabaseCell& cell = work[c].cell;
  const int nd = static_cast<int>(cell.values.size());
  for (int i = 0; i < nd; ++i) {
    bool all_sigma = true;
    for (int o : near) all_sigma = all_sigma && work[o].cell.sigmas[i] > 0.0;
    std::vector<int> use_slopes = slopes;
    for (int attempt = 0; attempt < 2; ++attempt) {
      const int p = 1 + static_cast<int>(use_slopes.size());
      Eigen::MatrixXd normal = Eigen::MatrixXd::Zero(p, p);
      Eigen::VectorXd rhs = Eigen::VectorXd::Zero(p);
      for (int o : near) {
        Eigen::VectorXd a(p);
        a(0) = 1.0;
        for (size_t s = 0; s < use_slopes.size(); ++s) {
          const int k = use_slopes[s];
          a(1 + s) = (m.grid[k].breakpoints[g.index[o][k]] - m.grid[k].breakpoints[g.index[c][k]]) /
                     g.range[k];
        }
        const double sigma = work[o].cell.sigmas[i];
        const double weight = all_sigma ? 1.0 / (sigma * sigma) : 1.0;
        normal += weight * a * a.transpose();
        rhs += weight * a * work[o].cell.values[i];
      }
      Eigen::FullPivLU<Eigen::MatrixXd> lu(normal);
      if (lu.rank() < p) {
        use_slopes.clear();  // fall back to the weighted mean
        continue;
      }
      const Eigen::VectorXd coef = lu.solve(rhs);
      const Eigen::MatrixXd inverse = lu.inverse();
      cell.values[i] = coef(0);
      cell.sigmas[i] = all_sigma ? std::sqrt(std::max(0.0, inverse(0, 0))) : 0.0;
      break;
    }
  }
  cell.status = CellStatus::kFilled;
  std::string from;
  for (int o : near) {
    from += (from.empty() ? "" : ", ") + std::to_string(o);
  }
  AeroDatabaseFlag f;
  f.kind = AeroDatabaseFlag::Kind::kFilled;
  f.cell = c;
  std::string where;
  for (int k = 0; k < dims; ++k) {
    where += (k ? ", " : "") + m.grid[k].name + " = " + Short(cell.condition[k]);
  }
  f.message = "cell " + std::to_string(c) + " (" + where + ") filled from cell(s) " + from +
              " by a σ-weighted fit: " + cell.failure;
  flags->push_back(f);
}

// 4. Jumps between estimated face neighbours beyond k √(σ₁² + σ₂²).
void FlagJumps(const AeroDatabaseManifest& m, const GridLayout& g,
               const std::vector<CellWork>& work, AeroDatabaseSummary* out) {
  const int num_cells = static_cast<int>(work.size());
  const int nd = static_cast<int>(out->derivatives.size());
  const double k = m.options.jump_sigma_multiple;
  for (int i = 0; i < nd; ++i) {
    for (int a = 0; a < num_cells; ++a) {
      for (int b = a + 1; b < num_cells; ++b) {
        if (!work[a].ok || !work[b].ok || !FaceNeighbours(g.index[a], g.index[b])) continue;
        const AeroDatabaseCell& ca = work[a].cell;
        const AeroDatabaseCell& cb = work[b].cell;
        const double diff = cb.values[i] - ca.values[i];
        const double bound = k * std::hypot(ca.sigmas[i], cb.sigmas[i]);
        if (std::abs(diff) > bound) {
          AeroDatabaseFlag f;
          f.kind = AeroDatabaseFlag::Kind::kJump;
          f.derivative = out->derivatives[i];
          f.cell = a;
          f.other_cell = b;
          f.difference = diff;
          f.bound = bound;
          f.message = out->derivatives[i] + " jumps by " + Short(diff) + " from cell " +
                      std::to_string(a) + " to cell " + std::to_string(b) + " (bound " + Short(k) +
                      " √(σ₁² + σ₂²) = " + Short(bound) + ")";
          out->flags.push_back(f);
        }
      }
    }
  }
}

// The database as a derivative set of tables over the grid.
aircraft::DerivativeSet AssembleSet(const AeroDatabaseManifest& m,
                                    const std::vector<CellWork>& work) {
  const int num_cells = static_cast<int>(work.size());
  aircraft::DerivativeSet set;
  set.name = m.name.empty() ? m.mapping.name : m.name;
  set.conventions = *m.mapping.conventions;
  set.condition = m.mapping.condition;
  set.mass = m.mapping.mass;
  set.input_names = m.mapping.input_names;
  set.provenance = "mlid aerodb " + m.path;
  std::vector<std::string> variables;
  std::vector<std::vector<double>> breakpoints;
  for (const GridVariable& g : m.grid) {
    variables.push_back(g.name);
    breakpoints.push_back(g.breakpoints);
  }
  for (size_t i = 0; i < m.mapping.terms.size(); ++i) {
    const aircraft::ParameterMapping& p = m.mapping.terms[i];
    std::vector<double> values(num_cells), sigmas(num_cells);
    for (int c = 0; c < num_cells; ++c) {
      values[c] = work[c].cell.values[i];
      sigmas[c] = work[c].cell.sigmas[i];
    }
    aircraft::AeroTerm t;
    t.derivative = p.derivative;
    t.regressor = p.regressor;
    t.value = GriddedTable(variables, breakpoints, values, p.derivative);
    t.sigma = GriddedTable(variables, breakpoints, sigmas, p.derivative + " sigma");
    aircraft::CoefficientBuildup* b = nullptr;
    for (aircraft::CoefficientBuildup& x : set.coefficients) {
      if (x.coefficient == p.coefficient) b = &x;
    }
    if (b == nullptr) {
      set.coefficients.push_back(aircraft::CoefficientBuildup{p.coefficient, {}});
      b = &set.coefficients.back();
    }
    b->terms.push_back(std::move(t));
  }
  std::sort(set.coefficients.begin(), set.coefficients.end(),
            [](const aircraft::CoefficientBuildup& a, const aircraft::CoefficientBuildup& b) {
              return static_cast<int>(a.coefficient) < static_cast<int>(b.coefficient);
            });
  return set;
}

}  // namespace

AeroDatabaseSummary BuildAeroDatabase(const AeroDatabaseManifest& m) {
  const auto start = std::chrono::steady_clock::now();
  std::string message;
  if (!m.options.IsValid(&message)) throw InputError(m.path + ": options: " + message);
  if (m.grid.empty()) throw InputError(m.path + ": no grid variables");
  if (!m.mapping.conventions) throw InputError(m.path + ": the mapping has no conventions");
  const int num_cells = m.num_cells();
  if (static_cast<int>(m.case_files.size()) != num_cells) {
    throw InputError(m.path + ": " + std::to_string(m.case_files.size()) + " case entries for " +
                     std::to_string(num_cells) + " cells");
  }
  AeroDatabaseSummary out;
  out.grid = m.grid;
  for (const aircraft::ParameterMapping& p : m.mapping.terms)
    out.derivatives.push_back(p.derivative);

  std::vector<CellWork> work = EstimateCells(m, out.derivatives, &out);
  int estimated = 0;
  for (const CellWork& w : work) estimated += w.ok ? 1 : 0;
  if (estimated == 0) {
    std::string why;
    for (int i = 0; i < num_cells && i < 3; ++i)
      why += "\n  cell " + std::to_string(i) + ": " + work[i].cell.failure;
    throw InputError(m.path +
                     ": no cell could be estimated, so there is nothing to build the "
                     "database from:" +
                     why);
  }
  const GridLayout layout = LayOut(m);
  for (int c = 0; c < num_cells; ++c) {
    if (!work[c].ok) FillCell(m, layout, c, work, &out.flags);
  }
  FlagJumps(m, layout, work, &out);
  out.set = AssembleSet(m, work);
  if (!out.set.IsValid(&message)) throw InputError(m.path + ": " + message);
  for (CellWork& w : work) out.cells.push_back(std::move(w.cell));
  out.wall_time_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return out;
}

std::string AeroDatabaseSummary::BriefReport() const {
  int estimated = 0, filled = 0, jumps = 0;
  for (const AeroDatabaseCell& c : cells)
    (c.status == CellStatus::kEstimated ? estimated : filled)++;
  for (const AeroDatabaseFlag& f : flags) jumps += f.kind == AeroDatabaseFlag::Kind::kJump ? 1 : 0;
  std::ostringstream o;
  o << "aero database '" << set.name << "': " << cells.size() << " cells (" << estimated
    << " estimated, " << filled << " filled), " << derivatives.size() << " derivatives, " << jumps
    << " jump flag(s); " << num_threads << " thread(s)"
    << (num_ranks > 1 ? " × " + std::to_string(num_ranks) + " MPI ranks" : std::string()) << ", "
    << std::setprecision(3) << wall_time_s << " s";
  return o.str();
}

std::string AeroDatabaseSummary::FullReport() const {
  std::ostringstream o;
  o << BriefReport() << "\n\ncell";
  for (const GridVariable& g : grid) o << "  " << g.name;
  o << "  status  iterations\n";
  for (size_t c = 0; c < cells.size(); ++c) {
    o << c;
    for (double x : cells[c].condition) o << "  " << Short(x);
    o << "  " << ToString(cells[c].status) << "  " << cells[c].iterations;
    if (!cells[c].failure.empty()) o << "  (" << cells[c].failure << ")";
    o << "\n";
  }
  if (!flags.empty()) {
    o << "\nflags:\n";
    for (const AeroDatabaseFlag& f : flags) o << "  " << f.message << "\n";
  }
  return o.str();
}

std::string AeroDatabaseCsv(const AeroDatabaseSummary& s) {
  std::ostringstream o;
  auto field = [](const std::string& x) {
    if (x.find_first_of(",\"\n") == std::string::npos) return x;
    std::string q = "\"";
    for (char ch : x) q += ch == '"' ? std::string("\"\"") : std::string(1, ch == '\n' ? ' ' : ch);
    return q + "\"";
  };
  auto number = [](double x) { return std::isfinite(x) ? Number17(x) : std::string(); };
  for (const GridVariable& g : s.grid) o << field(g.name) << ",";
  o << "status,iterations";
  const size_t n = s.derivatives.size();
  for (const std::string& d : s.derivatives) o << "," << field(d) << "," << field(d + " sigma");
  for (size_t i = 0; i < n; ++i) {
    for (size_t j = i + 1; j < n; ++j)
      o << "," << field("corr " + s.derivatives[i] + "/" + s.derivatives[j]);
  }
  o << ",failure\n";
  for (const AeroDatabaseCell& c : s.cells) {
    for (double x : c.condition) o << Number17(x) << ",";
    o << ToString(c.status) << "," << c.iterations;
    for (size_t i = 0; i < n; ++i) o << "," << number(c.values[i]) << "," << number(c.sigmas[i]);
    for (size_t i = 0; i < n; ++i) {
      for (size_t j = i + 1; j < n; ++j) o << "," << number(c.correlation(i, j));
    }
    o << "," << field(c.failure) << "\n";
  }
  return o.str();
}

void WriteAeroDatabaseCsv(const std::string& path, const AeroDatabaseSummary& summary) {
  std::ofstream out(path, std::ios::binary);
  if (!out) throw InputError(path + ": cannot write the aero-database CSV");
  out << AeroDatabaseCsv(summary);
  if (!out) throw InputError(path + ": writing the aero-database CSV failed");
}

}  // namespace mlid
