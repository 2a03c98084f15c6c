// SPDX-License-Identifier: Apache-2.0
// The declarative option tables (include/mlid/option_fields.h): a test-local Options
// struct shows that one VisitFields line is all a new option needs for its range check
// and its key; the library's structs name the key of their first offending option.
#include "mlid/option_fields.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "mlid/equation_error.h"
#include "mlid/filter_error.h"
#include "mlid/gauss_newton.h"
#include "mlid/integrator.h"
#include "mlid/output_error.h"
#include "mlid/start_search.h"

namespace mlid {
namespace {

// An Options struct as the library writes them: each field once, with its VisitFields
// line; IsValid is ValidateFields. Adding an option is the field and its line.
struct ToyOptions {
  enum class Mode { kFast, kCareful };
  Mode mode = Mode::kFast;
  /// Range [1, 10].
  int count = 3;
  /// Range (0, 1); the case-file key is toy_tolerance.
  double tolerance = 0.5;
  bool flag = true;
  IntegratorOptions integrator;

  template <class Self, class V>
  static void VisitFields(Self& o, V& v) {
    v.Choice("mode", o.mode, {{"fast", Mode::kFast}, {"careful", Mode::kCareful}}, "the mode");
    v.Integer("count", o.count, 1, 10, "how many");
    v.Number({"tolerance", "toy_tolerance"}, o.tolerance, OptionRange::Open(0.0, 1.0),
             "a tolerance");
    v.Bool("flag", o.flag, "a flag");
    v.Nested("integrator", o.integrator);
  }
  bool IsValid(std::string* error, std::string* key) const {
    return ValidateFields(*this, error, key);
  }
};

// Collects the keys a VisitFields declares, in order.
struct KeyLister {
  std::vector<std::string> keys;
  template <class E>
  void Choice(const OptionName& n, const E&, OptionChoices<E>, const char*) {
    keys.push_back(n.key);
  }
  void Integer(const OptionName& n, int, int, int, const char*) { keys.push_back(n.key); }
  void Number(const OptionName& n, double, const OptionRange&, const char*) {
    keys.push_back(n.key);
  }
  void Bool(const OptionName& n, bool, const char*) { keys.push_back(n.key); }
  template <class S>
  void Nested(const char*, const S& sub) {
    S::VisitFields(sub, *this);
  }
};

struct Verdict {
  bool valid;
  std::string key, message;
};
template <class Options>
Verdict Check(const Options& o) {
  Verdict v;
  v.valid = o.IsValid(&v.message, &v.key);
  return v;
}

TEST(OptionFields, OneVisitFieldsLinePerOptionGivesItsKeyRangeAndMessage) {
  ToyOptions o;
  EXPECT_TRUE(Check(o).valid);
  KeyLister lister;
  ToyOptions::VisitFields(o, lister);
  EXPECT_EQ(lister.keys,
            (std::vector<std::string>{"mode", "count", "toy_tolerance", "flag", "integrator",
                                      "substeps", "input_interpolation"}));
  o.count = 0;
  Verdict v = Check(o);
  EXPECT_FALSE(v.valid);
  EXPECT_EQ(v.key, "count");
  EXPECT_EQ(v.message, "count must lie in [1, 10], got 0");
  o.tolerance = 1.0;  // also bad: the first field in visiting order is reported
  EXPECT_EQ(Check(o).key, "count");
  o.count = 10;
  v = Check(o);
  EXPECT_EQ(v.key, "toy_tolerance");  // the key, while the message names the member
  EXPECT_EQ(v.message, "tolerance must lie in (0, 1), got 1");
  o.tolerance = std::nan("");
  EXPECT_EQ(Check(o).key, "toy_tolerance");
  o.tolerance = 0.25;
  o.integrator.substeps = 0;
  v = Check(o);
  EXPECT_EQ(v.key, "substeps");
  EXPECT_EQ(v.message, "integrator.substeps must lie in [1, 1000], got 0");
  o.integrator.substeps = 1;
  o.mode = static_cast<ToyOptions::Mode>(7);
  EXPECT_EQ(Check(o).key, "mode");
}

TEST(OptionFields, RangesDescribeThemselves) {
  EXPECT_EQ(OptionRange::Closed(0, 10000).Describe(), "[0, 10000]");
  EXPECT_EQ(OptionRange::ClosedOpen(0, 1).Describe(), "[0, 1)");
  EXPECT_EQ(OptionRange::OpenClosed(0, 0.1).Describe(), "(0, 0.1]");
  EXPECT_EQ(OptionRange::AtLeast(0).Describe(), ">= 0");
  EXPECT_TRUE(OptionRange::AtLeast(0).Contains(0.0));
  EXPECT_FALSE(OptionRange::AtLeast(0).Contains(std::numeric_limits<double>::infinity()));
  EXPECT_FALSE(OptionRange::Open(0, 1).Contains(0.0));
  EXPECT_FALSE(OptionRange::Closed(0, 1).Contains(std::nan("")));
}

TEST(OptionFields, TheEstimatorOptionsNameTheKeyOfTheirFirstOffendingOption) {
  GaussNewtonOptions gn;
  EXPECT_TRUE(Check(gn).valid);
  gn.max_iterations = -1;
  Verdict v = Check(gn);
  EXPECT_EQ(v.key, "max_iterations");
  EXPECT_EQ(v.message, "max_iterations must lie in [0, 10000], got -1");
  gn = {};
  gn.method = static_cast<GaussNewtonOptions::Method>(9);
  EXPECT_EQ(Check(gn).key, "optimizer");
  gn = {};
  gn.sparse_threshold = -1;  // a library-only field: its member name is its key
  EXPECT_EQ(Check(gn).key, "sparse_threshold");

  OutputErrorOptions oe;
  EXPECT_TRUE(Check(oe).valid);
  oe.optimizer.rank_threshold = 1.0;
  v = Check(oe);
  EXPECT_EQ(v.key, "rank_threshold");
  EXPECT_EQ(v.message, "optimizer.rank_threshold must lie in (0, 1), got 1");
  oe = {};
  oe.start_search.max_evaluations = 5;
  v = Check(oe);
  EXPECT_EQ(v.key, "start_search_evaluations");
  EXPECT_EQ(v.message, "start_search.max_evaluations must lie in [10, 1000000], got 5");
  oe = {};
  oe.fit_max_lag = 0;
  EXPECT_EQ(Check(oe).key, "fit_max_lag");
  oe = {};
  oe.noise = NoiseCovariance::kGiven;  // a rule between fields names its key too
  v = Check(oe);
  EXPECT_EQ(v.key, "noise_covariance");
  EXPECT_EQ(v.message, "noise = given needs a square noise_covariance");
  oe.noise_covariance = -Eigen::MatrixXd::Identity(2, 2);
  EXPECT_EQ(Check(oe).message, "noise_covariance must be symmetric positive definite");

  StartSearchOptions search;
  search.box_half_width = 0.0;
  v = Check(search);
  EXPECT_EQ(v.key, "start_search_box");
  EXPECT_EQ(v.message, "start_search.box_half_width must lie in (0, 1e+06], got 0");
  // The one-argument IsValid of every caller keeps working.
  std::string error;
  EXPECT_FALSE(search.IsValid(&error));
  EXPECT_EQ(error, v.message);
}

TEST(OptionFields, TheFilterErrorAndEquationErrorOptionsNameTheirKeysToo) {
  FilterErrorOptions fe;
  EXPECT_TRUE(Check(fe).valid);
  fe.linearization_step = 2.0;
  Verdict v = Check(fe);
  EXPECT_EQ(v.key, "linearization_step");
  EXPECT_EQ(v.message, "linearization_step must lie in (0, 1], got 2");
  fe = {};
  fe.linearization_input = Eigen::VectorXd::Zero(1);  // a rule between fields
  EXPECT_EQ(Check(fe).key, "linearization_point");
  fe = {};
  // `extended` is checked for the filters that use it, by its case-file keys.
  fe.extended.difference_step = 0.5;
  EXPECT_TRUE(Check(fe).valid);
  fe.filter = FilterErrorOptions::Filter::kExtended;
  v = Check(fe);
  EXPECT_EQ(v.key, "sensitivity_step");
  EXPECT_EQ(v.message, "extended.difference_step must lie in (0, 0.01], got 0.5");
  fe.extended.difference_step = 1e-6;
  fe.extended.optimizer.max_step_halvings = 61;
  v = Check(fe);
  EXPECT_EQ(v.key, "max_step_halvings");
  EXPECT_EQ(v.message, "extended.optimizer.max_step_halvings must lie in [0, 60], got 61");
  fe.extended.optimizer.max_step_halvings = 10;
  fe.extended.measurement_noise_sigma = {0.1, -1.0};
  EXPECT_EQ(Check(fe).key, "measurement_noise_std");
  EXPECT_EQ(Check(fe.extended).key, "measurement_noise_std");

  EquationErrorOptions ee;
  EXPECT_TRUE(Check(ee).valid);
  ee.max_iterations = 0;
  v = Check(ee);
  EXPECT_EQ(v.key, "max_iterations");
  EXPECT_EQ(v.message, "EquationErrorOptions::max_iterations must lie in [1, 100], got 0");
}

}  // namespace
}  // namespace mlid
