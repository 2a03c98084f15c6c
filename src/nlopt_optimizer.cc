// SPDX-License-Identifier: Apache-2.0
#include "nlopt_optimizer.h"

#include <algorithm>
#include <cmath>
#include <new>
#include <stdexcept>

#include "dynamic_library.h"

namespace mlid::internal {
namespace {

struct NloptApi {
  decltype(&::nlopt_create) create;
  decltype(&::nlopt_destroy) destroy;
  decltype(&::nlopt_force_stop) force_stop;
  decltype(&::nlopt_get_dimension) get_dimension;
  decltype(&::nlopt_get_errmsg) get_errmsg;
  decltype(&::nlopt_optimize) optimize;
  decltype(&::nlopt_set_ftol_rel) set_ftol_rel;
  decltype(&::nlopt_set_lower_bounds) set_lower_bounds;
  decltype(&::nlopt_set_maxeval) set_maxeval;
  decltype(&::nlopt_set_min_objective) set_min_objective;
  decltype(&::nlopt_set_upper_bounds) set_upper_bounds;
  decltype(&::nlopt_set_xtol_rel) set_xtol_rel;
};

const NloptApi& Nlopt() {
  static const NloptApi api = [] {
    const DynamicLibrary library =
        DynamicLibrary::Open({MLID_NLOPT_LIBRARY}, "for input design and the start search (NLopt)");
    NloptApi a;
    library.Bind(&a.create, "nlopt_create");
    library.Bind(&a.destroy, "nlopt_destroy");
    library.Bind(&a.force_stop, "nlopt_force_stop");
    library.Bind(&a.get_dimension, "nlopt_get_dimension");
    library.Bind(&a.get_errmsg, "nlopt_get_errmsg");
    library.Bind(&a.optimize, "nlopt_optimize");
    library.Bind(&a.set_ftol_rel, "nlopt_set_ftol_rel");
    library.Bind(&a.set_lower_bounds, "nlopt_set_lower_bounds");
    library.Bind(&a.set_maxeval, "nlopt_set_maxeval");
    library.Bind(&a.set_min_objective, "nlopt_set_min_objective");
    library.Bind(&a.set_upper_bounds, "nlopt_set_upper_bounds");
    library.Bind(&a.set_xtol_rel, "nlopt_set_xtol_rel");
    return a;
  }();
  return api;
}

// nlopt.hpp's mythrow: the exception each failing result code becomes.
void ThrowOn(nlopt_result result, nlopt_opt opt) {
  switch (result) {
    case NLOPT_FAILURE: {
      const char* message = opt ? Nlopt().get_errmsg(opt) : nullptr;
      throw std::runtime_error(message ? message : "nlopt failure");
    }
    case NLOPT_OUT_OF_MEMORY:
      throw std::bad_alloc();
    case NLOPT_INVALID_ARGS:
      throw std::invalid_argument("nlopt invalid argument");
    case NLOPT_ROUNDOFF_LIMITED:
      throw std::runtime_error("nlopt roundoff-limited");
    case NLOPT_FORCED_STOP:
      throw std::runtime_error("nlopt forced stop");
    default:
      break;
  }
}

}  // namespace

NloptOptimizer::NloptOptimizer(nlopt_algorithm algorithm, unsigned dimension)
    : opt_(Nlopt().create(algorithm, dimension)) {
  if (opt_ == nullptr) throw std::bad_alloc();
}

NloptOptimizer::~NloptOptimizer() { Nlopt().destroy(opt_); }

void NloptOptimizer::SetLowerBounds(const std::vector<double>& lower) {
  ThrowOn(Nlopt().set_lower_bounds(opt_, lower.empty() ? nullptr : lower.data()), opt_);
}

void NloptOptimizer::SetUpperBounds(const std::vector<double>& upper) {
  ThrowOn(Nlopt().set_upper_bounds(opt_, upper.empty() ? nullptr : upper.data()), opt_);
}

void NloptOptimizer::SetMinObjective(Objective objective, void* data) {
  objective_ = objective;
  data_ = data;
  const unsigned n = Nlopt().get_dimension(opt_);
  x_.resize(n);
  gradient_.resize(n);
  ThrowOn(Nlopt().set_min_objective(opt_, &NloptOptimizer::Call, this), opt_);
}

void NloptOptimizer::SetMaxEvaluations(int evaluations) {
  ThrowOn(Nlopt().set_maxeval(opt_, evaluations), opt_);
}

void NloptOptimizer::SetRelativeFunctionTolerance(double tolerance) {
  ThrowOn(Nlopt().set_ftol_rel(opt_, tolerance), opt_);
}

void NloptOptimizer::SetRelativeStepTolerance(double tolerance) {
  ThrowOn(Nlopt().set_xtol_rel(opt_, tolerance), opt_);
}

void NloptOptimizer::Optimize(std::vector<double>& x, double& value) {
  if (Nlopt().get_dimension(opt_) != x.size()) {
    throw std::invalid_argument("dimension mismatch");
  }
  error_ = nullptr;
  const nlopt_result result = Nlopt().optimize(opt_, x.empty() ? nullptr : x.data(), &value);
  if (result == NLOPT_FORCED_STOP && error_) std::rethrow_exception(error_);
  ThrowOn(result, opt_);
}

double NloptOptimizer::Call(unsigned n, const double* x, double* gradient, void* self) {
  auto* o = static_cast<NloptOptimizer*>(self);
  try {
    std::copy(x, x + n, o->x_.begin());
    const double value = o->objective_(o->x_, gradient ? o->gradient_ : o->no_gradient_, o->data_);
    if (gradient) std::copy(o->gradient_.begin(), o->gradient_.begin() + n, gradient);
    return value;
  } catch (...) {
    // Stopped gracefully; Optimize rethrows.
    o->error_ = std::current_exception();
    Nlopt().force_stop(o->opt_);
    return HUGE_VAL;
  }
}

}  // namespace mlid::internal
