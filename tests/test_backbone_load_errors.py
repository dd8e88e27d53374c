"""Loading refuses unsafe files and unreconcilable checkpoints, naming the key."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
from backbone_fakes import fake_hf_videomae, fake_mae_st, fake_videomae

from geovit.backbones import CheckpointError, VideoViT, load_pretrained


def tiny(depth: int = 2, pos_embed: str = "separable") -> VideoViT:
    return VideoViT(embed_dim=32, depth=depth, num_heads=2, pos_embed=pos_embed)  # type: ignore[arg-type]


def save(obj: object, tmp_path: Path) -> Path:
    path = tmp_path / "ckpt.pth"
    torch.save(obj, path)
    return path


class WritesMarker:
    """Unpickling this calls ``open(marker, "w")``: harmless, but it is code execution."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (open, (self.marker, "w"))


def test_pickle_that_executes_code_is_refused(tmp_path: Path) -> None:
    marker = tmp_path / "marker.txt"
    raw = fake_mae_st()
    raw["payload"] = WritesMarker(marker)
    path = save(raw, tmp_path)
    with pytest.raises(CheckpointError, match="weights_only=True forbids") as err:
        load_pretrained(tiny(), path)
    assert str(path) in str(err.value)
    assert not marker.exists()
    # The file really is malicious: an unsafe load would have run the payload.
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=re.escape(str(tmp_path / "nope.pth"))):
        load_pretrained(tiny(), tmp_path / "nope.pth")


def test_unknown_format_names_it_and_the_known_ones(tmp_path: Path) -> None:
    with pytest.raises(
        ValueError, match=r"'videomae2'.*mae_st, videomae, hf_videomae, umt, mvd, mae"
    ):
        load_pretrained(tiny(), save(fake_mae_st(), tmp_path), format="videomae2")


def test_mismatched_dims_name_the_key_and_both_shapes(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError) as err:
        load_pretrained(tiny(), save(fake_mae_st(dim=64), tmp_path))
    message = str(err.value)
    assert "'patch_embed.weight' (from patch_embed.proj.weight)" in message
    assert "[64, 3, 16, 16]" in message and "[32, 3, 16, 16]" in message


def test_hf_mismatch_names_the_hf_keys(tmp_path: Path) -> None:
    expected = (
        r"from videomae\.embeddings\.patch_embeddings\.projection\.weight\): .*\[64, 3, 16, 16\]"
    )
    with pytest.raises(CheckpointError, match=expected):
        load_pretrained(tiny(), save(fake_hf_videomae(dim=64), tmp_path), format="hf_videomae")


def test_missing_block_names_the_uninitialised_key(tmp_path: Path) -> None:
    raw = fake_mae_st()
    raw["model_state"] = {
        k: v for k, v in raw["model_state"].items() if not k.startswith("blocks.1.")
    }
    with pytest.raises(
        CheckpointError, match=r"'blocks\.1\.norm1\.weight' would stay uninitialised"
    ):
        load_pretrained(tiny(), save(raw, tmp_path))


def test_missing_key_inside_a_block_is_named(tmp_path: Path) -> None:
    raw = fake_videomae()
    del raw["model"]["encoder.blocks.1.attn.qkv.weight"]
    with pytest.raises(CheckpointError, match=r"lacks 'blocks\.1\.attn\.qkv\.weight'"):
        load_pretrained(tiny(), save(raw, tmp_path))


def test_extra_block_has_no_place_in_the_encoder(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"'blocks\.2\.norm1\.weight'.*encoder depth 2"):
        load_pretrained(tiny(), save(fake_mae_st(depth=3), tmp_path))


def test_unrecognised_block_key_is_not_silently_dropped(tmp_path: Path) -> None:
    raw = fake_videomae()
    raw["model"]["encoder.blocks.0.attn.rel_pos_h"] = torch.zeros(3, 16)
    with pytest.raises(CheckpointError, match=r"'blocks\.0\.attn\.rel_pos_h'"):
        load_pretrained(tiny(), save(raw, tmp_path))


def test_missing_final_norm_fails_unless_explicitly_allowed(tmp_path: Path) -> None:
    raw = fake_videomae()
    del raw["model"]["encoder.norm.weight"], raw["model"]["encoder.norm.bias"]
    path = save(raw, tmp_path)
    with pytest.raises(CheckpointError, match=r"'norm\.weight' would stay uninitialised"):
        load_pretrained(tiny(pos_embed="per_frame"), path)
    encoder = tiny(pos_embed="per_frame")
    before = encoder.norm.weight.detach().clone()
    report = load_pretrained(encoder, path, allow_missing=["norm.weight", "norm.bias"])
    assert report.missing == ["norm.weight", "norm.bias"]
    assert torch.equal(encoder.norm.weight.detach(), before)


def test_odd_temporal_slot_count_is_refused(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"pos_embed_temporal.*T even"):
        load_pretrained(tiny(), save(fake_mae_st(slots=7), tmp_path))


def test_undetectable_checkpoint_lists_the_formats(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="cannot detect the checkpoint format.*mae_st"):
        load_pretrained(tiny(), save({"model": {"fc.weight": torch.zeros(2, 2)}}, tmp_path))
