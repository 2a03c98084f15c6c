// SPDX-License-Identifier: Apache-2.0
// The MPI transport of RunBatch (include/mlid/batch.h), built as the module mlid_mpi.so
// and loaded by libmlid only in a process that mpirun started, so that neither the `mlid`
// tool nor libmlid links libmpi (issue 11: start-up time). The interface is
// src/batch_module.h.
#include <mpi.h>

#include <climits>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "batch_module.h"

namespace {

constexpr int kProgressTag = 14001;
MPI_Request barrier_request = MPI_REQUEST_NULL;

int Fail(int code, const char* what, char* error, size_t error_size) {
  char text[MPI_MAX_ERROR_STRING] = "";
  int length = 0;
  MPI_Error_string(code, text, &length);
  std::snprintf(error, error_size, "%s failed: %s", what, text);
  return 1;
}

int Initialize(int* rank, int* size, char* error, size_t error_size) {
  int initialized = 0;
  MPI_Initialized(&initialized);
  if (!initialized) {
    int provided = 0;
    const int code = MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided);
    if (code != MPI_SUCCESS) return Fail(code, "MPI_Init_thread", error, error_size);
    if (provided < MPI_THREAD_FUNNELED) {
      std::snprintf(error, error_size,
                    "the MPI library does not support MPI_THREAD_FUNNELED (the worker threads "
                    "of a rank need it)");
      return 1;
    }
  }
  // Errors come back as codes (and become exceptions in the library), not aborts.
  MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_RETURN);
  int code = MPI_Comm_rank(MPI_COMM_WORLD, rank);
  if (code == MPI_SUCCESS) code = MPI_Comm_size(MPI_COMM_WORLD, size);
  return code == MPI_SUCCESS ? 0 : Fail(code, "MPI_Comm_rank/size", error, error_size);
}

int SendProgress(int finished, char* error, size_t error_size) {
  const int code = MPI_Send(&finished, 1, MPI_INT, 0, kProgressTag, MPI_COMM_WORLD);
  return code == MPI_SUCCESS ? 0 : Fail(code, "MPI_Send (progress)", error, error_size);
}

int ReceiveProgress(int wait, int* received, int* from_rank, int* finished, char* error,
                    size_t error_size) {
  *received = 0;
  MPI_Status status;
  if (!wait) {
    int flag = 0;
    const int code = MPI_Iprobe(MPI_ANY_SOURCE, kProgressTag, MPI_COMM_WORLD, &flag, &status);
    if (code != MPI_SUCCESS) return Fail(code, "MPI_Iprobe (progress)", error, error_size);
    if (!flag) return 0;
  }
  const int code =
      MPI_Recv(finished, 1, MPI_INT, MPI_ANY_SOURCE, kProgressTag, MPI_COMM_WORLD, &status);
  if (code != MPI_SUCCESS) return Fail(code, "MPI_Recv (progress)", error, error_size);
  *received = 1;
  *from_rank = status.MPI_SOURCE;
  return 0;
}

int BarrierStart(char* error, size_t error_size) {
  const int code = MPI_Ibarrier(MPI_COMM_WORLD, &barrier_request);
  return code == MPI_SUCCESS ? 0 : Fail(code, "MPI_Ibarrier", error, error_size);
}

int BarrierTest(int* done, char* error, size_t error_size) {
  const int code = MPI_Test(&barrier_request, done, MPI_STATUS_IGNORE);
  return code == MPI_SUCCESS ? 0 : Fail(code, "MPI_Test (barrier)", error, error_size);
}

int AllGather(const char* data, long long size, char** gathered, long long* sizes, char* error,
              size_t error_size) {
  *gathered = nullptr;
  int ranks = 0;
  MPI_Comm_size(MPI_COMM_WORLD, &ranks);
  int code = MPI_Allgather(&size, 1, MPI_LONG_LONG, sizes, 1, MPI_LONG_LONG, MPI_COMM_WORLD);
  if (code != MPI_SUCCESS) return Fail(code, "MPI_Allgather (sizes)", error, error_size);
  std::vector<int> counts(ranks), displacements(ranks);
  long long total = 0;
  for (int r = 0; r < ranks; ++r) {
    if (total + sizes[r] > INT_MAX) {
      std::snprintf(error, error_size,
                    "the batch results exceed 2 GiB (MPI counts are int); split the batch");
      return 1;
    }
    counts[r] = static_cast<int>(sizes[r]);
    displacements[r] = static_cast<int>(total);
    total += sizes[r];
  }
  *gathered = static_cast<char*>(std::malloc(total > 0 ? total : 1));
  if (!*gathered) {
    std::snprintf(error, error_size, "cannot allocate %lld bytes for the batch results", total);
    return 1;
  }
  code = MPI_Allgatherv(data, static_cast<int>(size), MPI_BYTE, *gathered, counts.data(),
                        displacements.data(), MPI_BYTE, MPI_COMM_WORLD);
  if (code != MPI_SUCCESS) {
    std::free(*gathered);
    *gathered = nullptr;
    return Fail(code, "MPI_Allgatherv (results)", error, error_size);
  }
  return 0;
}

void Release(char* buffer) { std::free(buffer); }

void Finalize() {
  int initialized = 0, finalized = 0;
  MPI_Initialized(&initialized);
  MPI_Finalized(&finalized);
  if (initialized && !finalized) MPI_Finalize();
}

const MlidBatchModule kModule = {
    MLID_BATCH_MODULE_ABI, Initialize, SendProgress, ReceiveProgress, BarrierStart,
    BarrierTest,           AllGather,  Release,      Finalize};

}  // namespace

extern "C" __attribute__((visibility("default"))) const MlidBatchModule* mlid_batch_module() {
  return &kModule;
}
