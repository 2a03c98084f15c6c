// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_DERIVATIVE_SET_IO_H_
#define MLID_AIRCRAFT_DERIVATIVE_SET_IO_H_

#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "mlid/aircraft/derivative_set.h"
#include "mlid/estimation.h"

namespace mlid::aircraft {

/// Reads a derivative-set file (TOML, docs/derivative-set.md): [derivative_set] (name,
/// provenance, inputs), [conventions], [condition], [mass] and the build-ups
/// [[coefficients.<C>]] with one term each (derivative, regressor, value, sigma; a
/// value is a number or a table with variables and breakpoints, last variable fastest).
/// Throws InputError "file:line:column: message" for a syntax error, an unknown key (a
/// typo), a missing or out-of-range value, an unknown coefficient or variable name, and
/// for any failure of DerivativeSet::IsValid. A term that names a `parameter` instead of
/// a value belongs to a mapping file (LoadDerivativeSetMapping) and is refused here.
DerivativeSet LoadDerivativeSetFile(const std::string& path);
/// The same for text; `source_name` names it in messages.
DerivativeSet ParseDerivativeSetText(const std::string& text, const std::string& source_name);

/// The set as derivative-set TOML. Numbers have 17 significant digits, so that
/// ParseDerivativeSetText(DerivativeSetToToml(s)) reproduces every double of s.
/// Throws InputError when the set is not valid (DerivativeSet::IsValid).
std::string DerivativeSetToToml(const DerivativeSet& set);
/// Writes DerivativeSetToToml to a file; throws InputError when it cannot be written.
void WriteDerivativeSetFile(const std::string& path, const DerivativeSet& set);

/// One estimated model parameter as one derivative of a coefficient build-up: the term
/// `derivative` × Π `regressor` of `coefficient` has the value `scale` × (parameter's
/// estimate), and σ = |scale| × (parameter's σ).
///
/// `scale` maps a model's own normalisation onto the set's variables. The HFB-320 model
/// (examples/models/hfb320.toml) writes C_D = C_D0 + C_DV V/V0 + C_Dα α: its C_DV becomes
/// the term with regressor {"tas_mps"} and scale = 1/V0 [s/m].
struct ParameterMapping {
  /// The model parameter's name, as in the result's `parameters` list.
  std::string parameter;
  Coefficient coefficient = Coefficient::kCL;
  /// The derivative's name in the set (unique within it).
  std::string derivative;
  std::vector<std::string> regressor;
  double scale = 1.0;
};

/// How the parameters of an estimation become a DerivativeSet: the conventions the model
/// was written in, the flight condition and mass of the record, the inputs, and which
/// parameter is which derivative. The file form is a derivative-set file whose terms give
/// `parameter` (and optionally `scale`) instead of `value` (docs/derivative-set.md § mapping).
struct DerivativeSetMapping {
  /// Name of the resulting set.
  std::string name;
  /// The conventions of the model's parameters; a mapping without them can only be
  /// used with a result that carries its own (a "derivative_set" object in the JSON).
  std::optional<AeroConventions> conventions;
  std::vector<std::pair<std::string, double>> condition;
  std::optional<MassProperties> mass;
  std::vector<std::string> input_names;
  std::vector<ParameterMapping> terms;
  /// The file it came from, for messages and provenance.
  std::string source;
};

/// Reads a mapping file; throws InputError "file:line: ..." as LoadDerivativeSetFile.
DerivativeSetMapping LoadDerivativeSetMapping(const std::string& path);
DerivativeSetMapping ParseDerivativeSetMappingText(const std::string& text,
                                                   const std::string& source_name);

/// The mapping as the JSON object a result file carries under "derivative_set"
/// (docs/result-json.md): {name, inputs, conventions{...}, condition{...}, mass{...},
/// terms: [{parameter, coefficient, derivative, regressor, scale}]}, compact, with numbers
/// that read back to the same doubles. `source` is not written (the reader names the
/// result file). The inverse of ParseDerivativeSetMappingJson.
std::string MappingToJson(const DerivativeSetMapping& mapping);
/// Reads such an object (JSON text); `source_name` becomes the mapping's `source` and
/// names it in messages. Throws InputError for malformed JSON, a missing or mistyped key,
/// an unknown coefficient or enumeration value, and conventions that are not valid.
DerivativeSetMapping ParseDerivativeSetMappingJson(const std::string& json_text,
                                                   const std::string& source_name);

/// Options of the estimate → derivative-set link.
struct EstimateLinkOptions {
  /// Use the coloured-residual corrected σ (corrected_std_dev) instead of the
  /// Cramér-Rao σ (std_dev) where the result has it.
  bool use_corrected_sigma = false;
  /// Refuse a result whose estimation did not converge (its `converged` is false).
  bool require_converged = true;
};

/// The derivative set of an estimation run in memory (EstimationSummary::parameters):
/// every term of `mapping` takes scale × value of its parameter, with σ = |scale| × σ (0
/// for a parameter that was held fixed, at a bound or unidentifiable; such a term is
/// listed in `warnings` when given). Throws InputError naming the mapping file when the
/// mapping has no conventions, a mapped parameter is not among the estimates, or the
/// resulting set is invalid.
DerivativeSet DerivativeSetFromEstimates(const std::vector<ParameterEstimate>& estimates,
                                         const DerivativeSetMapping& mapping,
                                         const std::string& provenance,
                                         const EstimateLinkOptions& options = {},
                                         std::vector<std::string>* warnings = nullptr);

/// Loads an `mlid estimate` result (schema "mlid-result/1", docs/result-json.md) as a
/// derivative set. The conventions, condition, mass and term mapping come from the
/// result's "derivative_set" object when it has one (copied from the case file's
/// [derivative_set] table), else from `mapping`. A result with neither is refused with a
/// message (its numbers would otherwise be silently mis-scaled); when both are given the
/// mapping wins and its conventions must equal the result's. Throws InputError naming the
/// result file for malformed JSON, a wrong schema, a non-converged run (see options) or a
/// parameter the mapping names that the result lacks. The provenance names the result
/// file and its SHA-256.
DerivativeSet LoadEstimateResult(const std::string& result_path,
                                 const DerivativeSetMapping* mapping,
                                 const EstimateLinkOptions& options = {},
                                 std::vector<std::string>* warnings = nullptr);

/// The speed of sound a = √(γ R T) of the ISA 1976 (atmosphere.h, IsaAtmosphere) at
/// geometric altitude h [m] above mean sea level (−5 000 m ≤ h ≤ 47 000 m), the altitude
/// `altitude_m` of a flight condition and of the aircraft model [m/s]. Throws InputError
/// outside that range.
double IsaSpeedOfSound(double altitude_m);

/// The true airspeed of a flight condition [m/s]: its "tas_mps", else "mach" × the ISA
/// speed of sound at its "altitude_m". Throws InputError (naming `what`) when neither is
/// available.
double ConditionSpeed(const std::vector<std::pair<std::string, double>>& condition,
                      const std::string& what);

/// The same set under other conventions (docs/derivative-set.md § conversions):
///  * angle unit: a term with k angle regressors (alpha, beta, angle inputs) scales by
///    (π/180)^k from rad to deg (C_Lα per deg = C_Lα per rad × π/180), and its tables'
///    angle breakpoints by 180/π;
///  * rate normalisation: a term with k normalised-rate regressors (phat, qhat, rhat,
///    alphadot_hat, betadot_hat) scales by (V/V0)^k from c̄/(2V0) to c̄/(2V), since
///    q c̄/(2V0) = (V/V0) · q c̄/(2V); V is the speed at each table grid point (its
///    tas_mps or mach and altitude_m, else the set's condition, ConditionSpeed);
///  * moment reference point: moments about the new point r' from those about r:
///    C_l' = C_l + (d_y C_Z − d_z C_Y)/b, C_m' = C_m + (d_z C_X − d_x C_Z)/c̄,
///    C_n' = C_n + (d_x C_Y − d_y C_X)/b with d = r − r' (so C_m' = C_m + C_Z Δx/c̄ for a
///    point Δx = x' − x further aft). Exact with body-axis forces. With stability-axis
///    forces C_X = C_L sin α − C_D cos α and C_Z = −C_L cos α − C_D sin α are taken at
///    the condition's "alpha" (then required), exact at that α only. Each transferred
///    force term adds to the moment term with the same regressor (a new term named
///    "<moment>_<force term>" otherwise); σ adds in quadrature (independent errors).
///  * reference area, span, chord and force axes must be equal (not converted).
/// Throws InputError naming the quantity when a conversion is not possible.
///
/// `non_angle_inputs` are inputs that are not angles (gear 0/1, a throttle fraction): they
/// are never rescaled. The default is that of aircraft::DerivativeSetModelOptions, so a
/// converted set flies as the aircraft model reads it.
DerivativeSet ConvertConventions(const DerivativeSet& set, const AeroConventions& target,
                                 const std::vector<std::string>& non_angle_inputs = {
                                     "gear", "throttle", "speedbrake_fraction"});

}  // namespace mlid::aircraft

#endif  // MLID_AIRCRAFT_DERIVATIVE_SET_IO_H_
