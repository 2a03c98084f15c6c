// SPDX-License-Identifier: Apache-2.0
// Shared libraries opened on first use. Internal: not installed.
//
// mlid maps at start-up only what every run needs (docs/performance.md, issue 11): the
// libraries behind a few formats and solvers (matio and its HDF5 stack for .mat records,
// libxml2 for JSBSim and DAVE-ML, CHOLMOD for sparse steps, NLopt for input design and the
// start search) are opened by the code that needs them, the first time it runs, and their
// functions are looked up by name into a table of typed pointers (see src/io/mat_reader.cc).
// The same helper opens mlid's own modules installed beside the library
// (MlidModuleDirectory).
#ifndef MLID_SRC_DYNAMIC_LIBRARY_H_
#define MLID_SRC_DYNAMIC_LIBRARY_H_

#include <string>
#include <vector>

namespace mlid::internal {

/// A shared library opened for the rest of the process (never closed: function pointers
/// taken from it stay valid).
class DynamicLibrary {
 public:
  /// Opens the first of `names` that loads: a file name ("libmatio.so.11") is searched as
  /// the dynamic loader searches (LD_LIBRARY_PATH, the cache, the system folders), a name
  /// with a '/' is taken as a path. `purpose` says what mlid needs it for ("to read .mat
  /// records"). Throws InputError "cannot load libmatio.so.11, which mlid needs to read
  /// .mat records: <the loader's reason>" when none loads.
  static DynamicLibrary Open(const std::vector<std::string>& names, const std::string& purpose);

  /// The address of `symbol`; throws InputError naming the library, the symbol and the
  /// purpose when the library has no such symbol.
  void* Symbol(const char* symbol) const;

  /// `*function` = the function `symbol`, with the type of the pointer it is given, so
  /// that the declaration in the library's header fixes the signature:
  ///   decltype(&Mat_Open) open; library.Bind(&open, "Mat_Open");
  template <typename Function>
  void Bind(Function* function, const char* symbol) const {
    *function = reinterpret_cast<Function>(Symbol(symbol));
  }

  /// The name the library was opened by.
  const std::string& name() const { return name_; }

 private:
  DynamicLibrary(void* handle, std::string name, std::string purpose)
      : handle_(handle), name_(std::move(name)), purpose_(std::move(purpose)) {}
  void* handle_ = nullptr;
  std::string name_;
  std::string purpose_;
};

/// The folders where mlid's own modules (shared objects built with the library) are
/// looked for, in order: $MLID_MODULE_DIR when set, the folder of the binary that holds
/// mlid's code (the shared object that linked the library, e.g. a Python module, and the
/// executable), each with its lib/mlid and ../lib/mlid, then the install prefix's lib/mlid
/// (CMAKE_INSTALL_FULL_LIBDIR/mlid). A module built into ${PROJECT_BINARY_DIR}/lib/mlid is
/// so found from the tool (build/) and from the tests (build/tests/). Callers pass
/// `folder + "/" + file` for each to DynamicLibrary::Open:
///   std::vector<std::string> paths;
///   for (const std::string& f : MlidModuleDirectories()) paths.push_back(f + "/libmlid_x.so");
///   const DynamicLibrary x = DynamicLibrary::Open(paths, "to ...");
std::vector<std::string> MlidModuleDirectories();

}  // namespace mlid::internal

#endif  // MLID_SRC_DYNAMIC_LIBRARY_H_
