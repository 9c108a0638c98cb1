#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Fuzzes the BVH reader with libFuzzer + AddressSanitizer + UndefinedBehaviorSanitizer (or,
# with FUZZ_TARGET=safetensors or config, the safetensors/checkpoint reader or the model
# configurations' JSON).
#
#   tools/fuzz_bvh.sh [SECONDS] [SHARED_DIR]       (defaults: 60, ../shared)
#   FUZZ_TARGET=safetensors tools/fuzz_bvh.sh 60   (seeds: small files written here and the
#                                                   headers of the shipped models)
#   FUZZ_RUNS=10000000 tools/fuzz_bvh.sh           (a number of executions instead of a time)
#
# Configures build/fuzz with clang (CXX, else clang++-14, else clang++), builds
# samor_fuzz_bvh, seeds a corpus in a temporary directory from SHARED_DIR/data/bvh (big files
# cut to their first FUZZ_MAX_LEN bytes) and runs for SECONDS with -max_len=FUZZ_MAX_LEN. Exits non-zero on any
# crash, leak, timeout or sanitizer report; the reproducer (crash-*, leak-*, timeout-*) and
# the log are kept in build/fuzz/artifacts/. Environment: JOBS (build jobs, default 2),
# FUZZ_BUILD_DIR (default build/fuzz), FUZZ_WORKERS (parallel fuzzing jobs, default 1),
# FUZZ_TIMEOUT (seconds one input may take, default 10: a wall-clock limit, so a long run on a
# busy machine wants more; a timeout-* reproducer that runs fast alone was starved, not stuck),
# FUZZ_MAX_LEN (the longest input in bytes, default 65536; seeds are cut to it: smaller inputs
# run faster, which a 10-million-execution run of the BVH reader needs on one core).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
seconds="${1:-60}"
shared="${2:-$here/../shared}"
build="${FUZZ_BUILD_DIR:-$here/build/fuzz}"
jobs="${JOBS:-2}"
workers="${FUZZ_WORKERS:-1}"
target="${FUZZ_TARGET:-bvh}"
max_len="${FUZZ_MAX_LEN:-65536}"
[[ "$max_len" =~ ^[0-9]+$ && "$max_len" -ge 64 ]] || { echo "fuzz_bvh.sh: FUZZ_MAX_LEN must be a number of bytes >= 64" >&2; exit 2; }
case "$target" in bvh | safetensors | config) ;; *) echo "fuzz_bvh.sh: FUZZ_TARGET must be bvh, safetensors or config" >&2; exit 2 ;; esac

cxx="${CXX:-}"
if [[ -z "$cxx" || "$("$cxx" --version 2>/dev/null | head -1)" != *clang* ]]; then
  cxx="$(command -v clang++-14 || command -v clang++ || true)"
fi
[[ -n "$cxx" ]] || { echo "fuzz_bvh.sh: clang++ not found" >&2; exit 2; }

gen=()
command -v ninja >/dev/null && gen=(-G Ninja)
cmake -S "$here" -B "$build" "${gen[@]}" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER="$cxx" \
  -DSAMOR_BUILD_FUZZERS=ON -DSAMOR_BUILD_BENCHMARKS=OFF -DSAMOR_BUILD_EXAMPLES=OFF >"$build.configure.log" 2>&1 ||
  { cat "$build.configure.log" >&2; exit 2; }
cmake --build "$build" --target "samor_fuzz_$target" -j "$jobs"

corpus="$(mktemp -d)"
trap 'rm -rf "$corpus"' EXIT
if [[ "$target" != bvh ]]; then
  # Seeds: a small checkpoint-shaped file and the headers (configuration, statistics) of the
  # shipped models, cut to 64 KiB; for config, those configurations alone.
  python3 - "$corpus" "$target" "$max_len" "$here"/models/*/*.safetensors <<'PY'
import json, os, struct, sys
out, target, max_len, models = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4:]
def st(meta, tensors):
    header, data = {"__metadata__": meta} if meta else {}, b""
    for name, (dtype, shape, raw) in tensors.items():
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    return struct.pack("<Q", len(h)) + h + data
seeds = {"small": st({"samor.format": "samor-checkpoint-2", "samor.step": "3"},
                     {"param.w": ("F32", [2, 3], struct.pack("<6f", *range(6))), "buffer.b": ("I64", [2], struct.pack("<2q", 1, 2))})}
for i, m in enumerate(models):
    raw = open(m, "rb").read()
    n = struct.unpack("<Q", raw[:8])[0]
    meta = json.loads(raw[8:8 + n]).get("__metadata__", {})
    if target == "config":
        for k in ("tokenizer.config", "generator.config"):
            if k in meta:
                seeds[f"{k}.{i}"] = meta[k].encode()
    else:
        seeds[f"model{i}"] = raw[:max_len]
        seeds[f"meta{i}"] = st(meta, {"param.x": ("F32", [1], struct.pack("<f", 1.0))})
if target == "config":
    seeds["minimal"] = b'{"format":"samor.tokenizer_config"}'
for name, b in seeds.items():
    open(os.path.join(out, name), "wb").write(b[:max_len])
PY
elif [[ -d "$shared/data/bvh" ]]; then
  while IFS= read -r -d '' f; do
    name="$(echo "${f#"$shared/data/bvh/"}" | tr '/' '_')"
    head -c "$max_len" "$f" >"$corpus/$name"
  done < <(find "$shared/data/bvh" -name '*.bvh' -type f -print0)
else
  echo "fuzz_bvh.sh: no $shared/data/bvh; starting from an empty corpus" >&2
fi
budget="${seconds}s"
[[ -n "${FUZZ_RUNS:-}" ]] && budget="$FUZZ_RUNS executions"
echo "fuzz_bvh.sh: $target: $(ls "$corpus" | wc -l) seed files, $budget, inputs up to $max_len bytes"

artifacts="$build/artifacts"
mkdir -p "$artifacts"
log="$artifacts/fuzz.log"
set +e
ASAN_OPTIONS="detect_leaks=1:abort_on_error=1:${ASAN_OPTIONS:-}" \
UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1:${UBSAN_OPTIONS:-}" \
  "$build/tests/fuzz/samor_fuzz_$target" "$corpus" $([[ "$target" == bvh ]] && echo "-dict=$here/tests/fuzz/bvh.dict") \
  -max_len="$max_len" $([[ -n "${FUZZ_RUNS:-}" ]] && echo "-runs=$FUZZ_RUNS" || echo "-max_total_time=$seconds") -timeout="${FUZZ_TIMEOUT:-10}" \
  -rss_limit_mb=4096 -print_final_stats=1 -artifact_prefix="$artifacts/" \
  $([[ "$workers" -gt 1 ]] && echo "-jobs=$workers -workers=$workers") >"$log" 2>&1
rc=$?
set -e
tail -n 25 "$log"
if [[ $rc -ne 0 ]] || grep -qE "ERROR: (AddressSanitizer|LeakSanitizer|libFuzzer)|runtime error:|invariant broken|unexpected samor::error" "$log"; then
  echo "fuzz_bvh.sh: FAILED (exit $rc); see $log and $artifacts/" >&2
  exit 1
fi
echo "fuzz_bvh.sh: no crash, leak or sanitizer report in $budget"
