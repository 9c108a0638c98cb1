#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
"""Write tests/io/fixtures/torch_small.safetensors and torch_small.json from PyTorch tensors.

There is no safetensors Python package on Debian, so the file layout is written here by hand
(struct + json), the way the reference writer lays it out: an 8-byte little-endian header
length, the JSON header ("__metadata__" first, then the tensors in data order, padded with
spaces to a multiple of 8), then the tensors' raw little-endian bytes back to back.
The .json next to it holds the expected dtype, shape and values of every tensor, so that the
C++ test (tests/io/test_safetensors.cpp) checks values without needing Python.

    /usr/bin/python3 tools/make_safetensors_fixture.py    # needs python3-torch
"""

import json
import pathlib
import struct
import sys

import torch

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "io" / "fixtures"

DTYPES = {
    torch.float32: "F32",
    torch.float64: "F64",
    torch.float16: "F16",
    torch.bfloat16: "BF16",
    torch.int64: "I64",
    torch.int32: "I32",
    torch.int16: "I16",
    torch.int8: "I8",
    torch.uint8: "U8",
    torch.bool: "BOOL",
}


def raw_bytes(t):
    """Row-major little-endian bytes of t (any dtype, also 0-dim and empty)."""
    return t.detach().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes()


def expected_values(t):
    """Values as JSON numbers; 16-bit floats as their raw bit patterns."""
    if t.dtype in (torch.float16, torch.bfloat16):
        return t.contiguous().reshape(-1).view(torch.int16).to(torch.int64).tolist()
    if t.dtype in (torch.float32, torch.float64):
        # float32 -> Python float (double) is exact, and repr round-trips the double.
        return [float(x) for x in t.reshape(-1).tolist()]
    return [int(x) for x in t.reshape(-1).tolist()]


def main():
    if sys.byteorder != "little":
        sys.exit("make_safetensors_fixture.py: needs a little-endian host")
    torch.manual_seed(0)
    tensors = {
        "weight": torch.randn(3, 4, dtype=torch.float32),
        "steps": torch.arange(6, dtype=torch.int64).reshape(2, 3) - 2,
        "double": torch.randn(2, 1, 2, dtype=torch.float64),
        "scalar": torch.tensor(0.25, dtype=torch.float32),
        "empty": torch.zeros(0, 5, dtype=torch.float32),
        "ids": torch.tensor([-7, 0, 2147483647], dtype=torch.int32),
        "bytes": torch.tensor([0, 1, 255], dtype=torch.uint8),
        "half": torch.tensor([1.0, -2.5], dtype=torch.bfloat16),
    }
    metadata = {"format": "pt"}

    header = {"__metadata__": metadata}
    data = bytearray()
    for name, t in tensors.items():
        b = raw_bytes(t)
        header[name] = {
            "dtype": DTYPES[t.dtype],
            "shape": list(t.shape),
            "data_offsets": [len(data), len(data) + len(b)],
        }
        data += b
    text = json.dumps(header, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 8)

    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "torch_small.safetensors").write_bytes(struct.pack("<Q", len(text)) + text + bytes(data))
    expected = {
        "metadata": metadata,
        "tensors": [
            {"name": name, "dtype": DTYPES[t.dtype], "shape": list(t.shape), "values": expected_values(t)}
            for name, t in tensors.items()
        ],
    }
    (OUT / "torch_small.json").write_text(json.dumps(expected, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {OUT / 'torch_small.safetensors'} ({8 + len(text) + len(data)} bytes) and torch_small.json")


if __name__ == "__main__":
    main()
