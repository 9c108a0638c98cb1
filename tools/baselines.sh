#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# The README's results table: SAMoR (K = 8) and the baselines, each trained by the same code
# for the same number of steps on the zoo plus the shared real BVH files except the chicken
# and the dog, with the crab and bird zoo families held out of training; each evaluated on
# the chicken, the dog and new zoo crabs and birds (seed 99, never trained on).
#
#   tools/baselines.sh [STEPS [SEED...]]   (default 800 steps, seed 1; needs build/release and ../shared)
#
# With several seeds every model is trained once per seed (the seed also draws the zoo
# training clips) and the table gives the mean over seeds with the lowest and highest.
# Environment:
#   MODELS="samor_k8 k1_global_query ..."  the rows to run (default: the five below)
#   JOBS=2                                 runs at once, each with 2 / JOBS threads (default 1)
#   THREADS=1                              threads per run (default nproc / JOBS)
#   SAMOR_BIN=build/ci/examples/samor      the samor binary (default build/release/examples/samor)
# Writes results/baselines/<name>[_s<seed>]/ (runs), <name>[_s<seed>].json (samor eval --json)
# and table.md. Runs with a checkpoint are not trained again, nor evaluated again when their
# JSON is newer: running it again after an interruption finishes the table.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
steps="${1:-800}"
shift || true
seeds=("$@")
((${#seeds[@]})) || seeds=(1)
bin="${SAMOR_BIN:-build/release/examples/samor}"
shared="$(cd .. && pwd)/shared/data/bvh"
out="${SAMOR_RESULTS:-results}/baselines"
jobs="${JOBS:-1}"
threads="${THREADS:-$(( $(nproc) / jobs ))}"
((threads >= 1)) || threads=1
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
  [samor_k8_att0.1]="--attention-weight 0.1"
  [samor_k8_att0.2]="--attention-weight 0.2"
  [samor_k8_dec0.5]="--decoder-attention-weight 0.5"
  [samor_k8_prior]="--slot-prior"
  [samor_k8_dec0.05]="--decoder-attention-weight 0.05"
  [samor_k8_first_frame]="--anchor-pose first_frame"
)
read -r -a models <<< "${MODELS:-samor_k8 k1_global_query per_joint_tokens no_attention_supervision no_joint_names}"
for name in "${models[@]}"; do
  [[ -v "flags[$name]" ]] || { echo "baselines.sh: unknown model '$name' (known: ${!flags[*]})"; exit 2; }
done

# One run: train (unless its checkpoint is there) and evaluate. Single-seed runs keep the
# old directory names (<name>/, <name>.json).
run_one() {
  local name="$1" seed="$2" tag="$1"
  ((${#seeds[@]} == 1)) || tag="${name}_s${seed}"
  if [[ ! -f "$out/$tag/checkpoint.safetensors" ]]; then
    # shellcheck disable=SC2086
    "$bin" train --out "$out/$tag" --config small --steps "$steps" --seed "$seed" --validate-every 0 \
      --threads "$threads" --bvh "$shared" --exclude chicken --exclude dog \
      --holdout-family crab --holdout-family bird ${flags[$name]} 2> "$out/$tag.train.log"
  fi
  # Evaluated again only when the run is newer than its results (a rerun finishes a table).
  if [[ ! -s "$out/$tag.json" || "$out/$tag.json" -ot "$out/$tag/checkpoint.safetensors" ]]; then
    "$bin" eval --model "$out/$tag" --json --threads "$threads" "$shared/chicken" "$shared/dog" "$out/unseen" \
      > "$out/$tag.json.part"
    mv "$out/$tag.json.part" "$out/$tag.json"
  fi
  echo "baselines.sh: $tag done"
}

pids=()
for seed in "${seeds[@]}"; do
  for name in "${models[@]}"; do
    run_one "$name" "$seed" &
    pids+=($!)
    while (($(jobs -rp | wc -l) >= jobs)); do wait -n; done
  done
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
((status == 0)) || { echo "baselines.sh: a run failed (see $out/*.train.log)"; exit 1; }

python3 - "$out" "${#seeds[@]}" "${seeds[*]}" "${models[@]}" <<'PY'
import json, os, sys
out, nseeds, seeds, names = sys.argv[1], int(sys.argv[2]), sys.argv[3].split(), sys.argv[4:]
def tag(n, s): return n if nseeds == 1 else f"{n}_s{s}"
def mean(v): return sum(v) / len(v) if v else float("nan")
def cell(v):  # the mean over seeds, with the range when there are several
    return f"{mean(v):.4f}" if len(v) == 1 else f"{mean(v):.4f} ({min(v):.4f}-{max(v):.4f})"
cols = ["reconstruction nMPJPE", "global nMPJPE", "round-trip nMPJPE", "chicken + dog nMPJPE", "zoo crab + bird nMPJPE"]
rows = ["| model | files | " + " | ".join(cols) + " |", "|---" * (len(cols) + 2) + "|"]
for n in names:
    vals = [[] for _ in cols]
    files = 0
    for s in seeds:
        j = json.load(open(os.path.join(out, tag(n, s) + ".json")))
        m = j["mean"]
        files = m["files"]
        real = [f["nmpjpe"] for f in j["files"] if "/unseen/" not in f["path"]]
        zoo = [f["nmpjpe"] for f in j["files"] if "/unseen/" in f["path"]]
        for i, v in enumerate([m["nmpjpe"], m["nmpjpe_global"], m["roundtrip_nmpjpe"], mean(real), mean(zoo)]):
            vals[i].append(v)
    rows.append(f"| {n} | {files} | " + " | ".join(cell(v) for v in vals) + " |")
head = f"{nseeds} seed(s): {' '.join(seeds)}; mean (lowest-highest) over seeds\n\n" if nseeds > 1 else ""
text = head + "\n".join(rows) + "\n"
open(os.path.join(out, "table.md"), "w").write(text)
print(text)
PY
