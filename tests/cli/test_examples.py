#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
# The example programs as a user runs them, against the `samor` tool: samor_quickstart's
# transfer is what `samor transfer` writes (the tool and the library API run the same code: the
# same hierarchy, every channel within 1e-9), its generated clip reads back, and the README's C++ usage section is the
# quickstart's code between its markers; samor_reconstruct, samor_generate and samor_edit write
# what `samor reconstruct`, `generate` and `edit` write with the same arguments; the minimal
# trainer's checkpoint is a model the tool runs.
#
#   test_examples.py SAMOR_BINARY QUICKSTART_BINARY README RECONSTRUCT GENERATE EDIT TRAIN_TOKENIZER
import os
import re
import subprocess
import sys
import tempfile

samor, quickstart, readme, reconstruct, generate, edit, train_tokenizer = sys.argv[1:8]
failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


def run(*args, expect=0):
    p = subprocess.run(list(args), capture_output=True, text=True)
    if expect is not None and p.returncode != expect:
        print(f"'{' '.join(args)}' exited {p.returncode}, expected {expect}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    return p


# The same file: the hierarchy and the frame count byte for byte, every channel value within
# 1e-9 (the two programs inline the same code into different translation units, and the
# compiler may contract a multiply-add in one and not the other: near-zero angles such as
# -5.8e-15 then differ in their last digits).
def same_bvh(a, b):
    ta, tb = open(a).read(), open(b).read()
    ha, ma = ta.split("MOTION", 1)
    hb, mb = tb.split("MOTION", 1)
    va, vb = ma.split(), mb.split()
    if ha != hb or len(va) != len(vb):
        return False
    for x, y in zip(va, vb):
        try:
            if abs(float(x) - float(y)) > 1e-9:
                return False
        except ValueError:
            if x != y:
                return False
    return True


# The README's C++ block is the quickstart's marked region.
src = open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "examples", "quickstart.cpp")).read()
region = re.search(r"// README begin\n(.*?)\n\s*// README end", src, re.S)
check(region is not None, "quickstart.cpp has README markers")
body = "\n".join(line[2:] if line.startswith("  ") else line for line in region.group(1).split("\n")) if region else ""
text = open(readme).read()
check(body.strip() in text, "README.md shows the quickstart's code as it is compiled")

with tempfile.TemporaryDirectory() as tmp:
    zoo = os.path.join(tmp, "zoo")
    run(samor, "zoo", "--out", zoo, "--count", "2", "--seed", "3")
    clips = sorted(os.path.join(zoo, f) for f in os.listdir(zoo) if f.endswith(".bvh"))
    check(len(clips) == 2, "zoo wrote 2 clips")
    out = os.path.join(tmp, "out")
    os.makedirs(out)
    p = run(quickstart, clips[0], clips[1], out)
    check(p.returncode == 0 and "steps x 8 tokens" in p.stdout, "samor_quickstart runs on the shipped model")
    cli = os.path.join(tmp, "cli.bvh")
    run(samor, "transfer", "--source", clips[0], "--target", clips[1], "--out", cli)
    same = os.path.exists(cli) and os.path.exists(os.path.join(out, "transfer.bvh")) and \
        same_bvh(cli, os.path.join(out, "transfer.bvh"))
    check(same, "the quickstart's transfer is `samor transfer`'s (the same hierarchy, channels within 1e-9)")
    p = run(samor, "inspect", os.path.join(out, "generated.bvh"))
    check(p.returncode == 0, "the generated clip reads back (samor inspect, strict)")
    p = run(quickstart, clips[0], os.path.join(tmp, "missing.bvh"), out, expect=1)
    check(p.returncode == 1 and "missing.bvh" in p.stderr, "a missing file is an error that names it")

    # One program per use against the tool's command with the same arguments and defaults.
    def same_as_tool(name, example_args, example_out, tool_args, tool_out):
        p = run(*example_args)
        q = run(samor, *tool_args)
        check(p.returncode == 0 and q.returncode == 0 and os.path.exists(example_out) and os.path.exists(tool_out) and
              same_bvh(example_out, tool_out), f"{name} writes what `samor {tool_args[0]}` writes")
    rec_ex, rec_cli = os.path.join(tmp, "rec_ex.bvh"), os.path.join(tmp, "rec_cli.bvh")
    same_as_tool("samor_reconstruct", [reconstruct, clips[0], rec_ex], rec_ex,
                 ["reconstruct", "--in", clips[0], "--out", rec_cli], rec_cli)
    gen_ex, gen_cli = os.path.join(tmp, "gen_ex.bvh"), os.path.join(tmp, "gen_cli.bvh")
    same_as_tool("samor_generate", [generate, clips[1], "a person walks forward", "3", gen_ex, "5"], gen_ex,
                 ["generate", "--target", clips[1], "--text", "a person walks forward", "--seconds", "3", "--seed", "5",
                  "--out", gen_cli], gen_cli)
    edit_ex, edit_cli = os.path.join(tmp, "edit_ex.bvh"), os.path.join(tmp, "edit_cli.bvh")
    same_as_tool("samor_edit", [edit, clips[0], "waves its arms", "front_left,front_right", edit_ex], edit_ex,
                 ["edit", "--source", clips[0], "--text", "waves its arms", "--parts", "front_left,front_right",
                  "--out", edit_cli], edit_cli)
    p = run(generate, clips[1], "walks", "three", os.path.join(tmp, "bad.bvh"), expect=1)
    check(p.returncode == 1 and "SECONDS" in p.stderr and "three" in p.stderr and not os.path.exists(os.path.join(tmp, "bad.bvh")),
          "samor_generate refuses SECONDS that is no number, saying which argument")
    p = run(edit, clips[0], "waves", "wings_only", os.path.join(tmp, "bad.bvh"), expect=1)
    check(p.returncode == 1 and "wings_only" in p.stderr and not os.path.exists(os.path.join(tmp, "bad.bvh")),
          "samor_edit refuses an unknown slot by name and writes nothing")

    # The minimal trainer: a short run whose checkpoint the tool loads as a model.
    ckpt = os.path.join(tmp, "minimal.safetensors")
    p = run(train_tokenizer, ckpt, "12")
    check(p.returncode == 0 and os.path.exists(ckpt), "samor_train_tokenizer trains 12 steps and writes its checkpoint")
    p = run(reconstruct, clips[0], os.path.join(tmp, "rec_minimal.bvh"), ckpt)
    check(p.returncode == 0 and "steps x 8 tokens" in p.stdout, "the minimal trainer's checkpoint reconstructs a clip")

if failures:
    print(f"{len(failures)} failed")
    sys.exit(1)
print("all passed")
