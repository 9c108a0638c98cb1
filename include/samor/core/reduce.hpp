// SPDX-License-Identifier: MIT
#pragma once
// Reductions along an axis (sum, mean, max, min, argmax, logsumexp), whole-tensor
// sums, and the fused softmax / log-softmax along an axis. Each views its input as
// (outer, n, inner) around the axis: rows (inner == 1) reduce with several SIMD
// accumulators, columns (inner > 1) reduce with SIMD across inner. Every output
// element is computed by one thread in a fixed order, so results do not depend on
// the thread count.

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include <samor/core/elementwise.hpp>
#include <samor/core/simd.hpp>
#include <samor/core/tensor.hpp>
#include <samor/core/threads.hpp>

namespace samor {

namespace detail {

// Contiguous access to any expression: the tensor's own memory when it already is
// contiguous, otherwise an evaluated copy.
template <class E>
class ContiguousInput {
 public:
  using T = value_type_t<E>;
  static constexpr std::size_t R = rank_v<E>;
  explicit ContiguousInput(const E& e) {
    if constexpr (strided_tensor<E>) {
      if (e.is_contiguous()) {
        ptr_ = e.data();
        ext_ = e.extents();
        return;
      }
    }
    copy_ = Tensor<T, dynamic_shape<R>>(e);
    ptr_ = copy_.data();
    ext_ = copy_.extents();
  }
  const T* data() const { return ptr_; }
  const extents_t<R>& extents() const { return ext_; }

 private:
  const T* ptr_ = nullptr;
  extents_t<R> ext_{};
  Tensor<T, dynamic_shape<R>> copy_;
};

struct AxisSplit {
  index_t outer, n, inner;
};
template <std::size_t R>
AxisSplit split_at(const extents_t<R>& e, std::size_t a) {
  AxisSplit s{1, e[a], 1};
  for (std::size_t i = 0; i < a; ++i) s.outer *= e[i];
  for (std::size_t i = a + 1; i < R; ++i) s.inner *= e[i];
  return s;
}
template <std::size_t R>
extents_t<R - 1> drop_axis(const extents_t<R>& e, std::size_t a) {
  extents_t<R - 1> r{};
  for (std::size_t i = 0, k = 0; i < R; ++i)
    if (i != a) r[k++] = e[i];
  return r;
}

struct SumReducer {
  template <class T>
  static T init() {
    return T(0);
  }
  template <class T>
  static T combine(T a, T b) {
    return a + b;
  }
  template <class B>
  static B combine_packet(const B& a, const B& b) {
    return a + b;
  }
  template <class T>
  static T horizontal(const simd::batch<T>& v) {
    return simd::hsum(v);
  }
};
struct MaxReducer {
  template <class T>
  static T init() {
    return -std::numeric_limits<T>::infinity();
  }
  template <class T>
  static T combine(T a, T b) {
    return b > a ? b : a;
  }
  template <class B>
  static B combine_packet(const B& a, const B& b) {
    return xsimd::max(a, b);
  }
  template <class T>
  static T horizontal(const simd::batch<T>& v) {
    return simd::hmax(v);
  }
};
struct MinReducer {
  template <class T>
  static T init() {
    return std::numeric_limits<T>::infinity();
  }
  template <class T>
  static T combine(T a, T b) {
    return b < a ? b : a;
  }
  template <class B>
  static B combine_packet(const B& a, const B& b) {
    return xsimd::min(a, b);
  }
  template <class T>
  static T horizontal(const simd::batch<T>& v) {
    return -simd::hmax(-v);
  }
};

// Reduces n contiguous values with four independent accumulators.
template <class Red, class T>
T reduce_row(const T* p, index_t n) {
  index_t k = 0;
  T acc = Red::template init<T>();
  if constexpr (simd::vectorizable_v<T>) {
    constexpr index_t W = simd::width<T>;
    if (n >= 4 * W) {
      using B = simd::batch<T>;
      B a0 = simd::load(p), a1 = simd::load(p + W), a2 = simd::load(p + 2 * W), a3 = simd::load(p + 3 * W);
      for (k = 4 * W; k + 4 * W <= n; k += 4 * W) {
        a0 = Red::combine_packet(a0, simd::load(p + k));
        a1 = Red::combine_packet(a1, simd::load(p + k + W));
        a2 = Red::combine_packet(a2, simd::load(p + k + 2 * W));
        a3 = Red::combine_packet(a3, simd::load(p + k + 3 * W));
      }
      for (; k + W <= n; k += W) a0 = Red::combine_packet(a0, simd::load(p + k));
      acc = Red::template horizontal<T>(Red::combine_packet(Red::combine_packet(a0, a1), Red::combine_packet(a2, a3)));
    }
  }
  for (; k < n; ++k) acc = Red::combine(acc, p[k]);
  return acc;
}

// out[j] = reduce over r of p[r * inner + j], j in [j0, j1). Rows outermost, so the
// input streams through once; each out[j] still combines r = 0, 1, ... in order.
template <class Red, class T>
void reduce_columns(const T* p, index_t n, index_t inner, T* out, index_t j0, index_t j1) {
  for (index_t j = j0; j < j1; ++j) out[j] = Red::template init<T>();
  for (index_t r = 0; r < n; ++r) {
    const T* row = p + r * inner;
    index_t j = j0;
    if constexpr (simd::vectorizable_v<T>) {
      constexpr index_t W = simd::width<T>;
      for (; j + W <= j1; j += W)
        simd::store(out + j, Red::combine_packet(simd::load(out + j), simd::load(row + j)));
    }
    for (; j < j1; ++j) out[j] = Red::combine(out[j], row[j]);
  }
}

// Runs f(o, j0, j1) over outer rows o and inner ranges, in parallel when large.
template <class F>
void for_outer_inner(const AxisSplit& s, F&& f) {
  const index_t work = s.outer * s.n * s.inner;
  if (work < parallel_elementwise_grain) {
    for (index_t o = 0; o < s.outer; ++o) f(o, index_t{0}, s.inner);
  } else if (s.outer >= num_threads()) {
    parallel_for(s.outer, 1, [&](index_t b, index_t e) {
      for (index_t o = b; o < e; ++o) f(o, index_t{0}, s.inner);
    });
  } else {
    parallel_for(s.inner, 64, [&](index_t b, index_t e) {
      for (index_t o = 0; o < s.outer; ++o) f(o, b, e);
    });
  }
}

template <class Red, class E>
auto reduce_axis(const E& x, index_t axis, const char* what) {
  using T = value_type_t<E>;
  constexpr std::size_t R = rank_v<E>;
  static_assert(R >= 1, "samor: reductions along an axis need rank >= 1");
  const std::size_t a = normalize_axis(axis, R, what);
  const ContiguousInput<E> in(x);
  const AxisSplit s = split_at(in.extents(), a);
  if (s.n == 0 && !std::is_same_v<Red, SumReducer>)
    throw shape_error(std::string(what) + ": axis " + std::to_string(a) + " of shape " +
                      shape_string(in.extents()) + " is empty");
  Tensor<T, dynamic_shape<R - 1>> out(drop_axis(in.extents(), a), uninitialized);
  T* o = out.data();
  const T* p = in.data();
  for_outer_inner(s, [&](index_t r, index_t j0, index_t j1) {
    const T* base = p + r * s.n * s.inner;
    if (s.inner == 1)
      o[r] = reduce_row<Red>(base, s.n);
    else
      reduce_columns<Red>(base, s.n, s.inner, o + r * s.inner, j0, j1);
  });
  return out;
}

}  // namespace detail

/// Sum along axis; the axis is removed. `x` may be any expression.
template <expression E>
auto sum(const E& x, index_t axis) {
  return detail::reduce_axis<detail::SumReducer>(x, axis, "samor::sum");
}
/// Mean along axis (sum / extent).
template <expression E>
auto mean(const E& x, index_t axis) {
  auto s = detail::reduce_axis<detail::SumReducer>(x, axis, "samor::mean");
  const index_t n = x.extents()[normalize_axis(axis, rank_v<E>, "samor::mean")];
  s *= value_type_t<E>(1) / static_cast<value_type_t<E>>(n);
  return s;
}
/// Maximum along axis (throws on an empty axis).
template <expression E>
auto max(const E& x, index_t axis) {
  return detail::reduce_axis<detail::MaxReducer>(x, axis, "samor::max");
}
/// Minimum along axis (throws on an empty axis).
template <expression E>
auto min(const E& x, index_t axis) {
  return detail::reduce_axis<detail::MinReducer>(x, axis, "samor::min");
}

/// Sum of all elements.
template <expression E>
value_type_t<E> sum(const E& x) {
  const detail::ContiguousInput<E> in(x);
  return detail::reduce_row<detail::SumReducer>(in.data(), product(in.extents()));
}
/// Mean of all elements.
template <expression E>
value_type_t<E> mean(const E& x) {
  const detail::ContiguousInput<E> in(x);
  const index_t n = product(in.extents());
  if (n == 0) throw shape_error("samor::mean: the tensor is empty");
  return detail::reduce_row<detail::SumReducer>(in.data(), n) / static_cast<value_type_t<E>>(n);
}
/// Largest element (throws when empty).
template <expression E>
value_type_t<E> max(const E& x) {
  const detail::ContiguousInput<E> in(x);
  const index_t n = product(in.extents());
  if (n == 0) throw shape_error("samor::max: the tensor is empty");
  return detail::reduce_row<detail::MaxReducer>(in.data(), n);
}

/// Index of the first maximum along axis.
template <expression E>
auto argmax(const E& x, index_t axis) {
  using T = value_type_t<E>;
  constexpr std::size_t R = rank_v<E>;
  const std::size_t a = normalize_axis(axis, R, "samor::argmax");
  const detail::ContiguousInput<E> in(x);
  const detail::AxisSplit s = detail::split_at(in.extents(), a);
  if (s.n == 0)
    throw shape_error("samor::argmax: axis " + std::to_string(a) + " of shape " +
                      shape_string(in.extents()) + " is empty");
  Tensor<index_t, dynamic_shape<R - 1>> out(detail::drop_axis(in.extents(), a));
  const T* p = in.data();
  index_t* o = out.data();
  detail::for_outer_inner(s, [&](index_t r, index_t j0, index_t j1) {
    for (index_t j = j0; j < j1; ++j) {
      const T* q = p + r * s.n * s.inner + j;
      index_t best = 0;
      T bv = q[0];
      for (index_t k = 1; k < s.n; ++k)
        if (q[k * s.inner] > bv) {
          bv = q[k * s.inner];
          best = k;
        }
      o[r * s.inner + j] = best;
    }
  });
  return out;
}

namespace detail {

/// sum_k exp(in[k] - shift) over n contiguous values, writing each exp to out[k] unless out
/// is null; SIMD for float and double (out may equal in).
template <class T>
T exp_shifted_sum(const T* in, T* out, index_t n, T shift) {
  T total = 0;
  index_t k = 0;
  if constexpr (simd::vectorizable_v<T>) {
    constexpr index_t W = simd::width<T>;
    auto acc = simd::splat(T(0));
    const auto sh = simd::splat(shift);
    for (; k + W <= n; k += W) {
      auto v = xsimd::exp(simd::load(in + k) - sh);
      if (out) simd::store(out + k, v);
      acc += v;
    }
    if (k < n) {
      // The tail through one padded register (exp(-inf) = 0 adds nothing): short rows such
      // as attention over 24 joints would otherwise spend most of their time in scalar exp.
      alignas(64) T buf[W];
      for (index_t i = 0; i < W; ++i) buf[i] = k + i < n ? in[k + i] : -std::numeric_limits<T>::infinity();
      const auto v = xsimd::exp(simd::load(buf) - sh);
      acc += v;
      if (out) {
        simd::store(buf, v);
        for (index_t i = 0; k + i < n; ++i) out[k + i] = buf[i];
      }
      k = n;
    }
    total = simd::hsum(acc);
  }
  for (; k < n; ++k) {
    const T v = std::exp(in[k] - shift);
    if (out) out[k] = v;
    total += v;
  }
  return total;
}

// The softmax family on (outer, n, inner): out = softmax (Log = false) or
// log_softmax (Log = true), or, with Lse, only the log-sum-exp per column.
template <bool Log, class T>
void softmax_rows(const T* p, T* out, const AxisSplit& s, index_t r, index_t j0, index_t j1) {
  const T* base = p + r * s.n * s.inner;
  T* ob = out + r * s.n * s.inner;
  if (s.inner == 1) {
    const T m = reduce_row<MaxReducer>(base, s.n);
    const T shift = std::isfinite(m) ? m : T(0);
    const T total = exp_shifted_sum(base, Log ? static_cast<T*>(nullptr) : ob, s.n, shift);
    if constexpr (Log) {
      const T l = shift + std::log(total);
      for (index_t i = 0; i < s.n; ++i) ob[i] = base[i] - l;
    } else {
      const T inv = T(1) / total;
      for (index_t i = 0; i < s.n; ++i) ob[i] *= inv;
    }
    return;
  }
  for (index_t j = j0; j < j1; ++j) {
    T m = -std::numeric_limits<T>::infinity();
    for (index_t k = 0; k < s.n; ++k) m = std::max(m, base[k * s.inner + j]);
    const T shift = std::isfinite(m) ? m : T(0);
    T total = 0;
    for (index_t k = 0; k < s.n; ++k) {
      const T v = std::exp(base[k * s.inner + j] - shift);
      if constexpr (!Log) ob[k * s.inner + j] = v;
      total += v;
    }
    if constexpr (Log) {
      const T l = shift + std::log(total);
      for (index_t k = 0; k < s.n; ++k) ob[k * s.inner + j] = base[k * s.inner + j] - l;
    } else {
      const T inv = T(1) / total;
      for (index_t k = 0; k < s.n; ++k) ob[k * s.inner + j] *= inv;
    }
  }
}

template <bool Log, class E>
auto softmax_impl(const E& x, index_t axis, const char* what) {
  using T = value_type_t<E>;
  constexpr std::size_t R = rank_v<E>;
  const std::size_t a = normalize_axis(axis, R, what);
  const ContiguousInput<E> in(x);
  const AxisSplit s = split_at(in.extents(), a);
  Tensor<T, shape_type_t<E>> out(in.extents(), uninitialized);
  for_outer_inner(s, [&](index_t r, index_t j0, index_t j1) {
    softmax_rows<Log>(in.data(), out.data(), s, r, j0, j1);
  });
  return out;
}

}  // namespace detail

/// Softmax along axis, max-shifted for stability (a row of -inf gives NaN, as in PyTorch).
template <expression E>
auto softmax(const E& x, index_t axis) {
  static_assert(std::is_floating_point_v<value_type_t<E>>, "samor::softmax: needs floating point");
  return detail::softmax_impl<false>(x, axis, "samor::softmax");
}
/// log(softmax(x)) along axis, computed stably.
template <expression E>
auto log_softmax(const E& x, index_t axis) {
  static_assert(std::is_floating_point_v<value_type_t<E>>, "samor::log_softmax: needs floating point");
  return detail::softmax_impl<true>(x, axis, "samor::log_softmax");
}

/// log(sum(exp(x))) along axis, max-shifted for stability.
template <expression E>
auto logsumexp(const E& x, index_t axis) {
  using T = value_type_t<E>;
  static_assert(std::is_floating_point_v<T>, "samor::logsumexp: needs floating point");
  constexpr std::size_t R = rank_v<E>;
  const std::size_t a = normalize_axis(axis, R, "samor::logsumexp");
  const detail::ContiguousInput<E> in(x);
  const detail::AxisSplit s = detail::split_at(in.extents(), a);
  Tensor<T, dynamic_shape<R - 1>> out(detail::drop_axis(in.extents(), a), uninitialized);
  const T* p = in.data();
  T* o = out.data();
  detail::for_outer_inner(s, [&](index_t r, index_t j0, index_t j1) {
    for (index_t j = j0; j < j1; ++j) {
      const T* q = p + r * s.n * s.inner + j;
      T m = -std::numeric_limits<T>::infinity();
      for (index_t k = 0; k < s.n; ++k) m = std::max(m, q[k * s.inner]);
      if (!std::isfinite(m)) {
        o[r * s.inner + j] = m;  // all -inf (or empty): -inf; +inf stays +inf
        continue;
      }
      T total = 0;
      for (index_t k = 0; k < s.n; ++k) total += std::exp(q[k * s.inner] - m);
      o[r * s.inner + j] = m + std::log(total);
    }
  });
  return out;
}

}  // namespace samor
