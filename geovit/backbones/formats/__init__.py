"""Pure checkpoint converters, one per pretraining format: state dict in, canonical dict out.

Every converter has the signature
``convert(state_dict, *, frames: int | None = None, img_size: int = 224) -> Converted`` and
expects a state dict already unwrapped and prefix-stripped
(:func:`~geovit.backbones.formats.common.unwrap_checkpoint`,
:func:`~geovit.backbones.formats.common.strip_prefixes`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

from torch import Tensor

from geovit.backbones.formats.common import Converted, strip_prefixes, unwrap_checkpoint
from geovit.backbones.formats.hf_videomae import convert_hf_videomae
from geovit.backbones.formats.mae import convert_mae
from geovit.backbones.formats.mae_st import convert_mae_st
from geovit.backbones.formats.videomae import (
    convert_mvd,
    convert_umt,
    convert_videomae,
    stored_layout,
)
from geovit.backbones.pos_embed import identify_fixed_table
from geovit.backbones.report import CheckpointError

__all__ = [
    "FORMATS",
    "KNOWN_FORMATS",
    "Converted",
    "Converter",
    "check_format_name",
    "convert_state_dict",
    "detect_format",
    "strip_prefixes",
    "unwrap_checkpoint",
]


class Converter(Protocol):
    def __call__(
        self, state_dict: Mapping[str, Tensor], *, frames: int | None = None, img_size: int = 224
    ) -> Converted: ...


FORMATS: dict[str, Converter] = {
    "mae_st": convert_mae_st,
    "videomae": convert_videomae,
    "hf_videomae": convert_hf_videomae,
    "umt": convert_umt,
    "mvd": convert_mvd,
    "mae": convert_mae,
}
KNOWN_FORMATS: tuple[str, ...] = tuple(FORMATS)


def check_format_name(fmt: str) -> None:
    """Raise a ValueError naming ``fmt`` and the known formats unless it is one of them or auto."""
    if fmt != "auto" and fmt not in FORMATS:
        raise ValueError(
            f"unknown checkpoint format {fmt!r}; known formats: auto, {', '.join(KNOWN_FORMATS)}"
        )


def detect_format(state_dict: Mapping[str, Tensor], *, img_size: int = 224) -> str:
    """Guess the format of a prefix-stripped state dict from its keys, kernel and table.

    Rules, in order: separable ``pos_embed_spatial``/``pos_embed_temporal`` -> mae_st; HF
    ``embeddings.patch_embeddings`` / ``layer.N.attention`` keys -> hf_videomae; a 4D
    ``patch_embed.proj.weight`` -> mae. For a 3D (tubelet) kernel: a stored ``pos_embed``
    equal to MVD's 3D sin-cos table (at the grid ``img_size`` gives) -> mvd, any other stored
    table -> umt for tubelet 1, videomae otherwise; without a stored table: tubelet 1 -> umt,
    VideoMAE's pretraining decoder keys -> videomae, MVD's feature decoders -> mvd.

    Raises:
        CheckpointError: no patch embedding, or a tubelet-2 file without a stored table or
            decoder keys (a fine-tuned VideoMAE and a fine-tuned MVD file have the same keys
            but different fixed tables): the message names both formats and the option.
    """
    keys = set(state_dict)
    if {"pos_embed_spatial", "pos_embed_temporal"} & keys:
        return "mae_st"
    if any(k.startswith(("embeddings.patch_embeddings.", "layer.0.attention.")) for k in keys):
        return "hf_videomae"
    kernel = state_dict.get("patch_embed.proj.weight")
    if kernel is None:
        raise CheckpointError(
            "cannot detect the checkpoint format: no 'patch_embed.proj.weight' (first keys: "
            f"{sorted(keys)[:8]}); pass format= one of {', '.join(KNOWN_FORMATS)}"
        )
    if kernel.ndim == 4:
        return "mae"
    tubelet, patch = kernel.shape[2], kernel.shape[-1]
    table = state_dict.get("pos_embed")
    if table is not None:
        return (
            "mvd"
            if _is_mvd_table(table, side=img_size // patch)
            else ("umt" if tubelet == 1 else "videomae")
        )
    if tubelet == 1:
        return "umt"
    if "encoder_to_decoder.weight" in keys or any(k.startswith("decoder.") for k in keys):
        return "videomae"
    if any(k.startswith(("decoder_img.", "decoder_vid.")) for k in keys):
        return "mvd"
    raise CheckpointError(
        "cannot tell 'videomae' from 'mvd': the checkpoint has a tubelet-2 kernel, no stored "
        "'pos_embed' and no pretraining decoder, as in fine-tuned VideoMAE / InternVideo and "
        "fine-tuned MVD files, which have the same keys but different fixed position tables "
        "(VideoMAE: 1D sinusoid, MVD: 3D sin-cos); pass format='videomae' or format='mvd' "
        "(pretrained_format in a config, --format for geovit convert-checkpoint)"
    )


def _is_mvd_table(table: Tensor, *, side: int) -> bool:
    """Whether a stored ``pos_embed`` is MVD's fixed 3D sin-cos table on ``side x side``."""
    if table.ndim != 3 or side < 1:
        return False
    _, joint, slots = stored_layout(table, side)
    return slots is not None and (
        identify_fixed_table(joint, slots=slots, grid=(side, side)) == "mvd_sincos"
    )


def convert_state_dict(
    state_dict: Mapping[str, Tensor], fmt: str, *, frames: int | None = None, img_size: int = 224
) -> Converted:
    """Run the converter of ``fmt`` (not ``auto``) on a prefix-stripped state dict."""
    check_format_name(fmt)
    if fmt == "auto":
        raise ValueError("convert_state_dict needs a concrete format; call detect_format first")
    return FORMATS[fmt](state_dict, frames=frames, img_size=img_size)
