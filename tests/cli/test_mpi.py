#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
# Data-parallel `mpirun -np N samor train`, end to end (registered where the samor tool is built
# with MPI and an mpirun is found):
#   - 2 processes with half the batch each train as 1 process with the whole batch: every
#     logged loss term of 40 steps, the validation nMPJPE and the final parameters agree within
#     stated tolerances (float sums in another order), the codebook statistics exactly at first;
#     the generator's terms and validation too;
#   - a 2-process run stopped and resumed on 2 processes is the uninterrupted 2-process run,
#     bit for bit; resumed on 1 process it says so and goes on as the same training;
#   - a process killed mid-run ends the job (non-zero exit, the launcher's message) and the
#     last checkpoint is intact and resumes; an error on process 0 alone ends the job too;
#   - commands other than train, and more processes than the batch has windows, are refused.
#
#   test_mpi.py SAMOR_BINARY MPIRUN
import array
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time

samor, mpirun = sys.argv[1], sys.argv[2]
failures = []
env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_btl_vader_single_copy_mechanism="none")
version = subprocess.run([mpirun, "--version"], capture_output=True, text=True, env=env).stdout
# Open MPI refuses more processes than cores unless told (its mpiexec says OpenRTE or open-mpi.org).
open_mpi = any(w in version for w in ("Open MPI", "OpenRTE", "open-mpi.org"))
launcher = [mpirun, "--oversubscribe"] if open_mpi else [mpirun]
TRAIN = ["train", "--config", "tiny", "--zoo-clips", "40", "--seed", "3", "--threads", "1", "--validate-every", "20"]
TIMING = ("seconds", "reduce_seconds")  # the only columns two runs of the same training may differ in


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what, flush=True)
    if not ok:
        failures.append(what)


def mpi(n, *args, timeout=300):
    return subprocess.run([*launcher, "-np", str(n), samor, *args], capture_output=True, text=True, env=env, timeout=timeout)


def solo(*args, timeout=300):
    return subprocess.run([samor, *args], capture_output=True, text=True, env=env, timeout=timeout)


def ran(p, what):
    if p.returncode != 0:
        print(f"  exit {p.returncode}; stderr: {p.stderr[-1500:]}")
    check(p.returncode == 0, what)
    return p.returncode == 0


def finish(job, timeout=60):
    """A running job's output once it ends, killed after `timeout` s: (stdout, stderr, ended by itself)."""
    try:
        out, err = job.communicate(timeout=timeout)
        return out, err, True
    except subprocess.TimeoutExpired:
        job.kill()
        out, err = job.communicate()
        return out, err, False


def rows(path):
    lines = open(path).read().split("\n")
    head = lines[0].split(",")
    return [dict(zip(head, r.split(","))) for r in lines[1:] if r]


def tensors(path):
    """name -> array('f') of a safetensors file's F32 tensors (the format is 8 bytes of header
    length, a JSON header, then the data)."""
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        data = f.read()
    out = {}
    for name, t in header.items():
        if name == "__metadata__" or t["dtype"] != "F32":
            continue
        a = array.array("f")
        a.frombytes(data[t["data_offsets"][0]:t["data_offsets"][1]])
        out[name] = a
    return out


def relative(a, b):
    return abs(a - b) / max(abs(a), abs(b), 1e-12)


with tempfile.TemporaryDirectory() as tmp:
    one, two = os.path.join(tmp, "one"), os.path.join(tmp, "two")
    ok = ran(solo(*TRAIN, "--out", one, "--steps", "40"), "1 process trains 40 steps")
    p = mpi(2, *TRAIN, "--out", two, "--steps", "40")
    ok = ran(p, "2 processes train 40 steps") and ok
    if ok:
        check("data-parallel over 2 processes" in p.stderr and p.stderr.count("validation at step 40") == 1,
              "process 0 alone reports (the job's size said once, validation printed once)")
        a, b = rows(os.path.join(one, "log.csv")), rows(os.path.join(two, "log.csv"))
        check(len(a) == len(b) == 40, "both logs have 40 steps")
        # The same batches, dropout draws and code resets: the terms agree to float-sum precision.
        worst = max(relative(float(x[k]), float(y[k])) for x, y in zip(a, b)
                    for k in ("total", "reconstruction", "position", "velocity", "commitment", "attention", "grad_norm"))
        print(f"  largest relative difference of a loss term over 40 steps: {worst:.2e}")
        check(worst < 2e-3, "every loss term of every step within 2e-3 (relative) of the 1-process run")
        check(all(x[k] == y[k] for x, y in zip(a[:5], b[:5]) for k in ("perplexity", "usage", "resets", "active_layers")),
              "the codebook statistics of the first 5 steps are the job's, equal to the 1-process run's")
        va, vb = rows(os.path.join(one, "validation.csv")), rows(os.path.join(two, "validation.csv"))
        check(len(va) == len(vb) and all(relative(float(x["nmpjpe"]), float(y["nmpjpe"])) < 2e-3 for x, y in zip(va, vb)),
              "validation nMPJPE (split over the processes) within 2e-3 of the 1-process run")
        ta, tb = tensors(os.path.join(one, "checkpoint.safetensors")), tensors(os.path.join(two, "checkpoint.safetensors"))
        params = [n for n in ta if n.startswith("param.")]
        scale = max(max(abs(v) for v in ta[n]) for n in params)
        diff = max(max(abs(x - y) for x, y in zip(ta[n], tb[n])) for n in params)
        print(f"  largest parameter difference after 40 steps: {diff:.2e} (largest parameter {scale:.2f})")
        check(set(ta) == set(tb) and diff < 1e-3 * scale, "the final parameters within 1e-3 of the largest parameter")

    # The generator on the 1-process tokenizer's codes: 2 processes against 1 (tiny: batch 8).
    if ok:
        gen = ["train-generator", "--tokenizer", one, "--config", "tiny", "--zoo-clips", "40", "--seed", "3", "--threads", "1",
               "--steps", "20", "--validate-every", "10"]
        g1, g2 = os.path.join(tmp, "gen_one"), os.path.join(tmp, "gen_two")
        ran(solo(*gen, "--out", g1), "1 process trains the generator 20 steps")
        p = mpi(2, *gen, "--out", g2)
        if ran(p, "2 processes train the generator 20 steps") and os.path.exists(os.path.join(g1, "log.csv")):
            a, b = rows(os.path.join(g1, "log.csv")), rows(os.path.join(g2, "log.csv"))
            worst = max(relative(float(x[k]), float(y[k])) for x, y in zip(a, b)
                        for k in ("total", "base", "residual", "contrastive", "grad_norm"))
            print(f"  generator: largest relative difference of a loss term over 20 steps: {worst:.2e}")
            check(len(a) == len(b) == 20 and worst < 2e-3, "every generator loss term within 2e-3 of the 1-process run")
            va, vb = rows(os.path.join(g1, "validation.csv")), rows(os.path.join(g2, "validation.csv"))
            check(len(va) == len(vb) and all(relative(float(x["total"]), float(y["total"])) < 2e-3 for x, y in zip(va, vb)),
                  "generator validation (batches split over the processes) within 2e-3 of the 1-process run")

    # Stop at step 20 and resume on 2 processes: exactly the uninterrupted 2-process run.
    part = os.path.join(tmp, "part")
    ok = ran(mpi(2, *TRAIN, "--out", part, "--steps", "40", "--stop-at", "20"), "2 processes stop at step 20")
    solo_part = os.path.join(tmp, "part_on_one")
    if ok:
        shutil.copytree(part, solo_part)
    p = mpi(2, *TRAIN, "--out", part, "--steps", "40", "--resume")
    if ran(p, "2 processes resume to step 40") and os.path.exists(two):
        untimed = lambda run: [{k: v for k, v in r.items() if k not in TIMING} for r in rows(os.path.join(run, "log.csv"))]
        check(untimed(part) == untimed(two), "the resumed 2-process run logs what the uninterrupted one did, digit for digit")
        check(tensors(os.path.join(part, "checkpoint.safetensors")) == tensors(os.path.join(two, "checkpoint.safetensors")),
              "... and ends with the same checkpoint, bit for bit (parameters, moments, codebooks)")
    # The same checkpoint resumed on one process: said, and the same training up to float sums.
    if ok:
        p = solo(*TRAIN, "--out", solo_part, "--steps", "40", "--resume")
        if ran(p, "1 process resumes the 2-process checkpoint"):
            check("written by a job of 2 process(es), this one has 1" in p.stderr, "resuming on another job size is said")
            a, b = rows(os.path.join(solo_part, "log.csv")), rows(os.path.join(two, "log.csv"))
            worst = max(relative(float(x["total"]), float(y["total"])) for x, y in zip(a, b))
            check(len(a) == 40 and worst < 2e-3, f"... and trains on as the 2-process run did (total within {worst:.1e})")

    # A process killed mid-run: the job ends, non-zero, and the last checkpoint resumes.
    dead = os.path.join(tmp, "dead")
    job = subprocess.Popen([*launcher, "-np", "2", samor, *TRAIN, "--out", dead, "--steps", "100000",
                            "--checkpoint-every", "5"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    ckpt = os.path.join(dead, "checkpoint.safetensors")
    deadline = time.time() + 120
    while not os.path.exists(ckpt) and time.time() < deadline and job.poll() is None:
        time.sleep(0.2)
    victim = None
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
            environ = open(f"/proc/{pid}/environ", "rb").read().split(b"\0")
        except OSError:
            continue
        if cmd and cmd[0].endswith(b"samor") and dead.encode() in cmd and b"OMPI_COMM_WORLD_RANK=1" in environ:
            victim = int(pid)
    check(victim is not None, "found process 1 of a running 2-process job")
    if victim:
        time.sleep(1.0)
        os.kill(victim, signal.SIGKILL)
    out, err, ended = finish(job)
    check(ended and job.returncode != 0, f"killing process 1 ends the job, non-zero (exit {job.returncode})")
    check("signal 9" in err or "Killed" in err, "the launcher says which process died and how")
    # The checkpoint opens and a resume takes one more step from it.
    with open(ckpt, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        step = int(json.loads(f.read(n))["__metadata__"]["samor.step"])
    p = solo(*TRAIN, "--out", dead, "--resume", "--steps", "100000", "--stop-at", str(step + 1))
    check(p.returncode == 0 and f"resumed {ckpt} at step {step}" in p.stderr, f"the last checkpoint (step {step}) is intact and resumes")

    # An error on process 0 alone (its log cannot be written): the whole job ends, saying which
    # process failed and why, instead of leaving process 1 waiting in a reduction.
    lone = os.path.join(tmp, "lone")
    job = subprocess.Popen([*launcher, "-np", "2", samor, *TRAIN, "--out", lone, "--steps", "100000",
                            "--checkpoint-every", "20"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.time() + 120
    while not os.path.exists(os.path.join(lone, "checkpoint.safetensors")) and time.time() < deadline and job.poll() is None:
        time.sleep(0.1)
    os.remove(os.path.join(lone, "log.csv"))
    os.makedirs(os.path.join(lone, "log.csv", "in_the_way"))
    out, err, ended = finish(job)
    check(ended and job.returncode != 0 and "[process 0 of 2]" in err and "log.csv" in err,
          f"an error on process 0 alone ends the job, naming the process and the file (exit {job.returncode})")

    # Refusals.
    p = mpi(2, "zoo", "--out", os.path.join(tmp, "zoo"), "--count", "2")
    check(p.returncode != 0 and "train data-parallel over an MPI job" in p.stderr, "another command under mpirun -np 2 is refused")
    p = mpi(9, *TRAIN, "--out", os.path.join(tmp, "nine"), "--steps", "2")
    check(p.returncode != 0 and "9 processes for a batch of 8 windows" in p.stderr, "more processes than windows in a batch are refused")

print(f"{len(failures)} failure(s)" if failures else "all passed")
sys.exit(1 if failures else 0)
