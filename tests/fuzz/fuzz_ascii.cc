// SPDX-License-Identifier: Apache-2.0
// The whitespace ASCII reader with a column map taken from the input: its first line is
// "time_column skip_lines column column ..." (each a small integer), the rest is the file.
#include <sstream>

#include "fuzz_input.h"
#include "mlid/io/ascii_reader.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace mlid;
  const std::string text = fuzz::Text(data, size);
  const size_t eol = text.find('\n');
  if (eol == std::string::npos) return 0;
  std::istringstream map(text.substr(0, eol));
  AsciiReadOptions options;
  map >> options.time_column >> options.skip_lines;
  int column = 0;
  for (int i = 0; i < 8 && map >> column; ++i) {
    options.columns.push_back({column, "c" + std::to_string(i), i % 2 ? "deg" : "rad/s"});
  }
  options.split_at_time_jumps = !options.columns.empty() && options.columns.size() % 2 == 0;
  const std::string path = fuzz::ScratchFile(text.substr(eol + 1), ".asc");
  return fuzz::Refused([&] { ReadAsciiSegments(path, options); });
}
