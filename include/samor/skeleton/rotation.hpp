// SPDX-License-Identifier: MIT
// Small fixed-size rotation math in double: 3-vectors, 3x3 matrices, Euler angles in
// any axis order (as BVH channels give them), unit quaternions with slerp, and the
// continuous 6D representation (the first two columns of the matrix, Zhou et al. 2019).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>

namespace samor {

using Vec3 = std::array<double, 3>;
/// Row-major 3x3 matrix: m[r][c].
using Mat3 = std::array<std::array<double, 3>, 3>;
/// Unit quaternion (w, x, y, z).
using Quat = std::array<double, 4>;

inline Vec3 operator+(const Vec3& a, const Vec3& b) { return {a[0] + b[0], a[1] + b[1], a[2] + b[2]}; }
inline Vec3 operator-(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
inline Vec3 operator*(const Vec3& a, double s) { return {a[0] * s, a[1] * s, a[2] * s}; }
inline double dot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
inline double norm(const Vec3& a) { return std::sqrt(dot(a, a)); }

inline Mat3 identity3() { return {{{1, 0, 0}, {0, 1, 0}, {0, 0, 1}}}; }
inline Mat3 operator*(const Mat3& a, const Mat3& b) {
  Mat3 r{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
  return r;
}
inline Vec3 operator*(const Mat3& m, const Vec3& v) {
  return {m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2], m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
          m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2]};
}
inline Mat3 transpose(const Mat3& m) {
  Mat3 r{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r[i][j] = m[j][i];
  return r;
}

inline double deg_to_rad(double d) { return d * std::numbers::pi / 180.0; }
inline double rad_to_deg(double r) { return r * 180.0 / std::numbers::pi; }

/// Rotation by `angle` radians about axis 0 (x), 1 (y) or 2 (z).
inline Mat3 axis_rotation(int axis, double angle) {
  const double c = std::cos(angle), s = std::sin(angle);
  switch (axis) {
    case 0: return {{{1, 0, 0}, {0, c, -s}, {0, s, c}}};
    case 1: return {{{c, 0, s}, {0, 1, 0}, {-s, 0, c}}};
    default: return {{{c, -s, 0}, {s, c, 0}, {0, 0, 1}}};
  }
}

/// R = R_{axes[0]}(a0) R_{axes[1]}(a1) R_{axes[2]}(a2), angles in degrees: the BVH
/// convention, where the channel order "Zrotation Xrotation Yrotation" means axes {2, 0, 1}.
inline Mat3 euler_to_matrix(const std::array<int, 3>& axes, const Vec3& degrees) {
  return axis_rotation(axes[0], deg_to_rad(degrees[0])) * axis_rotation(axes[1], deg_to_rad(degrees[1])) *
         axis_rotation(axes[2], deg_to_rad(degrees[2]));
}

/// Inverse of euler_to_matrix for any of the six orders of three distinct axes
/// (degrees; the middle angle in [-90, 90]).
inline Vec3 matrix_to_euler(const std::array<int, 3>& axes, const Mat3& m) {
  // For R = R_i(a) R_j(b) R_k(c) with (i, j, k) a permutation, sign = +1 for cyclic orders.
  const int i = axes[0], j = axes[1], k = axes[2];
  const double sign = ((j - i + 3) % 3 == 1) ? 1.0 : -1.0;
  const double sb = std::clamp(sign * m[i][k], -1.0, 1.0);
  const double b = std::asin(sb);
  double a, c;
  if (std::abs(sb) < 1.0 - 1e-12) {
    a = std::atan2(-sign * m[j][k], m[k][k]);
    c = std::atan2(-sign * m[i][j], m[i][i]);
  } else {  // gimbal lock: put everything into a
    a = std::atan2(sign * m[k][j], m[j][j]);
    c = 0.0;
  }
  return {rad_to_deg(a), rad_to_deg(b), rad_to_deg(c)};
}

/// Unit quaternion of a rotation matrix (Shepperd's method).
inline Quat matrix_to_quat(const Mat3& m) {
  const double tr = m[0][0] + m[1][1] + m[2][2];
  Quat q{};
  if (tr > 0) {
    const double s = std::sqrt(tr + 1.0) * 2;
    q = {0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s};
  } else if (m[0][0] > m[1][1] && m[0][0] > m[2][2]) {
    const double s = std::sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]) * 2;
    q = {(m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s};
  } else if (m[1][1] > m[2][2]) {
    const double s = std::sqrt(1.0 + m[1][1] - m[0][0] - m[2][2]) * 2;
    q = {(m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s};
  } else {
    const double s = std::sqrt(1.0 + m[2][2] - m[0][0] - m[1][1]) * 2;
    q = {(m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s};
  }
  const double n = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  for (auto& x : q) x /= n;
  return q;
}
inline Mat3 quat_to_matrix(const Quat& q) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  return {{{1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)},
           {2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)},
           {2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)}}};
}
/// Spherical interpolation from a (t = 0) to b (t = 1) along the shorter arc.
inline Quat slerp(const Quat& a, Quat b, double t) {
  double d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
  if (d < 0) {
    d = -d;
    for (auto& x : b) x = -x;
  }
  Quat r{};
  if (d > 0.9995) {
    for (int i = 0; i < 4; ++i) r[i] = a[i] + t * (b[i] - a[i]);
  } else {
    const double th = std::acos(d), s = std::sin(th);
    const double wa = std::sin((1 - t) * th) / s, wb = std::sin(t * th) / s;
    for (int i = 0; i < 4; ++i) r[i] = wa * a[i] + wb * b[i];
  }
  const double n = std::sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]);
  for (auto& x : r) x /= n;
  return r;
}

/// The 6D representation: first two columns of m, (m00, m10, m20, m01, m11, m21).
inline std::array<double, 6> matrix_to_6d(const Mat3& m) {
  return {m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1]};
}
/// Gram-Schmidt back to a rotation matrix (valid for any non-degenerate input).
inline Mat3 matrix_from_6d(const std::array<double, 6>& r) {
  Vec3 a{r[0], r[1], r[2]}, b{r[3], r[4], r[5]};
  const double na = norm(a);
  const Vec3 c0 = na > 0 ? a * (1.0 / na) : Vec3{1, 0, 0};
  Vec3 bb = b - c0 * dot(c0, b);
  const double nb = norm(bb);
  Vec3 c1 = nb > 1e-12 ? bb * (1.0 / nb) : (std::abs(c0[0]) < 0.9 ? Vec3{1, 0, 0} : Vec3{0, 1, 0});
  if (nb <= 1e-12) {
    c1 = c1 - c0 * dot(c0, c1);
    c1 = c1 * (1.0 / norm(c1));
  }
  const Vec3 c2 = cross(c0, c1);
  return {{{c0[0], c1[0], c2[0]}, {c0[1], c1[1], c2[1]}, {c0[2], c1[2], c2[2]}}};
}

namespace detail {

// Smallest rotation taking unit direction a onto unit direction b.
inline Mat3 rotation_between(Vec3 a, Vec3 b) {
  const double na = norm(a), nb = norm(b);
  if (na < 1e-12 || nb < 1e-12) return identity3();
  a = a * (1 / na);
  b = b * (1 / nb);
  const Vec3 v = cross(a, b);
  const double c = dot(a, b);
  if (c < -1 + 1e-12) {  // opposite: half turn about any axis perpendicular to a
    Vec3 axis = std::abs(a[0]) < 0.9 ? cross(a, Vec3{1, 0, 0}) : cross(a, Vec3{0, 1, 0});
    axis = axis * (1 / norm(axis));
    Mat3 r{};
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) r[i][j] = 2 * axis[i] * axis[j] - (i == j ? 1 : 0);
    return r;
  }
  const Mat3 vx{{{0, -v[2], v[1]}, {v[2], 0, -v[0]}, {-v[1], v[0], 0}}};
  Mat3 r = identity3();
  const double k = 1 / (1 + c);
  const Mat3 vx2 = vx * vx;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r[i][j] += vx[i][j] + vx2[i][j] * k;
  return r;
}

}  // namespace detail

}  // namespace samor
