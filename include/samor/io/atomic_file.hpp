// SPDX-License-Identifier: MIT
// write_file_atomically: the one way samor writes a file. The bytes go to
// `<path>.tmp-<pid>` in the same directory, are flushed and fsynced, then renamed over
// path (and the directory synced, best effort). On any failure the temporary is removed,
// path is left as it was, and io_error says "<path>: cannot <step> <tmp>: <OS reason>".
#pragma once

#include <cerrno>
#include <cstddef>
#include <cstdio>
#include <filesystem>
#include <span>
#include <string_view>
#include <string>
#include <system_error>

#if defined(__unix__) || defined(__APPLE__)
#include <fcntl.h>
#include <unistd.h>
#define SAMOR_ATOMIC_FILE_POSIX 1
#elif defined(_WIN32)
#include <process.h>
#endif

#include <samor/core/error.hpp>

namespace samor::io {

namespace detail {
inline long current_process_id() noexcept {
#if defined(SAMOR_ATOMIC_FILE_POSIX)
  return static_cast<long>(::getpid());
#elif defined(_WIN32)
  return static_cast<long>(::_getpid());
#else
  return 0;
#endif
}
}  // namespace detail

/// Writes the concatenation of `parts` to path atomically (see the header comment).
inline void write_file_atomically(const std::filesystem::path& path, std::span<const std::span<const std::byte>> parts) {
  std::filesystem::path tmp = path;
  tmp += ".tmp-" + std::to_string(detail::current_process_id());
  auto fail = [&](const char* what, int err) {
    std::remove(tmp.string().c_str());
    throw io_error(path.string() + ": " + what + " " + tmp.string() + ": " + std::generic_category().message(err));
  };
  std::FILE* f = std::fopen(tmp.string().c_str(), "wb");
  if (!f)
    throw io_error(path.string() + ": cannot create " + tmp.string() + ": " + std::generic_category().message(errno));
  auto close_and_fail = [&](const char* what) {
    const int err = errno;
    std::fclose(f);
    fail(what, err);
  };
  for (const auto& p : parts)
    if (!p.empty() && std::fwrite(p.data(), 1, p.size(), f) != p.size()) close_and_fail("cannot write");
  if (std::fflush(f) != 0) close_and_fail("cannot write");
#if defined(SAMOR_ATOMIC_FILE_POSIX)
  if (::fsync(::fileno(f)) != 0) close_and_fail("cannot sync");
#endif
  if (std::fclose(f) != 0) fail("cannot close", errno);
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) {
    std::remove(tmp.string().c_str());
    throw io_error(path.string() + ": cannot rename " + tmp.string() + " over it: " + ec.message());
  }
#if defined(SAMOR_ATOMIC_FILE_POSIX)
  // Make the rename itself durable; best effort (some file systems refuse fsync on directories).
  const std::filesystem::path dir = path.has_parent_path() ? path.parent_path() : ".";
  const int dfd = ::open(dir.string().c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    (void)::fsync(dfd);
    ::close(dfd);
  }
#endif
}

/// The same for one contiguous buffer.
inline void write_file_atomically(const std::filesystem::path& path, std::span<const std::byte> bytes) {
  const std::span<const std::byte> one[] = {bytes};
  write_file_atomically(path, std::span<const std::span<const std::byte>>(one));
}

/// The same for text.
inline void write_file_atomically(const std::filesystem::path& path, std::string_view text) {
  write_file_atomically(path, std::as_bytes(std::span<const char>(text.data(), text.size())));
}

}  // namespace samor::io
