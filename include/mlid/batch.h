// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_BATCH_H_
#define MLID_BATCH_H_

#include <cstdint>
#include <functional>
#include <limits>
#include <string>
#include <vector>

namespace mlid {

/// Where this process stands among the processes of one batch job.
///
/// A process started by `mpirun` (OpenMPI, or any launcher that sets OMPI_COMM_WORLD_SIZE,
/// PMIX_RANK or PMI_SIZE) is one rank of MPI_COMM_WORLD; any other process is the only
/// rank of a world of one. MPI is not linked into libmlid or the `mlid` tool: on the
/// first call of CurrentBatchWorld() or RunBatch() in a process started by mpirun, the
/// library loads the shared module `mlid_mpi.so` (built when the CMake option MLID_MPI
/// is on) and calls MPI_Init_thread through it; MPI_Finalize runs at exit. The module is
/// looked for at $MLID_MPI_MODULE, beside the executable, and in `<libdir>/mlid/` of the
/// installation.
struct BatchWorld {
  /// This process's rank, 0 ≤ rank < size. Rank 0 is the one that prints and writes.
  int rank = 0;
  /// Number of ranks (processes) of the job; 1 without mpirun.
  int size = 1;
  /// True when the world is an MPI one (started by mpirun, module loaded).
  bool mpi = false;
  /// Path of the loaded MPI module ("" without MPI).
  std::string module_path;
};

/// The world of this process. The first call detects mpirun and initialises MPI; it
/// throws InputError naming the variable it saw, the places searched and the build
/// option when the process was started by mpirun but the module is missing or MPI
/// cannot be initialised. Later calls return the same world.
const BatchWorld& CurrentBatchWorld();
/// CurrentBatchWorld().rank == 0. Callers print and write files only where it is true.
bool IsBatchRoot();
/// True when the environment says mpirun started this process (no module is loaded).
bool StartedByMpirun();

/// Progress of a batch as rank 0 sees it, over all ranks.
struct BatchProgress {
  /// Items finished so far (over all ranks), 1 ≤ finished ≤ total.
  int finished = 0;
  /// Number of items of the batch.
  int total = 0;
  /// Wall time since RunBatch started on rank 0 [s].
  double elapsed_s = 0.0;
  /// Remaining wall time, estimated as elapsed_s (total − finished) / finished [s].
  double remaining_s = std::numeric_limits<double>::quiet_NaN();
};

/// Options of RunBatch.
struct BatchOptions {
  /// Worker threads per rank; 0 = std::thread::hardware_concurrency(). ≥ 0. The results
  /// do not depend on it.
  int num_threads = 0;
  /// Called on rank 0 only, on the thread that called RunBatch (never concurrently),
  /// once for every finished item of any rank, in the order rank 0 learns of them. It
  /// must not call RunBatch. Empty: no progress.
  std::function<void(const BatchProgress&)> progress;

  /// False, with a message naming the field, for a negative thread count.
  bool IsValid(std::string* error) const;
};

/// What RunBatch returns on every rank.
struct BatchSummary {
  /// The serialised result of each item, in item order 0 … n−1 (the same on every rank).
  std::vector<std::string> results;
  /// Ranks of the world and worker threads of this rank.
  int num_ranks = 1;
  int num_threads = 1;
  /// Wall time of RunBatch on this rank [s].
  double wall_time_s = 0.0;
};

/// Runs work(i) for every item i = 0 … num_items − 1, spread over the ranks of the world
/// and over options.num_threads threads per rank, and returns every item's result on
/// every rank, in item order.
///
/// Item i runs on rank i mod size (a fixed, round-robin split: neighbouring items, which
/// tend to cost alike, go to different ranks); the threads of a rank take its items in
/// order as they become free. Each result is a byte string that work() serialises
/// (BatchWriter below) and the caller deserialises (BatchReader); the results are
/// exchanged with one MPI_Allgatherv once every rank has finished. A caller whose
/// work(i) depends only on i therefore gets byte-identical results whatever the number of
/// ranks and threads, and every rank can carry on with the same post-processing (only
/// rank 0 writing files), which keeps the ranks in step for a later batch.
///
/// Every rank must call RunBatch with the same num_items, in the same order as its other
/// RunBatch calls (it is a collective operation). work() is called concurrently from
/// several threads: it must be thread-safe and should not throw (return a failure inside
/// the result instead). If it throws, the batch still completes on every rank and then
/// RunBatch throws on every rank: InputError when the first failing item (lowest index)
/// threw an InputError, std::runtime_error otherwise, with "item <i>: <what()>".
///
/// Users: BuildAeroDatabase (an item is a grid cell: its case files' estimation), the
/// Monte Carlo study (an item is a seed: simulate, estimate, keep the estimate and σ), and
/// the gap diagnosis's candidate fits (an item is a candidate effect: its fit on the
/// identify records and its likelihood; the ranking and the proof stay on every rank,
/// after the batch, so that each rank reaches the same next batch).
///
/// Throws InputError for invalid options or num_items < 0, and what CurrentBatchWorld()
/// throws. Results larger than 2 GiB in total are refused (MPI counts are int).
BatchSummary RunBatch(int num_items, const std::function<std::string(int item)>& work,
                      const BatchOptions& options = {});

/// Appends values to a byte string in the machine's own representation (doubles are
/// copied bit for bit, so NaN, ±0 and every digit survive). All ranks of a job must run
/// on machines of one byte order and floating-point format.
class BatchWriter {
 public:
  void Int(std::int64_t x);
  void Double(double x);
  void String(const std::string& s);
  void Doubles(const std::vector<double>& v);
  /// The bytes written so far.
  const std::string& bytes() const { return bytes_; }
  std::string Take() { return std::move(bytes_); }

 private:
  std::string bytes_;
};

/// Reads what a BatchWriter wrote, in the same order. Throws std::runtime_error when the
/// bytes end early (a mismatch between writer and reader).
class BatchReader {
 public:
  explicit BatchReader(const std::string& bytes) : bytes_(bytes) {}
  std::int64_t Int();
  double Double();
  std::string String();
  std::vector<double> Doubles();
  /// True when every byte was read.
  bool AtEnd() const { return position_ == bytes_.size(); }

 private:
  void Read(void* to, size_t size);
  const std::string& bytes_;
  size_t position_ = 0;
};

/// A progress line for `mlid aerodb` and `mlid montecarlo`: "<what> <finished>/<total>,
/// <elapsed> elapsed, <remaining> remaining" (times as 12 s, 3 min 4 s, 1 h 2 min).
std::string FormatBatchProgress(const std::string& what, const BatchProgress& progress);

}  // namespace mlid

#endif  // MLID_BATCH_H_
