#!/usr/bin/python3
# SPDX-License-Identifier: MIT
"""PyTorch counterpart of bench/bench_generator.cpp: the SAMoR MaskGIT generator at
GeneratorConfig::named("small") (K = 8 parts, Q = 4 RVQ layers, 512 codes), the same
architecture and layer shapes as include/samor/generator/{mask_generator,token_transformer,text_encoder,
skeleton_pool,generation}.hpp:

  text      EmbeddingBag(8192, d, mean) over each word's hashed row + character-trigram rows
            (the same FNV-1a hashing as text_encoder.hpp), + sinusoidal word position, 2 pre-LN
            blocks with the word padding mask, masked mean over the words, LN -> (B, d)
  skeleton  mean over the real joints of Linear(52, d) of the sinusoidal rest-pose anchor
            features + EmbeddingBag(2048, d, mean) of the joint-name pieces, + Linear(8, d) of
            the part-slot mass, LN -> (B, d)
  base      Embedding(513, d) of layer-0 codes and [MASK]; condition tokens Linear(d, d) of the
            text vector and Linear(d, d) of the skeleton vector (each replaceable by a learned
            null vector), prepended: sequence 2 + N; positions = sinusoidal time (S, d) + learned
            part embedding (K, d); 4 pre-LN blocks (x + MHA(LN1 x), then + Linear(4d, d) GELU
            Linear(d, 4d) of LN2, dropout 0.1 on both branches in training); LN; Linear(d, 512)
  residual  the same with 2 blocks; input = sum of the embeddings (Embedding(Q 512, d)) of the
            known lower layers + a layer embedding (Q, d)
  retrieval Embedding(512, 64) of layer-0 codes averaged over time per part, Linear(8 64, 64);
            Linear(d, 64) of the text vector; both L2-normalized
  losses    masked cross-entropy of the base stage (cosine mask ratio; 10% random code, 88%
            [MASK]; whole part slots over a time range with probability 0.2) + cross-entropy of
            a random residual layer q in 1..3 + 0.1 symmetric InfoNCE (temperature 0.1);
            condition dropout 0.1 for text and skeleton

Timed, for each torch thread count; median of --iters iterations after --warmup:
  generator/generate_4s  the conditions (text encoder + skeleton pool of one caption and rig) and
                         the decoding loop of generation.hpp for a 4-second clip (S = 20 steps,
                         N = 160 tokens): 10 iterations of a batch-2 [cond; uncond] forward under
                         no_grad, guidance uncond + 4 (cond - uncond), torch.multinomial over
                         the softmax of the masked positions, confidence sort and re-masking to
                         floor(N cos(pi/2 (i+1)/10)); then 3 residual passes (guidance 5), each
                         sampled. The tokenizer's decode of the codes is not included.
  generator/base_pass    one guided base pass (batch 2, N = 160), the unit generate_4s runs 10x.
  generator/train_step   one training step at batch 32, 32 steps per sequence (N = 256): the batch
                         (32 clips drawn with replacement from 32, their rigs padded to the
                         largest), zero_grad, forward + losses, backward, clip_grad_norm_(1.0),
                         AdamW (lr 5e-4, weight decay 0.01) step.

The data: the captions and joint counts of the C++ benchmark's clips (data::zoo_clips(1, 3) for
generation, data::zoo_clips(32, 7) for training, listed below), hashed exactly as the C++ text
encoder does; the rigs are synthetic with those joint counts (random rest poses, 5-20 name rows
per joint, random part slots); the codes are uniform random; the weights random: the cost does
not depend on the values.

Reproduce (repository root; OpenBLAS as in bench/RESULTS.md, "The PyTorch environment"):
  MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=67108864 \\
      /usr/bin/python3 bench/torch/bench_generator.py --threads 1 2 --openblas-threads 1 2
--precision fp32 bf16 also times the training step under torch.autocast("cpu", dtype=torch.bfloat16)
(the counterpart of bench_generator's train_step rows with bf16:1).
OpenBLAS's environment is set before torch is imported (openblas_env.py): OPENBLAS_CORETYPE and
OPENBLAS_L2_SIZE removed; --openblas-threads N [N ...] runs once per OpenBLAS thread count (default:
OPENBLAS_NUM_THREADS if set, else 1 and 2, the best of each benchmark printed last).
The script prints its parameter count next to the C++ model's (nn::parameter_count, the
`params` counter of bench_generator); they must be equal.
Differences from the C++ benchmark: synthetic rigs instead of zoo skeletons; sampling and
re-masking are vectorized torch ops (C++: a scalar loop per position); the residual input is one
EmbeddingBag(mode="sum") over the known lower layers (C++: the bag mean times the layer count);
under no_grad in eval mode nn.MultiheadAttention may take torch's fused fast path.
"""
import argparse
import json
import math
import os
import random
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import openblas_env  # noqa: E402

openblas_env.configure()  # before torch loads OpenBLAS
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

# GeneratorConfig::named("small") with the default token layout.
PARTS, RVQ_LAYERS, CODES = 8, 4, 512
MASK_ID = CODES
D, HEADS, FF_MULT = 128, 4, 4
LAYERS, RESIDUAL_LAYERS, TEXT_LAYERS = 4, 2, 2
MAX_STEPS, TEXT_BUCKETS, MAX_WORDS, EMBED_DIM = 32, 8192, 24, 64
COND_DROPOUT, RANDOM_FRACTION, MASK_FRACTION, PART_MASK_PROBABILITY = 0.1, 0.1, 0.88, 0.2
CONTRASTIVE_WEIGHT, RESIDUAL_WEIGHT, DROPOUT = 0.1, 1.0, 0.1
BATCH, LR, GRAD_CLIP, WEIGHT_DECAY = 32, 5e-4, 1.0, 0.01
# The skeleton pool (skeleton_pool.hpp): SkeletonEncoding with 6 anchor frequencies, 2048 name buckets.
NAME_BUCKETS, ANCHOR_FREQ, PART_SLOTS = 2048, 6, 8
ANCHOR_WIDTH = 4 * (2 * ANCHOR_FREQ + 1)
# GenerationOptions defaults; a 4-second clip at 20 fps, downsampled 4x by the tokenizer.
ITERATIONS, CFG_SCALE, RESIDUAL_CFG_SCALE, TEMPERATURE = 10, 4.0, 5.0, 1.0
CLIP_STEPS = 4 * 20 // 4
# nn::parameter_count<float>(model) of bench_generator.cpp at this configuration.
CPP_PARAMS = 3508736

# The C++ benchmark's data: data::zoo_clips(1, 3) (generation) and data::zoo_clips(32, 7)
# (training): (real joints, caption).
GEN_RIG = (44, "the spider turns around in a circle to the right slowly")
TRAIN_RIGS = [
    (28, "the chicken walks forward steadily, curving to the left"),
    (40, "a six-legged insect walks"),
    (49, "a woman stands and looks around vigorously"),
    (61, "a woman walks ahead steadily"),
    (7, "a robot arm idles with small adjustments energetically"),
    (24, "a child runs fast quickly"),
    (50, "a large spider spins around to the left steadily"),
    (29, "the long-tailed dog races calmly"),
    (50, "a spider scuttles curving to the left"),
    (23, "a person stands still calmly"),
    (13, "a robot dog runs curving to the right, with big strides"),
    (33, "a wolf walks forward"),
    (53, "a small crab walks sideways to the left fast and vigorously"),
    (34, "a parrot runs curving to the right, quickly"),
    (57, "a crab turns around in a circle to the right leisurely and energetically"),
    (57, "a small crab waves its left claw slowly"),
    (35, "the long-necked heron turns around in a circle to the left at a slow pace"),
    (56, "a large spider jumps in place at a slow pace"),
    (34, "a small snake slithers in a curve to the left vigorously"),
    (53, "a humanoid jumps forward fast"),
    (34, "a dog looks around"),
    (17, "the goldfish swims ahead calmly"),
    (47, "a spider walks forward fast, with small steps, curving to the left"),
    (18, "a legged robot trots along at a steady pace"),
    (41, "the chicken stands still, looking around energetically"),
    (19, "a sturdy six-legged robot turns around in a circle to the right at a slow pace"),
    (56, "the crab stands still, snapping its claws"),
    (8, "the robot arm sways back and forth as if waving slowly"),
    (36, "a parrot flaps its wings and flies forward quickly and energetically"),
    (18, "a robot dog leaps forward, turning to the left"),
    (38, "the long-necked duck hops in place leisurely"),
    (32, "the large horse trots along vigorously and leisurely"),
]


def time_embedding(steps, d):
    e = torch.zeros(steps, d)
    t = torch.arange(steps, dtype=torch.float64)[:, None]
    f = torch.pow(10000.0, -2.0 * torch.arange(d // 2, dtype=torch.float64) / d)[None]
    e[:, 0::2] = torch.sin(t * f).float()
    e[:, 1::2] = torch.cos(t * f).float()
    return e


# ---------------------------------------------------------------------------------------------
# Text: text_encoder.hpp's words and hashed rows.
# ---------------------------------------------------------------------------------------------
def fnv1a(s, h=0xcbf29ce484222325):
    for c in s.encode():
        h ^= c
        h = (h * 0x100000001b3) & 0xFFFFFFFFFFFFFFFF
    return h


def text_words(text):
    out, cur = [], ""
    for ch in text:
        if ch.isascii() and ch.isalnum():
            cur += ch.lower()
        elif cur:
            out.append(cur)
            cur = ""
    if cur:
        out.append(cur)
    return out


def word_rows(word, buckets):
    def hashed(kind, s):
        return 1 + fnv1a(s, fnv1a(kind)) % (buckets - 1)
    framed = "<" + word + ">"
    return [hashed("w:", word)] + [hashed("g:", framed[i:i + 3]) for i in range(len(framed) - 2)]


def text_inputs(captions):
    """EmbeddingBag rows and offsets (B L bags), the padding mask (B, L) and the mean weights (B, L, 1)."""
    words = [text_words(c)[:MAX_WORDS] for c in captions]
    b, length = len(captions), max(1, max(len(w) for w in words))
    idx, off = [], []
    pad = torch.zeros(b, length, dtype=torch.bool)
    keep = torch.zeros(b, length, 1)
    for i, w in enumerate(words):
        for j in range(length):
            off.append(len(idx))
            if j < len(w):
                idx += word_rows(w[j], TEXT_BUCKETS)
                keep[i, j, 0] = 1.0 / len(w)
            else:
                idx.append(0)
                if len(w) == 0 and j == 0:
                    keep[i, j, 0] = 1.0
                else:
                    pad[i, j] = True
    return torch.tensor(idx), torch.tensor(off), pad, keep


# ---------------------------------------------------------------------------------------------
# The model.
# ---------------------------------------------------------------------------------------------
class Block(nn.Module):
    """nn::TransformerBlock: pre-LN, x + drop(attn(ln1 x)), then + drop(ff(ln2 h))."""

    def __init__(self, dropout):
        super().__init__()
        self.ln1 = nn.LayerNorm(D)
        self.attn = nn.MultiheadAttention(D, HEADS, batch_first=True)
        self.ln2 = nn.LayerNorm(D)
        self.ff1 = nn.Linear(D, FF_MULT * D)
        self.ff2 = nn.Linear(FF_MULT * D, D)
        self.p = dropout

    def forward(self, x, kpm=None):
        y = self.ln1(x)
        h = x + self._drop(self.attn(y, y, y, key_padding_mask=kpm, need_weights=False)[0])
        return h + self._drop(self.ff2(F.gelu(self.ff1(self.ln2(h)))))

    def _drop(self, x):
        return F.dropout(x, self.p, True) if self.training and self.p > 0 else x


class TextEncoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.table = nn.EmbeddingBag(TEXT_BUCKETS, D, mode="mean")
        self.blocks = nn.ModuleList([Block(0.0) for _ in range(TEXT_LAYERS)])
        self.out_ln = nn.LayerNorm(D)

    def forward(self, captions):  # B captions -> (B, d)
        idx, off, pad, keep = text_inputs(captions)
        b, length = pad.shape
        h = self.table(idx, off).view(b, length, D) + time_embedding(length, D)[None]
        for blk in self.blocks:
            h = blk(h, pad)
        return self.out_ln((h * keep).sum(1))


class SkeletonPool(nn.Module):
    def __init__(self):
        super().__init__()
        self.anchor = nn.Linear(ANCHOR_WIDTH, D)
        self.names = nn.EmbeddingBag(NAME_BUCKETS, D, mode="mean")
        self.slots = nn.Linear(PART_SLOTS, D)
        self.ln = nn.LayerNorm(D)

    def forward(self, sk):  # B rigs -> (B, d)
        b, j = sk["B"], sk["J"]
        per_joint = (self.anchor(sk["anchor"]) + self.names(sk["name_idx"], sk["name_off"])).view(b, j, D)
        return self.ln((per_joint * sk["weight"]).sum(1) + self.slots(sk["mass"]))


class TokenTransformer(nn.Module):
    def __init__(self, layers):
        super().__init__()
        self.part_embed = nn.Parameter(torch.randn(PARTS, D) * 0.5)
        self.null_text = nn.Parameter(torch.randn(1, D) * 0.5)
        self.null_skeleton = nn.Parameter(torch.randn(1, D) * 0.5)
        self.text_in = nn.Linear(D, D)
        self.skeleton_in = nn.Linear(D, D)
        self.blocks = nn.ModuleList([Block(DROPOUT) for _ in range(layers)])
        self.out_ln = nn.LayerNorm(D)
        self.head = nn.Linear(D, CODES)

    def forward(self, x, steps, text, skel, drop_text, drop_skel, pad):
        # x (B, N, d), text (B, d), skel (B, d), drop_* (B) bool or None, pad (B, N) bool or None
        ct = self.text_in(text)
        if drop_text is not None and bool(drop_text.any()):
            ct = torch.where(drop_text[:, None], self.null_text, ct)
        cs = self.skeleton_in(skel)
        if drop_skel is not None and bool(drop_skel.any()):
            cs = torch.where(drop_skel[:, None], self.null_skeleton, cs)
        n = steps * PARTS
        pos = (time_embedding(steps, D)[:, None] + self.part_embed[None]).reshape(1, n, D)
        h = torch.cat([ct[:, None], cs[:, None], x + pos], 1)  # (B, 2 + N, d)
        kpm = None if pad is None else F.pad(pad, (2, 0), value=False)
        for blk in self.blocks:
            h = blk(h, kpm)
        return self.head(self.out_ln(h[:, 2:])).reshape(-1, CODES)  # (B N, codes)


def l2_normalize(x):
    return x / torch.sqrt((x * x).sum(1, keepdim=True) + 1e-8)


class MaskGenerator(nn.Module):
    def __init__(self):
        super().__init__()
        self.text = TextEncoder()
        self.skeleton = SkeletonPool()
        self.base_embed = nn.Embedding(CODES + 1, D)
        self.base = TokenTransformer(LAYERS)
        self.residual_embed = nn.EmbeddingBag(RVQ_LAYERS * CODES, D, mode="sum")
        self.layer_embed = nn.Parameter(torch.randn(RVQ_LAYERS, D) * 0.5)
        self.residual = TokenTransformer(RESIDUAL_LAYERS)
        self.motion_embed = nn.Embedding(CODES, EMBED_DIM)
        self.motion_proj = nn.Linear(PARTS * EMBED_DIM, EMBED_DIM)
        self.text_proj = nn.Linear(D, EMBED_DIM)

    def base_logits(self, tokens, steps, text, skel, drop_text, drop_skel, pad):  # tokens (B, N)
        return self.base(self.base_embed(tokens), steps, text, skel, drop_text, drop_skel, pad)

    def residual_logits(self, codes, layer, steps, text, skel, drop_text, drop_skel, pad):
        # codes (B, N, Q) with layers < layer[b] known -> logits (B N, codes) of layer[b]
        b, n, q = codes.shape
        rows = codes + torch.arange(q) * CODES  # layer l's code c at row l codes + c
        known = (torch.arange(q)[None] < layer[:, None])[:, None].expand(b, n, q)
        counts = layer.repeat_interleave(n)
        off = torch.cat([torch.zeros(1, dtype=torch.long), counts.cumsum(0)[:-1]])
        x = self.residual_embed(rows[known], off).view(b, n, D) + self.layer_embed[layer][:, None]
        return self.residual(x, steps, text, skel, drop_text, drop_skel, pad)

    def motion_embedding(self, base_codes, lengths, steps):  # base_codes (B, S K) -> (B, E)
        b = base_codes.shape[0]
        e = self.motion_embed(base_codes).view(b, steps, PARTS, EMBED_DIM)
        w = (torch.arange(steps)[None] < lengths[:, None]).float() / lengths[:, None].float()
        per_part = (e * w[:, :, None, None]).sum(1)  # (B, K, E)
        return l2_normalize(self.motion_proj(per_part.reshape(b, PARTS * EMBED_DIM)))

    def losses(self, batch):
        codes, lengths = batch["codes"], batch["lengths"]  # (B, S, K, Q), (B)
        b, s = codes.shape[0], codes.shape[1]
        n = s * PARTS
        text = self.text(batch["captions"])
        skel = self.skeleton(batch["sk"])
        drop_text = torch.rand(b) < COND_DROPOUT
        drop_skel = torch.rand(b) < COND_DROPOUT
        pad = (torch.arange(n)[None] // PARTS) >= lengths[:, None]  # (B, N)
        base_codes = codes[..., 0].reshape(b, n)
        tokens, targets = noise(base_codes, lengths.tolist())
        logits = self.base_logits(tokens, s, text, skel, drop_text, drop_skel, pad)
        targets = targets.reshape(-1)
        total = F.cross_entropy(logits, targets, ignore_index=-100)
        with torch.no_grad():
            hit = targets >= 0
            base_accuracy = (logits.argmax(1)[hit] == targets[hit]).float().mean().item()
        # Residual stage: a random layer q in 1..Q-1 per sample from the true lower layers.
        layer = torch.randint(1, RVQ_LAYERS, (b,))
        flat = codes.reshape(b, n, RVQ_LAYERS)
        rt = flat.gather(2, layer[:, None, None].expand(b, n, 1)).squeeze(2).masked_fill(pad, -100).reshape(-1)
        rlogits = self.residual_logits(flat, layer, s, text, skel, drop_text, drop_skel, pad)
        total = total + F.cross_entropy(rlogits, rt, ignore_index=-100) * RESIDUAL_WEIGHT
        with torch.no_grad():
            hit = rt >= 0
            residual_accuracy = (rlogits.argmax(1)[hit] == rt[hit]).float().mean().item()
        # Text-motion InfoNCE.
        zt = l2_normalize(self.text_proj(text))
        zm = self.motion_embedding(base_codes, lengths, s)
        sim = (zt @ zm.t()) * (1 / 0.1)
        diag = torch.arange(b)
        nce = (F.cross_entropy(sim, diag) + F.cross_entropy(sim.t().contiguous(), diag)) * 0.5
        total = total + nce * CONTRASTIVE_WEIGHT
        return total, base_accuracy, residual_accuracy


def training_mask_count(n, u):
    return min(max(math.ceil(math.cos(math.pi / 2 * u) * n - 1e-9), 1), n)


def noise(base_codes, lengths):
    """generator.hpp's base-stage noise: tokens with [MASK] / random codes, targets (-100 elsewhere)."""
    tokens = base_codes.clone()
    targets = torch.full_like(base_codes, -100)
    for i, length in enumerate(lengths):
        real = length * PARTS
        if random.random() < PART_MASK_PROBABILITY:  # whole part slots over a time range
            slot = torch.rand(PARTS) < 0.5
            if not bool(slot.any()):
                slot[random.randrange(PARTS)] = True
            t0, t1 = 0, length
            if random.random() < 0.5:
                t0 = random.randrange(length)
                t1 = t0 + 1 + random.randrange(length - t0)
            grid = torch.zeros(length, PARTS, dtype=torch.bool)
            grid[t0:t1] = slot
            chosen = grid.reshape(-1).nonzero().squeeze(1)
            targets[i, chosen] = base_codes[i, chosen]
            tokens[i, chosen] = MASK_ID
        else:
            m = training_mask_count(real, random.random())
            chosen = torch.randperm(real)[:m]
            targets[i, chosen] = base_codes[i, chosen]
            r = torch.rand(m)
            rnd = chosen[r < RANDOM_FRACTION]
            tokens[i, rnd] = torch.randint(CODES, (rnd.numel(),))
            tokens[i, chosen[(r >= RANDOM_FRACTION) & (r < RANDOM_FRACTION + MASK_FRACTION)]] = MASK_ID
    return tokens, targets


# ---------------------------------------------------------------------------------------------
# Generation: generation.hpp.
# ---------------------------------------------------------------------------------------------
def masked_after_iteration(n, i, iterations):
    if n < 1 or i + 1 == iterations:
        return 0
    return min(n - 1, math.floor(math.cos(math.pi / 2 * (i + 1) / iterations) * n))


@torch.no_grad()
def make_condition(model, caption, rig):
    return model.text([caption]), model.skeleton(rig)  # (1, d), (1, d)


UNCOND = torch.tensor([False, True])  # [cond; uncond]: the second row's text is the null vector


@torch.no_grad()
def guided_base_logits(model, tokens, steps, cond, scale):  # tokens (1, N) -> (N, codes)
    text, skel = cond
    n = tokens.shape[1]
    both = model.base_logits(tokens.expand(2, n), steps, text.expand(2, D), skel.expand(2, D), UNCOND, None, None)
    c, u = both[:n], both[n:]
    return u + scale * (c - u)


@torch.no_grad()
def guided_residual_logits(model, codes, q, steps, cond, scale):  # codes (1, N, Q) -> (N, codes)
    text, skel = cond
    n = codes.shape[1]
    both = model.residual_logits(codes.expand(2, n, RVQ_LAYERS), torch.tensor([q, q]), steps, text.expand(2, D),
                                 skel.expand(2, D), UNCOND, None, None)
    c, u = both[:n], both[n:]
    return u + scale * (c - u)


@torch.no_grad()
def generate_codes(model, cond, steps, seed=1):  # -> (S, K, Q)
    gen = torch.Generator().manual_seed(seed)
    n = steps * PARTS
    tokens = torch.full((1, n), MASK_ID, dtype=torch.long)
    masked = torch.arange(n)
    for it in range(ITERATIONS):
        if masked.numel() == 0:
            break
        logits = guided_base_logits(model, tokens, steps, cond, CFG_SCALE)
        probs = torch.softmax(logits[masked] / TEMPERATURE, 1)
        code = torch.multinomial(probs, 1, generator=gen)  # (M, 1)
        conf = probs.gather(1, code).squeeze(1)
        tokens[0, masked] = code.squeeze(1)
        keep = masked_after_iteration(n, it, ITERATIONS)
        masked = masked[torch.argsort(conf)[:keep]]  # re-mask the least confident
        tokens[0, masked] = MASK_ID
    codes = torch.zeros(1, n, RVQ_LAYERS, dtype=torch.long)
    codes[0, :, 0] = tokens[0]
    for q in range(1, RVQ_LAYERS):
        logits = guided_residual_logits(model, codes, q, steps, cond, RESIDUAL_CFG_SCALE)
        codes[0, :, q] = torch.multinomial(torch.softmax(logits / TEMPERATURE, 1), 1, generator=gen).squeeze(1)
    return codes.view(steps, PARTS, RVQ_LAYERS)


# ---------------------------------------------------------------------------------------------
# Synthetic rigs and batches.
# ---------------------------------------------------------------------------------------------
def synthetic_rig(joints, g):
    """One rig of `joints` real joints: anchor features (J, 52), name rows per joint, slot mass (8)."""
    rest = torch.rand(joints, 4, generator=g)  # x, y, z, depth / 8
    feats = [rest]
    for k in range(ANCHOR_FREQ):
        f = math.pi * 2 ** k
        feats += [torch.sin(f * rest), torch.cos(f * rest)]
    anchor = torch.cat(feats, 1)
    names = [torch.randint(3, NAME_BUCKETS, (int(torch.randint(5, 21, (1,), generator=g)),), generator=g).tolist()
             for _ in range(joints)]
    slots = torch.randint(PART_SLOTS, (joints,), generator=g)
    mass = torch.bincount(slots, minlength=PART_SLOTS).float() / joints
    return {"joints": joints, "anchor": anchor, "names": names, "mass": mass}


def skeleton_batch(rigs):
    """B rigs padded to the largest (padded joints: zero anchors, the unknown name row 0, weight 0)."""
    b, j = len(rigs), max(r["joints"] for r in rigs)
    anchor = torch.zeros(b * j, ANCHOR_WIDTH)
    weight = torch.zeros(b, j, 1)
    idx, off = [], []
    for i, r in enumerate(rigs):
        n = r["joints"]
        anchor[i * j:i * j + n] = r["anchor"]
        weight[i, :n] = 1.0 / n
        for jj in range(j):
            off.append(len(idx))
            idx += r["names"][jj] if jj < n else [0]
    return {"B": b, "J": j, "anchor": anchor, "name_idx": torch.tensor(idx), "name_off": torch.tensor(off),
            "weight": weight, "mass": torch.stack([r["mass"] for r in rigs])}


def median_time(fn, warmup, iters):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts)


def main():
    global BATCH, MAX_STEPS
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--train-shape", type=int, nargs=2, metavar=("BATCH", "STEPS"), default=[BATCH, MAX_STEPS],
                    help="training batch and steps per sequence (24 24: the `small` configuration the main job trains, "
                         "bench_generator's generator_small/train_step)")
    ap.add_argument("--only", choices=["generate_4s", "base_pass", "train_step"], help="run one benchmark")
    ap.add_argument("--precision", nargs="+", choices=["fp32", "bf16"], default=["fp32"],
                    help="train_step at fp32 and/or under torch.autocast('cpu', dtype=torch.bfloat16) (bf16)")
    args = ap.parse_args()
    BATCH, MAX_STEPS = args.train_shape
    print(f"torch {torch.__version__}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}",
          file=sys.stderr)
    torch.set_num_threads(1)
    a = torch.randn(512, 512)
    gemm_s, _ = median_time(lambda: a @ a, 3, 10)
    gflops = 2 * 512 ** 3 / gemm_s * 1e-9
    print(f"torch GEMM 512^3, torch threads 1, OpenBLAS threads {os.environ.get('OPENBLAS_NUM_THREADS')}: {gflops:.1f} GFLOP/s",
          file=sys.stderr)
    if gflops < 20:
        print("WARNING: torch runs on a slow BLAS (netlib?); put OpenBLAS's libblas.so.3 first on "
              "LD_LIBRARY_PATH (see bench/RESULTS.md)", file=sys.stderr)

    torch.manual_seed(1)
    random.seed(1)
    model = MaskGenerator()
    params = list(model.parameters())
    n_params = sum(p.numel() for p in params)
    print(f"parameters: torch {n_params}, C++ {CPP_PARAMS} ({'equal' if n_params == CPP_PARAMS else 'DIFFERENT'})",
          file=sys.stderr)
    opt = torch.optim.AdamW(params, lr=LR, weight_decay=WEIGHT_DECAY)

    g = torch.Generator().manual_seed(7)
    gen_rig = skeleton_batch([synthetic_rig(GEN_RIG[0], g)])
    train_rigs = [synthetic_rig(j, g) for j, _ in TRAIN_RIGS]
    train_codes = [torch.randint(CODES, (MAX_STEPS, PARTS, RVQ_LAYERS), generator=g) for _ in TRAIN_RIGS]

    def generate_4s():
        model.eval()
        cond = make_condition(model, GEN_RIG[1], gen_rig)
        return generate_codes(model, cond, CLIP_STEPS)

    cond = make_condition(model.eval(), GEN_RIG[1], gen_rig)
    all_masked = torch.full((1, CLIP_STEPS * PARTS), MASK_ID, dtype=torch.long)

    def base_pass():
        model.eval()
        return guided_base_logits(model, all_masked, CLIP_STEPS, cond, CFG_SCALE)

    precision = {"bf16": False}

    def train_step():  # GeneratorTrainer::step: sample a batch (every clip is exactly max_steps long), then a step
        model.train()
        picks = [random.randrange(len(TRAIN_RIGS)) for _ in range(BATCH)]
        batch = {"codes": torch.stack([train_codes[i] for i in picks]),
                 "lengths": torch.full((BATCH,), MAX_STEPS, dtype=torch.long),
                 "captions": [TRAIN_RIGS[i][1] for i in picks],
                 "sk": skeleton_batch([train_rigs[i] for i in picks])}
        opt.zero_grad(set_to_none=False)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision["bf16"]):
            loss, _, _ = model.losses(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, GRAD_CLIP)
        opt.step()
        return loss.item()

    rows = []
    for prec in args.precision:
        precision["bf16"] = prec == "bf16"
        for t in args.threads:
            torch.set_num_threads(t)
            for name, fn in (("generate_4s", generate_4s), ("base_pass", base_pass), ("train_step", train_step)):
                if (args.only and name != args.only) or (prec == "bf16" and name != "train_step"):
                    continue
                med, best = median_time(fn, args.warmup, args.iters)
                label = f"generator/{name}" + (f" B={BATCH} S={MAX_STEPS} {prec}" if name == "train_step" else "")
                rows.append({"benchmark": label, "torch_threads": t, "seconds": med, "min_seconds": best})
                print(f"{label:32s} threads {t}  {med:8.4f} s  (min {best:.4f})", flush=True)
    print("\n| benchmark | torch threads | s / iteration (median) | min |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['benchmark']} | {r['torch_threads']} | {r['seconds']:.4f} | {r['min_seconds']:.4f} |")
    print(json.dumps({"torch": torch.__version__, "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
                      "gemm_gflops_1t": round(gflops, 1), "params": n_params, "cpp_params": CPP_PARAMS,
                      "results": rows}))


if __name__ == "__main__":
    main()
