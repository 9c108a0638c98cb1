// SPDX-License-Identifier: MIT
// Stick-figure rendering of a motion: render_strip draws evenly spaced frames of a pose
// sequence side by side (orthographic side, three-quarter, front or top view), each panel
// centred on the root's floor position and all panels at one scale fitted to the motion,
// with a floor line and floor grid dots (so foot sliding shows), anti-aliased bones and
// joint dots, the character's left limbs blue and right limbs red (from the rest-pose x
// sign: +X is the left of a character facing +Z). write_png writes an RGB8 image
// atomically (temporary file + rename) through stb_image_write when <stb/stb_image_write.h>
// is available (a private static copy per translation unit), else through a built-in
// uncompressed encoder; define SAMOR_NO_STB to force the built-in one (needed if the same
// translation unit includes stb_image_write.h itself before this header with the
// implementation in it). write_gif writes an animated GIF89a (fixed 6x7x6 colour cube, LZW).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <system_error>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/io/atomic_file.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/rotation.hpp>
#include <samor/skeleton/skeleton.hpp>

#if !defined(SAMOR_NO_STB) && defined(__has_include)
#if __has_include(<stb/stb_image_write.h>) && !defined(INCLUDE_STB_IMAGE_WRITE_H)
#define STB_IMAGE_WRITE_STATIC
#define STB_IMAGE_WRITE_IMPLEMENTATION
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#endif
#include <stb/stb_image_write.h>
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
#undef STB_IMAGE_WRITE_IMPLEMENTATION
#define SAMOR_HAVE_STB_WRITE 1
#endif
#endif

namespace samor::io {

/// An 8-bit RGB image, rows top to bottom.
struct Image {
  int width = 0, height = 0;
  std::vector<std::uint8_t> rgb;  // width * height * 3

  Image() = default;
  Image(int w, int h, std::array<std::uint8_t, 3> fill = {255, 255, 255})
      : width(w), height(h), rgb(static_cast<std::size_t>(w) * static_cast<std::size_t>(h) * 3) {
    for (std::size_t i = 0; i < rgb.size(); i += 3) {
      rgb[i] = fill[0];
      rgb[i + 1] = fill[1];
      rgb[i + 2] = fill[2];
    }
  }
  std::uint8_t* at(int x, int y) { return rgb.data() + (static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x)) * 3; }
  const std::uint8_t* at(int x, int y) const {
    return rgb.data() + (static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x)) * 3;
  }
};

enum class View { side, three_quarter, front, top };

struct RenderOptions {
  int width = 256, height = 256;  // of one panel
  int frames = 8;                 // panels in the strip (frames evenly spaced over the motion)
  View view = View::three_quarter;
  bool follow_root = true;        // centre each panel on the root's floor position
  double line_width = 2.0;        // bones, pixels
  double dot_radius = 2.5;        // joints, pixels
  bool grid = true;               // floor grid dots
  std::array<std::uint8_t, 3> background{255, 255, 255};
  std::array<std::uint8_t, 3> left{40, 90, 220}, right{220, 50, 40}, centre{50, 50, 50};
  std::array<std::uint8_t, 3> floor{150, 150, 150};
};

namespace detail {

inline void blend(Image& im, int x, int y, const std::array<std::uint8_t, 3>& c, double a) {
  if (x < 0 || y < 0 || x >= im.width || y >= im.height || a <= 0) return;
  a = std::min(1.0, a);
  std::uint8_t* p = im.at(x, y);
  for (int k = 0; k < 3; ++k) p[k] = static_cast<std::uint8_t>(std::lround(p[k] * (1 - a) + c[static_cast<std::size_t>(k)] * a));
}

/// Anti-aliased thick segment (coverage from the distance to the segment), clipped to [x0, x1).
inline void segment(Image& im, double ax, double ay, double bx, double by, double width,
                    const std::array<std::uint8_t, 3>& c, int clip0, int clip1) {
  const double r = width / 2;
  const int x0 = std::max(clip0, static_cast<int>(std::floor(std::min(ax, bx) - r - 1)));
  const int x1 = std::min(clip1 - 1, static_cast<int>(std::ceil(std::max(ax, bx) + r + 1)));
  const int y0 = std::max(0, static_cast<int>(std::floor(std::min(ay, by) - r - 1)));
  const int y1 = std::min(im.height - 1, static_cast<int>(std::ceil(std::max(ay, by) + r + 1)));
  const double dx = bx - ax, dy = by - ay, l2 = dx * dx + dy * dy;
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x) {
      const double px = x + 0.5 - ax, py = y + 0.5 - ay;
      double t = l2 > 0 ? (px * dx + py * dy) / l2 : 0.0;
      t = std::clamp(t, 0.0, 1.0);
      const double ex = px - t * dx, ey = py - t * dy;
      const double d = std::sqrt(ex * ex + ey * ey);
      blend(im, x, y, c, r + 0.5 - d);
    }
}

inline std::array<double, 2> project(View v, const Vec3& p) {
  switch (v) {
    case View::side: return {p[2], p[1]};
    case View::front: return {-p[0], p[1]};
    case View::top: return {p[2], p[0]};
    case View::three_quarter:
    default: {
      const double yaw = deg_to_rad(-55), pitch = deg_to_rad(20);
      const double x = std::cos(yaw) * p[0] + std::sin(yaw) * p[2];
      const double z = -std::sin(yaw) * p[0] + std::cos(yaw) * p[2];
      const double y = std::cos(pitch) * p[1] - std::sin(pitch) * z;
      return {-x, y};
    }
  }
}

}  // namespace detail

/// A strip of opts.frames stick figures of the pose sequence (positions (T, J, 3)).
inline Image render_strip(const Skeleton& sk, const Pose& pose, RenderOptions opts = {}) {
  const index_t T = pose.positions.extents()[0], J = pose.positions.extents()[1];
  if (J != sk.joint_count()) throw shape_error("samor::io::render_strip: pose has " + std::to_string(J) + " joints, the skeleton " + std::to_string(sk.joint_count()));
  if (T < 1 || opts.frames < 1 || opts.width < 8 || opts.height < 8) throw error("samor::io::render_strip: nothing to draw");
  const int n = opts.frames, W = opts.width, H = opts.height;
  Image im(W * n, H, opts.background);
  const auto ends = end_site_positions(sk, pose);
  const index_t E = static_cast<index_t>(sk.end_sites.size());
  // sides from the rest pose
  const auto rest = rest_positions(sk);
  double ext = 0;
  for (index_t j = 0; j < J; ++j) ext = std::max(ext, std::abs(rest(j, 0)));
  std::vector<int> side(static_cast<std::size_t>(J), 0);
  for (index_t j = 0; j < J; ++j) side[static_cast<std::size_t>(j)] = rest(j, 0) > 0.05 * ext ? 1 : rest(j, 0) < -0.05 * ext ? -1 : 0;
  auto colour = [&](int s) { return s > 0 ? opts.left : s < 0 ? opts.right : opts.centre; };
  const int root = 0;
  std::vector<index_t> fr(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) fr[static_cast<std::size_t>(i)] = n == 1 ? 0 : static_cast<index_t>(std::lround(static_cast<double>(i) * static_cast<double>(T - 1) / (n - 1)));
  auto P = [&](index_t t, index_t j) { return Vec3{pose.positions(t, j, 0), pose.positions(t, j, 1), pose.positions(t, j, 2)}; };
  auto Ep = [&](index_t t, index_t e) { return Vec3{ends(t, e, 0), ends(t, e, 1), ends(t, e, 2)}; };
  auto centre_of = [&](index_t t) {
    Vec3 c = opts.follow_root ? P(t, root) : P(0, root);
    c[1] = 0;
    return c;
  };
  // one scale for all panels
  double umin = 1e300, umax = -1e300, vmin = 1e300, vmax = -1e300;
  for (int i = 0; i < n; ++i) {
    const index_t t = fr[static_cast<std::size_t>(i)];
    const auto c0 = detail::project(opts.view, centre_of(t));
    auto grow = [&](const Vec3& p) {
      const auto q = detail::project(opts.view, p);
      umin = std::min(umin, q[0] - c0[0]);
      umax = std::max(umax, q[0] - c0[0]);
      vmin = std::min(vmin, q[1] - c0[1]);
      vmax = std::max(vmax, q[1] - c0[1]);
    };
    for (index_t j = 0; j < J; ++j) grow(P(t, j));
    for (index_t e = 0; e < E; ++e) grow(Ep(t, e));
    if (opts.view != View::top) grow(centre_of(t));
  }
  const double span = std::max({umax - umin, vmax - vmin, 1e-9});
  const double scale = 0.84 * std::min(W, H) / span;
  const double uc = 0.5 * (umin + umax), vc = 0.5 * (vmin + vmax);
  for (int i = 0; i < n; ++i) {
    const index_t t = fr[static_cast<std::size_t>(i)];
    const int ox = i * W;
    const Vec3 c = centre_of(t);
    const auto c0 = detail::project(opts.view, c);
    auto screen = [&](const Vec3& p) -> std::array<double, 2> {
      const auto q = detail::project(opts.view, p);
      return {ox + W / 2.0 + (q[0] - c0[0] - uc) * scale, H / 2.0 - (q[1] - c0[1] - vc) * scale};
    };
    if (opts.view != View::top) {
      const double fy = screen(c)[1];
      detail::segment(im, ox, fy, ox + W, fy, 1.0, opts.floor, ox, ox + W);
    }
    if (opts.grid) {
      // world-fixed floor dots (spacing from the fitted span)
      const double g = std::pow(10.0, std::floor(std::log10(span / 4)));
      const double sp = span / g > 20 ? 5 * g : span / g > 8 ? 2 * g : g;
      for (int a = -12; a <= 12; ++a)
        for (int b = -12; b <= 12; ++b) {
          const Vec3 w{std::round(c[0] / sp) * sp + a * sp, 0, std::round(c[2] / sp) * sp + b * sp};
          const auto q = screen(w);
          if (q[0] < ox || q[0] >= ox + W) continue;
          detail::blend(im, static_cast<int>(q[0]), static_cast<int>(q[1]), opts.floor, 0.8);
        }
    }
    if (i > 0) detail::segment(im, ox, 0, ox, H, 1.0, {200, 200, 200}, ox - 1, ox + 1);
    for (index_t j = 0; j < J; ++j) {
      const int p = sk.parents[static_cast<std::size_t>(j)];
      if (p < 0) continue;
      const auto a = screen(P(t, p)), b = screen(P(t, j));
      detail::segment(im, a[0], a[1], b[0], b[1], opts.line_width, colour(side[static_cast<std::size_t>(j)]), ox, ox + W);
    }
    for (index_t e = 0; e < E; ++e) {
      const int p = sk.end_sites[static_cast<std::size_t>(e)].parent;
      const auto a = screen(P(t, p)), b = screen(Ep(t, e));
      detail::segment(im, a[0], a[1], b[0], b[1], opts.line_width * 0.75, colour(side[static_cast<std::size_t>(p)]), ox, ox + W);
    }
    for (index_t j = 0; j < J; ++j) {
      const auto a = screen(P(t, j));
      detail::segment(im, a[0], a[1], a[0], a[1], 2 * opts.dot_radius, j == root ? std::array<std::uint8_t, 3>{0, 0, 0} : colour(side[static_cast<std::size_t>(j)]), ox, ox + W);
    }
  }
  return im;
}

namespace detail {

inline void atomic_write(const std::filesystem::path& path, const std::vector<std::uint8_t>& bytes) {
  write_file_atomically(path, std::as_bytes(std::span(bytes)));
}

inline std::uint32_t crc32(const std::uint8_t* p, std::size_t n, std::uint32_t c = 0) {
  static const auto table = [] {
    std::array<std::uint32_t, 256> t{};
    for (std::uint32_t i = 0; i < 256; ++i) {
      std::uint32_t r = i;
      for (int k = 0; k < 8; ++k) r = (r & 1) ? 0xedb88320u ^ (r >> 1) : r >> 1;
      t[i] = r;
    }
    return t;
  }();
  c = ~c;
  for (std::size_t i = 0; i < n; ++i) c = table[(c ^ p[i]) & 0xff] ^ (c >> 8);
  return ~c;
}

/// A PNG with stored (uncompressed) deflate blocks: no dependencies.
inline std::vector<std::uint8_t> encode_png_plain(const Image& im) {
  std::vector<std::uint8_t> raw;
  const std::size_t row = static_cast<std::size_t>(im.width) * 3;
  for (int y = 0; y < im.height; ++y) {
    raw.push_back(0);
    raw.insert(raw.end(), im.rgb.begin() + static_cast<std::ptrdiff_t>(row * static_cast<std::size_t>(y)),
               im.rgb.begin() + static_cast<std::ptrdiff_t>(row * static_cast<std::size_t>(y + 1)));
  }
  std::vector<std::uint8_t> z{0x78, 0x01};
  std::uint32_t a = 1, b = 0;
  for (std::uint8_t v : raw) {
    a = (a + v) % 65521;
    b = (b + a) % 65521;
  }
  for (std::size_t at = 0; at < raw.size() || at == 0;) {
    const std::size_t len = std::min<std::size_t>(65535, raw.size() - at);
    const bool last = at + len >= raw.size();
    z.push_back(last ? 1 : 0);
    z.push_back(static_cast<std::uint8_t>(len & 0xff));
    z.push_back(static_cast<std::uint8_t>(len >> 8));
    z.push_back(static_cast<std::uint8_t>(~len & 0xff));
    z.push_back(static_cast<std::uint8_t>((~len >> 8) & 0xff));
    z.insert(z.end(), raw.begin() + static_cast<std::ptrdiff_t>(at), raw.begin() + static_cast<std::ptrdiff_t>(at + len));
    at += len;
    if (last) break;
  }
  const std::uint32_t ad = (b << 16) | a;
  for (int s = 24; s >= 0; s -= 8) z.push_back(static_cast<std::uint8_t>(ad >> s));
  std::vector<std::uint8_t> out{0x89, 'P', 'N', 'G', 0x0d, 0x0a, 0x1a, 0x0a};
  auto be32 = [&](std::vector<std::uint8_t>& v, std::uint32_t x) {
    for (int s = 24; s >= 0; s -= 8) v.push_back(static_cast<std::uint8_t>(x >> s));
  };
  auto chunk = [&](const char* type, const std::vector<std::uint8_t>& data) {
    be32(out, static_cast<std::uint32_t>(data.size()));
    std::vector<std::uint8_t> td(type, type + 4);
    td.insert(td.end(), data.begin(), data.end());
    out.insert(out.end(), td.begin(), td.end());
    be32(out, crc32(td.data(), td.size()));
  };
  std::vector<std::uint8_t> ihdr;
  be32(ihdr, static_cast<std::uint32_t>(im.width));
  be32(ihdr, static_cast<std::uint32_t>(im.height));
  ihdr.insert(ihdr.end(), {8, 2, 0, 0, 0});
  chunk("IHDR", ihdr);
  chunk("IDAT", z);
  chunk("IEND", {});
  return out;
}

}  // namespace detail

/// The PNG file bytes of an image.
inline std::vector<std::uint8_t> encode_png(const Image& im) {
  if (im.width <= 0 || im.height <= 0 || im.rgb.size() != static_cast<std::size_t>(im.width) * static_cast<std::size_t>(im.height) * 3)
    throw error("samor::io::encode_png: image size and pixel count disagree");
#ifdef SAMOR_HAVE_STB_WRITE
  std::vector<std::uint8_t> out;
  auto sink = [](void* ctx, void* data, int size) {
    auto* v = static_cast<std::vector<std::uint8_t>*>(ctx);
    const auto* d = static_cast<const std::uint8_t*>(data);
    v->insert(v->end(), d, d + size);
  };
  if (!stbi_write_png_to_func(sink, &out, im.width, im.height, 3, im.rgb.data(), im.width * 3))
    throw io_error("samor::io::encode_png: stb_image_write failed");
  return out;
#else
  return detail::encode_png_plain(im);
#endif
}

/// Writes an RGB8 PNG atomically (temporary file, then rename).
inline void write_png(const std::filesystem::path& path, const Image& im) { detail::atomic_write(path, encode_png(im)); }

/// Writes an animated GIF89a of equally sized frames (delay in hundredths of a second),
/// quantized to a fixed 6x7x6 colour cube, LZW-compressed, looping forever. Atomic.
inline void write_gif(const std::filesystem::path& path, const std::vector<Image>& frames, int delay_cs = 5) {
  if (frames.empty()) throw error("samor::io::write_gif: no frames");
  const int w = frames[0].width, h = frames[0].height;
  for (const auto& f : frames)
    if (f.width != w || f.height != h || f.rgb.size() != static_cast<std::size_t>(w) * static_cast<std::size_t>(h) * 3)
      throw error("samor::io::write_gif: frames differ in size");
  std::vector<std::uint8_t> out = {'G', 'I', 'F', '8', '9', 'a'};
  auto le16 = [&](int v) {
    out.push_back(static_cast<std::uint8_t>(v & 0xff));
    out.push_back(static_cast<std::uint8_t>((v >> 8) & 0xff));
  };
  le16(w);
  le16(h);
  out.insert(out.end(), {0xf7, 0, 0});  // global colour table of 256 entries
  for (int i = 0; i < 256; ++i) {
    if (i < 252) {
      const int r = i / 42, g = (i / 6) % 7, b = i % 6;
      out.push_back(static_cast<std::uint8_t>(r * 255 / 5));
      out.push_back(static_cast<std::uint8_t>(g * 255 / 6));
      out.push_back(static_cast<std::uint8_t>(b * 255 / 5));
    } else {
      out.insert(out.end(), {0, 0, 0});
    }
  }
  out.insert(out.end(), {0x21, 0xff, 0x0b, 'N', 'E', 'T', 'S', 'C', 'A', 'P', 'E', '2', '.', '0', 0x03, 0x01, 0, 0, 0});
  for (const auto& f : frames) {
    out.insert(out.end(), {0x21, 0xf9, 0x04, 0x00});
    le16(delay_cs);
    out.insert(out.end(), {0, 0});
    out.push_back(0x2c);
    le16(0);
    le16(0);
    le16(w);
    le16(h);
    out.push_back(0);
    // indices
    std::vector<std::uint8_t> idx(static_cast<std::size_t>(w) * static_cast<std::size_t>(h));
    for (std::size_t i = 0; i < idx.size(); ++i) {
      const int r = (f.rgb[3 * i] * 5 + 127) / 255, g = (f.rgb[3 * i + 1] * 6 + 127) / 255, b = (f.rgb[3 * i + 2] * 5 + 127) / 255;
      idx[i] = static_cast<std::uint8_t>(r * 42 + g * 6 + b);
    }
    // LZW, min code size 8, codes up to 12 bits, reset when the table is full
    const int min_code = 8, clear = 256, eoi = 257;
    out.push_back(static_cast<std::uint8_t>(min_code));
    std::vector<std::uint8_t> bytes;
    std::uint32_t acc = 0;
    int nbits = 0, width = 9, next = 258;
    auto emit = [&](int code) {
      acc |= static_cast<std::uint32_t>(code) << nbits;
      nbits += width;
      while (nbits >= 8) {
        bytes.push_back(static_cast<std::uint8_t>(acc & 0xff));
        acc >>= 8;
        nbits -= 8;
      }
    };
    std::vector<int> dict(4096 * 256, -1);  // (prefix code, byte) -> code
    emit(clear);
    int prefix = idx[0];
    for (std::size_t i = 1; i < idx.size(); ++i) {
      const int c = idx[i];
      const std::size_t key = static_cast<std::size_t>(prefix) * 256 + static_cast<std::size_t>(c);
      if (dict[key] >= 0) {
        prefix = dict[key];
        continue;
      }
      emit(prefix);
      if (next < 4096) {
        dict[key] = next++;
        if (next > (1 << width) && width < 12) ++width;
      } else {
        emit(clear);
        std::fill(dict.begin(), dict.end(), -1);
        next = 258;
        width = 9;
      }
      prefix = c;
    }
    emit(prefix);
    emit(eoi);
    if (nbits > 0) bytes.push_back(static_cast<std::uint8_t>(acc & 0xff));
    for (std::size_t at = 0; at < bytes.size(); at += 255) {
      const std::size_t len = std::min<std::size_t>(255, bytes.size() - at);
      out.push_back(static_cast<std::uint8_t>(len));
      out.insert(out.end(), bytes.begin() + static_cast<std::ptrdiff_t>(at), bytes.begin() + static_cast<std::ptrdiff_t>(at + len));
    }
    out.push_back(0);
  }
  out.push_back(0x3b);
  detail::atomic_write(path, out);
}

/// Frames for write_gif: one panel per motion frame (every `step`-th), same fitting as render_strip.
inline std::vector<Image> render_frames(const Skeleton& sk, const Pose& pose, RenderOptions opts = {}, int step = 1) {
  const index_t T = pose.positions.extents()[0];
  std::vector<Image> out;
  opts.frames = 1;
  for (index_t t = 0; t < T; t += std::max(1, step)) {
    Pose one;
    const index_t J = pose.positions.extents()[1];
    one.positions = Tensor<double, dynamic_shape<3>>({1, J, 3});
    for (index_t j = 0; j < J; ++j)
      for (int a = 0; a < 3; ++a) one.positions(0, j, a) = pose.positions(t, j, a);
    one.rotations.assign(pose.rotations.begin() + static_cast<std::ptrdiff_t>(t * J), pose.rotations.begin() + static_cast<std::ptrdiff_t>((t + 1) * J));
    out.push_back(render_strip(sk, one, opts));
  }
  return out;
}

}  // namespace samor::io
