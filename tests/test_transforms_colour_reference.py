"""The fast colour ops equal torchvision's, and augmented samples equal the torchvision pipeline.

:mod:`datamodules.transforms.colour_ops` reimplements torchvision's four ``adjust_*`` ops on
channels-last float32 arrays (OpenCV's HSV for the hue). The reference here is torchvision
itself: :class:`TorchvisionJitter` is a ``ColourJitter`` whose jitter is the straightforward
torchvision chain on the full ``(3,H,W)`` tensor (the implementation the fast one replaced,
with its own pair handling), so an augmentor built with it runs the same draws, in the same
order, through torchvision.

Each op must match torchvision to float32 rounding (<= 2e-6 on [0, 1]); an augmented sample
must match the reference sample with every non-image array bit-identical and the images
within one 8-bit level, on no more than 2% of the pixels (a one-level rounding tie flips with
any change of float arithmetic; a systematic error such as flooring would flip ~half).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from test_transforms_realdata import kitti_sample, sintel_sample, things_sample
from torchvision.transforms.v2 import functional as TF

from datamodules.transforms import (
    ColourJitter,
    DepthAugmentor,
    Eraser,
    JitterDraw,
    StereoAugmentor,
    colour_ops,
    flow_augmentor,
)
from geovit.io import read_image

#: largest allowed float difference of one op from torchvision's, on [0, 1] (5e-4 levels)
OP_TOLERANCE = 2e-6
#: largest allowed share of image pixels off by one level (none may be off by more)
MAX_FLIPPED = 0.02


def torchvision_apply(image: np.ndarray, draw: JitterDraw) -> np.ndarray:
    """``draw`` through torchvision's functional ops on the whole image; ``(H,W,3)`` uint8."""
    tensor = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    ops = (TF.adjust_brightness, TF.adjust_contrast, TF.adjust_saturation, TF.adjust_hue)
    values = (draw.brightness, draw.contrast, draw.saturation, draw.hue)
    for index in draw.order:
        if values[index] is not None:
            tensor = ops[index](tensor, values[index])
    out = tensor.mul_(255.0).round_().clamp_(0, 255).to(torch.uint8)
    return np.ascontiguousarray(out.permute(1, 2, 0).numpy())


@dataclasses.dataclass(frozen=True, kw_only=True)
class TorchvisionJitter(ColourJitter):
    """The same draws as :class:`ColourJitter` (its ``draw``), applied by torchvision: per
    image with ``asymmetric_prob``, else one draw on the pair stacked vertically (RAFT)."""

    def __call__(self, image1, image2, rng):
        if rng.random() < self.asymmetric_prob:
            first = torchvision_apply(image1, self.draw(rng))
            return first, torchvision_apply(image2, self.draw(rng))
        stacked = torchvision_apply(np.concatenate([image1, image2], axis=0), self.draw(rng))
        return stacked[: len(image1)], stacked[len(image1) :]


def reference(augmentor):
    """``augmentor`` with its colour jitter applied by torchvision, all else identical."""
    jitter = augmentor.colour
    return dataclasses.replace(augmentor, colour=TorchvisionJitter(**dataclasses.asdict(jitter)))


def assert_images_match(new: np.ndarray, ref: np.ndarray) -> None:
    assert new.shape == ref.shape and new.dtype == ref.dtype == np.uint8
    diff = np.abs(new.astype(np.int16) - ref)
    assert diff.max() <= 1, f"{(diff > 1).sum()} pixels differ by up to {diff.max()} levels"
    assert (diff > 0).mean() <= MAX_FLIPPED, f"{(diff > 0).mean():.3%} of pixels off by one"


def assert_samples_match(new: dict, ref: dict) -> None:
    assert new.keys() == ref.keys()
    for key, value in ref.items():
        if key.startswith("image"):
            assert_images_match(new[key], value)
        elif isinstance(value, np.ndarray):
            assert new[key].dtype == value.dtype, key
            np.testing.assert_array_equal(new[key], value, err_msg=key)


def palette() -> np.ndarray:
    """``(64,80,3)`` uint8: random colours plus the corner cases of the HSV conversion
    (black, white, greys, primaries, two- and three-way channel ties)."""
    image = np.random.default_rng(7).integers(0, 256, (64, 80, 3), dtype=np.uint8)
    special = [(0, 0, 0), (255, 255, 255), (128, 128, 128), (1, 1, 1), (255, 0, 0),
               (0, 255, 0), (0, 0, 255), (200, 200, 10), (10, 200, 200), (200, 10, 200),
               (90, 90, 91), (91, 90, 90), (254, 255, 255), (3, 2, 1)]  # fmt: skip
    image[0, : len(special)] = special
    return image


def real_frames(realdata: Path) -> np.ndarray:
    """The Sintel and the KITTI pair, each stacked vertically and cut to ``(750,400,3)``,
    side by side (so both photometries are in every op test); ``(750,800,3)`` uint8."""
    stacks = [
        np.concatenate([sample["image1"], sample["image2"]], axis=0)[:750, :400]
        for sample in (sintel_sample(realdata), kitti_sample(realdata))
    ]
    return np.ascontiguousarray(np.concatenate(stacks, axis=1))


OPS = [
    ("brightness", colour_ops.adjust_brightness, TF.adjust_brightness, [0.0, 0.6, 1.0, 1.4]),
    ("contrast", colour_ops.adjust_contrast, TF.adjust_contrast, [0.0, 0.6, 1.0, 1.4]),
    ("saturation", colour_ops.adjust_saturation, TF.adjust_saturation, [0.0, 0.6, 1.0, 1.4]),
    ("hue", colour_ops.adjust_hue, TF.adjust_hue, [-0.5, -0.3, -0.05, 0.0, 0.05, 0.3, 0.5]),
]


def check_op(image: np.ndarray, ours, theirs, factor: float) -> None:
    work = colour_ops.to_float(image)
    tensor = torch.from_numpy(image).permute(2, 0, 1).float().div(255.0)
    np.testing.assert_array_equal(work, tensor.permute(1, 2, 0).numpy())
    expected = theirs(tensor, factor).permute(1, 2, 0).numpy()
    got = ours(work, factor)
    assert got.shape == expected.shape and got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=0, atol=OP_TOLERANCE)


@pytest.mark.parametrize(("name", "ours", "theirs", "factors"), OPS, ids=[o[0] for o in OPS])
def test_each_op_equals_torchvision_on_a_palette(name, ours, theirs, factors) -> None:
    for factor in factors:
        check_op(palette(), ours, theirs, factor)


@pytest.mark.realdata
@pytest.mark.parametrize(("name", "ours", "theirs", "factors"), OPS, ids=[o[0] for o in OPS])
def test_each_op_equals_torchvision_on_real_frames(realdata, name, ours, theirs, factors) -> None:
    image = real_frames(realdata)
    for factor in factors:
        check_op(image, ours, theirs, factor)


def test_uint8_conversion_rounds_half_to_even_as_torch() -> None:
    values = np.array([[[0.5, 1.5, 2.5]], [[-3.0, 254.5, 300.0]]], dtype=np.float32) / 255.0
    expected = torch.from_numpy(values).mul(255.0).round_().clamp_(0, 255).to(torch.uint8)
    np.testing.assert_array_equal(colour_ops.to_uint8(values), expected.numpy())


@pytest.mark.parametrize("asymmetric_prob", [0.0, 1.0])
def test_jitter_equals_torchvision_for_many_draws(asymmetric_prob: float) -> None:
    new = ColourJitter(asymmetric_prob=asymmetric_prob)
    ref = TorchvisionJitter(asymmetric_prob=asymmetric_prob)
    image1, image2 = palette(), palette()[::-1].copy()
    for seed in range(40):
        out = new(image1, image2, np.random.default_rng(seed))
        expected = ref(image1, image2, np.random.default_rng(seed))
        for got, want in zip(out, expected, strict=True):
            assert_images_match(got, want)


# ---- whole augmentors on the real samples: same draws, torchvision reference -------------

ERASE = {"spatial_prob": 1.0, "eraser": Eraser(prob=1.0)}
FORCED = {**ERASE, "stretch_prob": 1.0}
FLIPS = {"do_flip": True, "h_flip_prob": 1.0, "v_flip_prob": 1.0}
#: (preset, crop, overrides, seeds): the presets' own probabilities; every op forced on, with
#: per-image (asymmetric) jitter; the scale fixed at the preset's largest, with a wide
#: stretch; fixed at the smallest (the stretch then often falls below the crop floor, which
#: clips it)
DENSE = [
    ("sintel_stage_sintel", (368, 768), {}, range(6)),
    ("things", (368, 496), {**FORCED, **FLIPS, "colour": ColourJitter(asymmetric_prob=1.0)},
     range(4)),
    ("chairs", (368, 496), {**FORCED, "min_scale": 1.0, "max_scale": 1.0, "max_stretch": 0.5},
     range(2)),
    ("things", (320, 760), {**FORCED, **FLIPS, "min_scale": -0.4, "max_scale": -0.4}, range(2)),
]  # fmt: skip
SPARSE = [
    ("kitti", (288, 960), {}, range(4)),
    ("hd1k", (256, 832), {**ERASE, "do_flip": True, "h_flip_prob": 1.0}, range(4)),
    ("sintel_stage_kitti", (288, 960), {**ERASE, "min_scale": 0.5, "max_scale": 0.5}, range(2)),
    ("hd1k", (256, 832), {**ERASE, "min_scale": -0.5, "max_scale": -0.5}, range(2)),
]


def expand(cases):
    return [
        pytest.param(preset, crop, overrides, seed, id=f"{preset}-{index}-seed{seed}")
        for index, (preset, crop, overrides, seeds) in enumerate(cases)
        for seed in seeds
    ]


def check_augmentor(augmentor, sample: dict, seed: int) -> None:
    original = {k: v.copy() for k, v in sample.items() if isinstance(v, np.ndarray)}
    new = augmentor(sample, np.random.default_rng(seed))
    ref = reference(augmentor)(sample, np.random.default_rng(seed))
    assert_samples_match(new, ref)
    for key, value in original.items():  # the raw sample is never written to
        np.testing.assert_array_equal(sample[key], value, err_msg=key)


@pytest.fixture(scope="module")
def samples(realdata: Path) -> dict:
    source = realdata / "DeMoN_sculpture"
    depth = np.load(source / "sculpture_depth1.npy").astype(np.float32)
    camera = np.array([[228.1, 0.0, 128.0], [0.0, 228.1, 96.0], [0.0, 0.0, 1.0]])
    return {
        "sintel": sintel_sample(realdata),
        "kitti": kitti_sample(realdata),
        "things": things_sample(realdata),
        "sculpture": {
            "image1": read_image(source / "sculpture1.png"),
            "image2": read_image(source / "sculpture2.png"),
            "depth": depth,
            "valid": np.isfinite(depth) & (depth > 0),
            "intrinsics1": camera,
            "intrinsics2": camera,
            "meta": {"id": "sculpture"},
        },
    }


@pytest.mark.realdata
@pytest.mark.parametrize(("preset", "crop", "overrides", "seed"), expand(DENSE))
def test_dense_flow_augmentor_equals_the_torchvision_pipeline(
    samples, preset, crop, overrides, seed
) -> None:
    augmentor = dataclasses.replace(flow_augmentor(preset, crop), **overrides)
    check_augmentor(augmentor, samples["sintel"], seed)


@pytest.mark.realdata
@pytest.mark.parametrize(("preset", "crop", "overrides", "seed"), expand(SPARSE))
def test_sparse_flow_augmentor_equals_the_torchvision_pipeline(
    samples, preset, crop, overrides, seed
) -> None:
    augmentor = dataclasses.replace(flow_augmentor(preset, crop), **overrides)
    check_augmentor(augmentor, samples["kitti"], seed)


@pytest.mark.realdata
@pytest.mark.parametrize("seed", range(3))
def test_stereo_augmentor_equals_the_torchvision_pipeline(samples, seed: int) -> None:
    augmentor = StereoAugmentor(crop_size=(384, 768), **FORCED)
    check_augmentor(augmentor, samples["things"], seed)


@pytest.mark.realdata
@pytest.mark.parametrize("seed", range(3))
def test_depth_augmentor_equals_the_torchvision_pipeline(samples, seed: int) -> None:
    eraser = Eraser(prob=1.0, min_size=20, max_size=50)
    augmentor = DepthAugmentor(crop_size=(160, 224), spatial_prob=1.0, stretch_prob=1.0,
                               eraser=eraser)  # fmt: skip
    check_augmentor(augmentor, samples["sculpture"], seed)
