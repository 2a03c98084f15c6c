// SPDX-License-Identifier: Apache-2.0
// Private helpers shared by the text record readers (CSV and whitespace ASCII).
#ifndef MLID_SRC_IO_TEXT_INPUT_H_
#define MLID_SRC_IO_TEXT_INPUT_H_

#include <string>
#include <string_view>

namespace mlid::internal {

/// The whole file in one read, without a leading UTF-8 byte-order mark (editors on
/// Windows write one, and it would become part of the first channel's name: "\ufefftime").
/// Throws InputError naming the file when it is not a regular file or cannot be read.
std::string ReadWholeFile(const std::string& path);

/// The first of `candidates` that occurs in `line`, or '\0': a row that did not split
/// but holds a ';' or a tab was most likely written with another separator.
char FindSeparator(std::string_view line, std::string_view candidates);

/// How a separator is written in messages and in a case file: "';'", "tab", "','".
std::string SeparatorName(char separator);

/// Parses one whole field as a finite double (a leading '+' allowed). On failure
/// returns false with *why saying what was found.
bool ParseNumber(std::string_view s, double* value, std::string* why);

}  // namespace mlid::internal

#endif  // MLID_SRC_IO_TEXT_INPUT_H_
