// SPDX-License-Identifier: MIT
#pragma once
// BVH motion files: read_bvh / parse_bvh fill a Skeleton (names, parents, offsets, the
// channel layout per joint in file order, End Sites) and a Motion (frame time, frames x
// channels); format_bvh / write_bvh write them back.
//
// The reader takes any hierarchy: several ROOTs, any subset of the six channels on any joint
// in any order (so any rotation order, per joint), End Sites, CRLF / CR / LF line ends, tabs,
// any float spelling std::from_chars accepts plus a leading '+' ("1e-005", ".5", "3."), and
// joint names that are the rest of the ROOT / JOINT line, trimmed ("mixamorig:Hips",
// "Bip01 L Forearm"). Keywords are matched case-insensitively.
//
// Everything is validated before anything is returned. Malformed text throws
// samor::parse_error "SOURCE:LINE: expected ..., found ...". Sizes are checked before memory
// is spent: at most BvhOptions::max_joints joints, 64 channels per joint, max_frames frames,
// and (strict mode) a declared frame count the remaining bytes could hold; the motion buffer
// is sized from the data lines actually present, never from the declared count alone.
// With strict = false a "Frames:" count that disagrees with the data lines is accepted (the
// data lines present are used) and reported in BvhData::warnings, as is a zero frame time.

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstddef>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <string>
#include <string_view>
#include <system_error>
#include <utility>
#include <unordered_map>
#include <vector>


#include <samor/core/error.hpp>
#include <samor/io/atomic_file.hpp>
#include <samor/core/tensor.hpp>
#include <samor/skeleton/skeleton.hpp>

namespace samor::io {

/// How read_bvh / parse_bvh treat doubtful input.
struct BvhOptions {
  bool strict = true;            // false: accept a Frames: count that disagrees with the data (warns)
  index_t max_joints = 4096;     // more joints is refused before they are built
  index_t max_frames = 10'000'000;  // a larger Frames: count (or more data lines) is refused
  std::size_t max_bytes = std::size_t(512) << 20;  // read_bvh refuses a longer file (or stream: /dev/zero)
};

/// A parsed BVH file.
struct BvhData {
  Skeleton skeleton;
  Motion motion;                      // data: (frames, skeleton.channel_count())
  std::vector<std::string> warnings;  // "SOURCE:LINE: ...": what was accepted but looks wrong
};

/// Most channels one joint may declare.
inline constexpr index_t bvh_max_channels_per_joint = 64;

namespace bvh_detail {

inline bool is_space(char c) noexcept { return c == ' ' || c == '\t' || c == '\v' || c == '\f'; }

inline char lower(char c) noexcept { return (c >= 'A' && c <= 'Z') ? static_cast<char>(c - 'A' + 'a') : c; }

inline bool iequals(std::string_view a, std::string_view b) noexcept {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (lower(a[i]) != lower(b[i])) return false;
  return true;
}

inline bool istarts_with(std::string_view s, std::string_view prefix) noexcept {
  return s.size() >= prefix.size() && iequals(s.substr(0, prefix.size()), prefix);
}

inline std::string_view trim(std::string_view s) noexcept {
  while (!s.empty() && is_space(s.front())) s.remove_prefix(1);
  while (!s.empty() && is_space(s.back())) s.remove_suffix(1);
  return s;
}

/// Splits at "\r\n", "\n" or a lone "\r"; line i is line number i + 1.
inline std::vector<std::string_view> split_lines(std::string_view text) {
  std::vector<std::string_view> lines;
  std::size_t start = 0;
  for (std::size_t i = 0; i < text.size(); ++i) {
    if (text[i] == '\n' || text[i] == '\r') {
      lines.push_back(text.substr(start, i - start));
      if (text[i] == '\r' && i + 1 < text.size() && text[i + 1] == '\n') ++i;
      start = i + 1;
    }
  }
  if (start < text.size()) lines.push_back(text.substr(start));
  return lines;
}

/// Whitespace-separated tokens of one line.
template <class F>
void for_each_token(std::string_view line, F&& f) {
  std::size_t i = 0;
  const std::size_t n = line.size();
  while (i < n) {
    while (i < n && is_space(line[i])) ++i;
    if (i == n) break;
    const std::size_t b = i;
    while (i < n && !is_space(line[i])) ++i;
    f(line.substr(b, i - b));
  }
}

inline index_t count_tokens(std::string_view line) {
  index_t n = 0;
  for_each_token(line, [&](std::string_view) { ++n; });
  return n;
}

/// For a well-formed decimal number out of double's range: whether it is too small (then out
/// becomes a signed zero) rather than too large.
inline bool underflows(std::string_view s, double& out) noexcept {
  const bool negative = !s.empty() && s.front() == '-';
  if (negative) s.remove_prefix(1);
  // Decimal exponent of the leading non-zero digit: int_digits - 1 (or -zeros - 1) + exponent.
  long long lead = 0;
  bool seen_digit = false, after_point = false;
  std::size_t i = 0;
  for (; i < s.size() && s[i] != 'e' && s[i] != 'E'; ++i) {
    if (s[i] == '.') {
      after_point = true;
    } else if (!seen_digit && s[i] == '0') {
      if (after_point) --lead;
    } else if (!seen_digit) {
      seen_digit = true;
      if (after_point) --lead;
    } else if (!after_point) {
      ++lead;
    }
  }
  if (!seen_digit) return false;
  long long e = 0;
  bool e_negative = false;
  if (i < s.size()) {
    ++i;
    if (i < s.size() && (s[i] == '-' || s[i] == '+')) e_negative = s[i++] == '-';
    for (; i < s.size(); ++i) e = std::min<long long>(e * 10 + (s[i] - '0'), 1'000'000'000);
  }
  if (lead + (e_negative ? -e : e) >= 0) return false;  // too large
  out = negative ? -0.0 : 0.0;
  return true;
}

/// A finite double, the whole token; an optional leading '+'; values too small for a double
/// read as 0.
inline bool parse_double(std::string_view s, double& out) noexcept {
  if (!s.empty() && s.front() == '+') {
    s.remove_prefix(1);
    if (!s.empty() && (s.front() == '-' || s.front() == '+')) return false;
  }
  if (s.empty()) return false;
  const char* end = s.data() + s.size();
  const auto r = std::from_chars(s.data(), end, out, std::chars_format::general);
  if (r.ptr != end) return false;
  if (r.ec == std::errc::result_out_of_range) return underflows(s, out);
  // The pipeline computes in float: a value beyond float's range would become infinite.
  return r.ec == std::errc() && std::isfinite(out) && std::abs(out) <= static_cast<double>(std::numeric_limits<float>::max());
}

/// "a number", or what parse_double wanted when s is a number beyond float's range.
inline std::string expected_number(std::string_view s) {
  double v = 0;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), v, std::chars_format::general);
  const bool beyond = (r.ec == std::errc::result_out_of_range && r.ptr == s.data() + s.size()) ||
                      (r.ec == std::errc() && r.ptr == s.data() + s.size() && std::isfinite(v));
  return beyond ? "a number within float range (magnitude at most 3.4e38)" : "a number";
}

/// A non-negative decimal integer, the whole token (no sign, at most 18 digits).
inline bool parse_count(std::string_view s, index_t& out) noexcept {
  if (s.empty() || s.size() > 18) return false;
  index_t v = 0;
  for (char c : s) {
    if (c < '0' || c > '9') return false;
    v = v * 10 + (c - '0');
  }
  out = v;
  return true;
}

/// A token as an error message shows it: quoted, non-printable bytes escaped, cut at 40 chars.
inline std::string quote(std::string_view s) {
  static const char* hex = "0123456789abcdef";
  std::string q = "'";
  const std::size_t n = std::min<std::size_t>(s.size(), 40);
  for (std::size_t i = 0; i < n; ++i) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c >= 0x20 && c < 0x7f) {
      q += static_cast<char>(c);
    } else {
      q += "\\x";
      q += hex[c >> 4];
      q += hex[c & 15];
    }
  }
  if (s.size() > n) q += "...";
  return q + "'";
}

inline bool channel_from_name(std::string_view s, Channel& c) noexcept {
  static constexpr Channel all[] = {Channel::x_position, Channel::y_position, Channel::z_position,
                                    Channel::x_rotation, Channel::y_rotation, Channel::z_rotation};
  for (Channel k : all)
    if (iequals(s, channel_name(k))) {
      c = k;
      return true;
    }
  return false;
}

/// The text of an OS error number.
inline std::string os_reason(int err) { return std::generic_category().message(err); }

/// One parse of one text. Not reusable.
class Reader {
 public:
  Reader(std::string_view text, std::string source, const BvhOptions& opt)
      : source_(std::move(source)), opt_(opt) {
    if (text.size() >= 3 && text.substr(0, 3) == "\xEF\xBB\xBF") text.remove_prefix(3);  // UTF-8 BOM
    lines_ = split_lines(text);
  }

  BvhData run() {
    BvhData out;
    Token t = next();
    if (!iequals(t.text, "HIERARCHY")) fail(t.line, "expected HIERARCHY, found " + describe(t));
    t = next();
    if (!iequals(t.text, "ROOT")) fail(t.line, "expected ROOT, found " + describe(t));
    while (true) {
      if (iequals(t.text, "ROOT")) {
        parse_root(out.skeleton, t.line);
      } else if (iequals(t.text, "MOTION")) {
        break;
      } else {
        fail(t.line, "expected ROOT or MOTION after the hierarchy, found " + describe(t));
      }
      t = next();
    }
    parse_motion(out, t.line);
    out.skeleton.validate();
    out.warnings.insert(out.warnings.begin(), warnings_.begin(), warnings_.end());
    return out;
  }

 private:
  struct Token {
    std::string_view text;  // empty: end of file
    index_t line;
  };

  [[noreturn]] void fail(index_t line, const std::string& what) const {
    throw parse_error(source_ + ":" + std::to_string(line) + ": " + what);
  }
  std::string where(index_t line) const { return source_ + ":" + std::to_string(line) + ": "; }

  static std::string describe(const Token& t) { return t.text.empty() ? "end of file" : quote(t.text); }

  index_t eof_line() const noexcept { return std::max<index_t>(1, static_cast<index_t>(lines_.size())); }

  /// The next token, across lines.
  Token next() {
    while (li_ < lines_.size()) {
      const std::string_view l = lines_[li_];
      while (pos_ < l.size() && is_space(l[pos_])) ++pos_;
      if (pos_ == l.size()) {
        ++li_;
        pos_ = 0;
        continue;
      }
      const std::size_t b = pos_;
      while (pos_ < l.size() && !is_space(l[pos_])) ++pos_;
      return {l.substr(b, pos_ - b), static_cast<index_t>(li_ + 1)};
    }
    return {{}, eof_line()};
  }

  /// The rest of the current line, trimmed; moves to the next line.
  std::string_view rest_of_line() {
    if (li_ >= lines_.size()) return {};
    const std::string_view l = lines_[li_];
    const std::string_view r = trim(l.substr(std::min(pos_, l.size())));
    ++li_;
    pos_ = 0;
    return r;
  }

  /// "{" (unless the header line already ended with one).
  void expect_open(bool already_open, const std::string& what) {
    if (already_open) return;
    const Token t = next();
    if (t.text != "{")
      fail(t.line, "expected '{' opening " + what + ", found " + describe(t));
  }

  /// A joint name: the rest of the ROOT / JOINT line; a trailing '{' opens the block.
  std::string joint_name(index_t line, std::string_view keyword, bool& opened) {
    std::string_view name = rest_of_line();
    opened = false;
    if (!name.empty() && name.back() == '{') {
      name.remove_suffix(1);
      name = trim(name);
      opened = true;
    }
    if (name.empty()) fail(line, "expected a joint name after " + std::string(keyword) + ", found end of line");
    return std::string(name);
  }

  int add_joint(Skeleton& sk, std::string name, int parent, index_t line) {
    if (sk.joint_count() >= opt_.max_joints)
      fail(line, "expected at most " + std::to_string(opt_.max_joints) +
                     " joints (BvhOptions::max_joints), found more");
    // Names identify joints (part slots, name embeddings, other programs' readers).
    if (const auto [it, fresh] = name_lines_.emplace(name, line); !fresh) {
      const std::string first = "(first on line " + std::to_string(it->second) + ")";
      if (opt_.strict) fail(line, "expected a joint name not used before, found " + quote(name) + " again " + first);
      warnings_.push_back(where(line) + "joint name " + quote(name) + " is used again " + first + " (kept)");
    }
    // One warning per file, naming the first such joint and counting the others (a 3ds Max
    // Biped rig has dozens: "Bip01 L Thigh").
    if (name.find_first_of(" \t") != std::string::npos) {
      const std::string first = where(line) + "joint name " + quote(name) +
                                " has spaces: samor keeps the whole line as the name; some readers keep only its first word";
      if (spaced_names_++ == 0) {
        spaced_warning_ = warnings_.size();
        warnings_.push_back(first);
      } else {
        const std::string& w = warnings_[spaced_warning_];
        const std::string head = w.substr(0, w.find(" (and "));
        warnings_[spaced_warning_] = head + " (and " + std::to_string(spaced_names_ - 1) + " more joint names with spaces)";
      }
    }
    sk.names.push_back(std::move(name));
    sk.parents.push_back(parent);
    sk.offsets.push_back(Vec3{0, 0, 0});
    sk.channels.emplace_back();
    return static_cast<int>(sk.names.size() - 1);
  }

  Vec3 read_offset(index_t line, const std::string& what) {
    Vec3 v{};
    static const char* axes[] = {"x", "y", "z"};
    for (int a = 0; a < 3; ++a) {
      const Token t = next();
      if (t.line != line)
        fail(line, "expected 3 numbers after OFFSET of " + what + ", found " + std::to_string(a));
      if (!parse_double(t.text, v[static_cast<std::size_t>(a)]))
        fail(t.line, "expected " + expected_number(t.text) + " (OFFSET " + axes[a] + " of " + what + "), found " + describe(t));
    }
    return v;
  }

  void read_channels(std::vector<Channel>& out, index_t line, const std::string& what) {
    const std::string_view rest = rest_of_line();
    std::vector<std::string_view> tok;
    for_each_token(rest, [&](std::string_view s) {
      if (tok.size() <= static_cast<std::size_t>(bvh_max_channels_per_joint) + 1) tok.push_back(s);
    });
    if (tok.empty()) fail(line, "expected a channel count after CHANNELS of " + what + ", found end of line");
    index_t n = 0;
    if (!parse_count(tok[0], n))
      fail(line, "expected a channel count (a non-negative integer) after CHANNELS of " + what + ", found " +
                     quote(tok[0]));
    if (n > bvh_max_channels_per_joint)
      fail(line, "expected at most " + std::to_string(bvh_max_channels_per_joint) + " channels for " + what +
                     ", found CHANNELS " + std::to_string(n));
    const std::size_t names = tok.size() - 1;
    for (std::size_t k = 1; k < tok.size(); ++k) {
      Channel c{};
      if (!channel_from_name(tok[k], c))
        fail(line, "expected a channel name (Xposition Yposition Zposition Xrotation Yrotation Zrotation) as "
                   "channel " + std::to_string(k) + " of " + what + ", found " + quote(tok[k]));
      // A repeated axis (Xrotation twice) is no rotation order any program agrees on.
      if (std::find(out.begin(), out.end(), c) != out.end()) {
        const std::string msg = quote(tok[k]) + " again (channel " + std::to_string(k) + " of " + what + ")";
        if (opt_.strict) fail(line, "expected each channel once in CHANNELS, found " + msg);
        warnings_.push_back(where(line) + "CHANNELS has " + msg + " (kept)");
      }
      out.push_back(c);
    }
    if (names != static_cast<std::size_t>(n))
      fail(line, "expected " + std::to_string(n) + " channel names after 'CHANNELS " + std::to_string(n) +
                     "' of " + what + ", found " +
                     (names > static_cast<std::size_t>(bvh_max_channels_per_joint) ? std::string("more")
                                                                                     : std::to_string(names)));
  }

  /// ROOT name { ... } with every nested JOINT and End Site, iteratively (no recursion depth).
  void parse_root(Skeleton& sk, index_t root_line) {
    struct Open {
      int joint;          // the joint, or the End Site's parent
      int end_site;       // index into sk.end_sites, or -1
      index_t line;       // where the block's header was
      bool has_offset = false;
      bool has_channels = false;
      bool has_children = false;
    };
    auto what_of = [&](const Open& o) {
      if (o.end_site >= 0)
        return "the End Site of " + quote(sk.names[static_cast<std::size_t>(o.joint)]) + " (line " +
               std::to_string(o.line) + ")";
      return std::string(sk.parents[static_cast<std::size_t>(o.joint)] < 0 ? "ROOT " : "JOINT ") +
             quote(sk.names[static_cast<std::size_t>(o.joint)]) + " (line " + std::to_string(o.line) + ")";
    };
    std::vector<Open> stack;
    bool opened = false;
    {
      std::string name = joint_name(root_line, "ROOT", opened);
      const int j = add_joint(sk, std::move(name), -1, root_line);
      stack.push_back(Open{j, -1, root_line});
      expect_open(opened, what_of(stack.back()));
    }
    while (!stack.empty()) {
      const Token t = next();
      Open& top = stack.back();
      if (t.text == "}") {
        if (!top.has_offset) fail(t.line, "expected OFFSET in " + what_of(top) + ", found '}'");
        stack.pop_back();
      } else if (iequals(t.text, "OFFSET")) {
        if (top.has_offset) fail(t.line, "expected one OFFSET in " + what_of(top) + ", found a second");
        const Vec3 v = read_offset(t.line, what_of(top));
        if (top.end_site >= 0)
          sk.end_sites[static_cast<std::size_t>(top.end_site)].offset = v;
        else
          sk.offsets[static_cast<std::size_t>(top.joint)] = v;
        top.has_offset = true;
      } else if (top.end_site >= 0) {
        fail(t.line, "expected OFFSET or '}' in " + what_of(top) + ", found " + describe(t));
      } else if (iequals(t.text, "CHANNELS")) {
        if (top.has_channels) fail(t.line, "expected one CHANNELS line in " + what_of(top) + ", found a second");
        if (top.has_children)
          fail(t.line, "expected CHANNELS of " + what_of(top) + " before its first JOINT or End Site, found it after");
        top.has_channels = true;
        read_channels(sk.channels[static_cast<std::size_t>(top.joint)], t.line, what_of(top));
      } else if (iequals(t.text, "JOINT")) {
        top.has_children = true;
        const int parent = top.joint;
        std::string name = joint_name(t.line, "JOINT", opened);
        const int j = add_joint(sk, std::move(name), parent, t.line);
        stack.push_back(Open{j, -1, t.line});
        expect_open(opened, what_of(stack.back()));
      } else if (iequals(t.text, "End")) {
        top.has_children = true;
        const Token site = next();
        if (site.line != t.line || !iequals(site.text, "Site"))
          fail(t.line, "expected 'End Site', found 'End' followed by " +
                           (site.line != t.line ? std::string("end of line") : describe(site)));
        // The rest of the line is ignored (some exporters name End Sites), except a '{'.
        const std::string_view rest = rest_of_line();
        opened = !rest.empty() && rest.back() == '{';
        const int parent = top.joint;
        if (static_cast<index_t>(sk.end_sites.size()) >= opt_.max_joints)
          fail(t.line, "expected at most " + std::to_string(opt_.max_joints) +
                           " End Sites (BvhOptions::max_joints), found more");
        sk.end_sites.push_back(EndSite{parent, Vec3{0, 0, 0}});
        stack.push_back(Open{parent, static_cast<int>(sk.end_sites.size() - 1), t.line});
        expect_open(opened, what_of(stack.back()));
      } else if (t.text.empty() || iequals(t.text, "MOTION") || iequals(t.text, "ROOT")) {
        fail(t.line, "expected '}' closing " + what_of(top) + ", found " + describe(t));
      } else {
        fail(t.line, "expected OFFSET, CHANNELS, JOINT, End Site or '}' in " + what_of(top) + ", found " +
                         describe(t));
      }
    }
  }

  /// The value of "LABEL: v", "LABEL : v", "LABEL:v" whose first token is `first`.
  Token labelled_value(const Token& first, std::string_view label, std::string_view shown) {
    if (!istarts_with(first.text, label)) fail(first.line, "expected '" + std::string(shown) + "', found " + describe(first));
    std::string_view r = first.text.substr(label.size());
    Token t = first;
    if (r.empty()) {
      t = next();
      if (t.line != first.line || t.text.empty() || t.text.front() != ':')
        fail(first.line, "expected '" + std::string(shown) + "', found " +
                             (t.line != first.line ? quote(first.text) + " and end of line"
                                                   : quote(first.text) + " followed by " + describe(t)));
      r = t.text;
    }
    if (r.front() != ':') fail(first.line, "expected '" + std::string(shown) + "', found " + describe(first));
    r.remove_prefix(1);
    if (!r.empty()) return {r, t.line};
    const Token v = next();
    if (v.line != first.line)
      fail(first.line, "expected a value after '" + std::string(shown) + "', found end of line");
    return v;
  }

  void parse_motion(BvhData& out, index_t motion_line) {
    const Skeleton& sk = out.skeleton;
    const index_t C = sk.channel_count();
    // Frames: N
    Token t = next();
    if (t.text.empty()) fail(t.line, "expected 'Frames:' after MOTION (line " + std::to_string(motion_line) + "), found end of file");
    const Token fv = labelled_value(t, "Frames", "Frames:");
    const index_t frames_line = fv.line;
    index_t declared = 0;
    if (!parse_count(fv.text, declared))
      fail(fv.line, "expected a frame count (a non-negative integer) after 'Frames:', found " + describe(fv));
    if (declared > opt_.max_frames)
      fail(fv.line, "expected at most " + std::to_string(opt_.max_frames) +
                        " frames (BvhOptions::max_frames), found 'Frames: " + std::to_string(declared) + "'");
    // Frame Time: t
    t = next();
    if (!iequals(t.text, "Frame"))
      fail(t.line, "expected 'Frame Time:' after 'Frames:' (line " + std::to_string(frames_line) + "), found " +
                       describe(t));
    const Token ft_first = next();
    if (ft_first.line != t.line) fail(t.line, "expected 'Frame Time:', found 'Frame' and end of line");
    const Token tv = labelled_value(ft_first, "Time", "Frame Time:");
    double frame_time = 0;
    if (!parse_double(tv.text, frame_time))
      fail(tv.line, "expected " + expected_number(tv.text) + " after 'Frame Time:', found " + describe(tv));
    if (frame_time < 0) fail(tv.line, "expected a positive frame time, found " + quote(tv.text));
    if (frame_time == 0) {
      if (opt_.strict) fail(tv.line, "expected a positive frame time, found " + quote(tv.text));
      out.warnings.push_back(where(tv.line) + "frame time is 0 (kept; fps() reads 0)");
    }
    {
      const std::string_view rest = rest_of_line();
      if (!rest.empty()) fail(tv.line, "expected end of line after the frame time, found " + quote(rest));
    }
    const std::size_t data_begin = li_;

    // Refuse a declared count the bytes left cannot hold (each value needs a digit and a separator).
    std::size_t bytes_left = 0;
    for (std::size_t i = data_begin; i < lines_.size(); ++i) bytes_left += lines_[i].size() + 1;
    // A frame line holds at least C one-character values, C - 1 separators and a line break,
    // so 2 C bytes; refuse a count off by more than a factor of 2 from that at once.
    if (opt_.strict && C > 0 && declared > static_cast<index_t>(bytes_left / static_cast<std::size_t>(C)))
      fail(frames_line, "expected a frame count the file can hold, found 'Frames: " + std::to_string(declared) +
                            "': that many lines of " + std::to_string(C) + " values need at least " +
                            std::to_string(2 * C) + " bytes each, and " + std::to_string(bytes_left) +
                            " bytes are left");

    if (C == 0) {
      for (std::size_t i = data_begin; i < lines_.size(); ++i) {
        const std::string_view l = trim(lines_[i]);
        if (!l.empty())
          fail(static_cast<index_t>(i + 1),
               "expected no values (the skeleton has no channels), found " + quote(l));
      }
      out.motion.frame_time = frame_time;
      out.motion.data = Tensor<double, dynamic_shape<2>>({declared, 0});
      return;
    }

    // Pass 1: the data lines (non-blank), each exactly C values; nothing is allocated yet.
    index_t frames = 0;
    index_t last_line = static_cast<index_t>(data_begin);  // line number of the last data line
    for (std::size_t i = data_begin; i < lines_.size(); ++i) {
      const index_t n = count_tokens(lines_[i]);
      if (n == 0) continue;
      const index_t line = static_cast<index_t>(i + 1);
      ++frames;
      if (frames > declared && opt_.strict)
        fail(line, "expected " + std::to_string(declared) + " frames ('Frames: " + std::to_string(declared) +
                       "' on line " + std::to_string(frames_line) + "), found more: frame " +
                       std::to_string(frames) + " here");
      if (frames > opt_.max_frames)
        fail(line, "expected at most " + std::to_string(opt_.max_frames) +
                       " frames (BvhOptions::max_frames), found more data lines");
      if (n != C)
        fail(line, "expected " + std::to_string(C) + " values in frame " + std::to_string(frames) + ", found " +
                       std::to_string(n));
      last_line = line;
    }
    if (frames != declared) {
      if (opt_.strict)
        fail(eof_line(), "expected " + std::to_string(declared) + " frames ('Frames: " + std::to_string(declared) +
                             "' on line " + std::to_string(frames_line) + "), found " + std::to_string(frames) +
                             " at end of file");
      out.warnings.push_back(where(frames_line) + "'Frames: " + std::to_string(declared) + "' but the file has " +
                             std::to_string(frames) + " data lines (the last on line " +
                             std::to_string(last_line) + "); read " + std::to_string(frames) + " frames");
    }

    // Pass 2: the values.
    Tensor<double, dynamic_shape<2>> data({frames, C}, uninitialized);
    double* dst = data.data();
    index_t f = 0;
    for (std::size_t i = data_begin; i < lines_.size() && f < frames; ++i) {
      const std::string_view l = lines_[i];
      index_t k = 0;
      for_each_token(l, [&](std::string_view s) {
        if (!parse_double(s, dst[k]))
          fail(static_cast<index_t>(i + 1), "expected " + expected_number(s) + " (frame " + std::to_string(f + 1) + ", value " +
                                                std::to_string(k + 1) + " of " + std::to_string(C) + "), found " +
                                                quote(s));
        ++k;
      });
      if (k == 0) continue;
      dst += C;
      ++f;
    }
    out.motion.frame_time = frame_time;
    out.motion.data = std::move(data);
  }

  std::string source_;
  std::vector<std::string> warnings_;                        // the hierarchy's, before the motion's
  std::unordered_map<std::string, index_t> name_lines_;      // joint name -> line of its first use
  std::size_t spaced_names_ = 0, spaced_warning_ = 0;        // names with spaces; their one warning in warnings_
  BvhOptions opt_;
  std::vector<std::string_view> lines_;
  std::size_t li_ = 0;   // current line index
  std::size_t pos_ = 0;  // position in it
};

/// Appends v in %.{precision}g style (precision <= 0: the shortest text that reads back exactly).
inline void append_number(std::string& s, double v, int precision) {
  char buf[64];
  const auto r = precision <= 0 ? std::to_chars(buf, buf + sizeof buf, v)
                                : std::to_chars(buf, buf + sizeof buf, v, std::chars_format::general, precision);
  s.append(buf, r.ptr);
}

inline bool name_survives(const std::string& n) {
  if (n.empty() || is_space(n.front()) || is_space(n.back()) || n.back() == '{') return false;
  for (char c : n)
    if (c == '\n' || c == '\r') return false;
  return true;
}

}  // namespace bvh_detail

/// Parses BVH text; source_name prefixes every message ("SOURCE:LINE: ...").
inline BvhData parse_bvh(std::string_view text, std::string source_name, BvhOptions options = {}) {
  return bvh_detail::Reader(text, std::move(source_name), options).run();
}

/// Reads and parses a BVH file. io_error (with the OS reason) when it cannot be read.
inline BvhData read_bvh(const std::filesystem::path& path, BvhOptions options = {}) {
  std::FILE* f = std::fopen(path.string().c_str(), "rb");
  if (!f) throw io_error(path.string() + ": cannot open: " + bvh_detail::os_reason(errno));
  std::string text;
  char buf[1 << 16];
  while (true) {
    const std::size_t n = std::fread(buf, 1, sizeof buf, f);
    text.append(buf, n);
    if (n < sizeof buf) break;
    if (text.size() > options.max_bytes) {
      std::fclose(f);
      throw io_error(path.string() + ": more than " + std::to_string(options.max_bytes) +
                     " bytes (BvhOptions::max_bytes); not read further");
    }
  }
  if (std::ferror(f)) {
    const int err = errno;
    std::fclose(f);
    throw io_error(path.string() + ": cannot read: " + bvh_detail::os_reason(err));
  }
  std::fclose(f);
  return parse_bvh(text, path.string(), options);
}

/// The skeleton as every BVH reader plays it the same: a root's OFFSET zeroed on the axes its
/// position channels set. samor and Blender take a position channel as the joint's translation
/// (it replaces OFFSET); three.js's BVHLoader adds OFFSET to it. With a zero root OFFSET both
/// readings agree, and the motion is unchanged for samor (forward_kinematics gives the same
/// positions). Position channels below the root cannot be made to agree that way (OFFSET is
/// also the bone there): samor keeps them as the rig had them.
inline Skeleton portable_skeleton(Skeleton sk) {
  for (std::size_t j = 0; j < sk.parents.size(); ++j) {
    if (sk.parents[j] >= 0) continue;
    for (Channel c : sk.channels[j])
      if (!is_rotation(c)) sk.offsets[j][static_cast<std::size_t>(channel_axis(c))] = 0;
  }
  return sk;
}

/// BVH text of a skeleton and its motion. Joints are written depth-first (children in index
/// order), so a skeleton read from a file comes back in the same order; values use `precision`
/// significant digits (%.9g by default; <= 0: shortest exact). Throws samor::error for
/// what BVH cannot carry: a motion whose channel count differs from the skeleton's, a
/// non-finite value, a frame time that is not positive, a name that is empty, spans lines,
/// has surrounding whitespace or ends in '{'.
inline std::string format_bvh(const Skeleton& sk, const Motion& m, int precision = 9) {
  sk.validate();
  const index_t C = sk.channel_count(), T = m.frames();
  if (m.data.extents()[1] != C)
    throw error("samor::io::format_bvh: the motion has " + std::to_string(m.data.extents()[1]) +
                " channels per frame, the skeleton " + std::to_string(C));
  if (!(std::isfinite(m.frame_time) && m.frame_time > 0))
    throw error("samor::io::format_bvh: frame time must be positive and finite");
  if (precision > 17) precision = 17;
  const std::size_t J = sk.names.size();
  for (std::size_t j = 0; j < J; ++j) {
    if (!bvh_detail::name_survives(sk.names[j]))
      throw error("samor::io::format_bvh: joint " + std::to_string(j) + " has name " + bvh_detail::quote(sk.names[j]) +
                  ", which BVH cannot carry (empty, multi-line, surrounding whitespace or a trailing '{')");
    if (sk.channels[j].size() > static_cast<std::size_t>(bvh_max_channels_per_joint))
      throw error("samor::io::format_bvh: joint " + bvh_detail::quote(sk.names[j]) + " has more than 64 channels");
  }
  std::vector<std::vector<int>> kids(J);
  std::vector<std::vector<int>> sites(J);
  for (std::size_t j = 0; j < J; ++j)
    if (sk.parents[j] >= 0) kids[static_cast<std::size_t>(sk.parents[j])].push_back(static_cast<int>(j));
  for (std::size_t e = 0; e < sk.end_sites.size(); ++e)
    sites[static_cast<std::size_t>(sk.end_sites[e].parent)].push_back(static_cast<int>(e));
  // First End Site (list index) in each subtree: an End Site of j goes before child c when it
  // precedes every End Site under c, so the End Sites read back in list order.
  constexpr int none = std::numeric_limits<int>::max();
  std::vector<int> first_site(J, none);
  for (std::size_t j = J; j-- > 0;) {
    if (!sites[j].empty()) first_site[j] = std::min(first_site[j], sites[j].front());
    const int p = sk.parents[j];
    if (p >= 0) first_site[static_cast<std::size_t>(p)] = std::min(first_site[static_cast<std::size_t>(p)], first_site[j]);
  }

  std::string s;
  s.reserve(static_cast<std::size_t>(T * C) * 12 + J * 120 + 64);
  s += "HIERARCHY\n";
  std::vector<int> order;  // joints in file order
  order.reserve(J);
  auto indent = [&](std::size_t d) { s.append(std::min<std::size_t>(d, 32), '\t'); };  // cosmetic; capped
  auto put_offset = [&](const Vec3& v, std::size_t d) {
    indent(d);
    s += "OFFSET";
    for (double x : v) {
      if (!std::isfinite(x)) throw error("samor::io::format_bvh: a non-finite OFFSET");
      s += ' ';
      bvh_detail::append_number(s, x, precision);
    }
    s += '\n';
  };
  auto put_site = [&](int e, std::size_t d) {
    indent(d);
    s += "End Site\n";
    indent(d);
    s += "{\n";
    put_offset(sk.end_sites[static_cast<std::size_t>(e)].offset, d + 1);
    indent(d);
    s += "}\n";
  };
  // Iterative depth-first walk: (joint, next child index, next site index).
  struct Frame {
    int j;
    std::size_t child = 0, site = 0;
  };
  for (std::size_t r = 0; r < J; ++r) {
    if (sk.parents[r] >= 0) continue;
    std::vector<Frame> st;
    auto open = [&](int j) {
      const std::size_t d = st.size();
      indent(d);
      s += (d == 0 ? "ROOT " : "JOINT ");
      s += sk.names[static_cast<std::size_t>(j)];
      s += '\n';
      indent(d);
      s += "{\n";
      put_offset(sk.offsets[static_cast<std::size_t>(j)], d + 1);
      const auto& ch = sk.channels[static_cast<std::size_t>(j)];
      indent(d + 1);
      s += "CHANNELS " + std::to_string(ch.size());
      for (Channel c : ch) {
        s += ' ';
        s += channel_name(c);
      }
      s += '\n';
      order.push_back(j);
      st.push_back(Frame{j});
    };
    open(static_cast<int>(r));
    while (!st.empty()) {
      Frame& fr = st.back();
      const auto& ks = kids[static_cast<std::size_t>(fr.j)];
      const auto& ss = sites[static_cast<std::size_t>(fr.j)];
      const std::size_t d = st.size();
      if (fr.child < ks.size()) {
        const int c = ks[fr.child];
        const int before = first_site[static_cast<std::size_t>(c)];
        while (before != none && fr.site < ss.size() && ss[fr.site] < before) put_site(ss[fr.site++], d);
        ++fr.child;
        open(c);  // invalidates fr
        continue;
      }
      while (fr.site < ss.size()) put_site(ss[fr.site++], d);
      st.pop_back();
      indent(d - 1);
      s += "}\n";
    }
  }
  s += "MOTION\nFrames: " + std::to_string(T) + "\nFrame Time: ";
  bvh_detail::append_number(s, m.frame_time, 0);
  s += '\n';
  // Column of each written channel.
  const auto first = sk.channel_offsets();
  std::vector<index_t> cols;
  cols.reserve(static_cast<std::size_t>(C));
  for (int j : order)
    for (std::size_t c = 0; c < sk.channels[static_cast<std::size_t>(j)].size(); ++c)
      cols.push_back(first[static_cast<std::size_t>(j)] + static_cast<index_t>(c));
  for (index_t t = 0; t < T; ++t) {
    const double* row = m.data.data() + t * C;
    for (index_t c = 0; c < C; ++c) {
      const double v = row[cols[static_cast<std::size_t>(c)]];
      if (!std::isfinite(v))
        throw error("samor::io::format_bvh: frame " + std::to_string(t) + ", channel " +
                    std::to_string(cols[static_cast<std::size_t>(c)]) + " is not finite");
      if (c) s += ' ';
      bvh_detail::append_number(s, v, precision);
    }
    s += '\n';
  }
  return s;
}

/// Writes format_bvh(sk, m) atomically: `<path>.tmp-<pid>` in the same directory, flushed
/// and synced, then renamed over path. On failure the temporary is removed, path is left as
/// it was, and io_error names path and the OS reason.
inline void write_bvh(const std::filesystem::path& path, const Skeleton& sk, const Motion& m, int precision = 9) {
  const std::string text = format_bvh(sk, m, precision);
  write_file_atomically(path, std::as_bytes(std::span(text)));
}

}  // namespace samor::io
