#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Data-parallel training speed on this machine: the same 80 steps of `samor train --config
# small` as 1 process x 1 thread, 1 process x N threads and N processes x 1 thread
# (mpirun), from each run's log.csv: median step time (steps 11-80, data loading excluded),
# steps/s, and the time the gradient sum took (median and mean; it includes waiting for the
# slowest process). Run it on an idle machine; bench/RESULTS.md has its figures.
#
#   tools/bench_mpi.sh [N [STEPS]]   (default N = nproc, 80 steps; needs a samor built with MPI)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
n="${1:-$(nproc)}"
steps="${2:-80}"
bin="${SAMOR_BIN:-build/release/examples/samor}"
command -v mpirun > /dev/null || { echo "bench_mpi.sh: no mpirun (apt-get install openmpi-bin libopenmpi-dev)"; exit 2; }
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_btl_vader_single_copy_mechanism=none
common=(train --config small --zoo-clips 200 --steps "$steps" --seed 1 --validate-every 0 --checkpoint-every 0)
"$bin" "${common[@]}" --out "$out/1x1" --threads 1 > /dev/null 2>&1
"$bin" "${common[@]}" --out "$out/1x$n" --threads "$n" > /dev/null 2>&1
mpirun --oversubscribe -np "$n" "$bin" "${common[@]}" --out "$out/${n}x1" --threads 1 > /dev/null 2>&1
python3 - "$out" "$n" << 'EOF'
import statistics, sys
out, n = sys.argv[1], sys.argv[2]
print("| processes x threads | median step (s) | steps/s | gradient sum, median (ms) | gradient sum, mean (ms) | loss at the last step |")
print("|---|---|---|---|---|---|")
for run in ("1x1", f"1x{n}", f"{n}x1"):
    lines = open(f"{out}/{run}/log.csv").read().split("\n")
    head = lines[0].split(",")
    rows = [r.split(",") for r in lines[1:] if r]
    steps = [float(r[head.index("seconds")]) for r in rows[10:]]
    reduce = [float(r[head.index("reduce_seconds")]) for r in rows[10:]]
    m = statistics.median(steps)
    print(f"| {run.replace('x', ' x ')} | {m:.3f} | {1 / m:.2f} | {1000 * statistics.median(reduce):.2f} | "
          f"{1000 * statistics.mean(reduce):.2f} | {rows[-1][head.index('total')]} |")
EOF
