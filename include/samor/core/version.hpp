// SPDX-License-Identifier: MIT
#pragma once

/// Library version, bumped with every release.
#define SAMOR_VERSION_MAJOR 0
#define SAMOR_VERSION_MINOR 1
#define SAMOR_VERSION_PATCH 0

namespace samor {

/// "MAJOR.MINOR.PATCH" of the headers in use.
inline constexpr const char* version_string() noexcept { return "0.1.0"; }

}  // namespace samor
