// SPDX-License-Identifier: MIT
#pragma once
// safetensors checkpoints (https://github.com/huggingface/safetensors): SafetensorsWriter
// collects named tensors and metadata and writes a file atomically; SafetensorsFile reads a
// whole file, validates all of it up front and copies tensors out by name.
//
// Layout: an 8-byte little-endian u64 N; N bytes of UTF-8 JSON mapping each tensor name to
// {"dtype", "shape", "data_offsets": [begin, end)} (offsets relative to the data section),
// plus an optional "__metadata__" string->string object; then the data section, the tensors'
// raw little-endian row-major bytes, which the ranges must tile exactly.

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <span>
#include <string>
#include <string_view>
#include <system_error>
#include <type_traits>
#include <utility>
#include <vector>


#include <nlohmann/json.hpp>

#include <samor/core/error.hpp>
#include <samor/core/shape.hpp>
#include <samor/core/tensor.hpp>
#include <samor/io/atomic_file.hpp>

namespace samor::io {

/// Element types of the safetensors format (the subset samor knows by name).
enum class dtype { f32, f64, f16, bf16, i64, i32, i16, i8, u8, boolean };

/// The format's name of a dtype: "F32", "BF16", "BOOL" ...
constexpr std::string_view dtype_name(dtype t) noexcept {
  switch (t) {
    case dtype::f32: return "F32";
    case dtype::f64: return "F64";
    case dtype::f16: return "F16";
    case dtype::bf16: return "BF16";
    case dtype::i64: return "I64";
    case dtype::i32: return "I32";
    case dtype::i16: return "I16";
    case dtype::i8: return "I8";
    case dtype::u8: return "U8";
    case dtype::boolean: return "BOOL";
  }
  return "?";
}

/// Bytes per element of a dtype.
constexpr std::size_t dtype_size(dtype t) noexcept {
  switch (t) {
    case dtype::f64:
    case dtype::i64: return 8;
    case dtype::f32:
    case dtype::i32: return 4;
    case dtype::f16:
    case dtype::bf16:
    case dtype::i16: return 2;
    case dtype::i8:
    case dtype::u8:
    case dtype::boolean: return 1;
  }
  return 0;
}

/// The dtype named `name` ("F32" ...), or nothing for a name samor does not know.
constexpr std::optional<dtype> dtype_from_name(std::string_view name) noexcept {
  for (dtype t : {dtype::f32, dtype::f64, dtype::f16, dtype::bf16, dtype::i64, dtype::i32,
                  dtype::i16, dtype::i8, dtype::u8, dtype::boolean})
    if (dtype_name(t) == name) return t;
  return std::nullopt;
}

/// The dtype that stores C++ element type T: float, double, bool, and the signed 8/16/32/64-bit
/// and unsigned 8-bit integers (so samor::index_t is I64).
template <class T>
constexpr dtype dtype_of() noexcept {
  using U = std::remove_cv_t<T>;
  if constexpr (std::is_same_v<U, bool>) {
    return dtype::boolean;
  } else if constexpr (std::is_same_v<U, float>) {
    static_assert(sizeof(float) == 4 && std::numeric_limits<float>::is_iec559);
    return dtype::f32;
  } else if constexpr (std::is_same_v<U, double>) {
    static_assert(sizeof(double) == 8 && std::numeric_limits<double>::is_iec559);
    return dtype::f64;
  } else if constexpr (std::is_integral_v<U> && std::is_signed_v<U> && sizeof(U) == 8) {
    return dtype::i64;
  } else if constexpr (std::is_integral_v<U> && std::is_signed_v<U> && sizeof(U) == 4) {
    return dtype::i32;
  } else if constexpr (std::is_integral_v<U> && std::is_signed_v<U> && sizeof(U) == 2) {
    return dtype::i16;
  } else if constexpr (std::is_integral_v<U> && std::is_signed_v<U> && sizeof(U) == 1) {
    return dtype::i8;
  } else if constexpr (std::is_integral_v<U> && std::is_unsigned_v<U> && sizeof(U) == 1) {
    return dtype::u8;
  } else {
    static_assert(sizeof(U) == 0,
                  "samor::io::dtype_of: no safetensors dtype for this element type (use float, "
                  "double, bool, int8/16/32/64 or uint8)");
    return dtype::u8;
  }
}

/// Where a tensor lies in a file and what it holds.
struct TensorInfo {
  io::dtype dtype;
  std::vector<index_t> shape;
  std::uint64_t begin = 0;  ///< first byte, relative to the data section
  std::uint64_t end = 0;    ///< one past the last byte
  /// Number of elements (product of shape).
  index_t size() const noexcept {
    index_t n = 1;
    for (index_t e : shape) n *= e;  // cannot overflow: open() bounds the product
    return n;
  }
};

namespace detail {

/// "(2, 3)" text of a runtime shape, "(3,)" at rank 1 and "()" at rank 0 (like shape_string).
inline std::string shape_text(std::span<const index_t> shape) {
  std::string s = "(";
  for (std::size_t i = 0; i < shape.size(); ++i) {
    if (i) s += ", ";
    s += std::to_string(shape[i]);
  }
  if (shape.size() == 1) s += ",";
  return s + ")";
}

/// Copies n elements of `size` bytes from host order to little-endian (or back: the same
/// operation). A plain memcpy on little-endian hosts.
inline void copy_swap_le(std::byte* dst, const std::byte* src, std::size_t n, std::size_t size) {
  if (n == 0) return;
  if constexpr (std::endian::native == std::endian::little) {
    std::memcpy(dst, src, n * size);
  } else {
    for (std::size_t i = 0; i < n; ++i)
      for (std::size_t b = 0; b < size; ++b) dst[i * size + b] = src[i * size + size - 1 - b];
  }
}

/// Calls f(offset) with the element offset (in elements, via strides) of every element of
/// extents e in row-major order.
template <std::size_t R, class F>
void for_each_offset(const extents_t<R>& e, const extents_t<R>& strides, F&& f) {
  const index_t n = product(e);
  extents_t<R> idx{};
  index_t off = 0;
  for (index_t lin = 0; lin < n; ++lin) {
    f(off);
    for (std::size_t d = R; d-- > 0;) {
      off += strides[d];
      if (++idx[d] < e[d]) break;
      off -= strides[d] * idx[d];
      idx[d] = 0;
    }
  }
}

/// Tensor data as little-endian bytes in row-major order; strided views are gathered.
template <class T, std::size_t R>
std::vector<std::byte> to_le_bytes(const T* data, const extents_t<R>& e, const extents_t<R>& strides,
                                   bool contiguous) {
  const std::size_t n = static_cast<std::size_t>(product(e));
  std::vector<std::byte> out(n * sizeof(T));
  if (n == 0) return out;
  if (contiguous) {
    copy_swap_le(out.data(), reinterpret_cast<const std::byte*>(data), n, sizeof(T));
  } else {
    std::byte* p = out.data();
    for_each_offset(e, strides, [&](index_t off) {
      copy_swap_le(p, reinterpret_cast<const std::byte*>(data + off), 1, sizeof(T));
      p += sizeof(T);
    });
  }
  return out;
}

/// Throws samor::error when s is not valid UTF-8 (the header is JSON text).
inline void require_utf8(const std::string& s, const char* what) {
  try {
    (void)nlohmann::json(s).dump();
  } catch (const nlohmann::json::exception&) {
    throw error(std::string("samor::io::SafetensorsWriter: ") + what + " is not valid UTF-8");
  }
}

/// A 64-bit hash of byte strings fed in order (8-byte words, multiply and xor-shift mixing):
/// detects corruption (flipped, lost or moved bytes), not a forger who recomputes it.
class ContentHasher {
 public:
  void add(std::span<const std::byte> b) {
    std::size_t i = 0;
    for (; i + 8 <= b.size(); i += 8) {
      std::uint64_t w;
      std::memcpy(&w, b.data() + i, 8);
      if constexpr (std::endian::native == std::endian::big) w = byteswap64(w);
      mix(w);
    }
    std::uint64_t tail = 0;
    for (std::size_t k = 0; i + k < b.size(); ++k) tail |= std::uint64_t(std::to_integer<unsigned>(b[i + k])) << (8 * k);
    mix(tail ^ (std::uint64_t(b.size() & 7) << 56));
    mix(b.size());  // lengths delimit the strings
  }
  void add(std::string_view s) { add(std::as_bytes(std::span<const char>(s.data(), s.size()))); }
  std::uint64_t value() const {
    std::uint64_t h = h_;
    h ^= h >> 33;
    h *= 0xff51afd7ed558ccdULL;
    h ^= h >> 33;
    return h;
  }
  std::string hex() const {
    char out[20];
    std::snprintf(out, sizeof out, "%016llx", static_cast<unsigned long long>(value()));
    return std::string("h64:") + out;
  }

 private:
  static std::uint64_t byteswap64(std::uint64_t v) {
    std::uint64_t r = 0;
    for (int k = 0; k < 8; ++k) r |= ((v >> (8 * k)) & 0xff) << (8 * (7 - k));
    return r;
  }
  void mix(std::uint64_t w) {
    h_ = (h_ ^ w) * 0x9e3779b97f4a7c15ULL;
    h_ ^= h_ >> 29;
  }
  std::uint64_t h_ = 0x243f6a8885a308d3ULL;
};

/// One tensor as content_hash_of sees it.
struct HashedTensor {
  const std::string& name;
  dtype type;
  const std::vector<index_t>& shape;
  std::span<const std::byte> bytes;
};

}  // namespace detail

/// The metadata key under which samor's checkpoints record their content hash (see
/// SafetensorsWriter::content_hash).
inline constexpr const char* content_hash_key = "samor.content_hash";

namespace detail {
/// The hash of n tensors (tensor(i) -> HashedTensor, in order) and every metadata entry but the
/// hash's own: what SafetensorsWriter and SafetensorsFile both compute.
template <class TensorAt>
std::string content_hash_of(std::size_t n, TensorAt tensor, const std::map<std::string, std::string>& metadata) {
  ContentHasher h;
  for (std::size_t i = 0; i < n; ++i) {
    const HashedTensor t = tensor(i);
    h.add(t.name);
    h.add(dtype_name(t.type));
    for (auto d : t.shape) h.add(std::to_string(d));
    h.add(t.bytes);
  }
  for (const auto& [k, v] : metadata)
    if (k != content_hash_key) {
      h.add(k);
      h.add(v);
    }
  return h.hex();
}
}  // namespace detail

/// Collects named tensors (copied at add()) and string metadata, then writes one safetensors
/// file. The output bytes depend only on what was added and in which order.
class SafetensorsWriter {
 public:
  /// Adds a tensor or view of any rank under a unique, non-empty name (not "__metadata__").
  /// The elements are copied now; a strided view is written contiguously (row-major).
  template <strided_tensor X>
  void add(std::string name, const X& t) {  // t: any shape
    using T = typename std::remove_cvref_t<X>::value_type;
    const auto e = t.extents();
    add_entry(std::move(name), dtype_of<T>(), std::vector<index_t>(e.begin(), e.end()),
              detail::to_le_bytes<T>(t.data(), e, t.strides(), t.is_contiguous()));
  }

  /// Adds the elements of t (in row-major order) under another shape with the same
  /// element count: for flat buffers (parameter lists) whose rank is only known at run time.
  template <strided_tensor X>
  void add_with_shape(std::string name, const X& t, const std::vector<index_t>& shape) {
    using T = typename std::remove_cvref_t<X>::value_type;
    index_t n = 1;
    for (auto d : shape) {
      if (d < 0) throw error("samor::io::SafetensorsWriter::add_with_shape: negative extent for '" + name + "'");
      n *= d;
    }
    if (n != t.size())
      throw error("samor::io::SafetensorsWriter::add_with_shape: " + std::to_string(t.size()) +
                  " elements cannot take the given shape for '" + name + "'");
    const auto e = t.extents();
    add_entry(std::move(name), dtype_of<T>(), shape, detail::to_le_bytes<T>(t.data(), e, t.strides(), t.is_contiguous()));
  }

  /// Sets a "__metadata__" entry (a later call with the same key replaces the value).
  void set_metadata(std::string key, std::string value) {
    detail::require_utf8(key, "metadata key");
    detail::require_utf8(value, "metadata value");
    metadata_[std::move(key)] = std::move(value);
  }

  /// Number of tensors added.
  std::size_t size() const noexcept { return entries_.size(); }

  /// A hash of everything the file will hold but the content_hash_key entry: every tensor's
  /// name, dtype, shape and bytes in order, and every other metadata entry.
  /// SafetensorsFile::content_hash computes the same from a file.
  std::string content_hash() const {
    return detail::content_hash_of(entries_.size(), [&](std::size_t i) {
      const Entry& e = entries_[i];
      return detail::HashedTensor{e.name, e.type, e.shape, std::span<const std::byte>(e.bytes)};
    }, metadata_);
  }

  /// The JSON header, space-padded to a multiple of 8 bytes: "__metadata__" first (keys
  /// sorted) when there is any, then the tensors in the order they were added.
  std::string header() const {
    nlohmann::ordered_json h = nlohmann::ordered_json::object();
    if (!metadata_.empty()) {
      nlohmann::ordered_json m = nlohmann::ordered_json::object();
      for (const auto& [k, v] : metadata_) m[k] = v;
      h["__metadata__"] = std::move(m);
    }
    std::uint64_t offset = 0;
    for (const auto& e : entries_) {
      nlohmann::ordered_json t = nlohmann::ordered_json::object();
      t["dtype"] = std::string(dtype_name(e.type));
      t["shape"] = e.shape;
      t["data_offsets"] = {offset, offset + e.bytes.size()};
      offset += e.bytes.size();
      h[e.name] = std::move(t);
    }
    std::string text = h.dump();
    text.append((8 - text.size() % 8) % 8, ' ');
    return text;
  }

  /// Writes the file atomically: `<path>.tmp-<pid>` in the same directory, flushed and fsynced,
  /// then renamed over path. On failure the temporary is removed, path is left as it was, and
  /// io_error names path and the OS reason.
  void write(const std::filesystem::path& path) const {
    const std::string head = header();
    std::byte len[8];
    const std::uint64_t n = head.size();
    for (int i = 0; i < 8; ++i) len[i] = static_cast<std::byte>((n >> (8 * i)) & 0xff);

    std::vector<std::span<const std::byte>> pieces = {std::span<const std::byte>(len, sizeof len),
                                                      std::as_bytes(std::span(head))};
    for (const auto& e : entries_) pieces.emplace_back(e.bytes);
    write_file_atomically(path, pieces);
  }

 private:
  void add_entry(std::string name, dtype t, std::vector<index_t> shape, std::vector<std::byte> bytes) {
    if (name.empty()) throw error("samor::io::SafetensorsWriter::add: empty tensor name");
    if (name == "__metadata__")
      throw error("samor::io::SafetensorsWriter::add: '__metadata__' is reserved and cannot name a tensor");
    if (index_.count(name))
      throw error("samor::io::SafetensorsWriter::add: duplicate tensor name '" + name + "'");
    detail::require_utf8(name, "tensor name");
    index_.insert(name);
    entries_.push_back(Entry{std::move(name), t, std::move(shape), std::move(bytes)});
  }

  struct Entry {
    std::string name;
    dtype type;
    std::vector<index_t> shape;
    std::vector<std::byte> bytes;  // little-endian, row-major
  };

  std::vector<Entry> entries_;
  std::set<std::string, std::less<>> index_;
  std::map<std::string, std::string> metadata_;
};

/// A safetensors file read completely into memory and validated up front by open(): after
/// open() succeeds, every tensor can be read; nothing is ever half-loaded.
class SafetensorsFile {
 public:
  /// Header lengths above this are refused as corrupt (the reference implementation's limit).
  static constexpr std::uint64_t max_header_size = 100'000'000;
  /// Files above this are refused before they are read (a model of 4 G float parameters).
  static constexpr std::uint64_t max_file_size = std::uint64_t(16) << 30;

  /// Reads and validates path. Throws io_error "<path>: <what is wrong>[ (tensor '<name>')]".
  static SafetensorsFile open(const std::filesystem::path& path) {
    SafetensorsFile file;
    file.path_ = path.string();
    file.bytes_ = read_all(path);
    file.parse();
    return file;
  }

  /// The same for bytes already in memory; `name` stands for the path in messages.
  static SafetensorsFile from_bytes(std::vector<std::byte> bytes, std::string name) {
    SafetensorsFile file;
    file.path_ = std::move(name);
    file.bytes_ = std::move(bytes);
    file.parse();
    return file;
  }

  /// Tensor names in the order of the header (for files samor writes: the order of add()).
  const std::vector<std::string>& names() const& noexcept { return names_; }
  /// On a temporary (`for (auto& n : SafetensorsFile::open(p).names())`) a copy, not a
  /// reference into a file object that is gone before the loop runs.
  std::vector<std::string> names() && { return std::move(names_); }
  /// True when a tensor of that name exists ("__metadata__" is never a tensor).
  bool has(std::string_view name) const { return index_.find(name) != index_.end(); }
  /// dtype, shape and byte range of a tensor; io_error when there is none of that name.
  const TensorInfo& info(std::string_view name) const { return infos_[find(name)]; }
  /// The "__metadata__" entries (empty when the file has none).
  const std::map<std::string, std::string>& metadata() const noexcept { return metadata_; }
  /// Size of the data section in bytes.
  std::uint64_t data_size() const noexcept { return bytes_.size() - data_start_; }
  /// SafetensorsWriter::content_hash of what this file holds (tensors in header order).
  std::string content_hash() const {
    return detail::content_hash_of(names_.size(), [&](std::size_t i) {
      return detail::HashedTensor{names_[i], infos_[i].dtype, infos_[i].shape, raw(names_[i])};
    }, metadata_);
  }
  /// The raw little-endian bytes of a tensor (for dtypes with no C++ element type: F16, BF16).
  std::span<const std::byte> raw(std::string_view name) const {
    const TensorInfo& i = info(name);
    return {bytes_.data() + data_start_ + i.begin, static_cast<std::size_t>(i.end - i.begin)};
  }

  /// Copies tensor `name` into dst, whose extents must equal the stored shape and whose element
  /// type must be the stored dtype; otherwise io_error, and dst is left unchanged.
  template <class T, class S>
  void read_into(std::string_view name, Tensor<T, S>& dst) const {  // dst: the stored shape
    copy_out(name, dst.data(), dst.extents(), dst.strides());
  }
  /// The same into a (possibly strided) mutable view, e.g. a parameter inside an arena.
  template <class T, class S>
  void read_into(std::string_view name, TensorView<T, S> dst) const {  // dst: the stored shape
    static_assert(!std::is_const_v<T>, "samor::io::SafetensorsFile::read_into: the view is const");
    copy_out(name, dst.data(), dst.extents(), dst.strides());
  }

  /// Tensor `name` as a new tensor; R must be its rank and T its dtype's element type.
  template <class T, std::size_t R>
  DTensor<T, R> read(std::string_view name) const {  // returns: the stored shape
    const std::size_t i = find(name);
    const TensorInfo& inf = infos_[i];
    check_dtype<T>(i);
    if (inf.shape.size() != R)
      throw io_error(path_ + ": shape mismatch: asked for rank " + std::to_string(R) + ", found shape " +
                     detail::shape_text(inf.shape) + " of rank " + std::to_string(inf.shape.size()) +
                     tensor_suffix(names_[i]));
    extents_t<R> e{};
    std::copy(inf.shape.begin(), inf.shape.end(), e.begin());
    DTensor<T, R> out(e);
    copy_out(name, out.data(), out.extents(), out.strides());
    return out;
  }

 private:
  SafetensorsFile() = default;

  static std::string tensor_suffix(const std::string& name) { return " (tensor '" + name + "')"; }

  [[noreturn]] void fail(const std::string& what, const std::string& tensor = {}) const {
    throw io_error(path_ + ": " + what + (tensor.empty() ? std::string() : tensor_suffix(tensor)));
  }

  static std::vector<std::byte> read_all(const std::filesystem::path& path) {
    // Only a regular file of bounded size: /dev/zero or a FIFO would be read without end.
    std::error_code ec;
    const auto st = std::filesystem::status(path, ec);
    if (!ec && std::filesystem::exists(st) && !std::filesystem::is_regular_file(st))
      throw io_error(path.string() + ": not a regular file");
    if (!ec && std::filesystem::is_regular_file(st)) {
      const auto size = std::filesystem::file_size(path, ec);
      if (!ec && size > max_file_size)
        throw io_error(path.string() + ": " + std::to_string(size) + " bytes, more than the limit of " +
                       std::to_string(max_file_size) + " bytes for a safetensors file");
    }
    std::FILE* f = std::fopen(path.string().c_str(), "rb");
    if (!f) throw io_error(path.string() + ": cannot open: " + detail::os_reason(errno));
    std::vector<std::byte> out;
    std::size_t used = 0;
    out.resize(1 << 16);
    for (;;) {
      const std::size_t got = std::fread(out.data() + used, 1, out.size() - used, f);
      used += got;
      if (used < out.size()) {
        if (std::ferror(f)) {
          const int err = errno;
          std::fclose(f);
          throw io_error(path.string() + ": cannot read: " + detail::os_reason(err));
        }
        if (std::feof(f)) break;
      } else {
        if (out.size() > max_file_size) {
          std::fclose(f);
          throw io_error(path.string() + ": more than the limit of " + std::to_string(max_file_size) +
                         " bytes for a safetensors file");
        }
        out.resize(out.size() * 2);
      }
    }
    std::fclose(f);
    out.resize(used);
    return out;
  }

  void parse() {
    const std::uint64_t file_size = bytes_.size();
    if (file_size < 8)
      fail("file is " + std::to_string(file_size) + " bytes, shorter than the 8-byte header length");
    std::uint64_t n = 0;
    for (int i = 0; i < 8; ++i) n |= std::uint64_t(std::to_integer<unsigned>(bytes_[i])) << (8 * i);
    if (n > max_header_size)
      fail("header length " + std::to_string(n) + " is larger than the limit of " +
           std::to_string(max_header_size) + " bytes");
    if (n > file_size - 8)
      fail("header length " + std::to_string(n) + " runs past the end of the file (" +
           std::to_string(file_size) + " bytes)");
    data_start_ = 8 + n;
    const std::uint64_t data_size = file_size - data_start_;
    const char* text = reinterpret_cast<const char*>(bytes_.data() + 8);

    // Parse, keeping the header's order and refusing duplicate keys at any level.
    std::vector<std::set<std::string>> keys;
    std::string duplicate;
    nlohmann::ordered_json::parser_callback_t on_event =
        [&](int, nlohmann::ordered_json::parse_event_t ev, nlohmann::ordered_json& parsed) {
          using E = nlohmann::ordered_json::parse_event_t;
          if (ev == E::object_start) keys.emplace_back();
          if (ev == E::object_end && !keys.empty()) keys.pop_back();
          if (ev == E::key && !keys.empty() && !keys.back().insert(parsed.get<std::string>()).second &&
              duplicate.empty())
            duplicate = parsed.get<std::string>();
          return true;
        };
    nlohmann::ordered_json h;
    try {
      h = nlohmann::ordered_json::parse(text, text + n, on_event);
    } catch (const nlohmann::json::exception& e) {
      fail(std::string("header is not valid JSON: ") + e.what());
    }
    if (!duplicate.empty()) fail("header has the key '" + duplicate + "' twice");
    if (!h.is_object()) fail("header is not a JSON object");

    struct Range {
      std::uint64_t begin, end;
      std::size_t index;
    };
    std::vector<Range> ranges;
    for (const auto& [name, v] : h.items()) {
      if (name == "__metadata__") {
        if (!v.is_object()) fail("'__metadata__' is not an object of strings");
        for (const auto& [k, s] : v.items()) {
          if (!s.is_string()) fail("'__metadata__' entry '" + k + "' is not a string");
          metadata_[k] = s.get<std::string>();
        }
        continue;
      }
      if (!v.is_object()) fail("entry is not an object", name);
      const auto dt = v.find("dtype");
      const auto sh = v.find("shape");
      const auto off = v.find("data_offsets");
      if (dt == v.end()) fail("entry has no 'dtype'", name);
      if (sh == v.end()) fail("entry has no 'shape'", name);
      if (off == v.end()) fail("entry has no 'data_offsets'", name);
      if (!dt->is_string()) fail("'dtype' is not a string", name);
      const auto type = dtype_from_name(dt->get<std::string>());
      if (!type) fail("unknown dtype \"" + dt->get<std::string>() + "\"", name);

      TensorInfo info{*type, {}, 0, 0};
      if (!sh->is_array()) fail("'shape' is not an array", name);
      // count: product of the non-zero extents, bounded so that every product of extents and
      // every byte count below fits (also for empty tensors).
      const std::uint64_t esize = dtype_size(*type);
      const std::uint64_t limit = static_cast<std::uint64_t>(std::numeric_limits<index_t>::max()) / esize;
      std::uint64_t count = 1;
      bool empty = false;
      for (const auto& x : *sh) {
        if (x.is_number_integer() && !x.is_number_unsigned())
          fail("'shape' has a negative extent " + x.dump(), name);
        if (!x.is_number_unsigned()) fail("'shape' has a non-integer extent " + x.dump(), name);
        const std::uint64_t ext = x.get<std::uint64_t>();
        if (ext == 0) {
          empty = true;
        } else if (ext > limit / count) {
          fail("shape " + sh->dump() + " has too many elements", name);
        } else {
          count *= ext;
        }
        info.shape.push_back(static_cast<index_t>(ext));
      }
      const std::uint64_t nbytes = empty ? 0 : count * esize;

      if (!off->is_array() || off->size() != 2 || !(*off)[0].is_number_unsigned() ||
          !(*off)[1].is_number_unsigned())
        fail("'data_offsets' is not [begin, end] with non-negative integers: " + off->dump(), name);
      info.begin = (*off)[0].get<std::uint64_t>();
      info.end = (*off)[1].get<std::uint64_t>();
      if (info.begin > info.end)
        fail("'data_offsets' " + off->dump() + " has begin after end", name);
      if (info.end > data_size)
        fail("'data_offsets' " + off->dump() + " end beyond the data section of " +
                 std::to_string(data_size) + " bytes",
             name);
      if (info.end - info.begin != nbytes)
        fail("size mismatch: 'data_offsets' " + off->dump() + " hold " +
                 std::to_string(info.end - info.begin) + " bytes, shape " + detail::shape_text(info.shape) +
                 " of " + std::string(dtype_name(*type)) + " needs " + std::to_string(nbytes),
             name);
      ranges.push_back({info.begin, info.end, names_.size()});
      index_.emplace(name, names_.size());
      names_.push_back(name);
      infos_.push_back(std::move(info));
    }

    // The ranges must tile [0, data_size) exactly: no overlap, no gap.
    std::sort(ranges.begin(), ranges.end(), [](const Range& a, const Range& b) {
      return a.begin != b.begin ? a.begin < b.begin : a.end < b.end;
    });
    std::uint64_t cursor = 0;
    std::size_t prev = names_.size();
    for (const Range& r : ranges) {
      if (r.begin < cursor)
        fail("data overlaps tensor '" + names_[prev] + "' (bytes [" + std::to_string(r.begin) + ", " +
                 std::to_string(r.end) + ") vs. up to " + std::to_string(cursor) + ")",
             names_[r.index]);
      if (r.begin > cursor)
        fail("gap in the data section: bytes [" + std::to_string(cursor) + ", " + std::to_string(r.begin) +
                 ") belong to no tensor",
             names_[r.index]);
      cursor = r.end;
      prev = r.index;
    }
    if (cursor != data_size)
      fail("gap in the data section: bytes [" + std::to_string(cursor) + ", " + std::to_string(data_size) +
           ") at the end belong to no tensor");
  }

  std::size_t find(std::string_view name) const {
    const auto it = index_.find(name);
    if (it == index_.end()) fail("no tensor named '" + std::string(name) + "'");
    return it->second;
  }

  template <class T>
  void check_dtype(std::size_t i) const {
    constexpr dtype want = dtype_of<T>();
    if (infos_[i].dtype != want)
      fail("dtype mismatch: expected " + std::string(dtype_name(want)) + ", found " +
               std::string(dtype_name(infos_[i].dtype)),
           names_[i]);
  }

  template <class T, std::size_t R>
  void copy_out(std::string_view name, T* dst, const extents_t<R>& e, const extents_t<R>& strides) const {
    const std::size_t i = find(name);
    const TensorInfo& inf = infos_[i];
    check_dtype<T>(i);
    if (!std::equal(inf.shape.begin(), inf.shape.end(), e.begin(), e.end()))
      fail("shape mismatch: expected " + shape_string(e) + ", found " + detail::shape_text(inf.shape), names_[i]);
    const std::byte* src = bytes_.data() + data_start_ + inf.begin;
    const std::size_t n = static_cast<std::size_t>(product(e));
    if (n == 0) return;
    bool contiguous = true;
    {
      index_t expect = 1;
      for (std::size_t d = R; d-- > 0;) {
        if (e[d] != 1 && strides[d] != expect) contiguous = false;
        expect *= e[d];
      }
    }
    if (contiguous) {
      detail::copy_swap_le(reinterpret_cast<std::byte*>(dst), src, n, sizeof(T));
    } else {
      detail::for_each_offset(e, strides, [&](index_t off) {
        detail::copy_swap_le(reinterpret_cast<std::byte*>(dst + off), src, 1, sizeof(T));
        src += sizeof(T);
      });
    }
  }

  std::string path_;
  std::vector<std::byte> bytes_;  // the whole file
  std::uint64_t data_start_ = 0;  // 8 + header length
  std::vector<std::string> names_;
  std::vector<TensorInfo> infos_;  // parallel to names_
  std::map<std::string, std::size_t, std::less<>> index_;
  std::map<std::string, std::string> metadata_;
};

}  // namespace samor::io

