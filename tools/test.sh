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

for preset in ci asan; do
  phase "${preset}.configure" cmake --preset "$preset" &&
    phase "${preset}.build" cmake --build --preset "$preset" -j "$jobs" &&
    phase "${preset}.test" ctest --preset "$preset" --output-on-failure -j "$jobs"
done

echo
echo "==== summary (total $((SECONDS - total_start))s)"
printf '%s\n' "${summary[@]}"
if ((${#failed[@]})); then
  echo "FAILED: ${failed[*]}"
  exit 1
fi
echo "all passed"
