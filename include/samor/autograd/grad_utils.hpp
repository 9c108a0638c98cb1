// SPDX-License-Identifier: MIT
// Gradient plumbing shared by the backward rules: reducing a broadcast gradient
// back to an operand's extents and adding it into (or, first, writing) a gradient.
#pragma once

#include <samor/autograd/tape.hpp>
#include <samor/core/reduce.hpp>
#include <samor/core/tensor.hpp>
#include <samor/core/views.hpp>

namespace samor::detail {

/// Sums g (extents of the broadcast result) down to `target` extents (NumPy
/// broadcasting in reverse): leading axes are summed away, unit axes of target summed
/// with the axis kept.
template <class T, class SG, std::size_t RT>
Tensor<T, dynamic_shape<RT>> sum_to(const TensorView<const T, SG>& g, const extents_t<RT>& target) {
  constexpr std::size_t RG = SG::rank;
  static_assert(RT <= RG, "samor: cannot reduce a gradient to a higher rank");
  Tensor<T, dynamic_shape<RT>> cur;
  const auto ge = g.extents();
  if constexpr (RG > RT) {
    // Fold the leading axes into one and sum it away.
    Tensor<T, dynamic_shape<RG>> full = g;
    extents_t<RT + 1> folded{};
    folded[0] = 1;
    for (std::size_t i = 0; i < RG - RT; ++i) folded[0] *= ge[i];
    for (std::size_t i = 0; i < RT; ++i) folded[i + 1] = ge[RG - RT + i];
    cur = sum(reshape(full, folded), 0);
  } else {
    cur = g;
  }
  for (std::size_t a = 0; a < RT; ++a) {
    if (target[a] == 1 && cur.extents()[a] != 1) {
      auto reduced = sum(cur, static_cast<index_t>(a));
      cur = reduced.unsqueeze(static_cast<index_t>(a)).eval();
    }
  }
  if (cur.extents() != target)
    throw shape_error("samor: internal: gradient of shape " + shape_string(ge) + " does not reduce to " +
                      shape_string(target));
  return cur;
}

/// dst += g reduced to dst's extents (g may be of higher rank or broadcast; a g with unit
/// extents where dst has more is broadcast onto it); dst = that instead when `assign`.
template <class T, class SD, class E>
void accumulate_grad(const TensorView<T, SD>& dst, const E& g, bool assign = false) {
  constexpr std::size_t RD = SD::rank;
  constexpr std::size_t RG = rank_v<E>;
  auto d = dst;
  if constexpr (RG <= RD) {
    bool fits = true;  // g broadcasts onto dst (lower rank, or unit extents): nothing to reduce
    if constexpr (RG == RD)
      for (std::size_t i = 0; i < RD; ++i) fits = fits && (g.extents()[i] == dst.extents()[i] || g.extents()[i] == 1);
    if (fits) {
      if (assign)
        d = g;
      else
        d += g;
      return;
    }
  }
  if constexpr (RG >= RD && RG > 0) {
    const Tensor<T, dynamic_shape<RG>> full = g;
    auto reduced = sum_to<T>(TensorView<const T, dynamic_shape<RG>>(full.data(), full.extents()), dst.extents());
    if (assign)
      d = reduced;
    else
      d += reduced;
  }
}

/// v's gradient += g (reduced to v's extents where g was broadcast). The first contribution
/// to a gradient buffer is assigned instead (Tape::grad_for_update): no zero fill, no read.
template <class T, std::size_t R, class E>
void add_grad(const Var<T, R>& v, const E& g) {
  const auto [p, fresh] = v.tape().grad_for_update(v.id());
  const TensorView<T, dynamic_shape<R>> dst(p, v.extents(), v.tape().template strides_of<R>(v.id()));
  accumulate_grad(dst, g, fresh);
}

}  // namespace samor::detail
