#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Trains the tokenizer that ships in models/samor-small/ (its MODEL_CARD.md has the figures):
# the `small` configuration with a token step every 2 frames and the 6D rotation features
# normalized by at least 0.25 (`--downsample 2 --rotation-std-floor 0.25`: docs/QUALITY.md,
# "Temporal downsampling, window, and the root's rotation scale") on 4000 procedural zoo clips (seed 1) plus the real BVH files of
# ../shared that its SOURCES.md marks YES or CC0 (CMU, MakeHuman; the chicken and dog folders
# stay out, so that their figures are unseen-rig figures) for STEPS, then a fine-tune of
# FINETUNE_STEPS on the same data with half the windows' root paths changed
# (--init-from, --root-augmentation 0.5: a fresh optimizer and schedule), then a soup of three
# fine-tunes of that (below), and exports the weights; then trains the generator on that
# tokenizer's codes of captioned zoo clips for GEN_STEPS (cosine over them; crops of the
# configuration's 24 token steps: 2.4 s at this tokenizer's step of 2 frames; `--max-steps 48`
# would give 4.8 s at twice the cost a step) and exports it, recording
# the tokenizer beside it; then trains the independent
# evaluator that `samor eval-generator` grades generated motion with (about a minute).
#
#   tools/train_shipped.sh [RUN_DIR] [STEPS] [GEN_STEPS] [FINETUNE_STEPS]
#                                              # default runs/shipped, 16000, 5235, 3000
#
# Run it in the background with one thread (about 5 hours on one core of the development
# machine); run it again to resume exactly where it stopped (it checkpoints every 200 steps).
# SAMOR_BIN names another samor binary (a copy that a rebuild does not replace mid-run),
# SAMOR_THREADS the tokenizer stages' threads (1 by default; a resume may change it),
# SAMOR_GEN_THREADS the generator's (2 by default: the shipped one trained as two replicas, and
# a data-parallel run depends on its replica count as an MPI job on its size).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
run="${1:-runs/shipped}"
steps="${2:-16000}"
shared="$(cd .. && pwd)/shared/data/bvh"
[[ -d "$shared" ]] || { echo "train_shipped.sh: $shared not found (the licensed real files come from there)"; exit 1; }
# The licensed files, linked into one folder (the training reads directories).
licensed="$run.licensed_bvh"
mkdir -p "$licensed"
for f in human_cmu31/01_01.bvh human_cmu31/01_03.bvh human_cmu31/cmu_12_01_walk.bvh human_cmu43/08_01_trimmed.bvh \
         human_makehuman163/benchmark.bvh human_makehuman163/face-poseunits.bvh human_makehuman173/tpose.bvh \
         human_makehuman75/dance1.bvh human_makehuman75/walk1.bvh human_makehuman75/zombieWalk1.bvh; do
  grep -q "^| $f |.*| \(YES\|YES (CC0)\|YES (CMU[^|]*)\) |" "$shared/SOURCES.md" ||
    { echo "train_shipped.sh: $f is not marked YES or CC0 in SOURCES.md"; exit 1; }
  mkdir -p "$licensed/$(dirname "$f")"
  ln -sf "$shared/$f" "$licensed/$f"
done
bin="${SAMOR_BIN:-build/release/examples/samor}"
threads="${SAMOR_THREADS:-1}"
[[ -x "$bin" ]] || { cmake --preset release && cmake --build --preset release --target samor_cli; }
recipe=(--config small --zoo-clips 4000 --bvh "$licensed" --seed 1 --downsample 2 --rotation-std-floor 0.25 --threads "$threads")
resume=()
[[ -f "$run/checkpoint.safetensors" ]] && resume=(--resume)
"$bin" train --out "$run" "${recipe[@]}" --steps "$steps" "${resume[@]}"
tuned="$run.finetune"
tuned_from=(--init-from "$run")
[[ -f "$tuned/checkpoint.safetensors" ]] && tuned_from=(--resume)
"$bin" train --out "$tuned" "${recipe[@]}" --steps "${4:-3000}" --root-augmentation 0.5 "${tuned_from[@]}"
# The soup (docs/QUALITY.md, "A soup of fine-tunes"): three more fine-tunes of that model, each on
# 8000 new zoo clips of its own seed (2, 3, 4) and the licensed files, the mean of their weights
# with seed 2's codebooks, then those codebooks' running means re-fitted to the averaged encoder
# (--lr 0: no weight moves) on the recipe's data.
soup_parts=()
for s in 2 3 4; do
  part="$run.soup_s$s"
  part_from=(--init-from "$tuned")
  [[ -f "$part/checkpoint.safetensors" ]] && part_from=(--resume)
  "$bin" train --out "$part" --config small --zoo-clips 8000 --bvh "$licensed" --seed "$s" --downsample 2 \
    --rotation-std-floor 0.25 --threads "$threads" --steps 6000 --root-augmentation 0.5 "${part_from[@]}"
  soup_parts+=(--model "$part")
done
[[ -f "$run.soup.safetensors" ]] || "$bin" average "${soup_parts[@]}" --codebooks-from 0 --out "$run.soup.safetensors"
refit="$run.refit"
refit_from=(--init-from "$run.soup.safetensors")
[[ -f "$refit/checkpoint.safetensors" ]] && refit_from=(--resume)
"$bin" train --out "$refit" "${recipe[@]}" --steps 500 --lr 0 --root-augmentation 0.5 "${refit_from[@]}"
mkdir -p models/samor-small
"$bin" export --model "$refit" --out models/samor-small/tokenizer.safetensors
gen="$run.generator"
gen_resume=()
[[ -f "$gen/checkpoint.safetensors" ]] && gen_resume=(--resume)
"$bin" train-generator --tokenizer models/samor-small --out "$gen" --steps "${3:-5235}" --seed 2 --threads "${SAMOR_GEN_THREADS:-2}" "${gen_resume[@]}"
"$bin" export-generator --generator "$gen" --out models/samor-small/generator.safetensors --tokenizer-ref tokenizer.safetensors
# The independent evaluator of generated motion: trained apart from the generator, on motion,
# not codes, so the tokenizer or the generator changing does not touch it, and on clips of a zoo
# seed no generator trains on (1000: a zoo seed's first clips are the same for any count, so the
# evaluator of seed 2 had trained on the very clips a generator of seed 2 trains on).
ev="$run.evaluator"
ev_resume=()
[[ -f "$ev/checkpoint.safetensors" ]] && ev_resume=(--resume)
"$bin" train-evaluator --out "$ev" --seed 1000 --threads "$threads" "${ev_resume[@]}"
cp "$ev/evaluator.safetensors" models/samor-small/evaluator.safetensors
