"""Tests for geovit.losses: weights, masking, magnitude cap, empty masks, channel counts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from geovit.losses import SequenceLoss, loss_mask, masked_l1, sequence_loss, sequence_weights


@pytest.mark.parametrize("num_predictions", list(range(1, 13)))
def test_weights_are_gamma_to_the_remaining_steps(num_predictions: int) -> None:
    gamma = 0.9
    weights = sequence_weights(num_predictions, gamma)
    assert weights == [gamma ** (num_predictions - t) for t in range(1, num_predictions + 1)]
    assert weights[-1] == 1.0


@pytest.mark.parametrize("num_predictions", [1, 2, 6, 12])
def test_loss_is_weighted_sum_of_step_errors(num_predictions: int) -> None:
    # Prediction t is off by exactly t px everywhere, so its masked L1 is t and
    # the loss is sum_t gamma^(T-t) * t; the gradient of step t sums to gamma^(T-t).
    gamma = 0.8
    target = torch.zeros(2, 2, 3, 4)
    valid = torch.ones(2, 3, 4, dtype=torch.bool)
    predictions = [
        torch.full_like(target, float(t), requires_grad=True) for t in range(1, num_predictions + 1)
    ]
    loss = sequence_loss(predictions, target, valid, gamma=gamma)
    expected = sum(gamma ** (num_predictions - t) * t for t in range(1, num_predictions + 1))
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    loss.backward()
    for t, prediction in enumerate(predictions, start=1):
        assert prediction.grad.sum().item() == pytest.approx(gamma ** (num_predictions - t))


def test_hand_example_valid_and_all_normalization() -> None:
    # Valid errors 1, 2 (x) and 3, 0 (y); the third pixel is invalid with a huge error.
    target = torch.zeros(1, 2, 1, 3)
    pred = torch.tensor([[[[1.0, 2.0, 1e6]], [[3.0, 0.0, 1e6]]]])  # (1,2,1,3)
    valid = torch.tensor([[[True, True, False]]])  # (1,1,3)
    assert sequence_loss([pred], target, valid).item() == 1.5  # 6 / (2 pixels * 2 ch)
    # RAFT's all-pixel mean: the invalid pixel contributes 0 but counts: 6 / 6.
    assert sequence_loss([pred], target, valid, normalization="all").item() == 1.0


def test_sparse_batch_exact_values_for_both_normalisations() -> None:
    """KITTI-like sparse batch: image 0 has 1 of 4 valid pixels, image 1 has 3 of 4.

    Final prediction: valid |errors| sum to 4 + 4 = 8 over 4 valid pixels x 2 channels, so
    "valid" gives 8 / 8 = 1 and "all" (RAFT, unimatch: mean(valid * |g - y|) over 2 x 2 x 4
    entries) gives 8 / 16 = 0.5. The first prediction doubles every error (2 and 1), and
    gamma 0.5 weighs it by 0.5: 0.5 * 2 + 1 = 2 and 0.5 * 1 + 0.5 = 1.
    """
    target = torch.zeros(2, 2, 1, 4)
    final = torch.full((2, 2, 1, 4), 100.0)  # invalid pixels: huge errors that must not count
    final[0, :, 0, 1] = torch.tensor([2.0, -2.0])  # the only valid pixel of image 0
    final[1, :, 0, 0] = torch.tensor([1.0, 0.0])
    final[1, :, 0, 2] = torch.tensor([0.0, -1.0])
    final[1, :, 0, 3] = torch.tensor([1.0, 1.0])
    valid = torch.tensor([[[False, True, False, False]], [[True, False, True, True]]])
    predictions = [2 * final, final]
    options = {"gamma": 0.5, "max_magnitude": None}
    assert sequence_loss(predictions, target, valid, **options).item() == 2.0
    assert sequence_loss(predictions, target, valid, normalization="all", **options).item() == 1.0
    # RAFT's formula, written out: sum_t gamma^(T-t) * mean(valid[:, None] * |g_t - y|)
    mask = valid[:, None].numpy()
    weighted = zip((0.5, 1.0), predictions, strict=True)
    raft = sum(w * (mask * np.abs(p.numpy())).mean() for w, p in weighted)
    assert raft == 1.0


def test_invalid_pixels_with_huge_error_do_not_change_loss() -> None:
    generator = torch.Generator().manual_seed(0)
    target = torch.randn(2, 2, 8, 8, generator=generator)
    pred = target + torch.randn(2, 2, 8, 8, generator=generator)
    valid = torch.rand(2, 8, 8, generator=generator) > 0.4
    corrupted = torch.where(valid[:, None], pred, torch.full_like(pred, 1e7))
    reference = sequence_loss([pred, pred], target, valid)
    assert sequence_loss([corrupted, corrupted], target, valid).item() == reference.item()


def test_magnitude_cap_drops_pixels_at_or_above_threshold() -> None:
    # Target magnitudes 500 (dropped), exactly 400 (dropped: RAFT keeps only mag < max),
    # 5 (kept); every prediction is off by (1, 0), so the loss is 0.5 per kept pixel.
    target = torch.tensor([[[[300.0, 240.0, 3.0]], [[400.0, 320.0, 4.0]]]])  # (1,2,1,3)
    pred = target + torch.tensor([1.0, 0.0]).view(1, 2, 1, 1)
    valid = torch.ones(1, 1, 3, dtype=torch.bool)
    mask = loss_mask(target, valid, max_magnitude=400.0)
    assert mask.flatten().tolist() == [False, False, True]
    assert sequence_loss([pred], target, valid, max_magnitude=400.0).item() == 0.5
    assert sequence_loss([pred], target, valid, max_magnitude=None).item() == 0.5
    # With the cap lowered below 5 px nothing is left: a zero, not NaN.
    assert sequence_loss([pred + 1.0], target, valid, max_magnitude=4.0).item() == 0.0
    # Only the kept pixel's error matters: change the dropped pixels' error.
    pred_far = pred.clone()
    pred_far[..., :2] += 50.0
    assert sequence_loss([pred_far], target, valid).item() == 0.5


def test_no_valid_pixel_gives_zero_with_finite_gradient() -> None:
    target = torch.full((2, 2, 4, 4), float("nan"))
    pred = torch.full((2, 2, 4, 4), float("inf"), requires_grad=True)
    valid = torch.zeros(2, 4, 4, dtype=torch.bool)
    loss = sequence_loss([pred, pred * 1.0], target, valid)
    assert loss.item() == 0.0
    assert loss.requires_grad
    loss.backward()
    assert torch.equal(pred.grad, torch.zeros_like(pred))


def test_non_finite_target_is_treated_as_invalid() -> None:
    target = torch.zeros(1, 1, 2, 2)
    target[0, 0, 0, 0] = float("nan")
    target[0, 0, 0, 1] = float("inf")
    pred = torch.full((1, 1, 2, 2), 2.0, requires_grad=True)
    valid = torch.ones(1, 2, 2, dtype=torch.bool)
    loss = sequence_loss([pred], target, valid, max_magnitude=None)
    assert loss.item() == 2.0
    loss.backward()
    assert pred.grad.flatten().tolist() == [0.0, 0.0, 0.5, 0.5]


@pytest.mark.parametrize("channels", [1, 2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_matches_numpy_for_any_channel_count(channels: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    target = rng.normal(scale=200.0, size=(3, channels, 5, 7))
    preds = [target + rng.normal(size=target.shape) * k for k in (3.0, 1.0, 0.5)]
    valid = rng.random((3, 1, 5, 7)) > 0.3
    gamma, cap = 0.85, 300.0
    keep = valid & (np.linalg.norm(target, axis=1, keepdims=True) < cap)  # (B,1,H,W)
    expected = sum(
        gamma ** (2 - i) * (np.abs(p - target) * keep).sum() / (keep.sum() * channels)
        for i, p in enumerate(preds)
    )
    loss = sequence_loss(
        [torch.from_numpy(p) for p in preds],
        torch.from_numpy(target),
        torch.from_numpy(valid),
        gamma=gamma,
        max_magnitude=cap,
    )
    assert loss.dtype == torch.float64
    assert loss.item() == pytest.approx(expected, rel=1e-12)


def test_valid_with_channel_axis_equals_without() -> None:
    generator = torch.Generator().manual_seed(3)
    target = torch.randn(2, 2, 6, 6, generator=generator)
    pred = torch.randn(2, 2, 6, 6, generator=generator)
    valid = torch.rand(2, 6, 6, generator=generator) > 0.5
    assert torch.equal(
        sequence_loss([pred], target, valid), sequence_loss([pred], target, valid[:, None])
    )


def test_half_precision_prediction_sums_in_float32() -> None:
    target = torch.zeros(1, 2, 4, 4)
    pred = torch.full((1, 2, 4, 4), 0.5, dtype=torch.bfloat16)
    loss = masked_l1(pred, target, torch.ones(1, 1, 4, 4, dtype=torch.bool))
    assert loss.dtype == torch.float32
    assert loss.item() == 0.5


def test_module_matches_function() -> None:
    generator = torch.Generator().manual_seed(4)
    target = torch.randn(2, 1, 5, 5, generator=generator)
    preds = [torch.randn(2, 1, 5, 5, generator=generator) for _ in range(3)]
    valid = torch.rand(2, 5, 5, generator=generator) > 0.5
    module = SequenceLoss(gamma=0.7, max_magnitude=None, normalization="all")
    expected = sequence_loss(
        preds, target, valid, gamma=0.7, max_magnitude=None, normalization="all"
    )
    assert torch.equal(module(preds, target, valid), expected)
    assert "gamma=0.7" in repr(module)


def _call(**overrides: object) -> None:
    args: dict[str, object] = {
        "predictions": [torch.zeros(2, 2, 4, 4)],
        "target": torch.zeros(2, 2, 4, 4),
        "valid": torch.ones(2, 4, 4, dtype=torch.bool),
    }
    options = {k: overrides.pop(k) for k in list(overrides) if k not in args}
    args.update(overrides)
    sequence_loss(args["predictions"], args["target"], args["valid"], **options)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"predictions": []}, "empty"),
        ({"predictions": [torch.zeros(2, 2, 4, 4), torch.zeros(2, 2, 4, 5)]}, r"predictions\[1\]"),
        ({"target": torch.zeros(2, 2, 4)}, r"predictions\[0\]"),
        ({"valid": torch.ones(2, 4, 5, dtype=torch.bool)}, r"\(2, 4, 5\)"),
        ({"valid": torch.ones(2, 2, 4, 4, dtype=torch.bool)}, r"\(B,H,W\) or \(B,1,H,W\)"),
        ({"valid": torch.ones(2, 4, 4)}, "bool"),
        ({"gamma": 0.0}, "gamma"),
        ({"max_magnitude": -1.0}, "max_magnitude"),
        ({"normalization": "mean"}, "normalization"),
    ],
)
def test_invalid_inputs_raise(overrides: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _call(**overrides)


@pytest.mark.parametrize(
    "options", [{"gamma": -0.5}, {"max_magnitude": 0.0}, {"normalization": "sum"}]
)
def test_module_rejects_bad_options(options: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        SequenceLoss(**options)  # type: ignore[arg-type]


def test_weights_reject_bad_arguments() -> None:
    with pytest.raises(ValueError, match="num_predictions"):
        sequence_weights(0, 0.9)
    with pytest.raises(ValueError, match="gamma"):
        sequence_weights(3, math.nan)
