"""The class token option (issue 14, item 8): kept as an extra attending token, or dropped.

MAE_st pretrains with ``cls_embed`` on: ``cls_token`` + ``pos_embed_class`` is prepended to
the patch tokens and attends with them (``models_mae.forward_encoder``).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from backbone_fakes import fake_mae, fake_mae_st, fake_mvd, fake_videomae

from geovit.backbones import CheckpointError, VideoViT, load_pretrained

DIM = 32


def tiny(**kwargs: object) -> VideoViT:
    torch.manual_seed(0)
    return VideoViT(embed_dim=DIM, depth=2, num_heads=2, **kwargs)  # type: ignore[arg-type]


def images(seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(2, 3, 32, 48, generator=gen), torch.rand(2, 3, 32, 48, generator=gen)


def save(obj: object, tmp_path: Path) -> Path:
    path = tmp_path / "ckpt.pth"
    torch.save(obj, path)
    return path


def test_default_has_no_class_token() -> None:
    model = tiny()
    assert model.cls_token is None and model.num_prefix_tokens == 0
    assert "cls_token" not in model.state_dict()


def test_class_token_leads_the_sequence_and_is_not_returned() -> None:
    model = tiny(cls_token=True).eval()
    a, b = images()
    tokens, h, w = model._tokens(a, b)
    assert tokens.shape == (2, 1 + 2 * h * w, DIM)
    assert torch.equal(tokens[:, 0], model.cls_token[0].expand(2, DIM))
    with torch.no_grad():
        out = model(a, b)
        feats = model.forward_intermediates(a, b, indices=[0, 1])
    assert out.shape == (2, DIM, 2, 3) and torch.equal(feats[-1], out)


def test_class_token_attends_with_the_patch_tokens() -> None:
    """Changing only the class token changes the source features (it is in the attention)."""
    model = tiny(cls_token=True).eval()
    a, b = images()
    with torch.no_grad():
        before = model(a, b)
        model.cls_token.add_(torch.randn(1, 1, DIM, generator=torch.Generator().manual_seed(3)))
        assert not torch.allclose(model(a, b), before, atol=1e-4)


def test_the_token_is_the_only_addition_to_the_sequence() -> None:
    """Same weights: the token encoder's sequence is the default one with the token in front,
    and its features differ from the default encoder's only because the token attends."""
    with_token, plain = tiny(cls_token=True).eval(), tiny().eval()
    plain.load_state_dict({k: v for k, v in with_token.state_dict().items() if k != "cls_token"})
    a, b = images()
    with torch.no_grad():
        t_with, _, _ = with_token._tokens(a, b)
        t_plain, _, _ = plain._tokens(a, b)
        assert torch.equal(t_with[:, 1:], t_plain)
        assert not torch.allclose(with_token(a, b), plain(a, b), atol=1e-4)


def test_mae_st_class_token_is_loaded_with_its_position_folded_in(tmp_path: Path) -> None:
    raw = fake_mae_st()
    encoder = tiny(cls_token=True)
    report = load_pretrained(encoder, save(raw, tmp_path))
    sd = raw["model_state"]
    torch.testing.assert_close(encoder.cls_token.data, sd["cls_token"] + sd["pos_embed_class"])
    assert {"cls_token", "pos_embed_class"} <= set(report.used)
    assert not {"cls_token", "pos_embed_class"} & set(report.dropped)
    assert "cls_token = cls_token + pos_embed_class (position folded in)" in report.notes


def test_default_encoder_drops_and_reports_the_class_token(tmp_path: Path) -> None:
    report = load_pretrained(tiny(), save(fake_mae_st(), tmp_path))
    assert {"cls_token", "pos_embed_class"} <= set(report.dropped)
    assert not {"cls_token", "pos_embed_class"} & set(report.used)
    assert any("dropped: the encoder is built with cls_token=False" in n for n in report.notes)


def test_image_mae_class_token_gets_the_cls_row(tmp_path: Path) -> None:
    raw = fake_mae()
    raw["model"]["pos_embed"][:, 0] = 0.5  # a non-zero cls row, to see it folded in
    encoder = tiny(cls_token=True)
    load_pretrained(encoder, save(raw, tmp_path))
    torch.testing.assert_close(encoder.cls_token.data, raw["model"]["cls_token"] + 0.5)


def test_mvd_class_token_has_no_position_embedding(tmp_path: Path) -> None:
    raw = fake_mvd(cls=True)
    encoder = tiny(cls_token=True, pos_embed="per_frame")
    load_pretrained(encoder, save(raw, tmp_path))
    assert torch.equal(encoder.cls_token.data, raw["model"]["cls_token"])


def test_class_token_encoder_refuses_a_checkpoint_without_one(tmp_path: Path) -> None:
    path = save(fake_videomae(), tmp_path)
    with pytest.raises(CheckpointError, match=r"'cls_token' would stay uninitialised"):
        load_pretrained(tiny(cls_token=True, pos_embed="per_frame"), path)
    report = load_pretrained(
        tiny(cls_token=True, pos_embed="per_frame"), path, allow_missing=["cls_token"]
    )
    assert report.missing == ["cls_token"]
