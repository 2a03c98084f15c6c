// SPDX-License-Identifier: Apache-2.0
#include "mlid/result_mat.h"

#include <Eigen/Core>
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "io/mat_file.h"
#include "mlid/error.h"
#include "mlid/gauss_newton.h"
#include "mlid/version.h"

namespace mlid {
namespace {

// mlid's own writer of MATLAB v5 files (uncompressed, in the machine's byte order), the
// elements the result needs: double matrices, logical columns, char rows and cells of them.
// The format is the one src/io/mat_file.h reads (docs/record-formats.md); matio is needed
// only to read v7.3 files.
class MatWriter {
 public:
  explicit MatWriter(const std::string& path) : path_(path) {
    // Created (truncated) at once: a missing folder is named before anything is computed.
    out_.open(path, std::ios::binary | std::ios::trunc);
    if (!out_) throw InputError("cannot create the .mat file '" + path + "'");
    std::string text = "MATLAB 5.0 MAT-file, Platform: " + std::string(kPlatform) +
                       ", Created by: mlid " MLID_VERSION_STRING;
    text.resize(116, ' ');
    file_ = text;
    file_.append(8, '\0');  // no subsystem data
    const std::uint16_t version = 0x0100;
    const std::uint16_t endian = ('M' << 8) | 'I';  // reads "IM" little-endian, "MI" big
    Append(&file_, &version, 2);
    Append(&file_, &endian, 2);
  }
  MatWriter(const MatWriter&) = delete;
  MatWriter& operator=(const MatWriter&) = delete;

  void Close() {
    out_.write(file_.data(), static_cast<std::streamsize>(file_.size()));
    out_.close();
    if (!out_) throw InputError("cannot write the .mat file '" + path_ + "'");
  }

  void Matrix(const std::string& name, const Eigen::MatrixXd& m) {
    // Eigen::MatrixXd is column-major, as MATLAB stores it.
    file_ += Numeric(name, internal::kMatDouble, 0, static_cast<std::uint64_t>(m.rows()),
                     static_cast<std::uint64_t>(m.cols()), kMiDouble, m.data(),
                     sizeof(double) * static_cast<std::size_t>(m.size()));
  }
  void Scalar(const std::string& name, double v) {
    Matrix(name, Eigen::MatrixXd::Constant(1, 1, v));
  }
  void Column(const std::string& name, const std::vector<double>& v) {
    Matrix(name, Eigen::Map<const Eigen::VectorXd>(v.data(), static_cast<Eigen::Index>(v.size())));
  }
  void Logical(const std::string& name, const std::vector<bool>& v) {
    const std::vector<std::uint8_t> bytes(v.begin(), v.end());
    file_ += Numeric(name, internal::kMatUint8, kLogicalFlag, v.size(), 1, kMiUint8, bytes.data(),
                     bytes.size());
  }
  void Text(const std::string& name, const std::string& text) { file_ += Char(name, text); }
  // A cell array of char, n×1 (or 1×n when `row`).
  void Cell(const std::string& name, const std::vector<std::string>& texts, bool row = false) {
    std::string parts;
    for (const std::string& t : texts) parts += Char("", t);
    file_ +=
        Element(name, internal::kMatCell, 0, row ? 1 : texts.size(), row ? texts.size() : 1, parts);
  }

 private:
  static constexpr std::uint32_t kMiInt8 = 1, kMiUint8 = 2, kMiInt32 = 5, kMiUint32 = 6,
                                 kMiDouble = 9, kMiMatrix = 14, kMiUtf8 = 16;
  static constexpr std::uint32_t kLogicalFlag = 0x0200;
#if defined(__x86_64__)
  static constexpr const char* kPlatform = "x86_64";
#elif defined(__aarch64__)
  static constexpr const char* kPlatform = "aarch64";
#else
  static constexpr const char* kPlatform = "unknown";
#endif

  static void Append(std::string* out, const void* data, std::size_t bytes) {
    if (bytes > 0) out->append(static_cast<const char*>(data), bytes);
  }
  static void Word(std::string* out, std::uint32_t v) { Append(out, &v, 4); }
  // A data element: its tag, its data, padding to 8 bytes.
  static void Data(std::string* out, std::uint32_t type, const void* data, std::size_t bytes) {
    Word(out, type);
    Word(out, static_cast<std::uint32_t>(bytes));
    Append(out, data, bytes);
    out->append((8 - bytes % 8) % 8, '\0');
  }
  // An miMATRIX: array flags, dimensions, name, then `rest` (the data, or a cell's parts).
  std::string Element(const std::string& name, int mat_class, std::uint32_t flags,
                      std::uint64_t rows, std::uint64_t cols, const std::string& rest) const {
    if (rows > 0x7fffffff || cols > 0x7fffffff || name.size() > 0xffff) Fail(name);
    std::string body;
    const std::uint32_t array_flags[2] = {static_cast<std::uint32_t>(mat_class) | flags, 0};
    Data(&body, kMiUint32, array_flags, sizeof array_flags);
    const std::int32_t dims[2] = {static_cast<std::int32_t>(rows), static_cast<std::int32_t>(cols)};
    Data(&body, kMiInt32, dims, sizeof dims);
    Data(&body, kMiInt8, name.data(), name.size());
    body += rest;
    if (body.size() > 0xffffffffu) Fail(name);
    std::string element;
    Word(&element, kMiMatrix);
    Word(&element, static_cast<std::uint32_t>(body.size()));
    return element + body;
  }
  std::string Numeric(const std::string& name, int mat_class, std::uint32_t flags,
                      std::uint64_t rows, std::uint64_t cols, std::uint32_t type, const void* data,
                      std::size_t bytes) const {
    std::string rest;
    Data(&rest, type, data, bytes);
    return Element(name, mat_class, flags, rows, cols, rest);
  }
  // A 1×N char (0×0 when empty, MATLAB's ''), its UTF-8 bytes as miUTF8 as matio wrote it;
  // name "" for a cell's element.
  std::string Char(const std::string& name, const std::string& text) const {
    return Numeric(name, internal::kMatChar, 0, text.empty() ? 0 : 1, text.size(), kMiUtf8,
                   text.data(), text.size());
  }
  [[noreturn]] void Fail(const std::string& what) const {
    throw InputError("cannot write '" + what + "' to the .mat file '" + path_ + "'");
  }

  std::string path_;
  std::ofstream out_;
  std::string file_;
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
