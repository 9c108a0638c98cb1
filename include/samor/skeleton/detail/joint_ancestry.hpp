// SPDX-License-Identifier: MIT
// Ancestry in a joint tree given as parents per joint (-1 at a root): what the decode's mends
// (limb_clearance.hpp, contact_planting.hpp) ask of the tree to find the joints a limb moves.
#pragma once

#include <cstddef>
#include <vector>

namespace samor::detail {

/// Whether joint `anc` is j itself or above it on j's way to the root.
inline bool is_self_or_ancestor(const std::vector<int>& parents, int anc, int j) {
  for (; j >= 0; j = parents[static_cast<std::size_t>(j)])
    if (j == anc) return true;
  return false;
}

}  // namespace samor::detail
