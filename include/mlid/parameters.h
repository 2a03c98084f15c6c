// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_PARAMETERS_H_
#define MLID_PARAMETERS_H_

#include <Eigen/Core>
#include <limits>
#include <string>
#include <vector>

namespace mlid {

/// One model parameter θ_j: its start value, whether the estimator may move it, and
/// its bounds. Units are the model's (SI, radians; derivatives per radian).
struct Parameter {
  std::string name;
  /// Start value (and the value used when fixed).
  double value = 0.0;
  /// False: held at `value`, not estimated.
  bool free = true;
  /// Bounds; ±infinity when absent. lower <= value <= upper is required.
  double lower = -std::numeric_limits<double>::infinity();
  double upper = std::numeric_limits<double>::infinity();
  /// The parameter's unit ("1/s^2", "rad/s^2"; UnitPowers notation, units.h) as the model
  /// file gives or implies it; "" when unknown. For reports only: no value is converted.
  std::string unit{};
  /// A term of the instrument model (bias, scale factor, delay of a measured output;
  /// instruments.h), reported apart from the model's own parameters.
  bool instrument = false;
};

/// A Gaussian prior (a-priori weighting) on some parameters: θ_S ~ N(mean, covariance)
/// for the named subset S. Adds ½ (θ_S − mean)ᵀ covariance⁻¹ (θ_S − mean) to the
/// negative log-likelihood, its gradient and covariance⁻¹ to the information matrix
/// (Maine & Iliff 1985, §5.4). `mean` is independent of the start values.
struct GaussianPrior {
  std::vector<std::string> names;
  Eigen::VectorXd mean;
  /// Symmetric positive definite, same order as `names`.
  Eigen::MatrixXd covariance;
};

/// The model's parameters in the model's order, plus priors.
class ParameterSet {
 public:
  ParameterSet() = default;
  explicit ParameterSet(std::vector<Parameter> parameters);

  /// Adds a parameter; throws InputError on a duplicate name or bounds that do not
  /// contain the value.
  void Add(const Parameter& parameter);
  /// Adds a prior; throws InputError for an unknown name, a size mismatch, or a
  /// covariance that is not symmetric positive definite.
  void AddPrior(const GaussianPrior& prior);

  int size() const { return static_cast<int>(parameters_.size()); }
  const std::vector<Parameter>& parameters() const { return parameters_; }
  const std::vector<GaussianPrior>& priors() const { return priors_; }
  const Parameter& operator[](int i) const { return parameters_[i]; }
  Parameter& operator[](int i) { return parameters_[i]; }

  /// Index of the named parameter, or -1.
  int Find(const std::string& name) const;
  /// As Find, but throws InputError listing the known names.
  int IndexOrThrow(const std::string& name) const;

  /// All values in order.
  Eigen::VectorXd values() const;
  /// Names in order.
  std::vector<std::string> names() const;
  /// Sets all values (size must match).
  void set_values(const Eigen::VectorXd& values);
  /// Sets the named parameter's value; throws for an unknown name.
  void SetValue(const std::string& name, double value);

  /// Checks that the names equal `model_parameter_names` in order; throws InputError
  /// naming the first mismatch.
  void CheckAgainst(const std::vector<std::string>& model_parameter_names) const;

 private:
  std::vector<Parameter> parameters_;
  std::vector<GaussianPrior> priors_;
};

}  // namespace mlid

#endif  // MLID_PARAMETERS_H_
