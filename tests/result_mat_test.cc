// SPDX-License-Identifier: Apache-2.0
#include "mlid/result_mat.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/io/mat_reader.h"
#include "mlid/output_error.h"
#include "test_files.h"

namespace mlid {
namespace {

const std::string kSource = MLID_SOURCE_DIR;

// The shipped example's case at its start values: a prediction has every quantity the
// writer writes (R, covariance, time histories) without the cost of an estimate.
struct Prediction {
  CaseDefinition c;
  EstimationSummary s;
};

Prediction Predict() {
  Prediction p{LoadCaseFile(kSource + "/examples/hfb320/estimate.toml"), {}};
  p.s = PredictOutputError(*p.c.estimation_model, p.c.parameters, p.c.segments, p.c.options);
  return p;
}

// The time histories read back with the library's own .mat reader are the summary's and
// the segment's numbers, bit for bit (time, measured outputs, model outputs).
TEST(WriteResultMat, TimeHistoriesReadBackExactly) {
  const Prediction p = Predict();
  const std::string path = testing_files::TestDirectory("result_mat_test") + "/result.mat";
  WriteResultMat(path, p.s, p.c.segments);
  const int ny = static_cast<int>(p.s.output_names.size());
  ASSERT_EQ(ny, 7);
  MatReadOptions o;
  o.variable = "time_histories_1";
  for (int i = 0; i < ny; ++i) {
    o.columns.push_back({2 + i, "measured_" + p.s.output_names[i], ""});
    o.columns.push_back({2 + ny + i, "model_" + p.s.output_names[i], ""});
  }
  const Record r = ReadMatRecord(path, o);
  const Segment& seg = p.c.segments[0];
  ASSERT_EQ(r.num_samples(), seg.num_samples());
  for (int k = 0; k < seg.num_samples(); ++k) ASSERT_EQ(r.time_s()[k], seg.time_s[k]) << k;
  for (int i = 0; i < ny; ++i) {
    const Eigen::VectorXd& z = r.values("measured_" + p.s.output_names[i]);
    const Eigen::VectorXd& y = r.values("model_" + p.s.output_names[i]);
    for (int k = 0; k < seg.num_samples(); ++k) {
      ASSERT_EQ(z[k], seg.measurements(i, k)) << p.s.output_names[i] << " sample " << k;
      ASSERT_EQ(y[k], p.s.model_outputs[0](i, k)) << p.s.output_names[i] << " sample " << k;
    }
  }
}

TEST(WriteResultMat, UnwritablePathIsNamed) {
  const Prediction p = Predict();
  const std::string path =
      testing_files::TestDirectory("result_mat_test") + "/no_such_folder/result.mat";
  try {
    WriteResultMat(path, p.s, p.c.segments);
    FAIL() << "no error for " << path;
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace mlid
