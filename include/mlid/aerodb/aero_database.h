// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AERODB_AERO_DATABASE_H_
#define MLID_AERODB_AERO_DATABASE_H_

#include <Eigen/Core>
#include <functional>
#include <string>
#include <vector>

#include "mlid/aircraft/derivative_set.h"
#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/batch.h"

namespace mlid {

/// Options of BuildAeroDatabase (`mlid aerodb`, docs/aero-database.md).
struct AeroDatabaseOptions {
  /// Worker threads for the per-cell estimations, per MPI rank when the process was started
  /// by mpirun (batch.h: the cells are split over the ranks); 0 =
  /// std::thread::hardware_concurrency(). The result does not depend on it, nor on the
  /// number of ranks (each cell is estimated alone, on one thread).
  int num_threads = 0;
  /// Called on rank 0 once per finished cell estimation (batch.h); empty: silent.
  std::function<void(const BatchProgress&)> progress;
  /// k of the jump test: neighbouring estimates θ₁, θ₂ of a derivative are flagged when
  /// |θ₁ − θ₂| > k √(σ₁² + σ₂²). > 0; 3 gives a false-alarm rate of 0.27 % per pair for
  /// Gaussian errors.
  double jump_sigma_multiple = 3.0;
  /// How estimates become derivatives (σ choice, refusing non-converged runs).
  aircraft::EstimateLinkOptions link;

  /// False, with a message naming the field, for a negative thread count or k ≤ 0.
  bool IsValid(std::string* error) const;
};

/// One independent variable of the flight-condition grid.
struct GridVariable {
  /// A DerivativeSet variable name (mach, altitude_m, tas_mps, qbar_pa, alpha, beta) or
  /// one of the mapping's inputs (a configuration such as flaps, in the set's angle unit).
  std::string name;
  /// Strictly increasing.
  std::vector<double> breakpoints;
};

/// What `mlid aerodb` reads: the grid, the case file of each cell and the mapping of model
/// parameters to derivatives (one TOML manifest, docs/aero-database.md).
struct AeroDatabaseManifest {
  std::string path;
  std::string name;
  std::vector<GridVariable> grid;
  /// Case files of every grid cell (docs/case-file.md), flat index with the last grid
  /// variable fastest (as GriddedTable); none for a cell without records (an empty cell).
  /// Several records flown at one condition belong in one case file (one likelihood);
  /// several case files of a cell are estimated apart and combined by their information.
  std::vector<std::vector<std::string>> case_files;
  /// Parameter → derivative mapping with the conventions the models are written in;
  /// the cells' conditions are the grid points (plus the mapping's other condition values).
  aircraft::DerivativeSetMapping mapping;
  AeroDatabaseOptions options;

  /// Number of grid cells, Π breakpoints.
  int num_cells() const;
  /// Grid point of a flat cell index, one value per grid variable.
  std::vector<double> CellCondition(int cell) const;
};

/// Reads a manifest. Throws InputError "file:line:column: message" for unknown keys,
/// breakpoints that do not increase, a cell whose condition is not a grid point or is
/// listed twice, a grid variable the set does not know, and errors of the mapping file.
AeroDatabaseManifest LoadAeroDatabaseManifest(const std::string& path);
AeroDatabaseManifest ParseAeroDatabaseManifest(const std::string& text,
                                               const std::string& source_name,
                                               const std::string& base_directory);

/// How a cell's numbers were obtained.
enum class CellStatus {
  kEstimated,  ///< from its own converged estimation
  kFilled,     ///< empty or failed, filled by a σ-weighted fit of its neighbours
};
const char* ToString(CellStatus status);

/// One grid cell of the database.
struct AeroDatabaseCell {
  /// The grid point, one value per grid variable.
  std::vector<double> condition;
  std::vector<std::string> case_files;
  CellStatus status = CellStatus::kEstimated;
  /// Why a filled cell has no estimate of its own ("no case file", the estimation's
  /// termination, or the error message); for an estimated cell "" or, when some of its
  /// case files failed beside others that did not, "partly estimated; <failures>".
  std::string failure;
  /// Iterations of the cell's estimations, summed over its case files.
  int iterations = 0;
  /// Per derivative (AeroDatabaseSummary::derivatives order): value and σ.
  std::vector<double> values;
  std::vector<double> sigmas;
  /// Correlations of the derivatives' estimates in this cell (from the estimation's
  /// Cramér-Rao covariance); NaN where not known (filled cells, fixed parameters).
  Eigen::MatrixXd correlation;
};

/// A finding about the database a user must look at.
struct AeroDatabaseFlag {
  enum class Kind {
    kFilled,  ///< a cell was filled from its neighbours (`cell`; `other_cell` = -1)
    kJump,    ///< |θ(cell) − θ(other_cell)| > k √(σ₁² + σ₂²)
  };
  Kind kind = Kind::kFilled;
  std::string derivative;
  int cell = -1;
  int other_cell = -1;
  /// θ(other_cell) − θ(cell) and the bound k √(σ₁² + σ₂²) of a jump.
  double difference = 0.0;
  double bound = 0.0;
  std::string message;
};

/// What BuildAeroDatabase returns.
struct AeroDatabaseSummary {
  /// The database as a derivative set: every mapped term's value and σ are GriddedTables
  /// over the grid variables (the form the JSBSim and DAVE-ML writers export).
  aircraft::DerivativeSet set;
  std::vector<GridVariable> grid;
  /// Derivative names, in mapping order.
  std::vector<std::string> derivatives;
  std::vector<AeroDatabaseCell> cells;
  std::vector<AeroDatabaseFlag> flags;
  /// Threads per rank and MPI ranks of the estimations (1 without mpirun).
  int num_threads = 1;
  int num_ranks = 1;
  double wall_time_s = 0.0;

  /// Cells estimated / filled, the number of jump flags, threads and wall time.
  std::string BriefReport() const;
  /// BriefReport, the table of cells (status, iterations) and every flag's message.
  std::string FullReport() const;
};

/// Builds the aero database of a manifest (docs/aero-database.md):
///  1. every cell with a case file is estimated (LoadCaseFile, then EstimateOutputError or
///     EstimateFilterError by the case's method) by RunBatch (batch.h): on
///     options.num_threads threads per rank, over the MPI ranks under mpirun;
///     a case that cannot be read, or whose estimation does not converge (with
///     link.require_converged), fails and gives no numbers; a cell with several case
///     files combines the estimates of those that did not fail by their information,
///     θ = (Σ P_i⁻¹)⁻¹ Σ P_i⁻¹ θ_i, P_i = diag(σ_i) ρ_i diag(σ_i) (the correlations of the
///     mapped derivatives in case i); a cell without any estimate is failed;
///  2. its estimates become derivatives through the mapping (DerivativeSetFromEstimates),
///     with σ and the correlations of the mapped parameters;
///  3. each empty or failed cell is filled, derivative by derivative, by weighted least
///     squares over the estimated cells nearest to it in grid steps (Manhattan distance):
///     θ ≈ c₀ + Σ_k c_k (x_k − x_k,cell) with weights 1/σ², a slope c_k only along a
///     variable on which the neighbours lie on both sides, θ_fill = c₀ and
///     σ_fill = √[(AᵀWA)⁻¹]₀₀; the cell is flagged kFilled;
///  4. every pair of estimated cells one grid step apart is tested for a jump.
/// Throws InputError when the options are invalid or no cell could be estimated;
/// per-cell failures are reported in the summary, not thrown.
AeroDatabaseSummary BuildAeroDatabase(const AeroDatabaseManifest& manifest);

/// The database as CSV: one row per cell with the grid variables, status, iterations,
/// then "<derivative>" and "<derivative> sigma" for each derivative, then the cell's
/// correlations "corr <a>/<b>" for every pair a before b (empty where unknown), then the
/// failure message. 17 significant digits.
std::string AeroDatabaseCsv(const AeroDatabaseSummary& summary);
/// Writes AeroDatabaseCsv; throws InputError when the file cannot be written.
void WriteAeroDatabaseCsv(const std::string& path, const AeroDatabaseSummary& summary);

}  // namespace mlid

#endif  // MLID_AERODB_AERO_DATABASE_H_
