#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# The README's results table: SAMoR (K = 8) and the baselines, each trained by the same code
# for the same number of steps on the zoo plus the shared real BVH files except the chicken
# and the dog, with the crab and bird zoo families held out of training; each evaluated on
# the chicken, the dog and new zoo crabs and birds (seed 99, never trained on).
#
#   tools/baselines.sh [STEPS]        (default 800; needs build/release and ../shared)
# Writes results/baselines/<name>/ (runs), <name>.json (samor eval --json) and table.md.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
steps="${1:-800}"
bin=build/release/examples/samor
shared="$(cd .. && pwd)/shared/data/bvh"
out="${SAMOR_RESULTS:-results}/baselines"
[[ -x "$bin" ]] || { echo "baselines.sh: build first (cmake --preset release && cmake --build --preset release)"; exit 2; }
[[ -d "$shared" ]] || { echo "baselines.sh: needs $shared"; exit 2; }
mkdir -p "$out"
rm -rf "$out/eval_zoo" "$out/unseen"
"$bin" zoo --out "$out/eval_zoo" --count 88 --seed 99 > /dev/null 2>&1
mkdir -p "$out/unseen"
cp "$out"/eval_zoo/*_crab_*.bvh "$out"/eval_zoo/*_bird_*.bvh "$out/unseen/"
declare -A flags=(
  [samor_k8]=""
  [k1_global_query]="--parts 1"
  [per_joint_tokens]="--parts 0"
  [no_attention_supervision]="--no-attention-supervision"
  [no_joint_names]="--no-names"
)
for name in samor_k8 k1_global_query per_joint_tokens no_attention_supervision no_joint_names; do
  if [[ ! -f "$out/$name/checkpoint.safetensors" ]]; then
    # shellcheck disable=SC2086
    "$bin" train --out "$out/$name" --config small --steps "$steps" --seed 1 --validate-every 0 \
      --bvh "$shared" --exclude chicken --exclude dog --holdout-family crab --holdout-family bird ${flags[$name]}
  fi
  "$bin" eval --model "$out/$name" --json "$shared/chicken" "$shared/dog" "$out/unseen" > "$out/$name.json"
done
python3 - "$out" <<'PY'
import json, os, sys
out = sys.argv[1]
names = ["samor_k8", "k1_global_query", "per_joint_tokens", "no_attention_supervision", "no_joint_names"]
rows = ["| model | files | reconstruction nMPJPE | global nMPJPE | round-trip nMPJPE | chicken + dog nMPJPE | zoo crab + bird nMPJPE |",
        "|---|---|---|---|---|---|---|"]
for n in names:
    j = json.load(open(os.path.join(out, n + ".json")))
    real = [f["nmpjpe"] for f in j["files"] if "/unseen/" not in f["path"]]
    zoo = [f["nmpjpe"] for f in j["files"] if "/unseen/" in f["path"]]
    m = j["mean"]
    mean = lambda v: sum(v) / len(v) if v else float("nan")
    rows.append(f"| {n} | {m['files']} | {m['nmpjpe']:.4f} | {m['nmpjpe_global']:.4f} | {m['roundtrip_nmpjpe']:.4f} | "
                f"{mean(real):.4f} | {mean(zoo):.4f} |")
text = "\n".join(rows) + "\n"
open(os.path.join(out, "table.md"), "w").write(text)
print(text)
PY
