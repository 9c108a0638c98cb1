#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
"""Write tests/nn/fixtures/*.safetensors: PyTorch references for samor's nn modules and Adam.

Each file is one case and holds, in samor's layouts (float32 unless noted):

    param.<name>       every parameter, named as samor's for_each_parameter names it
    input.<name>       every differentiable input (x, memory, the per-head attention bias)
    mask.<name>        non-differentiable inputs (key padding masks, U8: 1 = padded)
    R                  fixed random weights of the loss  loss = (output * R).sum()
    output             the module's output
    grad.param.<name>  d loss / d parameter
    grad.input.<name>  d loss / d input
    f64.output, f64.grad.*   the same computed in float64 from the same (float32) values, so
                       that samor in double can be checked to ~1e-10 and the float32
                       differences be told apart from float rounding

The Adam cases instead hold param.p (the start), grad.step1 / grad.step2 (the gradient given
at each step) and after.step1 / after.step2 (the parameter after one and two steps).

samor's conv layers are channels-last (N, L, C) where PyTorch's are (N, C, L): the script
permutes, so every stored input/output/gradient is in samor's layout; weights are stored in
PyTorch's layout, which samor shares. The __metadata__ holds the case's hyper-parameters.

There is no safetensors Python package on Debian, so the file layout is written by hand as in
tools/make_safetensors_fixture.py. Deterministic: fixed seeds, float32, one thread.

    /usr/bin/python3 tools/make_nn_fixtures.py    # needs python3-torch (1.13 here)
"""

import copy
import json
import pathlib
import struct
import sys

import torch
import torch.nn as nn

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "nn" / "fixtures"

DTYPES = {torch.float32: "F32", torch.float64: "F64", torch.uint8: "U8"}


def write_safetensors(path, tensors, metadata):
    """tensors: name -> tensor (in this order); metadata: str -> str."""
    header = {"__metadata__": {k: str(v) for k, v in metadata.items()}}
    data = bytearray()
    for name, t in tensors.items():
        t = t.detach().contiguous()
        b = t.reshape(-1).view(torch.uint8).numpy().tobytes()
        header[name] = {"dtype": DTYPES[t.dtype], "shape": list(t.shape), "data_offsets": [len(data), len(data) + len(b)]}
        data += b
    text = json.dumps(header, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 8)
    path.write_bytes(struct.pack("<Q", len(text)) + text + bytes(data))
    return 8 + len(text) + len(data)


def randomize(module, scale=0.5):
    """Non-trivial values for every parameter (LayerNorm weight around 1, biases nonzero)."""
    with torch.no_grad():
        for name, p in module.named_parameters():
            if name.endswith("weight") and p.dim() == 1:  # LayerNorm gamma
                p.copy_(1.0 + scale * torch.randn_like(p))
            else:
                p.copy_(scale * torch.randn_like(p))


class Case:
    """Collects the tensors of one fixture."""

    def __init__(self, name, module, **meta):
        self.name = name
        self.module = module
        self.meta = meta
        self.inputs = {}  # samor-layout leaves that require grad
        self.masks = {}

    def input(self, name, t):
        t = t.detach().clone().requires_grad_(True)
        self.inputs[name] = t

    def mask(self, name, t):
        self.masks[name] = t
        return t

    def finish(self, forward):
        """forward(module, inputs) -> output in samor's layout. Runs it in float32, and again in
        float64 on the same (float32) values, backpropagates (output * R).sum() in both, writes."""
        output = forward(self.module, self.inputs)
        R = torch.randn(output.shape)
        (output * R).sum().backward()
        module64 = copy.deepcopy(self.module).double()
        module64.zero_grad()
        inputs64 = {n: t.detach().double().requires_grad_(True) for n, t in self.inputs.items()}
        output64 = forward(module64, inputs64)
        (output64 * R.double()).sum().backward()

        tensors = {}
        params = dict(self.module.named_parameters())
        params64 = dict(module64.named_parameters())
        for n, p in params.items():
            tensors["param." + n] = p
        for n, t in self.inputs.items():
            tensors["input." + n] = t
        for n, m in self.masks.items():
            tensors["mask." + n] = m.to(torch.uint8)
        tensors["R"] = R
        for prefix, out, ps, ins in (("", output, params, self.inputs), ("f64.", output64, params64, inputs64)):
            tensors[prefix + "output"] = out
            for n, p in ps.items():
                tensors[prefix + "grad.param." + n] = p.grad
            for n, t in ins.items():
                tensors[prefix + "grad.input." + n] = t.grad
        for n, t in tensors.items():
            if "grad." in n or n.endswith("output"):
                # A vanishing reference would make its comparison vacuous.
                assert t.abs().max() > 1e-3, (self.name, n)
                assert torch.isfinite(t).all(), (self.name, n)
        return write(self.name, tensors, self.meta)


def write(name, tensors, meta):
    size = write_safetensors(OUT / (name + ".safetensors"), tensors, meta)
    print(f"  {name}.safetensors: {size} bytes")
    return size


# ---------------------------------------------------------------------------------------------


def case_linear():
    torch.manual_seed(101)
    m = nn.Linear(7, 5)
    randomize(m)
    c = Case("linear", m, in_features=7, out_features=5)
    c.input("x", torch.randn(3, 4, 7))
    return c.finish(lambda m, t: m(t["x"]))


def case_layer_norm():
    torch.manual_seed(102)
    m = nn.LayerNorm(6)
    randomize(m)
    c = Case("layer_norm", m, d=6, eps=m.eps)
    # Rows with different means and spreads (one nearly constant but well above eps).
    x = torch.randn(4, 6) * torch.tensor([[1.0], [3.0], [0.1], [1.0]]) + torch.tensor([[0.0], [2.0], [-1.0], [5.0]])
    c.input("x", x)
    return c.finish(lambda m, t: m(t["x"]))


def padding_mask(B, L, padded):
    """(B, L) bool, True = padded; padded: list of key indices per batch row."""
    m = torch.zeros(B, L, dtype=torch.bool)
    for b, keys in enumerate(padded):
        m[b, keys] = True
    assert m.any(1).all() and not m.all(1).any()
    return m


def per_head_bias(bias, B):
    """(H, Lq, Lk) -> (B * H, Lq, Lk): torch's attn_mask layout, index b * H + h."""
    H, Lq, Lk = bias.shape
    return bias.unsqueeze(0).expand(B, H, Lq, Lk).reshape(B * H, Lq, Lk)


def case_mha_self():
    torch.manual_seed(103)
    B, L, d, H = 2, 4, 8, 2
    m = nn.MultiheadAttention(d, H, batch_first=True)
    randomize(m)
    c = Case("mha_self", m, d_model=d, heads=H)
    c.input("x", torch.randn(B, L, d))
    c.input("bias", torch.randn(H, L, L))
    kpm = c.mask("key_padding_mask", padding_mask(B, L, [[3], [0, 2]]))

    def forward(m, t):
        x = t["x"]
        return m(x, x, x, attn_mask=per_head_bias(t["bias"], B), key_padding_mask=kpm, need_weights=False)[0]

    return c.finish(forward)


def case_mha_cross():
    torch.manual_seed(104)
    B, Lq, Lk, d, H = 2, 3, 5, 8, 2
    m = nn.MultiheadAttention(d, H, batch_first=True)
    randomize(m)
    c = Case("mha_cross", m, d_model=d, heads=H)
    c.input("query", torch.randn(B, Lq, d))
    c.input("memory", torch.randn(B, Lk, d))
    c.input("bias", torch.randn(H, Lq, Lk))
    kpm = c.mask("key_padding_mask", padding_mask(B, Lk, [[1, 4], [2]]))

    def forward(m, t):
        mem = t["memory"]
        return m(t["query"], mem, mem, attn_mask=per_head_bias(t["bias"], B), key_padding_mask=kpm,
                 need_weights=False)[0]

    return c.finish(forward)


class Block(nn.Module):
    """Pre-LayerNorm block, parameters named as samor's TransformerBlock."""

    def __init__(self, d, heads, ff_mult):
        super().__init__()
        self.ln1 = nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.ln2 = nn.LayerNorm(d)
        self.ff1 = nn.Linear(d, ff_mult * d)
        self.ff2 = nn.Linear(ff_mult * d, d)
        self.gelu = nn.GELU()  # exact (erf) form

    def forward(self, x, attn_mask, key_padding_mask):
        a = self.ln1(x)
        h = x + self.attn(a, a, a, attn_mask=attn_mask, key_padding_mask=key_padding_mask, need_weights=False)[0]
        return h + self.ff2(self.gelu(self.ff1(self.ln2(h))))


def case_transformer_block():
    torch.manual_seed(105)
    B, L, d, H = 2, 5, 8, 2
    m = Block(d, H, 4)
    randomize(m)
    c = Case("transformer_block", m, d_model=d, heads=H, ff_mult=4)
    c.input("x", torch.randn(B, L, d))
    c.input("bias", torch.randn(H, L, L))
    kpm = c.mask("key_padding_mask", padding_mask(B, L, [[4], [1, 3]]))
    return c.finish(lambda m, t: m(t["x"], per_head_bias(t["bias"], B), kpm))


def case_conv1d():
    torch.manual_seed(106)
    N, L, Cin, Cout, K, stride, pad = 2, 9, 3, 4, 4, 2, 1
    m = nn.Conv1d(Cin, Cout, K, stride=stride, padding=pad)
    randomize(m)
    c = Case("conv1d", m, cin=Cin, cout=Cout, kernel=K, stride=stride, padding=pad)
    c.input("x", torch.randn(N, L, Cin))  # samor layout (N, L, Cin)

    def forward(m, t):
        y = m(t["x"].permute(0, 2, 1)).permute(0, 2, 1)  # torch's (N, C, L) in between
        assert y.shape == (N, (L + 2 * pad - K) // stride + 1, Cout)
        return y

    return c.finish(forward)


def case_conv_transpose1d():
    torch.manual_seed(107)
    N, L, Cin, Cout, K, stride, pad = 2, 5, 4, 3, 4, 2, 1
    m = nn.ConvTranspose1d(Cin, Cout, K, stride=stride, padding=pad)
    randomize(m)
    c = Case("conv_transpose1d", m, cin=Cin, cout=Cout, kernel=K, stride=stride, padding=pad)
    c.input("x", torch.randn(N, L, Cin))

    def forward(m, t):
        y = m(t["x"].permute(0, 2, 1)).permute(0, 2, 1)
        assert y.shape == (N, (L - 1) * stride - 2 * pad + K, Cout)
        return y

    return c.finish(forward)


def case_adam(name, cls, seed):
    torch.manual_seed(seed)
    lr, betas, eps, wd = 1e-2, (0.9, 0.999), 1e-8, 0.01
    p0 = torch.randn(3, 4)
    g1 = torch.randn(3, 4)
    g2 = torch.randn(3, 4) * 0.5
    g1[0, 0] = 0.0  # only the weight decay moves it at step one
    g2[1, 1] = -g1[1, 1]  # the first moment changes sign
    p = p0.clone().requires_grad_(True)
    opt = cls([p], lr=lr, betas=betas, eps=eps, weight_decay=wd, foreach=False)
    after = []
    for g in (g1, g2):
        p.grad = g.clone()
        opt.step()
        after.append(p.detach().clone())
    meta = {"lr": lr, "beta1": betas[0], "beta2": betas[1], "eps": eps, "weight_decay": wd,
            "decoupled_weight_decay": "true" if cls is torch.optim.AdamW else "false"}
    tensors = {"param.p": p0, "grad.step1": g1, "grad.step2": g2, "after.step1": after[0], "after.step2": after[1]}
    return write(name, tensors, meta)


def main():
    if sys.byteorder != "little":
        sys.exit("make_nn_fixtures.py: needs a little-endian host")
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float32)
    OUT.mkdir(parents=True, exist_ok=True)
    print(f"torch {torch.__version__} -> {OUT}")
    total = 0
    total += case_linear()
    total += case_layer_norm()
    total += case_mha_self()
    total += case_mha_cross()
    total += case_transformer_block()
    total += case_conv1d()
    total += case_conv_transpose1d()
    total += case_adam("adam", torch.optim.Adam, 108)
    total += case_adam("adamw", torch.optim.AdamW, 109)
    print(f"total {total} bytes")


if __name__ == "__main__":
    main()
