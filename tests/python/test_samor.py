# SPDX-License-Identifier: MIT
"""The samor Python module (python/samor_module.cpp) against independent references: closed-form
forward kinematics, the BVH files it writes read back, the `samor` tool's output for the same
requests (zoo, transfer, generate), exact resume of training, and its own type stub.

Run by ctest (python.bindings) with PYTHONPATH=<build>/python, SAMOR_CLI=<the samor tool> (the
tool comparisons skip without it) and SAMOR_MODEL_DIR=models/samor-small:
    python3 -m pytest -q tests/python
"""
import ast
import math
import os
import pathlib
import subprocess

import numpy as np
import pytest

import samor

HERE = pathlib.Path(__file__).resolve().parent
STUB = pathlib.Path(samor.__file__).with_name("_samor.pyi")
CLI = os.environ.get("SAMOR_CLI", "")
HAS_MODEL = bool(os.environ.get("SAMOR_MODEL_DIR")) and pathlib.Path(os.environ["SAMOR_MODEL_DIR"], "tokenizer.safetensors").is_file()
needs_model = pytest.mark.skipif(not HAS_MODEL, reason="no shipped model (SAMOR_MODEL_DIR)")
needs_cli = pytest.mark.skipif(not CLI or not os.access(CLI, os.X_OK), reason="no samor tool (SAMOR_CLI)")


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    samor.set_num_threads(1)


def chain():
    """A root with position and rotation channels and two children along +Y, 1 unit apart."""
    sk = samor.Skeleton(
        ["root", "mid", "tip"], [-1, 0, 1], [[0, 0, 0], [0, 1, 0], [0, 1, 0]],
        [["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"], ["Zrotation", "Xrotation", "Yrotation"], []],
        end_sites=[(2, (0, 0.5, 0))])
    return sk


# --- the stub and the module agree -----------------------------------------------------------

def stub_names():
    tree = ast.parse(STUB.read_text())
    top, members = set(), {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            top.add(node.name)
            names = set()
            for b in node.body:
                if isinstance(b, ast.FunctionDef):
                    names.add(b.name)
                elif isinstance(b, ast.AnnAssign) and isinstance(b.target, ast.Name):
                    names.add(b.target.id)
            members[node.name] = {n for n in names if not n.startswith("_") or n == "__len__"}
        elif isinstance(node, ast.FunctionDef):
            top.add(node.name)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and not node.target.id.startswith("_"):
            top.add(node.target.id)
    return top | {"__version__"}, members


def test_stub_lists_exactly_what_the_module_has():
    top, members = stub_names()
    module = {n for n in dir(samor._samor) if not n.startswith("_")} | {"__version__"}
    assert module == top, f"in the module only: {module - top}; in the stub only: {top - module}"
    assert set(samor.__all__) | {"__version__"} == top
    for cls, names in members.items():
        obj = getattr(samor, cls)
        if isinstance(obj, type) and issubclass(obj, Exception):
            continue
        have = {n for n in vars(obj) if not n.startswith("_")} | ({"__len__"} if "__len__" in vars(obj) else set())
        assert have == names, f"{cls}: in the module only {have - names}; in the stub only {names - have}"


def test_every_public_callable_has_a_docstring():
    for name in samor.__all__:
        obj = getattr(samor, name)
        if callable(obj) and not (isinstance(obj, type) and issubclass(obj, Exception)):
            assert obj.__doc__, name
    for cls in (samor.Clip, samor.Tokenizer, samor.Generator, samor.TokenizerTrainer):
        for n, v in vars(cls).items():
            if not n.startswith("_") and callable(v) and not isinstance(v, property):
                assert v.__doc__ and len(v.__doc__.splitlines()) > 1, f"{cls.__name__}.{n}"
    assert samor.Clip.__module__ == "samor" and samor.ParseError.__module__ == "samor"


# --- skeletons, clips, BVH -------------------------------------------------------------------

def test_forward_kinematics_of_a_chain_in_closed_form():
    sk = chain()
    assert sk.joints == 3 and sk.channel_count == 9 and sk.index("tip") == 2 and len(sk) == 3
    motion = np.zeros((2, 9))
    motion[0, :3] = [1, 2, 3]          # frame 0: translated, no rotation
    motion[1, 3] = 90                  # frame 1: root turned 90 degrees about Z
    motion[1, 6] = -90                 # and mid turned back
    clip = samor.Clip(sk, motion, 1 / 30, source="chain", caption="a chain")
    p = clip.positions()
    assert p.shape == (2, 3, 3)
    np.testing.assert_allclose(p[0], [[1, 2, 3], [1, 3, 3], [1, 4, 3]], atol=1e-12)
    # Z by +90 turns +Y into -X; mid's -90 turns its child back along the root's -X axis: both at -X.
    np.testing.assert_allclose(p[1], [[0, 0, 0], [-1, 0, 0], [-1, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(sk.rest_positions(), [[0, 0, 0], [0, 1, 0], [0, 2, 0]])
    assert clip.frames == 2 and clip.joints == 3 and math.isclose(clip.fps, 30) and clip.caption == "a chain"


def test_matmul_precision_is_set_checked_and_restored():
    assert samor.matmul_precision() == "fp32"
    assert isinstance(samor.bf16_matmul_supported(), bool)
    with pytest.raises(samor.Error, match="expected fp32 or bf16"):
        samor.set_matmul_precision("fp16")
    samor.set_matmul_precision("bf16")
    try:
        assert samor.matmul_precision() == "bf16"
    finally:
        samor.set_matmul_precision("fp32")
    assert samor.matmul_precision() == "fp32"


def test_clip_arrays_are_read_only_views_and_outlive_the_clip():
    clip = samor.zoo(1, seed=4)[0]
    m1, m2 = clip.motion, clip.motion
    assert not m1.flags.writeable and np.shares_memory(m1, m2)
    with pytest.raises(ValueError):
        m1[0, 0] = 1
    f = clip.features()
    expected = f.copy()
    del clip  # the arrays keep the clip's data alive
    np.testing.assert_array_equal(f, expected)
    assert f.dtype == np.float32 and f.shape[2] == samor.feature_dim


def test_bvh_round_trip_and_zoo_against_the_tool(tmp_path):
    clips = samor.zoo(3, seed=11)
    assert len(clips) == 3 and all(c.caption and c.source.startswith("zoo/11/") for c in clips)
    for i, c in enumerate(clips):
        path = tmp_path / f"{i}.bvh"
        samor.write_bvh(path, c)
        back = samor.read_clip(path)
        assert back.skeleton.names == c.skeleton.names and back.skeleton.parents == c.skeleton.parents
        np.testing.assert_allclose(back.motion, c.motion, atol=1e-6)
        np.testing.assert_allclose(back.positions(), c.positions(), atol=1e-5)
    if CLI:
        subprocess.run([CLI, "zoo", "--count", "3", "--seed", "11", "--out", str(tmp_path / "tool")], check=True, capture_output=True)
        written = sorted((tmp_path / "tool").rglob("*.bvh"))
        assert len(written) == 3
        tool = {tuple(samor.read_clip(w).skeleton.names): samor.read_clip(w) for w in written}
        for c in clips:
            t = tool[tuple(c.skeleton.names)]
            np.testing.assert_allclose(t.positions(), c.positions(), atol=1e-5)


def test_families_filter_the_zoo():
    clips = samor.zoo(40, seed=2, families=["quadruped"])
    assert clips and all("/quadruped/" in c.source for c in clips)
    assert "quadruped" in samor.zoo_families()
    with pytest.raises(samor.Error, match="unknown family"):
        samor.zoo(3, families=["dragon"])


def test_model_view_features_slots_and_frame():
    clip = samor.zoo(1, seed=5, families=None)[0]
    f = clip.features(fps=20)
    assert f.shape[1] == clip.joints and f.shape[2] == 13
    slots = clip.part_slots()
    assert len(slots) == clip.joints and set(slots) <= set(samor.part_slots) and slots[0] == "root"
    labels = clip.part_labels()
    np.testing.assert_allclose(labels.sum(axis=1), 1, atol=1e-5)
    assert [samor.part_slots[k] for k in labels.argmax(axis=1)] == slots
    assert set(clip.slots_decided_by()) <= {"name", "geometry"}
    frame = clip.canonical_frame()
    assert frame["up_axis"] in ("Y", "Z") and frame["scale"] > 0 and frame["fps"] == 20
    cp = clip.canonical_positions()
    assert cp.shape == (f.shape[0], clip.joints, 3)
    assert abs(cp[:, :, 1].min()) < 0.05  # the canonical frame stands on the floor
    assert len(clip.character) == 16


def test_errors_arrive_as_samor_exceptions_with_file_and_line(tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n}\nMOTION\nFrames: 1\nFrame Time: 0.03\n0 0 0\n")
    with pytest.raises(samor.ParseError, match=r"bad\.bvh:4"):
        samor.read_clip(bad)
    with pytest.raises(samor.IoError):
        samor.read_clip(tmp_path / "missing.bvh")
    with pytest.raises(samor.Error):
        samor.Skeleton(["a", "b"], [-1, 5], [[0, 0, 0], [0, 1, 0]], [[], []])
    with pytest.raises(samor.ShapeError):
        samor.Clip(chain(), np.zeros((2, 4)), 1 / 30)
    assert issubclass(samor.ParseError, samor.Error) and issubclass(samor.Error, RuntimeError)


DEBIAN_BVH = pathlib.Path("/usr/share/assimp/models/BVH")  # assimp-testmodels: BSD-licensed captures


@pytest.mark.skipif(not DEBIAN_BVH.is_dir(), reason="no Debian assimp-testmodels")
def test_real_captures_read_strictly_with_their_slots(tmp_path):
    c = samor.read_clip(DEBIAN_BVH / "01_01.bvh")
    assert (c.joints, c.frames, round(c.fps)) == (31, 2752, 120) and not c.warnings
    slots = dict(zip(c.skeleton.names, c.part_slots()))
    assert (slots["Hips"], slots["Head"], slots["LeftUpLeg"], slots["RightUpLeg"], slots["LeftArm"], slots["RightArm"]) == (
        "root", "head", "hind_left", "hind_right", "front_left", "front_right")
    with pytest.raises(samor.ParseError, match=r"Boxing_Toes\.bvh:3199: expected 3069 frames"):
        samor.read_clip(DEBIAN_BVH / "Boxing_Toes.bvh")
    boxing = samor.read_clip(DEBIAN_BVH / "Boxing_Toes.bvh", lenient=True)
    assert boxing.frames == 3070 and len(boxing.warnings) == 1 and ":128:" in boxing.warnings[0]
    samor.write_bvh(tmp_path / "boxing.bvh", boxing)
    np.testing.assert_allclose(samor.read_clip(tmp_path / "boxing.bvh").positions(), boxing.positions(), atol=1e-5)


# --- tokenizer and generator -----------------------------------------------------------------

@needs_model
def test_tokenizer_encodes_decodes_and_transfers_as_the_tool_does(tmp_path):
    tok = samor.Tokenizer.load()
    src, target = samor.zoo(8, seed=21)[:2]
    tokens = tok.encode(src)
    S = math.ceil(src.features(tok.fps).shape[0] / tok.downsample)
    assert tokens.codes.shape == (S, tok.parts, tok.config["rvq_layers"]) and tokens.codes.dtype == np.int64
    assert tokens.codes.min() >= 0 and tokens.codes.max() < tok.config["codebook_size"]
    back = tok.decode(tokens, src)
    assert back.joints == src.joints and back.frames == tokens.frames
    # limb_clearance=0 writes the limbs as decoded; it changes nothing where no two limbs come close.
    as_decoded = tok.decode(tokens, src, limb_clearance=0.0)
    assert as_decoded.frames == back.frames and np.abs(as_decoded.motion - back.motion).max() < 1e-3
    with pytest.raises(samor.Error, match="limb_clearance"):
        tok.decode(tokens, src, limb_clearance=-1.0)
    # plant_feet=False leaves the feet as decoded (set on the floor by one shift only).
    unplanted = tok.decode(tokens, src, plant_feet=False)
    assert unplanted.frames == back.frames and unplanted.joints == back.joints
    # rig_bone_lengths=False writes the decoded bone lengths where joints have position channels;
    # a zoo rig has them on its root only, so nothing changes there.
    assert np.array_equal(tok.decode(tokens, src, rig_bone_lengths=False).motion, back.motion)
    out = tok.transfer(src, target)
    assert out.skeleton.names == target.skeleton.names
    feats = tok.decode_features(tokens, samor.Rig(target.skeleton))
    assert feats.shape == (tokens.frames, target.joints, 13)
    if CLI:
        samor.write_bvh(tmp_path / "src.bvh", src)
        samor.write_bvh(tmp_path / "target.bvh", target)
        subprocess.run([CLI, "transfer", "--source", str(tmp_path / "src.bvh"), "--target", str(tmp_path / "target.bvh"),
                        "--out", str(tmp_path / "tool.bvh")], check=True, capture_output=True)
        ours = tok.transfer(samor.read_clip(tmp_path / "src.bvh"), samor.read_rig(tmp_path / "target.bvh"))
        tool = samor.read_clip(tmp_path / "tool.bvh")
        assert tool.skeleton.names == ours.skeleton.names
        np.testing.assert_allclose(tool.motion, ours.motion, atol=1e-6)


@needs_model
def test_long_calls_release_the_gil():
    # While another thread encodes, this one keeps running Python: with the GIL held through the
    # call it would not run at all until the call returned.
    import threading
    import time
    tok = samor.Tokenizer.load()
    clip = samor.zoo(60, seed=12)[0]
    long_clip = samor.Clip(clip.skeleton, np.concatenate([clip.motion] * 12), clip.frame_time)
    long_clip.features(tok.fps)  # the model view is made once, outside the timed call
    start = time.perf_counter()
    tok.encode(long_clip)
    alone = time.perf_counter() - start
    ticks = []
    worker = threading.Thread(target=tok.encode, args=(long_clip,))
    worker.start()
    began = time.perf_counter()
    while worker.is_alive():
        ticks.append(time.perf_counter())
        time.sleep(0.001)
    worker.join()
    # With the GIL released this thread wakes every millisecond or so (every few tens on a busy
    # machine) all through the call; held, it would not wake between the call's start and its end.
    middle = [t for t in ticks if 0.2 * alone < t - began < 0.8 * alone]
    assert alone > 0.05 and len(middle) >= 3, (alone, len(middle))


@needs_model
def test_compose_takes_the_named_slots_from_a():
    tok = samor.Tokenizer.load()
    a, b = (tok.encode(c) for c in samor.zoo(2, seed=8))
    mixed = tok.compose(a, b, ["hind_left", 7])
    S = min(a.steps, b.steps)
    from_a = [samor.part_slots.index("hind_left"), 7]
    for k in range(tok.parts):
        src = a if k in from_a else b
        np.testing.assert_array_equal(mixed.codes[:, k], src.codes[:S, k])
    with pytest.raises(samor.Error, match="unknown part slot"):
        tok.compose(a, b, ["wings"])


@needs_model
def test_tokens_are_writeable_in_place_and_checked():
    tok = samor.Tokenizer.load()
    clip = samor.zoo(1, seed=3)[0]
    t = tok.encode(clip)
    t.codes[0, 0, 0] = 7
    assert t.codes[0, 0, 0] == 7
    t2 = samor.Tokens(t.codes, t.frames, t.fps)
    np.testing.assert_array_equal(t2.codes, t.codes)
    t2.codes = np.full_like(t.codes, 10 ** 6)
    with pytest.raises(samor.Error, match="outside the codebook"):
        tok.decode(t2, clip)


@needs_model
def test_generate_and_edit_match_the_tool(tmp_path):
    gen = samor.Generator.load()
    rig = samor.zoo(40, seed=6, families=["quadruped"])[0]
    t1 = gen.generate("a dog trots forward", rig, seconds=2.0, seed=3)
    t2 = gen.generate("a dog trots forward", rig, seconds=2.0, seed=3)
    np.testing.assert_array_equal(t1.codes, t2.codes)
    assert t1.codes.shape[1:] == (gen.tokenizer.parts, gen.tokenizer.config["rvq_layers"])
    e = gen.edit(t1, rig, "a dog jumps", ["hind_left", "hind_right"], start=0.5, end=1.5, seed=4)
    keep = e.mask == 0
    np.testing.assert_array_equal(e.tokens.codes[keep], t1.codes[keep])
    assert e.mask[:, samor.part_slots.index("head")].sum() == 0 and e.mask.sum() > 0
    assert 0 <= e.first_step < e.end_step <= t1.steps
    if CLI:
        samor.write_bvh(tmp_path / "rig.bvh", rig)
        subprocess.run([CLI, "generate", "--text", "a dog trots forward", "--target", str(tmp_path / "rig.bvh"), "--seconds", "2",
                        "--seed", "3", "--out", str(tmp_path / "tool.bvh")], check=True, capture_output=True)
        ours = gen.tokenizer.decode(gen.generate("a dog trots forward", samor.read_rig(tmp_path / "rig.bvh"), seconds=2.0, seed=3),
                                    samor.read_rig(tmp_path / "rig.bvh"))
        np.testing.assert_allclose(samor.read_clip(tmp_path / "tool.bvh").motion, ours.motion, atol=1e-6)


# --- training --------------------------------------------------------------------------------

def test_training_reports_progress_checkpoints_and_resumes_exactly(tmp_path):
    args = dict(config="tiny", zoo_clips=40, seed=3, steps=8)
    a = samor.TokenizerTrainer(**args)
    assert a.config["name"] == "tiny" and a.train_clips > 0 and a.validation_clips > 0 and a.train_windows > 0
    rows = []
    ckpt = tmp_path / "run" / "checkpoint.safetensors"
    last = a.fit(4, progress=rows.append, every=2, validate_every=4, checkpoint=ckpt, checkpoint_every=4)
    assert [r["step"] for r in rows] == [2, 4] and "validation" in rows[-1] and last["step"] == 4
    assert all(math.isfinite(r["total"]) for r in rows) and rows[-1]["validation"]["nmpjpe"] > 0
    tail_a = [a.step()["total"] for _ in range(3)]
    b = samor.TokenizerTrainer(**args)
    b.resume(ckpt)
    assert b.steps == 4
    tail_b = [b.step()["total"] for _ in range(3)]
    assert tail_a == tail_b  # exact resume: the same losses bit for bit
    # The checkpoint and an export both load as tokenizers, with the trainer's weights.
    b.export(tmp_path / "exported" / "tokenizer.safetensors")
    clip = samor.zoo(1, seed=9)[0]
    snap = b.tokenizer().encode(clip).codes
    np.testing.assert_array_equal(samor.Tokenizer.load(tmp_path / "exported").encode(clip).codes, snap)
    assert samor.Tokenizer.load(tmp_path / "run").encode(clip).codes.shape == snap.shape


def test_batches_in_runs_of_one_size_train_as_one_padded_batch():
    args = dict(config="tiny", zoo_clips=40, seed=6, steps=3)
    runs, padded = samor.TokenizerTrainer(**args), samor.TokenizerTrainer(**args)
    assert runs.padding_groups == 4
    padded.padding_groups = 1
    assert padded.padding_groups == 1
    for _ in range(3):
        a, b = runs.step(), padded.step()
        assert math.isclose(a["total"], b["total"], rel_tol=1e-4), (a["total"], b["total"])
    with pytest.raises(samor.Error, match="groups must be >= 1"):
        runs.padding_groups = 0


def test_fine_tuning_starts_from_a_models_weights(tmp_path):
    base = samor.TokenizerTrainer(config="tiny", zoo_clips=30, seed=4, steps=3)
    base.fit(3)
    base.export(tmp_path / "base" / "tokenizer.safetensors")
    clip = samor.zoo(1, seed=9)[0]
    # Other data, root-motion augmentation on: before a step the model is the base model.
    ft = samor.TokenizerTrainer(config="tiny", zoo_clips=36, seed=5, steps=4, overrides={"root_augmentation": 1.0})
    assert ft.config["root_augmentation"] == 1.0
    ft.initialize_from(tmp_path / "base")
    np.testing.assert_array_equal(ft.tokenizer().encode(clip).codes, base.tokenizer().encode(clip).codes)
    ft.fit(2, checkpoint=tmp_path / "ft" / "checkpoint.safetensors", checkpoint_every=2)
    tail = [ft.step()["total"] for _ in range(2)]
    again = samor.TokenizerTrainer(config="tiny", zoo_clips=36, seed=5, steps=4, overrides={"root_augmentation": 1.0})
    again.resume(tmp_path / "ft" / "checkpoint.safetensors")  # its data's statistics are not the ones it uses
    assert [again.step()["total"] for _ in range(2)] == tail
    with pytest.raises(samor.Error, match="another architecture"):
        samor.TokenizerTrainer(config="small", zoo_clips=16).initialize_from(tmp_path / "base")


def test_rotation_std_floor_is_a_configuration_field_the_trainer_normalizes_with(tmp_path):
    plain = samor.TokenizerTrainer(config="tiny", zoo_clips=30, seed=4, steps=3)
    floored = samor.TokenizerTrainer(config="tiny", zoo_clips=30, seed=4, steps=3, overrides={"rotation_std_floor": 0.25})
    assert plain.config["rotation_std_floor"] == 0 and floored.config["rotation_std_floor"] == 0.25
    # The same seed, weights and batch; only the normalization of the targets differs.
    assert plain.step()["total"] != floored.step()["total"]
    floored.fit(2, checkpoint=tmp_path / "f" / "checkpoint.safetensors", checkpoint_every=1)
    with pytest.raises(samor.Error, match="rotation_std_floor"):
        samor.TokenizerTrainer(config="tiny", zoo_clips=30, seed=4, steps=3).resume(tmp_path / "f" / "checkpoint.safetensors")


@needs_model
def test_generator_training_resumes_exactly_and_its_export_generates(tmp_path):
    args = dict(config="tiny", zoo_clips=40, seed=2, steps=6)
    a = samor.GeneratorTrainer(**args)
    assert a.config["name"] == "tiny" and a.train_clips > 0 and a.validation_clips > 0
    assert a.config["parts"] == 8 and pathlib.Path(a.tokenizer).is_absolute()
    rows = []
    a.fit(3, progress=rows.append, every=1, validate_every=3, checkpoint=tmp_path / "gen" / "checkpoint.safetensors", checkpoint_every=3)
    assert [r["step"] for r in rows] == [1, 2, 3] and 0 <= rows[-1]["validation"]["base_accuracy"] <= 1
    tail_a = [a.step()["total"] for _ in range(2)]
    b = samor.GeneratorTrainer(**args)
    b.resume(tmp_path / "gen" / "checkpoint.safetensors")
    assert b.steps == 3 and [b.step()["total"] for _ in range(2)] == tail_a
    b.export(tmp_path / "exported" / "generator.safetensors")
    gen = samor.Generator.load(tmp_path / "exported")
    rig = samor.zoo(1, seed=5)[0]
    tokens = gen.generate("a person walks forward", rig, seconds=1.0)
    assert tokens.codes.shape[1:] == (8, gen.tokenizer.config["rvq_layers"])
    assert samor.Generator.load(tmp_path / "gen").config["name"] == "tiny"  # the run's checkpoint loads too
    with pytest.raises(samor.Error, match="unknown generator configuration field"):
        samor.GeneratorTrainer(config="tiny", overrides={"bogus": 1}, zoo_clips=10)


def test_training_stops_on_an_exception_in_progress_and_refuses_bad_configs():
    t = samor.TokenizerTrainer("tiny", zoo_clips=30, seed=1)

    def stop(row):
        if row["step"] == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        t.fit(10, progress=stop, every=1)
    assert t.steps == 2
    with pytest.raises(samor.Error, match="unknown tokenizer configuration field 'bogus'"):
        samor.TokenizerTrainer("tiny", overrides={"bogus": 1})
    with pytest.raises(samor.Error):
        samor.TokenizerTrainer("tiny", overrides={"batch": -1})
    assert samor.TokenizerTrainer({"name": "tiny", "batch": 4}, zoo_clips=30).config["batch"] == 4


# --- pictures and pages ----------------------------------------------------------------------

def test_render_strip_and_view_page(tmp_path):
    clip = samor.zoo(1, seed=2)[0]
    img = samor.render_strip(clip, frames=3, width=64, height=48)
    assert img.shape == (48, 192, 3) and img.dtype == np.uint8 and img.min() < 200  # something drawn on white
    page = tmp_path / "view.html"
    samor.write_view(page, [clip], names=["walker"], title="test page")
    text = page.read_text()
    assert "<html" in text.lower() and "walker" in text and "test page" in text
