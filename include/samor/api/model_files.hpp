// SPDX-License-Identifier: MIT
#pragma once
// Where a model is: a checkpoint file, a training run directory (its checkpoint.safetensors),
// or a model folder (tokenizer.safetensors and generator.safetensors, as models/samor-small);
// and the folder of the model that ships with samor.

#include <cstdlib>
#include <filesystem>
#include <string>
#include <system_error>

#include <samor/core/error.hpp>

namespace samor {

/// The model file `path` names: the file itself, or in a directory its training checkpoint
/// (a run directory) or else its shipped form `shipped_name`.
inline std::filesystem::path model_file_of(const std::filesystem::path& path, const char* shipped_name = "tokenizer.safetensors") {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(path, ec)) return path;
  if (fs::exists(path / "checkpoint.safetensors", ec) || !fs::exists(path / shipped_name, ec)) return path / "checkpoint.safetensors";
  return path / shipped_name;
}

/// The folder of the shipped model: $SAMOR_MODEL_DIR, else SAMOR_SHIPPED_MODEL_DIR when the
/// program was built with it (the samor tool and tests are: models/samor-small of the source
/// tree), else empty.
inline std::filesystem::path shipped_model_dir() {
  if (const char* e = std::getenv("SAMOR_MODEL_DIR"); e && *e) return e;
#ifdef SAMOR_SHIPPED_MODEL_DIR
  return SAMOR_SHIPPED_MODEL_DIR;
#else
  return {};
#endif
}

/// The shipped model's `shipped_name` file; throws when there is none.
inline std::filesystem::path shipped_model_file(const char* shipped_name = "tokenizer.safetensors") {
  const auto dir = shipped_model_dir();
  const auto p = dir / shipped_name;
  std::error_code ec;
  if (dir.empty() || !std::filesystem::is_regular_file(p, ec))
    throw io_error("samor: no shipped model at '" + p.string() + "' (set SAMOR_MODEL_DIR to a folder holding " + shipped_name +
                   ", or name a model)");
  return p;
}

}  // namespace samor
