#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# The test command: installs missing dependencies, then configures, builds and runs the whole
# ctest suite twice: the `ci` preset (the release build of include/ without the benchmarks) and the `asan` preset (ASan+UBSan,
# single_include/, without tests labelled `long`). Exits non-zero if anything failed; a failed
# test phase does not stop the other preset from running.
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

jobs=${SAMOR_JOBS:-$(nproc 2>/dev/null || echo 2)}
failed=()
summary=()

# phase <name> <command...>: runs the command, records its time and result.
phase() {
  local name=$1; shift
  local start=$SECONDS
  echo
  echo "==== ${name}: $*"
  "$@"
  local rc=$?
  local took=$((SECONDS - start))
  if ((rc == 0)); then
    summary+=("$(printf '%-22s %5ds  ok' "$name" "$took")")
  else
    summary+=("$(printf '%-22s %5ds  FAILED (exit %d)' "$name" "$took" "$rc")")
    failed+=("$name")
  fi
  echo "==== ${name}: ${took}s, exit ${rc}"
  return $rc
}

total_start=$SECONDS
phase install_deps bash tools/install_deps.sh || { echo "dependencies missing; giving up"; exit 1; }

# The checks a test skipped because a tool or data was missing (each says "skipped: WHY" in its
# output, e.g. Blender not installed), listed loudly at the end: a skip must never pass unseen.
skipped=()
list_skipped() {
  local log="build/$1/Testing/Temporary/LastTest.log"
  [[ -f "$log" ]] || return 0
  local line
  while IFS= read -r line; do skipped+=("$1: $line"); done < <(python3 - "$log" <<'PY'
import re, sys
name = None
seen = set()
for line in open(sys.argv[1], errors="replace"):
    m = re.match(r"\d+/\d+ Testing: (.*)", line)
    if m:
        name = m.group(1).strip()
        continue
    m = re.match(r"\s*skipped: (.*)", line)
    if name and m and (name, m.group(1)) not in seen:
        seen.add((name, m.group(1)))
        print(f"{name}: {m.group(1).strip()}")
PY
)
}

for preset in ci asan; do
  phase "${preset}.configure" cmake --preset "$preset" &&
    phase "${preset}.build" cmake --build --preset "$preset" -j "$jobs" &&
    phase "${preset}.test" ctest --preset "$preset" --output-on-failure -j "$jobs"
  list_skipped "$preset"
done

echo
echo "==== summary (total $((SECONDS - total_start))s)"
printf '%s\n' "${summary[@]}"
if ((${#skipped[@]})); then
  echo "SKIPPED CHECKS (${#skipped[@]}; install what they name to run them):"
  printf '  %s\n' "${skipped[@]}"
fi
if ((${#failed[@]})); then
  echo "FAILED: ${failed[*]}"
  exit 1
fi
echo "all passed"
