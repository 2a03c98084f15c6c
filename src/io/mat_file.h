// SPDX-License-Identifier: Apache-2.0
// The project's own reader of MATLAB v4 and v5 files (the level-5 format of MATLAB 5 to 7,
// compressed variables included): the variables listed from their headers alone, and one
// real numeric matrix read. Internal: not installed; io/mat_reader.h is the public face.
//
// Memory is bounded by what the file holds: no size a header declares is allocated before
// it is checked against the bytes present (uncompressed) or the data have inflated to it
// (compressed: a size beyond deflate's 1032:1 of the compressed bytes is refused at once,
// and the buffer grows as the stream inflates, up to the declared size; a stream that ends
// short or runs long is refused). Listing inflates only the first few hundred
// bytes of a compressed variable. Nothing nests: the contents of cells and structs are
// never read, and a compressed element may hold only a matrix.
#ifndef MLID_SRC_IO_MAT_FILE_H_
#define MLID_SRC_IO_MAT_FILE_H_

#include <cstddef>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace mlid::internal {

/// MATLAB's array classes as a v5 file's array flags number them (mxCELL_CLASS = 1, ...,
/// mxDOUBLE_CLASS = 6, ..., mxUINT64_CLASS = 15, 16 function handle, 17 opaque); matio's
/// matio_classes use the same numbers.
enum MatClass : int {
  kMatEmpty = 0,
  kMatCell = 1,
  kMatStruct = 2,
  kMatObject = 3,
  kMatChar = 4,
  kMatSparse = 5,
  kMatDouble = 6,
  kMatSingle = 7,
  kMatInt8 = 8,
  kMatUint8 = 9,
  kMatInt16 = 10,
  kMatUint16 = 11,
  kMatInt32 = 12,
  kMatUint32 = 13,
  kMatInt64 = 14,
  kMatUint64 = 15,
  kMatFunction = 16,
  kMatOpaque = 17,
};

/// "double", "cell", "function handle", ...; "unknown" for a number outside 0..17.
const char* MatClassName(int mat_class);

/// A variable as its header describes it.
struct MatVariableInfo {
  std::string name;
  int mat_class = kMatEmpty;
  std::vector<std::uint64_t> dims;
  bool complex = false;
  bool logical = false;
  /// "'flight' (4x3 double)", "'z' (2x2 complex double)", "'ok' (1x3 logical)".
  std::string Describe() const;
  /// Real (not complex, not logical), numeric, 2-D, at least one row and one column.
  bool IsRealMatrix() const;
};

/// A real numeric matrix: its elements (column-major) in the type the file stores them,
/// converted on access, as MATLAB would, to the variable's class and then to double (a
/// double matrix stored as uint8 reads as those integers; no converted copy is made).
class MatMatrix {
 public:
  using Converter = double (*)(const unsigned char* data, std::size_t index);
  MatMatrix() = default;
  MatMatrix(std::size_t rows, std::size_t cols, std::vector<unsigned char> bytes,
            std::size_t offset, Converter convert)
      : rows_(rows), cols_(cols), bytes_(std::move(bytes)), offset_(offset), convert_(convert) {}
  /// A matrix of doubles (the v7.3 path, read by matio).
  static MatMatrix FromDoubles(std::size_t rows, std::size_t cols,
                               const std::vector<double>& values);

  std::size_t rows() const { return rows_; }
  std::size_t cols() const { return cols_; }
  /// Element `index` (column-major, below rows() * cols()).
  double operator[](std::size_t index) const { return convert_(bytes_.data() + offset_, index); }

 private:
  std::size_t rows_ = 0;
  std::size_t cols_ = 0;
  std::vector<unsigned char> bytes_;
  std::size_t offset_ = 0;
  Converter convert_ = nullptr;
};

enum class MatFormat { kV4, kV5, kV73 };

/// One MATLAB file, open for reading. The constructor tells the format and, for v4 and v5
/// files, lists the variables from their headers; every header is checked against the
/// bytes that hold it. Throws InputError "<path>: not a MATLAB file (...)", or "<path>:
/// variable #2: ... (at byte N): the file is damaged". A v7.3 file (HDF5) is recognised,
/// not listed: the caller reads it through matio.
class MatFile {
 public:
  explicit MatFile(const std::string& path);
  ~MatFile();
  MatFile(const MatFile&) = delete;
  MatFile& operator=(const MatFile&) = delete;

  MatFormat format() const { return format_; }
  /// In file order (empty for v7.3).
  const std::vector<MatVariableInfo>& variables() const { return variables_; }
  /// Reads variables()[index], which must be IsRealMatrix(). Throws InputError
  /// "<path>:<name>: the real part ... (at byte N): the file is damaged" for data that
  /// do not match the header, a compressed stream that is not zlib or ends short or runs
  /// long. zlib is opened the first time a compressed variable is met.
  MatMatrix Read(std::size_t index) const;

 private:
  struct Entry {
    std::uint64_t pos = 0;    // the element's tag (v5) or the matrix's data (v4)
    std::uint32_t bytes = 0;  // the element's bytes after its tag (v5)
    bool compressed = false;  // miCOMPRESSED (v5)
    std::uint32_t v4_precision = 0;
  };
  void ListV4();
  void ListV5();
  MatMatrix ReadV4(std::size_t index) const;

  std::string path_;
  int fd_ = -1;
  std::uint64_t size_ = 0;
  MatFormat format_ = MatFormat::kV5;
  bool swap_ = false;  // the file's byte order is not the machine's (v5)
  std::vector<MatVariableInfo> variables_;
  std::vector<Entry> entries_;
  std::vector<bool> v4_swap_;
};

}  // namespace mlid::internal

#endif  // MLID_SRC_IO_MAT_FILE_H_
