// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_START_SEARCH_H_
#define MLID_START_SEARCH_H_

#include <Eigen/Core>
#include <string>
#include <vector>

#include "mlid/gauss_newton.h"

namespace mlid {

/// A bounded, derivative-free search for start values, for when Gauss-Newton cannot
/// start: the model diverges or cannot be evaluated at the given start values, or they
/// are so poor that the linearisation is useless. NLopt's DIRECT-L global search
/// (Gablonsky & Kelley 2001) samples the box, then BOBYQA (Powell 2009) refines the
/// best point; only cost values are used, a failed evaluation counts as 1e300 (NLopt
/// needs a finite value).
struct StartSearchOptions {
  enum class Mode {
    kOff,        ///< never search
    kOnFailure,  ///< search when the likelihood cannot be evaluated at the start, or when
                 ///< the fit from it stops at a false convergence (output error)
    kAlways,     ///< always search, then start Gauss-Newton from the best point found
  };
  Mode mode = Mode::kOnFailure;
  /// Cost evaluations for the global stage and again for the local stage; [10, 1e6].
  int max_evaluations = 2000;
  /// For a variable without a finite bound on a side, the box reaches
  /// start ± box_half_width · max(|start|, 1) on that side; range (0, 1e6].
  double box_half_width = 1.0;

  /// False (with a message naming the field, "start_search.max_evaluations ...") when
  /// an option is out of range; *key is then the option's key.
  bool IsValid(std::string* error, std::string* key) const;
  bool IsValid(std::string* error) const { return IsValid(error, nullptr); }

  /// The fields, their case-file keys, ranges and meanings (option_fields.h).
  template <class Self, class V>
  static void VisitFields(Self& o, V& v) {
    v.Choice({"mode", "start_search"}, o.mode,
             {{"off", Mode::kOff}, {"on-failure", Mode::kOnFailure}, {"always", Mode::kAlways}},
             "derivative-free start-value search: off, on failure or always");
    v.Integer({"max_evaluations", "start_search_evaluations"}, o.max_evaluations, 10, 1000000,
              "cost evaluations per start-search stage");
    v.Number({"box_half_width", "start_search_box"}, o.box_half_width,
             OptionRange::OpenClosed(0.0, 1e6),
             "start-search box half-width, times max(|start|, 1)");
  }
};
const char* ToString(StartSearchOptions::Mode mode);

/// The outcome of a start search.
struct StartSearchResult {
  bool ran = false;
  /// A point with a finite cost was found.
  bool found = false;
  Eigen::VectorXd point;
  double cost = 0.0;
  int evaluations = 0;
  std::string message;
};

/// Searches the box [lower, upper] (made finite as described) for the lowest cost
/// J(p) + priors. `start` is one of the points tried.
StartSearchResult SearchStart(Likelihood& likelihood, const Eigen::VectorXd& start,
                              const Eigen::VectorXd& lower, const Eigen::VectorXd& upper,
                              const std::vector<VariablePrior>& priors,
                              const StartSearchOptions& options);

}  // namespace mlid

#endif  // MLID_START_SEARCH_H_
