"""VideoMAE-style checkpoints: VideoMAE (and InternVideo v1's VideoMAE-L), UMT and MVD.

Shared layout (MCG-NJU/VideoMAE ``modeling_pretrain.py`` / ``modeling_finetune.py``,
OpenGVLab/unmasked_teacher, ruiwang2021/mvd ``modeling_student.py`` /
``modeling_finetune.py``): keys ``encoder.``-prefixed in pretraining files (stripped before
this point); ``patch_embed.proj`` Conv3d ``(C, 3, t, 16, 16)``; blocks with fused
``attn.qkv.weight`` (no bias) plus ``attn.q_bias`` / ``attn.v_bias``; final ``norm``
(``fc_norm`` in mean-pooling fine-tuned files); ImageNet normalisation.

Position tables are joint over ``(t, h, w)``:

- VideoMAE / UMT / HF VideoMAE: the fixed 1D sinusoid over the flattened token index, not
  stored; regenerated for ``frames // tubelet`` slots at ``img_size`` (VideoMAE: 16 frames,
  tubelet 2 -> 8 x 14 x 14 = 1568; UMT: 8 frames, tubelet 1 -> 8 slots). Files fine-tuned
  at another clip length store a learned table (UMT at 16 frames: ``pos_embed (1, 3136, C)``);
  its slot count is read from the table.
- MVD: its fixed 3D sin-cos table is stored as ``pos_embed (1, 1568, C)`` in student files
  and regenerated with :func:`mvd_sincos_table` when absent (fine-tuned files). MVD's class
  token (``use_cls_token``) gets no position embedding.

A stored table is checked against the format's formula (and the other format's): a file
given the wrong ``format`` or ``frames`` is refused rather than loaded with a wrong table.
The table becomes one spatial table per frame, the paper's per-half means
(:func:`geovit.backbones.pos_embed.frame_tables_from_joint`): nothing is approximated.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

from torch import Tensor

from geovit.backbones.formats.common import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    Converted,
    TrackedDict,
    class_token,
    final_norm,
    patch_embed_2d,
    pixel_stats,
    videomae_style_blocks,
)
from geovit.backbones.pos_embed import (
    FIXED_TABLE_NAMES,
    FixedTable,
    frame_tables_from_joint,
    identify_fixed_table,
    mvd_sincos_table,
    sinusoid_table,
)
from geovit.backbones.report import CheckpointError, LoadReport

__all__ = ["convert_joint", "convert_mvd", "convert_umt", "convert_videomae", "stored_layout"]

Variant = Literal["videomae", "hf_videomae", "umt", "mvd"]
DEFAULT_FRAMES: dict[str, int] = {"videomae": 16, "hf_videomae": 16, "umt": 8, "mvd": 16}
FORMULA: dict[str, FixedTable] = {
    "videomae": "sinusoid",
    "hf_videomae": "sinusoid",
    "umt": "sinusoid",
    "mvd": "mvd_sincos",
}


def convert_videomae(
    state_dict: Mapping[str, Tensor], *, frames: int | None = None, img_size: int = 224
) -> Converted:
    """VideoMAE / InternVideo v1 (default 16 frames, tubelet 2, 224 px pretraining)."""
    return convert_joint(
        TrackedDict(state_dict), variant="videomae", frames=frames, img_size=img_size
    )


def convert_umt(
    state_dict: Mapping[str, Tensor], *, frames: int | None = None, img_size: int = 224
) -> Converted:
    """UMT (default 8 frames, tubelet 1 -> 8 temporal slots, 224 px pretraining)."""
    return convert_joint(TrackedDict(state_dict), variant="umt", frames=frames, img_size=img_size)


def convert_mvd(
    state_dict: Mapping[str, Tensor], *, frames: int | None = None, img_size: int = 224
) -> Converted:
    """MVD (stored 3D sin-cos ``pos_embed``; default 16 frames, tubelet 2)."""
    return convert_joint(TrackedDict(state_dict), variant="mvd", frames=frames, img_size=img_size)


def stored_layout(table: Tensor, side: int) -> tuple[Tensor | None, Tensor, int | None]:
    """Split a stored ``(1, [1 +] T*side*side, C)`` table: ``(cls row, joint table, T)``.

    ``T`` is None when the positions are not a whole number of ``side x side`` grids.
    """
    per_slot = side * side
    n = table.shape[1]
    cls_row = None
    if n % per_slot == 1:  # a leading class-token row
        cls_row, table, n = table[:, :1], table[:, 1:], n - 1
    return cls_row, table, (n // per_slot if n % per_slot == 0 and n > 0 else None)


def convert_joint(
    src: TrackedDict, *, variant: Variant, frames: int | None, img_size: int
) -> Converted:
    """Shared conversion for formats whose position table is joint over ``(t, h, w)``.

    Args:
        src: the source keys in VideoMAE naming (HF keys are renamed before).
        variant: which format this is (report name, default frames, table formula).
        frames: pretraining clip length; None -> read from a stored table, else the format's
            default.
        img_size: pretraining resolution in pixels (the table's grid).
    """
    out = Converted({}, LoadReport(variant), grid=(0, 0))
    key = "patch_embed.proj.weight"
    weight = src.take(key)
    if weight.ndim != 5:
        raise CheckpointError(
            f"{src.original(key)[0]!r} has shape {list(weight.shape)}; format {variant!r} "
            "expects a Conv3d kernel (C, 3, t, p, p) (use format 'mae' for image checkpoints)"
        )
    embed_dim, tubelet, patch = weight.shape[0], weight.shape[2], weight.shape[-1]
    if frames is not None and frames % tubelet:
        raise CheckpointError(
            f"frames={frames} is not a multiple of the tubelet size {tubelet} of {key!r}"
        )
    if img_size % patch:
        raise CheckpointError(f"img_size={img_size} is not a multiple of the patch size {patch}")
    out.put("patch_embed.weight", patch_embed_2d(weight, src.original(key)[0], out), key)
    out.put("patch_embed.bias", src.take("patch_embed.proj.bias"), "patch_embed.proj.bias")

    side = img_size // patch
    out.grid = (side, side)
    table, slots, how, cls_row = _joint_table(
        src,
        out,
        variant=variant,
        frames=frames,
        tubelet=tubelet,
        side=side,
        dim=embed_dim,
        img_size=img_size,
    )
    pair = frame_tables_from_joint(table, slots)  # (2, side*side, C)
    out.put("pos_embed_frames", pair, *(["pos_embed"] if "pos_embed" in src else []))
    half = slots // 2
    out.report.resized.append(
        (
            "pos_embed (joint)",
            tuple(table.shape),
            tuple(pair.shape),
            f"{how}: per position, mean of slots 0-{half - 1} (source) and {half}-{slots - 1} "
            "(target)",
        )
    )
    out.report.notes.append(
        f"joint (t,h,w) table -> one spatial table per frame, the paper's per-half means over "
        f"{slots} slots: exact"
    )

    videomae_style_blocks(src, out)
    final_norm(src, out, ("norm", "fc_norm"))
    pixel_stats(out, IMAGENET_MEAN, IMAGENET_STD, "ImageNet normalisation")
    class_token(src, out, pos=cls_row, pos_key="pos_embed" if cls_row is not None else None)
    src.reject_unused(("blocks.", "layer."))  # "layer.": HF layer keys left unrenamed
    out.report.used, out.report.dropped = src.used, src.unused()
    # Error messages name the keys of the file (HF names for HF checkpoints).
    out.origin = {k: [n for s in v for n in src.original(s)] for k, v in out.origin.items()}
    return out


def _joint_table(
    src: TrackedDict,
    out: Converted,
    *,
    variant: Variant,
    frames: int | None,
    tubelet: int,
    side: int,
    dim: int,
    img_size: int,
) -> tuple[Tensor, int, str, Tensor | None]:
    """The ``(1, slots*side*side, C)`` table, its slot count, a description, a cls row.

    Stored tables are checked (grid, slot count, formula); absent ones are regenerated.
    """
    if "pos_embed" not in src:
        clip = DEFAULT_FRAMES[variant] if frames is None else frames
        slots = clip // tubelet
        if clip % tubelet or slots < 2 or slots % 2:
            raise CheckpointError(
                f"frames={clip} with tubelet {tubelet} gives {clip / tubelet:g} temporal slots; "
                "the per-half rule needs a whole, even number: pass another frames="
            )
        n = slots * side * side
        formula = FORMULA[variant]
        if formula == "mvd_sincos":
            table = mvd_sincos_table(slots, side, side, dim)
        else:
            table = sinusoid_table(n, dim)
        how = f"regenerated {FIXED_TABLE_NAMES[formula]}, {slots}x{side}x{side} = {n} positions"
        out.report.regenerated.append(f"pos_embed_frames from the {how}")
        return table, slots, how, None

    stored = src.take("pos_embed")
    name = src.original("pos_embed")[0]
    if stored.ndim != 3 or stored.shape[0] != 1 or stored.shape[-1] != dim:
        raise CheckpointError(f"{name!r} has shape {list(stored.shape)}, expected (1, N, {dim})")
    cls_row, table, slots = stored_layout(stored, side)
    n = table.shape[1]
    if slots is None:
        raise CheckpointError(
            f"{name!r} has {stored.shape[1]} positions: not a whole number of {side}x{side} "
            f"grids (img_size={img_size}); pass the img_size the table was trained at"
            + _img_size_hint(
                n,
                (DEFAULT_FRAMES[variant] if frames is None else frames) // tubelet,
                img_size // side,
            )
        )
    if frames is not None and frames // tubelet != slots:
        raise CheckpointError(
            f"frames={frames} with tubelet {tubelet} means {frames // tubelet} temporal slots, "
            f"but {name!r} holds {slots} slots of {side}x{side} ({n} positions); pass "
            f"frames={slots * tubelet} or leave frames unset (it is read from the table)"
        )
    if slots < 2 or slots % 2:
        raise CheckpointError(
            f"{name!r} holds {slots} temporal slots of {side}x{side} (img_size={img_size}); the "
            "per-half rule needs an even number: is img_size right?"
        )
    _check_formula(table, name, variant=variant, slots=slots, side=side, tubelet=tubelet, out=out)
    if cls_row is not None and "cls_token" not in src:
        out.report.notes.append(f"{name}: leading cls row dropped (the file has no cls_token)")
    how = f"stored {name}, {slots}x{side}x{side} = {n} positions"
    return table, slots, how, cls_row


def _img_size_hint(n: int, slots: int, patch: int) -> str:
    """`` (... would fit: img_size=S)`` when ``n`` is ``slots`` square grids, else ``""``."""
    if slots < 1 or n % slots:
        return ""
    grid = round((n // slots) ** 0.5)
    if grid * grid != n // slots:
        return ""
    return f" ({slots} slots of {grid}x{grid} would fit: img_size={grid * patch})"


def _check_formula(
    table: Tensor,
    name: str,
    *,
    variant: Variant,
    slots: int,
    side: int,
    tubelet: int,
    out: Converted,
) -> None:
    """Refuse a stored table that is another format's formula; note what it is."""
    found = identify_fixed_table(table, slots=slots, grid=(side, side))
    expected = FORMULA[variant]
    if found == expected:
        out.report.notes.append(f"{name} equals the {FIXED_TABLE_NAMES[expected]} (checked)")
        return
    if found is not None:
        fits = "mvd" if found == "mvd_sincos" else ("umt" if tubelet == 1 else "videomae")
        raise CheckpointError(
            f"{name!r} is the {FIXED_TABLE_NAMES[found]}, not the {FIXED_TABLE_NAMES[expected]} "
            f"of format {variant!r}: this looks like a {fits!r} file; pass format='{fits}' "
            "(pretrained_format in a config)"
        )
    if expected == "mvd_sincos":  # MVD stores its table with requires_grad=False
        raise CheckpointError(
            f"{name!r} ({slots}x{side}x{side}) equals neither the {FIXED_TABLE_NAMES[expected]} "
            "(MVD never trains its table) nor the 1D sinusoid: not an MVD file, or a table at "
            "another img_size / frames; check format=, frames= and img_size="
        )
    out.report.notes.append(
        f"{name} equals no fixed formula (a learned or fine-tuned table): used as stored"
    )
