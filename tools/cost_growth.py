#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
# How the `small` tokenizer's cost grows with the joint count J, the window T and the batch B:
# runs bench_tokenizer's tokenizer_small_growth/* (one factor at a time around the main job's
# J = 57, T = 32, B = 16, one thread) and writes a table (CSV) and a plot (SVG, no dependencies):
# time per training step and per encode+decode, and the peak of tensor storage, each against the
# factor, on log-log axes with the linear and quadratic slopes drawn through the base point.
#
#   tools/cost_growth.py [BENCH_BINARY] [OUT_PREFIX]
#       default build/release/bench/bench_tokenizer, docs/quality/cost_growth (.csv, .svg)
import json
import math
import subprocess
import sys

binary = sys.argv[1] if len(sys.argv) > 1 else "build/release/bench/bench_tokenizer"
prefix = sys.argv[2] if len(sys.argv) > 2 else "docs/quality/cost_growth"

run = subprocess.run([binary, "--benchmark_filter=tokenizer_small_growth", "--benchmark_min_time=0.5",
                      "--benchmark_format=json"], capture_output=True, text=True, check=True)
rows = []
for b in json.loads(run.stdout)["benchmarks"]:
    name = b["name"]  # tokenizer_small_growth/train_step/J:57/T:32/B:16/real_time
    parts = name.split("/")
    args = {p.split(":")[0]: int(p.split(":")[1]) for p in parts if ":" in p}
    rows.append({"kind": parts[1], "J": args["J"], "T": args["T"], "B": args["B"], "ms": b["real_time"],
                 "gflops": b["FLOP/s"] / 1e9, "peak_mib": b["peak_MiB"]})

with open(prefix + ".csv", "w") as f:
    f.write("kind,J,T,B,ms,gflop_per_s,peak_mib\n")
    for r in rows:
        f.write(f"{r['kind']},{r['J']},{r['T']},{r['B']},{r['ms']:.3f},{r['gflops']:.1f},{r['peak_mib']:.1f}\n")

# One panel per (kind, factor): the series where only that factor moves from the base shape.
base = {"train_step": {"J": 57, "T": 32, "B": 16}, "encode_decode": {"J": 57, "T": 32, "B": 1}}
panels = []
for kind in ("train_step", "encode_decode"):
    for factor in ("J", "T", "B"):
        others = [k for k in ("J", "T", "B") if k != factor]
        pts = sorted((r[factor], r["ms"], r["peak_mib"]) for r in rows
                     if r["kind"] == kind and all(r[o] == base[kind][o] for o in others))
        if len(pts) >= 2:
            panels.append((kind, factor, pts))

W, H, pad = 300, 230, 46
cols = 3
svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{cols * W}" height="{H * math.ceil(len(panels) / cols) + 30}" '
       'font-family="sans-serif" font-size="11">',
       '<rect width="100%" height="100%" fill="white"/>',
       f'<text x="8" y="18" font-size="13">samor small tokenizer: cost against J, T, B (log-log; blue time, red peak '
       'tensor memory; grey: slope 1 and 2 through the base shape)</text>']
for i, (kind, factor, pts) in enumerate(panels):
    ox, oy = (i % cols) * W, 30 + (i // cols) * H
    xs = [p[0] for p in pts]
    x0, x1 = math.log(min(xs)), math.log(max(xs))

    def px(x):
        return ox + pad + (math.log(x) - x0) / (x1 - x0) * (W - pad - 12)

    def series(vals):
        lo, hi = math.log(min(vals)), math.log(max(vals))
        hi = max(hi, lo + 1e-9)
        return lambda v: oy + H - pad + 6 - (math.log(v) - lo) / (hi - lo) * (H - pad - 20), lo, hi

    svg.append(f'<rect x="{ox + pad}" y="{oy + 14}" width="{W - pad - 12}" height="{H - pad - 8}" fill="none" stroke="#999"/>')
    svg.append(f'<text x="{ox + pad}" y="{oy + 10}">{kind} vs {factor}</text>')
    ms = [p[1] for p in pts]
    py, lo, hi = series(ms)
    # Reference slopes through the base point, in the time series' scale.
    b = base[kind][factor]
    bt = next(p[1] for p in pts if p[0] == b) if b in xs else ms[0]
    for slope in (1, 2):
        a, z = min(xs), max(xs)
        ya, yz = bt * (a / b) ** slope, bt * (z / b) ** slope
        ya, yz = min(max(ya, math.exp(lo)), math.exp(hi)), min(max(yz, math.exp(lo)), math.exp(hi))
        xa = b * (ya / bt) ** (1 / slope)
        xz = b * (yz / bt) ** (1 / slope)
        svg.append(f'<line x1="{px(xa):.1f}" y1="{py(ya):.1f}" x2="{px(xz):.1f}" y2="{py(yz):.1f}" stroke="#bbb" '
                   f'stroke-dasharray="{3 * slope},3"/>')
    svg.append('<polyline fill="none" stroke="#1f5fbf" stroke-width="2" points="' +
               " ".join(f"{px(x):.1f},{py(v):.1f}" for x, v, _ in pts) + '"/>')
    mem = [p[2] for p in pts]
    pm, _, _ = series(mem)
    svg.append('<polyline fill="none" stroke="#c0392b" stroke-width="2" points="' +
               " ".join(f"{px(x):.1f},{pm(m):.1f}" for x, _, m in pts) + '"/>')
    for x, v, m in pts:
        svg.append(f'<text x="{px(x) - 8:.1f}" y="{oy + H - pad + 20}">{x}</text>')
    svg.append(f'<text x="{ox + 4}" y="{oy + 26}" fill="#1f5fbf">{max(ms):.0f} ms</text>')
    svg.append(f'<text x="{ox + 4}" y="{oy + H - pad + 4}" fill="#1f5fbf">{min(ms):.1f}</text>')
    svg.append(f'<text x="{ox + W - 80}" y="{oy + 26}" fill="#c0392b">{max(mem):.0f} MiB</text>')
    svg.append(f'<text x="{ox + W - 80}" y="{oy + H - pad + 4}" fill="#c0392b">{min(mem):.0f}</text>')
svg.append("</svg>")
with open(prefix + ".svg", "w") as f:
    f.write("\n".join(svg) + "\n")
print(f"wrote {prefix}.csv and {prefix}.svg ({len(rows)} shapes)")
