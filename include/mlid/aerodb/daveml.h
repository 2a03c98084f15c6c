// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AERODB_DAVEML_H_
#define MLID_AERODB_DAVEML_H_

#include <array>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "mlid/aircraft/aero_model.h"
#include "mlid/aircraft/derivative_set.h"
#include "mlid/aircraft/derivative_set_model.h"

namespace mlid {

/// DAVE-ML 2.0 (ANSI/AIAA S-119-2011, "Flight Dynamics Model Exchange Standard") import
/// and export. docs/daveml.md maps the conventions and lists what is supported.
///
/// Import: a DaveModel holds every variableDef of a file and evaluates them in dependency
/// order — MathML `calculation`s (plus, minus, times, divide, quotient, power, abs, floor,
/// ceiling, min, max, sin, cos, tan, arcsin, arccos, arctan, atan2 csymbol, piecewise,
/// comparisons and logic), and `function`s over gridded tables (multilinear, per-variable
/// `min`/`max` limits and `extrapolate` = neither|min|max|both, `interpolate` = linear|
/// discrete|floor|ceiling) or ungridded tables (linear on the Delaunay simplex that holds
/// the point, clamped to the data's bounding box), `minValue`/`maxValue` limits, and
/// `checkData` static shots.

/// One variableDef.
struct DaveVariable {
  std::string var_id;        ///< varID (unique)
  std::string name;          ///< name attribute (may repeat across variables)
  std::string units;         ///< units attribute as written ("deg", "ft_s", "nd", ...)
  bool is_input = false;     ///< has <isInput/>
  bool is_output = false;    ///< has <isOutput/>
  bool is_std_aiaa = false;  ///< has <isStdAIAA/>
  bool is_computed = false;  ///< defined by a calculation or as a function's output
  std::optional<double> initial_value, min_value, max_value;
  int line = 0;  ///< line of the variableDef in its file
};

/// Outcome of running a file's checkData.
struct DaveCheckSummary {
  int shots = 0;     ///< static shots run
  int signals = 0;   ///< output signals compared
  int failures = 0;  ///< outputs outside their tolerance (or that could not be evaluated)
  /// One line per failure: shot name, variable, expected, computed, tolerance.
  std::vector<std::string> failure_messages;
  /// Largest |computed − expected| / tolerance over all signals.
  double worst_ratio = 0.0;
  bool passed() const { return failures == 0; }
  std::string Report() const;
};

/// A DAVE-ML file read into memory. Immutable; Evaluate is thread-safe.
class DaveModel {
 public:
  /// Reads a file. Throws InputError "file:line: ..." for malformed XML (libxml2's line),
  /// a reference to an undefined varID/bpID/gtID, an unknown MathML element, breakpoints
  /// not strictly increasing, a data table of the wrong size, a circular definition, or an
  /// unsupported feature (a spline interpolation, a dynamic `checkData` trajectory).
  static DaveModel ReadFile(const std::string& path);
  /// The same for text; `name` stands for the file in messages.
  static DaveModel ReadString(const std::string& text, const std::string& name);

  DaveModel(DaveModel&&) noexcept;
  DaveModel& operator=(DaveModel&&) noexcept;
  ~DaveModel();

  const std::string& file() const;
  const std::vector<DaveVariable>& variables() const;
  /// Index of a varID, or −1.
  int Find(const std::string& var_id) const;

  /// The starting values of all variables: initialValue where given, NaN elsewhere. Set
  /// the inputs in this vector, then call Evaluate.
  std::vector<double> InitialValues() const;
  /// Computes every computed variable of `values` (indexed like variables()) from the
  /// others, in dependency order, applying minValue/maxValue limits. False, with a message
  /// naming the variable, when a needed input is NaN (not set and without initialValue)
  /// or a result is not finite.
  bool Evaluate(std::vector<double>* values, std::string* message) const;
  /// Convenience: inputs by varID → the value of `output`. Throws InputError naming an
  /// unknown varID or the evaluation failure.
  double Evaluate(const std::vector<std::pair<std::string, double>>& inputs,
                  const std::string& output) const;

  /// Runs the file's checkData static shots. Signals are matched by varID, or by
  /// signalName against variable names (inputs prefer non-computed variables, outputs
  /// prefer isOutput ones); a missing tol means 1e-6 (relative to max(1, |expected|)).
  /// Throws InputError naming the signal when it matches no variable.
  DaveCheckSummary RunCheckData() const;
  /// Number of static shots in the file.
  int check_shot_count() const;

  /// The gridded table that computes `var_id` (variables named by the independent
  /// varIDs, last fastest), or nullopt when a calculation or an ungridded table defines
  /// it, or nothing does.
  std::optional<GriddedTable> Table(const std::string& var_id) const;
  /// Its 1σ per grid point (an additive normalPDF uncertainty, bound / numSigmas), or
  /// nullopt when the table carries none.
  std::optional<GriddedTable> SigmaTable(const std::string& var_id) const;

 private:
  DaveModel();
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// The six coefficients of an AeroModel's loads at a state (q̄ > 0): forces back to the
/// set's force axes (stability: C_D = −X_s/(q̄S), C_L = −Z_s/(q̄S) with X_s = X cos α +
/// Z sin α, Z_s = −X sin α + Z cos α; body: C_X = X/(q̄S), C_Z = Z/(q̄S)), C_Y = Y/(q̄S),
/// moments C_l = L/(q̄Sb), C_m = M/(q̄Sc̄), C_n = N/(q̄Sb). Order: the force coefficients
/// (CD, CY, CL or CX, CY, CZ), then Cl, Cm, Cn.
std::array<double, 6> CoefficientsFromLoads(const aircraft::AeroLoads<double>& loads,
                                            const aircraft::AeroState<double>& state,
                                            const aircraft::AeroConventions& conventions);

/// Options of WriteDaveMl.
struct DaveMlWriteOptions {
  /// How the set is evaluated (which inputs of a degree set are not angles); the same
  /// options give the checkData values, computed by aircraft::DerivativeSetModel.
  aircraft::DerivativeSetModelOptions model_options;
  /// States at which checkData static shots are computed;
  /// empty → three shots: the first grid point of every table, the grid's midpoint, and a
  /// point beyond the grid (clamped), with small rates and inputs.
  std::vector<aircraft::AeroState<double>> check_states;
  /// Tolerance written with each check output (absolute).
  double check_tolerance = 1e-9;
  /// Author written in the fileHeader.
  std::string author = "mlid";
  /// Creation date (YYYY-MM-DD) written in the fileHeader; empty → today (UTC).
  std::string date;
};

/// The set as a DAVE-ML 2.0 document: fileHeader with the provenance, variableDefs for
/// the inputs (AIAA standard names: angleOfAttack_r/_d, angleOfSideslip_r/_d,
/// bodyRollRate_r_s, bodyPitchRate_r_s, bodyYawRate_r_s, angleOfAttackRate_r_s,
/// angleOfSideslipRate_r_s, trueAirspeed_m_s, mach, altitudeMSL_m, dynamicPressure_Pa and
/// the set's inputs by name), the reference geometry as constants, normalised rates and
/// the coefficient build-up as MathML `calculation`s, one breakpointDef per distinct
/// breakpoint list, one griddedTableDef per table-valued term with its σ per grid point as
/// `uncertainty effect="additive"` / `normalPDF numSigmas="1"`, one `function` per table
/// with extrapolate="neither", and checkData static shots. Outputs are
/// totalCoefficientOfDrag/SideForce/Lift (or mlid's totalCoefficientOfForceX/Z for body
/// sets) and totalCoefficientOfRoll/Pitch/Yaw. Throws InputError when the set is invalid.
std::string DaveMlText(const aircraft::DerivativeSet& set,
                       const DaveMlWriteOptions& options = DaveMlWriteOptions());
/// Writes DaveMlText to `path`; throws InputError naming the path when it cannot be written.
void WriteDaveMl(const aircraft::DerivativeSet& set, const std::string& path,
                 const DaveMlWriteOptions& options = DaveMlWriteOptions());

/// The tables of a set as CSV, one block per term: "# derivative, coefficient,
/// regressor", a header with the table variables, "value" and "sigma", then one row per
/// grid point (last variable fastest), numbers with 17 significant digits.
std::string DerivativeTablesCsv(const aircraft::DerivativeSet& set);

/// One state quantity of AeroState set into a variable of the file: value = scale × SI
/// quantity. Quantities: "alpha", "beta", "alphadot", "betadot", "p", "q", "r" [rad,
/// rad/s], "tas" [m/s], "mach", "qbar" [Pa], "altitude" [m]; e.g. {"ALPHA_D", "alpha",
/// 180/π} or {"VT_FPS", "tas", 1/0.3048}.
struct DaveStateBinding {
  std::string var_id;
  std::string quantity;
  double scale = 1.0;
};

/// Options of DaveAeroModel: how AeroState reaches the file's variables and which
/// variables are the coefficients. The defaults read what DaveMlText writes; the
/// overrides fly a file written by others with its own names.
struct DaveAeroOptions {
  /// The AeroState inputs (by name) and the varID each one sets; an input whose varID
  /// unit is deg is converted from radians. Empty → the file's variables named like the
  /// inputs.
  std::vector<std::pair<std::string, std::string>> input_var_ids;
  /// Names of the inputs the model carries (AeroModel::input_names()); empty → taken
  /// from input_var_ids.
  std::vector<std::string> input_names;
  /// State quantities to set, in addition to the AIAA names DaveMlText uses (each of
  /// those the file defines is set).
  std::vector<DaveStateBinding> state_bindings;
  /// The six coefficient outputs — force (C_D or C_X), side force, (C_L or C_Z), then
  /// C_l, C_m, C_n — by varID; empty → DaveMlText's names.
  std::vector<std::string> output_var_ids;
  /// With output_var_ids: true when the force coefficients are body axes (C_X forward,
  /// C_Z down), false for stability axes (C_D aft, C_L up).
  bool body_forces = false;
  /// Reference geometry when the file does not carry DaveMlText's constants: all three
  /// > 0 to be used (SI), and the moment reference point (body axes, from the datum).
  double reference_area_m2 = 0.0, span_m = 0.0, chord_m = 0.0;
  Eigen::Vector3d moment_reference_m = Eigen::Vector3d::Zero();
};

/// An AeroModel over a DAVE-ML file that builds aerodynamic coefficients: by default
/// the AIAA state names DaveMlText writes (an input variable missing from the file is
/// simply not set), the reference geometry constants referenceWingArea_m2,
/// referenceWingSpan_m, referenceWingChord_m and momentReferencePoint{X,Y,Z}_m, and the
/// six coefficients named as DaveMlText names them; DaveAeroOptions overrides each.
class DaveAeroModel : public aircraft::AeroModel {
 public:
  /// Throws InputError naming the file and the missing variable when the reference
  /// geometry or the coefficient outputs are absent, or a binding names an unknown varID
  /// or quantity.
  DaveAeroModel(std::shared_ptr<const DaveModel> model, DaveAeroOptions options = {});
  const std::vector<std::string>& input_names() const override { return input_names_; }
  Eigen::Vector3d moment_reference_m() const override { return moment_reference_m_; }
  bool Evaluate(const aircraft::AeroState<double>& state, aircraft::AeroLoads<double>* loads,
                std::string* message) const override;

 private:
  std::shared_ptr<const DaveModel> model_;
  std::vector<double> initial_values_;
  std::vector<std::string> input_names_;
  std::vector<int> input_index_;  // variable index per input, −1 when absent
  std::vector<double> input_scale_;
  // State variables: (variable index, AeroState field id, scale).
  std::vector<std::array<double, 3>> state_bindings_;
  int output_[6] = {-1, -1, -1, -1, -1, -1};  // X-or-D, Y, Z-or-L, l, m, n
  bool body_forces_ = false;
  double area_m2_ = 0.0, span_m_ = 0.0, chord_m_ = 0.0;
  Eigen::Vector3d moment_reference_m_ = Eigen::Vector3d::Zero();
};

}  // namespace mlid

#endif  // MLID_AERODB_DAVEML_H_
