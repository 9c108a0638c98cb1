// SPDX-License-Identifier: MIT
// Training checkpoints on top of safetensors: parameters ("param.<name>"), Adam
// moments ("adam.m.<name>", "adam.v.<name>"), and in the metadata the step, the
// optimizer's step count, named RNG states and the caller's own entries (model
// configuration, normalization statistics ...), and a content hash of all of it. Loading
// checks the hash, every name, dtype and shape and that every value is finite before
// anything is copied, so a corrupt or mismatched file leaves the model untouched.
#pragma once

#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <samor/core/random.hpp>
#include <samor/io/safetensors.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/optim/adam.hpp>

namespace samor::io {

/// What a checkpoint holds besides tensors.
struct TrainingState {
  long long step = 0;                                  // the caller's step counter
  std::map<std::string, Rng::state_type> rngs;        // named generator states
  std::map<std::string, std::string> metadata;        // free-form (config, statistics ...)
};

namespace detail {

inline std::string rng_to_string(const Rng::state_type& s) {
  char buf[4 * 17 + 4];
  std::snprintf(buf, sizeof buf, "%016llx,%016llx,%016llx,%016llx", static_cast<unsigned long long>(s[0]),
                static_cast<unsigned long long>(s[1]), static_cast<unsigned long long>(s[2]),
                static_cast<unsigned long long>(s[3]));
  return buf;
}
inline Rng::state_type rng_from_string(const std::string& text, const std::string& where) {
  Rng::state_type s{};
  std::size_t pos = 0;
  for (int i = 0; i < 4; ++i) {
    const std::size_t end = i < 3 ? text.find(',', pos) : text.size();
    if (end == std::string::npos || end - pos != 16)
      throw io_error(where + ": malformed RNG state '" + text + "'");
    unsigned long long v = 0;
    for (std::size_t k = pos; k < end; ++k) {
      const char c = text[k];
      const int d = c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : -1;
      if (d < 0) throw io_error(where + ": malformed RNG state '" + text + "'");
      v = v * 16 + static_cast<unsigned long long>(d);
    }
    s[static_cast<std::size_t>(i)] = v;
    pos = end + 1;
  }
  return s;
}
inline long long int_from_string(const std::string& text, const std::string& where) {
  if (text.empty()) throw io_error(where + ": empty integer");
  std::size_t used = 0;
  long long v = 0;
  try {
    v = std::stoll(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != text.size()) throw io_error(where + ": '" + text + "' is not an integer");
  return v;
}

template <class T>
void add_flat(SafetensorsWriter& w, const std::string& name, const T* data, const std::vector<index_t>& shape) {
  index_t n = 1;
  for (auto e : shape) n *= e;
  TensorView<const T, dynamic_shape<1>> flat(data, {n});
  // safetensors wants the real shape: write flat bytes under the given shape.
  w.add_with_shape(name, flat, shape);
}

}  // namespace detail

/// Writes parameters, optional Adam state, the training state and optional buffers
/// (non-trained state such as EMA codebooks, stored as "buffer.NAME") to path (atomically).
template <class T>
void save_checkpoint(const std::filesystem::path& path, const std::vector<nn::ParamRef<T>>& params,
                     const optim::Adam<T>* adam, const TrainingState& state,
                     const std::vector<nn::ParamRef<T>>& buffers = {}) {
  SafetensorsWriter w;
  for (const auto& p : params) detail::add_flat(w, "param." + p.name, p.value, p.shape);
  for (const auto& b : buffers) detail::add_flat(w, "buffer." + b.name, b.value, b.shape);
  if (adam && adam->state_size() > 0) {
    auto& a = const_cast<optim::Adam<T>&>(*adam);
    if (a.state_size() != params.size())
      throw error("samor::io::save_checkpoint: optimizer state for " + std::to_string(a.state_size()) +
                  " parameters, given " + std::to_string(params.size()));
    for (std::size_t i = 0; i < params.size(); ++i) {
      detail::add_flat(w, "adam.m." + params[i].name, a.first_moment(i).data(), params[i].shape);
      detail::add_flat(w, "adam.v." + params[i].name, a.second_moment(i).data(), params[i].shape);
    }
    w.set_metadata("samor.adam.steps", std::to_string(a.steps()));
  }
  w.set_metadata("samor.format", "samor-checkpoint-2");
  w.set_metadata("samor.step", std::to_string(state.step));
  for (const auto& [name, s] : state.rngs) w.set_metadata("samor.rng." + name, detail::rng_to_string(s));
  for (const auto& [k, v] : state.metadata) {
    if (k.rfind("samor.", 0) == 0)
      throw error("samor::io::save_checkpoint: metadata key '" + k + "' uses the reserved prefix 'samor.'");
    w.set_metadata(k, v);
  }
  w.set_metadata(content_hash_key, w.content_hash());
  w.write(path);
}

/// Throws samor::error unless the checkpoint carries optimizer state: a model in its shipped
/// form (weights only) cannot continue a training run exactly. `who` prefixes the message.
inline void require_training_state(const SafetensorsFile& f, const std::string& where, const std::string& who) {
  if (!f.metadata().count("samor.adam.steps"))
    throw error(who + ": " + where + " holds weights only (a shipped model, no optimizer state); training cannot resume "
                "from it: start a new run");
}

/// Reads a checkpoint into params (and adam and buffers when given). Every tensor is
/// checked first; on any mismatch io_error names it and nothing is modified.
template <class T>
TrainingState load_checkpoint(const std::filesystem::path& path, const std::vector<nn::ParamRef<T>>& params,
                              optim::Adam<T>* adam, const std::vector<nn::ParamRef<T>>& buffers = {}) {
  const auto f = SafetensorsFile::open(path);
  const std::string where = path.string();
  const auto& meta = f.metadata();
  auto meta_at = [&](const std::string& key) -> const std::string& {
    const auto it = meta.find(key);
    if (it == meta.end()) throw io_error(where + ": missing metadata '" + key + "' (not a samor checkpoint?)");
    return it->second;
  };
  // Format 2 records a content hash of everything in the file; format 1 (before 2026-12-18)
  // has none and is still read.
  const std::string& format = meta_at("samor.format");
  if (format != "samor-checkpoint-1" && format != "samor-checkpoint-2")
    throw io_error(where + ": unknown checkpoint format '" + format + "'");
  if (format == "samor-checkpoint-2") {
    const std::string& recorded = meta_at(content_hash_key);
    if (const std::string computed = f.content_hash(); recorded != computed)
      throw io_error(where + ": the content does not match its recorded hash (" + recorded + ", computed " + computed +
                     "): the file is corrupt");
  }
  auto check = [&](const std::string& name, const std::vector<index_t>& shape) {
    if (!f.has(name)) throw io_error(where + ": missing tensor '" + name + "'");
    const auto& info = f.info(name);
    if (info.dtype != dtype_of<T>())
      throw io_error(where + ": dtype mismatch: expected " + std::string(dtype_name(dtype_of<T>())) + ", found " +
                     std::string(dtype_name(info.dtype)) + " (tensor '" + name + "')");
    if (info.shape != shape) {
      std::string a = "(", b = "(";
      for (auto e : shape) a += std::to_string(e) + ",";
      for (auto e : info.shape) b += std::to_string(e) + ",";
      throw io_error(where + ": shape mismatch: expected " + a + ") found " + b + ") (tensor '" + name + "')");
    }
  };
  for (const auto& p : params) check("param." + p.name, p.shape);
  for (const auto& b : buffers) check("buffer." + b.name, b.shape);
  const bool with_adam = adam && meta.count("samor.adam.steps");
  if (with_adam)
    for (const auto& p : params) {
      check("adam.m." + p.name, p.shape);
      check("adam.v." + p.name, p.shape);
    }
  TrainingState st;
  st.step = detail::int_from_string(meta_at("samor.step"), where + ": samor.step");
  const long long adam_steps = with_adam ? detail::int_from_string(meta_at("samor.adam.steps"), where) : 0;
  for (const auto& [k, v] : meta) {
    if (k.rfind("samor.rng.", 0) == 0) st.rngs[k.substr(10)] = detail::rng_from_string(v, where);
    else if (k.rfind("samor.", 0) != 0) st.metadata[k] = v;
  }
  // Every value finite: a NaN or infinite weight would poison every output without a word.
  auto check_finite = [&](const std::string& name, index_t n) {
    const auto bytes = f.raw(name);
    for (index_t i = 0; i < n; ++i) {
      T v;
      std::memcpy(&v, bytes.data() + sizeof(T) * static_cast<std::size_t>(i), sizeof(T));
      if (!std::isfinite(v))
        throw io_error(where + ": tensor '" + name + "' holds " + (std::isnan(v) ? "NaN" : "an infinite value") +
                       " at element " + std::to_string(i));
    }
  };
  for (const auto& p : params) check_finite("param." + p.name, p.size);
  for (const auto& b : buffers) check_finite("buffer." + b.name, b.size);
  if (with_adam)
    for (const auto& p : params) {
      check_finite("adam.m." + p.name, p.size);
      check_finite("adam.v." + p.name, p.size);
    }
  // Everything is valid: copy.
  auto copy = [&](const std::string& name, T* dst, index_t n) {
    const auto bytes = f.raw(name);
    if (n) std::memcpy(dst, bytes.data(), sizeof(T) * static_cast<std::size_t>(n));
  };
  for (const auto& p : params) copy("param." + p.name, p.value, p.size);
  for (const auto& b : buffers) copy("buffer." + b.name, b.value, b.size);
  if (with_adam) {
    adam->ensure_state(params);
    for (std::size_t i = 0; i < params.size(); ++i) {
      copy("adam.m." + params[i].name, adam->first_moment(i).data(), params[i].size);
      copy("adam.v." + params[i].name, adam->second_moment(i).data(), params[i].size);
    }
    adam->set_steps(adam_steps);
  }
  return st;
}

}  // namespace samor::io
