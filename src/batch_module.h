// SPDX-License-Identifier: Apache-2.0
// The C interface between libmlid (src/batch.cc) and the MPI transport module
// (src/batch_mpi_module.cc, built as mlid_mpi.so when MLID_MPI is on), which the library
// loads with dlopen only in a process started by mpirun. Plain C types only, so that the
// module and the library need not share a C++ ABI; every call is made from the thread
// that called RunBatch (MPI_THREAD_FUNNELED).
#ifndef MLID_SRC_BATCH_MODULE_H_
#define MLID_SRC_BATCH_MODULE_H_

#include <stddef.h>

extern "C" {

/// Raised whenever the table below changes.
#define MLID_BATCH_MODULE_ABI 1
/// The symbol the library looks up in the module.
#define MLID_BATCH_MODULE_SYMBOL "mlid_batch_module"

/// Every function returns 0 on success and otherwise writes a message of at most
/// `error_size` bytes (NUL-terminated) to `error`.
struct MlidBatchModule {
  int abi;
  /// MPI_Init_thread(MPI_THREAD_FUNNELED); the rank and size of MPI_COMM_WORLD.
  int (*initialize)(int* rank, int* size, char* error, size_t error_size);
  /// A non-root rank tells rank 0 how many of its items have finished (cumulative).
  int (*send_progress)(int finished, char* error, size_t error_size);
  /// Rank 0: receives one progress message if one is waiting (`*received` 1), else
  /// returns at once (`*received` 0); with `wait` it blocks until one arrives.
  int (*receive_progress)(int wait, int* received, int* from_rank, int* finished, char* error,
                          size_t error_size);
  /// Starts a non-blocking barrier (MPI_Ibarrier) / tests it (`*done` 1 when every rank
  /// has entered). Ranks wait at it by polling with sleeps, not inside a spinning
  /// collective, so that a rank that has finished leaves the cores to those that have not.
  int (*barrier_start)(char* error, size_t error_size);
  int (*barrier_test)(int* done, char* error, size_t error_size);
  /// MPI_Allgatherv of every rank's bytes: `*gathered` (malloc'd, released with
  /// `release`) holds rank 0's bytes, then rank 1's, …; `sizes` (size entries, given by
  /// the caller) receives each rank's byte count.
  int (*all_gather)(const char* data, long long size, char** gathered, long long* sizes,
                    char* error, size_t error_size);
  void (*release)(char* buffer);
  /// MPI_Finalize (once; harmless when not initialised).
  void (*finalize)(void);
};

/// Defined by the module.
const struct MlidBatchModule* mlid_batch_module(void);
}

#endif  // MLID_SRC_BATCH_MODULE_H_
