// SPDX-License-Identifier: Apache-2.0
// SHA-256 (FIPS 180-4), written here so that provenance needs no cryptography library:
// OpenSSL's start-up alone cost more than the whole result writing is allowed (issue 11).
// Two compression functions: the portable one of the standard, and one on the x86 SHA
// extensions (about six times faster: the HFB-320 record's 181 kB hash in about 0.1 ms),
// chosen once at run time by CPUID, so that the package's default flags suffice.
#include "mlid/io/hash.h"

#include <algorithm>
#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstring>

#include "io/input_file.h"
#include "mlid/error.h"

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#include <cpuid.h>
#include <immintrin.h>
#define MLID_SHA_NI 1
#endif

namespace mlid {
namespace {

constexpr uint32_t kRoundConstants[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2};

constexpr uint32_t kInitialState[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a,
                                       0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};

inline uint32_t RotateRight(uint32_t x, int n) { return (x >> n) | (x << (32 - n)); }

// FIPS 180-4 §6.2.2 on `blocks` consecutive 64-byte blocks.
void CompressPortable(uint32_t state[8], const unsigned char* data, size_t blocks) {
  for (size_t b = 0; b < blocks; ++b, data += 64) {
    uint32_t w[64];
    for (int t = 0; t < 16; ++t) {
      w[t] = (uint32_t{data[4 * t]} << 24) | (uint32_t{data[4 * t + 1]} << 16) |
             (uint32_t{data[4 * t + 2]} << 8) | uint32_t{data[4 * t + 3]};
    }
    for (int t = 16; t < 64; ++t) {
      const uint32_t s0 = RotateRight(w[t - 15], 7) ^ RotateRight(w[t - 15], 18) ^ (w[t - 15] >> 3);
      const uint32_t s1 = RotateRight(w[t - 2], 17) ^ RotateRight(w[t - 2], 19) ^ (w[t - 2] >> 10);
      w[t] = w[t - 16] + s0 + w[t - 7] + s1;
    }
    uint32_t a = state[0], bb = state[1], c = state[2], d = state[3];
    uint32_t e = state[4], f = state[5], g = state[6], h = state[7];
    for (int t = 0; t < 64; ++t) {
      const uint32_t s1 = RotateRight(e, 6) ^ RotateRight(e, 11) ^ RotateRight(e, 25);
      const uint32_t choice = (e & f) ^ (~e & g);
      const uint32_t t1 = h + s1 + choice + kRoundConstants[t] + w[t];
      const uint32_t s0 = RotateRight(a, 2) ^ RotateRight(a, 13) ^ RotateRight(a, 22);
      const uint32_t majority = (a & bb) ^ (a & c) ^ (bb & c);
      const uint32_t t2 = s0 + majority;
      h = g;
      g = f;
      f = e;
      e = d + t1;
      d = c;
      c = bb;
      bb = a;
      a = t1 + t2;
    }
    state[0] += a;
    state[1] += bb;
    state[2] += c;
    state[3] += d;
    state[4] += e;
    state[5] += f;
    state[6] += g;
    state[7] += h;
  }
}

#ifdef MLID_SHA_NI
// The same on the SHA extensions. The instructions keep the state as the two halves
// (a, b, e, f) and (c, d, g, h); each sha256rnds2 does two rounds, each group of four
// message words is formed from the four before by sha256msg1/msg2 (FIPS 180-4 (6.2)).
__attribute__((target("sha,sse4.1,ssse3"))) void CompressShaNi(uint32_t state[8],
                                                               const unsigned char* data,
                                                               size_t blocks) {
  const __m128i byte_swap = _mm_set_epi64x(0x0c0d0e0f08090a0bULL, 0x0405060700010203ULL);
  __m128i dcba = _mm_loadu_si128(reinterpret_cast<const __m128i*>(state));
  __m128i hgfe = _mm_loadu_si128(reinterpret_cast<const __m128i*>(state + 4));
  const __m128i cdab = _mm_shuffle_epi32(dcba, 0xB1);
  const __m128i efgh = _mm_shuffle_epi32(hgfe, 0x1B);
  __m128i abef = _mm_alignr_epi8(cdab, efgh, 8);
  __m128i cdgh = _mm_blend_epi16(efgh, cdab, 0xF0);
  for (size_t b = 0; b < blocks; ++b, data += 64) {
    const __m128i abef_before = abef;
    const __m128i cdgh_before = cdgh;
    __m128i w[16];
    for (int k = 0; k < 16; ++k) {
      if (k < 4) {
        w[k] = _mm_shuffle_epi8(_mm_loadu_si128(reinterpret_cast<const __m128i*>(data + 16 * k)),
                                byte_swap);
      } else {
        const __m128i partial = _mm_add_epi32(_mm_sha256msg1_epu32(w[k - 4], w[k - 3]),
                                              _mm_alignr_epi8(w[k - 1], w[k - 2], 4));
        w[k] = _mm_sha256msg2_epu32(partial, w[k - 1]);
      }
      __m128i message = _mm_add_epi32(
          w[k], _mm_loadu_si128(reinterpret_cast<const __m128i*>(kRoundConstants + 4 * k)));
      cdgh = _mm_sha256rnds2_epu32(cdgh, abef, message);
      message = _mm_shuffle_epi32(message, 0x0E);
      abef = _mm_sha256rnds2_epu32(abef, cdgh, message);
    }
    abef = _mm_add_epi32(abef, abef_before);
    cdgh = _mm_add_epi32(cdgh, cdgh_before);
  }
  const __m128i feba = _mm_shuffle_epi32(abef, 0x1B);
  const __m128i dchg = _mm_shuffle_epi32(cdgh, 0xB1);
  dcba = _mm_blend_epi16(feba, dchg, 0xF0);
  hgfe = _mm_alignr_epi8(dchg, feba, 8);
  _mm_storeu_si128(reinterpret_cast<__m128i*>(state), dcba);
  _mm_storeu_si128(reinterpret_cast<__m128i*>(state + 4), hgfe);
}

bool CpuHasShaExtensions() {
  unsigned eax = 0, ebx = 0, ecx = 0, edx = 0;
  if (!__get_cpuid(1, &eax, &ebx, &ecx, &edx)) return false;
  const bool ssse3 = (ecx & (1u << 9)) != 0;
  const bool sse41 = (ecx & (1u << 19)) != 0;
  if (!__get_cpuid_count(7, 0, &eax, &ebx, &ecx, &edx)) return false;
  const bool sha = (ebx & (1u << 29)) != 0;
  return ssse3 && sse41 && sha;
}
#endif

using CompressFunction = void (*)(uint32_t*, const unsigned char*, size_t);

CompressFunction ChooseCompress(Sha256::Implementation implementation) {
#ifdef MLID_SHA_NI
  static const bool sha_ni = CpuHasShaExtensions();
  if (implementation != Sha256::Implementation::kPortable && sha_ni) return &CompressShaNi;
#endif
  (void)implementation;
  return &CompressPortable;
}

}  // namespace

Sha256::Sha256(Implementation implementation) : compress_(ChooseCompress(implementation)) {
  std::memcpy(state_, kInitialState, sizeof(state_));
}

bool Sha256::HardwareAccelerated() {
#ifdef MLID_SHA_NI
  return ChooseCompress(Implementation::kAutomatic) == &CompressShaNi;
#else
  return false;
#endif
}

void Sha256::Update(const void* bytes, size_t size) {
  const unsigned char* data = static_cast<const unsigned char*>(bytes);
  length_ += size;
  const CompressFunction compress = compress_;
  if (buffered_ > 0) {
    const size_t take = std::min(size, sizeof(buffer_) - buffered_);
    std::memcpy(buffer_ + buffered_, data, take);
    buffered_ += take;
    data += take;
    size -= take;
    if (buffered_ < sizeof(buffer_)) return;
    compress(state_, buffer_, 1);
    buffered_ = 0;
  }
  const size_t blocks = size / 64;
  if (blocks > 0) compress(state_, data, blocks);
  data += 64 * blocks;
  size -= 64 * blocks;
  std::memcpy(buffer_, data, size);
  buffered_ = size;
}

std::string Sha256::HexDigest() {
  // Padding (FIPS 180-4 §5.1.1): 0x80, zeros to 56 mod 64, the length in bits big-endian.
  const uint64_t bits = static_cast<uint64_t>(length_) * 8;
  unsigned char tail[72] = {0x80};
  const size_t pad = (buffered_ < 56 ? 56 : 120) - buffered_;
  for (int i = 0; i < 8; ++i) tail[pad + i] = static_cast<unsigned char>(bits >> (56 - 8 * i));
  Update(tail, pad + 8);
  static const char kHex[] = "0123456789abcdef";
  std::string hex(64, '0');
  for (int i = 0; i < 8; ++i) {
    for (int j = 0; j < 4; ++j) {
      const unsigned byte = (state_[i] >> (24 - 8 * j)) & 0xffu;
      hex[8 * i + 2 * j] = kHex[byte >> 4];
      hex[8 * i + 2 * j + 1] = kHex[byte & 0xfu];
    }
  }
  return hex;
}

std::string Sha256OfBytes(const void* bytes, size_t size) {
  Sha256 hash;
  hash.Update(bytes, size);
  return hash.HexDigest();
}

std::string Sha256OfFile(const std::string& path) {
  internal::RequireRegularFile(path, "file to hash");
  std::FILE* in = std::fopen(path.c_str(), "rb");
  if (in == nullptr) {
    throw InputError("cannot read '" + path + "' to hash it: " + std::strerror(errno));
  }
  Sha256 hash;
  unsigned char buffer[1 << 16];
  size_t got = 0;
  while ((got = std::fread(buffer, 1, sizeof(buffer), in)) > 0) hash.Update(buffer, got);
  const bool failed = std::ferror(in) != 0;
  std::fclose(in);
  if (failed) throw InputError("cannot read '" + path + "' to hash it");
  return hash.HexDigest();
}

}  // namespace mlid
