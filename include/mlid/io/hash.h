// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_IO_HASH_H_
#define MLID_IO_HASH_H_

#include <string>

namespace mlid {

/// SHA-256 (FIPS 180-4) of a file's bytes as 64 lower-case hex digits, through
/// OpenSSL's EVP interface: the fingerprint that result files and derivative sets
/// record of every input they were made from. Throws InputError naming `path` when
/// the file cannot be read, and when OpenSSL offers no SHA-256.
std::string Sha256OfFile(const std::string& path);

}  // namespace mlid

#endif  // MLID_IO_HASH_H_
