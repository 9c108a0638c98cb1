// SPDX-License-Identifier: MIT
// How modules expose their parameters: every module has
//   template <class F> void for_each_parameter(const std::string& prefix, F&& f)
// calling f(name, Parameter<T, R>&) for each parameter in a fixed order, with dotted
// names ("encoder.blocks.2.attn.in_proj.weight"). ParamRef flattens them for
// optimizers and checkpoints; their state is keyed by the index in this order.
#pragma once

#include <string>
#include <vector>

#include <samor/autograd/tape.hpp>

namespace samor::nn {

/// A parameter seen as flat arrays, with its name and extents.
template <class T>
struct ParamRef {
  std::string name;
  T* value = nullptr;
  T* grad = nullptr;
  std::vector<index_t> shape;
  index_t size = 0;
};

/// "prefix.name", or just name at the top level.
inline std::string join_name(const std::string& prefix, const std::string& name) {
  return prefix.empty() ? name : prefix + "." + name;
}

namespace detail {
// A ParamRef over a tensor's elements (grad: null for buffers).
template <class T, class X>
ParamRef<T> param_ref(const std::string& name, X& value, T* grad) {
  ParamRef<T> r;
  r.name = name;
  r.value = value.data();
  r.grad = grad;
  const auto e = value.extents();
  r.shape.assign(e.begin(), e.end());
  r.size = value.size();
  return r;
}
}  // namespace detail

/// Flat list of a module's parameters in its canonical order.
template <class T, class M>
std::vector<ParamRef<T>> parameters(M& module, const std::string& prefix = "") {
  std::vector<ParamRef<T>> out;
  module.for_each_parameter(prefix, [&](const std::string& name, auto& p) {
    out.push_back(detail::param_ref<T>(name, p.value, p.grad.data()));
  });
  return out;
}

/// Flat list of a module's buffers (non-trained state: f(name, Tensor&) through its
/// for_each_buffer), in its canonical order; grad is null.
template <class T, class M>
std::vector<ParamRef<T>> buffers(M& module, const std::string& prefix = "") {
  std::vector<ParamRef<T>> out;
  module.for_each_buffer(prefix, [&](const std::string& name, auto& tensor) {
    out.push_back(detail::param_ref<T>(name, tensor, static_cast<T*>(nullptr)));
  });
  return out;
}

/// Number of scalar parameters.
template <class T, class M>
index_t parameter_count(M& module) {
  index_t n = 0;
  for (const auto& p : parameters<T>(module)) n += p.size;
  return n;
}

/// Sets every gradient of the module to zero.
template <class M>
void zero_grad(M& module) {
  module.for_each_parameter("", [](const std::string&, auto& p) { p.zero_grad(); });
}

}  // namespace samor::nn
