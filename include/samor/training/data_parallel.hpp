// SPDX-License-Identifier: MIT
#pragma once
// What both trainers do in a data-parallel job (samor::Collective of several processes):
// sum the gradients over the job in buckets, and check that every process's replica is the
// same. Each process computes its share of the step's loss (a share of the whole batch's
// means), so after the sum every process holds the gradient of one process with the whole
// batch and takes the same optimizer step.
//
//   GradientReducer reduce;
//   backward(loss);
//   const double seconds = reduce(params, job);   // before clipping and the optimizer step
//   check_replicas(job, replica_hash(params, buffers, step), step, "samor::model::TokenizerTrainer");

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <initializer_list>
#include <span>
#include <string>
#include <vector>

#include <samor/core/collective.hpp>
#include <samor/core/error.hpp>
#include <samor/io/safetensors.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// Sums parameter gradients over a job, in buckets of about `bucket_bytes`, last parameters
/// first (the order backward finishes them). Keeps its buffer between steps.
template <class T>
class GradientReducer {
 public:
  explicit GradientReducer(std::size_t bucket_bytes = std::size_t{4} << 20)
      : bucket_elements_(std::max<std::size_t>(1, bucket_bytes / sizeof(T))) {}

  /// Returns the seconds the sums took (0 for a job of one: nothing to do).
  double operator()(const std::vector<nn::ParamRef<T>>& params, Collective& job) {
    if (job.size() == 1) return 0;
    const auto t0 = std::chrono::steady_clock::now();
    std::vector<const nn::ParamRef<T>*> pending;
    std::size_t filled = 0;
    auto flush = [&] {
      if (pending.empty()) return;
      bucket_.resize(filled);
      std::size_t at = 0;
      for (const auto* p : pending) {
        std::copy_n(p->grad, p->size, bucket_.data() + at);
        at += static_cast<std::size_t>(p->size);
      }
      job.sum(bucket_.data(), filled);
      at = 0;
      for (const auto* p : pending) {
        std::copy_n(bucket_.data() + at, p->size, p->grad);
        at += static_cast<std::size_t>(p->size);
      }
      pending.clear();
      filled = 0;
    };
    for (auto it = params.rbegin(); it != params.rend(); ++it) {
      pending.push_back(&*it);
      filled += static_cast<std::size_t>(it->size);
      if (filled >= bucket_elements_) flush();
    }
    flush();
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }

 private:
  std::size_t bucket_elements_;
  std::vector<T> bucket_;  // gradients on their way through the job's sum
};

/// A hash of the named values of `lists` (parameters, buffers) and the step: equal on every
/// process of a job whose replicas are in step.
template <class T>
std::uint64_t replica_hash(std::initializer_list<const std::vector<nn::ParamRef<T>>*> lists, long long step) {
  io::detail::ContentHasher h;
  for (const auto* list : lists)
    for (const auto& p : *list) {
      h.add(p.name);
      h.add(std::as_bytes(std::span<const T>(p.value, static_cast<std::size_t>(p.size))));
    }
  h.add(std::to_string(step));
  return h.value();
}

/// Every process of the job, together: throws samor::error (prefixed `who`) naming the
/// processes whose hash differs from process 0's.
inline void check_replicas(Collective& job, std::uint64_t hash, long long step, const std::string& who) {
  if (job.size() == 1) return;
  const auto all = job.all_gather(static_cast<long long>(hash));
  std::string differ;
  for (std::size_t r = 1; r < all.size(); ++r)
    if (all[r] != all[0]) differ += (differ.empty() ? "" : ", ") + std::to_string(r);
  if (!differ.empty())
    throw error(who + ": at step " + std::to_string(step) + " the replicas of process(es) " + differ +
                " differ from process 0's (the job's reductions did not give every process the same result)");
}

/// The check every trainer's distribute() makes: at most one process per batch item.
/// items: what the batch holds ("windows", "clips").
inline void check_job_size(const Collective& job, long long batch, const std::string& who, const char* items) {
  if (job.size() > batch)
    throw error(who + "::distribute: " + std::to_string(job.size()) + " processes for a batch of " + std::to_string(batch) +
                " " + items + " (at most one process per batch item)");
}

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class GradientReducer<float>);

}  // namespace samor::model
