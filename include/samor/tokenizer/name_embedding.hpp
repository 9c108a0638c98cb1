// SPDX-License-Identifier: MIT
#pragma once
// Joint-name embeddings, fastText style: a normalized name ("left fore arm") becomes the
// mean of learned rows for its word pieces, the character trigrams of each piece ("<fo",
// "for", "ore", "re>") and its side, all hashed into one table. Row 0 is the learned
// "unknown" embedding: a name without pieces, or every name of a skeleton hit by name
// dropout, maps to it alone.
//
// The embedder is pluggable: anything with the same operator() (B skeletons' names ->
// (B * Jmax, dim) rows) can replace it, e.g. a table of precomputed CLIP vectors.

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/random.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/skeleton/names.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

namespace detail {
inline std::uint64_t fnv1a(std::string_view s, std::uint64_t h = 0xcbf29ce484222325ULL) noexcept {
  for (unsigned char c : s) {
    h ^= c;
    h *= 0x100000001b3ULL;
  }
  return h;
}
}  // namespace detail

/// The table rows a normalized name pools: side row (1 left, 2 right), then one row per word
/// piece and per character trigram, hashed into rows 3 .. buckets - 1. No side and no
/// pieces: the unknown row 0.
inline std::vector<index_t> name_rows(const NormalizedName& n, index_t buckets) {
  std::vector<index_t> rows;
  const auto hashed = [&](std::string_view kind, std::string_view text) {
    const std::uint64_t h = detail::fnv1a(text, detail::fnv1a(kind));
    return static_cast<index_t>(3 + h % static_cast<std::uint64_t>(buckets - 3));
  };
  if (n.side == NameSide::left) rows.push_back(1);
  if (n.side == NameSide::right) rows.push_back(2);
  for (const auto& p : n.pieces) {
    rows.push_back(hashed("w:", p));
    const std::string framed = "<" + p + ">";
    for (std::size_t i = 0; i + 3 <= framed.size(); ++i) rows.push_back(hashed("g:", std::string_view(framed).substr(i, 3)));
  }
  if (rows.empty()) rows.push_back(0);  // no name at all: unknown
  return rows;
}

/// Learned name embeddings pooled per joint.
template <class T>
struct NameEmbedding {
  Parameter<T, 2> table;  // (buckets, dim)

  NameEmbedding(Rng& rng, index_t buckets, index_t dim) : table({buckets, dim}) {
    if (buckets < 8) throw error("samor::model::NameEmbedding: needs at least 8 buckets");
    fill_normal(table.value, rng, 0.0, 0.1);
    table.zero_grad();
  }
  index_t buckets() const { return table.value.extents()[0]; }

  /// names: B lists (at most Jmax each); dropped[b]: skeleton b's names are all unknown.
  /// -> (B * Jmax, dim); padded joints get the unknown row (they are masked downstream).
  Var<T, 2> operator()(Tape<T>& tape, const std::vector<std::vector<NormalizedName>>& names, index_t Jmax,
                       const std::vector<bool>& dropped) {
    std::vector<index_t> idx, off{0};
    for (std::size_t b = 0; b < names.size(); ++b)
      for (index_t j = 0; j < Jmax; ++j) {
        const bool real = j < static_cast<index_t>(names[b].size());
        if (real && !(b < dropped.size() && dropped[b])) {
          const auto rows = name_rows(names[b][static_cast<std::size_t>(j)], buckets());
          idx.insert(idx.end(), rows.begin(), rows.end());
        } else {
          idx.push_back(0);
        }
        off.push_back(static_cast<index_t>(idx.size()));
      }
    return embedding_bag_mean(tape.parameter(table), idx, off);
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "table"), table);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct NameEmbedding<float>);

}  // namespace samor::model
