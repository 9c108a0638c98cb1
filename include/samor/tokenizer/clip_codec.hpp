// SPDX-License-Identifier: MIT
#pragma once
// Whole clips through a trained tokenizer: a clip of any length is cut into windows of the
// model's training length that overlap by half a window (the last one shifted to end at the
// clip's last step; a clip shorter than a window repeats its last frame), encoded window by
// window into one code a step (each step's from the window it sits most centrally in), and
// decoded on any target skeleton, the windows blended back into one (T, J, 13) motion.
// set_overlap(false): windows side by side, each step and frame from the last window holding it.
// This is reconstruction (target = source), cross-topology transfer (target = another rig),
// round trips (A -> B -> A) and part composition (slots from two clips).
//
//   samor::model::ClipCodec codec(tokenizer, stats);
//   auto codes = codec.encode(dog_clip);                    // (W, T', K, Q)
//   auto on_human = codec.decode(codes, human_clip);        // (T, J_human, 13), denormalized

#include <algorithm>
#include <cmath>
#include <set>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/data/clip.hpp>
#include <samor/data/stats.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/tokenizer/part_tokenizer.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// A clip's codes, window by window.
struct ClipCodes {
  Tensor<index_t, dynamic_shape<4>> codes;  // (W, T', tokens, Q)
  std::vector<index_t> starts;              // W first frames
  index_t frames = 0;                       // of the clip
};

template <class T>
class ClipCodec {
 public:
  ClipCodec(PartTokenizer<T>& tokenizer, const data::FeatureStats& stats, index_t windows_per_batch = 16)
      : tok_(tokenizer), stats_(stats), chunk_(std::max<index_t>(1, windows_per_batch)) {}

  index_t window() const noexcept { return tok_.config().window; }

  /// Windows that overlap by half a window: each step's code comes from the window it sits most
  /// centrally in (the encoder sees context on both sides of it), and each decoded frame is a
  /// blend of the windows that hold it, weighted towards their middles (no seam where one
  /// window's decode ends and the next begins). Off: windows side by side, the last shifted.
  void set_overlap(bool on) noexcept { overlap_ = on; }
  bool overlap() const noexcept { return overlap_; }
  /// Frames between window starts: the window, or half of it (a multiple of downsample) with overlap.
  index_t hop() const noexcept {
    const index_t w = window(), ds = tok_.config().downsample;
    return overlap_ ? std::max(ds, w / 2 / ds * ds) : w;
  }

  /// First frames of the windows covering T frames.
  std::vector<index_t> window_starts(index_t frames) const {
    const index_t w = window(), h = hop();
    std::vector<index_t> s;
    if (frames <= w) return {0};
    for (index_t t = 0; t + w <= frames; t += h) s.push_back(t);
    if (s.back() + w < frames) s.push_back(frames - w);
    return s;
  }

  /// Codes of a clip (its own skeleton).
  ClipCodes encode(const data::MotionClip& clip) {
    if (clip.frames() < 1) throw error("samor::model::ClipCodec::encode: " + clip.source + " has no frames");
    ClipCodes out;
    out.frames = clip.frames();
    if (overlap_) {  // windows on whole steps (the last frames repeated to fill one), one code a step
      const index_t ds = tok_.config().downsample, S = (clip.frames() + ds - 1) / ds;
      out.starts = window_starts(S * ds);
      out.codes = encode_windows(normalize(windows_of(clip.features, out.starts), stats_), clip);
      align_to_steps(out.codes, out.starts, S);
      return out;
    }
    out.starts = window_starts(clip.frames());
    const auto x = normalize(windows_of(clip.features, out.starts), stats_);  // (W, window, J, 13)
    out.codes = encode_windows(x, clip);
    return out;
  }

  /// Normalized windowed features (W, window, J, 13) of `skeleton`'s rig -> codes.
  Tensor<index_t, dynamic_shape<4>> encode_windows(const Tensor<float, dynamic_shape<4>>& x, const data::MotionClip& skeleton) {
    std::vector<Tensor<index_t, dynamic_shape<4>>> parts;
    for_each_chunk(x, skeleton, [&](const Tensor<float, dynamic_shape<4>>& chunk, const SkeletonInputs& src) {
      parts.push_back(tok_.encode_codes(chunk, src));
    });
    return join(parts);
  }

  /// Decodes codes on `target`'s skeleton -> normalized windows (W, window, Jt, 13).
  /// `source`: the clip the codes came from (needed by per-joint tokens).
  Tensor<float, dynamic_shape<4>> decode_windows(const Tensor<index_t, dynamic_shape<4>>& codes, const data::MotionClip& target,
                                                 const data::MotionClip* source = nullptr) {
    if (tok_.config().per_joint_tokens() && !source)
      throw error("samor::model::ClipCodec: per-joint tokens decode only with their source skeleton");
    const index_t W = codes.extents()[0];
    std::vector<Tensor<float, dynamic_shape<4>>> parts;
    for (index_t w0 = 0; w0 < W; w0 += chunk_) {
      const index_t n = std::min(chunk_, W - w0);
      const auto dst = skeleton_inputs(std::vector<const data::MotionClip*>(static_cast<std::size_t>(n), &target));
      SkeletonInputs src;
      if (source) src = skeleton_inputs(std::vector<const data::MotionClip*>(static_cast<std::size_t>(n), source));
      parts.push_back(tok_.decode_codes(slice(codes, 0, w0, w0 + n).eval(), dst, source ? &src : nullptr));
    }
    return join(parts);
  }

  /// Denormalized features (T, Jt, 13) of the codes decoded on `target`.
  Tensor<float, dynamic_shape<3>> decode(const ClipCodes& c, const data::MotionClip& target,
                                         const data::MotionClip* source = nullptr) {
    return stitch(denormalize(decode_windows(c.codes, target, source), stats_), c.starts, c.frames);
  }

  /// The clip encoded and decoded on its own skeleton with continuous tokens (no codebook),
  /// denormalized (T, J, 13): set against decode(encode(clip), clip), the codebook's share of
  /// the reconstruction error.
  Tensor<float, dynamic_shape<3>> reconstruct_unquantized(const data::MotionClip& clip) {
    const auto starts = window_starts(clip.frames());
    std::vector<Tensor<float, dynamic_shape<4>>> parts;
    for_each_chunk(normalize(windows_of(clip.features, starts), stats_), clip,
                   [&](const Tensor<float, dynamic_shape<4>>& chunk, const SkeletonInputs& src) {
                     parts.push_back(tok_.reconstruct_unquantized(chunk, src));
                   });
    return stitch(denormalize(join(parts), stats_), starts, clip.frames());
  }

  /// Mean entropy (nats) over the clip's joints and steps of the decoder's inverse-pooling
  /// attention over the part tokens (mean over heads) when the clip is reconstructed: log K
  /// when every joint reads all tokens evenly, 0 when each reads one. Needs part tokens.
  double unpooling_entropy(const data::MotionClip& clip) {
    if (tok_.config().per_joint_tokens()) throw error("samor::model::ClipCodec::unpooling_entropy: needs part tokens");
    const auto starts = window_starts(clip.frames());
    double total = 0;
    index_t rows = 0;
    for_each_chunk(normalize(windows_of(clip.features, starts), stats_), clip,
                   [&](const Tensor<float, dynamic_shape<4>>& chunk, const SkeletonInputs& src) {
                     const auto att = tok_.unpooling_attention(chunk, src);  // (n T', J, K)
                     const auto e = att.extents();
                     for (index_t r = 0; r < e[0]; ++r)
                       for (index_t j = 0; j < e[1]; ++j, ++rows)
                         for (index_t k = 0; k < e[2]; ++k) {
                           const double p = att(r, j, k);
                           if (p > 0) total -= p * std::log(p);
                         }
                   });
    return total / static_cast<double>(std::max<index_t>(rows, 1));
  }

  /// Source -> via (its skeleton) -> source again, denormalized (T, J, 13): the round trip
  /// through another rig.
  Tensor<float, dynamic_shape<3>> round_trip(const data::MotionClip& source, const data::MotionClip& via) {
    const ClipCodes a = encode(source);
    auto on_via = decode_windows(a.codes, via, &source);  // normalized (W, window, Jv, 13)
    ClipCodes b = a;
    if (overlap_) {  // one motion on `via` (the windows blended), encoded as any clip is
      const index_t ds = tok_.config().downsample, S = (a.frames + ds - 1) / ds;
      on_via = windows_of(stitch(on_via, a.starts, S * ds), a.starts);
      b.codes = encode_windows(on_via, via);
      align_to_steps(b.codes, b.starts, S);
    } else {
      b.codes = encode_windows(on_via, via);
    }
    return decode(b, source, &via);
  }

  /// Part composition: slots in `from_a` take a's codes, the others b's (over the frames
  /// both have), decoded on `target`. Needs part tokens (parts > 0).
  Tensor<float, dynamic_shape<3>> compose(const data::MotionClip& a, const data::MotionClip& b, const std::set<index_t>& from_a,
                                          const data::MotionClip& target) {
    if (tok_.config().per_joint_tokens()) throw error("samor::model::ClipCodec::compose: needs part tokens");
    // Both over their common length, so the windows line up.
    const index_t frames = std::min(a.frames(), b.frames());
    const index_t ds = tok_.config().downsample;
    const auto starts = window_starts(overlap_ ? (frames + ds - 1) / ds * ds : frames);  // whole steps with overlap
    ClipCodes ca = encode_prefix(a, frames, starts), cb = encode_prefix(b, frames, starts);
    const auto e = ca.codes.extents();
    for (index_t w = 0; w < e[0]; ++w)
      for (index_t t = 0; t < e[1]; ++t)
        for (index_t k = 0; k < e[2]; ++k)
          if (!from_a.count(k))
            for (index_t q = 0; q < e[3]; ++q) ca.codes(w, t, k, q) = cb.codes(w, t, k, q);
    return decode(ca, target);
  }

  /// Steps per window of codes (window / downsample).
  index_t window_steps() const noexcept { return window() / tok_.config().downsample; }

  /// A clip's codes as one sequence over its whole length: (S, tokens, Q) with S = frames /
  /// downsample (the last frames that do not fill a step are dropped); each step from the
  /// last window that holds it. What the generator trains on.
  Tensor<index_t, dynamic_shape<3>> encode_sequence(const data::MotionClip& clip) {
    const index_t ds = tok_.config().downsample, S = clip.frames() / ds;
    if (S < 1)
      throw error("samor::model::ClipCodec::encode_sequence: " + clip.source + " has " + std::to_string(clip.frames()) +
                  " frames, fewer than one token step of " + std::to_string(ds));
    return encode_steps_of(clip, S);
  }

  /// A clip's codes over all of its frames: (S, tokens, Q) with S = ceil(frames / downsample),
  /// the last step's missing frames repeating the clip's last frame. decode_sequence of them
  /// gives S downsample frames, the clip's and at most downsample - 1 repeats.
  Tensor<index_t, dynamic_shape<3>> encode_steps(const data::MotionClip& clip) {
    if (clip.frames() < 1) throw error("samor::model::ClipCodec::encode_steps: " + clip.source + " has no frames");
    const index_t ds = tok_.config().downsample;
    return encode_steps_of(clip, (clip.frames() + ds - 1) / ds);
  }

  /// Decodes a code sequence (S, tokens, Q) on `target` -> denormalized features (S downsample,
  /// Jt, 13): cut into windows of the model's length, overlapping as window_starts does (the
  /// last one shifted, a short sequence padded with its last step), decoded, stitched.
  /// `source`: the clip the codes came from (needed by per-joint tokens).
  Tensor<float, dynamic_shape<3>> decode_sequence(const Tensor<index_t, dynamic_shape<3>>& seq, const data::MotionClip& target,
                                                  const data::MotionClip* source = nullptr) {
    if (seq.extents()[0] < 1) throw error("samor::model::ClipCodec::decode_sequence: no steps to decode");
    const index_t ds = tok_.config().downsample, S = seq.extents()[0], tokens = seq.extents()[1], Q = seq.extents()[2];
    const index_t w = window_steps(), h = hop() / ds;
    std::vector<index_t> starts;  // in steps
    if (S <= w) {
      starts = {0};
    } else {
      for (index_t t = 0; t + w <= S; t += h) starts.push_back(t);
      if (starts.back() + w < S) starts.push_back(S - w);
    }
    const index_t per = tokens * Q;
    Tensor<index_t, dynamic_shape<4>> windows({static_cast<index_t>(starts.size()), w, tokens, Q});
    for (std::size_t i = 0; i < starts.size(); ++i)
      for (index_t t = 0; t < w; ++t)
        std::copy_n(seq.data() + std::min(starts[i] + t, S - 1) * per, per, windows.data() + (static_cast<index_t>(i) * w + t) * per);
    std::vector<index_t> frame_starts;
    for (index_t s : starts) frame_starts.push_back(s * ds);
    return stitch(denormalize(decode_windows(windows, target, source), stats_), frame_starts, S * ds);
  }

  /// Frames (T, J, 13) of `features` cut into windows at `starts` (frames past the end repeat
  /// the last one) -> (W, window, J, 13).
  Tensor<float, dynamic_shape<4>> windows_of(const Tensor<float, dynamic_shape<3>>& f, const std::vector<index_t>& starts) const {
    const index_t frames = f.extents()[0], J = f.extents()[1], w = window(), W = static_cast<index_t>(starts.size());
    Tensor<float, dynamic_shape<4>> out({W, w, J, feature_dim});
    for (index_t i = 0; i < W; ++i)
      for (index_t t = 0; t < w; ++t) {
        const index_t src = std::min(starts[static_cast<std::size_t>(i)] + t, frames - 1);
        std::copy_n(f.data() + src * J * feature_dim, J * feature_dim, out.data() + (i * w + t) * J * feature_dim);
      }
    return out;
  }

  /// Inverse of windows_of -> (frames, J, 13): each frame from the last window that holds it;
  /// with overlap, the windows' frames blended, frame t of a window weighted min(t + 1, window - t).
  Tensor<float, dynamic_shape<3>> stitch(const Tensor<float, dynamic_shape<4>>& win, const std::vector<index_t>& starts,
                                         index_t frames) const {
    const index_t w = win.extents()[1], J = win.extents()[2];
    Tensor<float, dynamic_shape<3>> out({frames, J, feature_dim});
    if (overlap_) {
      const index_t row = J * feature_dim;
      std::vector<double> sum(static_cast<std::size_t>(frames * row), 0.0), weight(static_cast<std::size_t>(frames), 0.0);
      for (std::size_t i = 0; i < starts.size(); ++i)
        for (index_t t = 0; t < w && starts[i] + t < frames; ++t) {
          const double wt = static_cast<double>(std::min(t + 1, w - t));
          const float* src = win.data() + (static_cast<index_t>(i) * w + t) * row;
          double* dst = sum.data() + (starts[i] + t) * row;
          for (index_t k = 0; k < row; ++k) dst[k] += wt * src[k];
          weight[static_cast<std::size_t>(starts[i] + t)] += wt;
        }
      for (index_t f = 0; f < frames; ++f)
        for (index_t k = 0; k < row; ++k)
          out.data()[f * row + k] = static_cast<float>(sum[static_cast<std::size_t>(f * row + k)] / weight[static_cast<std::size_t>(f)]);
      return out;
    }
    for (std::size_t i = 0; i < starts.size(); ++i)
      for (index_t t = 0; t < w && starts[i] + t < frames; ++t)
        std::copy_n(win.data() + (static_cast<index_t>(i) * w + t) * J * feature_dim, J * feature_dim,
                    out.data() + (starts[i] + t) * J * feature_dim);
    return out;
  }

 private:
  // f(chunk, src) for each run of at most chunk_ windows of x (W, window, J, 13), with src
  // the skeleton of `clip` once per window of the chunk.
  template <class F>
  void for_each_chunk(const Tensor<float, dynamic_shape<4>>& x, const data::MotionClip& clip, F&& f) const {
    const index_t W = x.extents()[0];
    for (index_t w0 = 0; w0 < W; w0 += chunk_) {
      const index_t n = std::min(chunk_, W - w0);
      f(slice(x, 0, w0, w0 + n).eval(), skeleton_inputs(std::vector<const data::MotionClip*>(static_cast<std::size_t>(n), &clip)));
    }
  }
  // Window codes (W, T', tokens, Q) at frame starts -> (S, tokens, Q), each step from the last
  // window that holds it; with overlap, from the window it sits most centrally in (the later one
  // on a tie).
  Tensor<index_t, dynamic_shape<3>> stitch_steps(const Tensor<index_t, dynamic_shape<4>>& codes, const std::vector<index_t>& starts,
                                                 index_t S) const {
    const auto e = codes.extents();
    const index_t ds = tok_.config().downsample, per = e[2] * e[3];
    Tensor<index_t, dynamic_shape<3>> out({S, e[2], e[3]});
    std::vector<index_t> best(static_cast<std::size_t>(S), -1);  // the centrality of the window each step came from
    for (std::size_t i = 0; i < starts.size(); ++i) {
      const index_t s0 = starts[i] / ds;
      for (index_t t = 0; t < e[1] && s0 + t < S; ++t) {
        const index_t central = overlap_ ? std::min(t, e[1] - 1 - t) : 0;
        if (central < best[static_cast<std::size_t>(s0 + t)]) continue;
        best[static_cast<std::size_t>(s0 + t)] = central;
        std::copy_n(codes.data() + (static_cast<index_t>(i) * e[1] + t) * per, per, out.data() + (s0 + t) * per);
      }
    }
    return out;
  }
  // Overlapping windows' codes (W, T', tokens, Q) made one code a step: each window's steps
  // rewritten from stitch_steps, so that a step decodes from the same code in every window.
  void align_to_steps(Tensor<index_t, dynamic_shape<4>>& codes, const std::vector<index_t>& starts, index_t S) const {
    const auto seq = stitch_steps(codes, starts, S);  // (S, tokens, Q)
    const auto e = codes.extents();
    const index_t ds = tok_.config().downsample, per = e[2] * e[3];
    for (std::size_t i = 0; i < starts.size(); ++i)
      for (index_t t = 0; t < e[1]; ++t)
        std::copy_n(seq.data() + std::min(starts[i] / ds + t, S - 1) * per, per, codes.data() + (static_cast<index_t>(i) * e[1] + t) * per);
  }
  // Codes (S, tokens, Q) of the clip's first S downsample frames (frames past its end repeat
  // the last one).
  Tensor<index_t, dynamic_shape<3>> encode_steps_of(const data::MotionClip& clip, index_t S) {
    const index_t ds = tok_.config().downsample, last = clip.frames() - 1, J = clip.joints();
    const auto starts = window_starts(S * ds);  // multiples of ds: S ds and the window are
    Tensor<float, dynamic_shape<3>> frames({S * ds, J, feature_dim});  // (S ds, J, 13)
    for (index_t t = 0; t < S * ds; ++t)
      std::copy_n(clip.features.data() + std::min(t, last) * J * feature_dim, J * feature_dim, frames.data() + t * J * feature_dim);
    const auto codes = encode_windows(normalize(windows_of(frames, starts), stats_), clip);  // (W, T', tokens, Q)
    return stitch_steps(codes, starts, S);
  }
  ClipCodes encode_prefix(const data::MotionClip& c, index_t frames, const std::vector<index_t>& starts) {
    ClipCodes out;
    out.frames = frames;
    out.starts = starts;
    const Tensor<float, dynamic_shape<3>> prefix = slice(c.features, 0, 0, frames).eval();
    out.codes = encode_windows(normalize(windows_of(prefix, starts), stats_), c);
    if (overlap_) align_to_steps(out.codes, starts, (frames + tok_.config().downsample - 1) / tok_.config().downsample);
    return out;
  }
  template <class E>
  static Tensor<E, dynamic_shape<4>> join(const std::vector<Tensor<E, dynamic_shape<4>>>& parts) {
    auto e = parts.front().extents();
    index_t W = 0;
    for (const auto& p : parts) W += p.extents()[0];
    e[0] = W;
    Tensor<E, dynamic_shape<4>> out(e);
    index_t at = 0;
    for (const auto& p : parts) {
      std::copy_n(p.data(), p.size(), out.data() + at);
      at += p.size();
    }
    return out;
  }

  PartTokenizer<T>& tok_;
  data::FeatureStats stats_;
  index_t chunk_;
  bool overlap_ = true;
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(class ClipCodec<float>);

}  // namespace samor::model
