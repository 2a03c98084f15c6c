// SPDX-License-Identifier: Apache-2.0
// The check every reader makes before it opens an input file. Internal: not installed.
#ifndef MLID_SRC_IO_INPUT_FILE_H_
#define MLID_SRC_IO_INPUT_FILE_H_

#include <string>

namespace mlid::internal {

/// Throws InputError "<path>: cannot read the <what>: it is a directory" (or "... it is
/// not a regular file (a FIFO)", a socket, a device) when `path` names something other
/// than a regular file, symbolic links followed. Returns quietly when it is a regular
/// file or when its type cannot be found (it does not exist, a folder on the way is not
/// readable): the reader's own open then fails with the system's reason. `what` names
/// the file's role: "record", "model file", "case file".
///
/// Without it, a directory reads as an empty text ("model file has no [outputs]
/// section") or as a huge one (std::bad_alloc), and a FIFO blocks or cannot seek.
void RequireRegularFile(const std::string& path, const std::string& what);

}  // namespace mlid::internal

#endif  // MLID_SRC_IO_INPUT_FILE_H_
