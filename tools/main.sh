#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# The main job: installs missing dependencies, builds the `release` preset and runs the job.
# Extra arguments are passed on to it.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash tools/install_deps.sh
cmake --preset release
cmake --build --preset release -j "${SAMOR_JOBS:-$(nproc 2>/dev/null || echo 2)}"

# >>> THE MAIN JOB: change this one line when the trainer exists. <<<
main_job=(build/release/examples/samor_demo)

if [[ ! -x "${main_job[0]}" ]]; then
  echo "main.sh: the main job ${main_job[0]} has not been built (no such example yet)" >&2
  exit 1
fi
echo "main.sh: running ${main_job[*]} $*"
exec "${main_job[@]}" "$@"
