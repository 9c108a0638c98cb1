#!/usr/bin/python3
# SPDX-License-Identifier: MIT
"""PyTorch counterpart of bench/bench_tokenizer.cpp: the SAMoR part tokenizer at the reference
configuration (/work/shared/DESIGN.md, "Reference benchmark configuration"), the same
architecture and layer shapes as include/samor/tokenizer/{part_tokenizer,graph_block,skeleton_encoding,
name_embedding,rvq}.hpp:

  encoder   input Linear(13, d) + skeleton encoding (anchor Linear(52, d) of the sinusoidal
            rest-pose features + mean EmbeddingBag(4096, d) of name pieces, whole-skeleton name
            dropout 0.3) -> per joint Conv1d(d, d, 4, 2, 1), GELU, Conv1d(d, d, 4, 2, 1)
            -> + sinusoidal time embedding -> 3 graph blocks
  block     pre-LN: spatial MHA over the J joints of a frame with the skeleton's learned graph
            bias (table (36, H) indexed by hop x edge type) and the key padding mask; temporal
            MHA over the T' frames of a joint; Linear(d, 4d), GELU, Linear(4d, d)
  pooling   K = 8 learned queries cross-attend to LN(joints) (key padding mask), + queries,
            LN, Linear(d, d)
  RVQ       Q = 4 layers of 512 codes shared by all tokens: nearest code by one matmul per
            layer, EMA codebook update with dead-code reset (no gradient), quantizer dropout
            0.2, straight-through values, commitment loss
  decoder   the rig's joint encodings + time embedding cross-attend (LN q, LN memory) to the
            tokens + part embedding, + FF; 3 graph blocks; ConvTranspose1d(d, d, 4, 2, 1),
            GELU, ConvTranspose1d; LN; Linear(d, 13)
  losses    masked smooth-L1 reconstruction + root-relative position (beta 0.02) and velocity
            (x4) terms + 0.02 commitment + 0.5 attention supervision (cross-entropy of the
            head-averaged pooling attention against the part-slot labels)

B = 16, T = 64, J = 24 (padded), d = 128, 4 heads. The data are synthetic with the shapes and
structure of the C++ batch (random trees of the same real joint counts, padded to 24; random
features, names, part labels): the cost does not depend on the values. Timed: a training step
(zero_grad, forward, backward, clip_grad_norm_, Adam step) and encode+decode under
torch.no_grad, for each torch thread count; median of --iters iterations after --warmup.
--precision fp32 bf16 also times both under torch.autocast("cpu", dtype=torch.bfloat16), torch's
own mixed precision (the counterpart of bench_tokenizer's bf16:1 rows, core/precision.hpp).

--config small: the main job's configuration (d = 64, 2 + 2 blocks, T = 32) at its median
padded joint count, J = 57, the counterpart of bench_tokenizer's tokenizer_small/*; the FLOP
counts come from the same formula (tokenizer_flops, equal to the C++ one's).

Reproduce (repository root; OpenBLAS as in bench/RESULTS.md, "The PyTorch environment"):
  MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=67108864 \\
      /usr/bin/python3 bench/torch/bench_tokenizer.py --threads 1 2 --openblas-threads 1 2
(OpenBLAS as the system BLAS: apt-get install libopenblas0-pthread; before 2026-12-25 it was
unpacked into /tmp/openblas and put first on LD_LIBRARY_PATH.)
OpenBLAS's environment is set before torch is imported (openblas_env.py): OPENBLAS_CORETYPE and
OPENBLAS_L2_SIZE removed; --openblas-threads N [N ...] runs once per OpenBLAS thread count (default:
OPENBLAS_NUM_THREADS if set, else 1 and 2, the best of each benchmark printed last).
On a machine where another process keeps a core busy, torch threads 2 collapses (seen: 12 s per
training step against 1.4 s on one thread) because OpenMP's threads spin-wait at every
barrier; OMP_WAIT_POLICY=PASSIVE avoids that (1.7 s) but is not part of the reference setting.
Differences from the C++ benchmark: synthetic data instead of zoo clips; the graph bias is
materialized as a (B T' H, J, J) attn_mask (C++ uses it grouped per skeleton); torch's
convolutions are channels-first (permutes around them) and its ConvTranspose1d takes the
slow_conv_transpose path (a per-sample loop) on this build.
"""
import argparse
import json
import math
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import openblas_env  # noqa: E402

openblas_env.configure()  # before torch loads OpenBLAS
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

# TokenizerConfig::named("reference")
B, T, J, FEAT = 16, 64, 24, 13
D, HEADS, FF_MULT = 128, 4, 4
ENC_BLOCKS, DEC_BLOCKS, DOWNSAMPLE = 3, 3, 4
PARTS, RVQ_LAYERS, CODES = 8, 4, 512
EMA_DECAY, DEAD_THRESHOLD, QUANT_DROPOUT, COMMITMENT = 0.99, 1.0, 0.2, 0.02
NAME_DROPOUT, NAME_BUCKETS, ANCHOR_FREQ = 0.3, 4096, 6
POSITION_WEIGHT, ATT_SUPERVISION = 1.0, 0.5
LR, GRAD_CLIP = 2e-4, 1.0
EDGE_TYPES, PART_SLOTS = 6, 8
ANCHOR_WIDTH = 4 * (2 * ANCHOR_FREQ + 1)
# Real joints of the C++ batch's 16 windows (zoo clips with <= 24 joints, largest first; the
# label of bench_tokenizer's output).
DEFAULT_JOINT_COUNTS = [24] * 9 + [23] * 7

# --config small: TokenizerConfig::named("small") at the main job's median padded joint count
# (bench_tokenizer's tokenizer_small/*: 57 joints, its windows' real joints in its label).
CONFIGS = {
    "reference": dict(B=16, T=64, J=24, D=128, ENC_BLOCKS=3, DEC_BLOCKS=3, LR=2e-4, joints=DEFAULT_JOINT_COUNTS),
    "small": dict(B=16, T=32, J=57, D=64, ENC_BLOCKS=2, DEC_BLOCKS=2, LR=1e-3, joints=[57] * 6 + [56] * 9 + [55]),
}


def tokenizer_flops(b, t, j):
    """bench/bench_tokenizer.cpp's tokenizer_flops (matrix products, 2 FLOP per multiply-add):
    (training step, encode+decode) at the module's configuration."""
    d, f, h, k = D, FF_MULT * D, HEADS, PARTS
    dh, ts = d / h, t / DOWNSAMPLE
    r = b * ts * j

    def linear(rows, i, o):
        return 2 * rows * i * o

    def self_attention(n, length):
        return linear(n * length, d, 3 * d) + linear(n * length, d, d) + 2 * 2 * n * h * length * length * dh

    block = self_attention(b * ts, j) + self_attention(b * j, ts) + linear(r, d, f) + linear(r, f, d)
    n, convs, length = b * j, 0.0, t
    while length > ts:
        convs += 2 * (n * length / 2) * (d * 4) * d
        length /= 2
    length = ts
    while length < t:
        convs += 2 * (n * length) * d * (d * 4)
        length *= 2
    forward = (linear(b * t * j, 13, d) + 2 * linear(b * j, 52, d) + convs + (ENC_BLOCKS + DEC_BLOCKS) * block
               + linear(b * ts * k, d, d) + linear(r, d, 2 * d) + 2 * 2 * b * ts * h * k * j * dh + linear(b * ts * k, d, d)
               + linear(b * ts * k, d, d)
               + linear(r, d, d) + linear(b * ts * k, d, 2 * d) + 2 * 2 * b * ts * h * j * k * dh + linear(r, d, d)
               + linear(r, d, f) + linear(r, f, d) + linear(b * t * j, d, 13))
    rvq = RVQ_LAYERS * 2 * (b * ts * k) * CODES * d
    return 3 * forward + rvq, forward + rvq


def time_embedding(steps, d):
    e = torch.zeros(steps, d)
    t = torch.arange(steps, dtype=torch.float64)[:, None]
    f = torch.pow(10000.0, -2.0 * torch.arange(d // 2, dtype=torch.float64) / d)[None]
    e[:, 0::2] = torch.sin(t * f).float()
    e[:, 1::2] = torch.cos(t * f).float()
    return e


class SkeletonEncoding(nn.Module):
    def __init__(self):
        super().__init__()
        self.anchor = nn.Linear(ANCHOR_WIDTH, D)
        self.names = nn.EmbeddingBag(NAME_BUCKETS, D, mode="mean")
        nn.init.normal_(self.names.weight, 0.0, 0.1)

    def forward(self, sk, dropped=None):
        names = self.names(sk["name_idx"], sk["name_off"])  # (B J, d)
        if dropped is not None:  # a dropped skeleton's names are all "unknown": row 0 alone
            rows = dropped.repeat_interleave(sk["J"])[:, None]
            names = torch.where(rows, self.names.weight[0].expand_as(names), names)
        return (self.anchor(sk["anchor"]) + names).view(-1, sk["J"], D)


class GraphBias(nn.Module):
    def __init__(self):
        super().__init__()
        self.table = nn.Parameter(torch.zeros(6 * EDGE_TYPES, HEADS))

    def forward(self, sk, steps):
        b, j = sk["B"], sk["J"]
        grid = self.table[sk["pair_index"]].view(b, j, j, HEADS).permute(0, 3, 1, 2)  # (B, H, J, J)
        # nn.MultiheadAttention's float attn_mask: (batch * H, J, J), batch = b T' + t.
        return grid.unsqueeze(1).expand(b, steps, HEADS, j, j).reshape(b * steps * HEADS, j, j)


class GraphBlock(nn.Module):
    def __init__(self):
        super().__init__()
        self.ln_spatial = nn.LayerNorm(D)
        self.spatial = nn.MultiheadAttention(D, HEADS, batch_first=True)
        self.ln_temporal = nn.LayerNorm(D)
        self.temporal = nn.MultiheadAttention(D, HEADS, batch_first=True)
        self.ln_ff = nn.LayerNorm(D)
        self.ff1 = nn.Linear(D, FF_MULT * D)
        self.ff2 = nn.Linear(FF_MULT * D, D)

    def forward(self, x, bias, kpm):  # x (B, T', J, d), bias (B T' H, J, J), kpm (B T', J)
        b, t, j, d = x.shape
        s = x.reshape(b * t, j, d)
        y = self.ln_spatial(s)
        s = s + self.spatial(y, y, y, attn_mask=bias, key_padding_mask=kpm, need_weights=False)[0]
        u = s.view(b, t, j, d).permute(0, 2, 1, 3).reshape(b * j, t, d)
        y = self.ln_temporal(u)
        u = u + self.temporal(y, y, y, need_weights=False)[0]
        u = u + self.ff2(F.gelu(self.ff1(self.ln_ff(u))))
        return u.view(b, j, t, d).permute(0, 2, 1, 3).contiguous()


class ResidualVQ(nn.Module):
    def __init__(self):
        super().__init__()
        cb = torch.randn(RVQ_LAYERS, CODES, D) / math.sqrt(D)
        self.register_buffer("codebook", cb)
        self.register_buffer("ema_sum", cb.clone())
        self.register_buffer("ema_count", torch.ones(RVQ_LAYERS, CODES))
        self.register_buffer("initialized", torch.zeros(1))

    @torch.no_grad()
    def _init_from(self, x):
        for q in range(RVQ_LAYERS):
            pick = torch.randint(x.shape[0], (CODES,))
            scale = 1.0 if q == 0 else 0.5 ** q * 0.1
            self.codebook[q] = x[pick] * scale
            self.ema_sum[q] = self.codebook[q]
            self.ema_count[q] = 1.0
        self.initialized.fill_(1.0)

    @torch.no_grad()
    def _nearest(self, q, r):  # argmin_c |code_c|^2 - 2 r . code_c, one matmul
        cb = self.codebook[q]
        return ((cb * cb).sum(1)[None] - 2.0 * (r @ cb.t())).argmin(1)

    @torch.no_grad()
    def _ema_update(self, q, r, idx):
        count = torch.bincount(idx, minlength=CODES).to(r.dtype)
        sums = torch.zeros(CODES, D).index_add_(0, idx, r)
        n = self.ema_count[q].mul_(EMA_DECAY).add_(count, alpha=1 - EMA_DECAY)
        self.ema_sum[q].mul_(EMA_DECAY).add_(sums, alpha=1 - EMA_DECAY)
        self.codebook[q] = self.ema_sum[q] / n[:, None]
        dead = (n < DEAD_THRESHOLD).nonzero().squeeze(1)
        if dead.numel():
            pick = r[torch.randint(r.shape[0], (dead.numel(),))]
            self.codebook[q, dead] = pick
            self.ema_sum[q, dead] = pick
            self.ema_count[q, dead] = 1.0
        return dead.numel()

    def forward(self, x, training):  # x (M, d) -> values, codes (M, Q), commitment
        x = x.float()  # under autocast the projection hands bfloat16: the quantizer runs in fp32
        active = RVQ_LAYERS
        if training and RVQ_LAYERS > 1 and torch.rand(()).item() < QUANT_DROPOUT:
            active = 1 + int(torch.randint(RVQ_LAYERS, ()).item())
        xd = x.detach()
        if training and self.initialized.item() == 0:
            self._init_from(xd)
        codes = torch.full((x.shape[0], RVQ_LAYERS), -1, dtype=torch.long)
        total = torch.zeros_like(xd)
        residual = xd
        commit = x.new_zeros(())
        for q in range(active):
            idx = self._nearest(q, residual)
            codes[:, q] = idx
            code = self.codebook[q][idx]  # a copy, before this layer's EMA update
            commit = commit + ((x - total) - code).pow(2).mean()
            if training:
                self._ema_update(q, residual, idx)
            total = total + code
            residual = xd - total
        values = x + (total - xd)  # straight-through: forward the codes, backward identity
        return values, codes, commit / active

    @torch.no_grad()
    def lookup(self, codes):
        out = torch.zeros(codes.shape[0], D)
        for q in range(RVQ_LAYERS):
            out += self.codebook[q][codes[:, q]]
        return out


class PartTokenizer(nn.Module):
    def __init__(self):
        super().__init__()
        self.enc_skeleton = SkeletonEncoding()
        self.dec_skeleton = SkeletonEncoding()
        self.input = nn.Linear(FEAT, D)
        convs = {4: 2, 2: 1, 1: 0}[DOWNSAMPLE]
        self.down = nn.ModuleList([nn.Conv1d(D, D, 4, 2, 1) for _ in range(convs)])
        self.up = nn.ModuleList([nn.ConvTranspose1d(D, D, 4, 2, 1) for _ in range(convs)])
        self.enc_blocks = nn.ModuleList([GraphBlock() for _ in range(ENC_BLOCKS)])
        self.enc_bias = nn.ModuleList([GraphBias() for _ in range(ENC_BLOCKS)])
        self.dec_blocks = nn.ModuleList([GraphBlock() for _ in range(DEC_BLOCKS)])
        self.dec_bias = nn.ModuleList([GraphBias() for _ in range(DEC_BLOCKS)])
        self.queries = nn.Parameter(torch.randn(PARTS, D) * 0.5)
        self.pool_ln = nn.LayerNorm(D)
        self.pool = nn.MultiheadAttention(D, HEADS, batch_first=True)
        self.prequant_ln = nn.LayerNorm(D)
        self.prequant = nn.Linear(D, D)
        self.rvq = ResidualVQ()
        self.part_embed = nn.Parameter(torch.randn(PARTS, D) * 0.5)
        self.unpool_ln_q = nn.LayerNorm(D)
        self.unpool_ln_m = nn.LayerNorm(D)
        self.unpool = nn.MultiheadAttention(D, HEADS, batch_first=True)
        self.unpool_ff_ln = nn.LayerNorm(D)
        self.unpool_ff1 = nn.Linear(D, FF_MULT * D)
        self.unpool_ff2 = nn.Linear(FF_MULT * D, D)
        self.out_ln = nn.LayerNorm(D)
        self.head = nn.Linear(D, FEAT)

    @staticmethod
    def _per_joint(convs, h):  # (B, T, J, d) -> convs over time per joint -> (B, T2, J, d)
        b, t, j, d = h.shape
        u = h.permute(0, 2, 3, 1).reshape(b * j, d, t)  # Conv1d is channels-first
        for i, c in enumerate(convs):
            u = c(u)
            if i + 1 < len(convs):
                u = F.gelu(u)
        t2 = u.shape[2]
        return u.view(b, j, d, t2).permute(0, 3, 1, 2).contiguous()

    def encode(self, x, sk, training):
        b, t, j, _ = x.shape
        dropped = torch.rand(b) < NAME_DROPOUT if training else None
        cond = self.enc_skeleton(sk, dropped)  # (B, J, d)
        h = self.input(x) + cond[:, None]
        h = self._per_joint(self.down, h)  # (B, T', J, d)
        steps = h.shape[1]
        h = h + time_embedding(steps, D)[None, :, None]
        kpm = sk["mask"].repeat_interleave(steps, 0)  # (B T', J)
        for blk, bias in zip(self.enc_blocks, self.enc_bias):
            h = blk(h, bias(sk, steps), kpm)
        joints = h.view(b * steps, j, D)
        q = self.queries.expand(b * steps, PARTS, D)
        m = self.pool_ln(joints)
        pooled, probs = self.pool(q, m, m, key_padding_mask=kpm, need_weights=True,
                                  average_attn_weights=True)  # probs (B T', K, J), mean over heads
        tokens = self.prequant(self.prequant_ln(q + pooled))  # (B T', K, d)
        return tokens, probs, steps

    def decode(self, values, sk, steps):
        b, j = sk["B"], sk["J"]
        cond = self.dec_skeleton(sk)
        q3 = (cond[:, None] + time_embedding(steps, D)[None, :, None]).reshape(b * steps, j, D)
        memory = self.unpool_ln_m(values + self.part_embed)
        y = self.unpool_ln_q(q3)
        h3 = q3 + self.unpool(y, memory, memory, need_weights=False)[0]
        h3 = h3 + self.unpool_ff2(F.gelu(self.unpool_ff1(self.unpool_ff_ln(h3))))
        h = h3.view(b, steps, j, D)
        kpm = sk["mask"].repeat_interleave(steps, 0)
        for blk, bias in zip(self.dec_blocks, self.dec_bias):
            h = blk(h, bias(sk, steps), kpm)
        h = self._per_joint(self.up, h)  # (B, T, J, d)
        return self.head(self.out_ln(h))

    def losses(self, x, sk, stats, training=True):
        b, t, j, _ = x.shape
        tokens, probs, steps = self.encode(x, sk, training)
        values, _, commit = self.rvq(tokens.reshape(-1, D), training)
        pred = self.decode(values.view_as(tokens), sk, steps)
        real, body, real_count = sk["real"], sk["body"], sk["real_count"]
        rec = F.smooth_l1_loss(pred * real, x * real) * (b * j / max(real_count, 1))
        total = rec
        if POSITION_WEIGHT > 0:
            sd, mu = stats
            pp = (pred[..., 0:3] * sd + mu) * body
            tp = (x[..., 0:3] * sd + mu) * body
            body_fill = b * j / max(real_count - b, 1)
            pos = F.smooth_l1_loss(pp, tp, beta=0.02) * body_fill
            vel = F.smooth_l1_loss(pp[:, 1:] - pp[:, :-1], tp[:, 1:] - tp[:, :-1], beta=0.02) * (body_fill * 4)
            total = total + (pos + vel) * POSITION_WEIGHT
        total = total + commit * COMMITMENT
        if ATT_SUPERVISION > 0 and PARTS > 1:
            p = probs.view(b, steps, PARTS, j)
            ce = (torch.log(p + 1e-6) * sk["att_target"]).sum()
            total = total + ce * (-1.0 / (max(sk["att_targets"], 1) * steps)) * ATT_SUPERVISION
        return total

    @torch.no_grad()
    def encode_codes(self, x, sk):
        tokens, _, steps = self.encode(x, sk, False)
        _, codes, _ = self.rvq(tokens.reshape(-1, D), False)
        return codes.view(x.shape[0], steps, PARTS, RVQ_LAYERS)

    @torch.no_grad()
    def decode_codes(self, codes, sk):
        b, steps = codes.shape[0], codes.shape[1]
        values = self.rvq.lookup(codes.reshape(-1, RVQ_LAYERS)).view(b * steps, PARTS, D)
        return self.decode(values, sk, steps)


def synthetic_batch(joint_counts, seed=7):
    """Features (B, T, J, 13) and the skeleton inputs of len(joint_counts) random trees padded to
    J joints, laid out as the C++ batch (padded joints: zero features, mask 1, no graph)."""
    g = torch.Generator().manual_seed(seed)
    b = len(joint_counts)
    x = torch.zeros(b, T, J, FEAT)
    mask = torch.ones(b, J, dtype=torch.bool)
    hops = torch.zeros(b, J, J, dtype=torch.long)
    edges = torch.zeros(b, J, J, dtype=torch.long)
    labels = torch.zeros(b, J, PART_SLOTS)
    anchor = torch.zeros(b * J, ANCHOR_WIDTH)
    name_idx, name_off = [], []
    for i, n in enumerate(joint_counts):
        x[i, :, :n] = torch.randn(T, n, FEAT, generator=g)
        mask[i, :n] = False
        parent = [-1] + [int(torch.randint(k, (1,), generator=g)) for k in range(1, n)]
        adj = [[] for _ in range(n)]
        for k in range(1, n):
            adj[k].append(parent[k])
            adj[parent[k]].append(k)
        for s in range(n):  # BFS hop distance, clipped at 5
            dist = {s: 0}
            frontier = [s]
            while frontier:
                nxt = []
                for u in frontier:
                    for v in adj[u]:
                        if v not in dist:
                            dist[v] = dist[u] + 1
                            nxt.append(v)
                frontier = nxt
            for v, dv in dist.items():
                hops[i, s, v] = min(dv, 5)
        edges[i, :n, :n] = torch.randint(EDGE_TYPES, (n, n), generator=g)
        slots = torch.randint(PART_SLOTS, (n,), generator=g)
        labels[i, torch.arange(n), slots] = 1.0
        rest = torch.rand(n, 4, generator=g)  # x, y, z, depth / 8
        feats = [rest]
        for k in range(ANCHOR_FREQ):
            f = math.pi * 2 ** k
            feats += [torch.sin(f * rest), torch.cos(f * rest)]
        anchor[i * J:i * J + n] = torch.cat(feats, 1)
    for i, n in enumerate(joint_counts):
        for jj in range(J):
            name_off.append(len(name_idx))
            if jj < n:  # side + word pieces + character trigrams, ~5-20 rows
                k = int(torch.randint(5, 21, (1,), generator=g))
                name_idx += torch.randint(3, NAME_BUCKETS, (k,), generator=g).tolist()
            else:
                name_idx.append(0)
    real = (~mask).float().view(b, 1, J, 1)
    body = real.clone()
    body[:, :, 0] = 0.0
    real_count = int((~mask).sum())
    # Attention-supervision targets: slot k's labels normalized over the joints (rigs lacking
    # slot k: none).
    tot = labels.sum(1, keepdim=True)  # (B, 1, K)
    present = tot > 1e-6
    att_target = torch.where(present, labels / tot.clamp_min(1e-6), torch.zeros(())).permute(0, 2, 1)[:, None]
    sk = {
        "B": b, "J": J, "mask": mask, "anchor": anchor,
        "name_idx": torch.tensor(name_idx, dtype=torch.long), "name_off": torch.tensor(name_off, dtype=torch.long),
        "pair_index": (hops * EDGE_TYPES + edges).reshape(-1),
        "real": real, "body": body, "real_count": real_count,
        "att_target": att_target.contiguous(), "att_targets": int(present.sum()),
    }
    stats = (torch.rand(3, generator=g) + 0.5, torch.randn(3, generator=g) * 0.1)
    return x, sk, stats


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
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--config", choices=sorted(CONFIGS), default="reference",
                    help="reference (DESIGN.md's) or small (the main job's, at its median padded joint count)")
    ap.add_argument("--joint-counts", type=int, nargs="+", default=None,
                    help="real joints of each of the B windows (default: the configuration's C++ batch)")
    ap.add_argument("--precision", nargs="+", choices=["fp32", "bf16"], default=["fp32"],
                    help="fp32, and/or bf16: the forward under torch.autocast('cpu', dtype=torch.bfloat16) "
                         "(torch's own mixed precision: its autocast ops in bfloat16, fp32 weights)")
    args = ap.parse_args()
    global B, T, J, D, ENC_BLOCKS, DEC_BLOCKS, LR
    c = CONFIGS[args.config]
    B, T, J, D, ENC_BLOCKS, DEC_BLOCKS, LR = c["B"], c["T"], c["J"], c["D"], c["ENC_BLOCKS"], c["DEC_BLOCKS"], c["LR"]
    if args.joint_counts is None:
        args.joint_counts = c["joints"]
    if len(args.joint_counts) != B or max(args.joint_counts) > J:
        sys.exit(f"--joint-counts: {B} values <= {J}")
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
    model = PartTokenizer()
    params = list(model.parameters())
    n_params = sum(p.numel() for p in params)
    opt = torch.optim.Adam(params, lr=LR)
    x, sk, stats = synthetic_batch(args.joint_counts)
    print(f"{n_params} parameters; batch {tuple(x.shape)}, {sk['real_count']} real joints", file=sys.stderr)

    precision = {"bf16": False}

    def autocast():
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision["bf16"])

    def train_step():
        opt.zero_grad(set_to_none=False)
        with autocast():
            loss = model.losses(x, sk, stats, True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, GRAD_CLIP)
        opt.step()
        return loss.item()

    def encode_decode():
        with autocast():
            codes = model.encode_codes(x, sk)
            return model.decode_codes(codes, sk)

    # FLOP counts of bench/bench_tokenizer.cpp's tokenizer_flops at this configuration.
    train_flops, inference_flops = tokenizer_flops(B, T, J)
    flops = {"train_step": train_flops, "encode_decode": inference_flops}
    rows = []
    for prec in args.precision:
        precision["bf16"] = prec == "bf16"
        for t in args.threads:
            torch.set_num_threads(t)
            for name, fn in (("train_step", train_step), ("encode_decode", encode_decode)):
                med, best = median_time(fn, args.warmup, args.iters)
                bench_name = f"tokenizer/{name}" if args.config == "reference" else f"tokenizer_{args.config}/{name}"
                rows.append({"benchmark": bench_name, "precision": prec, "torch_threads": t, "seconds": med,
                             "min_seconds": best, "gflop_per_s": flops[name] / med * 1e-9})
                print(f"{bench_name:30s} {prec} threads {t}  {med:8.3f} s  (min {best:.3f})", flush=True)
    print("\n| benchmark | precision | torch threads | s / iteration (median) | min | GFLOP/s |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['benchmark']} | {r['precision']} | {r['torch_threads']} | {r['seconds']:.3f} | {r['min_seconds']:.3f} | "
              f"{r['gflop_per_s']:.1f} |")
    print(json.dumps({"torch": torch.__version__, "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
                      "gemm_gflops_1t": round(gflops, 1), "params": n_params, "results": rows}))


if __name__ == "__main__":
    main()
