// SPDX-License-Identifier: MIT
// The JSON form every configuration shares (io/config_json.hpp): the three configurations round
// trip, the shipped models' stored text reads back to the same fields and values in the same order,
// types are strict and absent fields keep their defaults.
#include <filesystem>
#include <string>

#include "catch.hpp"

#include <nlohmann/json.hpp>
#include <samor/eval/motion_text_evaluator.hpp>
#include <samor/generator/generator_config.hpp>
#include <samor/io/config_json.hpp>
#include <samor/io/safetensors.hpp>
#include <samor/tokenizer/tokenizer_config.hpp>

using namespace samor;

TEST_CASE("config json: every named configuration round trips to the same text", "[io][config]") {
  for (const char* n : {"tiny", "small", "reference"}) {
    const auto text = model::to_json(model::TokenizerConfig::named(n));
    CHECK(model::to_json(model::config_from_json(text)) == text);
  }
  for (const char* n : {"tiny", "small"}) {
    const auto g = model::to_json(model::GeneratorConfig::named(n));
    CHECK(model::to_json(model::generator_config_from_json(g)) == g);
    const auto e = eval::to_json(eval::EvaluatorConfig::named(n));
    CHECK(eval::to_json(eval::evaluator_config_from_json(e)) == e);
  }
  // Every field is written, once, after the format and version.
  const auto j = nlohmann::ordered_json::parse(model::to_json(model::TokenizerConfig::named("small")));
  CHECK(j.begin().key() == "format");
  CHECK(j.size() == 2 + 36);
  CHECK(nlohmann::json::parse(model::to_json(model::GeneratorConfig::named("small"))).size() == 2 + 28);
  CHECK(nlohmann::json::parse(eval::to_json(eval::EvaluatorConfig::named("small"))).size() == 2 + 14);
}

TEST_CASE("config json: the shipped models' stored configurations read back field for field", "[io][config]") {
  const std::filesystem::path dir = std::filesystem::path(SAMOR_TESTS_DIR) / ".." / "models" / "samor-small";
  int read = 0;
  for (const auto& [file, key] : {std::pair{"tokenizer.safetensors", "tokenizer.config"}, std::pair{"generator.safetensors", "generator.config"},
                                  std::pair{"evaluator.safetensors", "evaluator.config"}}) {
    if (!std::filesystem::exists(dir / file)) continue;
    const auto f = io::SafetensorsFile::open(dir / file);
    const auto it = f.metadata().find(key);
    REQUIRE(it != f.metadata().end());
    INFO(file);
    const std::string& stored = it->second;
    const std::string again = std::string(key) == "tokenizer.config"   ? model::to_json(model::config_from_json(stored))
                              : std::string(key) == "generator.config" ? model::to_json(model::generator_config_from_json(stored))
                                                                       : eval::to_json(eval::evaluator_config_from_json(stored));
    // Every stored field comes back with its value, in its order; fields added since the model
    // was written (joint_groups in the tokenizer's) take their defaults between them.
    const auto a = nlohmann::ordered_json::parse(stored), b = nlohmann::ordered_json::parse(again);
    auto next = b.begin();
    for (auto it = a.begin(); it != a.end(); ++it) {
      while (next != b.end() && next.key() != it.key()) ++next;
      REQUIRE(next != b.end());
      CHECK(next.value() == it.value());
    }
    CHECK(b.size() >= a.size());
    ++read;
  }
  if (read == 0) WARN("no shipped models in " << dir.string());
}

TEST_CASE("config json: types are strict, absent fields keep their defaults", "[io][config]") {
  auto with = [](const std::string& field, const std::string& value) {
    return std::string(R"({"format":"samor.tokenizer_config","version":1,")") + field + "\":" + value + "}";
  };
  CHECK(model::config_from_json(with("d_model", "96")).d_model == 96);
  CHECK_THROWS_WITH(model::config_from_json(with("d_model", "4.5")), Catch::Contains("field 'd_model' must be an integer"));
  CHECK_THROWS_WITH(model::config_from_json(with("d_model", "1e300")), Catch::Contains("'d_model'"));
  CHECK_THROWS_WITH(model::config_from_json(with("d_model", "-3000000000000000000000")), Catch::Contains("'d_model'"));
  CHECK_THROWS_WITH(model::config_from_json(with("use_names", "1")), Catch::Contains("must be true or false"));
  CHECK_THROWS_WITH(model::config_from_json(with("name", "3")), Catch::Contains("must be a string"));
  CHECK_THROWS_WITH(model::config_from_json(with("lr", "\"fast\"")), Catch::Contains("must be a number"));
  CHECK_THROWS_AS(model::config_from_json("{"), parse_error);
  CHECK_THROWS_WITH(model::config_from_json(R"({"format":"samor.generator_config"})"), Catch::Contains("not a samor.tokenizer_config"));
  CHECK_THROWS_WITH(eval::evaluator_config_from_json(R"({"format":7})"), Catch::Contains("not a samor.evaluator_config"));
  // Absent: the caller's defaults (a tokenizer stored before the trajectory term reads 0).
  const auto old = model::config_from_json(R"({"format":"samor.tokenizer_config","name":"small"})");
  CHECK(old.trajectory_weight == 0);
  CHECK(old.d_model == model::TokenizerConfig{}.d_model);
  // The differences a refused resume names.
  auto a = model::TokenizerConfig::named("small"), b = a;
  b.lr = 5e-4;
  CHECK(io::config_differences(model::to_json(a), model::to_json(b)) == "lr 0.001, not 0.0005");
  CHECK(io::config_differences(model::to_json(a), model::to_json(a)).empty());
}
