// SPDX-License-Identifier: MIT
// Joint-name normalization: "mixamorig:LeftForeArm", "Bip01 L Forearm", "wing_L1",
// "l_elbow", "DEF-thigh.L" -> lower-case word pieces plus a side. Namespaces (up to
// the last ':'), rig prefixes (Bip01, ORG_, DEF_, BN_ ...), camelCase, separators and
// digit runs are split; the side comes from Left/Right words, standalone L/R pieces,
// and .L / _l / l_ style markers.
#pragma once

#include <algorithm>
#include <cctype>
#include <string>
#include <string_view>
#include <vector>

namespace samor {

/// Which side of the body a joint name says it is on.
enum class NameSide { none, left, right };

/// A joint name as the name embedder sees it.
struct NormalizedName {
  std::vector<std::string> pieces;  // lower-case words and numbers, side words removed
  NameSide side = NameSide::none;
  /// "left fore arm" style text: side word first, then the pieces.
  std::string text() const {
    std::string s = side == NameSide::left ? "left" : side == NameSide::right ? "right" : "";
    for (const auto& p : pieces) s += (s.empty() ? "" : " ") + p;
    return s;
  }
  bool operator==(const NormalizedName&) const = default;
};

namespace detail {

inline std::string lower(std::string_view s) {
  std::string r(s);
  for (auto& c : r) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return r;
}

// Splits on separators, camelCase boundaries and letter/digit boundaries.
inline std::vector<std::string> split_words(std::string_view s) {
  std::vector<std::string> out;
  std::string cur;
  auto flush = [&] {
    if (!cur.empty()) out.push_back(cur);
    cur.clear();
  };
  for (std::size_t i = 0; i < s.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    if (!std::isalnum(c)) {
      flush();
      continue;
    }
    if (!cur.empty()) {
      const unsigned char prev = static_cast<unsigned char>(cur.back());
      const bool digit_change = (std::isdigit(prev) != 0) != (std::isdigit(c) != 0);
      const bool camel = std::islower(prev) && std::isupper(c);
      // "HTMLParser" -> "HTML", "Parser": an upper followed by upper+lower starts a word.
      const bool acronym_end = std::isupper(prev) && std::isupper(c) && i + 1 < s.size() &&
                               std::islower(static_cast<unsigned char>(s[i + 1]));
      if (digit_change || camel || acronym_end) flush();
    }
    cur.push_back(static_cast<char>(c));
  }
  flush();
  return out;
}

}  // namespace detail

/// Normalizes a joint name (see the header comment).
inline NormalizedName normalize_joint_name(std::string_view raw) {
  NormalizedName n;
  std::string_view s = raw;
  if (const auto colon = s.rfind(':'); colon != std::string_view::npos) s = s.substr(colon + 1);  // namespaces
  // Blender-style suffix side markers: ".L", ".R", "_L", "_R", "-L", " L" at the end (any case).
  auto strip_suffix_side = [&]() {
    if (s.size() >= 3) {
      const char sep = s[s.size() - 2], c = static_cast<char>(std::tolower(static_cast<unsigned char>(s.back())));
      if ((sep == '.' || sep == '_' || sep == '-' || sep == ' ') && (c == 'l' || c == 'r')) {
        n.side = c == 'l' ? NameSide::left : NameSide::right;
        s = s.substr(0, s.size() - 2);
      }
    }
  };
  strip_suffix_side();
  auto words = detail::split_words(s);
  std::vector<std::string> lw;
  for (const auto& w : words) lw.push_back(detail::lower(w));
  // Rig prefixes.
  static const char* prefixes[] = {"bip", "org", "def", "mch", "bn", "jnt", "jt", "bone", "mixamorig", "rig", "cc", "base"};
  while (!lw.empty()) {
    const std::string& f = lw.front();
    bool is_prefix = std::find_if(std::begin(prefixes), std::end(prefixes), [&](const char* p) { return f == p; }) !=
                     std::end(prefixes);
    if (f == "bip" && lw.size() > 1 && std::all_of(lw[1].begin(), lw[1].end(), ::isdigit)) {
      lw.erase(lw.begin(), lw.begin() + 2);  // "Bip01"
      continue;
    }
    if (!is_prefix || lw.size() == 1) break;
    lw.erase(lw.begin());
  }
  // Side words and standalone l / r pieces (only where another piece remains).
  std::vector<std::string> kept;
  for (std::size_t i = 0; i < lw.size(); ++i) {
    const std::string& w = lw[i];
    const bool single = (w == "l" || w == "r") && lw.size() > 1;
    if (w == "left" || (single && w == "l")) {
      if (n.side == NameSide::none) n.side = NameSide::left;
      continue;
    }
    if (w == "right" || (single && w == "r")) {
      if (n.side == NameSide::none) n.side = NameSide::right;
      continue;
    }
    kept.push_back(w);
  }
  // Digits: drop leading zeros ("01" -> "1").
  for (auto& w : kept)
    if (std::all_of(w.begin(), w.end(), ::isdigit)) {
      const auto nz = w.find_first_not_of('0');
      w = nz == std::string::npos ? "0" : w.substr(nz);
    }
  n.pieces = std::move(kept);
  return n;
}

}  // namespace samor
