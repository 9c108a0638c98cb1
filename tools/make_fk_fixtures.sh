#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Regenerates tests/io/fixtures/bvh_fk/*.json: global joint positions of the first frames of
# a few shared BVH files (one per rig family) as Blender's own BVH importer computes them.
#
#   tools/make_fk_fixtures.sh [SHARED_DIR] [FRAMES]     (defaults: ../shared, 3)
#
# Needs Blender (Debian: apt-get install -y blender; 3.4 was used). It runs
# SHARED_DIR/tools/blender_fk.py, which imports with axis_forward='Y', axis_up='Z',
# global_scale=1: no axis conversion, no scale, so the positions are in the file's own units
# and axes, directly comparable to samor::forward_kinematics. Blender numbers frames from 1;
# its frame 1 is the file's first data line. Each fixture keeps the first FRAMES frames (at
# most the file's Frames: count; Blender may report one more),
# rounded to 7 significant digits (Blender computes in float32 anyway).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
shared="$(cd "${1:-$here/../shared}" && pwd)"
frames="${2:-3}"
out="$here/tests/io/fixtures/bvh_fk"
command -v blender >/dev/null || { echo "make_fk_fixtures.sh: blender not found (apt-get install -y blender)" >&2; exit 1; }
mkdir -p "$out"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

# One file per rig family: CMU (ZYX root, ZXY/ZYX mixed), Mixamo (':' names), the dog (body
# along +Z), the chicken (6 channels on every joint, translations != OFFSET), Z-up with mixed
# orders per joint, MakeHuman (position channels differing from OFFSET), the rigid object.
files=(
  human_cmu43/08_01_trimmed.bvh
  human_mixamo55/test_freebvh.bvh
  dog/Dog_example.bvh
  chicken/Chicken_EggLaying.bvh
  human_pybvh24/bvh_test1.bvh
  human_makehuman163/benchmark.bvh
  human_pybvh23/bvh_test2.bvh
)
for rel in "${files[@]}"; do
  name="$(echo "${rel%.bvh}" | tr '/' '_')"
  blender -b --factory-startup --python "$shared/tools/blender_fk.py" -- "$shared/data/bvh/$rel" "$tmp/$name.json" \
    >"$tmp/$name.log" 2>&1 || { cat "$tmp/$name.log" >&2; exit 1; }
  python3 - "$tmp/$name.json" "$out/$name.json" "$rel" "$frames" "$shared/data/bvh/$rel" <<'PY'
import json, re, sys
src, dst, rel, n, bvh = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
# Blender may report a frame more than the file has: keep at most the file's own count.
n = min(n, int(re.search(r"Frames:\s*(\d+)", open(bvh, errors="replace").read()).group(1)))
d = json.load(open(src))
frames = [[[float("%.7g" % v) for v in p] for p in f] for f in d["frames"][:n]]
json.dump({"source": rel, "generator": "Blender import_anim.bvh via shared/tools/blender_fk.py "
           "(axis_forward=Y, axis_up=Z, global_scale=1: file units and axes)",
           "names": d["names"], "frames": frames}, open(dst, "w"), separators=(",", ":"))
PY
  echo "$rel -> tests/io/fixtures/bvh_fk/$name.json ($(wc -c <"$out/$name.json") bytes)"
done
