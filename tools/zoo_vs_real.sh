#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# The zoo against real capture, statistic by statistic (docs/QUALITY.md, "The zoo against real
# capture"): `samor stats` of the real files in ../shared/data/bvh (statistics only; the files
# stay where they are) against the plain zoo and the zoo with each variation, in pieces of 4 s
# (at most 4 a file). Two comparisons: every real file against 440 zoo clips of every family,
# and the real humans against the zoo's bipeds. Prints markdown tables; writes the CSV.
#
#   tools/zoo_vs_real.sh [OUT.csv]      (default docs/quality/zoo_vs_real.csv; needs build/release)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bin="${SAMOR_BIN:-build/release/examples/samor}"
csv="${1:-docs/quality/zoo_vs_real.csv}"
shared="$(cd .. && pwd)/shared/data/bvh"
[[ -x "$bin" ]] || { echo "zoo_vs_real.sh: build first (cmake --preset release && cmake --build --preset release)"; exit 2; }
[[ -d "$shared" ]] || { echo "zoo_vs_real.sh: needs $shared"; exit 2; }
all=() humans=()
for d in "$shared"/human_* "$shared"/chicken "$shared"/dog; do all+=("$d"); done
for d in "$shared"/human_*; do humans+=("$d"); done
variants=(plain pace_tremor pace_tremor_flat pace_tremor_flat_wander)
declare -A flags=([plain]="" [pace_tremor]="--zoo-pace 0.6 --zoo-tremor 1"
                  [pace_tremor_flat]="--zoo-pace 0.6 --zoo-tremor 1 --zoo-flat-bind 0.3"
                  [pace_tremor_flat_wander]="--zoo-pace 0.6 --zoo-tremor 1 --zoo-flat-bind 0.3 --zoo-wander 0.8")
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
for v in "${variants[@]}"; do
  # shellcheck disable=SC2086
  "$bin" stats "${all[@]}" --zoo 440 --window 4 ${flags[$v]} 2>/dev/null > "$tmp/all_$v.txt"
  # shellcheck disable=SC2086
  "$bin" stats "${humans[@]}" --zoo 1000 --zoo-family biped --zoo-family biped_fingers --window 4 ${flags[$v]} \
    2>/dev/null > "$tmp/humans_$v.txt"
done
python3 - "$tmp" "$csv" "${variants[@]}" <<'PY'
import sys
tmp, csv, variants = sys.argv[1], sys.argv[2], sys.argv[3:]
def load(p):
    lines = open(p).read().splitlines()
    head = next(i for i, l in enumerate(lines) if l.startswith("statistic"))
    rows = {}
    for l in lines[head + 1:]:
        t = l.replace("[", " ").replace("]", " ").replace(",", " ").split()
        if t:
            rows[t[0]] = (float(t[1]), float(t[4]), float(t[-1]))  # real median, zoo median, KS
    return rows, lines[head]
out = ["comparison,statistic,real_median," + ",".join(f"{v}_median,{v}_ks" for v in variants)]
for cmp, label in [("all", "every real file against 440 zoo clips of every family"),
                   ("humans", "the real humans against the zoo's bipeds")]:
    t = {v: load(f"{tmp}/{cmp}_{v}.txt")[0] for v in variants}
    print(f"\n{label} ({load(f'{tmp}/{cmp}_plain.txt')[1].split('(')[1].split(')')[0]} real pieces)\n")
    print("| statistic | real median | " + " | ".join(f"{v}: median | KS" for v in variants) + " |")
    print("|---|---|" + "---|---|" * len(variants))
    total = {v: 0.0 for v in variants}
    for k in t["plain"]:
        cells = []
        for v in variants:
            cells += ["%.4g" % t[v][k][1], "%.3f" % t[v][k][2]]
            total[v] += t[v][k][2]
        print(f"| {k} | {t['plain'][k][0]:.4g} | " + " | ".join(cells) + " |")
        out.append(f"{cmp},{k},{t['plain'][k][0]}," + ",".join(f"{t[v][k][1]},{t[v][k][2]}" for v in variants))
    print("| sum of KS | | " + " | ".join(f" | {total[v]:.2f}" for v in variants) + " |")
open(csv, "w").write("\n".join(out) + "\n")
print(f"\nwrote {csv}")
PY
