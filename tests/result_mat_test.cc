// SPDX-License-Identifier: Apache-2.0
#include "mlid/result_mat.h"

#include <gtest/gtest.h>
#include <matio.h>

#include <cmath>
#include <cstring>
#include <memory>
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

// The file read back by an independent reader, matio (linked into this test only): every
// variable with the class, size and numbers of the summary, cells of char included.
TEST(WriteResultMat, MatioReadsEveryVariableBack) {
  const Prediction p = Predict();
  const std::string path = testing_files::TestDirectory("result_mat_test") + "/matio.mat";
  WriteResultMat(path, p.s, p.c.segments);
  mat_t* mat = Mat_Open(path.c_str(), MAT_ACC_RDONLY);
  ASSERT_NE(mat, nullptr);
  std::unique_ptr<mat_t, int (*)(mat_t*)> closer(mat, Mat_Close);
  EXPECT_EQ(Mat_GetVersion(mat), MAT_FT_MAT5);
  auto read = [&](const char* name) {
    matvar_t* v = Mat_VarRead(mat, name);
    EXPECT_NE(v, nullptr) << name;
    return std::unique_ptr<matvar_t, void (*)(matvar_t*)>(v, Mat_VarFree);
  };
  auto text = [](const matvar_t* v) {
    if (v == nullptr || v->class_type != MAT_C_CHAR || v->data == nullptr) return std::string();
    return std::string(static_cast<const char*>(v->data), v->nbytes);
  };
  auto same_bits = [](const matvar_t* v, const Eigen::MatrixXd& m) {
    return v != nullptr && v->class_type == MAT_C_DOUBLE && v->rank == 2 &&
           v->dims[0] == static_cast<size_t>(m.rows()) &&
           v->dims[1] == static_cast<size_t>(m.cols()) &&
           (m.size() == 0 || std::memcmp(v->data, m.data(), sizeof(double) * m.size()) == 0);
  };
  EXPECT_EQ(text(read("method").get()), ToString(p.s.method));
  const auto converged = read("converged");
  ASSERT_NE(converged, nullptr);
  EXPECT_TRUE(converged->isLogical);
  EXPECT_EQ(converged->class_type, MAT_C_UINT8);
  EXPECT_EQ(*static_cast<const uint8_t*>(converged->data), p.s.converged() ? 1 : 0);
  EXPECT_TRUE(same_bits(read("final_cost").get(), Eigen::MatrixXd::Constant(1, 1, p.s.final_cost)));
  EXPECT_TRUE(same_bits(read("covariance").get(), p.s.covariance));
  EXPECT_TRUE(same_bits(read("information").get(), p.s.information));
  EXPECT_TRUE(same_bits(read("R").get(), p.s.noise_covariance));
  Eigen::VectorXd values(static_cast<Eigen::Index>(p.s.parameters.size()));
  for (size_t i = 0; i < p.s.parameters.size(); ++i) values[i] = p.s.parameters[i].value;
  EXPECT_TRUE(same_bits(read("parameter_values").get(), values));
  const auto names = read("parameter_names");
  ASSERT_NE(names, nullptr);
  EXPECT_EQ(names->class_type, MAT_C_CELL);
  ASSERT_EQ(names->dims[0], p.s.parameters.size());
  EXPECT_EQ(names->dims[1], 1u);
  for (size_t i = 0; i < p.s.parameters.size(); ++i) {
    EXPECT_EQ(text(Mat_VarGetCell(names.get(), static_cast<int>(i))), p.s.parameters[i].name);
  }
  const auto columns = read("time_history_columns");
  ASSERT_NE(columns, nullptr);
  EXPECT_EQ(columns->dims[0], 1u);
  EXPECT_EQ(columns->dims[1], 1 + 2 * p.s.output_names.size());
  EXPECT_EQ(text(Mat_VarGetCell(columns.get(), 0)), "time [s]");
  const auto h = read("time_histories_1");
  ASSERT_NE(h, nullptr);
  EXPECT_EQ(h->dims[0], static_cast<size_t>(p.c.segments[0].num_samples()));
  EXPECT_EQ(h->dims[1], 1 + 2 * p.s.output_names.size());
  // The documented variables (result_mat.h), no more: 6 scalars and texts, 8 per
  // parameter, 8 per initial state, 5 matrices, the outputs' 3, and for the one segment
  // its columns, time histories and name.
  int count = 0;
  Mat_Rewind(mat);
  while (matvar_t* v = Mat_VarReadNextInfo(mat)) {
    ++count;
    Mat_VarFree(v);
  }
  EXPECT_EQ(count, 6 + 8 + 8 + 5 + 3 + 3);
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
