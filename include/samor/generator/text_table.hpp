// SPDX-License-Identifier: MIT
#pragma once
// Precomputed sentence embeddings (e.g. CLIP or a sentence-transformer run offline) in place
// of the built-in text encoder: a safetensors file with one F32 tensor "embeddings" (N, E) and
// the metadata key "captions", a JSON array of the N captions in row order. A generator
// configured with text_dim = E reads these vectors; a caption that is not in the table is an
// error naming it (the generator cannot embed new text by itself then).
//
//   # Python: write the table
//   safetensors.torch.save_file({"embeddings": E}, "text.safetensors",
//                               metadata={"captions": json.dumps(captions)})
//   auto table = samor::model::TextEmbeddingTable::load("text.safetensors");
//   auto v = table.lookup({"a dog trots"});   // (1, E)

#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include <samor/core/error.hpp>
#include <samor/core/tensor.hpp>
#include <samor/io/safetensors.hpp>

namespace samor::model {

class TextEmbeddingTable {
 public:
  TextEmbeddingTable() = default;
  /// rows: (N, E); captions: N texts (unique).
  TextEmbeddingTable(Tensor<float, dynamic_shape<2>> rows, const std::vector<std::string>& captions) : rows_(std::move(rows)) {
    if (static_cast<index_t>(captions.size()) != rows_.extents()[0])
      throw error("samor::model::TextEmbeddingTable: " + std::to_string(captions.size()) + " captions for " +
                  std::to_string(rows_.extents()[0]) + " embedding rows");
    for (std::size_t i = 0; i < captions.size(); ++i)
      if (!index_.emplace(captions[i], static_cast<index_t>(i)).second)
        throw error("samor::model::TextEmbeddingTable: caption '" + captions[i] + "' appears twice");
  }

  /// Reads a table; throws samor::io_error naming the file and what is wrong.
  static TextEmbeddingTable load(const std::filesystem::path& path) {
    const auto f = io::SafetensorsFile::open(path);
    if (!f.has("embeddings")) throw io_error(path.string() + ": no tensor 'embeddings' (N, E) of sentence vectors");
    auto rows = f.read<float, 2>("embeddings");
    const auto it = f.metadata().find("captions");
    if (it == f.metadata().end()) throw io_error(path.string() + ": no metadata 'captions' (a JSON array of N strings)");
    std::vector<std::string> captions;
    try {
      captions = nlohmann::json::parse(it->second).get<std::vector<std::string>>();
    } catch (const nlohmann::json::exception& e) {
      throw io_error(path.string() + ": metadata 'captions' is not a JSON array of strings: " + e.what());
    }
    try {
      return TextEmbeddingTable(Tensor<float, dynamic_shape<2>>(rows), captions);
    } catch (const error& e) {
      throw io_error(path.string() + ": " + e.what());
    }
  }

  index_t width() const noexcept { return rows_.extents()[1]; }
  index_t size() const noexcept { return rows_.extents()[0]; }
  bool contains(const std::string& caption) const { return index_.count(caption) > 0; }

  /// The vectors of B captions -> (B, E); throws samor::error for a caption not in the table.
  Tensor<float, dynamic_shape<2>> lookup(const std::vector<std::string>& captions) const {
    const index_t E = width();
    Tensor<float, dynamic_shape<2>> out({static_cast<index_t>(captions.size()), E});
    for (std::size_t b = 0; b < captions.size(); ++b) {
      const auto it = index_.find(captions[b]);
      if (it == index_.end())
        throw error("samor::model::TextEmbeddingTable: no precomputed embedding for the caption '" + captions[b] + "'");
      std::copy_n(rows_.data() + it->second * E, E, out.data() + static_cast<index_t>(b) * E);
    }
    return out;
  }

 private:
  Tensor<float, dynamic_shape<2>> rows_;  // (N, E)
  std::map<std::string, index_t> index_;
};

}  // namespace samor::model
