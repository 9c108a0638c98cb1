// SPDX-License-Identifier: MIT
#pragma once
// Fixed-length training windows over clips. A window is a clip index and a start frame;
// make_windows lists starts 0, stride, 2 stride ... while the window of T frames fits, so
// clips shorter than T frames give no window at all (they are skipped, not padded in time)
// and the last frames of a clip whose length is not start + T for some start are not
// covered. sample_windows draws from the list with a caller's Rng: deterministic for its
// state. JointGroups draws each batch from rigs of about one size (less joint padding).
//
//   auto w = samor::data::make_windows(train, 64, 16);
//   samor::Rng rng(1);
//   auto pick = samor::data::sample_windows(w, 16, rng);  // then make_batch(train, pick, 64)

#include <algorithm>
#include <cstdint>
#include <string>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/random.hpp>
#include <samor/data/clip.hpp>

namespace samor::data {

/// T frames of clips[clip] from `start`.
struct Window {
  std::size_t clip = 0;
  index_t start = 0;
  bool operator==(const Window&) const = default;
};

/// Every window of T frames at the given stride, clip by clip. Clips with fewer than T frames
/// are skipped. Throws samor::error unless T >= 1 and stride >= 1.
inline std::vector<Window> make_windows(const std::vector<MotionClip>& clips, index_t T, index_t stride) {
  if (T < 1 || stride < 1)
    throw error("samor::data::make_windows: T and stride must be >= 1, got T = " + std::to_string(T) +
                ", stride = " + std::to_string(stride));
  std::vector<Window> w;
  for (std::size_t c = 0; c < clips.size(); ++c)
    for (index_t s = 0; s + T <= clips[c].frames(); s += stride) w.push_back({c, s});
  return w;
}

/// `count` windows drawn from `windows`: without replacement while count <= windows.size(),
/// otherwise whole shuffled passes followed by a partial one (every window at most once per
/// pass). Advances rng. Throws samor::error when count > 0 and there are no windows.
inline std::vector<Window> sample_windows(const std::vector<Window>& windows, std::size_t count, Rng& rng) {
  if (count > 0 && windows.empty()) throw error("samor::data::sample_windows: no windows to sample from");
  std::vector<Window> out;
  out.reserve(count);
  std::vector<std::size_t> order(windows.size());
  while (out.size() < count) {
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
    const std::size_t take = std::min(count - out.size(), order.size());
    // Partial Fisher-Yates: the first `take` entries are a uniform sample without replacement.
    for (std::size_t i = 0; i < take; ++i) {
      const std::size_t j = i + static_cast<std::size_t>(rng.below(order.size() - i));
      std::swap(order[i], order[j]);
      out.push_back(windows[order[i]]);
    }
  }
  return out;
}

/// Training windows grouped by the size of their rig, so that a batch drawn from one group pads
/// its skeletons to about the joints they have: a batch is as expensive as its largest rig, and
/// batches drawn from all the zoo's rigs (5 to 96 joints) pad to ~57 joints where most rigs
/// have far fewer. The windows sorted by joint count, cut into `groups` runs of equal length.
class JointGroups {
 public:
  JointGroups() = default;
  /// Throws samor::error unless groups >= 1.
  JointGroups(const std::vector<MotionClip>& clips, std::vector<Window> windows, index_t groups) {
    if (groups < 1) throw error("samor::data::JointGroups: groups must be >= 1, got " + std::to_string(groups));
    std::stable_sort(windows.begin(), windows.end(),
                     [&](const Window& a, const Window& b) { return clips[a.clip].joints() < clips[b.clip].joints(); });
    const std::size_t n = windows.size(), g = std::min<std::size_t>(static_cast<std::size_t>(groups), std::max<std::size_t>(n, 1));
    for (std::size_t i = 0; i < g; ++i)
      groups_.emplace_back(windows.begin() + static_cast<std::ptrdiff_t>(i * n / g),
                           windows.begin() + static_cast<std::ptrdiff_t>((i + 1) * n / g));
    total_ = n;
  }

  std::size_t size() const noexcept { return groups_.size(); }
  const std::vector<Window>& group(std::size_t i) const { return groups_.at(i); }

  /// `count` windows of one group, the group drawn with probability proportional to its
  /// windows: every window is as likely to be drawn as with sample_windows over all of them.
  /// Advances rng. Throws samor::error when count > 0 and there are no windows.
  std::vector<Window> sample(std::size_t count, Rng& rng) const {
    if (count > 0 && total_ == 0) throw error("samor::data::JointGroups::sample: no windows to sample from");
    if (count == 0) return {};
    std::size_t r = static_cast<std::size_t>(rng.below(total_)), g = 0;
    while (r >= groups_[g].size()) r -= groups_[g++].size();
    return sample_windows(groups_[g], count, rng);
  }

 private:
  std::vector<std::vector<Window>> groups_;
  std::size_t total_ = 0;
};

}  // namespace samor::data
