// SPDX-License-Identifier: MIT
#pragma once
// A "model soup" of tokenizers: the element-wise mean of the parameters of several tokenizers
// of one architecture and one normalization, typically fine-tuned from one model with other
// seeds or data (Wortsman et al., "Model soups", 2022). Models that start from one set of
// weights and train a while stay in one basin of the loss, and the mean of their weights
// generalizes better than any one of them (docs/QUALITY.md, "A soup of fine-tunes"). The
// codebooks and their running statistics (buffers) are not averaged: a dead code re-seeded in
// one model has no counterpart in another, and the mean of two unrelated codes is neither.
// They are taken from one of the models, by default the first.

#include <cstddef>
#include <filesystem>
#include <string>
#include <vector>

#include <samor/core/error.hpp>
#include <samor/nn/parameters.hpp>
#include <samor/training/tokenizer_trainer.hpp>

namespace samor::model {

/// The tokenizer whose every parameter is the mean of those of `paths` (training checkpoints or
/// exported tokenizers), summed in double; its buffers (the RVQ codebooks and their EMA
/// statistics) are those of paths[buffers_from], its configuration the first model's (the
/// fields training alone reads, losses and schedule, may differ between the models). Throws
/// samor::error, naming the files, unless there are at least two models, all of one
/// architecture (architecture_differences), window and normalization, and buffers_from indexes
/// one of them; io_error where a file does not load.
template <class T = float>
LoadedTokenizer<T> average_tokenizers(const std::vector<std::filesystem::path>& paths, std::size_t buffers_from = 0) {
  const std::string who = "samor::model::average_tokenizers: ";
  if (paths.size() < 2) throw error(who + "needs two or more models, given " + std::to_string(paths.size()));
  if (buffers_from >= paths.size())
    throw error(who + "the codebooks are to come from model " + std::to_string(buffers_from) + " of " +
                std::to_string(paths.size()) + " (counted from 0)");
  std::vector<LoadedTokenizer<T>> models;
  models.reserve(paths.size());
  for (const auto& p : paths) models.push_back(load_tokenizer<T>(p));
  const TokenizerConfig& first = models[0].model->config();
  for (std::size_t i = 1; i < models.size(); ++i) {
    const TokenizerConfig& cfg = models[i].model->config();
    std::string diff = architecture_differences(cfg, first);
    if (cfg.window != first.window) diff += std::string(diff.empty() ? "" : ", ") + "window " + std::to_string(cfg.window) +
                                            " against " + std::to_string(first.window);
    if (!diff.empty())
      throw error(who + paths[i].string() + " has another architecture than " + paths[0].string() + " (" + diff +
                  "): only models of one architecture and window average");
    if (!(models[i].stats == models[0].stats))
      throw error(who + paths[i].string() + " normalizes its features otherwise than " + paths[0].string() +
                  ": only models fine-tuned from one model (--init-from keeps its normalization) average");
  }
  // The sums in double, then the mean into the first model's parameters.
  std::vector<std::vector<nn::ParamRef<T>>> params;
  for (auto& m : models) params.push_back(nn::parameters<T>(*m.model));
  for (std::size_t p = 0; p < params[0].size(); ++p) {
    const index_t n = params[0][p].size;
    std::vector<double> sum(static_cast<std::size_t>(n), 0.0);
    for (const auto& list : params)
      for (index_t e = 0; e < n; ++e) sum[static_cast<std::size_t>(e)] += static_cast<double>(list[p].value[e]);
    const double count = static_cast<double>(params.size());
    for (index_t e = 0; e < n; ++e) params[0][p].value[e] = static_cast<T>(sum[static_cast<std::size_t>(e)] / count);
  }
  if (buffers_from != 0) {
    const auto dst = nn::buffers<T>(*models[0].model), src = nn::buffers<T>(*models[buffers_from].model);
    for (std::size_t b = 0; b < dst.size(); ++b)
      for (index_t e = 0; e < dst[b].size; ++e) dst[b].value[e] = src[b].value[e];
  }
  return std::move(models[0]);
}

}  // namespace samor::model
