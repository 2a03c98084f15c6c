// SPDX-License-Identifier: Apache-2.0
#include "io/mat_file.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <memory>
#include <type_traits>
#include <utility>

#include "dynamic_library.h"
#include "mlid/error.h"

namespace mlid::internal {
namespace {

// Data types of the v5 format (MATLAB's "MAT-File Format", table 1-1).
constexpr std::uint32_t kMiInt8 = 1, kMiUint8 = 2, kMiInt16 = 3, kMiUint16 = 4, kMiInt32 = 5,
                        kMiUint32 = 6, kMiSingle = 7, kMiDouble = 9, kMiInt64 = 12, kMiUint64 = 13,
                        kMiMatrix = 14, kMiCompressed = 15;
// Array flags: complex and logical bits of the first word.
constexpr std::uint32_t kComplexFlag = 0x0800, kLogicalFlag = 0x0200;
// The most a header (array flags, dimensions, name, field names) may take: 16,000
// dimensions or a 65 kB name, far beyond MATLAB's (a name of at most 63 characters).
constexpr std::uint64_t kMaxHeaderBytes = 65536;
// zlib's deflate inflates at most 1032:1; a little more for the stream's header and trailer.
constexpr std::uint64_t kMaxInflateRatio = 1040;
// A top-level matrix holds at least its array flags (16 bytes), dimensions (16) and name
// (8, packed).
constexpr std::uint32_t kMinMatrixBytes = 40;

// zlib is opened the first time a compressed variable is met (src/dynamic_library.h), so
// that a run on text records, or on uncompressed .mat files, maps nothing more.
struct ZlibApi {
  decltype(&::inflateInit_) InflateInit;
  decltype(&::inflate) Inflate;
  decltype(&::inflateEnd) InflateEnd;
};

const ZlibApi& Zlib() {
  static const ZlibApi api = [] {
    const DynamicLibrary library =
        DynamicLibrary::Open({MLID_ZLIB_LIBRARY}, "to read compressed .mat variables");
    ZlibApi a;
    library.Bind(&a.InflateInit, "inflateInit_");
    library.Bind(&a.Inflate, "inflate");
    library.Bind(&a.InflateEnd, "inflateEnd");
    return a;
  }();
  return api;
}

bool HostIsBigEndian() {
  const std::uint16_t one = 1;
  unsigned char first;
  std::memcpy(&first, &one, 1);
  return first == 0;
}

std::uint32_t Load32(const unsigned char* p, bool big) {
  if (big) {
    return (std::uint32_t{p[0]} << 24) | (std::uint32_t{p[1]} << 16) | (std::uint32_t{p[2]} << 8) |
           p[3];
  }
  return (std::uint32_t{p[3]} << 24) | (std::uint32_t{p[2]} << 16) | (std::uint32_t{p[1]} << 8) |
         p[0];
}

// Reverses the bytes of each of `count` elements of `size` bytes.
void SwapBytes(unsigned char* p, std::size_t count, std::size_t size) {
  if (size < 2) return;
  for (std::size_t k = 0; k < count; ++k, p += size) std::reverse(p, p + size);
}

std::size_t MiTypeSize(std::uint32_t type) {
  switch (type) {
    case kMiInt8:
    case kMiUint8:
      return 1;
    case kMiInt16:
    case kMiUint16:
      return 2;
    case kMiInt32:
    case kMiUint32:
    case kMiSingle:
      return 4;
    case kMiDouble:
    case kMiInt64:
    case kMiUint64:
      return 8;
    default:
      return 0;
  }
}

const char* MiTypeName(std::uint32_t type) {
  switch (type) {
    case kMiInt8:
      return "int8";
    case kMiUint8:
      return "uint8";
    case kMiInt16:
      return "int16";
    case kMiUint16:
      return "uint16";
    case kMiInt32:
      return "int32";
    case kMiUint32:
      return "uint32";
    case kMiSingle:
      return "single";
    case kMiDouble:
      return "double";
    case kMiInt64:
      return "int64";
    case kMiUint64:
      return "uint64";
    default:
      return "non-numeric";
  }
}

bool IsNumericClass(int c) { return c >= kMatDouble && c <= kMatUint64; }

// The element `index` of data stored as S, converted to the class's type C, then to double
// (what matio's Mat_VarRead and the reader's conversion did).
template <typename S, typename C>
double Convert(const unsigned char* data, std::size_t index) {
  S stored;
  std::memcpy(&stored, data + index * sizeof(S), sizeof(S));
  return static_cast<double>(static_cast<C>(stored));
}

// Integers convert to any class; single data only to single and double classes, double
// data only to double ones (a forged double in an int8 class would overflow the cast).
template <typename C>
MatMatrix::Converter ConverterTo(std::uint32_t stored) {
  switch (stored) {
    case kMiInt8:
      return &Convert<std::int8_t, C>;
    case kMiUint8:
      return &Convert<std::uint8_t, C>;
    case kMiInt16:
      return &Convert<std::int16_t, C>;
    case kMiUint16:
      return &Convert<std::uint16_t, C>;
    case kMiInt32:
      return &Convert<std::int32_t, C>;
    case kMiUint32:
      return &Convert<std::uint32_t, C>;
    case kMiInt64:
      return &Convert<std::int64_t, C>;
    case kMiUint64:
      return &Convert<std::uint64_t, C>;
    case kMiSingle:
      if constexpr (std::is_floating_point_v<C>) return &Convert<float, C>;
      return nullptr;
    case kMiDouble:
      if constexpr (std::is_same_v<C, double>) return &Convert<double, C>;
      return nullptr;
    default:
      return nullptr;
  }
}

MatMatrix::Converter ConverterFor(std::uint32_t stored, int mat_class) {
  switch (mat_class) {
    case kMatDouble:
      return ConverterTo<double>(stored);
    case kMatSingle:
      return ConverterTo<float>(stored);
    case kMatInt8:
      return ConverterTo<std::int8_t>(stored);
    case kMatUint8:
      return ConverterTo<std::uint8_t>(stored);
    case kMatInt16:
      return ConverterTo<std::int16_t>(stored);
    case kMatUint16:
      return ConverterTo<std::uint16_t>(stored);
    case kMatInt32:
      return ConverterTo<std::int32_t>(stored);
    case kMatUint32:
      return ConverterTo<std::uint32_t>(stored);
    case kMatInt64:
      return ConverterTo<std::int64_t>(stored);
    case kMatUint64:
      return ConverterTo<std::uint64_t>(stored);
    default:
      return nullptr;
  }
}

std::uint64_t Padded8(std::uint64_t bytes) { return (bytes + 7) / 8 * 8; }

// Reads `n` bytes at `pos` of an open file; false when it has fewer.
bool ReadAt(int fd, std::uint64_t pos, unsigned char* out, std::size_t n) {
  while (n > 0) {
    const ssize_t got = ::pread(fd, out, n, static_cast<off_t>(pos));
    if (got < 0 && errno == EINTR) continue;
    if (got <= 0) return false;
    out += got;
    n -= static_cast<std::size_t>(got);
    pos += static_cast<std::uint64_t>(got);
  }
  return true;
}

// Where a fault is: the file (or "<file>:<variable>"), what is read ("variable #2: "),
// and where the element starts.
struct Place {
  std::string file;
  std::string prefix;
  std::uint64_t element_pos = 0;
  bool compressed = false;
};

// The bytes of one top-level v5 element, its tag included, as read from the file
// (miMATRIX) or inflated from it (miCOMPRESSED: the tag and content of the matrix it
// holds), made available on demand from the start.
class ElementBytes {
 public:
  ElementBytes(int fd, bool big, std::uint64_t pos, std::uint32_t stored_bytes, bool compressed,
               Place place)
      : fd_(fd),
        big_(big),
        pos_(pos),
        stored_bytes_(stored_bytes),
        compressed_(compressed),
        place_(std::move(place)),
        limit_(compressed ? 8 : 8 + std::uint64_t{stored_bytes}) {}
  ~ElementBytes() {
    if (stream_open_) Zlib().InflateEnd(&stream_);
  }
  ElementBytes(const ElementBytes&) = delete;
  ElementBytes& operator=(const ElementBytes&) = delete;

  bool compressed() const { return compressed_; }
  std::uint32_t stored_bytes() const { return stored_bytes_; }
  std::uint64_t limit() const { return limit_; }
  // The compressed element's size once its matrix tag is known.
  void set_limit(std::uint64_t limit) { limit_ = limit; }
  const unsigned char* at(std::uint64_t offset) const { return buffer_.data() + offset; }
  std::uint32_t Word(std::uint64_t offset) const { return Load32(at(offset), big_); }
  std::vector<unsigned char> TakeBuffer() { return std::move(buffer_); }

  [[noreturn]] void Damaged(const std::string& what, std::uint64_t offset) const {
    std::string where;
    if (place_.compressed) {
      where = "at byte " + std::to_string(offset) + " of the variable inflated from byte " +
              std::to_string(place_.element_pos);
    } else {
      where = "at byte " + std::to_string(place_.element_pos + offset);
    }
    throw InputError(
        Located(place_.file, 0, place_.prefix + what + " (" + where + "): the file is damaged"));
  }

  // Bytes [offset, offset + n) of the element, `what` naming them in a message: refused
  // when the element is shorter, or its compressed data end before them.
  void Need(std::uint64_t offset, std::uint64_t n, const std::string& what) {
    if (offset > limit_ || n > limit_ - offset) {
      Damaged(what + " declares " + std::to_string(n) + " bytes where " +
                  std::to_string(limit_ > offset ? limit_ - offset : 0) + " remain",
              offset);
    }
    if (!Fill(offset + n)) {
      Damaged("the compressed data end after " + std::to_string(buffer_.size()) + " of the " +
                  std::to_string(limit_) + " bytes the variable declares",
              buffer_.size());
    }
  }

  // After the whole element has inflated: the zlib stream must end there.
  void RequireStreamEnd() {
    if (!compressed_) return;
    Need(0, limit_, "the variable");
    unsigned char extra = 0;
    while (!ended_) {
      const std::size_t produced = InflateInto(&extra, 1);
      if (produced > 0) {
        Damaged("the compressed data run on past the " + std::to_string(limit_) +
                    " bytes the variable declares",
                limit_);
      }
      if (!ended_ && exhausted_) {
        Damaged("the compressed data stop before the end of their zlib stream", limit_);
      }
    }
  }

 private:
  // The first n bytes available; false when the compressed stream ends before.
  bool Fill(std::uint64_t n) {
    if (n <= buffer_.size()) return true;
    if (!compressed_) {
      // Headers are read 256 bytes at a time, data at once (n was checked against the
      // element, and the element against the file).
      const std::uint64_t want = std::min<std::uint64_t>(limit_, std::max<std::uint64_t>(n, 256));
      const std::size_t have = buffer_.size();
      buffer_.resize(static_cast<std::size_t>(want));
      if (!ReadAt(fd_, pos_ + have, buffer_.data() + have, buffer_.size() - have)) {
        throw InputError(
            Located(place_.file, 0, "cannot read the file: " + std::string(std::strerror(errno))));
      }
      return true;
    }
    if (!stream_open_) Open();
    while (buffer_.size() < n) {
      if (ended_ || exhausted_) return false;
      // Grow with what has inflated (at most doubling), never past the need or the element.
      const std::uint64_t target =
          std::min<std::uint64_t>({n, limit_, std::max<std::uint64_t>(2 * buffer_.size(), 256)});
      const std::size_t have = buffer_.size();
      buffer_.resize(static_cast<std::size_t>(target));
      const std::size_t produced = InflateInto(buffer_.data() + have, buffer_.size() - have);
      buffer_.resize(have + produced);
    }
    return true;
  }

  void Open() {
    std::memset(&stream_, 0, sizeof stream_);
    if (Zlib().InflateInit(&stream_, ZLIB_VERSION, static_cast<int>(sizeof(z_stream))) != Z_OK) {
      throw InputError(Located(place_.file, 0, "cannot start zlib to inflate the variable"));
    }
    stream_open_ = true;
    input_.resize(std::min<std::size_t>(stored_bytes_, 65536));
  }

  // Inflates into out[0, n); returns how many bytes came. Sets ended_ at the end of the
  // zlib stream and exhausted_ when the element's compressed bytes are all used.
  std::size_t InflateInto(unsigned char* out, std::size_t n) {
    stream_.next_out = out;
    stream_.avail_out = static_cast<uInt>(n);
    while (stream_.avail_out > 0 && !ended_) {
      if (stream_.avail_in == 0) {
        const std::uint64_t left = stored_bytes_ - consumed_;
        if (left == 0) {
          exhausted_ = true;
          break;
        }
        const std::size_t chunk =
            static_cast<std::size_t>(std::min<std::uint64_t>(left, input_.size()));
        if (!ReadAt(fd_, pos_ + 8 + consumed_, input_.data(), chunk)) {
          throw InputError(Located(place_.file, 0,
                                   "cannot read the file: " + std::string(std::strerror(errno))));
        }
        consumed_ += chunk;
        stream_.next_in = input_.data();
        stream_.avail_in = static_cast<uInt>(chunk);
      }
      const int status = Zlib().Inflate(&stream_, Z_NO_FLUSH);
      if (status == Z_STREAM_END) {
        ended_ = true;
      } else if (status == Z_MEM_ERROR) {
        throw InputError(Located(place_.file, 0, "zlib ran out of memory inflating the variable"));
      } else if (status != Z_OK && status != Z_BUF_ERROR) {
        const std::uint64_t in_element = consumed_ - stream_.avail_in;
        throw InputError(Located(
            place_.file, 0,
            place_.prefix + "the compressed data are not a zlib stream (" +
                (stream_.msg ? stream_.msg : "zlib error " + std::to_string(status)) +
                ", at byte " + std::to_string(pos_ + 8 + in_element) + "): the file is damaged"));
      }
    }
    return n - stream_.avail_out;
  }

  int fd_;
  bool big_;
  std::uint64_t pos_;
  std::uint32_t stored_bytes_;
  bool compressed_;
  Place place_;
  std::uint64_t limit_;
  std::vector<unsigned char> buffer_;
  // Inflation.
  z_stream stream_{};
  bool stream_open_ = false;
  bool ended_ = false;
  bool exhausted_ = false;
  std::uint64_t consumed_ = 0;
  std::vector<unsigned char> input_;
};

// A data element's tag: its type, its size, where its data start and where the next
// element starts.
struct Tag {
  std::uint32_t type = 0;
  std::uint32_t bytes = 0;
  std::uint64_t data = 0;
  std::uint64_t next = 0;
};

// The tag at `offset`, in the long form or the small one (type and size packed in one
// word, up to 4 bytes of data in the next), its data checked against the element.
Tag ReadTag(ElementBytes& e, std::uint64_t offset, const std::string& what) {
  if (offset > e.limit() || e.limit() - offset < 8) {
    e.Damaged(
        "the variable (" + std::to_string(e.limit()) + " bytes) ends before its " + what + " tag",
        offset);
  }
  e.Need(offset, 8, "the " + what + " tag");
  const std::uint32_t word = e.Word(offset);
  Tag t;
  if ((word >> 16) != 0) {
    t.type = word & 0xffffu;
    t.bytes = word >> 16;
    t.data = offset + 4;
    t.next = offset + 8;
    if (t.bytes > 4) {
      e.Damaged("the " + what + " tag is a small element of " + std::to_string(t.bytes) +
                    " bytes, at most 4 fit",
                offset);
    }
    return t;
  }
  t.type = word;
  t.bytes = e.Word(offset + 4);
  t.data = offset + 8;
  t.next = t.data + Padded8(t.bytes);
  if (t.bytes > e.limit() - t.data) {
    e.Damaged("the " + what + " tag declares " + std::to_string(t.bytes) + " bytes where " +
                  std::to_string(e.limit() - t.data) + " remain",
              offset);
  }
  return t;
}

// A header element (dimensions, name, field names): within the header's cap, and read.
void NeedHeader(ElementBytes& e, const Tag& t, const std::string& what) {
  if (t.data + t.bytes > kMaxHeaderBytes) {
    e.Damaged("the " + what + " take " + std::to_string(t.bytes) +
                  " bytes, more than a variable's header may (" + std::to_string(kMaxHeaderBytes) +
                  ")",
              t.data);
  }
  e.Need(t.data, t.bytes, "the " + what);
}

// The header of the miMATRIX in `e`: array flags, dimensions, name (and, for a cell array
// or struct, that its declared elements fit). Returns where the data start.
std::uint64_t ReadMatrixHeader(ElementBytes& e, MatVariableInfo* info) {
  if (e.compressed()) {
    e.Need(0, 8, "the compressed matrix tag");
    const std::uint32_t type = e.Word(0);
    const std::uint32_t bytes = e.Word(4);
    if (type != kMiMatrix) {
      e.Damaged("the compressed data hold an element of type " + std::to_string(type) +
                    ", expected a matrix (14)",
                0);
    }
    if (bytes < kMinMatrixBytes) {
      e.Damaged("the compressed matrix element of " + std::to_string(bytes) +
                    " bytes is too short to hold its array flags, dimensions and name",
                0);
    }
    // Deflate packs at most 1032 bytes into one (258-byte matches of 2 bits): a matrix
    // declared larger than its compressed bytes can hold is refused before it inflates.
    const std::uint64_t most = kMaxInflateRatio * std::uint64_t{e.stored_bytes()} + 64;
    if (8 + std::uint64_t{bytes} > most) {
      e.Damaged("the compressed matrix declares " + std::to_string(bytes) +
                    " bytes, more than its " + std::to_string(e.stored_bytes()) +
                    " compressed bytes inflate to (at most " + std::to_string(most) + ")",
                0);
    }
    e.set_limit(8 + std::uint64_t{bytes});
  }
  const Tag flags = ReadTag(e, 8, "array flags");
  if (flags.type != kMiUint32 || flags.bytes != 8) {
    e.Damaged("the array flags are an element of type " + std::to_string(flags.type) + " and " +
                  std::to_string(flags.bytes) + " bytes, expected uint32 (6) and 8",
              8);
  }
  e.Need(flags.data, 8, "the array flags");
  const std::uint32_t word = e.Word(flags.data);
  info->mat_class = static_cast<int>(word & 0xffu);
  info->complex = (word & kComplexFlag) != 0;
  info->logical = (word & kLogicalFlag) != 0;
  std::uint64_t at = flags.next;
  if (info->mat_class != kMatOpaque) {  // an opaque object has no dimensions
    const Tag dims = ReadTag(e, at, "dimensions");
    if (dims.type != kMiInt32 || dims.bytes % 4 != 0 || dims.bytes == 0) {
      e.Damaged("the dimensions are an element of type " + std::to_string(dims.type) + " and " +
                    std::to_string(dims.bytes) + " bytes, expected int32 (5) and 4 per dimension",
                at);
    }
    NeedHeader(e, dims, "dimensions");
    for (std::uint64_t k = 0; k < dims.bytes / 4; ++k) {
      const auto d = static_cast<std::int32_t>(e.Word(dims.data + 4 * k));
      if (d < 0)
        e.Damaged("dimension " + std::to_string(k + 1) + " is negative", dims.data + 4 * k);
      info->dims.push_back(static_cast<std::uint64_t>(d));
    }
    at = dims.next;
  }
  const Tag name = ReadTag(e, at, "name");
  if (name.type != kMiInt8) {
    e.Damaged("the name is an element of type " + std::to_string(name.type) + ", expected int8 (1)",
              at);
  }
  NeedHeader(e, name, "name");
  const char* text = reinterpret_cast<const char*>(e.at(name.data));
  info->name.assign(text, strnlen(text, name.bytes));
  at = name.next;

  if (info->mat_class == kMatCell || info->mat_class == kMatStruct) {
    // Each element (of each field) is an element of its own, at least a tag of 8 bytes.
    double fields = 1.0;
    if (info->mat_class == kMatStruct) {
      const Tag length = ReadTag(e, at, "field-name length");
      if (length.type != kMiInt32 || length.bytes != 4) {
        e.Damaged("the field-name length is not one int32", at);
      }
      e.Need(length.data, 4, "the field-name length");
      const std::uint32_t name_length = e.Word(length.data);
      at = length.next;
      const Tag names = ReadTag(e, at, "field names");
      if (names.type != kMiInt8) e.Damaged("the field names are not int8 (1)", at);
      fields = name_length == 0 ? 0.0 : static_cast<double>(names.bytes / name_length);
      at = names.next;
    }
    double parts = fields;
    for (std::uint64_t d : info->dims) parts *= static_cast<double>(d);
    const std::uint64_t room = e.limit() > at ? e.limit() - at : 0;
    if (parts > static_cast<double>(room) / 8.0) {
      e.Damaged(std::string("the ") + (info->mat_class == kMatCell ? "cell array" : "struct") +
                    " declares " + std::to_string(static_cast<long long>(std::min(parts, 9e18))) +
                    " elements in " + std::to_string(room) + " bytes",
                at);
    }
  }
  return at;
}

std::string CannotOpen(const std::string& path) {
  return Located(path, 0, std::string("cannot open the file: ") + std::strerror(errno));
}

[[noreturn]] void NotMatlab(const std::string& path) {
  throw InputError(Located(path, 0, "not a MATLAB file (expected a v4, v5 or v7.3 .mat file)"));
}

}  // namespace

const char* MatClassName(int mat_class) {
  static const char* const kNames[] = {
      "empty",  "cell",   "struct",          "object", "char",   "sparse", "double",
      "single", "int8",   "uint8",           "int16",  "uint16", "int32",  "uint32",
      "int64",  "uint64", "function handle", "opaque"};
  if (mat_class < 0 || mat_class > kMatOpaque) return "unknown";
  return kNames[mat_class];
}

std::string MatVariableInfo::Describe() const {
  std::string text;
  for (std::size_t k = 0; k < dims.size(); ++k) text += (k ? "x" : "") + std::to_string(dims[k]);
  std::string out = "'" + name + "' (" + text + " ";
  if (complex) out += "complex ";
  out += logical ? "logical" : MatClassName(mat_class);
  return out + ")";
}

bool MatVariableInfo::IsRealMatrix() const {
  return IsNumericClass(mat_class) && !complex && !logical && dims.size() == 2 && dims[0] >= 1 &&
         dims[1] >= 1;
}

MatMatrix MatMatrix::FromDoubles(std::size_t rows, std::size_t cols,
                                 const std::vector<double>& values) {
  std::vector<unsigned char> bytes(values.size() * sizeof(double));
  if (!values.empty()) std::memcpy(bytes.data(), values.data(), bytes.size());
  return MatMatrix(rows, cols, std::move(bytes), 0, &Convert<double, double>);
}

MatFile::MatFile(const std::string& path) : path_(path) {
  fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd_ < 0) throw InputError(CannotOpen(path));
  struct stat info;
  if (::fstat(fd_, &info) != 0) {
    const std::string message = CannotOpen(path);
    ::close(fd_);
    throw InputError(message);
  }
  size_ = static_cast<std::uint64_t>(info.st_size);
  try {
    unsigned char header[128];
    const bool v5 =
        size_ >= 128 && ReadAt(fd_, 0, header, sizeof header) &&
        ((header[126] == 'I' && header[127] == 'M') || (header[126] == 'M' && header[127] == 'I'));
    if (!v5) {
      if (size_ == 0) NotMatlab(path_);
      format_ = MatFormat::kV4;
      ListV4();
      return;
    }
    const bool big = header[126] == 'M';
    swap_ = big != HostIsBigEndian();
    const unsigned version =
        big ? header[124] * 256u + header[125] : header[125] * 256u + header[124];
    if (version == 0x0200) {
      format_ = MatFormat::kV73;  // HDF5, read through matio
      return;
    }
    if (version != 0x0100) {
      char text[80];
      std::snprintf(text, sizeof text,
                    "the header's version is 0x%04x, expected 0x0100 (v5 to v7) or 0x0200 (v7.3)",
                    version);
      throw InputError(
          Located(path_, 0, std::string(text) + " (at byte 124): the file is damaged"));
    }
    format_ = MatFormat::kV5;
    ListV5();
  } catch (...) {
    ::close(fd_);
    fd_ = -1;
    throw;
  }
}

MatFile::~MatFile() {
  if (fd_ >= 0) ::close(fd_);
}

void MatFile::ListV5() {
  const bool big = swap_ != HostIsBigEndian();
  std::uint64_t pos = 128;
  for (int index = 1; size_ - pos >= 8; ++index) {
    const std::string where = "variable #" + std::to_string(index);
    unsigned char tag[8];
    if (!ReadAt(fd_, pos, tag, 8)) throw InputError(CannotOpen(path_));
    const std::uint32_t type = Load32(tag, big);
    const std::uint32_t bytes = Load32(tag + 4, big);
    auto damaged = [&](const std::string& what) {
      throw InputError(Located(
          path_, 0, where + what + " (at byte " + std::to_string(pos) + "): the file is damaged"));
    };
    if (type != kMiMatrix && type != kMiCompressed) {
      damaged(" is an element of type " + std::to_string(type) +
              ", expected a matrix (14) or a compressed one (15)");
    }
    if (bytes > size_ - pos - 8) {
      damaged(" declares " + std::to_string(bytes) + " bytes where " +
              std::to_string(size_ - pos - 8) + " remain");
    }
    if (type == kMiMatrix && bytes < kMinMatrixBytes) {
      damaged(" is a matrix element of " + std::to_string(bytes) +
              " bytes, too short to hold its array flags, dimensions and name");
    }
    Entry entry;
    entry.pos = pos;
    entry.bytes = bytes;
    entry.compressed = type == kMiCompressed;
    ElementBytes e(fd_, big, pos, bytes, entry.compressed,
                   Place{path_, where + ": ", pos, entry.compressed});
    MatVariableInfo info;
    ReadMatrixHeader(e, &info);
    variables_.push_back(std::move(info));
    entries_.push_back(entry);
    pos += 8 + std::uint64_t{bytes};
  }
}

MatMatrix MatFile::Read(std::size_t index) const {
  const MatVariableInfo& info = variables_.at(index);
  if (!info.IsRealMatrix()) {
    throw InputError(Located(path_ + ":" + info.name, 0,
                             "variable " + info.Describe() + " is not a real numeric matrix"));
  }
  if (format_ == MatFormat::kV4) return ReadV4(index);
  const Entry& entry = entries_[index];
  const bool big = swap_ != HostIsBigEndian();
  ElementBytes e(fd_, big, entry.pos, entry.bytes, entry.compressed,
                 Place{path_ + ":" + info.name, "", entry.pos, entry.compressed});
  MatVariableInfo again;
  const std::uint64_t at = ReadMatrixHeader(e, &again);
  const Tag real = ReadTag(e, at, "real part");
  const std::size_t size = MiTypeSize(real.type);
  if (size == 0) {
    e.Damaged(
        "the real part is an element of type " + std::to_string(real.type) + ", not of numbers",
        at);
  }
  const std::uint64_t rows = info.dims[0];
  const std::uint64_t cols = info.dims[1];
  // Both below 2^31: the product fits; the bytes then fit the element, checked by ReadTag.
  const std::uint64_t count = rows * cols;
  if (real.bytes / size != count || real.bytes % size != 0) {
    e.Damaged("the real part holds " + std::to_string(real.bytes) + " bytes, not the " +
                  std::to_string(count) + " x " + std::to_string(size) + " of " +
                  std::to_string(rows) + "x" + std::to_string(cols) + " " + MiTypeName(real.type) +
                  " elements",
              at);
  }
  const MatMatrix::Converter convert = ConverterFor(real.type, info.mat_class);
  if (convert == nullptr) {
    e.Damaged(std::string("the real part stores ") + MiTypeName(real.type) + " values in a " +
                  MatClassName(info.mat_class) + " variable, which MATLAB does not write",
              at);
  }
  e.Need(real.data, real.bytes, "the real part");
  e.RequireStreamEnd();
  std::vector<unsigned char> bytes = e.TakeBuffer();
  if (swap_) SwapBytes(bytes.data() + real.data, static_cast<std::size_t>(count), size);
  return MatMatrix(static_cast<std::size_t>(rows), static_cast<std::size_t>(cols), std::move(bytes),
                   static_cast<std::size_t>(real.data), convert);
}

// v4: matrices of a 20-byte header (type MOPT as M*1000 + O*100 + P*10 + T, rows,
// columns, imaginary flag, name length with its NUL), the name, the real and imaginary
// data. M is the byte order (0 little-endian, 1 big-endian IEEE; 2-4 VAX and Cray formats
// are not read), P the stored type, T 0 numeric, 1 text, 2 sparse.
namespace {

constexpr std::uint32_t kV4Sizes[] = {8, 4, 4, 2, 2, 1};  // double single int32 int16 uint16 uint8
constexpr int kV4Classes[] = {kMatDouble, kMatSingle, kMatInt32, kMatInt16, kMatUint16, kMatUint8};
constexpr std::uint32_t kV4MiTypes[] = {kMiDouble, kMiSingle, kMiInt32,
                                        kMiInt16,  kMiUint16, kMiUint8};

bool IsV4Type(std::uint32_t type, bool big) {
  return type <= 1052 && type / 1000 == (big ? 1u : 0u) && (type / 100) % 10 == 0 &&
         (type / 10) % 10 <= 5 && type % 10 <= 2;
}

}  // namespace

void MatFile::ListV4() {
  std::uint64_t pos = 0;
  for (int index = 1; pos < size_; ++index) {
    const std::string where = "matrix #" + std::to_string(index);
    auto damaged = [&](const std::string& what, std::uint64_t at) {
      throw InputError(Located(
          path_, 0, where + what + " (at byte " + std::to_string(at) + "): the file is damaged"));
    };
    unsigned char header[20];
    if (size_ - pos < 20 || !ReadAt(fd_, pos, header, 20)) {
      if (index == 1) NotMatlab(path_);
      damaged(": the " + std::to_string(size_ - pos) +
                  " bytes after the last matrix are too few for a header",
              pos);
    }
    bool big = false;
    std::uint32_t type = Load32(header, false);
    if (!IsV4Type(type, false)) {
      big = true;
      type = Load32(header, true);
      if (!IsV4Type(type, true)) {
        if (index == 1) NotMatlab(path_);
        damaged(": the type word is not a v4 matrix type (0000 to 1052)", pos);
      }
    }
    const std::uint64_t rows = Load32(header + 4, big);
    const std::uint64_t cols = Load32(header + 8, big);
    const bool complex = Load32(header + 12, big) != 0;
    const std::uint32_t name_bytes = Load32(header + 16, big);
    if (name_bytes > size_ - pos - 20) {
      damaged(": the name length declares " + std::to_string(name_bytes) + " bytes where " +
                  std::to_string(size_ - pos - 20) + " remain",
              pos + 16);
    }
    std::string name(name_bytes, '\0');
    if (name_bytes > 0 &&
        !ReadAt(fd_, pos + 20, reinterpret_cast<unsigned char*>(&name[0]), name_bytes)) {
      throw InputError(CannotOpen(path_));
    }
    name.resize(strnlen(name.c_str(), name.size()));
    const std::uint32_t precision = (type / 10) % 10;
    const std::uint32_t kind = type % 10;
    pos += 20 + std::uint64_t{name_bytes};
    // rows, cols < 2^32 and 16 bytes per element at most: the product fits in a double
    // exactly enough to compare, and in 64 bits once below the file's size.
    const double data = static_cast<double>(rows) * static_cast<double>(cols) *
                        kV4Sizes[precision] * (complex ? 2.0 : 1.0);
    if (data > static_cast<double>(size_ - pos)) {
      damaged("'s data of " + std::to_string(rows) + " x " + std::to_string(cols) +
                  " elements is longer than the " + std::to_string(size_ - pos) +
                  " bytes that remain",
              pos);
    }
    MatVariableInfo info;
    info.name = std::move(name);
    info.mat_class = kind == 1 ? kMatChar : kind == 2 ? kMatSparse : kV4Classes[precision];
    info.dims = {rows, cols};
    info.complex = complex;
    Entry entry;
    entry.pos = pos;
    entry.v4_precision = precision;
    variables_.push_back(std::move(info));
    entries_.push_back(entry);
    v4_swap_.push_back(big != HostIsBigEndian());
    pos += static_cast<std::uint64_t>(data);
  }
}

MatMatrix MatFile::ReadV4(std::size_t index) const {
  const MatVariableInfo& info = variables_[index];
  const Entry& entry = entries_[index];
  const std::size_t size = kV4Sizes[entry.v4_precision];
  const std::size_t count = static_cast<std::size_t>(info.dims[0] * info.dims[1]);
  std::vector<unsigned char> bytes(count * size);  // checked against the file by ListV4
  if (!ReadAt(fd_, entry.pos, bytes.data(), bytes.size())) throw InputError(CannotOpen(path_));
  if (v4_swap_[index]) SwapBytes(bytes.data(), count, size);
  return MatMatrix(static_cast<std::size_t>(info.dims[0]), static_cast<std::size_t>(info.dims[1]),
                   std::move(bytes), 0,
                   ConverterFor(kV4MiTypes[entry.v4_precision], info.mat_class));
}

}  // namespace mlid::internal
