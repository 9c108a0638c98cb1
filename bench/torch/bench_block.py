#!/usr/bin/python3
# SPDX-License-Identifier: MIT
"""PyTorch counterpart of bench/bench_nn.cpp: the same layers, shapes and modes.

  block/spatial   pre-LN transformer block on x (256, 24, 128), graph bias (4, 24, 24)
                  repeated to a float attn_mask (B*H, L, L), key_padding_mask (256, 24)
                  with the last 2 joints padded
  block/temporal  the same block on x (384, 16, 128), no bias, no mask
  attn/*          nn.MultiheadAttention (batch_first, self-attention) alone
  linear_fwdbwd   nn.Linear(128, 512) on (6144, 128)

Modes: fwd_nograd (torch.no_grad), fwd (autograd recording), fwdbwd (loss = (out * R).sum(),
backward). x requires grad, the bias does not; gradients accumulate (no zero_grad).

Run (the project's best setting: torch threads 2 with OpenBLAS single-threaded):
  OPENBLAS_NUM_THREADS=1 /usr/bin/python3 bench/torch/bench_block.py --threads 2 1
OpenBLAS's environment is set before torch is imported (openblas_env.py): OPENBLAS_CORETYPE and
OPENBLAS_L2_SIZE removed; --openblas-threads N [N ...] runs once per OpenBLAS thread count (default:
OPENBLAS_NUM_THREADS if set, else 1).
torch must find OpenBLAS as libblas.so.3 (it warns when its GEMM is slow): see
bench/RESULTS.md, "Autograd and modules vs PyTorch", for the exact environment.
"""
import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import openblas_env  # noqa: E402

openblas_env.configure(default_threads=(1,))  # before torch loads OpenBLAS
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402

D, HEADS, FF = 128, 4, 4


class Block(nn.Module):
    def __init__(self):
        super().__init__()
        self.ln1 = nn.LayerNorm(D)
        self.attn = nn.MultiheadAttention(D, HEADS, batch_first=True)
        self.ln2 = nn.LayerNorm(D)
        self.ff1 = nn.Linear(D, FF * D)
        self.act = nn.GELU()
        self.ff2 = nn.Linear(FF * D, D)

    def forward(self, x, attn_mask=None, key_padding_mask=None):
        y = self.ln1(x)
        h = x + self.attn(y, y, y, attn_mask=attn_mask, key_padding_mask=key_padding_mask,
                          need_weights=False)[0]
        return h + self.ff2(self.act(self.ff1(self.ln2(h))))


class Attn(nn.Module):
    def __init__(self):
        super().__init__()
        self.attn = nn.MultiheadAttention(D, HEADS, batch_first=True)

    def forward(self, x, attn_mask=None, key_padding_mask=None):
        return self.attn(x, x, x, attn_mask=attn_mask, key_padding_mask=key_padding_mask,
                         need_weights=False)[0]


def inputs(shape):
    g = torch.Generator().manual_seed(11)
    n, l = (256, 24) if shape == "spatial" else (384, 16)
    x = torch.randn(n, l, D, generator=g).requires_grad_(True)
    r = torch.randn(n, l, D, generator=g)
    if shape == "spatial":
        bias = torch.randn(HEADS, l, l, generator=g) * 0.5
        attn_mask = bias.repeat(n, 1, 1)  # (B*H, L, L): batch b, head h at b*H + h
        kpm = torch.zeros(n, l, dtype=torch.bool)
        kpm[:, l - 2:] = True
        return x, r, attn_mask, kpm
    return x, r, None, None


def timeit(fn, min_time):
    for _ in range(3):
        fn()
    iters, elapsed = 1, 0.0
    while True:
        t0 = time.perf_counter()
        for _ in range(iters):
            fn()
        elapsed = time.perf_counter() - t0
        if elapsed >= min_time:
            return elapsed / iters
        iters = max(iters * 2, int(iters * min_time / max(elapsed, 1e-9) * 1.2))


def bench_module(mod, shape, mode, min_time):
    x, r, am, kpm = inputs(shape)
    if mode == "fwd_nograd":
        def fn():
            with torch.no_grad():
                mod(x, am, kpm)
    elif mode == "fwd":
        def fn():
            mod(x, am, kpm)
    else:
        def fn():
            (mod(x, am, kpm) * r).sum().backward()
    return timeit(fn, min_time)


def bench_linear(min_time):
    torch.manual_seed(5)
    lin = nn.Linear(128, 512)
    x = torch.randn(6144, 128).requires_grad_(True)
    r = torch.randn(6144, 512)

    def fn():
        (lin(x) * r).sum().backward()
    return timeit(fn, min_time)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, nargs="+", default=[2, 1])
    ap.add_argument("--min-time", type=float, default=1.0, help="seconds per measurement")
    ap.add_argument("--repetitions", type=int, default=3, help="median of this many measurements")
    args = ap.parse_args()
    print(f"torch {torch.__version__}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}",
          file=sys.stderr)
    # Debian's torch calls whatever libblas.so.3 resolves to; the reference (netlib) BLAS
    # makes every GEMM ~50x slower and the comparison meaningless.
    torch.set_num_threads(1)
    a = torch.randn(512, 512)
    gflops = 2 * 512 ** 3 * 5 / (timeit(lambda: a @ a, 0.2) * 5) * 1e-9
    print(f"torch GEMM 512^3, torch threads 1, OpenBLAS threads {os.environ.get('OPENBLAS_NUM_THREADS')}: {gflops:.1f} GFLOP/s",
          file=sys.stderr)
    if gflops < 20:
        print("WARNING: torch runs on a slow BLAS (netlib?); install libopenblas0-pthread or put its "
              "libblas.so.3 first on LD_LIBRARY_PATH (see bench/RESULTS.md)", file=sys.stderr)
    torch.manual_seed(3)
    mods = {"block": Block(), "attn": Attn()}
    rows = []
    for t in args.threads:
        torch.set_num_threads(t)
        for name, mod in mods.items():
            for shape in ("spatial", "temporal"):
                for mode in ("fwd_nograd", "fwd", "fwdbwd"):
                    ts = sorted(bench_module(mod, shape, mode, args.min_time) for _ in range(args.repetitions))
                    rows.append((f"{name}/{shape}/{mode}", t, ts[len(ts) // 2]))
                    print(f"{rows[-1][0]:32s} threads {t}  {rows[-1][2] * 1e3:9.3f} ms", flush=True)
        ts = sorted(bench_linear(args.min_time) for _ in range(args.repetitions))
        rows.append(("linear_fwdbwd", t, ts[len(ts) // 2]))
        print(f"{rows[-1][0]:32s} threads {t}  {rows[-1][2] * 1e3:9.3f} ms", flush=True)
    print("\n| benchmark | torch threads | ms / iteration |\n|---|---|---|")
    for name, t, s in rows:
        print(f"| {name} | {t} | {s * 1e3:.3f} |")


if __name__ == "__main__":
    main()
