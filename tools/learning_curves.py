#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
# Learning curves of `samor train` runs, side by side: the validation nMPJPE (validation.csv)
# against the step and against the training time (the sum of log.csv's per-step seconds), one
# line per arm, each the mean over that arm's runs (seeds) at the steps they all validated.
# Writes an SVG (two panels, log-scaled error, a legend; no dependencies) and the table of
# the means as CSV beside it.
#
#   tools/learning_curves.py OUT.svg LABEL=RUN[,RUN...] [LABEL=RUN[,RUN...] ...]
#   tools/learning_curves.py docs/quality/arch.svg base=runs/base_s1,runs/base_s2 ds2=runs/ds2_s1
import csv
import math
import os
import sys


def read_run(run):
    """{step: nmpjpe} and {step: seconds trained until then} of one run directory."""
    val = {}
    with open(os.path.join(run, "validation.csv")) as f:
        for row in csv.DictReader(f):
            val[int(row["step"])] = float(row["nmpjpe"])
    seconds, total = {}, 0.0
    with open(os.path.join(run, "log.csv")) as f:
        for row in csv.DictReader(f):
            total += float(row["seconds"])
            seconds[int(row["step"])] = total
    return val, seconds


def arm_curve(runs):
    """(steps, mean nmpjpe, mean seconds) over the steps every run validated at."""
    data = [read_run(r) for r in runs]
    steps = sorted(set.intersection(*(set(v) for v, _ in data)))
    steps = [s for s in steps if all(s in sec for _, sec in data)]
    err = [sum(v[s] for v, _ in data) / len(data) for s in steps]
    sec = [sum(sec[s] for _, sec in data) / len(data) for s in steps]
    return steps, err, sec


def main():
    if len(sys.argv) < 3 or any("=" not in a for a in sys.argv[2:]):
        sys.exit("usage: learning_curves.py OUT.svg LABEL=RUN[,RUN...] ...")
    out = sys.argv[1]
    arms = []
    for a in sys.argv[2:]:
        label, runs = a.split("=", 1)
        steps, err, sec = arm_curve(runs.split(","))
        if not steps:
            sys.exit(f"learning_curves.py: the runs of '{label}' share no validated step")
        arms.append((label, steps, err, sec, len(runs.split(","))))

    with open(os.path.splitext(out)[0] + ".csv", "w") as f:
        f.write("arm,runs,step,seconds,validation_nmpjpe\n")
        for label, steps, err, sec, n in arms:
            for s, e, t in zip(steps, err, sec):
                f.write(f"{label},{n},{s},{t:.1f},{e:.5f}\n")

    colours = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf", "#7f7f7f"]
    W, H, pad_l, pad_b, pad_t, pad_r, gap = 920, 380, 60, 44, 28, 16, 60
    pw = (W - pad_l - pad_r - gap) / 2
    ph = H - pad_t - pad_b
    all_err = [e for _, _, err, _, _ in arms for e in err]
    ylo, yhi = math.log10(min(all_err) * 0.9), math.log10(max(all_err) * 1.1)
    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif" font-size="12">',
           f'<rect width="{W}" height="{H}" fill="white"/>']
    for panel, (xname, xi) in enumerate([("step", 1), ("training time (s)", 3)]):
        x0 = pad_l + panel * (pw + gap)
        xs = [x for arm in arms for x in arm[xi]]
        xlo, xhi = 0.0, max(xs) * 1.02
        px = lambda v: x0 + (v - xlo) / (xhi - xlo) * pw
        py = lambda v: pad_t + (yhi - math.log10(v)) / (yhi - ylo) * ph
        svg.append(f'<rect x="{x0}" y="{pad_t}" width="{pw}" height="{ph}" fill="none" stroke="#888"/>')
        # y grid: 1, 2, 5 per decade
        d = math.floor(ylo)
        while d <= yhi:
            for m in (1, 2, 5):
                v = m * 10 ** d
                if ylo <= math.log10(v) <= yhi:
                    y = py(v)
                    svg.append(f'<line x1="{x0}" x2="{x0 + pw}" y1="{y:.1f}" y2="{y:.1f}" stroke="#eee"/>')
                    svg.append(f'<text x="{x0 - 4}" y="{y + 4:.1f}" text-anchor="end">{v:g}</text>')
            d += 1
        for k in range(6):
            v = xlo + (xhi - xlo) * k / 5
            svg.append(f'<text x="{px(v):.1f}" y="{pad_t + ph + 16}" text-anchor="middle">{v:.0f}</text>')
        svg.append(f'<text x="{x0 + pw / 2}" y="{H - 8}" text-anchor="middle">{xname}</text>')
        if panel == 0:
            svg.append(f'<text x="14" y="{pad_t + ph / 2}" transform="rotate(-90 14 {pad_t + ph / 2})" '
                       f'text-anchor="middle">validation nMPJPE</text>')
        for i, (label, steps, err, sec, n) in enumerate(arms):
            xv = steps if xi == 1 else sec
            pts = " ".join(f"{px(x):.1f},{py(e):.1f}" for x, e in zip(xv, err))
            c = colours[i % len(colours)]
            svg.append(f'<polyline points="{pts}" fill="none" stroke="{c}" stroke-width="2"/>')
            for x, e in zip(xv, err):
                svg.append(f'<circle cx="{px(x):.1f}" cy="{py(e):.1f}" r="2.5" fill="{c}"/>')
    for i, (label, _, _, _, n) in enumerate(arms):
        c = colours[i % len(colours)]
        y = pad_t + 14 + 16 * i
        svg.append(f'<line x1="{pad_l + pw - 150}" x2="{pad_l + pw - 130}" y1="{y - 4}" y2="{y - 4}" stroke="{c}" stroke-width="2"/>')
        svg.append(f'<text x="{pad_l + pw - 124}" y="{y}">{label} ({n} run{"s" if n > 1 else ""})</text>')
    svg.append("</svg>")
    with open(out, "w") as f:
        f.write("\n".join(svg) + "\n")
    print(f"wrote {out} and {os.path.splitext(out)[0]}.csv")


main()
