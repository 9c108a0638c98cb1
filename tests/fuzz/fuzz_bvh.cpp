// SPDX-License-Identifier: MIT
// libFuzzer target for the BVH reader (tools/fuzz_bvh.sh builds and runs it). Each input is
// parsed in strict and lenient mode; samor::error is the only acceptable failure. What parses
// must be consistent (a valid skeleton, one motion column per channel, finite values) and
// survive format_bvh -> parse_bvh with exactly the same layout and values.

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <string_view>

#include <samor/io/bvh.hpp>

namespace {

[[noreturn]] void die(const char* what) {
  std::fprintf(stderr, "fuzz_bvh: invariant broken: %s\n", what);
  std::abort();
}

void check(const samor::io::BvhData& d, bool strict) {
  const samor::Skeleton& sk = d.skeleton;
  sk.validate();
  if (d.motion.data.extents()[1] != sk.channel_count()) die("motion columns != channel count");
  // Strict mode refuses what lenient mode warns about; it warns only of names with spaces.
  if (strict)
    for (const auto& w : d.warnings)
      if (w.find("has spaces") == std::string::npos) die("strict mode warned of something it should refuse");
  if (!(d.motion.frame_time >= 0) || !std::isfinite(d.motion.frame_time)) die("frame time");
  for (samor::index_t i = 0; i < d.motion.data.size(); ++i)
    if (!std::isfinite(d.motion.data.data()[i])) die("non-finite value");
  if (d.motion.frame_time <= 0) return;  // the writer refuses it
  std::string text;
  try {
    text = samor::io::format_bvh(sk, d.motion, 0);  // shortest exact
  } catch (const samor::error&) {
    return;  // a name BVH cannot write back (e.g. one ending in '{')
  }
  if (text.size() > (std::size_t{8} << 20)) return;
  samor::io::BvhOptions same;
  same.strict = strict;  // lenient input may repeat a name or a channel, and writes it back
  const samor::io::BvhData b = samor::io::parse_bvh(text, "written", same);  // must not throw
  if (b.skeleton.names != sk.names || b.skeleton.parents != sk.parents || b.skeleton.channels != sk.channels)
    die("round trip changed the hierarchy");
  if (b.skeleton.offsets != sk.offsets) die("round trip changed an OFFSET");
  if (b.skeleton.end_sites.size() != sk.end_sites.size()) die("round trip changed the End Sites");
  for (std::size_t e = 0; e < sk.end_sites.size(); ++e)
    if (b.skeleton.end_sites[e].parent != sk.end_sites[e].parent || b.skeleton.end_sites[e].offset != sk.end_sites[e].offset)
      die("round trip changed an End Site");
  if (b.motion.frame_time != d.motion.frame_time) die("round trip changed the frame time");
  if (b.motion.data.extents() != d.motion.data.extents()) die("round trip changed the motion shape");
  for (samor::index_t i = 0; i < d.motion.data.size(); ++i)
    if (b.motion.data.data()[i] != d.motion.data.data()[i]) die("round trip changed a value");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  for (const bool strict : {true, false}) {
    samor::io::BvhOptions opt;
    opt.strict = strict;
    try {
      check(samor::io::parse_bvh(text, "fuzz.bvh", opt), strict);
    } catch (const samor::parse_error&) {
    } catch (const samor::error& e) {
      // Only parse_error is expected from parsing; check() may not throw anything else.
      std::fprintf(stderr, "fuzz_bvh: unexpected samor::error: %s\n", e.what());
      std::abort();
    }
  }
  return 0;
}
