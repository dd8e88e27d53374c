"""Loading synthetic checkpoints of all six formats: every encoder tensor vs its source."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from backbone_fakes import FAKES, fake_hf_videomae, fake_mae_st
from torch import Tensor

from geovit.backbones import VideoViT, load_pretrained
from geovit.backbones.pos_embed import resample_spatial, sinusoid_table

DIM, DEPTH = 32, 2
IMAGENET = ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225))
#: formats whose checkpoints hold a joint (frame x position) table: per-frame encoders
JOINT = ("videomae", "hf_videomae", "umt", "mvd")


def tiny(**kwargs: object) -> VideoViT:
    return VideoViT(embed_dim=DIM, depth=DEPTH, num_heads=2, **kwargs)  # type: ignore[arg-type]


def tiny_for(fmt: str, **kwargs: object) -> VideoViT:
    """The encoder a config builds for ``fmt`` (per-frame tables for joint formats)."""
    return tiny(pos_embed="per_frame" if fmt in JOINT else "separable", **kwargs)


def inner(raw: dict) -> dict[str, Tensor]:
    for key in ("model_state", "model", "module"):
        if key in raw:
            return raw[key]
    return raw


def save(obj: object, tmp_path: Path, name: str = "ckpt.pth") -> Path:
    path = tmp_path / name
    torch.save(obj, path)
    return path


def block_sources(fmt: str, sd: dict[str, Tensor], i: int) -> dict[str, Tensor]:
    """Expected VideoViT block tensors, written out from each format's own key names."""
    if fmt == "hf_videomae":
        b = f"videomae.encoder.layer.{i}."
        a = b + "attention.attention."
        zeros = torch.zeros(DIM)
        return {
            "norm1.weight": sd[b + "layernorm_before.weight"],
            "norm1.bias": sd[b + "layernorm_before.bias"],
            "attn.qkv.weight": torch.cat(
                [sd[a + f"{n}.weight"] for n in ("query", "key", "value")]
            ),
            "attn.qkv.bias": torch.cat([sd[a + "q_bias"], zeros, sd[a + "v_bias"]]),
            "attn.proj.weight": sd[b + "attention.output.dense.weight"],
            "attn.proj.bias": sd[b + "attention.output.dense.bias"],
            "norm2.weight": sd[b + "layernorm_after.weight"],
            "norm2.bias": sd[b + "layernorm_after.bias"],
            "mlp.fc1.weight": sd[b + "intermediate.dense.weight"],
            "mlp.fc1.bias": sd[b + "intermediate.dense.bias"],
            "mlp.fc2.weight": sd[b + "output.dense.weight"],
            "mlp.fc2.bias": sd[b + "output.dense.bias"],
        }
    b = ("encoder." if fmt in ("videomae", "umt") else "") + f"blocks.{i}."
    same = ["norm1", "norm2", "attn.proj", "mlp.fc1", "mlp.fc2"]
    out = {f"{n}.{p}": sd[b + f"{n}.{p}"] for n in same for p in ("weight", "bias")}
    if fmt == "mae_st":
        out["attn.qkv.weight"] = torch.cat([sd[b + f"attn.{n}.weight"] for n in "qkv"])
        out["attn.qkv.bias"] = torch.cat([sd[b + f"attn.{n}.bias"] for n in "qkv"])
    elif fmt == "mae":
        out["attn.qkv.weight"], out["attn.qkv.bias"] = (
            sd[b + "attn.qkv.weight"],
            sd[b + "attn.qkv.bias"],
        )
    else:
        out["attn.qkv.weight"] = sd[b + "attn.qkv.weight"]
        out["attn.qkv.bias"] = torch.cat(
            [sd[b + "attn.q_bias"], torch.zeros(DIM), sd[b + "attn.v_bias"]]
        )
    return out


def per_half_means(table: Tensor, slots: int = 8) -> Tensor:
    """The paper's rule per position: source = mean of the first half of the slots, target =
    mean of the second half. ``(2, 196, C)``."""
    joint = table.double().reshape(slots, 196, DIM)
    return torch.stack([joint[: slots // 2].mean(0), joint[slots // 2 :].mean(0)]).float()


def expected_embeddings(fmt: str, sd: dict[str, Tensor]) -> dict[str, Tensor]:
    pre = {"videomae": "encoder.", "umt": "encoder.", "hf_videomae": "videomae."}.get(fmt, "")
    kernel_key = (
        "videomae.embeddings.patch_embeddings.projection"
        if fmt == "hf_videomae"
        else f"{pre}patch_embed.proj"
    )
    kernel = sd[kernel_key + ".weight"]
    out = {
        "patch_embed.weight": kernel if kernel.ndim == 4 else kernel.sum(2),
        "patch_embed.bias": sd[kernel_key + ".bias"],
    }
    if fmt == "mae_st":
        slots = sd["pos_embed_temporal"]
        out["pos_embed_spatial"] = sd["pos_embed_spatial"]
        out["pos_embed_temporal"] = torch.stack([slots[0, :4].mean(0), slots[0, 4:].mean(0)])[None]
    elif fmt == "mae":
        out["pos_embed_spatial"], out["pos_embed_temporal"] = (
            sd["pos_embed"][:, 1:],
            torch.zeros(1, 2, DIM),
        )
    else:
        table = sd["pos_embed"] if fmt == "mvd" else sinusoid_table(1568, DIM)
        out["pos_embed_frames"] = per_half_means(table)
    norm = "videomae.layernorm" if fmt == "hf_videomae" else f"{pre}norm"
    out["norm.weight"], out["norm.bias"] = sd[norm + ".weight"], sd[norm + ".bias"]
    mean, std = ((0.45,) * 3, (0.225,) * 3) if fmt == "mae_st" else IMAGENET
    out["pixel_mean"] = torch.tensor(mean).reshape(1, 3, 1, 1)
    out["pixel_std"] = torch.tensor(std).reshape(1, 3, 1, 1)
    for i in range(DEPTH):
        out.update({f"blocks.{i}.{k}": v for k, v in block_sources(fmt, sd, i).items()})
    return out


@pytest.mark.parametrize("fmt", list(FAKES))
@pytest.mark.parametrize("given", ["auto", "explicit"])
def test_every_encoder_tensor_matches_its_source(fmt: str, given: str, tmp_path: Path) -> None:
    raw = FAKES[fmt]()
    encoder = tiny_for(fmt)
    report = load_pretrained(
        encoder, save(raw, tmp_path), format="auto" if given == "auto" else fmt
    )
    assert report.format == fmt and report.detected == (given == "auto")
    expected = expected_embeddings(fmt, inner(raw))
    state = encoder.state_dict()
    assert set(expected) == set(state)
    for key, value in expected.items():
        torch.testing.assert_close(state[key], value, rtol=1e-6, atol=1e-6, msg=key)
    assert report.missing == []
    assert set(report.used).isdisjoint(report.dropped)
    assert set(report.used) | set(report.dropped) == set(inner(raw))


@pytest.mark.parametrize(
    ("fmt", "dropped"),
    [
        ("mae_st", {"cls_token", "pos_embed_class", "mask_token", "decoder_pred.weight"}),
        ("videomae", {"mask_token", "encoder_to_decoder.weight", "decoder.head.weight"}),
        ("hf_videomae", {"mask_token", "decoder.decoder_layers.0.layernorm_before.weight"}),
        ("umt", {"encoder.clip_decoder.0.head.weight"}),
        ("mvd", {"mask_token_img", "decoder_vid.head.weight", "pos_embed_img"}),
        ("mae", {"cls_token", "mask_token", "decoder_pos_embed"}),
    ],
)
def test_report_names_dropped_source_keys(fmt: str, dropped: set[str], tmp_path: Path) -> None:
    report = load_pretrained(tiny_for(fmt), save(FAKES[fmt](), tmp_path))
    assert dropped <= set(report.dropped)
    assert not any(k.startswith(("blocks.", "encoder.blocks.")) for k in report.dropped)
    assert "format 'auto'" not in report.summary() and f"format {fmt!r}" in report.summary()


def test_tubelet_kernel_on_repeated_frame_equals_summed_2d_kernel(tmp_path: Path) -> None:
    raw = FAKES["videomae"]()
    encoder = tiny_for("videomae")
    load_pretrained(encoder, save(raw, tmp_path))
    kernel, bias = (
        raw["model"]["encoder.patch_embed.proj.weight"],
        raw["model"]["encoder.patch_embed.proj.bias"],
    )
    frame = torch.randn(2, 3, 32, 48, generator=torch.Generator().manual_seed(9))
    clip = frame[:, :, None].expand(2, 3, 2, 32, 48)  # the frame repeated t=2 times
    video = F.conv3d(clip, kernel, bias, stride=(2, 16, 16))[:, :, 0]  # (B, C, 2, 3)
    torch.testing.assert_close(encoder.patch_embed(frame), video, rtol=1e-5, atol=1e-5)


def test_stored_spatial_table_is_resampled_to_the_encoder_grid(tmp_path: Path) -> None:
    raw = fake_mae_st(grid=16)
    encoder = tiny(pretrain_grid=(14, 14))
    report = load_pretrained(encoder, save(raw, tmp_path))
    stored = raw["model_state"]["pos_embed_spatial"]
    torch.testing.assert_close(
        encoder.pos_embed_spatial.data, resample_spatial(stored, (16, 16), (14, 14))
    )
    assert (
        "pos_embed_spatial",
        (1, 256, DIM),
        (1, 196, DIM),
        "bicubic (16, 16) -> (14, 14)",
    ) in report.resized


def test_hf_plain_model_with_fc_norm(tmp_path: Path) -> None:
    raw = fake_hf_videomae(wrapped=False)
    raw["fc_norm.weight"], raw["fc_norm.bias"] = (
        raw.pop("layernorm.weight"),
        raw.pop("layernorm.bias"),
    )
    encoder = tiny_for("hf_videomae")
    report = load_pretrained(encoder, save(raw, tmp_path))
    assert report.format == "hf_videomae"
    torch.testing.assert_close(encoder.norm.weight.data, raw["fc_norm.weight"])
    assert any("fc_norm" in n for n in report.notes)


def test_mvd_table_also_fits_a_separable_encoder_exactly(tmp_path: Path) -> None:
    """MVD's temporal and spatial codes use disjoint channels: spatial + temporal is exact."""
    raw = FAKES["mvd"]()
    encoder = tiny()
    report = load_pretrained(encoder, save(raw, tmp_path))
    joint = raw["model"]["pos_embed"].reshape(8, 196, DIM)
    source = encoder.pos_embed_spatial.data[0] + encoder.pos_embed_temporal.data[0, 0]
    target = encoder.pos_embed_spatial.data[0] + encoder.pos_embed_temporal.data[0, 1]
    torch.testing.assert_close(source, joint[:4].mean(0), rtol=0, atol=1e-6)
    torch.testing.assert_close(target, joint[4:].mean(0), rtol=0, atol=1e-6)
    assert report.pos_embed_residual is not None and report.pos_embed_residual < 1e-6


def test_regenerated_videomae_table_is_reported(tmp_path: Path) -> None:
    report = load_pretrained(tiny_for("videomae"), save(FAKES["videomae"](), tmp_path))
    assert any("1D sinusoid" in r and "8x14x14 = 1568" in r for r in report.regenerated)


def test_layer_scale_is_folded_into_the_preceding_linear(tmp_path: Path) -> None:
    raw = FAKES["videomae"]()
    sd = raw["model"]
    gen = torch.Generator().manual_seed(3)
    for i in range(DEPTH):
        sd[f"encoder.blocks.{i}.gamma_1"] = torch.rand(DIM, generator=gen)
        sd[f"encoder.blocks.{i}.gamma_2"] = torch.rand(DIM, generator=gen)
    encoder = tiny_for("videomae")
    report = load_pretrained(encoder, save(raw, tmp_path))
    block = encoder.blocks[1]
    g1, g2 = sd["encoder.blocks.1.gamma_1"], sd["encoder.blocks.1.gamma_2"]
    x = torch.randn(5, DIM, generator=gen)
    reference = g1 * (
        x @ sd["encoder.blocks.1.attn.proj.weight"].T + sd["encoder.blocks.1.attn.proj.bias"]
    )
    torch.testing.assert_close(block.attn.proj(x), reference)
    reference = g2 * F.linear(
        torch.randn(5, 4 * DIM, generator=gen.manual_seed(4)),
        sd["encoder.blocks.1.mlp.fc2.weight"],
        sd["encoder.blocks.1.mlp.fc2.bias"],
    )
    torch.testing.assert_close(
        block.mlp.fc2(torch.randn(5, 4 * DIM, generator=gen.manual_seed(4))), reference
    )
    assert "encoder.blocks.1.gamma_2" in report.used
    assert any("layer-scale" in n for n in report.notes)
