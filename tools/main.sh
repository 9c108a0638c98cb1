#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# The main job: installs missing dependencies, builds the `release` preset and runs the job.
# Extra arguments are passed on to it.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash tools/install_deps.sh
cmake --preset release
# Only what the job runs: the samor tool (the tests, benchmarks and other examples are
# tools/test.sh's and the release preset's).
cmake --build --preset release --target samor_cli -j "${SAMOR_JOBS:-$(nproc 2>/dev/null || echo 2)}"

# The main job:
#   1. train the `small` tokenizer on the procedural zoo for SAMOR_MINUTES (default 8) minutes,
#      the crab family held out entirely (an unseen topology), 10% of the other characters
#      held out for validation (results/run: checkpoint, log.csv, validation.csv, loss.png);
#   2. evaluate it on new zoo characters of every family (seed 99, never trained on) and, when
#      ../shared is there, on the real chicken and dog BVH files (results/eval_*.json);
#   3. transfer a biped's walk onto a quadruped and a bird (results/transfer/*.bvh, *.png);
#   4. train the `small` MaskGIT generator on that tokenizer's codes of 2000 captioned zoo clips
#      for SAMOR_GENERATOR_MINUTES (default 4; 0 skips steps 4-5) minutes (results/generator),
#      evaluate it on 200 new zoo clips (results/eval_generator.json: R-precision, diversity,
#      Frechet distance);
#   5. generate "a bird flaps its wings" on a bird and edit a quadruped's walk so that its hind
#      legs regenerate from a prompt (results/generate/*.bvh, *.png);
#   and evaluates the shipped tokenizer (models/samor-small) on the clips of step 2 and makes the
#   transfers of step 3 with it (results/eval_*_shipped.json, results/transfer_shipped/).
out="${SAMOR_RESULTS:-results}"
bin=build/release/examples
run="$out/run"
mkdir -p "$out/transfer"
wrote=()  # what this run wrote, for the closing summary
if [[ -f "$run/checkpoint.safetensors" && "${SAMOR_FRESH:-0}" != 1 ]]; then
  echo "main.sh: $run exists; evaluating it (SAMOR_FRESH=1 retrains from scratch)"
else
  rm -rf "$run"
  echo "main.sh: training the small tokenizer for ${SAMOR_MINUTES:-8} minutes into $run"
  "$bin/samor" train --out "$run" --config small --minutes "${SAMOR_MINUTES:-8}" --holdout-family crab \
    --seed "${SAMOR_SEED:-1}" "$@"
  wrote+=("$run/ (checkpoint.safetensors, log.csv, validation.csv, loss.png)")
fi
echo "main.sh: held-out zoo characters (seed 99) in $out/eval_zoo"
rm -rf "$out/eval_zoo"
"$bin/samor" zoo --out "$out/eval_zoo" --count 44 --seed 99 > /dev/null 2>&1
"$bin/samor" eval --model "$run" --json "$out"/eval_zoo/*.bvh > "$out/eval_zoo.json"
wrote+=("$out/eval_zoo.json")
shared="$(cd .. && pwd)/shared/data/bvh"
if [[ -d "$shared" ]]; then
  "$bin/samor" eval --model "$run" --json "$shared/chicken" "$shared/dog" > "$out/eval_real.json"
  wrote+=("$out/eval_real.json")
else
  rm -f "$out/eval_real.json" "$out/eval_real_shipped.json"  # no stale figures in the summary
fi
src=$(ls "$out"/eval_zoo/*_biped_walk.bvh | head -1)
for family in quadruped bird; do
  dst=$(ls "$out"/eval_zoo/*_"$family"_*.bvh | head -1)
  "$bin/samor" transfer --model "$run" --source "$src" --target "$dst" \
    --out "$out/transfer/biped_walk_on_$family.bvh" --render "$out/transfer/biped_walk_on_$family.png" \
    --view "$out/transfer/biped_walk_on_$family.html" | sed -n "s/^  floor, result: /main.sh: a biped's walk on the $family meets the floor: /p"
done
"$bin/samor" render "$src" --out "$out/transfer/source_biped_walk.png"
wrote+=("$out/transfer/ (a biped's walk on a quadruped and a bird: BVH, PNG, and HTML viewer pages to open in a browser)")

# The shipped model (models/samor-small), on the same clips: what a new user gets without training.
shipped=models/samor-small
if [[ -f "$shipped/tokenizer.safetensors" ]]; then
  echo "main.sh: the shipped tokenizer ($shipped) on the same clips"
  "$bin/samor" eval --model "$shipped" --json "$out"/eval_zoo/*.bvh > "$out/eval_zoo_shipped.json"
  wrote+=("$out/eval_zoo_shipped.json")
  if [[ -d "$shared" ]]; then
    "$bin/samor" eval --model "$shipped" --json "$shared/chicken" "$shared/dog" > "$out/eval_real_shipped.json"
    wrote+=("$out/eval_real_shipped.json")
  fi
  mkdir -p "$out/transfer_shipped"
  for family in quadruped bird; do
    dst=$(ls "$out"/eval_zoo/*_"$family"_*.bvh | head -1)
    "$bin/samor" transfer --model "$shipped" --source "$src" --target "$dst" \
      --out "$out/transfer_shipped/biped_walk_on_$family.bvh" --render "$out/transfer_shipped/biped_walk_on_$family.png" |
      sed -n "s/^  floor, result: /main.sh: with the shipped model, on the $family: /p"
  done
  wrote+=("$out/transfer_shipped/ (the same transfers with the shipped model)")
fi

gen="$out/generator"
if [[ "${SAMOR_GENERATOR_MINUTES:-4}" != 0 ]]; then
  if [[ -f "$gen/checkpoint.safetensors" && "${SAMOR_FRESH:-0}" != 1 ]]; then
    echo "main.sh: $gen exists; evaluating it (SAMOR_FRESH=1 retrains from scratch)"
  else
    rm -rf "$gen"
    echo "main.sh: training the small generator for ${SAMOR_GENERATOR_MINUTES:-4} minutes into $gen"
    "$bin/samor" train-generator --tokenizer "$run" --out "$gen" --minutes "${SAMOR_GENERATOR_MINUTES:-4}" \
      --seed "${SAMOR_SEED:-1}"
    wrote+=("$gen/ (checkpoint.safetensors, log.csv, validation.csv, loss.png)")
  fi
  "$bin/samor" eval-generator --generator "$gen" --count 200 --json > "$out/eval_generator.json"
  wrote+=("$out/eval_generator.json")
  mkdir -p "$out/generate"
  bird=$(ls "$out"/eval_zoo/*_bird_*.bvh | head -1)
  "$bin/samor" generate --generator "$gen" --text "a bird flaps its wings" --target "$bird" --seconds 4 --seed 1 \
    --out "$out/generate/bird_flaps.bvh" --render "$out/generate/bird_flaps.png" --view "$out/generate/bird_flaps.html" > /dev/null
  quad=$(ls "$out"/eval_zoo/*_quadruped_*.bvh | head -1)
  "$bin/samor" render "$quad" --out "$out/generate/quadruped_source.png"
  "$bin/samor" edit --generator "$gen" --source "$quad" --parts hind_left,hind_right --text "a dog jumps" --seed 1 \
    --out "$out/generate/quadruped_hind_legs_edited.bvh" --render "$out/generate/quadruped_hind_legs_edited.png" \
    --view "$out/generate/quadruped_hind_legs_edited.html"
  wrote+=("$out/generate/ (text to motion on a bird, a quadruped's hind legs edited: BVH, PNG, HTML viewer pages)")
else
  rm -f "$out/eval_generator.json"
fi
python3 - "$out" "${wrote[@]}" <<'PY'
import json, os, sys
out, wrote = sys.argv[1], sys.argv[2:]
for name in ("eval_zoo", "eval_real", "eval_zoo_shipped", "eval_real_shipped"):
    p = os.path.join(out, name + ".json")
    if p in wrote:
        m = json.load(open(p))["mean"]
        print(f"main.sh: {name}: {m['files']} files, nMPJPE {m['nmpjpe']:.4f} (global {m['nmpjpe_global']:.4f}), "
              f"round trip {m['roundtrip_nmpjpe']:.4f}")
p = os.path.join(out, "eval_generator.json")
if p in wrote:
    g = json.load(open(p))
    r = g["r_precision"]
    print(f"main.sh: eval_generator: {g['clips']} clips, R-precision top-3 generated {r['generated_top3']:.3f} "
          f"(real {r['real_top3']:.3f}, chance {3 * r['chance_top1']:.3f}), Frechet {g['frechet']['generated_vs_real']:.3f} "
          f"(real vs real {g['frechet']['real_half_vs_half']:.3f}), diversity {g['diversity']['generated']:.3f} "
          f"(real {g['diversity']['real']:.3f}) in the generator's own retrieval space")
    if "evaluator" in g:
        e = g["evaluator"]
        r, f = e["r_precision"], e["frechet"]
        print(f"main.sh: eval_generator, independent evaluator on decoded motion: R-precision top-1 generated "
              f"{r['generated_top1']:.3f}, reconstructed {r['reconstructed_top1']:.3f}, real {r['real_top1']:.3f}; "
              f"Frechet generated {f['generated_vs_real']:.3f}, reconstructed {f['reconstructed_vs_real']:.3f} "
              f"(real vs real {f['real_half_vs_half']:.3f})")
PY
echo "main.sh: wrote"
for w in "${wrote[@]}"; do echo "  $w"; done
echo "main.sh: watch the transfer in a browser: $out/transfer/biped_walk_on_quadruped.html"
