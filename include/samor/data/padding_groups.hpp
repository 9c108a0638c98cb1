// SPDX-License-Identifier: MIT
#pragma once
// How to cut one batch of rigs of different sizes into runs that each pad only to their own
// largest rig. A padded batch costs about (windows x its largest joint count) rows in every
// layer; the main job's batches of 16 windows from the whole zoo pad to a median of 57 joints,
// 1.76 padded rows per real one. Sorted by joint count and cut into up to four runs, they pad
// to about 1.1 rows per real one, while the batch itself (which windows, how many of each
// size) stays what the sampler drew: only how it is laid out in memory changes.
//
//   const auto plan = samor::data::plan_padding_groups(batch.joint_counts, 4);
//   for (index_t g = 0; g < plan.count(); ++g)
//     plan.items(g);  // batch items of run g, in ascending joint count

#include <algorithm>
#include <limits>
#include <numeric>
#include <string>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>

namespace samor::data {

/// A batch's items in ascending joint count (`order`, a permutation of 0 .. B - 1), cut into
/// runs: run g is order[bounds[g]] .. order[bounds[g + 1] - 1].
struct PaddingGroups {
  std::vector<index_t> order;   // B: batch items, ascending joint count (stable)
  std::vector<index_t> bounds;  // count() + 1: 0 = bounds[0] < ... < bounds[count()] = B

  index_t count() const noexcept { return bounds.empty() ? 0 : static_cast<index_t>(bounds.size()) - 1; }
  /// The batch items of run g, in ascending joint count.
  std::vector<index_t> items(index_t g) const {
    return {order.begin() + static_cast<std::ptrdiff_t>(bounds.at(static_cast<std::size_t>(g))),
            order.begin() + static_cast<std::ptrdiff_t>(bounds.at(static_cast<std::size_t>(g) + 1))};
  }
  /// Where batch item b sits in `order`.
  std::vector<index_t> positions() const {
    std::vector<index_t> pos(order.size());
    for (std::size_t i = 0; i < order.size(); ++i) pos[static_cast<std::size_t>(order[i])] = static_cast<index_t>(i);
    return pos;
  }
};

/// The padded rows of the plan: sum over runs of (windows x largest joint count).
inline long long padded_rows(const PaddingGroups& plan, const std::vector<index_t>& joint_counts) {
  long long rows = 0;
  for (index_t g = 0; g < plan.count(); ++g) {
    const auto b0 = static_cast<std::size_t>(plan.bounds[static_cast<std::size_t>(g)]);
    const auto b1 = static_cast<std::size_t>(plan.bounds[static_cast<std::size_t>(g) + 1]);
    rows += static_cast<long long>(b1 - b0) * joint_counts[static_cast<std::size_t>(plan.order[b1 - 1])];
  }
  return rows;
}

/// The cut of a batch with these joint counts into at most max_groups runs of ascending
/// joint count that minimizes padded rows + run_cost x (runs - 1): run_cost is what one more
/// run costs (its layers' fixed overheads), in padded rows. Exact (dynamic programming over
/// the sorted counts, O(max_groups B^2)). Throws samor::error for an empty batch, a count
/// below 1 or max_groups < 1.
inline PaddingGroups plan_padding_groups(const std::vector<index_t>& joint_counts, index_t max_groups,
                                         double run_cost = 16.0) {
  if (joint_counts.empty()) throw error("samor::data::plan_padding_groups: an empty batch");
  if (max_groups < 1) throw error("samor::data::plan_padding_groups: max_groups must be >= 1, got " + std::to_string(max_groups));
  for (index_t j : joint_counts)
    if (j < 1) throw error("samor::data::plan_padding_groups: a joint count of " + std::to_string(j));
  const std::size_t B = joint_counts.size();
  PaddingGroups plan;
  plan.order.resize(B);
  std::iota(plan.order.begin(), plan.order.end(), index_t{0});
  std::stable_sort(plan.order.begin(), plan.order.end(), [&](index_t a, index_t b) {
    return joint_counts[static_cast<std::size_t>(a)] < joint_counts[static_cast<std::size_t>(b)];
  });
  auto joints_at = [&](std::size_t i) { return static_cast<double>(joint_counts[static_cast<std::size_t>(plan.order[i])]); };
  const std::size_t G = std::min(static_cast<std::size_t>(max_groups), B);
  // cost[g][e]: the least cost of the first e sorted items in g runs; cut[g][e]: where its last run starts.
  constexpr double inf = std::numeric_limits<double>::infinity();
  std::vector<std::vector<double>> cost(G + 1, std::vector<double>(B + 1, inf));
  std::vector<std::vector<std::size_t>> cut(G + 1, std::vector<std::size_t>(B + 1, 0));
  cost[0][0] = 0;
  for (std::size_t g = 1; g <= G; ++g)
    for (std::size_t e = g; e <= B; ++e)
      for (std::size_t s = g - 1; s < e; ++s) {
        const double c = cost[g - 1][s] + static_cast<double>(e - s) * joints_at(e - 1) + (g > 1 ? run_cost : 0.0);
        if (c < cost[g][e]) {
          cost[g][e] = c;
          cut[g][e] = s;
        }
      }
  std::size_t best = 1;
  for (std::size_t g = 2; g <= G; ++g)
    if (cost[g][B] < cost[best][B]) best = g;  // ties keep fewer runs
  plan.bounds.assign(best + 1, 0);
  std::size_t e = B;
  for (std::size_t g = best; g >= 1; --g) {
    plan.bounds[g] = static_cast<index_t>(e);
    e = cut[g][e];
  }
  return plan;
}

}  // namespace samor::data
