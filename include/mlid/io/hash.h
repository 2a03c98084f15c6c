// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_IO_HASH_H_
#define MLID_IO_HASH_H_

#include <cstddef>
#include <cstdint>
#include <string>

namespace mlid {

/// SHA-256 (FIPS 180-4) computed incrementally: the fingerprint that result files and
/// derivative sets record of every input they were made from. Implemented in mlid (no
/// cryptography library): on x86-64 processors with the SHA extensions the compression
/// runs on them (chosen at run time by CPUID), elsewhere on the portable code of the
/// standard; both give the same digest.
class Sha256 {
 public:
  /// Which compression function to use. kAutomatic takes the SHA extensions when the
  /// processor has them; kPortable forces the portable code (tests compare the two).
  enum class Implementation { kAutomatic, kPortable };

  explicit Sha256(Implementation implementation = Implementation::kAutomatic);
  /// Appends `size` bytes to the message.
  void Update(const void* bytes, size_t size);
  /// Pads the message and returns its digest as 64 lower-case hex digits. Call once.
  std::string HexDigest();
  /// True when kAutomatic runs on the processor's SHA extensions.
  static bool HardwareAccelerated();

 private:
  void (*compress_)(uint32_t* state, const unsigned char* blocks, size_t count);
  uint32_t state_[8];
  unsigned char buffer_[64];
  size_t buffered_ = 0;
  uint64_t length_ = 0;
};

/// SHA-256 of `size` bytes as 64 lower-case hex digits.
std::string Sha256OfBytes(const void* bytes, size_t size);

/// SHA-256 of a file's bytes as 64 lower-case hex digits. Throws InputError naming
/// `path` when the file cannot be read.
std::string Sha256OfFile(const std::string& path);

}  // namespace mlid

#endif  // MLID_IO_HASH_H_
