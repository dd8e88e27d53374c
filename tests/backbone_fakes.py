"""Synthetic checkpoints with the exact key names and wrappers of the six formats.

Each ``fake_<format>`` returns the object that the real project would ``torch.save``
(wrapper included); values are seeded random tensors so every key is distinguishable.
Shapes follow REFERENCE.md section 6 with a free size (tiny in tests, ViT-L in the slow one).
``finetuned=True`` builds the classification file the project's fine-tuning script saves
(no decoder, a ``head``; ``fc_norm`` for mean-pooling models), from each project's
``models_vit.py`` / ``modeling_finetune.py``.
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F
from torch import Tensor

from geovit.backbones.pos_embed import mvd_sincos_table, sinusoid_table


class Rand:
    """Seeded random tensors."""

    def __init__(self, seed: int = 0) -> None:
        self.gen = torch.Generator().manual_seed(seed)

    def __call__(self, *shape: int) -> Tensor:
        return torch.randn(*shape, generator=self.gen)


def _norm(sd: dict[str, Tensor], name: str, dim: int, r: Rand) -> None:
    sd[f"{name}.weight"] = 1 + 0.1 * r(dim)
    sd[f"{name}.bias"] = 0.1 * r(dim)


def _linear(
    sd: dict[str, Tensor], name: str, out_dim: int, in_dim: int, r: Rand, bias: bool = True
) -> None:
    sd[f"{name}.weight"] = r(out_dim, in_dim) / in_dim**0.5
    if bias:
        sd[f"{name}.bias"] = 0.1 * r(out_dim)


def _timm_blocks(
    sd: dict[str, Tensor], prefix: str, depth: int, dim: int, r: Rand, qkv: str
) -> None:
    """Pre-norm ViT blocks; ``qkv``: 'separate' (MAE_st), 'fused' (MAE), 'qv_bias' (VideoMAE)."""
    for i in range(depth):
        b = f"{prefix}{i}."
        _norm(sd, b + "norm1", dim, r)
        if qkv == "separate":
            for n in "qkv":
                _linear(sd, b + f"attn.{n}", dim, dim, r)
        elif qkv == "fused":
            _linear(sd, b + "attn.qkv", 3 * dim, dim, r)
        else:
            _linear(sd, b + "attn.qkv", 3 * dim, dim, r, bias=False)
            sd[b + "attn.q_bias"] = 0.1 * r(dim)
            sd[b + "attn.v_bias"] = 0.1 * r(dim)
        _linear(sd, b + "attn.proj", dim, dim, r)
        _norm(sd, b + "norm2", dim, r)
        _linear(sd, b + "mlp.fc1", 4 * dim, dim, r)
        _linear(sd, b + "mlp.fc2", dim, 4 * dim, r)


def _head(sd: dict[str, Tensor], dim: int, r: Rand, classes: int = 7) -> None:
    _linear(sd, "head", classes, dim, r)


def fake_mae_st(
    dim: int = 32,
    depth: int = 2,
    *,
    grid: int = 14,
    slots: int = 8,
    seed: int = 0,
    decoder_dim: int = 16,
    decoder_depth: int = 1,
    finetuned: bool = False,
) -> dict:
    """mae_st pretraining file as released (PySlowFast ``model_state`` wrapper).

    ``finetuned``: a ``models_vit.VisionTransformer`` file (``main_finetune.py`` defaults
    ``cls_embed`` and ``sep_pos_embed``): encoder keys, ``norm`` (applied after pooling
    upstream) and ``head``; saved under ``model``.
    """
    r = Rand(seed)
    sd: dict[str, Tensor] = {
        "patch_embed.proj.weight": r(dim, 3, 2, 16, 16) / 40,
        "patch_embed.proj.bias": 0.1 * r(dim),
        "cls_token": r(1, 1, dim),
        "pos_embed_spatial": 0.02 * r(1, grid * grid, dim),
        "pos_embed_temporal": 0.02 * r(1, slots, dim),
        "pos_embed_class": 0.02 * r(1, 1, dim),
    }
    _timm_blocks(sd, "blocks.", depth, dim, r, "separate")
    _norm(sd, "norm", dim, r)
    if finetuned:
        _head(sd, dim, r)
        return {"model": sd, "epoch": 50}
    _linear(sd, "decoder_embed", decoder_dim, dim, r)
    sd["mask_token"] = r(1, 1, decoder_dim)
    sd["decoder_pos_embed_spatial"] = r(1, grid * grid, decoder_dim)
    sd["decoder_pos_embed_temporal"] = r(1, slots, decoder_dim)
    sd["decoder_pos_embed_class"] = r(1, 1, decoder_dim)
    _timm_blocks(sd, "decoder_blocks.", decoder_depth, decoder_dim, r, "separate")
    _norm(sd, "decoder_norm", decoder_dim, r)
    _linear(sd, "decoder_pred", 2 * 16 * 16 * 3, decoder_dim, r)
    return {"model_state": sd, "epoch": 800, "cfg": "MODEL:\n  ARCH: vit\n"}


def _finetuned_videomae_style(
    dim: int, depth: int, tubelet: int, r: Rand, table: Tensor | None = None
) -> dict[str, Tensor]:
    """``modeling_finetune.VisionTransformer`` keys (VideoMAE, UMT, MVD): plain names, mean
    pooling (``fc_norm``, no ``norm``), ``head``; ``pos_embed`` only when it is a parameter."""
    sd: dict[str, Tensor] = {
        "patch_embed.proj.weight": r(dim, 3, tubelet, 16, 16) / 40,
        "patch_embed.proj.bias": 0.1 * r(dim),
    }
    if table is not None:
        sd["pos_embed"] = table
    _timm_blocks(sd, "blocks.", depth, dim, r, "qv_bias")
    _norm(sd, "fc_norm", dim, r)
    _head(sd, dim, r)
    return sd


def _videomae_encoder(dim: int, depth: int, tubelet: int, r: Rand) -> dict[str, Tensor]:
    sd = {
        "encoder.patch_embed.proj.weight": r(dim, 3, tubelet, 16, 16) / 40,
        "encoder.patch_embed.proj.bias": 0.1 * r(dim),
    }
    blocks: dict[str, Tensor] = {}
    _timm_blocks(blocks, "blocks.", depth, dim, r, "qv_bias")
    _norm(blocks, "norm", dim, r)
    sd.update({f"encoder.{k}": v for k, v in blocks.items()})
    sd["encoder_to_decoder.weight"] = r(16, dim)
    sd["mask_token"] = r(1, 1, 16)
    _timm_blocks(sd, "decoder.blocks.", 1, 16, r, "qv_bias")
    _norm(sd, "decoder.norm", 16, r)
    _linear(sd, "decoder.head", 1536, 16, r)
    return sd


def fake_videomae(
    dim: int = 32,
    depth: int = 2,
    *,
    seed: int = 1,
    finetuned: bool = False,
    table: Tensor | None = None,
) -> dict:
    """VideoMAE / InternVideo v1 pretraining file: ``model`` wrapper, ``encoder.`` prefix, args.

    ``finetuned``: the fine-tuned classification file (no ``pos_embed``: the sinusoid is a
    plain tensor attribute upstream), ``table``: a stored ``pos_embed`` (fine-tuned files only,
    as with ``use_learnable_pos_emb``).
    """
    r = Rand(seed)
    if finetuned:
        sd = _finetuned_videomae_style(dim, depth, 2, r, table)
        return {"model": sd, "epoch": 90, "args": argparse.Namespace(model="vit_large")}
    sd = _videomae_encoder(dim, depth, 2, r)
    return {"model": sd, "epoch": 1600, "args": argparse.Namespace(model="pretrain_videomae")}


def umt_finetuned_table(frames: int, dim: int, r: Rand, grid: int = 14) -> Tensor:
    """UMT's table when fine-tuned at ``frames`` (tubelet 1) != 8: the 8-slot sinusoid,
    linearly interpolated in time (``get_sinusoid_encoding_table(cur_frame=frames)``) and
    returned as a learnable parameter, so stored and trained (here: plus seeded noise)."""
    base = sinusoid_table(8 * grid * grid, dim).reshape(1, 8, grid, grid, dim)
    over_time = base.permute(0, 2, 3, 4, 1).reshape(-1, dim, 8)  # (hw, C, 8)
    stretched = F.interpolate(over_time, size=frames, mode="linear")  # (hw, C, frames)
    table = stretched.reshape(1, grid, grid, dim, frames).permute(0, 4, 1, 2, 3)
    return table.reshape(1, frames * grid * grid, dim) + 0.01 * r(1, frames * grid * grid, dim)


def fake_umt(
    dim: int = 32,
    depth: int = 2,
    *,
    seed: int = 2,
    finetuned_frames: int | None = None,
    table: Tensor | None = None,
) -> dict:
    """UMT student file: ``module`` wrapper, ``encoder.`` prefix, tubelet 1, CLIP decoder.

    ``finetuned_frames``: the fine-tuned file at that clip length (``module`` wrapper, plain
    keys; ``pos_embed`` stored unless it is 8, see :func:`umt_finetuned_table`);
    ``table`` overrides that stored table.
    """
    r = Rand(seed)
    if finetuned_frames is not None:
        if table is None and finetuned_frames != 8:
            table = umt_finetuned_table(finetuned_frames, dim, r)
        return {"module": _finetuned_videomae_style(dim, depth, 1, r, table)}
    sd = _videomae_encoder(dim, depth, 1, r)
    _linear(sd, "encoder.clip_decoder.0.head", 24, dim, r)
    return {"module": sd}


def fake_mvd(
    dim: int = 32, depth: int = 2, *, seed: int = 3, cls: bool = False, finetuned: bool = False
) -> dict:
    """MVD student file: plain keys, stored 3D sin-cos ``pos_embed``, two feature decoders.

    ``finetuned``: MVD's ``modeling_finetune`` file, whose 3D sin-cos table is a plain tensor
    attribute (not stored); its ``cls_token`` (``use_cls_token``) gets no position embedding.
    """
    r = Rand(seed)
    if finetuned:
        sd = _finetuned_videomae_style(dim, depth, 2, r)
        if cls:
            sd["cls_token"] = r(1, 1, dim)
        return {"model": sd, "epoch": 100}
    sd: dict[str, Tensor] = {
        "patch_embed.proj.weight": r(dim, 3, 2, 16, 16) / 40,
        "patch_embed.proj.bias": 0.1 * r(dim),
        "pos_embed": mvd_sincos_table(8, 14, 14, dim),
    }
    if cls:
        sd["cls_token"] = r(1, 1, dim)
    _timm_blocks(sd, "blocks.", depth, dim, r, "qv_bias")
    _norm(sd, "norm", dim, r)
    for kind in ("img", "vid"):
        sd[f"mask_token_{kind}"] = r(1, 1, 16)
        _linear(sd, f"down_{kind}", 16, dim, r)
        _timm_blocks(sd, f"decoder_{kind}.blocks.", 1, 16, r, "qv_bias")
        _norm(sd, f"decoder_{kind}.norm", 16, r)
        _linear(sd, f"decoder_{kind}.head", 24, 16, r)
        sd[f"pos_embed_{kind}"] = mvd_sincos_table(8, 14, 14, 16)
    return {"model": sd}


def fake_hf_videomae(
    dim: int = 32,
    depth: int = 2,
    *,
    seed: int = 4,
    wrapped: bool = True,
    bias_naming: str = "v4",
    key_bias: bool = False,
) -> dict:
    """HF ``VideoMAEForPreTraining`` (``videomae.`` prefix) or plain ``VideoMAEModel`` keys.

    ``bias_naming``: ``"v4"`` (``attention.attention.q_bias`` / ``v_bias``, every published
    checkpoint) or ``"v5"`` (``query.bias`` / ``value.bias``: plain linear layers);
    ``key_bias`` adds ``key.bias`` to the v5 naming.
    """
    r = Rand(seed)
    pre = "videomae." if wrapped else ""
    sd: dict[str, Tensor] = {
        f"{pre}embeddings.patch_embeddings.projection.weight": r(dim, 3, 2, 16, 16) / 40,
        f"{pre}embeddings.patch_embeddings.projection.bias": 0.1 * r(dim),
    }
    for i in range(depth):
        b = f"{pre}encoder.layer.{i}."
        for n in ("query", "key", "value"):
            _linear(sd, b + f"attention.attention.{n}", dim, dim, r, bias=False)
        q, k, v = 0.1 * r(dim), 0.1 * r(dim), 0.1 * r(dim)
        if bias_naming == "v4":
            sd[b + "attention.attention.q_bias"], sd[b + "attention.attention.v_bias"] = q, v
        else:
            sd[b + "attention.attention.query.bias"] = q
            sd[b + "attention.attention.value.bias"] = v
            if key_bias:
                sd[b + "attention.attention.key.bias"] = k
        _linear(sd, b + "attention.output.dense", dim, dim, r)
        _linear(sd, b + "intermediate.dense", 4 * dim, dim, r)
        _linear(sd, b + "output.dense", dim, 4 * dim, r)
        _norm(sd, b + "layernorm_before", dim, r)
        _norm(sd, b + "layernorm_after", dim, r)
    _norm(sd, f"{pre}layernorm", dim, r)
    if wrapped:
        sd["encoder_to_decoder.weight"] = r(16, dim)
        sd["mask_token"] = r(1, 1, 16)
        _norm(sd, "decoder.decoder_layers.0.layernorm_before", 16, r)
        _norm(sd, "decoder.norm", 16, r)
        _linear(sd, "decoder.head", 1536, 16, r)
    return sd


def fake_mae(dim: int = 32, depth: int = 2, *, seed: int = 5) -> dict:
    """Image MAE pretraining file: ``model`` wrapper, Conv2d kernel, cls row in ``pos_embed``."""
    r = Rand(seed)
    table = 0.02 * r(1, 197, dim)
    table[:, 0] = 0  # the cls row of MAE's fixed sin-cos table is zeros
    sd: dict[str, Tensor] = {
        "patch_embed.proj.weight": r(dim, 3, 16, 16) / 40,
        "patch_embed.proj.bias": 0.1 * r(dim),
        "cls_token": r(1, 1, dim),
        "pos_embed": table,
    }
    _timm_blocks(sd, "blocks.", depth, dim, r, "fused")
    _norm(sd, "norm", dim, r)
    _linear(sd, "decoder_embed", 16, dim, r)
    sd["mask_token"] = r(1, 1, 16)
    sd["decoder_pos_embed"] = r(1, 197, 16)
    _timm_blocks(sd, "decoder_blocks.", 1, 16, r, "fused")
    _norm(sd, "decoder_norm", 16, r)
    _linear(sd, "decoder_pred", 768, 16, r)
    return {"model": sd}


FAKES = {
    "mae_st": fake_mae_st,
    "videomae": fake_videomae,
    "hf_videomae": fake_hf_videomae,
    "umt": fake_umt,
    "mvd": fake_mvd,
    "mae": fake_mae,
}
