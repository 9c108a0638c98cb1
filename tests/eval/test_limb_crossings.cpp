// SPDX-License-Identifier: MIT
// Limbs through the body (eval/limb_crossings.hpp): the segment distance against a dense search,
// a hand-built arm swung through the spine, bones close by construction left out, and zoo clips.
#include <cmath>

#include "catch.hpp"

#include <samor/core/random.hpp>
#include <samor/data/clip.hpp>
#include <samor/eval/limb_crossings.hpp>
#include <samor/skeleton/zoo.hpp>

using namespace samor;

namespace {
// The least distance over a (n+1) x (n+1) grid of points along both segments.
double grid_distance(const double* p0, const double* p1, const double* q0, const double* q1, int n) {
  double best = 1e300;
  for (int i = 0; i <= n; ++i)
    for (int k = 0; k <= n; ++k) {
      const double s = double(i) / n, t = double(k) / n;
      double d2 = 0;
      for (int a = 0; a < 3; ++a) {
        const double x = (p0[a] + s * (p1[a] - p0[a])) - (q0[a] + t * (q1[a] - q0[a]));
        d2 += x * x;
      }
      best = std::min(best, std::sqrt(d2));
    }
  return best;
}
}  // namespace

TEST_CASE("limb crossings: segment distance against a dense search", "[eval][limbs]") {
  Rng rng(7);
  for (int trial = 0; trial < 300; ++trial) {
    double p[4][3];
    for (auto& v : p)
      for (double& x : v) x = rng.uniform(-1, 1);
    if (trial % 10 == 1)  // parallel segments
      for (int a = 0; a < 3; ++a) p[3][a] = p[2][a] + 0.7 * (p[1][a] - p[0][a]);
    if (trial % 10 == 2)  // a point against a segment
      for (int a = 0; a < 3; ++a) p[1][a] = p[0][a];
    if (trial % 10 == 3)  // two points
      for (int a = 0; a < 3; ++a) p[1][a] = p[0][a], p[3][a] = p[2][a];
    const double d = closest_points_of_segments(p[0], p[1], p[2], p[3]).distance;
    const double g = grid_distance(p[0], p[1], p[2], p[3], 400);
    // The exact minimum is at most the grid's, and the grid's is within half a step of each
    // segment (each at most 2 sqrt(3) long) of it.
    CHECK(d <= g + 1e-12);
    CHECK(d >= g - 2 * std::sqrt(3.0) / 400);
  }
  const double a0[3] = {-1, 0, 0}, a1[3] = {1, 0, 0}, b0[3] = {0, -1, 0.25}, b1[3] = {0, 1, 0.25};
  CHECK(closest_points_of_segments(a0, a1, b0, b1).distance == Approx(0.25));  // crossing at a height
  const double c0[3] = {2, 1, 0}, c1[3] = {3, 1, 0};
  CHECK(closest_points_of_segments(a0, a1, c0, c1).distance == Approx(std::sqrt(2.0)));  // end to end
}

TEST_CASE("limb crossings: an arm swung through the spine, fingers side by side", "[eval][limbs]") {
  // pelvis 0 -> chest 1 -> head 2; chest -> shoulder 3 -> elbow 4 -> hand 5; two fingers of two
  // bones each from the hand, 0.02 apart (close by construction: never watched).
  const std::vector<int> parents{-1, 0, 1, 1, 3, 4, 5, 6, 5, 8};
  const double rest[10][3] = {{0, 0, 0},       {0, 0.5, 0},      {0, 0.8, 0},     {0.15, 0.5, 0},  {0.45, 0.5, 0},
                              {0.75, 0.5, 0},  {0.8, 0.5, 0.01}, {0.9, 0.5, 0.01}, {0.8, 0.5, -0.01}, {0.9, 0.5, -0.01}};
  const index_t J = 10, T = 12;
  Tensor<float, dynamic_shape<2>> standing({J, 3});
  Tensor<double, dynamic_shape<3>> p({T, J, 3});
  for (index_t j = 0; j < J; ++j)
    for (int a = 0; a < 3; ++a) {
      standing(j, a) = static_cast<float>(rest[j][a]);
      for (index_t t = 0; t < T; ++t) p(t, j, a) = rest[j][a];
    }
  // Frames 6..11: the forearm swung down and across, the hand through the spine at x = 0
  // (frames 6..8 exactly through it, 9..10 passing 0.01 in front, 11 passing 0.05 in front);
  // the fingers follow the hand and touch each other.
  for (index_t t = 6; t < T; ++t) {
    const double z = t <= 8 ? 0.0 : t <= 10 ? 0.01 : 0.05;
    const double hand[3] = {-0.05, 0.3, z};
    for (int a = 0; a < 3; ++a) p(t, 5, a) = hand[a];
    for (index_t f : {6, 7, 8, 9}) {
      p(t, f, 0) = -0.05 - (f == 7 || f == 9 ? 0.1 : 0.05);
      p(t, f, 1) = 0.3;
      p(t, f, 2) = z;  // both fingers on one line: touching
    }
  }
  const auto c = eval::limb_crossings(p, parents, standing);
  CHECK(c.frames == T);
  // Bones sharing no joint and apart when standing (by at least 0.06): spine, neck, clavicle,
  // upper arm, forearm give (spine, upper arm), (spine, forearm), (neck, upper arm), (neck,
  // forearm), (clavicle, forearm); each of the four finger bones against spine, neck, clavicle
  // and upper arm. Not the outer finger bones against the forearm (0.051 from its end), nor the
  // fingers against each other (0.02 apart).
  CHECK(c.watched == 5 + 4 * 4);
  // Frames 6..10 cross (the forearm through the spine or within 0.02 of it), frame 11 does not.
  CHECK(c.share == Approx(5.0 / 12.0));
  CHECK(c.worst_a == 1);  // the spine's bone (pelvis -> chest), by its child joint
  CHECK(c.worst_b == 5);  // the forearm (elbow -> hand)
  CHECK(c.closest == Approx(0).margin(1e-12));
  // The fingers go through the spine with the hand in frames 6..10 too (their segments lie at
  // x < -0.05, so not within 0.02 of the spine at x = 0): only the forearm counts.
  CHECK(c.pairs_per_frame == Approx(5.0 / 12.0));
  // A wider clearance counts frame 11 (0.05 in front) as well.
  CHECK(eval::limb_crossings(p, parents, standing, 0.06, 0.1).share == Approx(6.0 / 12.0));
  // A clip that never moves crosses nowhere.
  Tensor<double, dynamic_shape<3>> still = p.slice(0, 0, 6).eval();
  const auto s = eval::limb_crossings(still, parents, standing);
  CHECK(s.share == 0);
  CHECK(s.worst_a == -1);
  CHECK(s.closest == Approx(0.15).margin(1e-7));  // the nearest watched pairs: the upper arm against spine and neck
  // Bad input says what it expected.
  CHECK_THROWS_AS(eval::limb_crossings(p, std::vector<int>(9, -1), standing), shape_error);
  CHECK_THROWS_AS(eval::limb_crossings(p, parents, standing, 0.0), error);
}

TEST_CASE("limb crossings: the zoo's walking, trotting and running characters keep their limbs apart", "[eval][limbs]") {
  int measured = 0;
  for (const auto& z : zoo::make_zoo(40, 4)) {
    const auto type = z.spec.type;
    if (type != zoo::MotionType::walk && type != zoo::MotionType::trot && type != zoo::MotionType::run) continue;
    if (z.character.rig.legs.empty()) continue;
    const auto clip = data::make_clip(z.character.skeleton, z.motion, "zoo", z.caption, 20.0);
    const auto c = eval::limb_crossings(z.character.skeleton, z.motion, clip);
    INFO(z.caption << ": share " << c.share << ", closest " << c.closest << ", watched " << c.watched);
    CHECK(c.watched > 10);
    CHECK(c.share < 0.05);
    ++measured;
  }
  CHECK(measured >= 3);
}
