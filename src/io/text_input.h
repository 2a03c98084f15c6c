// SPDX-License-Identifier: Apache-2.0
// Private helpers shared by the text record readers (CSV and whitespace ASCII).
#ifndef MLID_SRC_IO_TEXT_INPUT_H_
#define MLID_SRC_IO_TEXT_INPUT_H_

#include <string>
#include <string_view>

namespace mlid::internal {

/// The whole file in one read; throws InputError naming the file when it is not a regular
/// file or cannot be read.
std::string ReadWholeFile(const std::string& path);

/// Parses one whole field as a finite double (a leading '+' allowed). On failure
/// returns false with *why saying what was found.
bool ParseNumber(std::string_view s, double* value, std::string* why);

}  // namespace mlid::internal

#endif  // MLID_SRC_IO_TEXT_INPUT_H_
