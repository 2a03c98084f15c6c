// SPDX-License-Identifier: Apache-2.0
// The depth-first walk over what depends on what that the DAVE-ML reader (variables) and
// the JSBSim reader (functions) use to order their definitions and to refuse cycles.
#ifndef MLID_SRC_AERODB_DEPENDENCY_ORDER_H_
#define MLID_SRC_AERODB_DEPENDENCY_ORDER_H_

#include <functional>
#include <string>
#include <vector>

#include "mlid/error.h"

namespace mlid::internal {

// Visits the nodes 0 .. count−1 depth first, in index order: for_each_dependency(i, visit)
// calls visit(j) for each node j that node i depends on, and finished(i) runs once all of
// i's dependencies have finished (so the finished calls come in an evaluation order). A
// node met again while its own dependencies are being visited closes a cycle: the walk
// throws InputError(cycle_message(node)).
//
// The walk keeps its own stack: a chain of 50,000 definitions, each using the next, is as
// deep as it is long.
template <typename ForEachDependency, typename Finished, typename CycleMessage>
void VisitInDependencyOrder(int count, const ForEachDependency& for_each_dependency,
                            const Finished& finished, const CycleMessage& cycle_message) {
  enum class State : char { kNew, kVisiting, kFinished };
  std::vector<State> state(count, State::kNew);
  struct Frame {
    int node;
    std::vector<int> dependencies;
    size_t next = 0;
  };
  std::vector<Frame> path;
  std::vector<int> found;
  const std::function<void(int)> collect = [&found](int j) { found.push_back(j); };
  auto enter = [&](int i) {
    state[i] = State::kVisiting;
    found.clear();
    for_each_dependency(i, collect);
    path.push_back(Frame{i, found});
  };
  for (int root = 0; root < count; ++root) {
    if (state[root] != State::kNew) continue;
    enter(root);
    while (!path.empty()) {
      Frame& top = path.back();
      if (top.next == top.dependencies.size()) {
        const int done = top.node;
        path.pop_back();
        state[done] = State::kFinished;
        finished(done);
        continue;
      }
      const int j = top.dependencies[top.next++];
      if (state[j] == State::kVisiting) throw InputError(cycle_message(j));
      if (state[j] == State::kNew) enter(j);
    }
  }
}

}  // namespace mlid::internal

#endif  // MLID_SRC_AERODB_DEPENDENCY_ORDER_H_
