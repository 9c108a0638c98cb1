// SPDX-License-Identifier: MIT
#pragma once
// Metrics of generated motion, over embeddings (N, E) of motions and of their captions
// (the generator's retrieval space, or any other):
//  - R-precision (text-to-motion retrieval, as HumanML3D's evaluation): for each motion, its
//    own caption among `pool - 1` others drawn at random; top-1 and top-3 hit rates of the
//    caption ranked by Euclidean distance to the motion.
//  - Diversity: the mean distance between random pairs of motion embeddings.
//  - Frechet distance between two sets: |mu_a - mu_b|^2 + tr(S_a + S_b - 2 (S_a^1/2 S_b S_a^1/2)^1/2),
//    the covariance square roots from symmetric eigendecompositions (double).

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/Dense>

#include <samor/core/error.hpp>
#include <samor/core/random.hpp>
#include <samor/core/tensor.hpp>

namespace samor::eval {

struct RetrievalScore {
  double top1 = 0, top3 = 0;
  index_t queries = 0, pool = 0;
  std::vector<index_t> closer;  // per motion row: distractors nearer than its own caption (0: top-1), -1 without any
};

namespace detail {
inline double row_distance(const Tensor<double, dynamic_shape<2>>& a, index_t i, const Tensor<double, dynamic_shape<2>>& b, index_t j) {
  double s = 0;
  for (index_t e = 0; e < a.extents()[1]; ++e) {
    const double d = a(i, e) - b(j, e);
    s += d * d;
  }
  return std::sqrt(s);
}
// Templates (here and below) so that including this header instantiates no Eigen solver.
template <class Real>
Eigen::MatrixXd as_matrix(const Tensor<Real, dynamic_shape<2>>& x) {  // (N, E) in double
  Eigen::MatrixXd m(x.extents()[0], x.extents()[1]);
  for (index_t i = 0; i < x.extents()[0]; ++i)
    for (index_t j = 0; j < x.extents()[1]; ++j) m(i, j) = static_cast<double>(x(i, j));
  return m;
}
// Square roots of eigenvalues clamped at 0 (scalar: Eigen's AVX-512 packet sqrt trips a GCC 12
// false uninitialized warning inside its own intrinsic headers).
template <class Vector>
Eigen::VectorXd sqrt_clamped(const Vector& v) {
  Eigen::VectorXd out(v.size());
  for (Eigen::Index i = 0; i < v.size(); ++i) out(i) = std::sqrt(std::max(0.0, v(i)));
  return out;
}
template <class Matrix>
Eigen::MatrixXd psd_sqrt(const Matrix& s) {
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(s);
  const Eigen::VectorXd ev = sqrt_clamped(es.eigenvalues());
  return es.eigenvectors() * ev.asDiagonal() * es.eigenvectors().transpose();
}
}  // namespace detail

/// motion (N, E), text (N, E): row i of each belongs together. Captions that are identical
/// text should not be drawn as each other's distractors: `group[i]` (N ids, e.g. the caption
/// index) excludes distractors of the same group; empty means all rows differ.
inline RetrievalScore r_precision(const Tensor<double, dynamic_shape<2>>& motion, const Tensor<double, dynamic_shape<2>>& text,
                                  index_t pool, Rng& rng, const std::vector<index_t>& group = {}) {
  const index_t N = motion.extents()[0];
  if (text.extents() != motion.extents()) throw shape_error("samor::eval::r_precision: motion and text embeddings differ in shape");
  if (pool < 2 || N < 2) throw error("samor::eval::r_precision: needs a pool of at least 2 and 2 samples");
  RetrievalScore r;
  r.pool = pool;
  r.closer.assign(static_cast<std::size_t>(N), -1);
  for (index_t i = 0; i < N; ++i) {
    std::vector<index_t> cand;
    for (index_t j = 0; j < N; ++j)
      if (j != i && (group.empty() || group[static_cast<std::size_t>(j)] != group[static_cast<std::size_t>(i)])) cand.push_back(j);
    if (cand.empty()) continue;
    // pool - 1 distractors (fewer when there are not enough), partial Fisher-Yates.
    const index_t m = std::min<index_t>(pool - 1, static_cast<index_t>(cand.size()));
    for (index_t k = 0; k < m; ++k)
      std::swap(cand[static_cast<std::size_t>(k)], cand[static_cast<std::size_t>(k + static_cast<index_t>(rng.below(cand.size() - static_cast<std::size_t>(k))))]);
    const double own = detail::row_distance(motion, i, text, i);
    index_t closer = 0;
    for (index_t k = 0; k < m; ++k) closer += detail::row_distance(motion, i, text, cand[static_cast<std::size_t>(k)]) < own;
    r.top1 += closer < 1;
    r.top3 += closer < 3;
    r.closer[static_cast<std::size_t>(i)] = closer;
    ++r.queries;
  }
  if (r.queries) {
    r.top1 /= static_cast<double>(r.queries);
    r.top3 /= static_cast<double>(r.queries);
  }
  return r;
}

/// Mean distance between `pairs` random pairs of distinct rows of x (N, E), N >= 2.
inline double diversity(const Tensor<double, dynamic_shape<2>>& x, index_t pairs, Rng& rng) {
  const index_t N = x.extents()[0];
  if (N < 2 || pairs < 1) throw error("samor::eval::diversity: needs 2 samples and at least one pair");
  double s = 0;
  for (index_t p = 0; p < pairs; ++p) {
    const auto i = static_cast<index_t>(rng.below(static_cast<std::uint64_t>(N)));
    auto j = static_cast<index_t>(rng.below(static_cast<std::uint64_t>(N - 1)));
    if (j >= i) ++j;
    s += detail::row_distance(x, i, x, j);
  }
  return s / static_cast<double>(pairs);
}

/// Frechet distance between the Gaussians fitted to the rows of a (N, E) and b (M, E),
/// computed in double whatever Real is.
template <class Real>
double frechet_distance(const Tensor<Real, dynamic_shape<2>>& a, const Tensor<Real, dynamic_shape<2>>& b) {
  if (a.extents()[1] != b.extents()[1]) throw shape_error("samor::eval::frechet_distance: embeddings of different widths");
  if (a.extents()[0] < 2 || b.extents()[0] < 2) throw error("samor::eval::frechet_distance: needs at least 2 samples per set");
  const Eigen::MatrixXd A = detail::as_matrix(a), Bm = detail::as_matrix(b);
  const Eigen::RowVectorXd ma = A.colwise().mean(), mb = Bm.colwise().mean();
  const Eigen::MatrixXd ca = A.rowwise() - ma, cb = Bm.rowwise() - mb;
  const Eigen::MatrixXd sa = ca.transpose() * ca / static_cast<double>(A.rows() - 1);
  const Eigen::MatrixXd sb = cb.transpose() * cb / static_cast<double>(Bm.rows() - 1);
  const Eigen::MatrixXd ra = detail::psd_sqrt(sa);
  const Eigen::MatrixXd mid = ra * sb * ra;
  const Eigen::MatrixXd sym = 0.5 * (mid + mid.transpose());
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(sym);
  const double tr_sqrt = detail::sqrt_clamped(es.eigenvalues()).sum();
  return (ma - mb).squaredNorm() + sa.trace() + sb.trace() - 2 * tr_sqrt;
}

}  // namespace samor::eval
