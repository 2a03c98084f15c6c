// SPDX-License-Identifier: Apache-2.0
// RunBatch (include/mlid/batch.h). The same program runs as one process (CTest
// batch_test) and as 2 and 3 MPI ranks (tests/mpi: mpi_batch_test_np2/np3): every check
// holds in any world, every rank gets every result, and only rank 0 sees progress.
#include "mlid/batch.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "mlid/error.h"

namespace mlid {
namespace {

// A result that depends only on the item, with bytes of every value (NUL included).
std::string Expected(int i) {
  BatchWriter w;
  w.Int(i);
  w.Double(1.0 / (i + 1));
  w.String(std::string(static_cast<size_t>(i % 7), '\0') + "item " + std::to_string(i));
  w.Doubles(std::vector<double>(static_cast<size_t>(i % 5), -0.0));
  return w.Take();
}

int WorldSizeFromEnvironment() {
  const char* size = std::getenv("OMPI_COMM_WORLD_SIZE");
  return size ? std::atoi(size) : 1;
}

TEST(Batch, WorldMatchesTheLauncher) {
  const BatchWorld& world = CurrentBatchWorld();
  EXPECT_EQ(world.size, WorldSizeFromEnvironment());
  EXPECT_GE(world.rank, 0);
  EXPECT_LT(world.rank, world.size);
  EXPECT_EQ(world.mpi, StartedByMpirun());
  EXPECT_EQ(IsBatchRoot(), world.rank == 0);
  if (world.mpi) {
    EXPECT_NE(world.module_path.find("mlid_mpi.so"), std::string::npos);
  }
}

TEST(Batch, EveryRankGetsEveryResultInItemOrderForAnyThreadCount) {
  constexpr int kItems = 23;
  for (int threads : {1, 2, 5}) {
    BatchOptions options;
    options.num_threads = threads;
    const BatchSummary s = RunBatch(kItems, Expected, options);
    ASSERT_EQ(s.results.size(), static_cast<size_t>(kItems));
    for (int i = 0; i < kItems; ++i) EXPECT_EQ(s.results[i], Expected(i)) << "item " << i;
    EXPECT_EQ(s.num_ranks, CurrentBatchWorld().size);
    EXPECT_GE(s.num_threads, 1);
    EXPECT_LE(s.num_threads, threads);
  }
}

TEST(Batch, RunsEachItemOnceOnTheRankOfItsResidue) {
  constexpr int kItems = 10;
  const BatchWorld& world = CurrentBatchWorld();
  const BatchSummary s = RunBatch(kItems, [&](int) {
    BatchWriter w;
    w.Int(world.rank);
    return w.Take();
  });
  for (int i = 0; i < kItems; ++i) {
    BatchReader r(s.results[i]);
    EXPECT_EQ(r.Int(), i % world.size) << "item " << i;
    EXPECT_TRUE(r.AtEnd());
  }
}

TEST(Batch, ProgressCountsEveryItemOnRankZeroOnly) {
  constexpr int kItems = 13;
  std::vector<BatchProgress> seen;
  BatchOptions options;
  options.num_threads = 2;
  options.progress = [&](const BatchProgress& p) { seen.push_back(p); };
  RunBatch(kItems, Expected, options);
  if (!IsBatchRoot()) {
    EXPECT_TRUE(seen.empty());
    return;
  }
  ASSERT_EQ(seen.size(), static_cast<size_t>(kItems));
  for (int k = 0; k < kItems; ++k) {
    EXPECT_EQ(seen[k].finished, k + 1);
    EXPECT_EQ(seen[k].total, kItems);
    EXPECT_GE(seen[k].elapsed_s, k > 0 ? seen[k - 1].elapsed_s : 0.0);
    EXPECT_GE(seen[k].remaining_s, 0.0);
  }
  EXPECT_EQ(seen.back().remaining_s, 0.0);
}

// A progress callback that throws stops the progress lines, not the batch.
TEST(Batch, AThrowingProgressCallbackLosesOnlyItsLines) {
  int calls = 0;
  BatchOptions options;
  options.num_threads = 2;
  options.progress = [&](const BatchProgress&) {
    ++calls;
    throw std::runtime_error("terminal gone");
  };
  const BatchSummary s = RunBatch(6, Expected, options);
  for (int i = 0; i < 6; ++i) EXPECT_EQ(s.results[i], Expected(i));
  EXPECT_EQ(calls, IsBatchRoot() ? 1 : 0);
}

TEST(Batch, NoItemsIsAnEmptyBatch) {
  const BatchSummary s = RunBatch(0, Expected);
  EXPECT_TRUE(s.results.empty());
  EXPECT_THROW(RunBatch(-1, Expected), InputError);
  BatchOptions bad;
  bad.num_threads = -1;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("num_threads"), std::string::npos) << error;
  EXPECT_THROW(RunBatch(3, Expected, bad), InputError);
}

// A throwing item fails the batch on every rank, after every rank has finished, with the
// lowest failing item's message and kind.
TEST(Batch, AnItemThatThrowsFailsTheBatchOnEveryRank) {
  auto work = [](int i) -> std::string {
    if (i == 4) throw InputError("bad cell file");
    if (i == 7) throw std::runtime_error("internal");
    return Expected(i);
  };
  try {
    RunBatch(9, work);
    ADD_FAILURE() << "no exception";
  } catch (const InputError& e) {
    EXPECT_EQ(std::string(e.what()), "item 4: bad cell file");
  }
  auto internal = [](int i) -> std::string {
    if (i == 2) throw std::runtime_error("internal");
    return Expected(i);
  };
  try {
    RunBatch(5, internal);
    ADD_FAILURE() << "no exception";
  } catch (const InputError& e) {
    ADD_FAILURE() << "an InputError for a runtime_error: " << e.what();
  } catch (const std::runtime_error& e) {
    EXPECT_EQ(std::string(e.what()), "item 2: internal");
  }
  // The ranks are still in step: the next batch works.
  const BatchSummary after = RunBatch(4, Expected);
  EXPECT_EQ(after.results[3], Expected(3));
}

TEST(Batch, WriterAndReaderRoundTripEveryBit) {
  BatchWriter w;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  w.Int(-42);
  w.Double(-0.0);
  w.Double(nan);
  w.Double(0.1);
  w.String(std::string("a\0b", 3));
  w.Doubles({1e-300, std::numeric_limits<double>::infinity()});
  const std::string bytes = w.Take();
  BatchReader r(bytes);
  EXPECT_EQ(r.Int(), -42);
  const double zero = r.Double();
  EXPECT_EQ(zero, 0.0);
  EXPECT_TRUE(std::signbit(zero));
  EXPECT_TRUE(std::isnan(r.Double()));
  EXPECT_EQ(r.Double(), 0.1);
  EXPECT_EQ(r.String(), std::string("a\0b", 3));
  const std::vector<double> v = r.Doubles();
  ASSERT_EQ(v.size(), 2u);
  EXPECT_EQ(v[0], 1e-300);
  EXPECT_TRUE(std::isinf(v[1]));
  EXPECT_TRUE(r.AtEnd());
  EXPECT_THROW(r.Int(), std::runtime_error);
  const std::string cut = bytes.substr(0, 30);
  BatchReader short_reader(cut);
  short_reader.Int();
  short_reader.Double();
  short_reader.Double();
  EXPECT_THROW(short_reader.Double(), std::runtime_error);
}

TEST(Batch, ProgressLineSaysCountElapsedAndRemaining) {
  BatchProgress p;
  p.finished = 3;
  p.total = 50;
  p.elapsed_s = 4.3;
  p.remaining_s = 3725.0;
  EXPECT_EQ(FormatBatchProgress("cell", p), "cell 3/50, 4.3 s elapsed, 1 h 2 min remaining");
  p.elapsed_s = 75.0;
  p.remaining_s = 12.4;
  EXPECT_EQ(FormatBatchProgress("seed", p), "seed 3/50, 1 min 15 s elapsed, 12 s remaining");
}

}  // namespace
}  // namespace mlid
