#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# The main job: installs missing dependencies, builds the `release` preset and runs the job.
# Extra arguments are passed on to it.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash tools/install_deps.sh
cmake --preset release
cmake --build --preset release -j "${SAMOR_JOBS:-$(nproc 2>/dev/null || echo 2)}"

# >>> THE MAIN JOB. Until the tokenizer trainer exists (issue "The SAMoR part tokenizer"), it
# exercises the data side end to end and fits a small model with the tensor core:
#   1. a procedural zoo sample written as BVH with captions (results/zoo/),
#   2. every zoo clip inspected (joints, up axis, part slots; results/zoo_inspect.json),
#   3. stick-figure renders of a few clips (results/renders/*.png),
#   4. least squares by gradient descent on the tensor core (results/least_squares.csv).
# The trainer will replace this block with `samor train --out results/run ...`. <<<
out="${SAMOR_RESULTS:-results}"
bin=build/release/examples
mkdir -p "$out/renders"
echo "main.sh: writing the procedural zoo to $out/zoo"
"$bin/samor" zoo --out "$out/zoo" --count "${SAMOR_ZOO_COUNT:-24}" --seed "${SAMOR_SEED:-1}"
echo "main.sh: inspecting the zoo clips"
"$bin/samor" inspect --json "$out"/zoo/*.bvh > "$out/zoo_inspect.json"
n=0
for f in "$out"/zoo/*.bvh; do
  "$bin/samor" render "$f" --out "$out/renders/$(basename "${f%.bvh}").png"
  n=$((n + 1))
  [[ $n -ge 6 ]] && break
done
"$bin/samor_least_squares" --out "$out" "$@"
echo "main.sh: results in $out/ (zoo/*.bvh + captions.tsv, zoo_inspect.json, renders/*.png, least_squares.csv)"
