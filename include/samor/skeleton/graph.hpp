// SPDX-License-Identifier: MIT
// The kinematic graph of a skeleton as the transformer sees it: adjacency, hop
// distance (clipped), and an edge type for every ordered joint pair. Attention heads
// add a learned bias indexed by (hop, edge type) to their logits.
#pragma once

#include <algorithm>
#include <cstdint>
#include <deque>
#include <vector>

#include <samor/core/tensor.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor {

/// Kind of relation of joint j as seen from joint i.
enum class EdgeType : std::uint8_t {
  self = 0,          // i == j
  parent = 1,        // j is i's parent
  child = 2,         // j is i's child
  sibling = 3,       // same parent
  end_effector = 4,  // j is a leaf (no child joints), none of the above
  other = 5,
};
inline constexpr int edge_type_count = 6;

/// Pairwise structure of a skeleton's J joints.
struct SkeletonGraph {
  index_t joints = 0;
  int max_hop = 5;
  Tensor<std::uint8_t, dynamic_shape<2>> adjacency;  // (J, J): 1 where parent/child
  Tensor<std::uint8_t, dynamic_shape<2>> hops;       // (J, J): tree distance, clipped at max_hop
  Tensor<std::uint8_t, dynamic_shape<2>> edge_types; // (J, J): EdgeType of j seen from i

  /// Index into a (max_hop + 1) x edge_type_count bias table.
  index_t bias_index(index_t i, index_t j) const {
    return static_cast<index_t>(hops(i, j)) * edge_type_count + static_cast<index_t>(edge_types(i, j));
  }
  index_t bias_table_size() const { return (max_hop + 1) * edge_type_count; }
};

/// Builds the graph of a skeleton (tree distances by breadth-first search from each joint).
inline SkeletonGraph build_graph(const Skeleton& sk, int max_hop = 5) {
  sk.validate();
  if (max_hop < 1 || max_hop > 255) throw error("samor::build_graph: max_hop must be in [1, 255]");
  const index_t J = sk.joint_count();
  SkeletonGraph g;
  g.joints = J;
  g.max_hop = max_hop;
  g.adjacency = Tensor<std::uint8_t, dynamic_shape<2>>({J, J});
  g.hops = Tensor<std::uint8_t, dynamic_shape<2>>({J, J});
  g.edge_types = Tensor<std::uint8_t, dynamic_shape<2>>({J, J});
  std::vector<std::vector<int>> nbr(static_cast<std::size_t>(J));
  std::vector<bool> leaf(static_cast<std::size_t>(J), true);
  for (index_t j = 0; j < J; ++j) {
    const int p = sk.parents[static_cast<std::size_t>(j)];
    if (p >= 0) {
      nbr[static_cast<std::size_t>(j)].push_back(p);
      nbr[static_cast<std::size_t>(p)].push_back(static_cast<int>(j));
      g.adjacency(j, p) = g.adjacency(p, j) = 1;
      leaf[static_cast<std::size_t>(p)] = false;
    }
  }
  std::vector<int> dist(static_cast<std::size_t>(J));
  for (index_t i = 0; i < J; ++i) {
    std::fill(dist.begin(), dist.end(), -1);
    std::deque<int> queue{static_cast<int>(i)};
    dist[static_cast<std::size_t>(i)] = 0;
    while (!queue.empty()) {
      const int u = queue.front();
      queue.pop_front();
      for (int v : nbr[static_cast<std::size_t>(u)])
        if (dist[static_cast<std::size_t>(v)] < 0) {
          dist[static_cast<std::size_t>(v)] = dist[static_cast<std::size_t>(u)] + 1;
          queue.push_back(v);
        }
    }
    for (index_t j = 0; j < J; ++j) {
      const int d = dist[static_cast<std::size_t>(j)];
      // Joints of separate trees (several roots) are "far".
      g.hops(i, j) = static_cast<std::uint8_t>(d < 0 ? max_hop : std::min(d, max_hop));
      const int pi = sk.parents[static_cast<std::size_t>(i)], pj = sk.parents[static_cast<std::size_t>(j)];
      EdgeType t = EdgeType::other;
      if (i == j) t = EdgeType::self;
      else if (pi == j) t = EdgeType::parent;
      else if (pj == i) t = EdgeType::child;
      else if (pi >= 0 && pi == pj) t = EdgeType::sibling;
      else if (leaf[static_cast<std::size_t>(j)]) t = EdgeType::end_effector;
      g.edge_types(i, j) = static_cast<std::uint8_t>(t);
    }
  }
  return g;
}

}  // namespace samor
