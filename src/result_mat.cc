// SPDX-License-Identifier: Apache-2.0
#include "mlid/result_mat.h"

#include <matio.h>

#include <Eigen/Core>
#include <algorithm>
#include <cstdint>
#include <list>
#include <string>
#include <vector>

#include "dynamic_library.h"
#include "mlid/error.h"
#include "mlid/gauss_newton.h"

namespace mlid {
namespace {

// matio is opened on first use (src/dynamic_library.h, docs/performance.md): the
// functions the writer calls, looked up by name.
struct MatioWriterApi {
  decltype(&::Mat_CreateVer) CreateVer;
  decltype(&::Mat_Close) Close;
  decltype(&::Mat_VarCreate) VarCreate;
  decltype(&::Mat_VarSetCell) VarSetCell;
  decltype(&::Mat_VarWrite) VarWrite;
  decltype(&::Mat_VarFree) VarFree;
};

const MatioWriterApi& Matio() {
  static const MatioWriterApi api = [] {
    const internal::DynamicLibrary library =
        internal::DynamicLibrary::Open({MLID_MATIO_LIBRARY}, "to write .mat results");
    MatioWriterApi a;
    library.Bind(&a.CreateVer, "Mat_CreateVer");
    library.Bind(&a.Close, "Mat_Close");
    library.Bind(&a.VarCreate, "Mat_VarCreate");
    library.Bind(&a.VarSetCell, "Mat_VarSetCell");
    library.Bind(&a.VarWrite, "Mat_VarWrite");
    library.Bind(&a.VarFree, "Mat_VarFree");
    return a;
  }();
  return api;
}

// matio keeps pointers to the data it writes (MAT_F_DONT_COPY_DATA), so every buffer a
// variable points into lives in the writer until the file is closed.
class MatWriter {
 public:
  explicit MatWriter(const std::string& path) : path_(path) {
    // Mat_CreateVer truncates an existing file; a missing folder gives nullptr.
    file_ = Matio().CreateVer(path.c_str(), nullptr, MAT_FT_MAT5);
    if (file_ == nullptr) throw InputError("cannot create the .mat file '" + path + "'");
  }
  ~MatWriter() {
    if (file_ != nullptr) Matio().Close(file_);
  }
  MatWriter(const MatWriter&) = delete;
  MatWriter& operator=(const MatWriter&) = delete;

  void Close() {
    const int status = Matio().Close(file_);
    file_ = nullptr;
    if (status != 0) throw InputError("cannot write the .mat file '" + path_ + "'");
  }

  void Matrix(const std::string& name, const Eigen::MatrixXd& m) {
    doubles_.emplace_back(m);  // column-major, as MATLAB stores it
    size_t dims[2] = {static_cast<size_t>(m.rows()), static_cast<size_t>(m.cols())};
    Write(Matio().VarCreate(name.c_str(), MAT_C_DOUBLE, MAT_T_DOUBLE, 2, dims,
                            doubles_.back().data(), MAT_F_DONT_COPY_DATA));
  }
  void Scalar(const std::string& name, double v) {
    Matrix(name, Eigen::MatrixXd::Constant(1, 1, v));
  }
  void Column(const std::string& name, const std::vector<double>& v) {
    Matrix(name, Eigen::Map<const Eigen::VectorXd>(v.data(), static_cast<Eigen::Index>(v.size())));
  }
  void Logical(const std::string& name, const std::vector<bool>& v) {
    bytes_.emplace_back(v.begin(), v.end());
    size_t dims[2] = {v.size(), 1};
    Write(Matio().VarCreate(name.c_str(), MAT_C_UINT8, MAT_T_UINT8, 2, dims, bytes_.back().data(),
                            MAT_F_DONT_COPY_DATA | MAT_F_LOGICAL));
  }
  void Text(const std::string& name, const std::string& text) { Write(Char(name.c_str(), text)); }
  // A cell array of char, n×1 (or 1×n when `row`).
  void Cell(const std::string& name, const std::vector<std::string>& texts, bool row = false) {
    size_t dims[2] = {row ? 1 : texts.size(), row ? texts.size() : 1};
    matvar_t* cell = Matio().VarCreate(name.c_str(), MAT_C_CELL, MAT_T_CELL, 2, dims, nullptr, 0);
    if (cell == nullptr) Fail(name);
    for (size_t i = 0; i < texts.size(); ++i) {
      matvar_t* element = Char(nullptr, texts[i]);
      Matio().VarSetCell(cell, static_cast<int>(i), element);
    }
    Write(cell);
  }

 private:
  // A 1×N char (0×0 when empty, MATLAB's ''); name nullptr for a cell's element.
  matvar_t* Char(const char* name, const std::string& text) {
    texts_.push_back(text);
    size_t dims[2] = {text.empty() ? 0u : 1u, text.size()};
    matvar_t* v = Matio().VarCreate(name, MAT_C_CHAR, MAT_T_UTF8, 2, dims, texts_.back().data(),
                                    MAT_F_DONT_COPY_DATA);
    if (v == nullptr) Fail(name != nullptr ? name : text);
    return v;
  }

  void Write(matvar_t* v) {
    if (v == nullptr) Fail("a variable");
    const int status = Matio().VarWrite(file_, v, MAT_COMPRESSION_NONE);
    const std::string name = v->name ? v->name : "";
    Matio().VarFree(v);
    if (status != 0) Fail(name);
  }
  [[noreturn]] void Fail(const std::string& what) const {
    throw InputError("cannot write '" + what + "' to the .mat file '" + path_ + "'");
  }

  std::string path_;
  mat_t* file_ = nullptr;
  std::list<Eigen::MatrixXd> doubles_;  // std::list: element addresses stay put
  std::list<std::vector<std::uint8_t>> bytes_;
  std::list<std::string> texts_;
};

}  // namespace

void WriteResultMat(const std::string& path, const EstimationSummary& summary,
                    const std::vector<Segment>& segments) {
  MatWriter w(path);
  w.Text("method", ToString(summary.method));
  w.Text("termination", ToString(summary.termination));
  w.Logical("converged", {summary.converged()});
  w.Scalar("iterations", summary.iterations);
  w.Scalar("initial_cost", summary.initial_cost);
  w.Scalar("final_cost", summary.final_cost);

  const auto estimates = [&w](const std::string& prefix, const std::vector<ParameterEstimate>& list,
                              bool parameters) {
    std::vector<std::string> names, units, segment;
    std::vector<double> values, start, crb, corrected;
    std::vector<bool> free, instrument;
    for (const ParameterEstimate& p : list) {
      names.push_back(p.name);
      units.push_back(p.unit);
      segment.push_back(p.segment);
      values.push_back(p.value);
      start.push_back(p.start_value);
      crb.push_back(p.cramer_rao_sigma);
      corrected.push_back(p.corrected_sigma);
      free.push_back(p.free);
      instrument.push_back(p.instrument);
    }
    if (!parameters) w.Cell(prefix + "_segments", segment);
    w.Cell(prefix + "_names", names);
    w.Cell(prefix + "_units", units);
    w.Column(prefix + "_values", values);
    w.Column(prefix + "_start_values", start);
    w.Column(prefix + "_cramer_rao_sigma", crb);
    w.Column(prefix + "_corrected_sigma", corrected);
    w.Logical(prefix + "_free", free);
    if (parameters) w.Logical(prefix + "_instrument", instrument);
  };
  estimates("parameter", summary.parameters, true);
  estimates("initial_state", summary.initial_states, false);

  w.Cell("free_labels", summary.free_labels);
  w.Matrix("covariance", summary.covariance);
  w.Matrix("corrected_covariance", summary.corrected_covariance);
  w.Matrix("correlation", summary.correlation);
  w.Matrix("information", summary.information);
  w.Cell("output_names", summary.output_names);
  std::vector<std::string> units = summary.output_units;
  units.resize(summary.output_names.size());
  w.Cell("output_units", units);
  w.Matrix("R", summary.noise_covariance);

  const bool filter = summary.method == EstimationKind::kFilterError;
  std::vector<std::string> columns = {"time [s]"};
  for (const std::string& y : summary.output_names) columns.push_back(y + " measured");
  for (const std::string& y : summary.output_names)
    columns.push_back(y + (filter ? " predicted" : " model"));
  w.Cell("time_history_columns", columns, true);
  std::vector<std::string> names;
  const size_t count = std::min(segments.size(), summary.model_outputs.size());
  for (size_t s = 0; s < count; ++s) {
    const Segment& seg = segments[s];
    const Eigen::MatrixXd& y = summary.model_outputs[s];
    const Eigen::Index n = seg.num_samples(), ny = y.rows();
    if (y.cols() != n || seg.measurements.rows() != ny || seg.measurements.cols() != n) {
      throw InputError("the .mat file '" + path + "': segment '" + seg.name + "' has " +
                       std::to_string(n) + " samples of " +
                       std::to_string(seg.measurements.rows()) +
                       " outputs, the summary's model outputs are " + std::to_string(ny) + " x " +
                       std::to_string(y.cols()));
    }
    Eigen::MatrixXd h(n, 1 + 2 * ny);
    h.col(0) = seg.time_s;
    h.middleCols(1, ny) = seg.measurements.transpose();
    h.middleCols(1 + ny, ny) = y.transpose();
    w.Matrix("time_histories_" + std::to_string(s + 1), h);
    names.push_back(seg.name);
  }
  w.Cell("segment_names", names);
  w.Close();
}

}  // namespace mlid
