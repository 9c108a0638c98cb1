// SPDX-License-Identifier: MIT
#pragma once
// The JSON form of a configuration struct, written once for every model's configuration
// (tokenizer, generator, evaluator): a struct names its fields in one function,
// for_each_config_field(config, visit), found by argument-dependent lookup; these templates write
// and read it as {"format": ..., "version": 1, field: value, ...}. Reading is strict about types
// (an integer field refuses 4.5 and 1e300) and lenient about absence (a missing field keeps the
// value the caller set: how older files read).
//
//   template <class C, class F> requires std::same_as<std::remove_const_t<C>, MyConfig>
//   void for_each_config_field(C& c, F&& visit) { visit("width", c.width); visit("lr", c.lr); }
//   std::string text = samor::io::config_to_json(cfg, "my.config");
//   MyConfig back;  samor::io::read_config_json(back, text, "my.config", "my_config_from_json");

#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>

#include <nlohmann/json.hpp>

#include <samor/core/error.hpp>

namespace samor::io {

namespace detail {

/// True when j is an object whose "format" is the string `format` (a number there is no format).
inline bool has_format(const nlohmann::json& j, const char* format) {
  if (!j.is_object()) return false;
  const auto f = j.find("format");
  return f != j.end() && f->is_string() && f->get<std::string>() == format;
}

/// Reads field `key` of j into out when present; throws parse_error "who: field 'key' ..."
/// unless its JSON type is out's (an integer within range for integers: no silent truncation
/// of 4.5 or overflow of 1e300).
template <class T>
void read_config_field(const nlohmann::json& j, const char* key, T& out, const char* who) {
  const auto it = j.find(key);
  if (it == j.end()) return;
  auto fail = [&](const char* want) {
    throw parse_error(std::string(who) + ": field '" + key + "' must be " + want + ", found " + it->dump());
  };
  if constexpr (std::is_same_v<T, bool>) {
    if (!it->is_boolean()) fail("true or false");
    out = it->get<bool>();
  } else if constexpr (std::is_same_v<T, std::string>) {
    if (!it->is_string()) fail("a string");
    out = it->get<std::string>();
  } else if constexpr (std::is_integral_v<T>) {
    if (it->is_number_unsigned()) {
      const auto v = it->get<std::uint64_t>();
      if (v > static_cast<std::uint64_t>(std::numeric_limits<T>::max())) fail("an integer in range");
      out = static_cast<T>(v);
    } else if (it->is_number_integer()) {
      const auto v = it->get<std::int64_t>();
      if (v < static_cast<std::int64_t>(std::numeric_limits<T>::min()) ||
          (v > 0 && static_cast<std::uint64_t>(v) > static_cast<std::uint64_t>(std::numeric_limits<T>::max())))
        fail("an integer in range");
      out = static_cast<T>(v);
    } else {
      fail("an integer");
    }
  } else {
    static_assert(std::is_floating_point_v<T>, "samor::io::detail::read_config_field: unsupported field type");
    if (!it->is_number()) fail("a number");
    out = it->get<T>();
  }
}

}  // namespace detail

/// The configuration as a JSON object string: "format", "version" 1, then every field in the
/// order for_each_config_field visits them.
template <class Config>
std::string config_to_json(const Config& c, const char* format) {
  nlohmann::ordered_json j;
  j["format"] = format;
  j["version"] = 1;
  for_each_config_field(c, [&](const char* key, const auto& value) { j[key] = value; });
  return j.dump();
}

/// Reads config_to_json's string into c: fields present overwrite c's, absent ones keep them.
/// Throws samor::parse_error prefixed by `who` for text that is not JSON, an object of another
/// format, or a field of the wrong type.
template <class Config>
void read_config_json(Config& c, const std::string& text, const char* format, const char* who) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw parse_error(std::string(who) + ": not JSON: " + e.what());
  }
  if (!detail::has_format(j, format)) throw parse_error(std::string(who) + ": not a " + format + " object");
  for_each_config_field(c, [&](const char* key, auto& value) { detail::read_config_field(j, key, value, who); });
}

/// The fields in which two configurations' JSON objects differ, as "field stored X, not Y" joined
/// by "; " (empty when none): what a refused resume names.
inline std::string config_differences(const std::string& stored, const std::string& given) {
  const auto a = nlohmann::json::parse(stored), b = nlohmann::json::parse(given);
  std::string out;
  for (auto it = a.begin(); it != a.end(); ++it) {
    const auto other = b.find(it.key());
    if (other != b.end() && *other == it.value()) continue;
    if (!out.empty()) out += "; ";
    out += it.key() + " " + it.value().dump() + ", not " + (other == b.end() ? std::string("absent") : other->dump());
  }
  return out;
}

}  // namespace samor::io
