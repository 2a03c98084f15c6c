// SPDX-License-Identifier: Apache-2.0
#include "dynamic_library.h"

#include <dlfcn.h>
#include <unistd.h>

#include <cstdlib>
#include <utility>

#include "mlid/error.h"

namespace mlid::internal {

DynamicLibrary DynamicLibrary::Open(const std::vector<std::string>& names,
                                    const std::string& purpose) {
  std::string reasons;
  for (const std::string& name : names) {
    // RTLD_LOCAL: the library's symbols serve only the lookups below, never the
    // resolution of other objects' references.
    if (void* handle = dlopen(name.c_str(), RTLD_NOW | RTLD_LOCAL)) {
      return DynamicLibrary(handle, name, purpose);
    }
    const char* reason = dlerror();
    reasons += std::string(reasons.empty() ? "" : "; ") + (reason ? reason : name);
  }
  std::string tried;
  for (const std::string& name : names) tried += (tried.empty() ? "" : " or ") + name;
  throw InputError("cannot load " + tried + ", which mlid needs " + purpose + ": " + reasons);
}

void* DynamicLibrary::Symbol(const char* symbol) const {
  dlerror();
  void* address = dlsym(handle_, symbol);
  if (address == nullptr) {
    const char* reason = dlerror();
    throw InputError(name_ + " has no symbol " + symbol + " (mlid needs it " + purpose_ + ")" +
                     (reason ? std::string(": ") + reason : std::string()));
  }
  return address;
}

std::vector<std::string> MlidModuleDirectories() {
  std::vector<std::string> folders;
  if (const char* folder = std::getenv("MLID_MODULE_DIR"); folder && *folder) {
    folders.emplace_back(folder);
  }
  auto add_beside = [&folders](const std::string& binary) {
    const size_t slash = binary.rfind('/');
    if (slash == std::string::npos) return;
    const std::string folder = binary.substr(0, slash);
    folders.push_back(folder);
    folders.push_back(folder + "/lib/mlid");     // the build tree: build/ and build/lib/mlid
    folders.push_back(folder + "/../lib/mlid");  // an install: bin/ and lib/mlid
  };
  // A shared object that linked the library (a Python module, libmlid.so) names itself;
  // for the executable dladdr gives argv[0], so /proc/self/exe is asked instead.
  Dl_info info;
  if (dladdr(reinterpret_cast<void*>(&MlidModuleDirectories), &info) != 0 &&
      info.dli_fname != nullptr && info.dli_fname[0] == '/') {
    add_beside(info.dli_fname);
  }
  char executable[4096];
  const ssize_t length = readlink("/proc/self/exe", executable, sizeof(executable) - 1);
  if (length > 0) add_beside(std::string(executable, static_cast<size_t>(length)));
#ifdef MLID_INSTALL_MODULE_DIR
  folders.emplace_back(MLID_INSTALL_MODULE_DIR);
#endif
  return folders;
}

}  // namespace mlid::internal
