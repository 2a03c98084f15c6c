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
#include "mlid/error.h"
#include "mlid/units.h"

namespace mlid {
namespace {

// matio (and its HDF5, curl, GnuTLS ... stack, 37 libraries) is opened the first time a
// .mat record is read, not at start-up (src/dynamic_library.h).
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

// All variables of the file, described, and the usable ones (numeric 2-D with
// at least two rows, i.e. time histories rather than scalars).
void ListVariables(mat_t* mat, std::string* all, std::vector<std::string>* matrices) {
  Matio().Rewind(mat);
  while (matvar_t* raw = Matio().VarReadNextInfo(mat)) {
    MatVar var(raw);
    if (!all->empty()) *all += ", ";
    *all += Describe(*var);
    if (IsUsableMatrix(*var) && var->dims[0] >= 2 && var->name != nullptr) {
      matrices->push_back(var->name);
    }
  }
  Matio().Rewind(mat);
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

// Mat_VarReadNextInfo, which lists the variables, allocates what the headers
// declare before it reads anything else: the rank from a dimensions tag
// (fuzzing found 1 GB and 2.4 GB for a 438-byte file), a name or field names
// from their tags, one pointer per element of a cell array, struct or function
// handle, and it recurses into cells and structs. So every tag of an
// uncompressed v5 file and every v4 header is checked against the bytes that
// hold it before matio sees the file. Compressed v5 variables hold their
// headers deflated and are left to matio.
class HeaderCheck {
 public:
  HeaderCheck(const std::string& path, std::uint64_t file_size)
      : path_(path), in_(path, std::ios::binary), file_size_(file_size) {}

  void Run() {
    unsigned char header[128];
    const bool v5 = Read(0, header, sizeof header) && ((header[126] == 'I' && header[127] == 'M') ||
                                                       (header[126] == 'M' && header[127] == 'I'));
    if (!v5) {
      RunV4();
      return;
    }
    swap_ = header[126] == 'M';
    const unsigned version =
        swap_ ? header[124] * 256u + header[125] : header[125] * 256u + header[124];
    if (version != 0x0100) return;  // v7.3 is HDF5, read by the HDF5 library
    std::uint64_t pos = 128;
    for (int index = 1; pos + 8 <= file_size_; ++index) {
      const std::uint32_t type = Word(pos);
      const std::uint32_t bytes = Word(pos + 4);
      if (type != kMatrix && type != kCompressed) return;  // matio stops listing here
      const std::string where = "variable #" + std::to_string(index);
      Require(bytes <= file_size_ - pos - 8, where, pos, bytes, file_size_ - pos - 8);
      // matio parses a top-level miMATRIX from its content whatever length it declares:
      // one shorter than its array flags, dimensions and name (40 bytes) sends it on to
      // read the next variable's bytes as its tags.
      if (type == kMatrix && bytes < 40) {
        Damaged(where + " is a matrix element of " + std::to_string(bytes) +
                    " bytes, too short to hold its array flags, dimensions and name",
                pos);
      }
      if (type == kMatrix) CheckMatrix(pos + 8, bytes, where, 1);
      pos += 8 + static_cast<std::uint64_t>(bytes);
    }
  }

 private:
  // Data types (miINT8, ...) and array classes (mxCELL_CLASS, ...) of the v5 format.
  static constexpr std::uint32_t kInt8 = 1, kInt32 = 5, kMatrix = 14, kCompressed = 15;
  static constexpr std::uint32_t kCell = 1, kStruct = 2, kFunction = 16;
  static constexpr int kMaxDepth = 64;

  bool Read(std::uint64_t pos, unsigned char* out, std::size_t n) {
    if (pos > file_size_ || n > file_size_ - pos) return false;
    in_.clear();
    in_.seekg(static_cast<std::streamoff>(pos));
    return static_cast<bool>(
        in_.read(reinterpret_cast<char*>(out), static_cast<std::streamsize>(n)));
  }

  // The 32-bit word at `pos` (0 past the end: every size read from it is then
  // zero).
  std::uint32_t Word(std::uint64_t pos) {
    unsigned char b[4];
    if (!Read(pos, b, 4)) return 0;
    if (swap_)
      return (std::uint32_t{b[0]} << 24) | (std::uint32_t{b[1]} << 16) | (b[2] << 8) | b[3];
    return (std::uint32_t{b[3]} << 24) | (std::uint32_t{b[2]} << 16) | (b[1] << 8) | b[0];
  }

  static std::uint64_t Padded(std::uint64_t bytes) { return (bytes + 7) / 8 * 8; }

  [[noreturn]] void Damaged(const std::string& what, std::uint64_t pos) const {
    throw InputError(
        Located(path_, 0, what + " (at byte " + std::to_string(pos) + "): the file is damaged"));
  }

  void Require(bool holds, const std::string& what, std::uint64_t pos, std::uint64_t declared,
               std::uint64_t room) const {
    if (holds) return;
    Damaged(what + " declares " + std::to_string(declared) + " bytes where " +
                std::to_string(room) + " remain",
            pos);
  }

  // The miMATRIX element whose `length` bytes of content start at `pos`, as
  // matio's Mat_VarReadNextInfo5 / ReadNextCell / ReadNextStructField read it.
  void CheckMatrix(std::uint64_t pos, std::uint64_t length, const std::string& where, int depth) {
    if (length == 0) return;  // an empty cell
    if (depth > kMaxDepth) {
      Damaged(
          where + " is nested more than " + std::to_string(kMaxDepth) + " cells or structs deep",
          pos);
    }
    const std::uint64_t end = pos + length;
    // matio reads each tag whole, wherever the variable ends.
    auto tag_fits = [&](std::uint64_t at, const std::string& what) {
      if (at + 8 > end) {
        Damaged(where + " (" + std::to_string(length) + " bytes) ends before its " + what, pos - 8);
      }
    };
    tag_fits(pos + 16, "dimensions tag");
    const std::uint32_t class_type = Word(pos + 8) & 0xffu;  // array flags: class
    const std::uint32_t dims_type = Word(pos + 16);
    const std::uint32_t dims_bytes = Word(pos + 20);
    std::uint64_t at = pos + 24;
    double elements = 1.0;
    if (dims_type == kInt32) {  // anything else: matio reads no dimensions, rank 0
      Require(dims_bytes <= end - at, where + ": the dimensions tag", pos + 16, dims_bytes,
              end - at);
      const std::uint32_t rank = dims_bytes / 4;
      for (std::uint32_t k = 0; k < rank; ++k) elements *= Word(at + 4 * k);
      at += 4 * static_cast<std::uint64_t>(rank + rank % 2);
    }
    // The name: an miINT8 element, or a small one packed in its tag.
    tag_fits(at, "name tag");
    if (Word(at) == kInt8) {
      const std::uint32_t name_bytes = Word(at + 4);
      Require(name_bytes <= end - at - 8, where + ": the name tag", at, name_bytes, end - at - 8);
      at += 8 + Padded(name_bytes);
    } else {
      at += 8;
    }
    double fields = 1.0;
    if (class_type == kStruct) {  // the length of a field name, then the names
      tag_fits(at, "field-name length");
      const std::uint32_t name_length = Word(at + 4);
      if ((Word(at) & 0xffffu) != kInt32 || name_length == 0) return;  // matio stops here
      at += 8;
      tag_fits(at, "field-names tag");
      const std::uint32_t names_tag = Word(at);
      std::uint64_t names_bytes = 0;
      if (names_tag == kInt8) {
        names_bytes = Word(at + 4) / name_length * name_length;
        Require(names_bytes <= end - at - 8, where + ": the field-names tag", at, names_bytes,
                end - at - 8);
        at += 8 + Padded(names_bytes);
      } else {
        if ((names_tag & 0xffffu) == kInt8 && (names_tag >> 16) <= 4) names_bytes = names_tag >> 16;
        at += 8;
      }
      fields = static_cast<double>(names_bytes / name_length);
    } else if (class_type != kCell && class_type != kFunction) {
      return;  // numeric, char, sparse, object: matio reads no more until Mat_VarRead
    }
    // Cells, struct fields and function handles: one element of at least a tag each, and
    // matio allocates a pointer for each before it reads them.
    const double parts = elements * fields;
    if (parts > static_cast<double>(end - at) / 8.0) {
      Damaged(where + " declares " + std::to_string(static_cast<long long>(std::min(parts, 9e18))) +
                  " elements in " + std::to_string(end - at) + " bytes",
              pos);
    }
    if (class_type == kFunction) return;  // its parts are read as top-level variables
    for (std::uint64_t k = 0; k < static_cast<std::uint64_t>(parts); ++k) {
      const std::string part =
          where + (class_type == kCell ? ", cell " : ", field ") + std::to_string(k + 1);
      tag_fits(at, (class_type == kCell ? "cell " : "field ") + std::to_string(k + 1));
      const std::uint32_t type = Word(at);
      const std::uint32_t bytes = Word(at + 4);
      if (bytes != 0 && type != kMatrix) return;  // matio stops reading this variable
      Require(bytes <= end - at - 8, part, at, bytes, end - at - 8);
      CheckMatrix(at + 8, bytes, part, depth + 1);
      at += 8 + static_cast<std::uint64_t>(bytes);
    }
  }

  // A v4 file: matrices of a 20-byte header (type, rows, columns, imaginary
  // flag, name length), the name and the data; matio allocates the name's
  // declared length.
  void RunV4() {
    std::uint64_t pos = 0;
    for (int index = 1; pos + 20 <= file_size_; ++index) {
      std::uint32_t type = Word(pos);
      if (type > 4052) {
        swap_ = !swap_;
        type = Word(pos);
        if (type > 4052) return;  // not a v4 header: matio refuses the file
      }
      const std::string where = "matrix #" + std::to_string(index);
      const std::uint64_t rows = Word(pos + 4);
      const std::uint64_t cols = Word(pos + 8);
      const bool complex = Word(pos + 12) != 0;
      const std::uint32_t name_bytes = Word(pos + 16);
      Require(name_bytes <= file_size_ - pos - 20, where + ": the name length", pos + 16,
              name_bytes, file_size_ - pos - 20);
      static const int kSizes[] = {8, 4, 4,
                                   2, 2, 1};  // double, single, int32, int16, uint16, uint8
      const std::uint32_t precision = (type / 10) % 10;
      if (precision > 5) return;
      const double data = static_cast<double>(rows) * static_cast<double>(cols) *
                          kSizes[precision] * (complex ? 2.0 : 1.0);
      pos += 20 + static_cast<std::uint64_t>(name_bytes);
      // matio computes the data's size in 32 bits, so a wrapped one would send
      // it on to read a "next matrix" inside this one's data.
      if (data > static_cast<double>(file_size_ - pos)) {
        Damaged(where + "'s data of " + std::to_string(rows) + " x " + std::to_string(cols) +
                    " elements is longer than the " + std::to_string(file_size_ - pos) +
                    " bytes that remain",
                pos);
      }
      pos += static_cast<std::uint64_t>(data);
    }
  }

  const std::string& path_;
  std::ifstream in_;
  std::uint64_t file_size_;
  bool swap_ = false;
};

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
  {
    std::error_code error;
    const std::uintmax_t file_size = std::filesystem::file_size(path, error);
    if (!error) HeaderCheck(path, file_size).Run();
  }
  MatFile mat(Matio().Open(path.c_str(), MAT_ACC_RDONLY));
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
  MatVar var(Matio().VarRead(mat.get(), name.c_str()));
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

  auto read_column = [&](const MappedColumn& c, bool may_miss) {
    Eigen::VectorXd values(static_cast<Eigen::Index>(rows));
    const size_t offset = (static_cast<size_t>(c.column) - 1) * rows;
    for (size_t r = 0; r < rows; ++r) {
      const double v = ElementAsDouble(*var, offset + r);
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
