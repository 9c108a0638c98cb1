#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Reads the BVH files samor exports with Assimp (Debian assimp-utils: another independent reader,
# the one most C++ engines and converters use) and checks that Assimp's scene places every joint
# where samor meant it to be.
#
#   tools/assimp_export_check.sh TEST_IO
#
# TEST_IO is build/<preset>/tests/samor_test_io: its hidden case [write_exports] writes the cases
# of tests/io/export_cases.hpp (the zoo, IK exports of zoo and real rigs) with their intended
# joint positions. `assimp dump` writes each file's scene as XML: the node tree (joints and
# EndSite_ nodes) and per node position keys and rotation keys (quaternions x y z w, printed to 6
# decimals). World positions come from composing translation * rotation down the tree, frame by
# frame; they must agree within 2e-5 of the pose's extent plus 2e-6 (the dump's digits). Unlike
# three.js, Assimp takes a position channel below the root as the joint's translation (as samor
# and Blender do), so every case is compared, the chicken's six channels per joint included.
# Exit 77 (ctest: skipped) without `assimp`.
set -euo pipefail
exporter="${1:?usage: assimp_export_check.sh TEST_IO}"
command -v assimp >/dev/null || { echo "skipped: assimp not found (Debian: apt-get install assimp-utils)"; exit 77; }

source "$(dirname "${BASH_SOURCE[0]}")/export_cases.sh"
write_export_cases "$exporter"
for n in "${names[@]}"; do
  assimp dump "$tmp/$n.bvh" "$tmp/$n.assxml" >"$tmp/$n.log" 2>&1 ||
    { echo "assimp could not read $n.bvh:" >&2; tail -5 "$tmp/$n.log" >&2; exit 1; }
done

python3 - "$tmp" "${names[@]}" <<'PY'
import json, math, os, sys
import xml.etree.ElementTree as ET

def quat_matrix(x, y, z, w):
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]

def mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]

def apply(r, v):
    return [sum(r[i][k] * v[k] for k in range(3)) for i in range(3)]

def floats(text):
    return [float(v) for v in text.split()]

def keys(anim, tag):
    lst = anim.find(tag + "List")
    return [floats(k.text) for k in lst] if lst is not None else []

tmp, names = sys.argv[1], sys.argv[2:]
bad = compared = 0
for n in names:
    want = json.load(open(os.path.join(tmp, n + ".intended.json")))
    root = ET.parse(os.path.join(tmp, n + ".assxml")).getroot()
    scene = root.find("Scene")
    parent = {}
    order = []
    def walk(node, p):
        order.append(node.get("name"))
        parent[node.get("name")] = p
        lst = node.find("NodeList")
        for c in (lst if lst is not None else []):
            walk(c, node.get("name"))
    walk(scene.find("Node"), None)
    joints = [j for j in order if not j.startswith("EndSite_")]
    if joints != want["names"]:
        print(f"FAIL {n}: Assimp's nodes {joints} are not the joints {want['names']}")
        bad += 1
        continue
    anims = {a.get("node"): a for a in scene.iter("NodeAnim")}
    missing = [j for j in joints if j not in anims]
    if missing:
        print(f"FAIL {n}: no animation channel for {missing}")
        bad += 1
        continue
    pos = {j: keys(anims[j], "PositionKey") for j in joints}
    rot = {j: keys(anims[j], "RotationKey") for j in joints}
    T = len(want["frames"])
    if any(len(rot[j]) != T or len(pos[j]) not in (1, T) for j in joints):
        print(f"FAIL {n}: Assimp's keys do not cover the {T} frames")
        bad += 1
        continue
    extent = max(abs(v) for f in want["frames"] for p in f for v in p)
    tol = 2e-5 * extent + 2e-6
    worst, where = 0.0, ""
    for t in range(T):
        world = {}
        for k, j in enumerate(joints):
            r = quat_matrix(*rot[j][t])
            p = pos[j][t if len(pos[j]) == T else 0]
            if parent[j] is None:
                world[j] = (r, p)
            else:
                pr, pp = world[parent[j]]
                world[j] = (mul(pr, r), [a + b for a, b in zip(pp, apply(pr, p))])
            d = math.dist(world[j][1], want["frames"][t][k])
            if d > worst:
                worst, where = d, f"frame {t}, joint {j}"
    compared += 1
    ok = worst <= tol
    print(f"{'ok  ' if ok else 'FAIL'} {n}: {len(joints)} joints x {T} frames, worst {worst:.3g} ({where}), tolerance {tol:.3g}")
    bad += not ok
if compared == 0:
    print("no case could be compared")
    sys.exit(1)
print(f"{compared} files compared, {bad} failed")
sys.exit(1 if bad else 0)
PY
