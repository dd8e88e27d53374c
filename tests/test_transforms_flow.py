"""Dense and sparse flow augmentors: flips, scaling, sparse resizing, crops, presets, errors."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch
from fakes.transforms import applied_factors, ramp_images

from datamodules.transforms import (
    DenseFlowAugmentor,
    SparseFlowAugmentor,
    flow_augmentor,
    resize_sparse,
)
from datamodules.transforms.spatial import (
    crop,
    resize_dense,
    resize_linear,
    resize_nearest,
    scale_channels,
)

# geometry only: no colour, no eraser, no flips unless a test asks
PLAIN = {"colour": None, "eraser": None, "do_flip": False}


def ramp_sample(height: int, width: int, sid: str = "ramp") -> dict:
    """Images whose R/G channels are 4x / 4y (so positions can be read back), a linear-ramp
    flow ``(x + 2y, 3x - y)`` and a checkerboard valid mask."""
    image1, image2 = ramp_images(height, width)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    flow = np.stack([xs + 2 * ys, 3 * xs - ys], axis=-1).astype(np.float32)
    valid = (xs + ys) % 2 == 0
    return {"image1": image1, "image2": image2, "flow": flow, "valid": valid, "meta": {"id": sid}}


def mirrored(sample: dict, axis: int) -> dict:
    return {k: np.flip(sample[k], axis) for k in ("image1", "image2", "flow", "valid")}


@pytest.mark.parametrize(("h_prob", "v_prob"), [(1.0, 0.0), (0.0, 1.0), (1.0, 1.0)])
def test_dense_flips_mirror_everything_and_negate_the_flow_component(
    h_prob: float, v_prob: float
) -> None:
    sample = ramp_sample(16, 24)
    augmentor = DenseFlowAugmentor(
        crop_size=(16, 24),
        spatial_prob=0.0,
        colour=None,
        eraser=None,
        h_flip_prob=h_prob,
        v_flip_prob=v_prob,
    )
    out = augmentor(sample, np.random.default_rng(0))
    expected = dict(sample)
    sign = np.ones(2, np.float32)
    if h_prob:
        expected = mirrored(expected, 1)
        sign[0] = -1
    if v_prob:
        expected = mirrored(expected, 0)
        sign[1] = -1
    for key in ("image1", "image2", "valid"):
        np.testing.assert_array_equal(out[key], expected[key])
    np.testing.assert_array_equal(out["flow"], expected["flow"] * sign)


@pytest.mark.parametrize("cls", [DenseFlowAugmentor, SparseFlowAugmentor])
def test_flip_never_writes_into_the_raw_sample(cls: type) -> None:
    # one column: the flipped, uncropped view is still "contiguous", so the crop is the raw
    # array itself; negating it in place would corrupt the dataset's sample
    sample = ramp_sample(6, 1)
    flow = sample["flow"].copy()
    flips = {"h_flip_prob": 1.0}
    if cls is DenseFlowAugmentor:
        flips["v_flip_prob"] = 0.0
    augmentor = cls(crop_size=(6, 1), spatial_prob=0.0, colour=None, eraser=None,
                    do_flip=True, **flips)  # fmt: skip
    out = augmentor(sample, np.random.default_rng(0))
    np.testing.assert_array_equal(sample["flow"], flow)
    np.testing.assert_array_equal(out["flow"], flow * np.array([-1, 1], np.float32))


@pytest.mark.parametrize("shape", [(7, 9), (7, 9, 1), (7, 9, 2), (7, 9, 3), (7, 9, 6)])
def test_scale_channels_equals_the_numpy_product(shape: tuple[int, ...]) -> None:
    values = np.random.default_rng(0).normal(0, 50, shape).astype(np.float32)
    values[0, 0] = np.nan
    channels = 1 if len(shape) == 2 else shape[2]
    gain = np.linspace(-1.7, 2.3, channels)  # float64, rounded to float32 as numpy does
    expected = values * gain.astype(np.float32)
    np.testing.assert_array_equal(scale_channels(values.copy(), gain), expected)
    # a non-contiguous field (a flipped view) takes numpy's path, in place, same result
    flipped = values.copy()[:, ::-1]
    assert scale_channels(flipped, gain) is flipped
    np.testing.assert_array_equal(flipped, expected[:, ::-1])


def test_scale_channels_broadcasts_one_gain_and_refuses_a_wrong_count() -> None:
    values = np.ones((3, 4, 2), np.float32)
    np.testing.assert_array_equal(scale_channels(values.copy(), np.array([2.5])), 2.5 * values)
    with pytest.raises(ValueError, match="3 values for a field of 2 channels"):
        scale_channels(values, np.array([1.0, 2.0, 3.0]))


@pytest.mark.parametrize("dtype", [np.uint8, np.float32, bool, np.int16])
@pytest.mark.parametrize("flip", [(), (0,), (1,), (0, 1)])
@pytest.mark.parametrize("channels", [None, 1, 2, 3])
def test_crop_of_a_flipped_view_equals_numpys_copy(dtype, flip, channels) -> None:
    shape = (13, 17) if channels is None else (13, 17, channels)
    array = (np.random.default_rng(1).normal(0, 60, shape)).astype(dtype)
    view = np.flip(array, flip) if flip else array
    out = crop(view, (2, 3), (8, 11))
    assert out.flags.c_contiguous and out.dtype == array.dtype
    np.testing.assert_array_equal(out, np.ascontiguousarray(view[2:10, 3:14]))
    assert not np.shares_memory(out, array) or not flip


@pytest.mark.parametrize("hole", [False, True])
def test_resize_dense_equals_the_masked_bilinear_formula(hole: bool) -> None:
    rng = np.random.default_rng(3)
    flow = rng.normal(0, 10, (30, 40, 2)).astype(np.float32)
    valid = np.ones((30, 40), bool)
    if hole:
        valid[5:9, 10:20] = False
        flow[20, 30, 1] = np.inf  # non-finite but marked valid: treated as invalid
    new, gain = (45, 52), np.array([52 / 40, 1.5])
    usable = valid & np.isfinite(flow).all(axis=-1)
    clean = np.where(usable[..., None], flow, 0.0).astype(np.float32)
    expected = resize_linear(clean, new) * gain.astype(np.float32)
    support = resize_linear(usable.astype(np.float32), new)
    out, mask = resize_dense(flow, valid, new, gain)
    assert out.dtype == np.float32 and mask.dtype == bool
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(mask, resize_nearest(usable, new) & (support > 1.0 - 1e-4))
    assert mask.all() != hole


def test_sparse_flip_is_horizontal_only_and_negates_u() -> None:
    sample = ramp_sample(16, 24)
    augmentor = SparseFlowAugmentor(
        crop_size=(16, 24), spatial_prob=0.0, colour=None, eraser=None, do_flip=True, h_flip_prob=1
    )
    out = augmentor(sample, np.random.default_rng(0))
    expected = mirrored(sample, 1)
    np.testing.assert_array_equal(out["image1"], expected["image1"])
    np.testing.assert_array_equal(out["valid"], expected["valid"])
    np.testing.assert_array_equal(out["flow"], expected["flow"] * np.array([-1, 1], np.float32))


@pytest.mark.parametrize("cls", [DenseFlowAugmentor, SparseFlowAugmentor])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_crop_keeps_images_flow_and_valid_aligned(cls: type, seed: int) -> None:
    sample = ramp_sample(40, 60)
    augmentor = cls(crop_size=(24, 32), spatial_prob=0.0, **PLAIN)
    out = augmentor(sample, np.random.default_rng(seed))
    y0, x0 = int(out["image1"][0, 0, 1]) // 4, int(out["image1"][0, 0, 0]) // 4
    window = (slice(y0, y0 + 24), slice(x0, x0 + 32))
    for key in ("image1", "image2", "flow", "valid"):
        np.testing.assert_array_equal(out[key], sample[key][window])


def test_crop_follows_a_marker_pixel() -> None:
    sample = ramp_sample(40, 60)
    sample["image1"][:] = 0
    sample["image1"][30, 45] = 255
    sample["flow"][:] = 0.0
    sample["flow"][30, 45] = (100.0, -50.0)
    sample["valid"][:] = False
    sample["valid"][30, 45] = True
    augmentor = DenseFlowAugmentor(crop_size=(24, 32), spatial_prob=0.0, **PLAIN)
    hits = 0
    for seed in range(12):
        out = augmentor(sample, np.random.default_rng(seed))
        marker = np.argwhere(out["image1"][..., 0] == 255)
        if len(marker) == 0:  # this crop missed it: so must flow and valid
            assert not out["valid"].any() and not (out["flow"] == 100).any()
            continue
        hits += 1
        ((y, x),) = marker
        assert np.argwhere(out["valid"]).tolist() == [[y, x]]
        assert out["flow"][y, x].tolist() == [100.0, -50.0]
    assert 0 < hits < 12


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_dense_scaling_by_two_doubles_constant_flow(seed: int) -> None:
    sample = ramp_sample(20, 30)
    sample["flow"][:] = (2.0, 3.0)
    sample["valid"][:] = True
    augmentor = DenseFlowAugmentor(
        crop_size=(24, 40),
        min_scale=1.0,
        max_scale=1.0,
        spatial_prob=1.0,
        stretch_prob=0.0,
        **PLAIN,
    )
    out = augmentor(sample, np.random.default_rng(seed))
    assert out["flow"].shape == (24, 40, 2)
    np.testing.assert_array_equal(out["flow"], np.broadcast_to([4.0, 6.0], (24, 40, 2)))
    assert out["valid"].all()


def bilinear_taps(coords: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Source taps of a 2x bilinear upscale (cv2 clamps at the border) of output ``coords``."""
    source = (coords + 0.5) / 2 - 0.5
    low = np.floor(source).astype(int)
    return np.clip(low, 0, length - 1), np.clip(low + 1, 0, length - 1)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_dense_scaling_by_two_keeps_valid_exact_and_stays_aligned(seed: int) -> None:
    sample = ramp_sample(20, 30)
    sample["valid"][:] = True
    sample["valid"][5:10, 10:18] = False
    sample["valid"][15, 3] = False
    sample["flow"][~sample["valid"]] = np.nan
    augmentor = DenseFlowAugmentor(
        crop_size=(24, 40),
        min_scale=1.0,
        max_scale=1.0,
        spatial_prob=1.0,
        stretch_prob=0.0,
        **PLAIN,
    )
    out = augmentor(sample, np.random.default_rng(seed))
    # a 2x linear resize maps the ramp 4x to 2x' - 1 away from the left border
    x0 = (int(out["image1"][0, 1, 0]) - 1) // 2
    y0 = (int(out["image1"][1, 0, 1]) - 1) // 2
    np.testing.assert_array_equal(out["image1"][1, 1:, 0], 2 * (np.arange(1, 40) + x0) - 1)
    np.testing.assert_array_equal(out["image1"][1:, 1, 1], 2 * (np.arange(1, 24) + y0) - 1)
    # valid: the nearest source is valid and so is every bilinear tap of the output pixel
    ys, xs = np.mgrid[y0 : y0 + 24, x0 : x0 + 40]
    (ya, yb), (xa, xb) = bilinear_taps(ys, 20), bilinear_taps(xs, 30)
    valid = sample["valid"]
    expected = valid[ys // 2, xs // 2] & valid[ya, xa] & valid[ya, xb] & valid[yb, xa]
    expected &= valid[yb, xb]
    np.testing.assert_array_equal(out["valid"], expected)
    assert out["valid"].sum() < valid[ys // 2, xs // 2].sum()  # stricter than plain nearest
    # valid flow is the 2x-scaled bilinear ramp (x + 2y, 3x - y), never a blend with NaN/zeros
    sx = np.clip((xs + 0.5) / 2 - 0.5, 0, 29)
    sy = np.clip((ys + 0.5) / 2 - 0.5, 0, 19)
    ramp = np.stack([2 * (sx + 2 * sy), 2 * (3 * sx - sy)], axis=-1)
    np.testing.assert_allclose(out["flow"][out["valid"]], ramp[out["valid"]], atol=1e-4)
    assert np.isfinite(out["flow"]).all()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_stretched_flow_scales_like_the_image(seed: int) -> None:
    sample = ramp_sample(40, 60)
    sample["flow"][:] = (2.0, 3.0)
    sample["valid"][:] = True
    augmentor = DenseFlowAugmentor(
        crop_size=(24, 32),
        min_scale=0.0,
        max_scale=0.0,
        spatial_prob=1.0,
        stretch_prob=1.0,
        **PLAIN,
    )
    out = augmentor(sample, np.random.default_rng(seed))
    fx, fy = applied_factors(out["image1"])
    np.testing.assert_allclose(out["flow"][..., 0], 2.0 * fx, rtol=0.02)
    np.testing.assert_allclose(out["flow"][..., 1], 3.0 * fy, rtol=0.02)
    assert np.ptp(out["flow"][..., 0]) == 0 and np.ptp(out["flow"][..., 1]) == 0


def test_dense_stretch_is_drawn_but_sparse_has_none() -> None:
    """Constant flow (1,1) everywhere: after the resize it reads (fx, fy)."""
    sample = ramp_sample(60, 60)
    sample["flow"][:] = 1.0
    sample["valid"][:] = True
    common = {"crop_size": (24, 24), "min_scale": 0.3, "max_scale": 0.3, "spatial_prob": 1.0}
    dense = DenseFlowAugmentor(stretch_prob=1.0, **common, **PLAIN)
    sparse = SparseFlowAugmentor(**common, **PLAIN)
    dense_gaps, sparse_gaps = [], []
    for seed in range(6):
        out = dense(sample, np.random.default_rng(seed))
        dense_gaps.append(abs(out["flow"][0, 0, 0] - out["flow"][0, 0, 1]))
        out = sparse(sample, np.random.default_rng(seed))
        fx, fy = out["flow"][out["valid"]].T
        sparse_gaps.append(np.abs(fx - fy).max())
    assert max(dense_gaps) > 0.05
    assert max(sparse_gaps) < 1.0 / 60  # equal up to rounding the new size to whole px


@pytest.mark.parametrize("factor", [1.5, 2.0, 3.0])
def test_resize_sparse_moves_each_valid_point_with_its_scaled_value(factor: float) -> None:
    rng = np.random.default_rng(0)
    valid = rng.random((20, 30)) < 0.2
    flow = rng.normal(0, 5, (20, 30, 2)).astype(np.float32)
    flow[~valid] = 1e9  # garbage at invalid pixels must not leak
    new = (int(20 * factor), int(30 * factor))
    out, out_valid = resize_sparse(flow, valid, new, np.array([factor, factor]))
    ys, xs = np.nonzero(valid)
    new_y = np.floor((ys + 0.5) * factor).astype(int)
    new_x = np.floor((xs + 0.5) * factor).astype(int)
    np.testing.assert_array_equal(out[new_y, new_x], flow[ys, xs] * np.float32(factor))
    assert out_valid[new_y, new_x].all()
    assert out_valid.sum() == valid.sum()  # nothing invented, nothing lost when upscaling
    assert (out[~out_valid] == 0).all()


def test_resize_sparse_downscaling_never_invents_points() -> None:
    rng = np.random.default_rng(1)
    valid = rng.random((40, 60)) < 0.3
    flow = rng.normal(0, 5, (40, 60, 2)).astype(np.float32)
    flow[~valid] = np.nan
    out, out_valid = resize_sparse(flow, valid, (20, 30), np.array([0.5, 0.5]))
    assert 0 < out_valid.sum() <= valid.sum()
    for y, x in np.argwhere(out_valid):
        block = (slice(2 * y, 2 * y + 2), slice(2 * x, 2 * x + 2))  # the sources of (y, x)
        candidates = flow[block][valid[block]] * np.float32(0.5)
        assert any((c == out[y, x]).all() for c in candidates)
    assert np.isfinite(out).all()


def test_sparse_augmentor_scatters_points_to_their_new_place() -> None:
    sample = ramp_sample(20, 30)
    ys, xs = np.mgrid[0:20, 0:30].astype(np.float32)
    sample["flow"] = np.stack([xs, ys], axis=-1)  # each point carries its own position
    augmentor = SparseFlowAugmentor(
        crop_size=(24, 40), min_scale=1.0, max_scale=1.0, spatial_prob=1.0, **PLAIN
    )
    for seed in range(4):
        out = augmentor(sample, np.random.default_rng(seed))
        x0 = (int(out["image1"][0, 1, 0]) - 1) // 2
        y0 = (int(out["image1"][1, 0, 1]) - 1) // 2
        # a point at x lands at floor(2x + 1) = 2x + 1 with flow 2x: flow_x = x' + x0 - 1
        py, px = np.nonzero(out["valid"])
        np.testing.assert_array_equal(out["flow"][py, px, 0], px + x0 - 1)
        np.testing.assert_array_equal(out["flow"][py, px, 1], py + y0 - 1)
        # valid points sit on odd rows/columns only (images of source pixels)
        assert ((px + x0) % 2 == 1).all() and ((py + y0) % 2 == 1).all()


def test_small_image_is_resized_even_when_the_draw_says_no() -> None:
    sample = ramp_sample(30, 40)
    out = DenseFlowAugmentor(crop_size=(32, 40), spatial_prob=0.0, **PLAIN)(
        sample, np.random.default_rng(0)
    )
    assert out["image1"].shape == (32, 40, 3)


@pytest.mark.parametrize("cls", [DenseFlowAugmentor, SparseFlowAugmentor])
def test_crop_larger_than_the_largest_scale_names_crop_size_and_id(cls: type) -> None:
    sample = ramp_sample(20, 30, sid="scene_3/frame_0007")
    augmentor = cls(crop_size=(64, 100), max_scale=0.5, **PLAIN)
    with pytest.raises(ValueError, match=r"64x100.*scene_3/frame_0007.*20x30"):
        augmentor(sample, np.random.default_rng(0))


@pytest.mark.parametrize("cls", [DenseFlowAugmentor, SparseFlowAugmentor])
def test_pad_option_pads_instead_of_raising(cls: type) -> None:
    sample = ramp_sample(20, 30)
    augmentor = cls(crop_size=(64, 100), max_scale=0.5, spatial_prob=0.0, pad=True, **PLAIN)
    out = augmentor(sample, np.random.default_rng(0))
    assert out["image1"].shape == (64, 100, 3) and out["flow"].shape == (64, 100, 2)
    np.testing.assert_array_equal(out["flow"][:20, :30], sample["flow"])
    assert not out["valid"][20:].any() and not out["valid"][:, 30:].any()
    assert (out["image1"][20:] == 0).all()


def test_image_pair_of_different_sizes_names_both_shapes_and_id() -> None:
    sample = ramp_sample(20, 30, sid="pair_9")
    sample["image2"] = np.zeros((21, 30, 3), np.uint8)
    with pytest.raises(ValueError, match=r"pair_9.*\(20, 30, 3\).*\(21, 30, 3\)"):
        DenseFlowAugmentor(crop_size=(8, 8))(sample, np.random.default_rng(0))


def test_flow_of_the_wrong_shape_is_rejected() -> None:
    sample = ramp_sample(20, 30, sid="bad_flow")
    sample["flow"] = sample["flow"][:, :-1]
    with pytest.raises(ValueError, match=r"bad_flow.*flow.*\(20, 29, 2\)"):
        SparseFlowAugmentor(crop_size=(8, 8))(sample, np.random.default_rng(0))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"crop_size": (0, 8)},
        {"crop_size": (8,)},
        {"h_flip_prob": 2.0},
        {"min_scale": 1.0, "max_scale": 0.0},
    ],
)
def test_bad_augmentor_options_are_rejected(kwargs: dict) -> None:
    options = {"crop_size": (8, 8), **kwargs}
    with pytest.raises(ValueError):
        DenseFlowAugmentor(**options)


@pytest.mark.parametrize("cls", [DenseFlowAugmentor, SparseFlowAugmentor])
def test_same_generator_seed_same_sample_whatever_the_global_seeds(cls: type) -> None:
    sample = ramp_sample(64, 96)
    sample["image2"] = np.random.default_rng(0).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    augmentor = cls(crop_size=(32, 48), do_flip=True)  # colour, eraser, flips: all on
    outputs = []
    for global_seed in (0, 99):
        torch.manual_seed(global_seed)
        np.random.seed(global_seed)
        random.seed(global_seed)
        outputs.append(augmentor(sample, np.random.default_rng(7)))
    for key in ("image1", "image2", "flow", "valid"):
        np.testing.assert_array_equal(outputs[0][key], outputs[1][key])
    other = augmentor(sample, np.random.default_rng(8))
    assert not np.array_equal(other["image1"], outputs[0]["image1"])


def test_augmentor_keeps_other_keys_and_does_not_touch_its_input() -> None:
    sample = ramp_sample(40, 60)
    before = {k: v.copy() for k, v in sample.items() if k != "meta"}
    out = flow_augmentor("chairs", (24, 32))(sample, np.random.default_rng(0))
    assert out["meta"] == {"id": "ramp"}
    for key, value in before.items():
        np.testing.assert_array_equal(sample[key], value)
    assert out["flow"].dtype == np.float32 and out["valid"].dtype == bool
    assert all(out[k].flags.c_contiguous for k in ("image1", "image2", "flow", "valid"))
