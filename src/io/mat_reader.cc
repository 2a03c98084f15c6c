// SPDX-License-Identifier: Apache-2.0
#include "mlid/io/mat_reader.h"

#include <matio.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <system_error>
#include <utility>

#include "dynamic_library.h"
#include "io/input_file.h"
#include "io/mat_file.h"
#include "mlid/error.h"
#include "mlid/units.h"

namespace mlid {
namespace {

// v4 and v5 files (compressed variables too) are read by the project's own reader
// (src/io/mat_file.h). matio (and its HDF5, curl, GnuTLS ... stack, 37 libraries) reads
// v7.3 (HDF5) files only; it is opened the first time one is read (src/dynamic_library.h).
struct MatioApi {
  decltype(&::Mat_Close) Close;
  decltype(&::Mat_GetVersion) GetVersion;
  decltype(&::Mat_Open) Open;
  decltype(&::Mat_Rewind) Rewind;
  decltype(&::Mat_SizeOfClass) SizeOfClass;
  decltype(&::Mat_VarFree) VarFree;
  decltype(&::Mat_VarRead) VarRead;
  decltype(&::Mat_VarReadInfo) VarReadInfo;
  decltype(&::Mat_VarReadNextInfo) VarReadNextInfo;
};

const MatioApi& Matio() {
  static const MatioApi api = [] {
    const internal::DynamicLibrary library =
        internal::DynamicLibrary::Open({MLID_MATIO_LIBRARY}, "to read .mat records");
    MatioApi a;
    library.Bind(&a.Close, "Mat_Close");
    library.Bind(&a.GetVersion, "Mat_GetVersion");
    library.Bind(&a.Open, "Mat_Open");
    library.Bind(&a.Rewind, "Mat_Rewind");
    library.Bind(&a.SizeOfClass, "Mat_SizeOfClass");
    library.Bind(&a.VarFree, "Mat_VarFree");
    library.Bind(&a.VarRead, "Mat_VarRead");
    library.Bind(&a.VarReadInfo, "Mat_VarReadInfo");
    library.Bind(&a.VarReadNextInfo, "Mat_VarReadNextInfo");
    return a;
  }();
  return api;
}

struct MatCloser {
  void operator()(mat_t* mat) const { Matio().Close(mat); }
};
struct VarFreer {
  void operator()(matvar_t* var) const { Matio().VarFree(var); }
};
using MatioFile = std::unique_ptr<mat_t, MatCloser>;
using MatVar = std::unique_ptr<matvar_t, VarFreer>;

// A matio variable (v7.3 files) as the v4/v5 reader describes its own.
internal::MatVariableInfo InfoOf(const matvar_t& var) {
  internal::MatVariableInfo info;
  info.name = var.name ? var.name : "";
  info.mat_class = static_cast<int>(var.class_type);
  for (int k = 0; k < var.rank; ++k) info.dims.push_back(var.dims[k]);
  info.complex = var.isComplex != 0;
  info.logical = var.isLogical != 0;
  return info;
}

template <typename T>
double Element(const void* data, size_t index) {
  return static_cast<double>(static_cast<const T*>(data)[index]);
}

// Element `index` (column-major) of a numeric variable as read by Mat_VarRead.
double ElementAsDouble(const matvar_t& var, size_t index) {
  switch (var.data_type) {
    case MAT_T_DOUBLE:
      return Element<double>(var.data, index);
    case MAT_T_SINGLE:
      return Element<float>(var.data, index);
    case MAT_T_INT8:
      return Element<int8_t>(var.data, index);
    case MAT_T_UINT8:
      return Element<uint8_t>(var.data, index);
    case MAT_T_INT16:
      return Element<int16_t>(var.data, index);
    case MAT_T_UINT16:
      return Element<uint16_t>(var.data, index);
    case MAT_T_INT32:
      return Element<int32_t>(var.data, index);
    case MAT_T_UINT32:
      return Element<uint32_t>(var.data, index);
    case MAT_T_INT64:
      return Element<int64_t>(var.data, index);
    case MAT_T_UINT64:
      return Element<uint64_t>(var.data, index);
    default:
      return std::nan("");
  }
}

// "3.2 GB", "512 bytes".
std::string FormatBytes(double bytes) {
  const char* units[] = {"bytes", "kB", "MB", "GB", "TB"};
  int u = 0;
  while (bytes >= 1000.0 && u < 4) {
    bytes /= 1000.0;
    ++u;
  }
  char text[32];
  std::snprintf(text, sizeof text, u == 0 ? "%.0f %s" : "%.3g %s", bytes, units[u]);
  return text;
}

struct MappedColumn {
  int column = 0;
  std::string name;
  std::string unit;
  UnitConversion conversion;
  bool is_time = false;
};

// "column 13 ('alpha')", or "column 1 (time)" for the time axis.
std::string Label(const MappedColumn& c) {
  if (c.is_time) return "column " + std::to_string(c.column) + " (time)";
  return "column " + std::to_string(c.column) + " ('" + c.name + "')";
}

struct ParsedMat {
  Record record;
  SampleOrigin origin;
};

// Mat_VarRead allocates what a variable's header declares before it reads the
// data, so a corrupt header (448 bytes declaring 3 GB, found by fuzzing)
// exhausts memory. Uncompressed data must be in the file; zlib inflates at most
// about 1032:1, and a v7.3 (HDF5) file may be compressed too.
void CheckDeclaredSize(mat_t* mat, const std::string& name, const std::string& path) {
  MatVar info(Matio().VarReadInfo(mat, name.c_str()));
  if (!info) return;  // Mat_VarRead says why
  double declared = static_cast<double>(std::max<size_t>(Matio().SizeOfClass(info->class_type), 1));
  for (int d = 0; d < info->rank; ++d) declared *= static_cast<double>(info->dims[d]);
  std::error_code error;
  const double file_size = static_cast<double>(std::filesystem::file_size(path, error));
  if (error) return;
  const bool compressed =
      info->compression == MAT_COMPRESSION_ZLIB || Matio().GetVersion(mat) == MAT_FT_MAT73;
  const double limit = compressed ? 1100.0 * file_size : file_size;
  if (declared > limit) {
    std::string dims;
    for (int d = 0; d < info->rank; ++d) {
      dims += (d == 0 ? "" : " x ") + std::to_string(info->dims[d]);
    }
    throw InputError(Located(
        path + ":" + name, 0,
        "the variable's header declares " + dims + " elements (" + FormatBytes(declared) +
            "), more than the " + std::to_string(static_cast<long long>(file_size)) +
            "-byte file can hold" + (compressed ? " compressed" : "") + ": the file is damaged"));
  }
}

// The variables of a v7.3 file, as matio lists them.
std::vector<internal::MatVariableInfo> ListMatioVariables(mat_t* mat) {
  std::vector<internal::MatVariableInfo> out;
  Matio().Rewind(mat);
  while (matvar_t* raw = Matio().VarReadNextInfo(mat)) {
    MatVar var(raw);
    out.push_back(InfoOf(*var));
  }
  Matio().Rewind(mat);
  return out;
}

// The variable `name` of a v7.3 file, read by matio and converted to double.
internal::MatMatrix ReadMatioMatrix(mat_t* mat, const std::string& name, const std::string& path) {
  CheckDeclaredSize(mat, name, path);
  MatVar var(Matio().VarRead(mat, name.c_str()));
  const std::string source = path + ":" + name;
  if (!var) throw InputError(Located(source, 0, "matio cannot read the variable"));
  const internal::MatVariableInfo info = InfoOf(*var);
  if (!info.IsRealMatrix() || var->data == nullptr) {
    throw InputError(Located(
        source, 0,
        "variable " + info.Describe() + " is not a real numeric 2-D matrix (samples in rows)"));
  }
  std::vector<double> values(var->dims[0] * var->dims[1]);
  for (size_t k = 0; k < values.size(); ++k) values[k] = ElementAsDouble(*var, k);
  return internal::MatMatrix::FromDoubles(var->dims[0], var->dims[1], values);
}

ParsedMat ParseMat(const std::string& path, const MatReadOptions& options) {
  MappedColumn time;
  time.column = options.time_column;
  time.name = "time";
  time.is_time = true;
  time.unit = options.time_unit;
  time.conversion = UnitOrThrow(options.time_unit, Located(path, 0, Label(time)));
  if (time.conversion.si_unit != "s") {
    throw InputError(Located(path, 0,
                             Label(time) +
                                 ": MatReadOptions::time_unit must be a time unit "
                                 "(s, sec, ms), found '" +
                                 options.time_unit + "'"));
  }
  std::vector<MappedColumn> columns;
  for (const ColumnSpec& spec : options.columns) {
    MappedColumn c;
    c.column = spec.column;
    c.name = spec.name;
    c.unit = spec.unit;
    if (c.name.empty()) {
      throw InputError(Located(
          path, 0, "column map: column " + std::to_string(c.column) + " has no channel name"));
    }
    for (const MappedColumn& other : columns) {
      if (other.name == c.name) {
        throw InputError(Located(path, 0,
                                 "column map: channel '" + c.name + "' is given twice (columns " +
                                     std::to_string(other.column) + " and " +
                                     std::to_string(c.column) + ")"));
      }
    }
    c.conversion = UnitOrThrow(c.unit, Located(path, 0, Label(c)));
    columns.push_back(std::move(c));
  }

  internal::RequireRegularFile(path, "record");
  if (std::FILE* probe = std::fopen(path.c_str(), "rb")) {
    std::fclose(probe);
  } else {
    throw InputError(
        Located(path, 0, std::string("cannot open the record: ") + std::strerror(errno)));
  }
  internal::MatFile file(path);
  MatioFile matio;
  std::vector<internal::MatVariableInfo> variables;
  if (file.format() == internal::MatFormat::kV73) {
    matio.reset(Matio().Open(path.c_str(), MAT_ACC_RDONLY));
    if (!matio) {
      throw InputError(Located(path, 0,
                               "a v7.3 (HDF5) MATLAB file that matio cannot read (matio built "
                               "without HDF5, or the file is damaged)"));
    }
    variables = ListMatioVariables(matio.get());
  } else {
    variables = file.variables();
  }
  std::string all;
  std::vector<std::string> matrices;
  for (const internal::MatVariableInfo& v : variables) {
    all += (all.empty() ? "" : ", ") + v.Describe();
    if (v.IsRealMatrix() && v.dims[0] >= 2 && !v.name.empty()) matrices.push_back(v.name);
  }
  if (all.empty()) all = "none";

  std::string name = options.variable;
  if (name.empty()) {
    if (matrices.size() != 1) {
      throw InputError(Located(path, 0,
                               "MatReadOptions::variable is empty and the file holds " +
                                   std::to_string(matrices.size()) +
                                   " numeric matrices, expected exactly one; variables: " + all));
    }
    name = matrices.front();
  }
  const auto found =
      std::find_if(variables.begin(), variables.end(),
                   [&](const internal::MatVariableInfo& v) { return v.name == name; });
  if (found == variables.end()) {
    throw InputError(Located(path, 0, "no variable '" + name + "'; variables: " + all));
  }
  const std::string source = path + ":" + name;
  if (!found->IsRealMatrix()) {
    throw InputError(Located(
        source, 0,
        "variable " + found->Describe() + " is not a real numeric 2-D matrix (samples in rows)"));
  }
  const internal::MatMatrix matrix =
      matio ? ReadMatioMatrix(matio.get(), name, path)
            : file.Read(static_cast<std::size_t>(found - variables.begin()));
  const size_t rows = matrix.rows();
  const size_t cols = matrix.cols();
  if (time.column < 1 || static_cast<size_t>(time.column) > cols) {
    throw InputError(Located(
        source, 0,
        Label(time) + " is outside the " + std::to_string(cols) + " columns of the matrix"));
  }
  for (const MappedColumn& c : columns) {
    if (c.column < 1 || static_cast<size_t>(c.column) > cols) {
      throw InputError(
          Located(source, 0,
                  Label(c) + " is outside the " + std::to_string(cols) + " columns of the matrix"));
    }
  }

  auto read_column = [&](const MappedColumn& c, bool may_miss) {
    Eigen::VectorXd values(static_cast<Eigen::Index>(rows));
    const size_t offset = (static_cast<size_t>(c.column) - 1) * rows;
    for (size_t r = 0; r < rows; ++r) {
      const double v = matrix[offset + r];
      if (std::isnan(v) && may_miss && options.allow_missing_values) {
        values[static_cast<Eigen::Index>(r)] = v;
        continue;
      }
      if (!std::isfinite(v)) {
        throw InputError(Located(
            source, 0,
            "row " + std::to_string(r + 1) + ": " + Label(c) + ": the value is " +
                (std::isnan(v) ? "NaN" : "infinite") + ", expected a finite number" +
                (std::isnan(v) && may_miss
                     ? " (a missing sample? allow_missing_values, or missing_samples = \"delete\" "
                       "in a case file's [[records]], reads it as one)"
                     : "")));
      }
      values[static_cast<Eigen::Index>(r)] = c.conversion.ToSi(v);
    }
    return values;
  };

  ParsedMat out;
  out.record.set_source(source);
  out.record.set_time_s(read_column(time, false));
  for (const MappedColumn& c : columns) {
    Channel ch;
    ch.name = c.name;
    ch.source_unit = c.unit;
    ch.si_unit = c.conversion.si_unit;
    ch.values = read_column(c, true);
    out.record.AddChannel(std::move(ch));
  }
  out.origin.time_label = Label(time);
  return out;
}

}  // namespace

std::vector<Record> ReadMatSegments(const std::string& path, const MatReadOptions& options) {
  ParsedMat parsed = ParseMat(path, options);
  if (!options.split_at_time_jumps) {
    CheckTimeAxis(parsed.record, options.time_axis, parsed.origin);
    return {std::move(parsed.record)};
  }
  return SplitAtTimeJumps(parsed.record, options.time_axis, parsed.origin);
}

Record ReadMatRecord(const std::string& path, const MatReadOptions& options) {
  ParsedMat parsed = ParseMat(path, options);
  CheckTimeAxis(parsed.record, options.time_axis, parsed.origin);
  return std::move(parsed.record);
}

}  // namespace mlid
