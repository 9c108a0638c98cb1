# SPDX-License-Identifier: MIT
"""OpenBLAS's settings for the PyTorch side-by-side scripts, made before `import torch`.

torch 1.13 on Debian runs its matrix products in OpenBLAS, which reads its environment once, when
the library loads (at `import torch`):

- OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE pin the kernels OpenBLAS picks. A development machine of this
  project sets OPENBLAS_CORETYPE=Haswell in its environment: the AVX2 kernels instead of the CPU's
  own, and torch's tokenizer training step ran 1.11-1.41 s instead of 0.78-1.06 s. `configure`
  removes both (and says so) unless --keep-openblas-env is given: torch at its best, as the
  comparison needs.
- OPENBLAS_NUM_THREADS: OpenBLAS's own threads, apart from torch's (torch.set_num_threads). Which
  pair is fastest depends on the work (2026-12-25, AMD EPYC, 2 cores: the reference training step
  was fastest with OpenBLAS 1 x torch 2, its encode+decode with OpenBLAS 2 x torch 1; 2 x 2
  oversubscribes the cores and is slowest). `--openblas-threads 1 2` (the default) runs the script
  once per value, each in a process of its own, and prints the best setting of each benchmark.
"""
import argparse
import json
import os
import subprocess
import sys

PINNING = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")


def configure(default_threads=(1, 2)):
    """Call before `import torch`. Returns the argv left for the script's own parser. In a sweep
    over several OpenBLAS thread counts this process runs the script once per count, prints each
    run's output and the best setting of every benchmark, and exits."""
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--openblas-threads", type=int, nargs="+", default=None)
    ap.add_argument("--keep-openblas-env", action="store_true")
    known, rest = ap.parse_known_args()
    if "-h" in rest or "--help" in rest:
        print("OpenBLAS (bench/torch/openblas_env.py): --openblas-threads N [N ...] (default "
              f"{' '.join(map(str, default_threads))}; each in its own process, the best setting of each "
              "benchmark printed last), --keep-openblas-env (keep OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE)",
              file=sys.stderr)
    if not known.keep_openblas_env:
        for name in PINNING:
            if name in os.environ:
                print(f"openblas_env: unsetting {name}={os.environ.pop(name)} (pins OpenBLAS's kernels; "
                      "--keep-openblas-env keeps it)", file=sys.stderr)
    threads = known.openblas_threads
    if threads is None:
        threads = [int(os.environ["OPENBLAS_NUM_THREADS"])] if "OPENBLAS_NUM_THREADS" in os.environ \
            else list(default_threads)
    if len(threads) == 1 or "-h" in rest or "--help" in rest:
        os.environ["OPENBLAS_NUM_THREADS"] = str(threads[0])
        sys.argv = [sys.argv[0]] + rest
        return rest
    _sweep(threads, rest, known.keep_openblas_env)
    sys.exit(0)


def _sweep(threads, rest, keep_env):
    runs = []
    for n in threads:
        argv = [sys.executable, sys.argv[0], *rest, "--openblas-threads", str(n)]
        if keep_env:
            argv.append("--keep-openblas-env")
        print(f"== OPENBLAS_NUM_THREADS={n}", flush=True)
        done = subprocess.run(argv, stdout=subprocess.PIPE, text=True)
        sys.stdout.write(done.stdout)
        sys.stdout.flush()
        if done.returncode != 0:
            sys.exit(f"openblas_env: the run with OPENBLAS_NUM_THREADS={n} failed ({done.returncode})")
        lines = [l for l in done.stdout.splitlines() if l.startswith("{")]
        if lines:
            runs.append((n, json.loads(lines[-1])))
    best = {}
    for n, run in runs:
        for r in run.get("results", []):
            key = (r["benchmark"], r.get("precision", "fp32"))
            if key not in best or r["seconds"] < best[key][2]["seconds"]:
                best[key] = (n, r.get("torch_threads"), r)
    print("\n== torch at its best setting of each benchmark\n")
    print("| benchmark | precision | OpenBLAS threads | torch threads | s / iteration (median) |\n|---|---|---|---|---|")
    for (name, prec), (n, t, r) in best.items():
        print(f"| {name} | {prec} | {n} | {t} | {r['seconds']:.3f} |")
    print(json.dumps({"best": [dict(r, openblas_threads=n) for (n, t, r) in best.values()],
                      "runs": [dict(run, openblas_threads=n) for n, run in runs]}))
