// SPDX-License-Identifier: Apache-2.0
// RunBatch: work items over the threads of this process and, in a process that mpirun
// started, over the ranks of MPI_COMM_WORLD through the MPI module (src/batch_module.h),
// which is loaded with dlopen so that libmlid and the `mlid` tool do not link libmpi.
#include "mlid/batch.h"

#include <dlfcn.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iomanip>
#include <memory>
#include <mutex>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "batch_module.h"
#include "mlid/error.h"

#ifndef MLID_MPI_MODULE_RELATIVE_DIR
#define MLID_MPI_MODULE_RELATIVE_DIR "../lib/mlid"
#endif
#ifndef MLID_MPI_MODULE_INSTALL_DIR
#define MLID_MPI_MODULE_INSTALL_DIR ""
#endif

namespace mlid {
namespace {

constexpr const char* kModuleName = "mlid_mpi.so";
constexpr size_t kErrorSize = 1024;

// The variable that shows this process was started by mpirun, or nullptr.
const char* MpirunVariable() {
  for (const char* name : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_SIZE"}) {
    if (std::getenv(name)) return name;
  }
  return nullptr;
}

std::string ExecutableDirectory() {
  char path[4096];
  const ssize_t n = readlink("/proc/self/exe", path, sizeof(path) - 1);
  if (n <= 0) return "";
  path[n] = '\0';
  std::string p(path);
  const size_t slash = p.rfind('/');
  return slash == std::string::npos ? std::string(".") : p.substr(0, slash);
}

const MlidBatchModule* module = nullptr;

void FinalizeAtExit() {
  if (module) module->finalize();
}

BatchWorld LoadWorld() {
  BatchWorld world;
  const char* variable = MpirunVariable();
  if (!variable) return world;
  std::vector<std::string> candidates;
  if (const char* explicit_path = std::getenv("MLID_MPI_MODULE")) {
    candidates.push_back(explicit_path);
  } else {
    const std::string exe = ExecutableDirectory();
    if (!exe.empty()) {
      candidates.push_back(exe + "/" + kModuleName);
      candidates.push_back(exe + "/" + MLID_MPI_MODULE_RELATIVE_DIR + "/" + kModuleName);
    }
    if (*MLID_MPI_MODULE_INSTALL_DIR) {
      candidates.push_back(std::string(MLID_MPI_MODULE_INSTALL_DIR) + "/" + kModuleName);
    }
  }
  std::string searched, why;
  for (const std::string& path : candidates) {
    searched += "\n  " + path;
    if (access(path.c_str(), F_OK) != 0) continue;
    // RTLD_GLOBAL: OpenMPI's own components, which it loads in turn, resolve symbols of
    // libmpi through the global scope.
    void* handle = dlopen(path.c_str(), RTLD_NOW | RTLD_GLOBAL);
    if (!handle) {
      why += "\n  " + path + ": " + dlerror();
      continue;
    }
    using Entry = const MlidBatchModule* (*)();
    auto entry = reinterpret_cast<Entry>(dlsym(handle, MLID_BATCH_MODULE_SYMBOL));
    const MlidBatchModule* m = entry ? entry() : nullptr;
    if (!m || m->abi != MLID_BATCH_MODULE_ABI) {
      why += "\n  " + path + ": not an mlid MPI module of this version (ABI " +
             std::to_string(MLID_BATCH_MODULE_ABI) + ")";
      continue;
    }
    char error[kErrorSize] = "";
    if (m->initialize(&world.rank, &world.size, error, sizeof(error)) != 0) {
      throw InputError(std::string("batch: MPI could not be initialised through ") + path + ": " +
                       error);
    }
    module = m;
    std::atexit(FinalizeAtExit);
    world.mpi = true;
    world.module_path = path;
    return world;
  }
  throw InputError(std::string("batch: this process was started by mpirun (") + variable +
                   " is set) but the MPI module " + kModuleName + " could not be loaded; " +
                   (why.empty() ? "searched:" + searched : "tried:" + why) +
                   "\nBuild mlid with the CMake option MLID_MPI=ON (Debian: libopenmpi-dev) "
                   "and keep the module beside the mlid executable, or set MLID_MPI_MODULE to "
                   "its path.");
}

void Check(int code, const char* error) {
  if (code != 0) throw std::runtime_error(std::string("batch: ") + error);
}

// One finished item of this rank, as it is sent to the others.
struct Outcome {
  enum Status : std::int64_t { kOk = 0, kInputError = 1, kError = 2 };
  std::int64_t status = kOk;
  std::string bytes;  // the result, or the exception's message
};

}  // namespace

bool StartedByMpirun() { return MpirunVariable() != nullptr; }

const BatchWorld& CurrentBatchWorld() {
  static std::mutex mutex;
  static std::unique_ptr<BatchWorld> world;
  std::lock_guard<std::mutex> lock(mutex);
  if (!world) world = std::make_unique<BatchWorld>(LoadWorld());
  return *world;
}

bool IsBatchRoot() { return CurrentBatchWorld().rank == 0; }

bool BatchOptions::IsValid(std::string* error) const {
  if (num_threads < 0) {
    if (error)
      *error = "num_threads must be >= 0 (0 = all cores), got " + std::to_string(num_threads);
    return false;
  }
  return true;
}

BatchSummary RunBatch(int num_items, const std::function<std::string(int item)>& work,
                      const BatchOptions& options) {
  const auto start = std::chrono::steady_clock::now();
  std::string message;
  if (!options.IsValid(&message)) throw InputError("batch: options: " + message);
  if (num_items < 0)
    throw InputError("batch: negative number of items " + std::to_string(num_items));
  const BatchWorld& world = CurrentBatchWorld();
  const bool mpi = world.mpi && world.size > 1;

  std::vector<int> items;  // this rank's: i ≡ rank (mod size)
  for (int i = world.rank; i < num_items; i += world.size) items.push_back(i);
  const int count = static_cast<int>(items.size());
  int threads = options.num_threads;
  if (threads == 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  threads = std::max(1, std::min(threads, count));

  BatchSummary out;
  out.num_ranks = world.size;
  out.num_threads = threads;
  std::vector<Outcome> outcomes(count);
  std::atomic<int> next{0};
  std::mutex mutex;
  std::condition_variable changed;
  int finished = 0;
  auto worker = [&]() {
    for (int k = next++; k < count; k = next++) {
      Outcome o;
      try {
        o.bytes = work(items[k]);
      } catch (const InputError& e) {
        o.status = Outcome::kInputError;
        o.bytes = e.what();
      } catch (const std::exception& e) {
        o.status = Outcome::kError;
        o.bytes = e.what();
      }
      std::lock_guard<std::mutex> lock(mutex);
      outcomes[k] = std::move(o);
      ++finished;
      changed.notify_all();
    }
  };

  // Rank 0 reports every item finished anywhere; the others tell rank 0 of theirs.
  std::vector<int> finished_by_rank(world.size, 0);
  int reported = 0;
  bool progress_failed = false;
  char error[kErrorSize] = "";
  auto report = [&]() {
    int total = 0;
    for (int f : finished_by_rank) total += f;
    const double elapsed =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    while (reported < total) {
      ++reported;
      if (!options.progress || progress_failed) continue;
      BatchProgress p;
      p.finished = reported;
      p.total = num_items;
      p.elapsed_s = elapsed;
      p.remaining_s = elapsed * (num_items - reported) / reported;
      // A callback that throws loses its progress lines, not the batch (the other ranks
      // are in it too).
      try {
        options.progress(p);
      } catch (...) {
        progress_failed = true;
      }
    }
  };
  auto receive = [&](bool wait) {
    int received = 0, from = 0, value = 0;
    Check(module->receive_progress(wait ? 1 : 0, &received, &from, &value, error, sizeof(error)),
          error);
    if (received && from >= 0 && from < world.size) {
      finished_by_rank[from] = std::max(finished_by_rank[from], value);
    }
    return received != 0;
  };

  std::vector<std::thread> pool;
  for (int t = 0; t < threads && count > 0; ++t) pool.emplace_back(worker);
  int sent = 0;
  try {
    for (;;) {
      int local = 0;
      {
        std::unique_lock<std::mutex> lock(mutex);
        const int seen = world.rank == 0 ? finished_by_rank[0] : sent;
        // Without MPI nothing but a finished item changes what there is to do; with MPI,
        // rank 0 also looks for the other ranks' messages every 20 ms.
        if (mpi) {
          changed.wait_for(lock, std::chrono::milliseconds(20), [&] { return finished != seen; });
        } else {
          changed.wait(lock, [&] { return finished != seen || finished == count; });
        }
        local = finished;
      }
      if (world.rank == 0) {
        finished_by_rank[0] = local;
        if (mpi) {
          while (receive(false)) {
          }
        }
        report();
      } else if (local != sent) {
        Check(module->send_progress(local, error, sizeof(error)), error);
        sent = local;
      }
      if (local == count) break;
    }
  } catch (...) {
    // An MPI failure: the workers finish their items before the error leaves.
    for (std::thread& t : pool) t.join();
    throw;
  }
  for (std::thread& t : pool) t.join();

  BatchWriter mine;
  for (int k = 0; k < count; ++k) {
    mine.Int(items[k]);
    mine.Int(outcomes[k].status);
    mine.String(outcomes[k].bytes);
  }
  std::vector<std::string> results(num_items);
  std::vector<Outcome::Status> status(num_items, Outcome::kOk);
  std::vector<char> seen(num_items, 0);
  auto unpack = [&](const std::string& bytes) {
    BatchReader in(bytes);
    while (!in.AtEnd()) {
      const std::int64_t i = in.Int();
      const std::int64_t s = in.Int();
      if (i < 0 || i >= num_items || seen[i]) {
        throw std::runtime_error("batch: item " + std::to_string(i) +
                                 " came back twice or is out of range");
      }
      seen[i] = 1;
      status[i] = static_cast<Outcome::Status>(s);
      results[i] = in.String();
    }
  };
  if (!mpi) {
    unpack(mine.bytes());
  } else {
    // Wait for every rank with sleeps (a blocking collective would spin on its core while
    // the other ranks still compute), then exchange the results.
    Check(module->barrier_start(error, sizeof(error)), error);
    for (int done = 0;;) {
      Check(module->barrier_test(&done, error, sizeof(error)), error);
      if (world.rank == 0) {
        while (receive(false)) {
        }
        report();
      }
      if (done) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    if (world.rank == 0) {
      // Every rank sent its last count before the barrier; some may still be in flight.
      auto total = [&] {
        int t = 0;
        for (int f : finished_by_rank) t += f;
        return t;
      };
      while (total() < num_items) {
        receive(true);
        report();
      }
    }
    std::vector<long long> sizes(world.size, 0);
    char* gathered = nullptr;
    Check(module->all_gather(mine.bytes().data(), static_cast<long long>(mine.bytes().size()),
                             &gathered, sizes.data(), error, sizeof(error)),
          error);
    long long offset = 0;
    try {
      for (int r = 0; r < world.size; ++r) {
        unpack(std::string(gathered + offset, static_cast<size_t>(sizes[r])));
        offset += sizes[r];
      }
    } catch (...) {
      module->release(gathered);
      throw;
    }
    module->release(gathered);
  }
  for (int i = 0; i < num_items; ++i) {
    if (!seen[i]) throw std::runtime_error("batch: item " + std::to_string(i) + " is missing");
  }
  for (int i = 0; i < num_items; ++i) {
    if (status[i] == Outcome::kInputError) {
      throw InputError("item " + std::to_string(i) + ": " + results[i]);
    }
    if (status[i] != Outcome::kOk) {
      throw std::runtime_error("item " + std::to_string(i) + ": " + results[i]);
    }
  }
  out.results = std::move(results);
  out.wall_time_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return out;
}

void BatchWriter::Int(std::int64_t x) {
  bytes_.append(reinterpret_cast<const char*>(&x), sizeof(x));
}

void BatchWriter::Double(double x) { bytes_.append(reinterpret_cast<const char*>(&x), sizeof(x)); }

void BatchWriter::String(const std::string& s) {
  Int(static_cast<std::int64_t>(s.size()));
  bytes_ += s;
}

void BatchWriter::Doubles(const std::vector<double>& v) {
  Int(static_cast<std::int64_t>(v.size()));
  for (double x : v) Double(x);
}

void BatchReader::Read(void* to, size_t size) {
  if (bytes_.size() - position_ < size) {
    throw std::runtime_error("batch: a result ends early (" + std::to_string(bytes_.size()) +
                             " bytes, " + std::to_string(position_ + size) + " read)");
  }
  std::memcpy(to, bytes_.data() + position_, size);
  position_ += size;
}

std::int64_t BatchReader::Int() {
  std::int64_t x = 0;
  Read(&x, sizeof(x));
  return x;
}

double BatchReader::Double() {
  double x = 0.0;
  Read(&x, sizeof(x));
  return x;
}

std::string BatchReader::String() {
  const std::int64_t n = Int();
  if (n < 0 || static_cast<std::uint64_t>(n) > bytes_.size() - position_) {
    throw std::runtime_error("batch: a result ends early (a string of " + std::to_string(n) +
                             " bytes)");
  }
  std::string s = bytes_.substr(position_, static_cast<size_t>(n));
  position_ += static_cast<size_t>(n);
  return s;
}

std::vector<double> BatchReader::Doubles() {
  const std::int64_t n = Int();
  if (n < 0 || static_cast<std::uint64_t>(n) > (bytes_.size() - position_) / sizeof(double)) {
    throw std::runtime_error("batch: a result ends early (" + std::to_string(n) + " numbers)");
  }
  std::vector<double> v(static_cast<size_t>(n));
  for (double& x : v) x = Double();
  return v;
}

namespace {

std::string Duration(double s) {
  if (!std::isfinite(s)) return "?";
  const long long t = std::llround(s);
  std::ostringstream o;
  if (s < 9.95) {
    o << std::fixed << std::setprecision(1) << s << " s";
  } else if (t < 60) {
    o << t << " s";
  } else if (t < 3600) {
    o << t / 60 << " min " << t % 60 << " s";
  } else {
    o << t / 3600 << " h " << (t % 3600) / 60 << " min";
  }
  return o.str();
}

}  // namespace

std::string FormatBatchProgress(const std::string& what, const BatchProgress& p) {
  return what + " " + std::to_string(p.finished) + "/" + std::to_string(p.total) + ", " +
         Duration(p.elapsed_s) + " elapsed, " + Duration(p.remaining_s) + " remaining";
}

}  // namespace mlid
