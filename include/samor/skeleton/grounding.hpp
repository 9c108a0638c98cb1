// SPDX-License-Identifier: MIT
#pragma once
// Decoded motion set on the floor. On a rig it never saw, or after a transfer from a body of
// other proportions, the decoded root can come out too low (feet through the floor) or too high
// (floating). Two ways to find the one vertical shift of the whole clip that fixes it (one shift,
// so jumps, crouches and flight keep their shape):
// - like a source: the decoded clip's lowest joint, in the median frame, as high above the floor
//   as the source clip's (a transfer: the result meets the floor as the source did);
// - by contacts: the decoder predicts every joint's floor contact (feature 12) beside its
//   position; the joints marked in contact go on the floor (minus the median, over the frames
//   with a contact, of the lowest contact joint's height), but never so low that the median
//   frame's lowest joint is under the floor: a joint below a joint that touches the floor is
//   through it (a generated dog's toes under its marked paws). For generated or composed clips,
//   which have no source.
//
//   auto d = samor::decode_features(features);
//   samor::shift_vertically(d, samor::median_lowest_height(source_positions) - samor::median_lowest_height(d.positions));
//   samor::shift_vertically(d, samor::grounding_offset(features, d));

#include <algorithm>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor {

/// positions (T, J, 3), Y up: the median over frames of the lowest joint's height.
inline double median_lowest_height(const Tensor<double, dynamic_shape<3>>& positions) {
  const index_t T = positions.extents()[0], J = positions.extents()[1];
  if (T < 1 || J < 1) throw error("samor::median_lowest_height: no frames or no joints");
  std::vector<double> lowest(static_cast<std::size_t>(T), 1e300);
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) lowest[static_cast<std::size_t>(t)] = std::min(lowest[static_cast<std::size_t>(t)], positions(t, j, 1));
  const auto mid = lowest.begin() + static_cast<std::ptrdiff_t>(T / 2);
  std::nth_element(lowest.begin(), mid, lowest.end());
  return *mid;
}

/// features (T, J, 13) and their decoding: the vertical shift (normalized units) that puts the
/// joints marked in contact (feature 12 above 0.5) on the floor, raised where that leaves the
/// median frame's lowest joint under it (median_lowest_height); 0 when fewer than
/// min_contact_share of the frames have a contact (a swimming or flying clip stays where it is).
template <class S>
double grounding_offset(const Tensor<float, S>& features, const DecodedMotion& d, double min_contact_share = 0.1) {
  static_assert(S::rank == 3, "samor::grounding_offset: features must be (T, J, 13)");
  const index_t T = features.extents()[0], J = features.extents()[1];
  if (d.positions.extents()[0] != T || d.positions.extents()[1] != J)
    throw shape_error("samor::grounding_offset: features " + shape_string(features.extents()) + " and positions " +
                      shape_string(d.positions.extents()) + " disagree");
  std::vector<double> lowest;  // per frame with a contact: the lowest contact joint's height
  for (index_t t = 0; t < T; ++t) {
    double low = 1e300;
    for (index_t j = 0; j < J; ++j)
      if (features(t, j, 12) > 0.5f) low = std::min(low, d.positions(t, j, 1));
    if (low < 1e300) lowest.push_back(low);
  }
  if (lowest.empty() || static_cast<double>(lowest.size()) < min_contact_share * static_cast<double>(T)) return 0;
  const auto mid = lowest.begin() + static_cast<std::ptrdiff_t>(lowest.size() / 2);
  std::nth_element(lowest.begin(), mid, lowest.end());
  return std::max(-*mid, -median_lowest_height(d.positions));
}

/// Moves every joint of every frame up by `dy` (normalized units).
inline void shift_vertically(DecodedMotion& d, double dy) {
  const index_t T = d.positions.extents()[0], J = d.positions.extents()[1];
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < J; ++j) d.positions(t, j, 1) += dy;
}

/// Moves a motion's root up by `dy` normalized units of `frame` (its position channels, in file
/// axes and units). false, and nothing moved, where the root has no three position channels.
inline bool raise_root(const Skeleton& sk, Motion& m, const CanonicalFrame& frame, double dy) {
  const auto& ch = sk.channels.at(0);
  int positions = 0;
  for (Channel c : ch) positions += !is_rotation(c);
  if (positions != 3) return false;
  const Vec3 up = transpose(frame.rotation()) * Vec3{0, dy / frame.scale, 0};  // file axes
  const index_t T = m.frames(), C = sk.channel_count();
  for (index_t t = 0; t < T; ++t)
    for (std::size_t c = 0; c < ch.size(); ++c)
      if (!is_rotation(ch[c])) m.data.data()[t * C + static_cast<index_t>(c)] += up[static_cast<std::size_t>(channel_axis(ch[c]))];
  return true;
}

}  // namespace samor
