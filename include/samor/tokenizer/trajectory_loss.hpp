// SPDX-License-Identifier: MIT
#pragma once
// The tokenizer's trajectory term: decoded and true joint positions compared in the frame of
// the window's first frame, the root's facing and path integrated as decode_features does.
//
//   auto l = samor::model::trajectory_loss(tape, pred, x, body, stats);  // pred, x (B, T, J, 13)

#include <utility>
#include <vector>

#include <samor/autograd/elementwise_ops.hpp>
#include <samor/autograd/linalg_ops.hpp>
#include <samor/autograd/nn_ops.hpp>
#include <samor/autograd/shape_ops.hpp>
#include <samor/data/stats.hpp>

namespace samor::model {

/// The normalization of the root-relative joint positions (feature dims 0..2) as constants:
/// (std (3), mean (3)); x * std + mean are positions in normalized units.
template <class T>
std::pair<Var<T, 1>, Var<T, 1>> joint_position_scale(Tape<T>& tape, const data::FeatureStats& stats) {
  Tensor<T, dynamic_shape<1>> sd({3}), mu({3});
  for (int a = 0; a < 3; ++a) {
    sd(a) = static_cast<T>(stats.joint_std[static_cast<std::size_t>(a)]);
    mu(a) = static_cast<T>(stats.joint_mean[static_cast<std::size_t>(a)]);
  }
  return {tape.constant(sd), tape.constant(mu)};
}

/// Joint positions in the frame of the window's first frame, as decode_features builds
/// them: the root's facing changes and velocities integrated from the window's start, each
/// root-relative position turned by the facing so far. A small error in every frame's turn
/// adds up along a clip; the position term (each frame's own facing frame) cannot see it,
/// this one does. Smooth-L1 (beta 0.02, normalized units) over the non-root joints of
/// pred and x (B, T, J, 13), normalized; body (B, 1, J, 1) marks them.
template <class T>
Var<T, 0> trajectory_loss(Tape<T>& tape, const Var<T, 4>& pred, const Var<T, 4>& x, const Tensor<T, dynamic_shape<4>>& body,
                          const data::FeatureStats& stats) {
  const auto e = x.extents();
  const index_t Tn = e[1];
  // Exclusive prefix sums over time as one product: (.., T) x upper (T, T), U[s][t] = [s < t].
  Tensor<T, dynamic_shape<2>> upper({Tn, Tn});
  for (index_t s = 0; s < Tn; ++s)
    for (index_t t = s + 1; t < Tn; ++t) upper(s, t) = T(1);
  auto up = tape.constant(upper);  // (T, T)
  const auto scale = joint_position_scale(tape, stats);  // (std (3), mean (3)); plain names: clang 14 cannot capture bindings
  const Var<T, 1>& sdv = scale.first;
  const Var<T, 1>& muv = scale.second;
  auto mb = tape.constant(body);                          // (B, 1, J, 1)
  auto denorm_root = [&](const Var<T, 4>& f, int dim) {    // (B, T, 1, 1) in feature units
    const auto k = static_cast<std::size_t>(dim);
    return slice(slice(f, 2, 0, 1), 3, dim, dim + 1) * static_cast<T>(stats.root_std[k]) + static_cast<T>(stats.root_mean[k]);
  };
  auto world = [&](const Var<T, 4>& f) {  // (B, T, J, 3): positions in the window's start frame
    const index_t B = f.extents()[0];
    auto turn = reshape(denorm_root(f, 0), {B, index_t(1), Tn});            // facing change per frame
    auto yaw = reshape(matmul(turn, up), {B, Tn, index_t(1), index_t(1)});  // facing at t, from 0
    auto c = cos(yaw), s = sin(yaw);
    auto vx = denorm_root(f, 9), vz = denorm_root(f, 11);                   // root velocity in F_t
    auto gx = c * vx + s * vz, gz = c * vz - s * vx;                       // ... in the start frame
    auto px = reshape(matmul(reshape(gx, {B, index_t(1), Tn}), up), {B, Tn, index_t(1), index_t(1)});
    auto pz = reshape(matmul(reshape(gz, {B, index_t(1), Tn}), up), {B, Tn, index_t(1), index_t(1)});
    auto rel = (slice(f, 3, 0, 3) * sdv + muv) * mb;                        // (B, T, J, 3) in F_t
    auto rx = slice(rel, 3, 0, 1), ry = slice(rel, 3, 1, 2), rz = slice(rel, 3, 2, 3);
    return concat(std::vector<Var<T, 4>>{(c * rx + s * rz + px) * mb, ry, (c * rz - s * rx + pz) * mb}, 3);
  };
  return smooth_l1_loss(world(pred), world(x), T(0.02));
}

}  // namespace samor::model
