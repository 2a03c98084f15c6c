// SPDX-License-Identifier: Apache-2.0
// The CSV record reader on any bytes, with the default and a ';' separator.
#include "fuzz_input.h"
#include "mlid/io/csv_reader.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace mlid;
  const std::string path = fuzz::ScratchFile(fuzz::Text(data, size), ".csv");
  fuzz::Refused([&] { ReadCsvRecord(path); });
  CsvReadOptions semicolon;
  semicolon.separator = ';';
  return fuzz::Refused([&] { ReadCsvSegments(path, semicolon); });
}
