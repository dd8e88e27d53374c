"""Loader edge cases found with upstream-built checkpoints (issue 14, items 9-13).

9: fine-tuned MVD vs VideoMAE files (same keys, different fixed tables) are not guessed;
10: transformers v5 attention-bias names; 11: UMT fine-tuned at 16 frames; 12: a format or
``frames`` that disagrees with the stored table is refused; 13: a fine-tuned MAE_st ``norm``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from backbone_fakes import Rand, fake_hf_videomae, fake_mae_st, fake_mvd, fake_umt, fake_videomae

from geovit.backbones import CheckpointError, VideoViT, detect_format, load_pretrained
from geovit.backbones.formats import strip_prefixes, unwrap_checkpoint
from geovit.backbones.pos_embed import mvd_sincos_table, sinusoid_table

DIM = 32


def tiny(pos_embed: str = "per_frame") -> VideoViT:
    return VideoViT(embed_dim=DIM, depth=2, num_heads=2, pos_embed=pos_embed)  # type: ignore[arg-type]


def save(obj: object, tmp_path: Path) -> Path:
    path = tmp_path / "ckpt.pth"
    torch.save(obj, path)
    return path


def half_means(table: torch.Tensor, slots: int) -> torch.Tensor:
    joint = table[0].double().reshape(slots, -1, table.shape[-1])
    return torch.stack([joint[: slots // 2].mean(0), joint[slots // 2 :].mean(0)]).float()


def detected(raw: dict) -> str:
    return detect_format(strip_prefixes(unwrap_checkpoint(raw)))


# ------------------------------------------------------- 9: fine-tuned MVD vs VideoMAE


@pytest.mark.parametrize(
    "make", [lambda: fake_mvd(finetuned=True), lambda: fake_videomae(finetuned=True)]
)
def test_fine_tuned_mvd_or_videomae_is_not_guessed(make, tmp_path: Path) -> None:  # noqa: ANN001
    with pytest.raises(CheckpointError) as err:
        load_pretrained(tiny(), save(make(), tmp_path))
    message = str(err.value)
    assert "cannot tell 'videomae' from 'mvd'" in message
    assert "format='videomae' or format='mvd'" in message and "pretrained_format" in message


def test_fine_tuned_mvd_given_explicitly_gets_the_3d_sincos_table(tmp_path: Path) -> None:
    encoder = tiny()
    report = load_pretrained(encoder, save(fake_mvd(finetuned=True), tmp_path), format="mvd")
    expected = half_means(mvd_sincos_table(8, 14, 14, DIM), 8)
    torch.testing.assert_close(encoder.pos_embed_frames.data, expected)
    assert any("MVD 3D sin-cos" in r for r in report.regenerated)
    assert any("fc_norm" in n for n in report.notes)


@pytest.mark.parametrize(
    ("raw", "fmt"),
    [
        (fake_mvd(), "mvd"),  # student file: stored 3D sin-cos table
        (fake_videomae(), "videomae"),  # pretraining file: VideoMAE's decoder keys
        (fake_videomae(finetuned=True, table=sinusoid_table(1568, DIM)), "videomae"),
        (fake_umt(finetuned_frames=16), "umt"),
    ],
    ids=["mvd-student", "videomae-pretrain", "videomae-stored-sinusoid", "umt-16-frames"],
)
def test_detection_by_table_and_decoder_keys(raw: dict, fmt: str) -> None:
    assert detected(raw) == fmt


# ------------------------------------------------------- 10: transformers v5 bias names


@pytest.mark.parametrize("key_bias", [False, True])
def test_hf_v5_bias_names_are_accepted(key_bias: bool, tmp_path: Path) -> None:
    raw = fake_hf_videomae(bias_naming="v5", key_bias=key_bias)
    encoder = tiny()
    report = load_pretrained(encoder, save(raw, tmp_path))
    assert report.format == "hf_videomae"
    a = "videomae.encoder.layer.1.attention.attention."
    k = raw[a + "key.bias"] if key_bias else torch.zeros(DIM)
    expected = torch.cat([raw[a + "query.bias"], k, raw[a + "value.bias"]])
    assert torch.equal(encoder.blocks[1].attn.qkv.bias.data, expected)
    assert a + "value.bias" in report.used
    assert any("k bias set to zero" in n for n in report.notes) != key_bias


def test_hf_file_with_both_bias_namings_is_refused(tmp_path: Path) -> None:
    raw = fake_hf_videomae()
    a = "videomae.encoder.layer.0.attention.attention."
    raw[a + "query.bias"] = raw[a + "q_bias"].clone()
    with pytest.raises(CheckpointError, match=r"both bias namings.*q_bias.*query\.bias"):
        load_pretrained(tiny(), save(raw, tmp_path))


# ------------------------------------------------------- 11: UMT fine-tuned at 16 frames


def test_umt_fine_tuned_at_16_frames_reads_its_slot_count(tmp_path: Path) -> None:
    raw = fake_umt(finetuned_frames=16)
    encoder = tiny()
    report = load_pretrained(encoder, save(raw, tmp_path))
    table = raw["module"]["pos_embed"]
    assert table.shape == (1, 16 * 196, DIM)
    torch.testing.assert_close(encoder.pos_embed_frames.data, half_means(table, 16))
    assert any("16x14x14 = 3136" in how for _, _, _, how in report.resized)
    assert any("learned or fine-tuned table" in n for n in report.notes)


def test_umt_16_frame_table_with_frames_8_names_the_option(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"frames=8 .* holds 16 slots .* pass frames=16"):
        load_pretrained(tiny(), save(fake_umt(finetuned_frames=16), tmp_path), frames=8)


# ------------------------------------------------------- 12: format / frames disagree


def test_videomae_table_loaded_as_mvd_is_refused(tmp_path: Path) -> None:
    raw = fake_videomae(finetuned=True, table=sinusoid_table(1568, DIM))
    with pytest.raises(CheckpointError, match=r"1D sinusoid.*pass format='videomae'"):
        load_pretrained(tiny(), save(raw, tmp_path), format="mvd")


@pytest.mark.parametrize("fmt", ["umt", "videomae"])
def test_mvd_table_loaded_as_another_format_is_refused(fmt: str, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"MVD 3D sin-cos.*pass format='mvd'"):
        load_pretrained(tiny(), save(fake_mvd(), tmp_path), format=fmt)


def test_learned_table_is_refused_as_mvd(tmp_path: Path) -> None:
    """MVD never trains its table, so a table equal to no formula is not an MVD file."""
    raw = fake_umt(finetuned_frames=16)
    raw["module"]["patch_embed.proj.weight"] = raw["module"]["patch_embed.proj.weight"].repeat(
        1, 1, 2, 1, 1
    )  # tubelet 2: 16 slots of a 32-frame clip
    with pytest.raises(
        CheckpointError, match=r"equals neither the MVD 3D sin-cos.*MVD never trains"
    ):
        load_pretrained(tiny(), save(raw, tmp_path), format="mvd")


def test_frames_32_on_an_8_slot_table_is_refused(tmp_path: Path) -> None:
    """Tubelet 1: 32 slots of 7x7 would fit 1568 positions; the grid comes from img_size."""
    table = sinusoid_table(1568, DIM) + 0.01 * Rand(7)(1, 1568, DIM)
    path = save(fake_umt(finetuned_frames=8, table=table), tmp_path)
    with pytest.raises(CheckpointError, match=r"frames=32 .* 32 temporal slots.* holds 8 slots"):
        load_pretrained(tiny(), path, frames=32)
    encoder = tiny()
    load_pretrained(encoder, path)  # frames read from the table: 8 slots
    torch.testing.assert_close(encoder.pos_embed_frames.data, half_means(table, 8))


def test_table_at_another_resolution_names_img_size(tmp_path: Path) -> None:
    raw = fake_mvd()
    raw["model"]["pos_embed"] = mvd_sincos_table(8, 16, 16, DIM)  # a 256 px table
    with pytest.raises(
        CheckpointError, match=r"not a whole number of 14x14 grids.*16x16 would fit: img_size=256"
    ):
        load_pretrained(tiny(), save(raw, tmp_path), format="mvd")
    encoder = VideoViT(embed_dim=DIM, depth=2, num_heads=2, pos_embed="per_frame")
    report = load_pretrained(encoder, save(raw, tmp_path), format="mvd", img_size=256)
    assert report.pos_embed_residual == 0.0


# ------------------------------------------------------- 13: fine-tuned MAE_st norm


def test_fine_tuned_mae_st_norm_is_noted(tmp_path: Path) -> None:
    raw = fake_mae_st(finetuned=True)
    encoder = tiny("separable")
    report = load_pretrained(encoder, save(raw, tmp_path))
    assert torch.equal(encoder.norm.weight.data, raw["model"]["norm.weight"])
    assert "head.weight" in report.dropped
    assert any("applies after mean pooling, not per token" in n for n in report.notes)


def test_pretraining_mae_st_norm_is_not_flagged(tmp_path: Path) -> None:
    report = load_pretrained(tiny("separable"), save(fake_mae_st(), tmp_path))
    assert not any("mean pooling" in n for n in report.notes)
