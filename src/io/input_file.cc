// SPDX-License-Identifier: Apache-2.0
#include "io/input_file.h"

#include <filesystem>
#include <system_error>

#include "mlid/error.h"

namespace mlid::internal {

namespace {

const char* DescribeType(std::filesystem::file_type type) {
  switch (type) {
    case std::filesystem::file_type::directory:
      return "it is a directory";
    case std::filesystem::file_type::fifo:
      return "it is not a regular file (a FIFO)";
    case std::filesystem::file_type::socket:
      return "it is not a regular file (a socket)";
    case std::filesystem::file_type::block:
      return "it is not a regular file (a block device)";
    case std::filesystem::file_type::character:
      return "it is not a regular file (a character device)";
    default:
      return "it is not a regular file";
  }
}

}  // namespace

void RequireRegularFile(const std::string& path, const std::string& what) {
  std::error_code error;
  const std::filesystem::file_status status = std::filesystem::status(path, error);
  if (error || status.type() == std::filesystem::file_type::not_found ||
      status.type() == std::filesystem::file_type::regular) {
    return;
  }
  throw InputError(
      Located(path, 0, "cannot read the " + what + ": " + DescribeType(status.type())));
}

}  // namespace mlid::internal
