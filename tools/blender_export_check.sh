#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Imports the BVH files samor exports into Blender (the reference BVH client) and checks that
# Blender places every joint where samor meant it to be.
#
#   tools/blender_export_check.sh TEST_IO [SHARED_DIR] [--fixtures DIR]
#
# TEST_IO is build/<preset>/tests/samor_test_io: its hidden case [write_exports]
# (tests/io/test_bvh_export.cpp) writes the cases of tests/io/export_cases.hpp (zoo clips as `samor zoo` writes them, IK
# exports of zoo and real rigs as `samor reconstruct/transfer/generate` write them) with their
# intended joint positions. Each file goes through SHARED_DIR/tools/blender_fk.py (Blender's
# importer, no axis conversion, no scale); the positions must agree within 1e-5 of the pose's
# extent plus 1e-5 (Blender computes in float32). --fixtures DIR also stores Blender's
# positions as DIR/NAME.json (7 significant digits) for tests/io/test_bvh_export.cpp, which
# checks them on machines without Blender. Exit 77 (ctest: skipped) without Blender or
# SHARED_DIR.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
exporter="${1:?usage: blender_export_check.sh TEST_IO [SHARED_DIR] [--fixtures DIR]}"
shared="${2:-$here/../shared}"
fixtures=""
if [[ "${3:-}" == "--fixtures" ]]; then fixtures="${4:?--fixtures needs a directory}"; fi

command -v blender >/dev/null || { echo "skipped: blender not found (Debian: apt-get install blender)"; exit 77; }
[[ -f "$shared/tools/blender_fk.py" ]] || { echo "skipped: no $shared/tools/blender_fk.py"; exit 77; }

source "$(dirname "${BASH_SOURCE[0]}")/export_cases.sh"
write_export_cases "$exporter"
for n in "${names[@]}"; do
  blender -b --factory-startup --python "$shared/tools/blender_fk.py" -- "$tmp/$n.bvh" "$tmp/$n.blender.json" \
    >"$tmp/$n.log" 2>&1 || { echo "blender failed on $n.bvh:" >&2; cat "$tmp/$n.log" >&2; exit 1; }
  [[ -s "$tmp/$n.blender.json" ]] || { echo "blender wrote nothing for $n.bvh:" >&2; cat "$tmp/$n.log" >&2; exit 1; }
done

python3 - "$tmp" "$fixtures" "${names[@]}" <<'PY'
import json, math, os, sys
tmp, fixtures, names = sys.argv[1], sys.argv[2], sys.argv[3:]
bad = 0
for n in names:
    want = json.load(open(os.path.join(tmp, n + ".intended.json")))
    got = json.load(open(os.path.join(tmp, n + ".blender.json")))
    if got["names"] != want["names"]:
        print(f"{n}: Blender's bones {got['names']} are not the joints {want['names']}")
        bad += 1
        continue
    # Blender may report a frame more than the file has: compare the frames both have.
    T = min(len(got["frames"]), len(want["frames"]))
    extent = max(abs(v) for f in want["frames"] for p in f for v in p)
    tol = 1e-5 * extent + 1e-5
    worst, where = 0.0, ""
    for t in range(T):
        for k, (a, b) in enumerate(zip(got["frames"][t], want["frames"][t])):
            d = math.dist(a, b)
            if d > worst:
                worst, where = d, f"frame {t}, joint {want['names'][k]}"
    ok = worst <= tol and T == len(want["frames"])
    bad += not ok
    print(f"{'ok  ' if ok else 'FAIL'} {n}: {len(want['names'])} joints, {T} frames, largest difference "
          f"{worst:.3g} ({where}), extent {extent:.3g}, tolerance {tol:.3g}")
    if fixtures:
        os.makedirs(fixtures, exist_ok=True)
        frames = [[[float("%.7g" % v) for v in p] for p in f] for f in got["frames"][:len(want["frames"])]]
        json.dump({"case": n, "generator": "Blender import_anim.bvh via shared/tools/blender_fk.py of "
                   "tests/io/export_cases.hpp (tools/blender_export_check.sh)",
                   "names": got["names"], "frames": frames},
                  open(os.path.join(fixtures, n + ".json"), "w"), separators=(",", ":"))
sys.exit(1 if bad else 0)
PY
