// SPDX-License-Identifier: MIT
// write_file_atomically: the one way samor writes a file, and the checks around it.
//
// The bytes go to a new temporary `<path>.tmp-<pid>-<random>` in the same directory, created
// with O_CREAT | O_EXCL | O_NOFOLLOW (a planted file or symbolic link of that name is never
// followed or reused), written, fsynced, renamed over path, and the directory fsynced. On any
// failure the temporary is removed, path is left as it was, and io_error says
// "<path>: cannot <step> <tmp>: <OS reason>".
//
// Only nothing or a regular file the caller may write is replaced: a symbolic link, a
// directory, a FIFO, a device node, a socket or a read-only file at path is refused before
// anything is written (check_destination, callable up front by a program with several
// outputs). remove_stale_temporaries cleans the temporaries a killed process left behind.
#pragma once

#include <cerrno>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <random>
#include <span>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#if defined(__unix__) || defined(__APPLE__)
#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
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

/// The text of an OS error number (strerror's, but thread-safe).
inline std::string os_reason(int err) { return std::generic_category().message(err); }

// "<path>.tmp-<pid>-<16 hex digits>": unpredictable, so nobody can plant it in advance.
inline std::filesystem::path temporary_name(const std::filesystem::path& path) {
  static thread_local std::mt19937_64 gen{std::random_device{}() ^ (static_cast<std::uint64_t>(current_process_id()) << 32)};
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(gen()));
  std::filesystem::path tmp = path;
  tmp += ".tmp-" + std::to_string(current_process_id()) + "-" + hex;
  return tmp;
}

// The pid in a temporary's name `<anything>.tmp-<pid>-<16 hex digits>`, or -1.
inline long temporary_owner(const std::string& name) {
  const auto at = name.rfind(".tmp-");
  if (at == std::string::npos) return -1;
  const std::string rest = name.substr(at + 5);
  const auto dash = rest.find('-');
  if (dash == std::string::npos || dash == 0 || rest.size() - dash - 1 != 16) return -1;
  for (std::size_t i = 0; i < rest.size(); ++i) {
    const char ch = rest[i];
    const bool digit = ch >= '0' && ch <= '9', hexd = digit || (ch >= 'a' && ch <= 'f');
    if (i < dash ? !digit : (i > dash && !hexd)) return -1;
  }
  return std::stol(rest.substr(0, dash));
}
}  // namespace detail

/// Throws io_error unless `path` may be written by write_file_atomically: its directory
/// exists and nothing stands at path, or a regular file the caller may write does. A
/// symbolic link (even to a regular file), a directory, a FIFO, a device node, a socket or a
/// read-only file is refused, so that `--out /dev/null` or a planted link never turns into
/// a regular file and the file behind it is never written.
inline void check_destination(const std::filesystem::path& path) {
#if defined(SAMOR_ATOMIC_FILE_POSIX)
  struct stat st {};
  if (::lstat(path.c_str(), &st) != 0) {
    const int err = errno;
    if (err != ENOENT) throw io_error(path.string() + ": cannot inspect the destination: " + detail::os_reason(err));
    const std::filesystem::path dir = path.has_parent_path() ? path.parent_path() : std::filesystem::path(".");
    struct stat ds {};
    if (::stat(dir.c_str(), &ds) != 0)
      throw io_error(path.string() + ": cannot create it in " + dir.string() + ": " + detail::os_reason(errno));
    if (!S_ISDIR(ds.st_mode)) throw io_error(path.string() + ": cannot create it: " + dir.string() + " is not a directory");
    return;
  }
  const char* what = nullptr;
  if (S_ISLNK(st.st_mode)) what = "a symbolic link (name the file itself)";
  else if (S_ISDIR(st.st_mode)) what = "a directory";
  else if (S_ISFIFO(st.st_mode)) what = "a FIFO";
  else if (S_ISCHR(st.st_mode) || S_ISBLK(st.st_mode)) what = "a device node";
  else if (S_ISSOCK(st.st_mode)) what = "a socket";
  else if (!S_ISREG(st.st_mode)) what = "not a regular file";
  // Root passes access(W_OK) for any file: the mode bits say read-only for everyone.
  else if ((st.st_mode & 0222) == 0 || ::access(path.c_str(), W_OK) != 0) what = "a read-only file";
  if (what) throw io_error(path.string() + ": refusing to replace it: it is " + what);
#else
  std::error_code ec;
  const auto s = std::filesystem::symlink_status(path, ec);
  if (ec || s.type() == std::filesystem::file_type::not_found) return;
  if (s.type() != std::filesystem::file_type::regular)
    throw io_error(path.string() + ": refusing to replace it: it is not a regular file");
#endif
}

/// Removes the temporaries (`*.tmp-<pid>-<random>`, regular files) in `dir` whose process
/// is gone: what a run killed mid-write left behind. Returns the paths it removed.
inline std::vector<std::filesystem::path> remove_stale_temporaries(const std::filesystem::path& dir) {
  std::vector<std::filesystem::path> removed;
  std::error_code ec;
  for (std::filesystem::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const long pid = detail::temporary_owner(it->path().filename().string());
    if (pid < 0 || !it->is_regular_file(ec) || it->is_symlink(ec)) continue;
#if defined(SAMOR_ATOMIC_FILE_POSIX)
    if (pid == detail::current_process_id() || ::kill(static_cast<pid_t>(pid), 0) == 0 || errno != ESRCH) continue;
#else
    if (pid == detail::current_process_id()) continue;
#endif
    std::error_code rm;
    if (std::filesystem::remove(it->path(), rm)) removed.push_back(it->path());
  }
  return removed;
}

/// Writes the concatenation of `parts` to path atomically (see the header comment).
inline void write_file_atomically(const std::filesystem::path& path, std::span<const std::span<const std::byte>> parts) {
  check_destination(path);
#if defined(SAMOR_ATOMIC_FILE_POSIX)
  std::filesystem::path tmp;
  int fd = -1;
  for (int attempt = 0; attempt < 16 && fd < 0; ++attempt) {
    tmp = detail::temporary_name(path);
    fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0666);
    if (fd < 0 && errno != EEXIST) break;
  }
  if (fd < 0) throw io_error(path.string() + ": cannot create " + tmp.string() + ": " + detail::os_reason(errno));
  auto fail = [&](const char* what, int err) {
    if (fd >= 0) ::close(fd);
    ::unlink(tmp.c_str());
    throw io_error(path.string() + ": " + what + " " + tmp.string() + ": " + detail::os_reason(err));
  };
  // A file replaced keeps its permissions.
  struct stat old {};
  if (::stat(path.c_str(), &old) == 0 && ::fchmod(fd, old.st_mode & 07777) != 0) fail("cannot set the mode of", errno);
  for (const auto& p : parts) {
    const std::byte* at = p.data();
    std::size_t left = p.size();
    while (left > 0) {
      const ::ssize_t n = ::write(fd, at, left);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) fail("cannot write", n < 0 ? errno : EIO);
      at += n;
      left -= static_cast<std::size_t>(n);
    }
  }
  if (::fsync(fd) != 0) fail("cannot sync", errno);
  const int closed = ::close(fd);
  fd = -1;
  if (closed != 0) fail("cannot close", errno);
  if (::rename(tmp.c_str(), path.c_str()) != 0) fail("cannot rename", errno);
  // Make the rename itself durable; best effort (some file systems refuse fsync on directories).
  const std::filesystem::path dir = path.has_parent_path() ? path.parent_path() : ".";
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    (void)::fsync(dfd);
    ::close(dfd);
  }
#else
  std::filesystem::path tmp = detail::temporary_name(path);
  auto fail = [&](const char* what, int err) {
    std::remove(tmp.string().c_str());
    throw io_error(path.string() + ": " + what + " " + tmp.string() + ": " + detail::os_reason(err));
  };
  std::FILE* f = std::fopen(tmp.string().c_str(), "wbx");
  if (!f) throw io_error(path.string() + ": cannot create " + tmp.string() + ": " + detail::os_reason(errno));
  for (const auto& p : parts)
    if (!p.empty() && std::fwrite(p.data(), 1, p.size(), f) != p.size()) {
      std::fclose(f);
      fail("cannot write", errno);
    }
  if (std::fclose(f) != 0) fail("cannot close", errno);
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) fail("cannot rename", ec.value());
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

/// Throws io_error when `out` is the same file as one of `inputs` (the same inode, through
/// any path or link): writing it would destroy an input before or while it is read.
inline void check_not_an_input(const std::filesystem::path& out, const std::vector<std::filesystem::path>& inputs,
                               const std::string& what = "the output") {
  std::error_code ec;
  if (!std::filesystem::exists(out, ec)) return;
  for (const auto& in : inputs) {
    if (in.empty()) continue;
    std::error_code e2;
    if (std::filesystem::equivalent(out, in, e2))
      throw io_error(out.string() + ": " + what + " is the input " + in.string() + "; refusing to overwrite it");
  }
}

}  // namespace samor::io
