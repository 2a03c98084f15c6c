// SPDX-License-Identifier: Apache-2.0
// The JSBSim and DAVE-ML schemas and examples of ../shared/schemas, which are not shipped:
// a test that needs them is skipped when they are missing, and fails instead when
// MLID_REQUIRE_REFERENCE_DATA is set (as in CI).
#ifndef MLID_TESTS_SHARED_SCHEMAS_H_
#define MLID_TESTS_SHARED_SCHEMAS_H_

#include <gtest/gtest.h>

#include <filesystem>
#include <string>

namespace mlid::testing_files {

inline std::string SharedSchemasDirectory() {
  return std::string(MLID_SOURCE_DIR) + "/../shared/schemas";
}

inline bool SharedSchemasPresent() {
  const std::string dir = SharedSchemasDirectory();
  return std::filesystem::exists(dir + "/jsbsim/JSBSim.xsd") &&
         std::filesystem::exists(dir + "/daveml/DAVEfunc.dtd");
}

}  // namespace mlid::testing_files

// First statement of a test that reads ../shared/schemas.
#define MLID_REQUIRE_SHARED_SCHEMAS()                                                     \
  do {                                                                                    \
    if (!::mlid::testing_files::SharedSchemasPresent()) {                                 \
      if (MLID_REQUIRE_REFERENCE_DATA) {                                                  \
        FAIL() << ::mlid::testing_files::SharedSchemasDirectory() << " is missing";       \
      }                                                                                   \
      GTEST_SKIP() << ::mlid::testing_files::SharedSchemasDirectory() << " is not there"; \
    }                                                                                     \
  } while (false)

#endif  // MLID_TESTS_SHARED_SCHEMAS_H_
