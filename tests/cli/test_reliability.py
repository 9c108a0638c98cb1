#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
# Reliability of the `samor` tool, attacked as a careful user and as an attacker would:
# outputs never replace links, devices, read-only files or the inputs, and a command that
# fails leaves nothing behind; bad numbers and empty lists are refused, not reinterpreted;
# BVH files are read strictly unless --lenient; small files cannot demand huge resources;
# a generator refuses a tokenizer it was not trained on; and training killed with SIGKILL
# at random moments resumes to exactly the run it would have been, its logs agreeing with
# its checkpoint and no temporaries left.
#
#   test_reliability.py SAMOR_BINARY [KILLS]     (KILLS: SIGKILLs of the training run, default 4)
import json
import os
import random
import resource
import signal
import stat
import struct
import subprocess
import sys
import tempfile
import time

samor = sys.argv[1]
kills = int(sys.argv[2]) if len(sys.argv) > 2 else 4
failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what, flush=True)
    if not ok:
        failures.append(what)


def run(*args, expect=None, timeout=300, memory_mb=None):
    def limit():
        if memory_mb:
            resource.setrlimit(resource.RLIMIT_AS, (memory_mb << 20, memory_mb << 20))
    return subprocess.run([samor, *args], capture_output=True, text=True, timeout=timeout, preexec_fn=limit)


def refused(p, words, what):
    ok = p.returncode != 0 and all(w in p.stderr for w in words)
    if not ok:
        print(f"  exit {p.returncode}; stderr: {p.stderr[-600:]}")
    check(ok, what)


def checkpoint_step(path):
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        return int(json.loads(f.read(n))["__metadata__"]["samor.step"])


def log_rows(path):
    if not os.path.exists(path):
        return []
    return [r.split(",") for r in open(path).read().split("\n")[1:] if r]


with tempfile.TemporaryDirectory() as tmp:
    zoo = os.path.join(tmp, "zoo")
    run("zoo", "--out", zoo, "--count", "4", "--seed", "3")
    clips = sorted(os.path.join(zoo, f) for f in os.listdir(zoo) if f.endswith(".bvh"))
    src = clips[0]
    original = open(src).read()

    # A tiny model to run the model commands with (a few steps are enough).
    model = os.path.join(tmp, "model")
    p = run("train", "--out", model, "--config", "tiny", "--zoo-clips", "16", "--steps", "12", "--threads", "1",
            "--validate-every", "0", "--checkpoint-every", "0")
    check(p.returncode == 0, "a tiny model trains")

    # --- outputs ------------------------------------------------------------------------------
    alias = os.path.join(tmp, "alias.bvh")
    os.link(src, alias)
    for out in (src, os.path.join(zoo, ".", os.path.basename(src)), alias):
        p = run("reconstruct", "--model", model, "--in", src, "--out", out)
        refused(p, ["is the input", "refusing to overwrite"], f"reconstruct --out {os.path.relpath(out, tmp)} == its input is refused")
    p = run("transfer", "--model", model, "--source", src, "--target", clips[1], "--out", clips[1])
    refused(p, ["is the input"], "transfer --out == --target is refused")
    p = run("compose", "--model", model, "--a", src, "--b", clips[1], "--out", src)
    refused(p, ["is the input"], "compose --out == --a is refused")
    check(open(src).read() == original, "the input is untouched")

    victim = os.path.join(tmp, "victim.txt")
    open(victim, "w").write("keep me")
    link = os.path.join(tmp, "link.bvh")
    os.symlink(victim, link)
    p = run("reconstruct", "--model", model, "--in", src, "--out", link)
    refused(p, ["symbolic link"], "an output that is a symbolic link is refused")
    check(os.path.islink(link) and open(victim).read() == "keep me", "the link and its target are untouched")
    # Symbolic links planted at the temporary names of the next pids are never followed.
    planted = os.path.join(tmp, "planted.bvh")
    pid = os.getpid()
    for k in range(1, 64):
        os.symlink(victim, f"{planted}.tmp-{pid + k}")
    p = run("reconstruct", "--model", model, "--in", src, "--out", planted)
    check(p.returncode == 0 and open(victim).read() == "keep me" and not os.path.islink(planted),
          "planted temporaries are not followed; the output is a new regular file")
    fifo = os.path.join(tmp, "fifo")
    os.mkfifo(fifo)
    p = run("reconstruct", "--model", model, "--in", src, "--out", fifo)
    refused(p, ["FIFO"], "an output that is a FIFO is refused")
    p = run("reconstruct", "--model", model, "--in", src, "--out", "/dev/null")
    refused(p, ["device node"], "--out /dev/null is refused (it would replace the device as root)")
    check(stat.S_ISCHR(os.stat("/dev/null").st_mode), "/dev/null is still a device")
    ro = os.path.join(tmp, "ro.bvh")
    open(ro, "w").write("old")
    os.chmod(ro, 0o444)
    p = run("reconstruct", "--model", model, "--in", src, "--out", ro)
    refused(p, ["read-only"], "a read-only output is refused (also as root)")
    check(open(ro).read() == "old", "the read-only file is untouched")
    # A command that would fail late writes nothing.
    out = os.path.join(tmp, "late.bvh")
    p = run("reconstruct", "--model", model, "--in", src, "--out", out, "--render", os.path.join(tmp, "nodir", "x.png"))
    refused(p, ["nodir"], "an output in a missing directory is refused")
    check(not os.path.exists(out), "... before the other output was written")
    p = run("reconstruct", "--model", model, "--in", src, "--out", out, "--render", out)
    refused(p, ["two outputs"], "the same file named as two outputs is refused")

    # --- numbers and lists ----------------------------------------------------------------------
    tr = ["train", "--config", "tiny", "--zoo-clips", "16", "--threads", "1"]
    for extra, word in ((["--minutes", "nan"], "--minutes"), (["--minutes", "0"], "--minutes"), (["--minutes", "-1"], "--minutes"),
                        (["--steps", "0"], "--steps"), (["--steps", "-5"], "--steps"), (["--threads", "1000"], "--threads")):
        p = run(*tr, "--out", os.path.join(tmp, "never"), *extra)
        refused(p, [word], f"train {' '.join(extra)} is refused")
    check(not os.path.exists(os.path.join(tmp, "never", "checkpoint.safetensors")), "... and trains nothing")
    gen = ["generate", "--text", "a biped walks", "--target", src, "--out", os.path.join(tmp, "g.bvh")]
    for extra in (["--seconds", "inf"], ["--seconds", "1e9"], ["--temperature", "nan"], ["--cfg", "nan"], ["--top-k", "-1"]):
        p = run(*gen, *extra)
        refused(p, [extra[0]], f"generate {' '.join(extra)} is refused")
    p = run("edit", "--source", src, "--text", "x", "--from", "nan", "--out", os.path.join(tmp, "e.bvh"))
    refused(p, ["--from"], "edit --from nan is refused")
    p = run("compose", "--model", model, "--a", src, "--b", clips[1], "--slots", "", "--out", os.path.join(tmp, "c.bvh"))
    refused(p, ["names no slot"], "compose --slots '' is refused")

    # --- reading BVH ----------------------------------------------------------------------------
    lines = original.split("\n")
    frames_at = next(i for i, l in enumerate(lines) if l.startswith("Frames:"))
    cut = os.path.join(tmp, "cut.bvh")
    open(cut, "w").write("\n".join(lines[:-6]) + "\n")  # cut at a line boundary: 'Frames:' disagrees
    p = run("eval", "--model", model, cut)
    check(p.returncode != 0 and "skipped" in p.stdout and "no file could be evaluated" in p.stderr and "0.0000" not in p.stdout,
          "eval reads strictly: a cut file is skipped, and nothing measured is not a mean of 0")
    p = run("eval", "--model", model, "--lenient", cut)
    check(p.returncode == 0 and "warning" in p.stderr, "eval --lenient reads the cut file, with a warning")
    p = run("reconstruct", "--model", model, "--in", cut, "--out", os.path.join(tmp, "cut_out.bvh"))
    refused(p, ["cut.bvh:"], "reconstruct refuses the cut file, naming FILE:LINE")
    huge = os.path.join(tmp, "huge.bvh")
    l2 = list(lines)
    l2[frames_at + 1] = "Frame Time: 1e39"
    open(huge, "w").write("\n".join(l2))
    p = run("eval", "--model", model, huge)
    check(p.returncode != 0 and "float range" in p.stdout, "a value beyond float range is refused")
    l2[frames_at + 1] = "Frame Time: 100"
    open(huge, "w").write("\n".join(l2))
    t0 = time.time()
    p = run("reconstruct", "--model", model, "--in", huge, "--out", os.path.join(tmp, "h.bvh"), memory_mb=2048, timeout=60)
    refused(p, ["frame time"], "'Frame Time: 100' is refused within 2 GB and seconds, not resampled to 100k frames")
    check(time.time() - t0 < 30, f"... in {time.time() - t0:.1f} s")
    p = run("eval", "--model", model, "/dev/zero", memory_mb=4096, timeout=120)
    check(p.returncode != 0 and "max_bytes" in p.stdout, "a BVH input without end (/dev/zero) is refused at 512 MiB")
    p = run("eval", "--model", "/dev/zero", src, memory_mb=2048, timeout=60)
    refused(p, ["not a regular file"], "--model /dev/zero is refused, not read until memory runs out")
    weird = os.path.join(tmp, "weird.bvh")
    open(weird, "wb").write(original.replace("ROOT ", "ROOT caf\xe9", 1).encode("latin-1"))
    p = run("inspect", "--json", weird)
    ok = p.returncode == 0
    try:
        json.loads(p.stdout)
    except ValueError:
        ok = False
    check(ok, "inspect --json of a Latin-1 joint name prints valid JSON")

    # --- model files ----------------------------------------------------------------------------
    ckpt = os.path.join(model, "checkpoint.safetensors")
    data = bytearray(open(ckpt, "rb").read())
    data[-100] ^= 0x10
    flipped = os.path.join(tmp, "flipped.safetensors")
    open(flipped, "wb").write(bytes(data))
    p = run("eval", "--model", flipped, src)
    refused(p, ["flipped.safetensors", "does not match its recorded hash"], "a flipped bit in a checkpoint is refused")
    generator = os.path.join(tmp, "gen")
    p = run("train-generator", "--tokenizer", model, "--out", generator, "--config", "tiny", "--zoo-clips", "16",
            "--steps", "4", "--threads", "1", "--validate-every", "0", "--checkpoint-every", "0")
    check(p.returncode == 0, "a tiny generator trains")
    # --max-steps overrides the configuration's longest sequence, recorded in the run: a resume
    # that does not give it again is refused, naming the field.
    longer = os.path.join(tmp, "gen_longer")
    p = run("train-generator", "--tokenizer", model, "--out", longer, "--config", "tiny", "--zoo-clips", "16",
            "--steps", "2", "--max-steps", "16", "--threads", "1", "--validate-every", "0", "--checkpoint-every", "0")
    recorded = json.load(open(os.path.join(longer, "config.json")))["max_steps"] if p.returncode == 0 else None
    check(recorded == 16, f"train-generator --max-steps 16 is recorded in config.json: {recorded}")
    p = run("train-generator", "--tokenizer", model, "--out", longer, "--config", "tiny", "--zoo-clips", "16",
            "--steps", "3", "--resume", "--threads", "1", "--validate-every", "0", "--checkpoint-every", "0")
    refused(p, ["max_steps"], "a generator resume without the run's --max-steps names the field")
    other = os.path.join(tmp, "other")
    run("train", "--out", other, "--config", "tiny", "--zoo-clips", "16", "--steps", "3", "--seed", "9", "--threads", "1",
        "--validate-every", "0", "--checkpoint-every", "0")
    g_out = os.path.join(tmp, "gen.bvh")
    p = run("generate", "--generator", generator, "--text", "a biped walks", "--target", src, "--out", g_out, "--seconds", "1")
    check(p.returncode == 0, "the generator generates through its own tokenizer")
    p = run("generate", "--generator", generator, "--tokenizer", other, "--text", "a biped walks", "--target", src,
            "--out", g_out, "--seconds", "1")
    refused(p, ["was trained on the codes of tokenizer"], "a generator refuses a tokenizer it was not trained on")
    p = run("generate", "--generator", generator, "--text-embeddings", os.path.join(tmp, "nonexistent"), "--text", "x",
            "--target", src, "--out", g_out, "--seconds", "1")
    refused(p, ["--text-embeddings"], "--text-embeddings is not silently ignored")
    # --- SIGKILL during training ---------------------------------------------------------------
    total = max(600, 60 * kills)
    args = ["--config", "tiny", "--zoo-clips", "16", "--steps", str(total), "--seed", "3", "--threads", "1",
            "--checkpoint-every", "7", "--validate-every", "30"]
    ref_dir = os.path.join(tmp, "ref")
    t0 = time.time()
    p = run("train", "--out", ref_dir, *args)
    ref_seconds = time.time() - t0
    ref_rows = log_rows(os.path.join(ref_dir, "log.csv"))
    check(p.returncode == 0 and len(ref_rows) == total, f"the uninterrupted run: {len(ref_rows)} steps in {ref_seconds:.1f} s")
    seconds_col = open(os.path.join(ref_dir, "log.csv")).readline().strip().split(",").index("seconds")

    def comparable(rows):
        return [[c for i, c in enumerate(r) if i != seconds_col] for r in rows]

    kill_dir = os.path.join(tmp, "killed")
    rng = random.Random(17)
    invariant_ok, killed, starts = True, 0, 0
    while True:
        ck = os.path.join(kill_dir, "checkpoint.safetensors")
        resume = ["--resume"] if os.path.exists(ck) else []
        proc = subprocess.Popen([samor, "train", "--out", kill_dir, *args, *resume],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        starts += 1
        if killed < kills:
            # Kill k lands once the logs pass a random step of the k-th of kills + 1 equal stretches
            # of the run, then a random moment later (a step, a checkpoint or a log write). Driven
            # by progress, not by the reference run's wall time: a machine busier or quieter than
            # it was during the reference run must not let the run finish before every kill.
            lo, hi = (killed + 0.2) * total / (kills + 1), (killed + 0.8) * total / (kills + 1)
            target = int(rng.uniform(lo, hi))
            step_seconds = ref_seconds / total
            deadline = time.time() + 20 * ref_seconds + 60
            while proc.poll() is None and time.time() < deadline:
                rows = log_rows(os.path.join(kill_dir, "log.csv"))
                if rows and int(rows[-1][0]) >= target:
                    break
                time.sleep(0.02)
            time.sleep(rng.uniform(0.0, 8.0) * step_seconds)
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
                killed += 1
        rc = proc.wait()
        # After any ending: the checkpoint's step is one the logs have, and they have every step
        # before it, once.
        rows = log_rows(os.path.join(kill_dir, "log.csv"))
        steps = [int(r[0]) for r in rows]
        ck_step = checkpoint_step(ck) if os.path.exists(ck) else 0
        if steps != list(range(1, len(steps) + 1)) or len(steps) < ck_step:
            invariant_ok = False
            print(f"  after a kill: checkpoint step {ck_step}, log steps {steps[:3]}..{steps[-3:]}")
        if rc == 0:  # finished (with every kill done, or the run was too short for more)
            break
        if starts > 4 * kills + 20:
            break
    leftovers = [f for f in os.listdir(kill_dir) if ".tmp-" in f]
    check(killed >= kills, f"{killed} of {kills} SIGKILLs landed while the run was going")
    check(invariant_ok, f"after each of {killed} SIGKILLs the checkpoint and the logs agree")
    check(comparable(log_rows(os.path.join(kill_dir, "log.csv"))) == comparable(ref_rows),
          f"the killed and resumed run ({starts} starts) logged exactly the uninterrupted run's losses")
    check(open(os.path.join(kill_dir, "validation.csv")).read() == open(os.path.join(ref_dir, "validation.csv")).read(),
          "... and its validations")
    check(not leftovers, f"no temporaries left ({leftovers[:3]})")
    # Temporaries of a dead process are removed at the next start.
    stale = os.path.join(kill_dir, "log.csv.tmp-999999999-0123456789abcdef")
    open(stale, "w").write("x")
    p = run("train", "--out", kill_dir, *args, "--resume")
    check(p.returncode == 0 and not os.path.exists(stale) and "killed while writing" in p.stderr,
          "a dead run's temporary is removed at the next start, and said")

print(f"{len(failures)} failures" if failures else "all passed")
sys.exit(1 if failures else 0)
