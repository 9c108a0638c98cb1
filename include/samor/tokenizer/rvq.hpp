// SPDX-License-Identifier: MIT
#pragma once
// Residual vector quantization with one codebook set shared by every token (all parts, all
// rigs). Layer q quantizes what layers < q left over: r_0 = x, c_q = nearest code of r_q,
// r_{q+1} = r_q - c_q; the token's value is the sum of its Q codes.
//
// Training (as MoMask / SoundStream): codebooks follow exponential moving averages of the
// vectors assigned to them (decay 0.99; not gradient descent), codes whose average count
// falls below a threshold are reset to random vectors of the batch, quantizer dropout uses
// only the first n ~ U{1..Q} layers for a step, the commitment loss pulls each residual
// towards its code, and the straight-through estimator passes the decoder's gradient to the
// encoder unchanged. The EMA state is a buffer (for_each_buffer), saved with checkpoints.
//
// Data-parallel training (a Collective of several processes, each quantizing its share of the
// job's batch): the EMA counts and sums are summed over the job, dead codes and the vectors
// that replace them are picked from the whole batch (rows in rank order), the commitment is
// a share of the job's mean, and the statistics are the job's, so every process holds the
// same codebook and a job of N processes trains as one process with the whole batch.

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <span>
#include <string>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/collective.hpp>
#include <samor/core/matmul.hpp>
#include <samor/core/random.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// What one quantization step did.
struct QuantizeStats {
  index_t active_layers = 0;
  double perplexity = 0;     // of layer 0's code distribution in this batch
  double usage = 0;          // fraction of layer 0's codes used in this batch
  index_t resets = 0;        // dead codes reset (training)
};

/// The result of quantizing M vectors.
template <class T>
struct Quantized {
  Var<T, 2> values;                              // (M, d): sum of the codes, straight-through to the input
  Var<T, 0> commitment;                          // mean over active layers of mean (r_q - c_q)^2
  Tensor<index_t, dynamic_shape<2>> codes;       // (M, Q); -1 for layers not used
  QuantizeStats stats;
};

template <class T>
class ResidualVQ {
 public:
  ResidualVQ(Rng& rng, index_t layers, index_t codes, index_t dim, double decay, double dead_threshold)
      : Q_(layers), C_(codes), d_(dim), decay_(decay), threshold_(dead_threshold),
        codebook_({layers, codes, dim}), ema_count_({layers, codes}), ema_sum_({layers, codes, dim}),
        initialized_({1}) {
    fill_normal(codebook_, rng, 0.0, 1.0 / std::sqrt(static_cast<double>(dim)));
    ema_sum_ = codebook_;
    ema_count_.fill(T(1));
  }

  index_t layers() const noexcept { return Q_; }
  index_t codes() const noexcept { return C_; }
  index_t dim() const noexcept { return d_; }
  /// (Q, C, d) code vectors.
  const Tensor<T, dynamic_shape<3>>& codebook() const noexcept { return codebook_; }
  /// (Q, C) EMA assignment counts.
  const Tensor<T, dynamic_shape<2>>& ema_count() const noexcept { return ema_count_; }

  /// x (M, d). training: EMA updates, dead-code resets, and quantizer dropout with
  /// probability `dropout`; rng drives the dropout draw and the reset picks (the same on
  /// every process of `job`). job: the processes whose rows together are the batch (x holds
  /// this process's rows); used in training only.
  Quantized<T> operator()(Tape<T>& tape, const Var<T, 2>& x, bool training, double dropout, Rng& rng,
                          Collective& job = single_process()) {
    const auto e = x.extents();
    const index_t M = e[0];
    if (e[1] != d_)
      throw shape_error("samor::model::ResidualVQ: input " + shape_string(e) + " must be (M, " + std::to_string(d_) +
                        ")");
    Quantized<T> out;
    index_t active = Q_;
    if (training && Q_ > 1 && rng.uniform() < dropout) active = 1 + static_cast<index_t>(rng.below(static_cast<std::uint64_t>(Q_)));
    out.stats.active_layers = active;
    const auto xc = contiguous(x);
    const T* xv = xc.value().data();
    // Where this process's rows sit among the job's (offset) and how many rows the job has.
    const Collective::Share rows = training ? job.share(M) : Collective::Share{0, M};
    if (training && initialized_(0) == T(0)) init_from(xv, M, rows, rng, job);

    Tensor<T, dynamic_shape<2>> residual({M, d_}, uninitialized);  // r_q
    std::memcpy(residual.data(), xv, sizeof(T) * static_cast<std::size_t>(M * d_));
    Tensor<T, dynamic_shape<2>> sum({M, d_});  // sum of chosen codes so far
    out.codes = Tensor<index_t, dynamic_shape<2>>({M, Q_}, index_t{-1});
    Tensor<T, dynamic_shape<2>> diffs({M, d_}, uninitialized);  // sum over layers of (r_q - c_q)
    diffs.fill(T(0));
    double commit = 0;
    std::vector<index_t> idx(static_cast<std::size_t>(M));
    for (index_t q = 0; q < active; ++q) {
      nearest(q, residual, idx);
      const T* cb = codebook_.data() + q * C_ * d_;
      for (index_t m = 0; m < M; ++m) {
        const index_t c = idx[static_cast<std::size_t>(m)];
        out.codes(m, q) = c;
        T* r = residual.data() + m * d_;
        T* s = sum.data() + m * d_;
        T* df = diffs.data() + m * d_;
        const T* code = cb + c * d_;
        for (index_t k = 0; k < d_; ++k) {
          const T diff = r[k] - code[k];
          commit += static_cast<double>(diff) * static_cast<double>(diff);
          df[k] += diff;
          s[k] += code[k];
        }
      }
      if (training) out.stats.resets += ema_update(q, residual, idx, rows, rng, job, q == 0 ? &out.stats : nullptr);
      else if (q == 0) layer_stats(local_counts(idx), static_cast<double>(M), out.stats);
      // Next residual: r - c (with the codebook before this step's EMA update, as assigned).
      for (index_t m = 0; m < M; ++m) {
        T* r = residual.data() + m * d_;
        const T* s = sum.data() + m * d_;
        const T* x0 = xv + m * d_;
        for (index_t k = 0; k < d_; ++k) r[k] = x0[k] - s[k];
      }
    }
    // Straight-through values: forward = sum of codes, backward = identity into x.
    out.values = tape.template make<2>({M, d_}, x.requires_grad());
    out.values.value() = sum;
    {
      const auto v = out.values;
      tape.set_backward(v.id(), [xc, v] { samor::detail::add_grad(xc, v.grad()); });
    }
    // Commitment: mean over active layers and elements of (r_q - c_q)^2, codes held fixed;
    // d/dx = 2 sum_q (r_q - c_q) / (active M d) (each r_q = x - codes of lower layers). M is
    // the job's row count: the processes' terms add up to the mean over the whole batch.
    const T scale = T(1) / static_cast<T>(static_cast<double>(active) * static_cast<double>(rows.total * d_));
    out.commitment = tape.template make<0>({}, x.requires_grad());
    out.commitment.value()() = static_cast<T>(commit) * scale;
    {
      const auto c = out.commitment;
      tape.set_backward(c.id(), [xc, c, diffs = std::move(diffs), scale] {
        samor::detail::add_grad(xc, diffs * (T(2) * scale * c.grad()()));
      });
    }
    return out;
  }

  /// Codes (M, Q) -> values (M, d): the sum over layers of the chosen codes (-1 stops).
  Tensor<T, dynamic_shape<2>> lookup(const Tensor<index_t, dynamic_shape<2>>& codes) const {
    const index_t M = codes.extents()[0];
    if (codes.extents()[1] != Q_)
      throw shape_error("samor::model::ResidualVQ::lookup: codes " + shape_string(codes.extents()) + " must be (M, " +
                        std::to_string(Q_) + ")");
    Tensor<T, dynamic_shape<2>> out({M, d_});
    for (index_t m = 0; m < M; ++m)
      for (index_t q = 0; q < Q_; ++q) {
        const index_t c = codes(m, q);
        if (c < 0) break;
        if (c >= C_) throw error("samor::model::ResidualVQ::lookup: code " + std::to_string(c) + " out of range");
        const T* code = codebook_.data() + (q * C_ + c) * d_;
        for (index_t k = 0; k < d_; ++k) out(m, k) += code[k];
      }
    return out;
  }

  /// The EMA state and codebook, as named buffers (saved and restored with the parameters).
  template <class F>
  void for_each_buffer(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "codebook"), codebook_);
    f(nn::join_name(prefix, "ema_count"), ema_count_);
    f(nn::join_name(prefix, "ema_sum"), ema_sum_);
    f(nn::join_name(prefix, "initialized"), initialized_);
  }

 private:
  // idx[m] = argmin_c |r_m - code_c|^2 = argmin_c (|code_c|^2 - 2 r_m . code_c), one GEMM.
  void nearest(index_t q, const Tensor<T, dynamic_shape<2>>& r, std::vector<index_t>& idx) const {
    const index_t M = r.extents()[0];
    const TensorView<const T, dynamic_shape<2>> cb(codebook_.data() + q * C_ * d_, {C_, d_});
    Tensor<T, dynamic_shape<2>> dots({M, C_}, uninitialized);
    dots = matmul(r, transpose(cb));  // (M, C)
    std::vector<T> norms(static_cast<std::size_t>(C_));
    for (index_t c = 0; c < C_; ++c) {
      T n = 0;
      for (index_t k = 0; k < d_; ++k) n += cb(c, k) * cb(c, k);
      norms[static_cast<std::size_t>(c)] = n;
    }
    for (index_t m = 0; m < M; ++m) {
      const T* row = dots.data() + m * C_;
      index_t best = 0;
      T best_d = std::numeric_limits<T>::infinity();
      for (index_t c = 0; c < C_; ++c) {
        const T dist = norms[static_cast<std::size_t>(c)] - T(2) * row[c];
        if (dist < best_d) {
          best_d = dist;
          best = c;
        }
      }
      idx[static_cast<std::size_t>(m)] = best;
    }
  }

  std::vector<double> local_counts(const std::vector<index_t>& idx) const {
    std::vector<double> count(static_cast<std::size_t>(C_));
    for (index_t c : idx) count[static_cast<std::size_t>(c)] += 1;
    return count;
  }

  // Perplexity and usage of a layer's code counts over n rows.
  void layer_stats(std::span<const double> count, double n, QuantizeStats& st) const {
    double h = 0;
    index_t used = 0;
    for (double k : count)
      if (k > 0) {
        ++used;
        h -= (k / n) * std::log(k / n);
      }
    st.perplexity = std::exp(h);
    st.usage = static_cast<double>(used) / static_cast<double>(C_);
  }

  // Rows `picks` of the job's batch (job-wide row numbers), (picks, d): each process copies
  // the rows it holds (x: its M rows from rows.offset) and the job sums the zeros around them.
  std::vector<T> job_rows(const T* x, index_t M, const Collective::Share& rows, const std::vector<long long>& picks,
                          Collective& job) const {
    std::vector<T> out(picks.size() * static_cast<std::size_t>(d_), T(0));
    for (std::size_t i = 0; i < picks.size(); ++i) {
      const long long m = picks[i] - rows.offset;
      if (m >= 0 && m < M) std::copy_n(x + m * d_, d_, out.data() + i * static_cast<std::size_t>(d_));
    }
    if (job.size() > 1 && !picks.empty()) job.sum(out.data(), out.size());
    return out;
  }

  // EMA of counts and sums of the residuals assigned to each code of layer q (summed over the
  // job); dead codes (EMA count below threshold) take a random residual of the job's batch.
  // Returns the resets; `stats`, if given, receives the layer's perplexity and usage.
  index_t ema_update(index_t q, const Tensor<T, dynamic_shape<2>>& r, const std::vector<index_t>& idx,
                     const Collective::Share& rows, Rng& rng, Collective& job, QuantizeStats* stats) {
    const index_t M = r.extents()[0];
    // counts (C) then sums (C, d), one buffer: one reduction.
    std::vector<double> acc(static_cast<std::size_t>(C_ + C_ * d_));
    double* count = acc.data();
    double* sums = acc.data() + C_;
    for (index_t m = 0; m < M; ++m) {
      const index_t c = idx[static_cast<std::size_t>(m)];
      count[c] += 1;
      for (index_t k = 0; k < d_; ++k) sums[c * d_ + k] += r(m, k);
    }
    if (job.size() > 1) job.sum(acc.data(), acc.size());
    if (stats) layer_stats({count, static_cast<std::size_t>(C_)}, static_cast<double>(rows.total), *stats);
    const T a = static_cast<T>(decay_), b = static_cast<T>(1 - decay_);
    // Dead codes and the job-wide rows that replace them, drawn in code order.
    std::vector<index_t> dead;
    std::vector<long long> picks;
    for (index_t c = 0; c < C_; ++c) {
      T& n = ema_count_(q, c);
      n = a * n + b * static_cast<T>(count[c]);
      if (n < static_cast<T>(threshold_) && rows.total > 0) {
        dead.push_back(c);
        picks.push_back(static_cast<long long>(rng.below(static_cast<std::uint64_t>(rows.total))));
      }
    }
    const std::vector<T> fresh = job_rows(r.data(), M, rows, picks, job);  // (dead, d)
    std::size_t next = 0;
    for (index_t c = 0; c < C_; ++c) {
      T* s = ema_sum_.data() + (q * C_ + c) * d_;
      T* code = codebook_.data() + (q * C_ + c) * d_;
      if (next < dead.size() && dead[next] == c) {
        const T* v = fresh.data() + next * static_cast<std::size_t>(d_);
        for (index_t k = 0; k < d_; ++k) code[k] = s[k] = v[k];
        ema_count_(q, c) = T(1);
        ++next;
        continue;
      }
      const T n = ema_count_(q, c);
      for (index_t k = 0; k < d_; ++k) {
        s[k] = a * s[k] + b * static_cast<T>(sums[c * d_ + k]);
        code[k] = s[k] / n;
      }
    }
    return static_cast<index_t>(dead.size());
  }

  // First training batch: every layer's codes start as random input vectors of the job's
  // batch, scaled down for the deeper layers (their residuals are smaller).
  void init_from(const T* x, index_t M, const Collective::Share& rows, Rng& rng, Collective& job) {
    if (rows.total == 0) return;
    std::vector<long long> picks(static_cast<std::size_t>(Q_ * C_));
    for (auto& m : picks) m = static_cast<long long>(rng.below(static_cast<std::uint64_t>(rows.total)));
    const std::vector<T> picked = job_rows(x, M, rows, picks, job);  // (Q C, d)
    for (index_t q = 0; q < Q_; ++q) {
      const T scale = static_cast<T>(std::pow(0.5, static_cast<double>(q)));
      for (index_t c = 0; c < C_; ++c) {
        const T* v = picked.data() + (q * C_ + c) * d_;
        T* code = codebook_.data() + (q * C_ + c) * d_;
        T* s = ema_sum_.data() + (q * C_ + c) * d_;
        for (index_t k = 0; k < d_; ++k) code[k] = s[k] = v[k] * (q == 0 ? T(1) : scale * T(0.1));
        ema_count_(q, c) = T(1);
      }
    }
    initialized_(0) = T(1);
  }

  index_t Q_, C_, d_;
  double decay_, threshold_;
  Tensor<T, dynamic_shape<3>> codebook_;   // (Q, C, d)
  Tensor<T, dynamic_shape<2>> ema_count_;  // (Q, C)
  Tensor<T, dynamic_shape<3>> ema_sum_;    // (Q, C, d)
  Tensor<T, dynamic_shape<1>> initialized_;  // (1): 0 until the first training batch
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class ResidualVQ<float>);

}  // namespace samor::model
