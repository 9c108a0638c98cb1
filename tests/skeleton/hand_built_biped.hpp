// SPDX-License-Identifier: MIT
// A hand-built biped for the decode's mends (limb clearance, contact planting): pelvis 0 ->
// spine 1 -> chest 2 -> shoulder 3 -> elbow 4 -> hand 5 (the left arm); pelvis -> hip 6 ->
// knee 7 -> ankle 8 -> toe 9 (left leg), pelvis -> hip 10 -> knee 11 -> ankle 12 -> toe 13
// (right leg). Standing: legs 0.2 apart, the arm hanging 0.15 beside the chest, the toes on the
// floor; the knees `knee_forward` ahead of the hip-ankle line (0: straight legs).
#pragma once

#include <cmath>
#include <vector>

#include <samor/core/tensor.hpp>
#include <samor/skeleton/part_slots.hpp>

namespace samor::test {

struct Biped {
  std::vector<int> parents{-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 0, 10, 11, 12};
  std::vector<PartSlot> slots{PartSlot::root,      PartSlot::spine,     PartSlot::spine,      PartSlot::front_left,
                              PartSlot::front_left, PartSlot::front_left, PartSlot::hind_left,  PartSlot::hind_left,
                              PartSlot::hind_left,  PartSlot::hind_left,  PartSlot::hind_right, PartSlot::hind_right,
                              PartSlot::hind_right, PartSlot::hind_right};
  Tensor<double, dynamic_shape<2>> standing{{14, 3}};  // (J, 3)
  explicit Biped(double knee_forward = 0.0) {
    const double k = knee_forward;
    const double at[14][3] = {{0, 0.5, 0},    {0, 0.7, 0},     {0, 0.9, 0},     {0.15, 0.9, 0},  {0.15, 0.7, 0},
                              {0.15, 0.5, 0}, {0.1, 0.5, 0},   {0.1, 0.27, k},  {0.1, 0.04, 0},  {0.1, 0.0, 0.08},
                              {-0.1, 0.5, 0}, {-0.1, 0.27, k}, {-0.1, 0.04, 0}, {-0.1, 0.0, 0.08}};
    for (int j = 0; j < 14; ++j)
      for (int a = 0; a < 3; ++a) standing(j, a) = at[j][a];
  }
  index_t joints() const { return 14; }
};

// (T, 14, 3): T frames of the standing pose.
inline Tensor<double, dynamic_shape<3>> frames_of(const Biped& b, index_t T) {
  Tensor<double, dynamic_shape<3>> p({T, b.joints(), 3});
  for (index_t t = 0; t < T; ++t)
    for (index_t j = 0; j < b.joints(); ++j)
      for (int a = 0; a < 3; ++a) p(t, j, a) = b.standing(j, a);
  return p;
}

inline double bone_length(const Tensor<double, dynamic_shape<3>>& p, index_t t, int j, int parent) {
  return std::hypot(p(t, j, 0) - p(t, parent, 0), p(t, j, 1) - p(t, parent, 1), p(t, j, 2) - p(t, parent, 2));
}

}  // namespace samor::test
