// SPDX-License-Identifier: Apache-2.0
// Every reader refuses a path that is not a regular file (src/io/input_file.cc), by name,
// before it opens it.
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "mlid/aerodb/aero_database.h"
#include "mlid/aerodb/daveml.h"
#include "mlid/aerodb/jsbsim.h"
#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/aircraft/flight_case.h"
#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/io/ascii_reader.h"
#include "mlid/io/csv_reader.h"
#include "mlid/io/hash.h"
#include "mlid/io/mat_reader.h"
#include "mlid/model_file.h"
#include "mlid/simulation_case.h"
#include "test_files.h"

namespace mlid {
namespace {

using Reader = std::function<void(const std::string&)>;

// Every reader that opens a file by path, by the role the message names.
std::vector<std::pair<std::string, Reader>> Readers() {
  AsciiReadOptions ascii;
  ascii.columns = {{2, "alpha", "rad"}};
  MatReadOptions mat;
  mat.columns = {{2, "alpha", "rad"}};
  return {
      {"record", [](const std::string& p) { ReadCsvRecord(p); }},
      {"record", [ascii](const std::string& p) { ReadAsciiRecord(p, ascii); }},
      {"record", [mat](const std::string& p) { ReadMatRecord(p, mat); }},
      {"model file", [](const std::string& p) { LoadModelFile(p); }},
      {"case file", [](const std::string& p) { LoadCaseFile(p); }},
      {"case file", [](const std::string& p) { CaseDerivativeSetPath(p); }},
      {"simulation file", [](const std::string& p) { LoadSimulationCase(p); }},
      {"flight file", [](const std::string& p) { aircraft::LoadFlightCase(p); }},
      {"file", [](const std::string& p) { aircraft::IsFlightCaseFile(p); }},
      {"aero-database manifest", [](const std::string& p) { LoadAeroDatabaseManifest(p); }},
      {"derivative-set file", [](const std::string& p) { aircraft::LoadDerivativeSetFile(p); }},
      {"derivative-set mapping file",
       [](const std::string& p) { aircraft::LoadDerivativeSetMapping(p); }},
      {"XML file", [](const std::string& p) { DaveModel::ReadFile(p); }},
      {"XML file", [](const std::string& p) { JsbsimAeroModel::ReadFile(p, {}); }},
      {"file to hash", [](const std::string& p) { Sha256OfFile(p); }},
  };
}

std::string ErrorOf(const Reader& read, const std::string& path) {
  try {
    read(path);
  } catch (const InputError& e) {
    return e.what();
  } catch (const std::exception& e) {
    return std::string("not an InputError: ") + e.what();
  }
  return "no error";
}

// Before: "internal error: basic_string::_M_create" (a directory's size read as 2^63),
// "model file has no [outputs] section" (a directory read as empty text).
TEST(InputFile, ADirectoryIsRefusedByName) {
  const std::string dir = testing_files::TestDirectory("mlid_input_file_test");
  for (const auto& [what, read] : Readers()) {
    const std::string message = ErrorOf(read, dir);
    EXPECT_EQ(message, dir + ": cannot read the " + what + ": it is a directory");
  }
}

// Before: "cannot open the record: Illegal seek", or a reader blocked on the FIFO.
TEST(InputFile, AFifoIsRefusedWithoutOpeningIt) {
  const std::string fifo = testing_files::TestDirectory("mlid_input_file_test") + "/pipe";
  ASSERT_EQ(mkfifo(fifo.c_str(), 0600), 0);
  for (const auto& [what, read] : Readers()) {
    const std::string message = ErrorOf(read, fifo);
    EXPECT_EQ(message, fifo + ": cannot read the " + what + ": it is not a regular file (a FIFO)");
  }
}

// A path that does not exist still gets each reader's own "cannot open" message.
TEST(InputFile, AMissingFileIsLeftToTheReader) {
  const std::string missing = testing_files::TestDirectory("mlid_input_file_test") + "/none.toml";
  for (const auto& [what, read] : Readers()) {
    const std::string message = ErrorOf(read, missing);
    EXPECT_NE(message.find("none.toml"), std::string::npos) << what << ": " << message;
    EXPECT_EQ(message.find("regular file"), std::string::npos) << what << ": " << message;
    EXPECT_EQ(message.find("not an InputError"), std::string::npos) << what << ": " << message;
  }
}

}  // namespace
}  // namespace mlid
