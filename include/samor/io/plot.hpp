// SPDX-License-Identifier: MIT
#pragma once
// Line plots as images (training curves): several named series over a shared x axis, y on a
// log scale when every value is positive, light grid lines at each power of ten (log) or at
// 5 even steps (linear), a colour key drawn as swatches in the top-right corner (no text:
// the caller names the series in its log). Written with io::write_png.
//
//   samor::io::Plot p;
//   p.add("train", steps, losses);
//   p.add("validation", val_steps, val_losses);
//   samor::io::write_png("loss.png", p.render(640, 360));

#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/io/render.hpp>

namespace samor::io {

class Plot {
 public:
  /// Adds a series (x and y of equal length); non-finite points are skipped.
  void add(std::string name, std::vector<double> x, std::vector<double> y) {
    if (x.size() != y.size())
      throw error("samor::io::Plot::add: series '" + name + "' has " + std::to_string(x.size()) + " x and " +
                  std::to_string(y.size()) + " y values");
    series_.push_back({std::move(name), std::move(x), std::move(y)});
  }
  std::size_t size() const noexcept { return series_.size(); }

  /// The plot as a width x height image.
  Image render(int width = 640, int height = 360) const {
    Image im(width, height);
    const int left = 12, right = width - 12, top = 12, bottom = height - 12;
    double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
    bool positive = true;
    for (const auto& s : series_)
      for (std::size_t i = 0; i < s.x.size(); ++i) {
        if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) continue;
        x0 = std::min(x0, s.x[i]);
        x1 = std::max(x1, s.x[i]);
        y0 = std::min(y0, s.y[i]);
        y1 = std::max(y1, s.y[i]);
        positive = positive && s.y[i] > 0;
      }
    if (x0 > x1) return im;  // nothing to draw
    const bool log_y = positive;
    auto fy = [&](double v) { return log_y ? std::log10(v) : v; };
    double ly0 = fy(y0), ly1 = fy(y1);
    if (ly1 - ly0 < 1e-12) {
      ly0 -= 0.5;
      ly1 += 0.5;
    }
    if (x1 - x0 < 1e-12) x1 = x0 + 1;
    auto px = [&](double x) { return left + (x - x0) / (x1 - x0) * (right - left); };
    auto py = [&](double y) { return bottom - (fy(y) - ly0) / (ly1 - ly0) * (bottom - top); };
    const std::array<std::uint8_t, 3> grid{225, 225, 225}, axis{120, 120, 120};
    if (log_y) {
      for (double e = std::floor(ly0); e <= std::ceil(ly1); e += 1) {
        const double y = bottom - (e - ly0) / (ly1 - ly0) * (bottom - top);
        if (y >= top && y <= bottom) detail::segment(im, left, y, right, y, 1.0, grid, 0, width);
      }
    } else {
      for (int k = 0; k <= 5; ++k) {
        const double y = top + (bottom - top) * k / 5.0;
        detail::segment(im, left, y, right, y, 1.0, grid, 0, width);
      }
    }
    detail::segment(im, left, bottom, right, bottom, 1.0, axis, 0, width);
    detail::segment(im, left, top, left, bottom, 1.0, axis, 0, width);
    for (std::size_t k = 0; k < series_.size(); ++k) {
      const auto c = colour(k);
      const auto& s = series_[k];
      bool have = false;
      double ax = 0, ay = 0;
      for (std::size_t i = 0; i < s.x.size(); ++i) {
        if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i]) || (log_y && !(s.y[i] > 0))) continue;
        const double bx = px(s.x[i]), by = py(s.y[i]);
        if (have) detail::segment(im, ax, ay, bx, by, 1.6, c, 0, width);
        if (s.x.size() <= 64) detail::segment(im, bx, by, bx, by, 5.0, c, 0, width);  // sparse: dots too
        ax = bx;
        ay = by;
        have = true;
      }
      // Key: a swatch per series, top right, in series order.
      const double kx = right - 40, ky = top + 8 + 10 * static_cast<double>(k);
      detail::segment(im, kx, ky, kx + 28, ky, 4.0, c, 0, width);
    }
    return im;
  }

 private:
  struct Series {
    std::string name;
    std::vector<double> x, y;
  };
  static std::array<std::uint8_t, 3> colour(std::size_t k) {
    static const std::array<std::array<std::uint8_t, 3>, 6> c = {
        {{40, 90, 220}, {220, 50, 40}, {40, 160, 70}, {200, 140, 20}, {130, 60, 180}, {60, 60, 60}}};
    return c[k % c.size()];
  }
  std::vector<Series> series_;
};

}  // namespace samor::io
