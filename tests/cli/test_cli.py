#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
# The `samor` tool end to end, as a user runs it: a timed run anneals its learning rate; export
# writes a model without optimizer state that evaluates exactly as its checkpoint and that
# training refuses to resume; the model commands use the shipped model when --model is not
# given (and say clearly when there is none), the shipped generator its tokenizer beside it;
# inspect tells which joints their names decided and where a rig's body and scale are read from.
#
#   test_cli.py SAMOR_BINARY MODEL_DIR
import json
import os
import re
import struct
import subprocess
import sys
import tempfile

samor, shipped_dir = sys.argv[1], sys.argv[2]
failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


def run(*args, env=None, expect=0):
    e = dict(os.environ)
    e.update(env or {})
    p = subprocess.run([samor, *args], capture_output=True, text=True, env=e)
    if expect is not None and p.returncode != expect:
        print(f"'{' '.join(args)}' exited {p.returncode}, expected {expect}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    return p


with tempfile.TemporaryDirectory() as tmp:
    zoo = os.path.join(tmp, "zoo")
    run("zoo", "--out", zoo, "--count", "6", "--seed", "5")
    clips = sorted(os.path.join(zoo, f) for f in os.listdir(zoo) if f.endswith(".bvh"))
    check(len(clips) == 6, "zoo wrote 6 clips")

    # stats: every statistic with the files' and the zoo's quantiles and their KS distance; the
    # CSV has a row per clip; a varied zoo writes the same characters with other motion.
    csv_path = os.path.join(tmp, "stats.csv")
    p = run("stats", zoo, "--zoo", "12", "--zoo-seed", "5", "--csv", csv_path)
    lines = p.stdout.splitlines()
    stat_rows = [l.split() for l in lines if l.split() and l.split()[0] in ("root_speed", "periodicity", "rest_rotation")]
    check(p.returncode == 0 and len(stat_rows) == 3 and all(0 <= float(r[-1]) <= 1 for r in stat_rows),
          "stats prints each statistic with a KS distance in [0, 1]")
    rows = open(csv_path).read().splitlines()
    check(rows[0].startswith("set,source,joints,") and len(rows) == 1 + 6 + 12
          and sum(r.startswith("files,") for r in rows) == 6, f"stats --csv: a header and {len(rows) - 1} clip rows")
    # The first 6 clips of the seed-5 zoo are the files in zoo/ (written to BVH and read back):
    # the same statistics, up to the BVH's printed precision.
    cells = [r.split(",") for r in rows[1:]]
    files_rows = [c[2:] for c in cells if c[0] == "files"]
    zoo_rows = [c[2:] for c in cells if c[0] == "zoo"][:6]
    def close(a, b):
        return (a == "" and b == "") or (a != "" and b != "" and abs(float(a) - float(b)) <= 1e-3 * abs(float(b)) + 1e-4)
    check(all(close(a, b) for fr, zr in zip(files_rows, zoo_rows) for a, b in zip(fr, zr)),
          "stats: the zoo's clips and their BVH files have the same statistics")
    p = run("stats", expect=2)
    check(p.returncode == 2 and "--zoo" in p.stderr, "stats without inputs says what it needs")
    varied = os.path.join(tmp, "zoo_varied")
    run("zoo", "--out", varied, "--count", "6", "--seed", "5", "--zoo-pace", "0.6", "--zoo-tremor", "1", "--zoo-flat-bind", "1")
    same_index = [dict(e, file=None) for e in json.load(open(os.path.join(zoo, "index.json")))]
    varied_index = [dict(e, file=None) for e in json.load(open(os.path.join(varied, "index.json")))]
    check(same_index == varied_index, "a varied zoo has the same characters, motions and captions")
    flat = [json.loads(run("inspect", "--json", os.path.join(varied, f)).stdout)[0]["degenerate_bind_pose"]
            for f in sorted(os.listdir(varied)) if f.endswith(".bvh")]
    check(sum(flat) >= 4, f"--zoo-flat-bind 1: {sum(flat)} of 6 rigs in a bind pose with the bones along one axis")
    p = run("zoo", "--out", varied, "--count", "6", "--zoo-pace", "2", expect=None)
    check(p.returncode != 0, "zoo --zoo-pace out of range is refused")

    # A timed run: the learning rate anneals over the minutes (cosine to lr / 10).
    run_dir = os.path.join(tmp, "run")
    p = run("train", "--out", run_dir, "--config", "tiny", "--zoo-clips", "16", "--minutes", "0.1", "--threads", "1",
            "--validate-every", "0", "--checkpoint-every", "0")
    rows = [r.split(",") for r in open(os.path.join(run_dir, "log.csv")).read().split("\n")[1:] if r]
    lrs = [float(r[1]) for r in rows]
    cfg = json.load(open(os.path.join(run_dir, "config.json")))
    check(p.returncode == 0 and len(lrs) > 20, f"timed training ran {len(lrs)} steps")
    check(max(lrs) <= cfg["lr"] + 1e-12 and lrs[-1] < 0.25 * cfg["lr"],
          f"timed training annealed: last lr {lrs[-1]:.2e} of {cfg['lr']:.2e}")

    # The architecture overrides land in the run's configuration and its checkpoint decodes with
    # them; a window that the downsampling does not divide is refused before anything is written.
    arch = os.path.join(tmp, "arch")
    p = run("train", "--out", arch, "--config", "tiny", "--zoo-clips", "16", "--steps", "2", "--threads", "1",
            "--d-model", "48", "--blocks", "2", "--downsample", "2", "--window", "24", "--rotation-std-floor", "0.5",
            "--validate-every", "0")
    cfg = json.load(open(os.path.join(arch, "config.json"))) if p.returncode == 0 else {}
    arch_keys = ("d_model", "encoder_blocks", "decoder_blocks", "downsample", "window", "rotation_std_floor")
    check(p.returncode == 0 and tuple(cfg.get(k) for k in arch_keys) == (48, 2, 2, 2, 24, 0.5),
          f"train --d-model --blocks --downsample --window --rotation-std-floor: {[cfg.get(k) for k in arch_keys]}")
    # The floor is part of the run's configuration: a resume without it is refused, naming it.
    p = run("train", "--out", arch, "--config", "tiny", "--zoo-clips", "16", "--steps", "3", "--threads", "1",
            "--d-model", "48", "--blocks", "2", "--downsample", "2", "--window", "24", "--resume", expect=None)
    check(p.returncode != 0 and "rotation_std_floor" in p.stderr, "a resume without the run's --rotation-std-floor names it")
    p = run("eval", "--model", arch, "--json", clips[0])
    check(p.returncode == 0 and json.loads(p.stdout)["files"][0]["frames"] > 0, "a model of those overrides evaluates")
    p = run("train", "--out", os.path.join(tmp, "arch_bad"), "--config", "tiny", "--zoo-clips", "16", "--steps", "1",
            "--downsample", "4", "--window", "18", expect=None)
    check(p.returncode != 0 and "multiple of downsample" in p.stderr and not os.path.exists(os.path.join(tmp, "arch_bad", "config.json")),
          "a window the downsampling does not divide is refused, saying why")

    # export: weights only, the same model.
    shipped = os.path.join(tmp, "ship", "tokenizer.safetensors")
    os.makedirs(os.path.dirname(shipped))
    p = run("export", "--model", run_dir, "--out", shipped)
    ckpt = os.path.join(run_dir, "checkpoint.safetensors")
    check(p.returncode == 0 and os.path.getsize(shipped) < 0.5 * os.path.getsize(ckpt),
          f"export wrote {os.path.getsize(shipped)} bytes against the checkpoint's {os.path.getsize(ckpt)}")
    a = json.loads(run("eval", "--model", run_dir, "--json", *clips[:3]).stdout)["mean"]
    b = json.loads(run("eval", "--model", os.path.dirname(shipped), "--json", *clips[:3]).stdout)["mean"]
    check(a == b, "the exported model evaluates exactly as its checkpoint")
    # A model folder given by SAMOR_MODEL_DIR is the default model.
    p = run("eval", "--json", *clips[:3], env={"SAMOR_MODEL_DIR": os.path.dirname(shipped)})
    check(p.returncode == 0 and json.loads(p.stdout)["mean"] == a and "using the shipped model" in p.stderr,
          "eval without --model uses $SAMOR_MODEL_DIR and says so")
    # Training cannot resume from weights alone.
    fake = os.path.join(tmp, "fake")
    os.makedirs(fake)
    os.link(shipped, os.path.join(fake, "checkpoint.safetensors"))
    p = run("train", "--out", fake, "--config", "tiny", "--zoo-clips", "16", "--resume", expect=None)
    check(p.returncode != 0 and "weights only" in p.stderr, "resume from an exported model is refused with a reason")
    # Fine-tuning: --init-from starts from a model's weights and normalization with a fresh
    # optimizer (here on other data, with root-motion augmentation); the run resumes exactly
    # though its data's statistics are not the ones it normalizes with; another architecture is
    # refused with the fields that differ.
    ft = os.path.join(tmp, "finetune")
    p = run("train", "--out", ft, "--config", "tiny", "--zoo-clips", "20", "--steps", "4", "--threads", "1",
            "--init-from", run_dir, "--root-augmentation", "1", "--stop-at", "2")
    cfg = json.load(open(os.path.join(ft, "config.json"))) if p.returncode == 0 else {}
    check(p.returncode == 0 and "fine-tuning" in p.stderr and cfg.get("root_augmentation") == 1,
          "train --init-from fine-tunes, with --root-augmentation in its configuration")
    p = run("train", "--out", ft, "--config", "tiny", "--zoo-clips", "20", "--steps", "4", "--threads", "1",
            "--root-augmentation", "1", "--resume")
    rows = [r for r in open(os.path.join(ft, "log.csv")).read().split("\n")[1:] if r]
    check(p.returncode == 0 and len(rows) == 4, f"a fine-tuned run resumes ({len(rows)} steps logged)")
    p = run("train", "--out", os.path.join(tmp, "ft_small"), "--config", "small", "--zoo-clips", "16", "--steps", "1",
            "--init-from", run_dir, expect=None)
    check(p.returncode != 0 and "another architecture" in p.stderr and "d_model" in p.stderr
          and not os.path.exists(os.path.join(tmp, "ft_small", "checkpoint.safetensors")),
          "--init-from a model of another architecture is refused, naming the fields")

    # average: a model soup of the model and its fine-tune (the mean of their weights, the
    # codebooks of the one named); a lone model, a codebook index past them and a model of
    # another architecture are refused, nothing written.
    soup = os.path.join(tmp, "soup.safetensors")
    p = run("average", "--model", run_dir, "--model", ft, "--codebooks-from", "1", "--out", soup)
    check(p.returncode == 0 and "the mean of 2 models" in p.stdout and os.path.exists(soup), "average writes a soup")
    e = run("eval", "--model", soup, "--json", *clips[:3])
    check(e.returncode == 0 and json.loads(e.stdout)["mean"]["nmpjpe"] > 0, "the soup evaluates")
    with open(soup, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        meta = json.loads(f.read(n))["__metadata__"]
    check(meta.get("tokenizer.codebooks_from", "").startswith(ft) and run_dir in meta.get("tokenizer.averaged_from", ""),
          "the soup records what it averaged and whose codebooks it has")
    for args, why in ((["--model", run_dir], "two or more"), (["--model", run_dir, "--model", ft, "--codebooks-from", "2"], "model 2 of 2"),
                      (["--model", run_dir, "--model", arch], "another architecture")):
        bad = os.path.join(tmp, "soup_bad.safetensors")
        p = run("average", *args, "--out", bad, expect=None)
        check(p.returncode != 0 and why in p.stderr and not os.path.exists(bad), f"average refuses: {why}")

    # --lr 0 from the soup: no weight moves, only the codebooks' running means (re-fitting them).
    refit = os.path.join(tmp, "refit")
    p = run("train", "--out", refit, "--config", "tiny", "--zoo-clips", "20", "--steps", "3", "--threads", "1",
            "--init-from", soup, "--lr", "0", "--validate-every", "0")

    def tensors(path):
        with open(path, "rb") as f:
            n = struct.unpack("<Q", f.read(8))[0]
            header = json.loads(f.read(n))
            data = f.read()
        return {k: data[v["data_offsets"][0]:v["data_offsets"][1]] for k, v in header.items() if k != "__metadata__"}
    before = tensors(soup)
    after = tensors(os.path.join(refit, "checkpoint.safetensors")) if p.returncode == 0 else {}
    params = [k for k in before if k.startswith("param.")]
    check(p.returncode == 0 and params and all(after.get(k) == before[k] for k in params)
          and after.get("buffer.rvq.ema_count") != before["buffer.rvq.ema_count"],
          "train --lr 0 leaves every weight as it was and moves the codebooks' running means")

    # --precision bf16: the products at bfloat16 (fp32 where the CPU lacks AVX512-BF16, said); the
    # checkpoint records what ran, a resume without --precision continues at it, another is said.
    pr = os.path.join(tmp, "bf16")
    p = run("train", "--out", pr, "--config", "tiny", "--zoo-clips", "16", "--steps", "4", "--threads", "1",
            "--precision", "bf16", "--stop-at", "2")
    ran = "fp32" if "no AVX512-BF16" in p.stderr else "bf16"
    with open(os.path.join(pr, "checkpoint.safetensors"), "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        meta = json.loads(f.read(n))["__metadata__"]
    check(p.returncode == 0 and meta.get("tokenizer.matmul_precision") == ran,
          f"train --precision bf16 ran at {ran} and its checkpoint says {meta.get('tokenizer.matmul_precision')}")
    p = run("train", "--out", pr, "--config", "tiny", "--zoo-clips", "16", "--threads", "1", "--precision", "fp32",
            "--resume")
    check(p.returncode == 0 and (ran == "fp32" or "the run trained at bf16; continuing at fp32" in p.stderr),
          "resuming a bf16 run at fp32 says so")
    p = run("train", "--out", os.path.join(tmp, "fp16"), "--config", "tiny", "--steps", "1", "--precision", "fp16",
            expect=None)
    check(p.returncode != 0 and "fp16" in p.stderr and not os.path.exists(os.path.join(tmp, "fp16")),
          "--precision fp16 is refused before anything is written")

    # No model anywhere: a clear error, nothing written.
    out = os.path.join(tmp, "none.bvh")
    p = run("reconstruct", "--in", clips[0], "--out", out, env={"SAMOR_MODEL_DIR": os.path.join(tmp, "nowhere")},
            expect=None)
    check(p.returncode != 0 and "no shipped model" in p.stderr and not os.path.exists(out),
          "no model named and none shipped: a clear error")

    # inspect says which joints their names decided.
    froms = set()
    for clip in clips:
        for j in json.loads(run("inspect", "--json", clip).stdout)[0]["joint_list"]:
            froms.add(j["slot_from"])
    check(froms == {"names", "geometry"}, f"inspect reports who decided each slot: {sorted(froms)}")
    # A rig whose zero pose is a bind pose with its bones along one axis (the shared dog, where
    # ../shared is beside the repository): inspect says so, that the body comes from the motion's
    # mean pose and the scale from the rig's stretched length; a zoo rig's come from its rest pose.
    zoo_info = json.loads(run("inspect", "--json", clips[0]).stdout)[0]
    check(zoo_info["body_from"] == "rest pose" and not zoo_info["degenerate_bind_pose"]
          and abs(zoo_info["canonical_scale"] * zoo_info["extent"] - 1) < 1e-9,
          "inspect: a zoo rig is read from its rest pose, scaled by its extent")
    dog = os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared", "data", "bvh", "dog", "dog_std.bvh")
    if os.path.exists(dog):
        info = json.loads(run("inspect", "--json", dog).stdout)[0]
        text = run("inspect", dog).stdout
        check(info["degenerate_bind_pose"] and info["body_from"] == "mean pose" and "bind pose" in text
              and "mean pose" in text and "stretched length" in text,
              "inspect: the dog's bind pose is detected, its body read from its mean pose, its scale from its length")
        check(abs(info["root_standing_degrees"] - 90) < 5 and "authored turned 90 degrees" in text
              and zoo_info["root_standing_degrees"] < 1e-6,
              "inspect: the dog's root is authored turned 90 degrees from upright, a zoo rig's not at all")
    else:
        print("skip the shared dog (../shared not found)")

    # The shipped model, where it is in the tree: a trained tokenizer a new user can use at once.
    shipped_tok = os.path.join(shipped_dir, "tokenizer.safetensors")
    if os.path.exists(shipped_tok):
        p = run("eval", "--json", *clips, env={"SAMOR_MODEL_DIR": shipped_dir})
        m = json.loads(p.stdout)["mean"] if p.returncode == 0 else {"nmpjpe": 1e9, "roundtrip_nmpjpe": 1e9}
        check(m["nmpjpe"] < 0.05 and m["roundtrip_nmpjpe"] < 0.1,  # measured 0.012, 0.046 (the soup of 2026-12-25; 0.022, 0.062 the model of 2026-12-24); the 8-minute model: ~0.11
              f"the shipped tokenizer on 6 new zoo characters: nMPJPE {m['nmpjpe']:.4f}, round trip {m['roundtrip_nmpjpe']:.4f}")
        out = os.path.join(tmp, "transfer.bvh")
        p = run("transfer", "--source", clips[0], "--target", clips[1], "--out", out, env={"SAMOR_MODEL_DIR": shipped_dir})
        check(p.returncode == 0 and run("inspect", out).returncode == 0, "transfer with the shipped model writes a readable BVH")
        limbs = [l for l in p.stdout.splitlines() if l.strip().startswith("limbs, ")]
        check(len(limbs) == 2 and "limbs, source:" in limbs[0] and "% of frames" in limbs[1] and "pairs watched" in limbs[1],
              f"transfer reports limbs through the body for the source and the result: {limbs}")
        # A CMU walk on the real chicken: the decoded toes of both feet go through each other in
        # most frames as decoded (the source's feet pass close, the chicken's toes are wide), 29 %
        # with the shipped soup once IK gives them the chicken's bone lengths (18 % with the model
        # of 2026-12-24); decoding keeps the bones apart by turning the legs about the hips, and
        # --limb-clearance 0 writes them as decoded.
        cmu = os.path.join(os.path.dirname(dog), "..", "human_cmu31", "01_01.bvh")
        chicken = os.path.join(os.path.dirname(dog), "..", "chicken", "Chicken_Walk.bvh")
        # Its feet also go under the chicken's floor in 14 % of frames as decoded (one vertical
        # shift cannot follow them); decoding plants the feet (--no-plant leaves them).
        if os.path.exists(cmu) and os.path.exists(chicken):
            shares, below = [], []
            for i, flags in enumerate((("--limb-clearance", "0.03"), ("--limb-clearance", "0"), ("--no-plant",))):
                p = run("transfer", "--source", cmu, "--target", chicken, "--out", os.path.join(tmp, f"cmu_chicken_{i}.bvh"),
                        *flags, env={"SAMOR_MODEL_DIR": shipped_dir})
                m = re.search(r"limbs, result: .* in ([0-9]+) % of frames, ([0-9.]+) pairs a frame, closest ([0-9.]+)", p.stdout)
                shares.append((int(m.group(1)), float(m.group(3))) if m else (100, 0.0))
                f = re.search(r"floor, result: .*deepest ([-+0-9.]+); below the floor in ([0-9]+) %", p.stdout)
                below.append((int(f.group(2)), float(f.group(1))) if f else (100, -1.0))
            check(shares[0][0] == 0 and shares[0][1] >= 0.02 and shares[1][0] >= 10,
                  f"a CMU walk on the chicken keeps its legs apart (crossing %, closest: kept {shares[0]}, as decoded {shares[1]})")
            check(below[0][0] == 0 and below[0][1] >= -0.005 and below[2][0] >= 5,
                  f"a CMU walk on the chicken stands on its floor (% of frames under it, deepest: planted {below[0]}, "
                  f"--no-plant {below[2]})")
        # The shipped generator decodes through the tokenizer it records beside it.
        if os.path.exists(os.path.join(shipped_dir, "generator.safetensors")):
            out = os.path.join(tmp, "generated.bvh")
            p = run("generate", "--text", "a bird flaps its wings", "--target", clips[1], "--seconds", "2", "--out", out,
                    "--threads", "1", env={"SAMOR_MODEL_DIR": shipped_dir})
            info = json.loads(run("inspect", "--json", out).stdout)[0] if p.returncode == 0 else {"frames": 0}
            check(info["frames"] == 40, f"generate with the shipped generator: {info['frames']} frames at 20 fps")
            # Generated motion on a real rig stands on its floor: the joints the decoder marks in
            # contact go on it after IK has fitted the rig's bone lengths, and no joint of the
            # median frame stays under it (the walk on Dog_example sank 0.035 before, under the
            # floor in 88 % of frames), and the feet are planted: no frame under it (20 % with the
            # one vertical shift alone, the body bobbing more than the legs bend).
            real_dog = os.path.join(os.path.dirname(dog), "Dog_example.bvh")
            if os.path.exists(real_dog):
                p = run("generate", "--text", "a dog walks", "--target", real_dog, "--seconds", "4", "--seed", "1",
                        "--out", os.path.join(tmp, "dog_walk.bvh"), "--threads", "1", env={"SAMOR_MODEL_DIR": shipped_dir})
                floor = re.search(r"floor, result: lowest joint ([-+0-9.]+) .*below the floor in ([0-9]+) %", p.stdout)
                check(floor is not None and float(floor.group(1)) >= -0.002 and int(floor.group(2)) <= 2,
                      f"a walk generated on the real dog stands on its floor: {floor.group(0) if floor else p.stdout[-300:]}")

            # The independent evaluator, trained apart from the generator (a tiny one, stopped and
            # resumed half-way), grades the decoded motion of real, reconstructed and generated clips.
            ev_dir = os.path.join(tmp, "evaluator")
            train_ev = ["train-evaluator", "--out", ev_dir, "--config", "tiny", "--zoo-clips", "80", "--threads", "1"]
            p = run(*train_ev, "--steps", "60", "--stop-at", "30")
            p2 = run(*train_ev, "--resume")
            log_rows = open(os.path.join(ev_dir, "log.csv")).read().splitlines()[1:] if p2.returncode == 0 else []
            check(p.returncode == 0 and "resumed" in p2.stderr and "at step 30" in p2.stderr and len(log_rows) == 60
                  and os.path.exists(os.path.join(ev_dir, "evaluator.safetensors")),
                  f"train-evaluator stops at 30, resumes and ends at 60 ({len(log_rows)} log rows)")
            p = run("eval-generator", "--evaluator", ev_dir, "--count", "8", "--threads", "1", "--json",
                    env={"SAMOR_MODEL_DIR": shipped_dir})
            e = json.loads(p.stdout).get("evaluator", {}) if p.returncode == 0 else {}
            rp = e.get("r_precision", {})
            fr = e.get("frechet", {})
            check(all(0 <= rp.get(k + "_top" + n, -1) <= 1 for k in ("generated", "reconstructed", "real") for n in ("1", "3"))
                  and all(fr.get(k, -1) >= 0 for k in ("generated_vs_real", "reconstructed_vs_real", "real_half_vs_half")),
                  f"eval-generator --evaluator reports R-precision and Frechet distances of real, reconstructed and generated motion: {e}")
            bl = e.get("base_layer_only", {})
            check(all(0 <= bl.get(k, -1) <= 1 for k in ("generated_top1", "generated_top3", "reconstructed_top1", "reconstructed_top3"))
                  and all(bl.get(k, -1) >= 0 for k in ("frechet_generated_vs_real", "frechet_reconstructed_vs_real")),
                  f"eval-generator --evaluator grades the base layer alone too: {bl}")
            groups = [v for k in ("by_family", "by_motion") for v in e.get(k, {}).values()]
            check(len(e.get("by_family", {})) >= 1 and sum(v["clips"] for v in e.get("by_family", {}).values()) == 8
                  and all(0 <= v[k] <= 1 for v in groups for k in ("real_top1", "reconstructed_top1", "generated_top1")),
                  "eval-generator --evaluator breaks top-1 down by zoo family and motion")
            # A model folder without an evaluator: said, and only the generator's own space is reported.
            bare = os.path.join(tmp, "bare_models")
            os.makedirs(bare)
            for f in ("tokenizer.safetensors", "generator.safetensors"):
                os.symlink(os.path.join(os.path.abspath(shipped_dir), f), os.path.join(bare, f))
            p = run("eval-generator", "--count", "4", "--threads", "1", "--json", env={"SAMOR_MODEL_DIR": bare})
            check(p.returncode == 0 and "no independent evaluator" in p.stderr and "evaluator" not in json.loads(p.stdout)
                  and "r_precision" in json.loads(p.stdout), "eval-generator without an evaluator says so and reports the generator's space")
            p = run("eval-generator", "--evaluator", os.path.join(tmp, "nowhere"), "--count", "4", expect=None)
            check(p.returncode != 0 and "no evaluator at" in p.stderr, "eval-generator --evaluator naming nothing is refused")
    else:
        print(f"skip: no shipped model at {shipped_tok}")

if failures:
    print(f"{len(failures)} failed")
    sys.exit(1)
print("all passed")
