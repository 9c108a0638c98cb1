#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Reads the BVH files samor exports with three.js's BVHLoader (an independent reader: the web's)
# and checks that three.js places every joint where samor meant it to be.
#
#   tools/threejs_export_check.sh TEST_IO
#
# TEST_IO is build/<preset>/tests/samor_test_io: its hidden case [write_exports] writes the cases
# of tests/io/export_cases.hpp as samor writes them (the zoo, IK exports of zoo and real rigs)
# with their intended joint positions. tools/threejs/threejs_fk.mjs (Node, three 0.160.0 from
# tools/threejs/package-lock.json, installed there with `npm ci` when missing) plays each with
# three's AnimationMixer; the positions must agree within 1e-5 of the pose's extent plus 1e-5
# (three keeps keyframes in float32). Files with position channels below the root are listed and
# not compared: three.js adds OFFSET to a position channel, samor and Blender take the channel as
# the translation, and below the root OFFSET is also the bone, so no file reads the same in both
# conventions (samor writes the root's OFFSET as 0, io::portable_skeleton, so roots agree).
# Joint names with ':' are written '_' for three.js, whose animation bindings cannot address
# them. Exit 77 (ctest: skipped) without Node and npm or when three cannot be installed.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
exporter="${1:?usage: threejs_export_check.sh TEST_IO}"
tool="$here/tools/threejs"

command -v node >/dev/null || { echo "skipped: node not found (Debian: apt-get install nodejs npm)"; exit 77; }
if [[ ! -f "$tool/node_modules/three/examples/jsm/loaders/BVHLoader.js" ]]; then
  command -v npm >/dev/null || { echo "skipped: npm not found to install three (Debian: apt-get install npm)"; exit 77; }
  (cd "$tool" && npm ci --no-audit --no-fund >/dev/null 2>&1) || { echo "skipped: npm ci could not install three into $tool"; exit 77; }
fi

source "$(dirname "${BASH_SOURCE[0]}")/export_cases.sh"
write_export_cases "$exporter"
for n in "${names[@]}"; do
  # ':' in ROOT / JOINT names becomes '_' (three's PropertyBinding cannot bind such names).
  sed -E '/^[[:space:]]*(ROOT|JOINT)[[:space:]]/ s/:/_/g' "$tmp/$n.bvh" >"$tmp/$n.three.bvh"
  node "$tool/threejs_fk.mjs" "$tmp/$n.three.bvh" "$tmp/$n.three.json" >"$tmp/$n.log" 2>&1 ||
    { echo "three.js failed on $n.bvh:" >&2; cat "$tmp/$n.log" >&2; exit 1; }
  if grep -q "No target node found" "$tmp/$n.log"; then echo "three.js could not bind every track of $n.bvh:" >&2; head "$tmp/$n.log" >&2; exit 1; fi
done

python3 - "$tmp" "${names[@]}" <<'PY'
import json, math, os, re, sys
tmp, names = sys.argv[1], sys.argv[2:]
bad = compared = 0
for n in names:
    text = open(os.path.join(tmp, n + ".bvh")).read()
    # Joints below the root with position channels: not comparable across the two conventions.
    blocks = re.findall(r"^\s*JOINT\s.*\n\s*\{\s*\n\s*OFFSET[^\n]*\n\s*CHANNELS\s+\d+([^\n]*)", text, re.M)
    inner = sum(1 for b in blocks if "position" in b)
    if inner:
        print(f"not compared {n}: {inner} joints below the root have position channels (three.js adds OFFSET to them)")
        continue
    want = json.load(open(os.path.join(tmp, n + ".intended.json")))
    got = json.load(open(os.path.join(tmp, n + ".three.json")))
    if [s.replace(":", "_") for s in want["names"]] != got["names"]:
        print(f"{n}: three.js's bones {got['names']} are not the joints {want['names']}")
        bad += 1
        continue
    T = len(want["frames"])
    if len(got["frames"]) != T:
        print(f"{n}: three.js played {len(got['frames'])} frames, the file has {T}")
        bad += 1
        continue
    extent = max(abs(v) for f in want["frames"] for p in f for v in p)
    tol = 1e-5 * extent + 1e-5
    worst, where = 0.0, ""
    for t in range(T):
        for k, (a, b) in enumerate(zip(got["frames"][t], want["frames"][t])):
            d = math.dist(a, b)
            if d > worst:
                worst, where = d, f"frame {t}, joint {want['names'][k]}"
    compared += 1
    ok = worst <= tol
    print(f"{'ok  ' if ok else 'FAIL'} {n}: {len(want['names'])} joints x {T} frames, worst {worst:.3g} ({where}), tolerance {tol:.3g}")
    bad += not ok
if compared == 0:
    print("no case could be compared")
    sys.exit(1)
print(f"{compared} files compared, {bad} failed")
sys.exit(1 if bad else 0)
PY
