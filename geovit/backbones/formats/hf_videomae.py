"""HF transformers ``VideoMAEModel`` checkpoints (``videomae.``-prefixed inside wrappers).

Keys (transformers ``modeling_videomae.py``), after ``videomae.`` / ``encoder.`` stripping:
``embeddings.patch_embeddings.projection`` (Conv3d), ``layer.N.layernorm_before`` /
``layernorm_after``, ``layer.N.attention.attention.{query,key,value}.weight`` with the biases
either as ``q_bias`` / ``v_bias`` (transformers v4, and every published checkpoint) or as
``query.bias`` / ``value.bias`` (and possibly ``key.bias``; transformers v5's plain linear
layers), ``attention.output.dense``, ``intermediate.dense``,
``output.dense``; final ``layernorm`` (absent with mean pooling; ``fc_norm`` in
``VideoMAEForVideoClassification``). The position sinusoid is not stored.

Keys are renamed to VideoMAE's and converted by the VideoMAE path; the report keeps the HF
names. Conversion is done here rather than trusting a hub class: transformers v5 is
reported to load ``q_bias`` / ``v_bias`` as zeros (REFERENCE.md section 6). HF's
``layer_norm_eps`` default (1e-12) differs from the encoder's 1e-6; the effect is negligible.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import torch
from torch import Tensor

from geovit.backbones.formats.common import Converted, TrackedDict, block_indices
from geovit.backbones.formats.videomae import convert_joint
from geovit.backbones.report import CheckpointError

__all__ = ["convert_hf_videomae"]

# HF sub-key of layer N -> VideoMAE sub-key of blocks.N (q/k/v weights are fused separately).
_LAYER_RENAMES = {
    "layernorm_before": "norm1",
    "layernorm_after": "norm2",
    "attention.output.dense": "attn.proj",
    "intermediate.dense": "mlp.fc1",
    "output.dense": "mlp.fc2",
}
_TOP_RENAMES = {
    "embeddings.patch_embeddings.projection.weight": "patch_embed.proj.weight",
    "embeddings.patch_embeddings.projection.bias": "patch_embed.proj.bias",
    "embeddings.position_embeddings": "pos_embed",
    "layernorm.weight": "norm.weight",
    "layernorm.bias": "norm.bias",
}


def convert_hf_videomae(
    state_dict: Mapping[str, Tensor], *, frames: int | None = None, img_size: int = 224
) -> Converted:
    """HF VideoMAE (default 16 frames, tubelet 2, 224 px pretraining)."""
    renamed, aliases = _rename(state_dict)
    return convert_joint(
        TrackedDict(renamed, aliases), variant="hf_videomae", frames=frames, img_size=img_size
    )


def _rename(state_dict: Mapping[str, Tensor]) -> tuple[dict[str, Tensor], dict[str, list[str]]]:
    """HF names -> VideoMAE names, plus the HF key(s) behind every renamed key."""
    out: dict[str, Tensor] = {}
    aliases: dict[str, list[str]] = {}
    consumed: set[str] = set()

    def put(new: str, value: Tensor, *old: str) -> None:
        out[new], aliases[new] = value, list(old)
        consumed.update(old)

    for old, new in _TOP_RENAMES.items():
        if old in state_dict:
            put(new, state_dict[old], old)
    for i in block_indices(state_dict, "layer."):
        hf, vm = f"layer.{i}.", f"blocks.{i}."
        for old_sub, new_sub in _LAYER_RENAMES.items():
            for p in ("weight", "bias"):
                old = f"{hf}{old_sub}.{p}"
                if old not in state_dict:
                    raise CheckpointError(f"checkpoint lacks {old!r}, which the encoder needs")
                put(f"{vm}{new_sub}.{p}", state_dict[old], old)
        att = f"{hf}attention.attention."
        qkv_names = [f"{att}{n}.weight" for n in ("query", "key", "value")]
        for name in qkv_names:
            if name not in state_dict:
                raise CheckpointError(f"checkpoint lacks {name!r}, which the encoder needs")
        qkv = torch.cat([state_dict[n] for n in qkv_names], dim=0)  # (3C, C)
        put(f"{vm}attn.qkv.weight", qkv, *qkv_names)
        _rename_biases(state_dict, att, vm, put)
    for key, value in state_dict.items():
        if key not in consumed:
            if key in out:
                raise CheckpointError(f"HF key {key!r} collides with a renamed key")
            out[key] = value
    return out, aliases


# transformers v4 name -> v5 name of the same bias, and the VideoMAE name both become
_BIAS_NAMES = (("q_bias", "query.bias", "q_bias"), (None, "key.bias", "k_bias"),
               ("v_bias", "value.bias", "v_bias"))  # fmt: skip


def _rename_biases(
    state_dict: Mapping[str, Tensor], att: str, vm: str, put: Callable[..., None]
) -> None:
    """Attention biases under either naming; a file holding both namings is refused."""
    old = [
        f"{att}{v4}" for v4, _, _ in _BIAS_NAMES if v4 is not None and f"{att}{v4}" in state_dict
    ]
    new = [f"{att}{v5}" for _, v5, _ in _BIAS_NAMES if f"{att}{v5}" in state_dict]
    if old and new:
        raise CheckpointError(
            f"checkpoint holds both bias namings for {att!r}: {old} (transformers v4) and "
            f"{new} (v5); keep one"
        )
    for v4, v5, ours in _BIAS_NAMES:
        for name in (v4, v5):
            if name is not None and f"{att}{name}" in state_dict:
                put(f"{vm}attn.{ours}", state_dict[f"{att}{name}"], f"{att}{name}")
