# SPDX-License-Identifier: MIT
"""samor: motion of articulated characters of any skeleton as K part tokens per time step.

    import samor
    tok = samor.Tokenizer.load()                      # the shipped model
    dog = samor.read_clip("dog.bvh")                  # skeleton, motion (frames, channels)
    tokens = tok.encode(dog)                          # tokens.codes: (S, K, Q) int64
    samor.write_bvh("dog_on_human.bvh", tok.decode(tokens, samor.read_rig("human.bvh")))

The classes and functions come from the compiled extension samor._samor (include/samor/api/ of the
C++ library); _samor.pyi describes them for editors and type checkers.
"""
import os as _os

# The model installed beside this package (tools/install_python.sh copies models/samor-small here)
# is the shipped one unless SAMOR_MODEL_DIR names another.
_here = _os.path.dirname(_os.path.abspath(__file__))
_installed_model = _os.path.join(_here, "models", "samor-small")
if not _os.environ.get("SAMOR_MODEL_DIR") and _os.path.isfile(_os.path.join(_installed_model, "tokenizer.safetensors")):
    _os.environ["SAMOR_MODEL_DIR"] = _installed_model

from ._samor import (  # noqa: E402,F401
    Clip,
    EditResult,
    Error,
    Generator,
    GeneratorTrainer,
    IoError,
    ParseError,
    Rig,
    ShapeError,
    Skeleton,
    Tokenizer,
    TokenizerTrainer,
    Tokens,
    __version__,
    bf16_matmul_supported,
    feature_dim,
    matmul_precision,
    num_threads,
    part_slots,
    read_clip,
    read_rig,
    render_strip,
    set_matmul_precision,
    set_num_threads,
    write_bvh,
    write_view,
    zoo,
    zoo_families,
)

__all__ = [
    "Clip", "EditResult", "Error", "Generator", "GeneratorTrainer", "IoError", "ParseError", "Rig", "ShapeError", "Skeleton",
    "Tokenizer", "TokenizerTrainer", "Tokens", "bf16_matmul_supported", "feature_dim", "matmul_precision", "num_threads",
    "part_slots", "read_clip", "read_rig", "render_strip", "set_matmul_precision", "set_num_threads", "write_bvh",
    "write_view", "zoo", "zoo_families",
]
