#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Builds the `release` preset from clean in a temporary build directory with one job and
# prints the slowest translation units from .ninja_log (seconds per object file).
#   tools/compile_times.sh [N]     N rows (default 20); KEEP=1 keeps the build directory
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
rows=${1:-20}

dir=$(mktemp -d "${TMPDIR:-/tmp}/samor-compile-times.XXXXXX")
if [[ "${KEEP:-0}" != 1 ]]; then
  trap 'rm -rf "$dir"' EXIT
fi

cmake --preset release -B "$dir" >/dev/null
start=$SECONDS
cmake --build "$dir" -j 1
echo
echo "clean -j1 build: $((SECONDS - start))s, compiler $(c++ --version | head -n1), $(date -u +%F)"
# .ninja_log v5: start_ms end_ms mtime output hash
times=$(awk -F'\t' '!/^#/ && $4 ~ /\.o$/ { printf "%8.1f  %s\n", ($2 - $1) / 1000.0, $4 }' \
          "$dir/.ninja_log" | sed -E 's#CMakeFiles/[^ ]*\.dir/##' | sort -rn)
echo "slowest translation units, seconds (of $(grep -c . <<<"$times") compiled):"
head -n "$rows" <<<"$times"
