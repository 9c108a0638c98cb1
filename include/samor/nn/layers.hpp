// SPDX-License-Identifier: MIT
// The basic layers as value types: Linear, Embedding, LayerNorm, Dropout, Conv1d,
// ConvTranspose1d. Widths are template arguments (checked at compile time where two
// modules meet, see Sequential) or samor::dynamic with run-time sizes; one
// implementation serves both. Initialization follows PyTorch's defaults.
#pragma once

#include <cmath>
#include <string>

#include <samor/autograd.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/core/compiled.hpp>

namespace samor::nn {

namespace detail {
template <class T, std::size_t R>
void init_uniform(Parameter<T, R>& p, Rng& rng, double bound) {
  fill_uniform(p.value, rng, -bound, bound);
  p.zero_grad();
}
inline index_t pick_width(index_t static_width, index_t runtime_width, const char* what) {
  if (static_width != dynamic) {
    if (runtime_width != dynamic && runtime_width != static_width)
      throw shape_error(std::string(what) + ": width " + std::to_string(runtime_width) +
                        " given for a module declared with width " + std::to_string(static_width));
    return static_width;
  }
  if (runtime_width < 1) throw shape_error(std::string(what) + ": a dynamic width must be given and >= 1");
  return runtime_width;
}
}  // namespace detail

/// y = x W^T + b over the last axis. weight (Out, In), bias (Out).
template <class T, index_t In = dynamic, index_t Out = dynamic>
struct Linear {
  static constexpr index_t in_features_static = In;
  static constexpr index_t out_features_static = Out;

  Parameter<T, 2> weight;  // (out, in)
  Parameter<T, 1> bias;    // (out), empty when there is no bias
  bool has_bias = true;

  /// PyTorch's default init: U(-1/sqrt(in), 1/sqrt(in)) for weight and bias.
  explicit Linear(Rng& rng, index_t in = In, index_t out = Out, bool with_bias = true) : has_bias(with_bias) {
    const index_t i = detail::pick_width(In, in, "samor::nn::Linear (in)");
    const index_t o = detail::pick_width(Out, out, "samor::nn::Linear (out)");
    weight = Parameter<T, 2>({o, i});
    bias = Parameter<T, 1>({with_bias ? o : 0});
    const double bound = 1.0 / std::sqrt(static_cast<double>(i));
    detail::init_uniform(weight, rng, bound);
    if (with_bias) detail::init_uniform(bias, rng, bound);
  }
  index_t in_features() const { return weight.value.extents()[1]; }
  index_t out_features() const { return weight.value.extents()[0]; }

  template <std::size_t R>
  Var<T, R> operator()(Tape<T>& tape, const Var<T, R>& x) {
    auto w = tape.parameter(weight);
    if (!has_bias) return linear(x, w, nullptr);
    auto b = tape.parameter(bias);
    return linear(x, w, &b);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "weight"), weight);
    if (has_bias) f(join_name(prefix, "bias"), bias);
  }
};

/// Rows of a (count, dim) table picked by index; N(0, 1) init as in PyTorch.
template <class T>
struct Embedding {
  Parameter<T, 2> weight;  // (count, dim)

  Embedding(Rng& rng, index_t count, index_t dim) : weight({count, dim}) {
    fill_normal(weight.value, rng);
    weight.zero_grad();
  }
  /// indices (N) -> (N, dim)
  Var<T, 2> operator()(Tape<T>& tape, const Tensor<index_t, dynamic_shape<1>>& indices) {
    return index_select(tape.parameter(weight), 0, indices);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "weight"), weight);
  }
};

/// Layer normalization over the last axis: gamma = 1, beta = 0 at init.
template <class T, index_t D = dynamic>
struct LayerNorm {
  static constexpr index_t in_features_static = D;
  static constexpr index_t out_features_static = D;
  Parameter<T, 1> weight;  // gamma (d)
  Parameter<T, 1> bias;    // beta (d)
  T eps = T(1e-5);

  explicit LayerNorm(index_t d = D, T epsilon = T(1e-5)) : eps(epsilon) {
    const index_t n = detail::pick_width(D, d, "samor::nn::LayerNorm");
    weight = Parameter<T, 1>({n});
    bias = Parameter<T, 1>({n});
    weight.value.fill(T(1));
  }
  template <std::size_t R>
  Var<T, R> operator()(Tape<T>& tape, const Var<T, R>& x) {
    return layer_norm(x, tape.parameter(weight), tape.parameter(bias), eps);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "weight"), weight);
    f(join_name(prefix, "bias"), bias);
  }
};

/// Inverted dropout with its own seeded generator; identity when not training.
template <class T>
struct Dropout {
  T p = T(0);
  Rng rng;
  // Data-parallel: rows of the leading dimension that other processes of the job hold before
  // and after this process's rows. Their draws are made and left unused, so every process's
  // generator stays in step and the masks are those of one process with the whole batch.
  index_t rows_before = 0, rows_after = 0;
  explicit Dropout(T prob = T(0), std::uint64_t seed = 0) : p(prob), rng(seed) {}
  template <std::size_t R>
  Var<T, R> operator()(Tape<T>&, const Var<T, R>& x, bool training) {
    if (!training || p == T(0) || (rows_before == 0 && rows_after == 0)) return dropout(x, p, rng, training);
    const index_t per_row = x.extents()[0] > 0 ? x.size() / x.extents()[0] : 0;
    for (index_t i = 0; i < rows_before * per_row; ++i) rng.uniform();
    auto out = dropout(x, p, rng, training);
    for (index_t i = 0; i < rows_after * per_row; ++i) rng.uniform();
    return out;
  }
  template <class F>
  void for_each_parameter(const std::string&, F&&) {}
};

/// Temporal convolution, channels-last (N, L, Cin) -> (N, Lout, Cout); weight in
/// PyTorch's (Cout, Cin, K) layout, U(-1/sqrt(Cin K), 1/sqrt(Cin K)) init.
template <class T>
struct Conv1d {
  Parameter<T, 3> weight;  // (cout, cin, k)
  Parameter<T, 1> bias;    // (cout)
  index_t stride = 1, padding = 0;

  Conv1d(Rng& rng, index_t cin, index_t cout, index_t kernel, index_t stride_ = 1, index_t padding_ = 0)
      : weight({cout, cin, kernel}), bias({cout}), stride(stride_), padding(padding_) {
    const double bound = 1.0 / std::sqrt(static_cast<double>(cin * kernel));
    detail::init_uniform(weight, rng, bound);
    detail::init_uniform(bias, rng, bound);
  }
  Var<T, 3> operator()(Tape<T>& tape, const Var<T, 3>& x) {
    auto b = tape.parameter(bias);
    return conv1d(x, tape.parameter(weight), &b, stride, padding);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "weight"), weight);
    f(join_name(prefix, "bias"), bias);
  }
};

/// Transposed temporal convolution, channels-last; weight (Cin, Cout, K) as PyTorch,
/// U(-1/sqrt(Cout K), 1/sqrt(Cout K)) init.
template <class T>
struct ConvTranspose1d {
  Parameter<T, 3> weight;  // (cin, cout, k)
  Parameter<T, 1> bias;    // (cout)
  index_t stride = 1, padding = 0;

  ConvTranspose1d(Rng& rng, index_t cin, index_t cout, index_t kernel, index_t stride_ = 1, index_t padding_ = 0)
      : weight({cin, cout, kernel}), bias({cout}), stride(stride_), padding(padding_) {
    const double bound = 1.0 / std::sqrt(static_cast<double>(cout * kernel));
    detail::init_uniform(weight, rng, bound);
    detail::init_uniform(bias, rng, bound);
  }
  Var<T, 3> operator()(Tape<T>& tape, const Var<T, 3>& x) {
    auto b = tape.parameter(bias);
    return conv_transpose1d(x, tape.parameter(weight), &b, stride, padding);
  }
  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(join_name(prefix, "weight"), weight);
    f(join_name(prefix, "bias"), bias);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct Linear<float>);
SAMOR_EXTERN_TEMPLATE(struct LayerNorm<float>);
SAMOR_EXTERN_TEMPLATE(struct Embedding<float>);

}  // namespace samor::nn
