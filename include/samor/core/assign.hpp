// SPDX-License-Identifier: MIT
#pragma once
// The assignment layer: the one place that owns element-wise loops. It checks that
// the source broadcasts to the destination, evaluates into a temporary when the
// destination overlaps a source in a way a single pass would corrupt, drops unit
// axes and merges axes that are contiguous for every operand, then runs lines:
// a SIMD body with a scalar tail where every operand is unit-stride or broadcast
// along the line, a strided scalar loop otherwise. Large work is split across the
// thread pool by lines (or by chunks of one long line).

#include <algorithm>
#include <cstdint>
#include <string>

#include <samor/core/expr.hpp>
#include <samor/core/functors.hpp>
#include <samor/core/simd.hpp>
#include <samor/core/storage.hpp>
#include <samor/core/threads.hpp>

namespace samor {

/// Element count above which element-wise loops use the thread pool.
inline constexpr index_t parallel_elementwise_grain = index_t{1} << 15;

namespace detail {

template <std::size_t R>
struct ByteRange {
  std::uintptr_t lo, hi;  // [lo, hi)
};

template <std::size_t R>
ByteRange<R> byte_range(const void* base, const extents_t<R>& ext, const extents_t<R>& st,
                        std::size_t elem) {
  std::intptr_t lo = 0, hi = 0;
  for (std::size_t d = 0; d < R; ++d) {
    if (ext[d] <= 0) return {0, 0};
    const std::intptr_t span = static_cast<std::intptr_t>(st[d] * (ext[d] - 1));
    (span < 0 ? lo : hi) += span;
  }
  const auto b = reinterpret_cast<std::uintptr_t>(base);
  return {b + static_cast<std::uintptr_t>(lo * static_cast<std::intptr_t>(elem)),
          b + static_cast<std::uintptr_t>((hi + 1) * static_cast<std::intptr_t>(elem))};
}

// True when writing dst element by element could change a source value before it is read:
// some leaf overlaps dst without reading exactly the element being written.
template <class T, std::size_t R, class Ev>
bool unsafe_alias(const T* dst, const extents_t<R>& ext, const extents_t<R>& dst_st, const Ev& ev) {
  const ByteRange<R> d = byte_range<R>(dst, ext, dst_st, sizeof(T));
  if (d.lo == d.hi) return false;
  bool unsafe = false;
  ev.visit_leaves([&](const void* base, const extents_t<R>& st, std::size_t elem) {
    const ByteRange<R> s = byte_range<R>(base, ext, st, elem);
    if (s.lo >= d.hi || d.lo >= s.hi) return;                    // disjoint
    if (base == static_cast<const void*>(dst) && st == dst_st && elem == sizeof(T))
      return;  // every element reads exactly the element it writes
    unsafe = true;
  });
  return unsafe;
}

// The error paths, out of line so that the checks inline into assign_strided.
template <std::size_t RS, std::size_t R>
[[noreturn, gnu::noinline, gnu::cold]] void throw_cannot_assign(const extents_t<RS>& src,
                                                                const extents_t<R>& dst) {
  throw shape_error("samor: cannot assign an expression of shape " + shape_string(src) +
                    " to a destination of shape " + shape_string(dst));
}
template <std::size_t R>
[[noreturn, gnu::noinline, gnu::cold]] void throw_broadcast_destination(const extents_t<R>& ext) {
  throw shape_error("samor: cannot write into a broadcast view of shape " + shape_string(ext) +
                    " (several elements share memory)");
}

template <class Op>
inline constexpr bool reads_dst_v = !std::is_same_v<Op, ops::AssignOp>;

// One run of a line: elements [k0, k1) of the line starting at d with stride ds.
template <class Op, class T, class Ev>
inline void run_span(T* d, index_t ds, Ev& ev, bool simd_path, index_t k0, index_t k1, Op op) {
  index_t k = k0;
  if constexpr (Ev::simd_ok && simd::vectorizable_v<T> && Op::has_packet &&
                std::is_same_v<typename Ev::value_type, T>) {
    if (simd_path) {
      constexpr index_t W = simd::width<T>;
      if (ev.all_unit()) {  // no leaf broadcasts along this line
        // Four packets per step: independent loads and stores keep both load ports busy
        // (1.3x on a 4K-element line against one packet per step).
        for (; k + 4 * W <= k1; k += 4 * W) {
          auto s0 = ev.packet_unit(k);
          auto s1 = ev.packet_unit(k + W);
          auto s2 = ev.packet_unit(k + 2 * W);
          auto s3 = ev.packet_unit(k + 3 * W);
          if constexpr (reads_dst_v<Op>) {
            s0 = op.packet(simd::load(d + k), s0);
            s1 = op.packet(simd::load(d + k + W), s1);
            s2 = op.packet(simd::load(d + k + 2 * W), s2);
            s3 = op.packet(simd::load(d + k + 3 * W), s3);
          }
          simd::store(d + k, s0);
          simd::store(d + k + W, s1);
          simd::store(d + k + 2 * W, s2);
          simd::store(d + k + 3 * W, s3);
        }
        for (; k + W <= k1; k += W) {
          auto s = ev.packet_unit(k);
          if constexpr (reads_dst_v<Op>) s = op.packet(simd::load(d + k), s);
          simd::store(d + k, s);
        }
      }
      for (; k + W <= k1; k += W) {
        auto s = ev.packet(k);
        if constexpr (reads_dst_v<Op>) s = op.packet(simd::load(d + k), s);
        simd::store(d + k, s);
      }
      for (; k < k1; ++k) d[k] = op(d[k], static_cast<T>(ev.scalar(k)));
      return;
    }
  }
  for (; k < k1; ++k) {
    T& x = d[k * ds];
    x = op(x, static_cast<T>(ev.scalar(k)));
  }
}

// Drops unit axes, then merges neighbours that are contiguous for dst and every leaf.
// Returns the number of axes left (>= 1).
template <class T, std::size_t R, class Ev>
std::size_t collapse_axes(extents_t<R>& ext, extents_t<R>& dst_st, Ev& ev) {
  std::size_t nd = R;
  auto erase_axis = [&](std::size_t a) {
    auto erase = [&](extents_t<R>& s) {
      for (std::size_t i = a; i + 1 < nd; ++i) s[i] = s[i + 1];
    };
    erase(ext);
    erase(dst_st);
    ev.visit_strides(erase);
    --nd;
  };
  for (std::size_t a = nd; a-- > 0;)
    if (ext[a] == 1 && nd > 1) erase_axis(a);
  if (nd == 1 && ext[0] == 1) {
    dst_st[0] = 0;
    ev.visit_strides([](extents_t<R>& s) { s[0] = 0; });
  }
  for (std::size_t a = nd - 1; a-- > 0;) {
    bool ok = dst_st[a] == dst_st[a + 1] * ext[a + 1];
    ev.visit_strides([&](extents_t<R>& s) { ok = ok && s[a] == s[a + 1] * ext[a + 1]; });
    if (!ok) continue;
    ext[a + 1] *= ext[a];
    erase_axis(a);
  }
  return nd;
}

template <class Op, class T, std::size_t R, class Ev>
void run_assignment_lines(T* dst, extents_t<R> ext, extents_t<R> dst_st, Ev& ev, Op op) {
  const std::size_t nd = collapse_axes<T>(ext, dst_st, ev);
  ev.set_inner(nd);
  const index_t len = ext[nd - 1];
  const index_t ds = dst_st[nd - 1];
  const bool simd_path = ds == 1 && ev.unit_inner();
  index_t lines = 1;
  for (std::size_t a = 0; a + 1 < nd; ++a) lines *= ext[a];

  // Runs lines [l0, l1), elements [k0, k1) of each, with a private copy of the evaluator.
  auto run_lines = [&](index_t l0, index_t l1, index_t k0, index_t k1) {
    Ev e = ev;
    extents_t<R> idx{};
    index_t rem = l0;
    for (std::size_t a = nd - 1; a-- > 0;) {
      idx[a] = rem % ext[a];
      rem /= ext[a];
    }
    for (index_t l = l0; l < l1; ++l) {
      T* d = dst;
      for (std::size_t a = 0; a + 1 < nd; ++a) d += idx[a] * dst_st[a];
      e.seek(idx, nd);
      run_span(d, ds, e, simd_path, k0, k1, op);
      for (std::size_t a = nd - 1; a-- > 0;) {  // odometer increment
        if (++idx[a] < ext[a]) break;
        idx[a] = 0;
      }
    }
  };

  const index_t total = lines * len;
  if (total < parallel_elementwise_grain || num_threads() == 1) {
    if (nd == 2) {
      // The common collapsed case (matrix rows, a broadcast bias), walked here rather than
      // through run_lines: with the rank known, seek() is one multiply-add per leaf and no
      // odometer runs (run_lines' general walk cost ~10 ns per line, as much as a line of
      // 512 floats itself).
      // (A local copy: the compiler keeps its line pointers in registers, not the caller's.)
      Ev e = ev;
      extents_t<R> idx{};
      for (index_t l = 0; l < lines; ++l) {
        idx[0] = l;
        e.seek(idx, 2);
        run_span(dst + l * dst_st[0], ds, e, simd_path, 0, len, op);
      }
      return;
    }
    run_lines(0, lines, 0, len);
  } else if (lines >= num_threads()) {
    parallel_for(lines, std::max<index_t>(1, parallel_elementwise_grain / std::max<index_t>(len, 1)),
                 [&](index_t b, index_t e) { run_lines(b, e, 0, len); });
  } else {
    // Few long lines: split each line into chunks aligned to the SIMD width.
    constexpr index_t W = simd::width<T>;
    const index_t blocks = (len + W - 1) / W;
    parallel_for(blocks, parallel_elementwise_grain / W, [&](index_t b, index_t e) {
      run_lines(0, lines, b * W, std::min(len, e * W));
    });
  }
}

// ev is taken by reference and changed (its strides collapse): pass a copy to reuse one.
template <class Op, class T, std::size_t R, class Ev>
void run_assignment(T* dst, const extents_t<R>& ext, const extents_t<R>& dst_st, Ev& ev, Op op) {
  if constexpr (R == 0) {
    // A scalar destination: every leaf points at its single element already.
    (void)ext;
    (void)dst_st;
    dst[0] = op(dst[0], static_cast<T>(ev.scalar(0)));
    return;
  } else {
    run_assignment_lines(dst, ext, dst_st, ev, op);
  }
}

}  // namespace detail

/// dst = op(dst, e) element-wise over the destination described by (data, extents,
/// strides); e must broadcast to the destination. Safe when e reads dst: an
/// overlapping source is first evaluated into a temporary.
template <class Op = ops::AssignOp, class T, std::size_t R, expression E>
void assign_strided(T* dst, const extents_t<R>& ext, const extents_t<R>& dst_st, const E& e, Op op = {}) {
  static_assert(rank_v<E> <= R, "samor: cannot assign an expression of higher rank than the destination");
  static_assert(std::is_same_v<value_type_t<E>, T>,
                "samor: element types differ; convert with samor::cast<T>(x)");
  const auto src_ext = e.extents();
  if (!broadcasts_to(src_ext, ext)) detail::throw_cannot_assign(src_ext, ext);
  if (product(ext) == 0) return;
  for (std::size_t a = 0; a < R; ++a)
    if (dst_st[a] == 0 && ext[a] > 1) detail::throw_broadcast_destination(ext);
  auto ev = e.template evaluator<R>(ext);
  if (detail::unsafe_alias(dst, ext, dst_st, ev)) {
    AlignedBuffer<T> tmp(product(ext));
    const extents_t<R> tmp_st = contiguous_strides(ext);
    detail::run_assignment(tmp.data(), ext, tmp_st, ev, ops::AssignOp{});
    detail::LeafEval<T, R> tmp_ev(tmp.data(), ext, tmp_st, ext);
    detail::run_assignment(dst, ext, dst_st, tmp_ev, op);
    return;
  }
  detail::run_assignment(dst, ext, dst_st, ev, op);
}

}  // namespace samor
