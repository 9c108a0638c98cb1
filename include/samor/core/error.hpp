// SPDX-License-Identifier: MIT
#pragma once
// The exception hierarchy and the internal assertion macro.

#include <stdexcept>
#include <string>

namespace samor {

/// Base of every exception samor throws for something a caller can get wrong.
class error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Dynamic shape mismatch, out-of-range axis or index. The message names the shapes.
class shape_error : public error {
 public:
  using error::error;
};

/// Malformed input text (BVH, JSON ...). The message names file and line.
class parse_error : public error {
 public:
  using error::error;
};

/// A file that cannot be read or written, or whose contents do not match what was asked.
class io_error : public error {
 public:
  using error::error;
};

/// Thrown by SAMOR_ASSERT when SAMOR_ASSERT_THROWS is defined (the tests do).
class assertion_error : public error {
 public:
  using error::error;
};

}  // namespace samor

// SAMOR_ASSERT checks internal invariants. Off under NDEBUG unless SAMOR_ASSERT_THROWS
// is defined; a user may define SAMOR_ASSERT before including samor to route it elsewhere.
#ifndef SAMOR_ASSERT
#if defined(SAMOR_ASSERT_THROWS)
#define SAMOR_ASSERT(cond)                                                              \
  do {                                                                                  \
    if (!(cond))                                                                        \
      throw ::samor::assertion_error(std::string(__FILE__ ":") + std::to_string(__LINE__) + \
                                     ": assertion failed: " #cond);                     \
  } while (0)
#elif defined(NDEBUG)
#define SAMOR_ASSERT(cond) ((void)0)
#else
#include <cassert>
#define SAMOR_ASSERT(cond) assert(cond)
#endif
#endif
