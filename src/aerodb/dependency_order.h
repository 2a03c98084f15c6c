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
template <typename ForEachDependency, typename Finished, typename CycleMessage>
void VisitInDependencyOrder(int count, const ForEachDependency& for_each_dependency,
                            const Finished& finished, const CycleMessage& cycle_message) {
  std::vector<int> state(count, 0);  // 0 new, 1 visiting, 2 finished
  std::function<void(int)> visit = [&](int i) {
    if (state[i] == 2) return;
    if (state[i] == 1) throw InputError(cycle_message(i));
    state[i] = 1;
    for_each_dependency(i, visit);
    state[i] = 2;
    finished(i);
  };
  for (int i = 0; i < count; ++i) visit(i);
}

}  // namespace mlid::internal

#endif  // MLID_SRC_AERODB_DEPENDENCY_ORDER_H_
