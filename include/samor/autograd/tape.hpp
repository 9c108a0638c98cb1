// SPDX-License-Identifier: MIT
// Reverse-mode automatic differentiation over tensor-level operations.
//
// A Tape<T> records nodes in creation order; each node owns (or borrows) a value
// buffer and, once needed, a gradient buffer, plus the backward rule that pushes its
// gradient into its inputs. backward() is a reverse loop over the nodes: no
// recursion, no per-scalar variables. Var<T, R> is a cheap handle (tape, node id)
// with a rank known at compile time; its extents are dynamic.
//
// Buffers are recycled through a pool when the tape is cleared, so a training loop that
// clears its tape every step stops allocating after step one. A buffer serves any request
// up to its size (and at least half of it), so batches whose shapes vary (padded joint
// counts) reuse the same memory; whatever a step did not reuse is freed at the next
// clear, so the pool never holds more than about one step's buffers.
#pragma once

#include <cstring>
#include <deque>
#include <functional>
#include <map>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/storage.hpp>
#include <samor/core/tensor.hpp>
#include <samor/core/compiled.hpp>

namespace samor {

template <class T>
class Tape;
template <class T, std::size_t R>
class Var;

namespace detail {
inline thread_local int no_grad_depth = 0;
}

/// While alive, operations on this thread record no backward rules (inference).
class NoGrad {
 public:
  NoGrad() { ++detail::no_grad_depth; }
  ~NoGrad() { --detail::no_grad_depth; }
  NoGrad(const NoGrad&) = delete;
  NoGrad& operator=(const NoGrad&) = delete;
};

/// True unless a NoGrad scope is active on this thread.
inline bool grad_enabled() noexcept { return detail::no_grad_depth == 0; }

/// A parameter: a value and the gradient that backward accumulates into.
template <class T, std::size_t R>
struct Parameter {
  Tensor<T, dynamic_shape<R>> value;  // any extents
  Tensor<T, dynamic_shape<R>> grad;   // same extents as value

  Parameter() = default;
  explicit Parameter(const extents_t<R>& ext) : value(ext), grad(ext) {}
  void zero_grad() { grad.fill(T(0)); }
};

/// The record of a computation, for one element type T.
template <class T>
class Tape {
 public:
  static constexpr std::size_t max_rank = 8;

  Tape() = default;
  Tape(const Tape&) = delete;
  Tape& operator=(const Tape&) = delete;

  /// Number of recorded nodes.
  std::size_t size() const noexcept { return nodes_.size(); }

  /// Forgets every node; buffers go back to the pool for the next step (and the pooled
  /// buffers this step did not reuse are freed). Clearing an empty tape keeps the pool, so
  /// a loop that clears both before and after each step still reuses last step's memory.
  void clear() {
    if (nodes_.empty()) return;
    pool_.clear();
    for (auto& n : nodes_) {
      recycle(std::move(n.value_buf));
      recycle(std::move(n.grad_buf));
    }
    nodes_.clear();
  }

  /// A node whose value is a copy of x; no gradient flows into it.
  template <expression E>
  Var<T, rank_v<E>> constant(const E& x) {
    constexpr std::size_t R = rank_v<E>;
    auto v = make<R>(x.extents(), false);
    v.value() = x;
    return v;
  }

  /// A node that borrows x's memory (no copy); x must outlive the tape's use of it.
  template <class S>
  Var<T, S::rank> input(const Tensor<T, S>& x) {
    return borrow<S::rank>(const_cast<T*>(x.data()), x.extents(), nullptr, false);
  }

  /// A leaf for a parameter: borrows its value, accumulates into its grad.
  template <std::size_t R>
  Var<T, R> parameter(Parameter<T, R>& p) {
    if (p.grad.extents() != p.value.extents()) p.grad = Tensor<T, dynamic_shape<R>>(p.value.extents());
    return borrow<R>(p.value.data(), p.value.extents(), p.grad.data(), true);
  }

  /// A leaf that borrows a tensor and accumulates its gradient into `grad` (same extents).
  template <std::size_t R>
  Var<T, R> leaf(Tensor<T, dynamic_shape<R>>& value, Tensor<T, dynamic_shape<R>>& grad) {
    if (grad.extents() != value.extents())
      throw shape_error("samor::Tape::leaf: gradient shape " + shape_string(grad.extents()) +
                        " differs from value shape " + shape_string(value.extents()));
    return borrow<R>(value.data(), value.extents(), grad.data(), true);
  }

  /// A fresh node with uninitialized value (the caller writes every element) that
  /// requires a gradient when `requires_grad` and gradients are enabled.
  template <std::size_t R>
  Var<T, R> make(const extents_t<R>& ext, bool requires_grad) {
    Node& n = push<R>(ext, requires_grad && grad_enabled());
    n.value_buf = acquire(product(ext), false);
    n.value = n.value_buf.data();
    return Var<T, R>(this, static_cast<int>(nodes_.size() - 1));
  }

  /// A node that aliases part of another node's value with new extents and strides
  /// (views: reshape, permute, slice ...) and shares its gradient buffer the same way,
  /// so gradients reach the source with no copy and no backward rule.
  template <std::size_t R>
  Var<T, R> alias(int source, T* value, const extents_t<R>& ext, const extents_t<R>& strides) {
    const bool rg = node(source).requires_grad;
    Node& n = push<R>(ext, rg);
    n.value = value;
    for (std::size_t i = 0; i < R; ++i) n.strides[i] = strides[i];
    n.strided = true;
    const int id = static_cast<int>(nodes_.size() - 1);
    if (rg) {
      T* sg = grad_ptr(source);
      Node& a = nodes_[static_cast<std::size_t>(id)];
      a.grad = sg + (a.value - node(source).value);
    }
    return Var<T, R>(this, id);
  }

  /// Sets the backward rule of node id; ignored when the node needs no gradient.
  void set_backward(int id, std::function<void()> rule) {
    Node& n = node(id);
    if (n.requires_grad) n.backward = std::move(rule);
  }

  /// Back-propagates from a rank-0 node: its gradient is seeded with 1.
  template <std::size_t R>
  void backward(const Var<T, R>& root) {
    static_assert(R == 0, "samor::Tape::backward: the root must be a scalar (rank 0); reduce it first");
    Node& r = node(root.id());
    if (!r.requires_grad) throw error("samor::Tape::backward: the root does not depend on any parameter");
    grad_ptr(root.id())[0] += T(1);
    for (int id = root.id(); id >= 0; --id) {
      Node& n = nodes_[static_cast<std::size_t>(id)];
      if (n.backward && n.grad) n.backward();
    }
  }

  // --- node access (used by Var and the ops) ---
  std::size_t rank_of(int id) const { return node(id).rank; }
  bool requires_grad(int id) const { return node(id).requires_grad; }
  T* value_ptr(int id) const { return node(id).value; }
  template <std::size_t R>
  extents_t<R> extents_of(int id) const {
    const Node& n = node(id);
    extents_t<R> e{};
    for (std::size_t i = 0; i < R; ++i) e[i] = n.ext[i];
    return e;
  }
  template <std::size_t R>
  extents_t<R> strides_of(int id) const {
    const Node& n = node(id);
    extents_t<R> s{};
    if (n.strided) {
      for (std::size_t i = 0; i < R; ++i) s[i] = n.strides[i];
    } else {
      s = contiguous_strides(extents_of<R>(id));
    }
    return s;
  }
  bool has_grad(int id) const { return node(id).grad != nullptr; }
  /// For a backward rule about to add its contribution to node id's gradient: the buffer,
  /// and whether it is fresh (allocated just now and uninitialized, so the rule must assign
  /// every element instead of adding: no zero fill, no read). Only a node that owns its whole
  /// gradient buffer gets a fresh one; aliases and parameters' gradients always accumulate.
  std::pair<T*, bool> grad_for_update(int id) {
    Node& n = node(id);
    if (!n.grad && !n.strided && n.count > 0) return {allocate_grad(n, false), true};
    return {grad_ptr(id), false};
  }
  /// The gradient buffer of a node, allocated zeroed on first use. Aliases share
  /// their source's gradient buffer (same strides as their value).
  T* grad_ptr(int id) {
    Node& n = node(id);
    if (!n.grad) {
      if (n.strided) throw error("samor::Tape: internal: gradient of an alias requested before its source");
      allocate_grad(n, true);
    }
    return n.grad;
  }
 private:
  struct Node {
    std::size_t rank = 0;
    std::array<index_t, max_rank> ext{};
    std::array<index_t, max_rank> strides{};
    index_t count = 0;
    bool strided = false;  // value/grad use `strides` (alias nodes)
    bool requires_grad = false;
    T* value = nullptr;
    T* grad = nullptr;
    AlignedBuffer<T> value_buf, grad_buf;
    std::function<void()> backward;
  };

  // Gives a node its gradient buffer from the pool (zeroed, or uninitialized for a rule that
  // assigns every element).
  T* allocate_grad(Node& n, bool zero) {
    n.grad_buf = acquire(n.count, zero);
    n.grad = n.grad_buf.data();
    return n.grad;
  }

  template <std::size_t R>
  Node& push(const extents_t<R>& ext, bool requires_grad) {
    static_assert(R <= max_rank, "samor::Tape: rank too large");
    nodes_.emplace_back();
    Node& n = nodes_.back();
    n.rank = R;
    for (std::size_t i = 0; i < R; ++i) {
      if (ext[i] < 0) throw shape_error("samor::Tape: negative extent in " + shape_string(ext));
      n.ext[i] = ext[i];
    }
    n.count = product(ext);
    n.requires_grad = requires_grad;
    return n;
  }

  template <std::size_t R>
  Var<T, R> borrow(T* value, const extents_t<R>& ext, T* grad, bool requires_grad) {
    Node& n = push<R>(ext, requires_grad && grad_enabled());
    n.value = value;
    if (n.requires_grad) n.grad = grad;
    return Var<T, R>(this, static_cast<int>(nodes_.size() - 1));
  }

  Node& node(int id) {
    if (id < 0 || static_cast<std::size_t>(id) >= nodes_.size())
      throw error("samor::Tape: a Var refers to node " + std::to_string(id) + " of a tape with " +
                  std::to_string(nodes_.size()) + " nodes (was the tape cleared?)");
    return nodes_[static_cast<std::size_t>(id)];
  }
  const Node& node(int id) const { return const_cast<Tape*>(this)->node(id); }

  AlignedBuffer<T> acquire(index_t n, bool zero) {
    auto it = pool_.lower_bound(n);  // the smallest pooled buffer that is large enough
    if (n > 0 && it != pool_.end() && it->first <= 2 * n) {
      AlignedBuffer<T> b = std::move(it->second);
      pool_.erase(it);
      if (zero && n > 0) std::memset(static_cast<void*>(b.data()), 0, sizeof(T) * static_cast<std::size_t>(n));
      return b;
    }
    return zero ? AlignedBuffer<T>(n) : AlignedBuffer<T>(n, uninitialized);
  }
  void recycle(AlignedBuffer<T>&& b) {
    if (b.size() > 0) pool_.emplace(b.size(), std::move(b));
  }

  std::deque<Node> nodes_;
  std::multimap<index_t, AlignedBuffer<T>> pool_;  // by size
};

/// Handle to a node of a Tape: rank R known at compile time, extents at run time.
template <class T, std::size_t R>
class Var {
 public:
  using value_type = T;
  static constexpr std::size_t rank = R;

  Var() = default;
  Var(Tape<T>* tape, int id) : tape_(tape), id_(id) {}

  Tape<T>& tape() const {
    if (!tape_) throw error("samor::Var: empty variable");
    return *tape_;
  }
  int id() const noexcept { return id_; }
  extents_t<R> extents() const { return tape().template extents_of<R>(id_); }
  index_t extent(index_t axis) const { return extents()[normalize_axis(axis, R, "samor::Var::extent")]; }
  index_t size() const { return product(extents()); }
  bool requires_grad() const { return tape().requires_grad(id_); }

  /// The value (writable: ops fill fresh nodes through it).
  TensorView<T, dynamic_shape<R>> value() const {
    return TensorView<T, dynamic_shape<R>>(tape().value_ptr(id_), extents(), tape().template strides_of<R>(id_));
  }
  /// The gradient, allocated zeroed on first access.
  TensorView<T, dynamic_shape<R>> grad() const {
    return TensorView<T, dynamic_shape<R>>(tape().grad_ptr(id_), extents(), tape().template strides_of<R>(id_));
  }
  bool has_grad() const { return tape().has_grad(id_); }
  /// The value of a scalar node.
  T item() const
    requires(R == 0)
  {
    return tape().value_ptr(id_)[0];
  }

 private:
  Tape<T>* tape_ = nullptr;
  int id_ = -1;
};

/// Back-propagates from a scalar loss into every parameter it depends on.
template <class T>
void backward(const Var<T, 0>& loss) {
  loss.tape().backward(loss);
}

/// A copy of v's value that no gradient flows through.
template <class T, std::size_t R>
Var<T, R> detach(const Var<T, R>& v) {
  auto out = v.tape().template make<R>(v.extents(), false);
  out.value() = v.value();
  return out;
}

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class Tape<float>);

}  // namespace samor
