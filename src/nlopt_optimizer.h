// SPDX-License-Identifier: Apache-2.0
// NLopt opened on first use. Internal: not installed.
#ifndef MLID_SRC_NLOPT_OPTIMIZER_H_
#define MLID_SRC_NLOPT_OPTIMIZER_H_

#include <nlopt.h>

#include <exception>
#include <vector>

namespace mlid::internal {

/// The part of NLopt's C++ interface (nlopt::opt) that mlid uses, on the C library opened
/// by DynamicLibrary the first time an optimiser is made (input design, the start search),
/// so that a run which uses neither does not map NLopt (issue 11). Errors are thrown as
/// nlopt.hpp throws them: std::runtime_error "nlopt roundoff-limited", "nlopt forced stop",
/// NLopt's message (or "nlopt failure"), std::invalid_argument "nlopt invalid argument",
/// std::bad_alloc; an exception thrown by the objective stops the run and is rethrown by
/// Optimize. Throws InputError when NLopt cannot be loaded.
class NloptOptimizer {
 public:
  /// f(x, gradient, data): gradient is empty for derivative-free algorithms, else of x's
  /// size, to be filled.
  using Objective = double (*)(const std::vector<double>& x, std::vector<double>& gradient,
                               void* data);

  NloptOptimizer(nlopt_algorithm algorithm, unsigned dimension);
  ~NloptOptimizer();
  NloptOptimizer(const NloptOptimizer&) = delete;
  NloptOptimizer& operator=(const NloptOptimizer&) = delete;

  void SetLowerBounds(const std::vector<double>& lower);
  void SetUpperBounds(const std::vector<double>& upper);
  void SetMinObjective(Objective objective, void* data);
  void SetMaxEvaluations(int evaluations);
  void SetRelativeFunctionTolerance(double tolerance);
  void SetRelativeStepTolerance(double tolerance);
  /// Minimises from `x` (overwritten by the best point found); `value` is its objective.
  void Optimize(std::vector<double>& x, double& value);

 private:
  static double Call(unsigned n, const double* x, double* gradient, void* self);
  nlopt_opt opt_ = nullptr;
  Objective objective_ = nullptr;
  void* data_ = nullptr;
  std::vector<double> x_, gradient_, no_gradient_;
  std::exception_ptr error_;
};

}  // namespace mlid::internal

#endif  // MLID_SRC_NLOPT_OPTIMIZER_H_
