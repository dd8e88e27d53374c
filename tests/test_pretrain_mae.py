"""MAE_st objective: masking, the loss, norm_pix targets, visible-only encoding, pictures."""

from __future__ import annotations

import pytest
import torch

from geovit.backbones import VideoViT
from geovit.backbones.formats.common import MAE_ST_MEAN, MAE_ST_STD
from geovit.pretrain import MaskedVideoAutoencoder, masked_mse, patchify, random_mask, unpatchify

P = 8  # patch
GRID = (4, 4)


def tiny(
    *, frames: int = 4, tubelet: int = 2, cls: bool = True, **kwargs
) -> MaskedVideoAutoencoder:
    torch.manual_seed(0)
    encoder = VideoViT(
        embed_dim=32, depth=2, num_heads=2, patch_size=P, pretrain_grid=GRID, cls_token=cls,
        pixel_mean=MAE_ST_MEAN, pixel_std=MAE_ST_STD,
    )  # fmt: skip
    return MaskedVideoAutoencoder(
        encoder=encoder, frames=frames, tubelet=tubelet, decoder_embed_dim=16,
        decoder_depth=1, decoder_num_heads=2, **kwargs,
    )  # fmt: skip


def test_random_mask_counts_and_reproducible() -> None:
    make = lambda seed: random_mask(  # noqa: E731
        3, 2, 16, mask_ratio=0.75, generator=torch.Generator().manual_seed(seed)
    )
    a, b, c = make(1), make(1), make(2)
    assert a.ids_keep.shape == (3, 8)  # int(32 * 0.25)
    assert a.mask.sum(dim=1).tolist() == [24.0, 24.0, 24.0]
    for row, keep in zip(a.mask, a.ids_keep, strict=True):
        assert sorted(keep.tolist()) == torch.nonzero(row == 0).flatten().tolist()
    assert torch.equal(a.ids_keep, b.ids_keep) and torch.equal(a.mask, b.mask)
    assert not torch.equal(a.mask, c.mask)
    assert not torch.equal(a.mask[0], a.mask[1])  # per sample


def test_random_mask_per_slot_ratios() -> None:
    gen = torch.Generator().manual_seed(0)
    m = random_mask(4, 3, 16, mask_ratios=[0.0, 0.75, 0.95], generator=gen)
    per_slot = m.mask.reshape(4, 3, 16).sum(dim=2)  # masked tokens per slot
    assert per_slot.tolist() == [[0.0, 12.0, 16.0]] * 4  # int(16*0.25)=4 kept, int(16*0.05)=0
    assert m.ids_keep.shape == (4, 16 + 4)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"frames": 3, "tubelet": 2}, "multiple of tubelet"),
        ({"mask_ratios": [0.5]}, "one ratio per slot"),
        ({"mask_ratio": 1.0}, "mask_ratio must be in"),
        ({"mask_ratios": [1.0, 1.0]}, "at least one slot"),
        ({"pos_init": "zeros"}, "pos_init must be"),
        ({"pred_frames": 3}, "pred_frames=3 must be a multiple of the 2 temporal slots"),
        ({"pred_frames": 1}, "between 2 and frames=4"),
    ],
)
def test_bad_options_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        tiny(**kwargs)


def test_loss_counts_masked_tokens_only() -> None:
    torch.manual_seed(0)
    pred, target = torch.randn(2, 6, 5), torch.randn(2, 6, 5)
    mask = torch.tensor([[1, 0, 1, 0, 0, 1], [0, 1, 1, 0, 0, 0]], dtype=torch.float32)
    loss = masked_mse(pred, target, mask)
    changed = target.clone()
    changed[0, 1] += 100.0  # a visible token
    assert torch.equal(masked_mse(pred, changed, mask), loss)
    changed[0, 2] += 1.0  # a masked token
    assert masked_mse(pred, changed, mask) != loss
    expected = sum(((pred[b, t] - target[b, t]) ** 2).mean() for b, t in mask.nonzero()) / 5
    torch.testing.assert_close(loss, expected)


def test_norm_pix_target_and_loss_against_a_direct_computation() -> None:
    model = tiny(frames=4, tubelet=2, mask_ratio=0.5)
    clip = torch.rand(2, 4, 3, 32, 32)
    out = model(clip, generator=torch.Generator().manual_seed(3))
    x = (clip - torch.tensor(MAE_ST_MEAN).view(3, 1, 1)) / torch.tensor(MAE_ST_STD).view(3, 1, 1)
    b, s, y, xx = 1, 1, 2, 3  # one token: sample 1, slot 1, grid row 2, column 3
    token = s * 16 + y * 4 + xx
    cube = x[b, s * 2 : s * 2 + 2, :, y * P : (y + 1) * P, xx * P : (xx + 1) * P]  # (u,3,p,p)
    pixels = cube.permute(0, 2, 3, 1).reshape(-1)  # (u, row, col, channel), mae_st's order
    want = (pixels - pixels.mean()) / (pixels.var() + 1e-6).sqrt()
    torch.testing.assert_close(out.target[b, token], want)
    per_token = ((out.pred - out.target) ** 2).mean(-1)
    masked = out.mask.mask.bool()
    torch.testing.assert_close(out.loss, per_token[masked].mean())
    assert int(masked.sum()) == 2 * 16  # half of 2 x 32 tokens


def test_patchify_round_trip() -> None:
    clip = torch.rand(2, 4, 3, 16, 24)
    tokens = patchify(clip, 8, 2)
    assert tokens.shape == (2, 2 * 2 * 3, 2 * 8 * 8 * 3)
    assert torch.equal(unpatchify(tokens, 8, 2, (2, 3)), clip)


@pytest.mark.parametrize("cls", [True, False])
def test_encoder_runs_visible_tokens_only(cls: bool) -> None:
    model = tiny(frames=4, tubelet=2, cls=cls, mask_ratio=0.75)
    seen: list[int] = []
    model.encoder.blocks[0].register_forward_pre_hook(lambda _m, a: seen.append(a[0].shape[1]))
    model(torch.rand(3, 4, 3, 32, 32))
    assert seen == [int(32 * 0.25) + int(cls)]


def test_encode_tokens_is_the_forward_block_loop() -> None:
    torch.manual_seed(0)
    enc = VideoViT(embed_dim=32, depth=2, num_heads=2, patch_size=8, cls_token=True)
    a, b = torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32)
    tokens, h, w = enc._tokens(a, b)
    out = enc.encode_tokens(tokens)[:, 1 : 1 + h * w]  # source tokens after the final norm
    torch.testing.assert_close(out.transpose(1, 2).reshape(1, 32, h, w), enc(a, b))
    with pytest.raises(ValueError, match="encode_tokens expects"):
        enc.encode_tokens(torch.zeros(1, 4, 16))


def test_masking_is_reproducible_from_the_generator() -> None:
    model = tiny()
    clip = torch.rand(2, 4, 3, 32, 32)
    one = model(clip, generator=torch.Generator().manual_seed(5))
    two = model(clip, generator=torch.Generator().manual_seed(5))
    assert torch.equal(one.loss, two.loss) and torch.equal(one.mask.mask, two.mask.mask)


def test_reconstruction_pictures() -> None:
    model = tiny(mask_ratio=0.75)
    clip = torch.rand(1, 4, 3, 32, 32)
    out = model(clip, generator=torch.Generator().manual_seed(0))
    masked, recon = model.reconstruction(clip, out)
    shown = unpatchify(
        (1 - out.mask.mask)[..., None].expand(-1, -1, 2 * P * P * 3), P, 2, GRID
    ).bool()
    assert torch.equal(masked[shown], clip[shown]) and torch.all(masked[~shown] == 0.5)
    assert torch.equal(recon[shown], clip[shown])
    # a perfect norm_pix prediction un-normalises (true per-token mean/var) to the input
    perfect = type(out)(loss=out.loss, pred=out.target, target=out.target, mean=out.mean,
                        var=out.var, mask=out.mask)  # fmt: skip
    _, exact = model.reconstruction(clip, perfect)
    torch.testing.assert_close(exact, clip, atol=1e-5, rtol=0)


def test_wrong_clip_size_is_refused() -> None:
    with pytest.raises(ValueError, match="pretrain_grid"):
        tiny()(torch.rand(1, 4, 3, 48, 32))


def test_sincos_pos_init_is_maes_2d_table() -> None:
    """Encoder and decoder spatial tables start as MAE's 2D sin-cos code (x channels first),
    which is also the spatial part of MVD's 3D table; trunc_normal keeps MAE_st's start."""
    from geovit.backbones.pos_embed import mvd_sincos_table, sincos_1d

    mae = tiny(pos_init="sincos")
    h, w = GRID
    table = mae.encoder.pos_embed_spatial[0].detach()  # (h*w, 32)
    x, y = 3, 1  # a token off the diagonal: x and y codes differ
    row = table[y * w + x]
    expect = torch.cat([sincos_1d(16, torch.tensor([x])), sincos_1d(16, torch.tensor([y]))], 1)
    torch.testing.assert_close(row, expect[0].float())
    assert mae.decoder_pos_embed_spatial.shape[-1] == 16
    torch.testing.assert_close(
        mae.decoder_pos_embed_spatial[0, y * w + x, :8].detach(),
        sincos_1d(8, torch.tensor([x]))[0].float(),
    )
    mvd = mvd_sincos_table(2, h, w, 64)[0, : h * w, 16:]  # MVD: D/4 temporal, then 2D code
    from geovit.backbones.pos_embed import sincos_2d

    torch.testing.assert_close(sincos_2d(h, w, 48).float(), mvd)
    plain = tiny()
    assert plain.encoder.pos_embed_spatial.std().item() < 0.05  # trunc-normal 0.02


def test_pred_frames_predicts_mae_sts_frames_only() -> None:
    """mae_st's pred_t_dim: 4-frame clips, tubelet 2, 2 frames predicted = frames 0 and 3
    (``linspace(0, 3, 2)``), one per token; the loss is the masked MSE against exactly them."""
    mae = tiny(pred_frames=2, mask_ratio=0.5).eval()
    assert mae.pred_index.tolist() == [0, 3] and mae.pred_tubelet == 1
    assert mae.decoder_pred.out_features == 1 * P * P * 3
    clip = torch.rand(2, 4, 3, GRID[0] * P, GRID[1] * P, generator=torch.Generator().manual_seed(3))
    out = mae(clip, generator=torch.Generator().manual_seed(0))
    chosen = mae.normalise(clip)[:, [0, 3]]  # (B, 2, 3, H, W)
    target = patchify(chosen, P, 1)
    target = (target - target.mean(-1, keepdim=True)) / (target.var(-1, keepdim=True) + 1e-6) ** 0.5
    torch.testing.assert_close(out.target, target)
    per_token = (out.pred - target).pow(2).mean(-1)
    torch.testing.assert_close(out.loss, (per_token * out.mask.mask).sum() / out.mask.mask.sum())
    masked, recon = mae.reconstruction(clip, out)
    assert masked.shape == recon.shape == (2, 2, 3, GRID[0] * P, GRID[1] * P)
    keep = out.mask.mask[0].reshape(2, *GRID) == 0  # slot, row, column visible
    slot, row, col = (int(i) for i in torch.nonzero(keep)[0])
    cell = (slice(row * P, (row + 1) * P), slice(col * P, (col + 1) * P))
    torch.testing.assert_close(recon[0, slot, :, cell[0], cell[1]],
                               clip[0, [0, 3][slot], :, cell[0], cell[1]])  # fmt: skip
