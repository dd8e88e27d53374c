"""Per-frame position tables (issue 14, item 7): joint tables keep the paper's per-half means.

A joint (frame x position) table's per-half means are two spatial tables that do not differ
by a constant; the encoder holds them as one table per frame (``pos_embed="per_frame"``),
so the load report's residual is 0 for every format, and a lossy fit into a separable
encoder is refused.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from backbone_fakes import FAKES, fake_mae_st, fake_umt

from geovit.backbones import CheckpointError, VideoViT, load_pretrained
from geovit.backbones.pos_embed import (
    frame_tables_from_joint,
    mvd_sincos_table,
    resample_frames,
    resample_spatial,
    separable_fit,
    sinusoid_table,
)

DIM = 32
JOINT = ("videomae", "hf_videomae", "umt", "mvd")


def tiny(pos_embed: str = "separable", **kwargs: object) -> VideoViT:
    torch.manual_seed(0)
    return VideoViT(embed_dim=DIM, depth=2, num_heads=2, pos_embed=pos_embed, **kwargs)  # type: ignore[arg-type]


def save(obj: object, tmp_path: Path, name: str = "ckpt.pth") -> Path:
    path = tmp_path / name
    torch.save(obj, path)
    return path


def half_means(table: torch.Tensor, slots: int) -> torch.Tensor:
    """Written out: per position, mean over slots [0, T/2) and over [T/2, T)."""
    joint = table[0].double().reshape(slots, -1, table.shape[-1])
    first = sum(joint[i] for i in range(slots // 2)) / (slots // 2)
    second = sum(joint[i] for i in range(slots // 2, slots)) / (slots // 2)
    return torch.stack([first, second]).float()


# ----------------------------------------------------------------- table functions


def test_frame_tables_are_the_per_half_means() -> None:
    table = sinusoid_table(8 * 12, 16)
    torch.testing.assert_close(frame_tables_from_joint(table, 8), half_means(table, 8))


def test_resample_frames_resamples_each_table_alone() -> None:
    gen = torch.Generator().manual_seed(0)
    pair = torch.randn(2, 7 * 9, 5, generator=gen)
    out = resample_frames(pair, (7, 9), (4, 12))
    assert out.shape == (2, 48, 5)
    for i in range(2):
        torch.testing.assert_close(
            out[i : i + 1], resample_spatial(pair[i : i + 1], (7, 9), (4, 12))
        )
    assert torch.equal(resample_frames(pair, (7, 9), (7, 9)), pair)


def test_separable_fit_of_the_sinusoid_loses_a_third() -> None:
    """The split the paper's rule does not need: about 0.35 of the per-half means is lost."""
    _, _, residual = separable_fit(frame_tables_from_joint(sinusoid_table(1568, 64), 8))
    assert 0.3 < residual < 0.4
    _, _, exact = separable_fit(frame_tables_from_joint(mvd_sincos_table(8, 14, 14, 64), 8))
    assert exact < 1e-6


# ----------------------------------------------------------------- the encoder


def test_per_frame_tokens_are_patch_embed_plus_each_frames_table() -> None:
    model = tiny("per_frame")
    assert not hasattr(model, "pos_embed_spatial") and model.pos_embed_frames.shape == (2, 196, DIM)
    mean_image = model.pixel_mean.expand(1, 3, 32, 48)  # normalises to zero
    tokens, h, w = model._tokens(mean_image, mean_image)
    frames = resample_frames(model.pos_embed_frames, (14, 14), (h, w))
    bias = model.patch_embed.bias
    torch.testing.assert_close(tokens[0, : h * w], bias + frames[0])
    torch.testing.assert_close(tokens[0, h * w :], bias + frames[1])


def test_per_frame_encoder_trains_its_tables() -> None:
    model = tiny("per_frame")
    gen = torch.Generator().manual_seed(1)
    a, b = torch.rand(2, 3, 32, 48, generator=gen), torch.rand(2, 3, 32, 48, generator=gen)
    model(a, b).square().mean().backward()
    grad = model.pos_embed_frames.grad
    assert grad is not None and grad[0].abs().sum() > 0 and grad[1].abs().sum() > 0


def test_unknown_layout_is_refused() -> None:
    with pytest.raises(ValueError, match="pos_embed must be 'separable' or 'per_frame'"):
        tiny("joint")


# ----------------------------------------------------------------- loading


@pytest.mark.parametrize("fmt", JOINT)
def test_joint_formats_load_the_per_half_means_exactly(fmt: str, tmp_path: Path) -> None:
    raw = FAKES[fmt]()
    encoder = tiny("per_frame")
    report = load_pretrained(encoder, save(raw, tmp_path))
    stored = raw.get("model", {}).get("pos_embed")
    table = stored if fmt == "mvd" else sinusoid_table(1568, DIM)
    torch.testing.assert_close(encoder.pos_embed_frames.data, half_means(table, 8))
    assert report.pos_embed_residual == 0.0
    assert "position tables: residual 0 vs the paper's per-half means (exact)" in report.summary()


@pytest.mark.parametrize("fmt", list(FAKES))
def test_load_report_residual_is_zero_for_every_format(fmt: str, tmp_path: Path) -> None:
    layout = "per_frame" if fmt in JOINT else "separable"
    report = load_pretrained(tiny(layout), save(FAKES[fmt](), tmp_path))
    assert report.pos_embed_residual == 0.0


def test_umt_at_16_frames_uses_its_16_slots(tmp_path: Path) -> None:
    raw = fake_umt(finetuned_frames=16)
    encoder = tiny("per_frame")
    load_pretrained(encoder, save(raw, tmp_path))
    torch.testing.assert_close(
        encoder.pos_embed_frames.data, half_means(raw["module"]["pos_embed"], 16)
    )


def test_separable_encoder_refuses_the_lossy_split(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"residual 0\.3\d+.*pos_embed='per_frame'"):
        load_pretrained(tiny(), save(FAKES["videomae"](), tmp_path))


def test_separable_checkpoint_into_per_frame_encoder_is_exact(tmp_path: Path) -> None:
    raw = fake_mae_st()
    encoder = tiny("per_frame")
    report = load_pretrained(encoder, save(raw, tmp_path))
    sd = raw["model_state"]
    slots = sd["pos_embed_temporal"][0]
    expected = (
        sd["pos_embed_spatial"] + torch.stack([slots[:4].mean(0), slots[4:].mean(0)])[:, None]
    )
    torch.testing.assert_close(encoder.pos_embed_frames.data, expected)
    assert report.pos_embed_residual == 0.0


def test_per_frame_tables_are_resampled_to_the_encoder_grid(tmp_path: Path) -> None:
    raw = FAKES["videomae"]()
    encoder = tiny("per_frame", pretrain_grid=(10, 12))
    report = load_pretrained(encoder, save(raw, tmp_path))
    expected = resample_frames(half_means(sinusoid_table(1568, DIM), 8), (14, 14), (10, 12))
    torch.testing.assert_close(encoder.pos_embed_frames.data, expected)
    assert ("pos_embed_frames", (2, 196, DIM), (2, 120, DIM), "bicubic (14, 14) -> (10, 12)") in (
        report.resized
    )
