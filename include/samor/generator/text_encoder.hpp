// SPDX-License-Identifier: MIT
#pragma once
// The built-in text encoder of the generator: a caption becomes lower-case words
// ("A spider scuttles to the left, quickly!" -> a spider scuttles to the left quickly),
// each word the mean of hashed rows for the word and its character trigrams (fastText style, as the joint names), plus a sinusoidal
// word position, then a small pre-LN transformer with a padding mask and a masked mean over
// the words, layer-normalized -> one (d) vector per caption. It is trained with the
// generator; precomputed sentence vectors can replace it (text_table.hpp).

#include <algorithm>
#include <cctype>
#include <string>
#include <string_view>
#include <vector>

#include <samor/autograd.hpp>
#include <samor/core/random.hpp>
#include <samor/tokenizer/name_embedding.hpp>
#include <samor/tokenizer/time_embedding.hpp>
#include <samor/nn/attention.hpp>
#include <samor/nn/layers.hpp>
#include <samor/core/compiled.hpp>

namespace samor::model {

/// The words of a text: maximal runs of letters and digits, lower-cased, in order.
inline std::vector<std::string> text_words(std::string_view text) {
  std::vector<std::string> out;
  std::string cur;
  for (char ch : text) {
    const auto c = static_cast<unsigned char>(ch);
    if (std::isalnum(c)) {
      cur += static_cast<char>(std::tolower(c));
    } else if (!cur.empty()) {
      out.push_back(std::move(cur));
      cur.clear();
    }
  }
  if (!cur.empty()) out.push_back(std::move(cur));
  return out;
}

/// The table rows one word pools: the word's own hashed row and one per character trigram of
/// "<word>", all in rows 1 .. buckets - 1 (row 0 stands for padding).
inline std::vector<index_t> word_rows(const std::string& word, index_t buckets) {
  const auto hashed = [&](std::string_view kind, std::string_view s) {
    return static_cast<index_t>(1 + detail::fnv1a(s, detail::fnv1a(kind)) % static_cast<std::uint64_t>(buckets - 1));
  };
  std::vector<index_t> rows{hashed("w:", word)};
  const std::string framed = "<" + word + ">";
  for (std::size_t i = 0; i + 3 <= framed.size(); ++i) rows.push_back(hashed("g:", std::string_view(framed).substr(i, 3)));
  return rows;
}

template <class T>
struct TextEncoder {
  index_t d = 0, max_words = 24;
  Parameter<T, 2> table;  // (buckets, d)
  std::vector<nn::TransformerBlock<T>> blocks;
  nn::LayerNorm<T> out_ln;

  TextEncoder(Rng& rng, index_t buckets, index_t d_model, index_t heads, index_t layers, index_t ff_mult, index_t words)
      : d(d_model), max_words(words), table({buckets, d_model}), out_ln(d_model) {
    if (buckets < 8) throw error("samor::model::TextEncoder: needs at least 8 buckets");
    fill_normal(table.value, rng, 0.0, 0.3);
    table.zero_grad();
    for (index_t i = 0; i < layers; ++i) blocks.emplace_back(rng, nn::BlockOptions{d_model, heads, ff_mult, 0.0});
  }
  index_t buckets() const { return table.value.extents()[0]; }

  /// B captions -> (B, d). An empty caption encodes as one padding word.
  Var<T, 2> operator()(Tape<T>& tape, const std::vector<std::string>& captions) {
    const index_t B = static_cast<index_t>(captions.size());
    std::vector<std::vector<std::string>> words(captions.size());
    index_t L = 1;
    for (std::size_t b = 0; b < captions.size(); ++b) {
      words[b] = text_words(captions[b]);
      if (static_cast<index_t>(words[b].size()) > max_words) words[b].resize(static_cast<std::size_t>(max_words));
      L = std::max<index_t>(L, static_cast<index_t>(words[b].size()));
    }
    std::vector<index_t> idx, off{0};
    Tensor<std::uint8_t, dynamic_shape<2>> pad({B, L});  // nonzero = padding
    Tensor<T, dynamic_shape<3>> keep({B, L, 1});          // 1 / words on real words
    for (index_t b = 0; b < B; ++b) {
      const auto& w = words[static_cast<std::size_t>(b)];
      const index_t n = static_cast<index_t>(w.size());
      for (index_t l = 0; l < L; ++l) {
        if (l < n) {
          const auto rows = word_rows(w[static_cast<std::size_t>(l)], buckets());
          idx.insert(idx.end(), rows.begin(), rows.end());
          keep(b, l, 0) = T(1) / static_cast<T>(n);
        } else {
          idx.push_back(0);
          pad(b, l) = n == 0 && l == 0 ? 0 : 1;  // an empty caption keeps one (padding-row) word
          if (n == 0 && l == 0) keep(b, l, 0) = T(1);
        }
        off.push_back(static_cast<index_t>(idx.size()));
      }
    }
    auto e = embedding_bag_mean(tape.parameter(table), idx, off);  // (B L, d)
    auto h = reshape(e, extents_t<3>{B, L, d}) + tape.constant(cast<T>(reshape(time_embedding(L, d), extents_t<3>{1, L, d})));
    for (auto& blk : blocks) h = blk(tape, h, {}, &pad);
    auto pooled = sum(h * tape.constant(keep), 1);  // (B, d): mean over real words
    return out_ln(tape, pooled);
  }

  template <class F>
  void for_each_parameter(const std::string& prefix, F&& f) {
    f(nn::join_name(prefix, "table"), table);
    for (std::size_t i = 0; i < blocks.size(); ++i) blocks[i].for_each_parameter(nn::join_name(prefix, "blocks." + std::to_string(i)), f);
    out_ln.for_each_parameter(nn::join_name(prefix, "out_ln"), f);
  }
};

// The float instantiation comes from the compiled part where SAMOR_COMPILED is defined (core/compiled.hpp).
SAMOR_EXTERN_TEMPLATE(struct TextEncoder<float>);

}  // namespace samor::model
