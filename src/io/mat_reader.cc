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
#include <memory>
#include <string>
#include <system_error>
#include <utility>

#include "io/input_file.h"
#include "mlid/error.h"
#include "mlid/units.h"

namespace mlid {
namespace {

struct MatCloser {
  void operator()(mat_t* mat) const { Mat_Close(mat); }
};
struct VarFreer {
  void operator()(matvar_t* var) const { Mat_VarFree(var); }
};
using MatFile = std::unique_ptr<mat_t, MatCloser>;
using MatVar = std::unique_ptr<matvar_t, VarFreer>;

bool IsNumericClass(matio_classes c) {
  switch (c) {
    case MAT_C_DOUBLE:
    case MAT_C_SINGLE:
    case MAT_C_INT8:
    case MAT_C_UINT8:
    case MAT_C_INT16:
    case MAT_C_UINT16:
    case MAT_C_INT32:
    case MAT_C_UINT32:
    case MAT_C_INT64:
    case MAT_C_UINT64:
      return true;
    default:
      return false;
  }
}

const char* ClassName(matio_classes c) {
  switch (c) {
    case MAT_C_EMPTY:
      return "empty";
    case MAT_C_CELL:
      return "cell";
    case MAT_C_STRUCT:
      return "struct";
    case MAT_C_OBJECT:
      return "object";
    case MAT_C_CHAR:
      return "char";
    case MAT_C_SPARSE:
      return "sparse";
    case MAT_C_DOUBLE:
      return "double";
    case MAT_C_SINGLE:
      return "single";
    case MAT_C_INT8:
      return "int8";
    case MAT_C_UINT8:
      return "uint8";
    case MAT_C_INT16:
      return "int16";
    case MAT_C_UINT16:
      return "uint16";
    case MAT_C_INT32:
      return "int32";
    case MAT_C_UINT32:
      return "uint32";
    case MAT_C_INT64:
      return "int64";
    case MAT_C_UINT64:
      return "uint64";
    case MAT_C_FUNCTION:
      return "function handle";
    case MAT_C_OPAQUE:
      return "opaque";
  }
  return "unknown";
}

std::string Describe(const matvar_t& var) {
  std::string dims;
  for (int k = 0; k < var.rank; ++k) dims += (k ? "x" : "") + std::to_string(var.dims[k]);
  std::string out = std::string("'") + (var.name ? var.name : "") + "' (" + dims + " ";
  if (var.isComplex) out += "complex ";
  if (var.isLogical)
    out += "logical";
  else
    out += ClassName(var.class_type);
  return out + ")";
}

bool IsUsableMatrix(const matvar_t& var) {
  return IsNumericClass(var.class_type) && !var.isComplex && !var.isLogical && var.rank == 2 &&
         var.dims[0] >= 1 && var.dims[1] >= 1;
}

// All variables of the file, described, and the usable ones (numeric 2-D with at
// least two rows, i.e. time histories rather than scalars).
void ListVariables(mat_t* mat, std::string* all, std::vector<std::string>* matrices) {
  Mat_Rewind(mat);
  while (matvar_t* raw = Mat_VarReadNextInfo(mat)) {
    MatVar var(raw);
    if (!all->empty()) *all += ", ";
    *all += Describe(*var);
    if (IsUsableMatrix(*var) && var->dims[0] >= 2 && var->name != nullptr) {
      matrices->push_back(var->name);
    }
  }
  Mat_Rewind(mat);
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

// Mat_VarRead allocates what a variable's header declares before it reads the data, so a
// corrupt header (448 bytes declaring 3 GB, found by fuzzing) exhausts memory. Uncompressed
// data must be in the file; zlib inflates at most about 1032:1, and a v7.3 (HDF5) file may
// be compressed too.
void CheckDeclaredSize(mat_t* mat, const std::string& name, const std::string& path) {
  MatVar info(Mat_VarReadInfo(mat, name.c_str()));
  if (!info) return;  // Mat_VarRead says why
  double declared = static_cast<double>(std::max<size_t>(Mat_SizeOfClass(info->class_type), 1));
  for (int d = 0; d < info->rank; ++d) declared *= static_cast<double>(info->dims[d]);
  std::error_code error;
  const double file_size = static_cast<double>(std::filesystem::file_size(path, error));
  if (error) return;
  const bool compressed =
      info->compression == MAT_COMPRESSION_ZLIB || Mat_GetVersion(mat) == MAT_FT_MAT73;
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
  MatFile mat(Mat_Open(path.c_str(), MAT_ACC_RDONLY));
  if (!mat) {
    throw InputError(Located(path, 0,
                             "not a MATLAB file that matio can read (expected a v4, v5 or "
                             "v7.3 .mat file)"));
  }
  std::string all;
  std::vector<std::string> matrices;
  ListVariables(mat.get(), &all, &matrices);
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
  CheckDeclaredSize(mat.get(), name, path);
  MatVar var(Mat_VarRead(mat.get(), name.c_str()));
  if (!var) {
    throw InputError(Located(path, 0, "no variable '" + name + "'; variables: " + all));
  }
  const std::string source = path + ":" + name;
  if (!IsUsableMatrix(*var) || var->data == nullptr) {
    throw InputError(Located(
        source, 0,
        "variable " + Describe(*var) + " is not a real numeric 2-D matrix (samples in rows)"));
  }
  const size_t rows = var->dims[0];
  const size_t cols = var->dims[1];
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

  auto read_column = [&](const MappedColumn& c) {
    Eigen::VectorXd values(static_cast<Eigen::Index>(rows));
    const size_t offset = (static_cast<size_t>(c.column) - 1) * rows;
    for (size_t r = 0; r < rows; ++r) {
      const double v = ElementAsDouble(*var, offset + r);
      if (!std::isfinite(v)) {
        throw InputError(Located(source, 0,
                                 "row " + std::to_string(r + 1) + ": " + Label(c) +
                                     ": the value is " + (std::isnan(v) ? "NaN" : "infinite") +
                                     ", expected a finite number"));
      }
      values[static_cast<Eigen::Index>(r)] = c.conversion.ToSi(v);
    }
    return values;
  };

  ParsedMat out;
  out.record.set_source(source);
  out.record.set_time_s(read_column(time));
  for (const MappedColumn& c : columns) {
    Channel ch;
    ch.name = c.name;
    ch.source_unit = c.unit;
    ch.si_unit = c.conversion.si_unit;
    ch.values = read_column(c);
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
