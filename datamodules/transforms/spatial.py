"""Geometric building blocks shared by the augmentors: checks, scale draws, resizing, crops.

Pixel-centre convention (that of ``cv2.resize`` and of :mod:`geovit.ops`): resizing a ``W`` wide
image to ``W'`` columns maps a column centre ``x`` to ``(x + 0.5) * W'/W - 0.5``. The factors
applied to flow, disparity and intrinsics are always the *effective* ones, ``W'/W`` and
``H'/H`` after rounding the new size to whole pixels, so values and images stay consistent.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

Size = tuple[int, int]  # (height, width) in pixels


def sample_id(sample: dict[str, Any]) -> str:
    """The stable id of a raw sample (``meta['id']``), for error messages."""
    meta = sample.get("meta")
    if isinstance(meta, dict) and "id" in meta:
        return str(meta["id"])
    return "<no meta id>"


def check_crop_size(crop_size: tuple[int, int]) -> tuple[int, int]:
    """A crop is two positive ints ``(height, width)``; returned as a tuple (YAML gives lists)."""
    if len(crop_size) != 2 or not all(isinstance(v, int) and v > 0 for v in crop_size):
        raise ValueError(f"crop_size must be two positive ints (height, width), got {crop_size}")
    return (int(crop_size[0]), int(crop_size[1]))


def check_probability(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value}")


def check_scale_range(min_scale: float, max_scale: float) -> None:
    if min_scale > max_scale:
        raise ValueError(f"min_scale {min_scale} must not exceed max_scale {max_scale} (log2)")


def check_images(sample: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """``image1``/``image2``: ``(H,W,3)`` uint8 of one size, else ValueError naming shapes, id."""
    sid = sample_id(sample)
    images = []
    for key in ("image1", "image2"):
        if key not in sample:
            raise ValueError(f"sample {sid!r} has no {key!r} (keys: {sorted(sample)})")
        image = np.asarray(sample[key])
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(
                f"sample {sid!r}: {key} must be (H,W,3) uint8, got {image.shape} {image.dtype}"
            )
        images.append(image)
    if images[0].shape != images[1].shape:
        raise ValueError(
            f"sample {sid!r}: image1 {images[0].shape} and image2 {images[1].shape} differ in size"
        )
    return images[0], images[1]


def check_field(sample: dict[str, Any], key: str, size: Size, channels: int | None) -> np.ndarray:
    """``sample[key]`` as ``(H,W)`` (``channels=None``) or ``(H,W,channels)``, else ValueError."""
    sid = sample_id(sample)
    if key not in sample:
        raise ValueError(f"sample {sid!r} has no {key!r} (keys: {sorted(sample)})")
    array = np.asarray(sample[key])
    expected = size if channels is None else (*size, channels)
    if array.shape != expected:
        raise ValueError(
            f"sample {sid!r}: {key} has shape {array.shape}, expected {expected} to match the "
            "images"
        )
    return array


def crop_reachable(size: Size, crop_size: Size, max_scale: float) -> bool:
    """Whether a ``size`` image scaled by ``2^max_scale`` holds a ``crop_size`` crop.

    Where it does not, an augmentor without ``pad`` refuses the sample (:func:`draw_scale`).
    """
    largest = 2.0**max_scale
    return size[0] * largest >= crop_size[0] and size[1] * largest >= crop_size[1]


def draw_scale(
    rng: np.random.Generator,
    *,
    size: Size,
    crop_size: Size,
    min_scale: float,
    max_scale: float,
    spatial_prob: float,
    stretch_prob: float,
    max_stretch: float,
    margin: int,
    pad: bool,
    sid: str,
) -> tuple[float, float] | None:
    """Draw RAFT's resize: ``(scale_x, scale_y)``, or ``None`` to keep the size.

    Scale ``2^U(min_scale, max_scale)``; with ``stretch_prob`` x and y are stretched
    independently by ``2^U(-max_stretch, max_stretch)``; both are clipped from below so the
    image is at least ``crop + margin`` px; the resize happens with ``spatial_prob``. Where
    the unscaled image is smaller than the crop, the resize happens anyway (RAFT would crash).

    With ``pad`` the floor never exceeds ``2^max_scale`` (the caller pads what stays too
    small); without it a crop that the maximally scaled image cannot hold is a ValueError.
    """
    height, width = size
    crop_h, crop_w = crop_size
    largest = 2.0**max_scale
    if not pad and not crop_reachable(size, crop_size, max_scale):
        raise ValueError(
            f"crop {crop_h}x{crop_w} is larger than sample {sid!r} of size {height}x{width} "
            f"even at the largest scale 2^{max_scale} ({height * largest:.1f}x"
            f"{width * largest:.1f}); use a smaller crop_size, a larger max_scale or pad=True"
        )
    floor = max((crop_h + margin) / height, (crop_w + margin) / width)
    if pad:
        floor = min(floor, largest)
    scale = 2.0 ** rng.uniform(min_scale, max_scale)
    scale_x = scale_y = scale
    if rng.random() < stretch_prob:
        scale_x *= 2.0 ** rng.uniform(-max_stretch, max_stretch)
        scale_y *= 2.0 ** rng.uniform(-max_stretch, max_stretch)
    scale_x, scale_y = max(scale_x, floor), max(scale_y, floor)
    apply = rng.random() < spatial_prob
    if not apply and not pad and (height < crop_h or width < crop_w):
        apply = True
    return (scale_x, scale_y) if apply else None


def resized_size(size: Size, scale_x: float, scale_y: float) -> Size:
    """The whole-pixel size of a ``size`` image scaled by ``(scale_x, scale_y)``."""
    height, width = size
    return max(1, math.floor(height * scale_y + 0.5)), max(1, math.floor(width * scale_x + 0.5))


def factors(old: Size, new: Size) -> tuple[float, float]:
    """Effective ``(fx, fy)`` of a resize from ``old`` to ``new`` (height, width)."""
    return new[1] / old[1], new[0] / old[0]


def resize_linear(array: np.ndarray, new: Size) -> np.ndarray:
    """Bilinear resize (``cv2.INTER_LINEAR``, as RAFT) of ``(H,W)`` or ``(H,W,C)``; dtype kept."""
    out = cv2.resize(array, (new[1], new[0]), interpolation=cv2.INTER_LINEAR)
    return out.reshape(new + array.shape[2:])  # cv2 drops a trailing channel of 1


def resize_nearest(array: np.ndarray, new: Size) -> np.ndarray:
    """Nearest-neighbour resize of a mask or depth map; never mixes values across edges.

    ``INTER_NEAREST_EXACT`` picks the source pixel containing each output centre, the
    pixel-centre convention of the bilinear resize; plain ``INTER_NEAREST`` is shifted by up to
    half a source pixel against it.
    """
    source = array.astype(np.uint8) if array.dtype == bool else array
    out = cv2.resize(source, (new[1], new[0]), interpolation=cv2.INTER_NEAREST_EXACT)
    out = out.reshape(new + array.shape[2:])
    return out.astype(bool) if array.dtype == bool else out


def channels(array: np.ndarray) -> list[np.ndarray]:
    """The ``(H,W)`` planes of an ``(H,W,C)`` array (views), or ``[array]`` for ``(H,W)``."""
    return [array] if array.ndim == 2 else [array[..., c] for c in range(array.shape[2])]


def scale_channels(array: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """``array * gain`` for an ``(H,W)`` (``gain`` of 1) or ``(H,W,C)`` float32 field, in place.

    Equal to numpy's broadcast product (each gain is rounded to float32 first, and a float32
    by float32 product is exact in OpenCV's double arithmetic before its rounding), but
    without numpy's slow broadcast over a trailing axis of 2.
    """
    gains = [float(g) for g in np.asarray(gain, dtype=np.float32).reshape(-1)]
    width = 1 if array.ndim == 2 else array.shape[2]
    if len(gains) == 1:
        gains *= width
    if len(gains) != width:
        raise ValueError(f"gain has {len(gains)} values for a field of {width} channels")
    if array.dtype != np.float32 or width > 4 or not array.flags.c_contiguous:
        array *= np.asarray(gains, dtype=np.float32)
        return array
    return cv2.multiply(array, tuple(gains + [0.0] * (4 - width)), dst=array)  # a cv2 Scalar


def resize_dense(
    values: np.ndarray, valid: np.ndarray, new: Size, gain: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Resize a dense ``(H,W)``/``(H,W,C)`` field bilinearly and multiply it by ``gain`` (C,).

    ``valid`` is resized nearest-neighbour, and additionally cleared wherever the bilinear
    footprint of an output pixel touches an invalid (or non-finite) source pixel: such a value
    would be a blend with garbage, so it is not claimed as ground truth. Invalid values are
    zeroed first so that NaN/inf cannot spread. With an all-valid field this is exactly
    nearest-neighbour ``valid`` and bilinear values. Returns ``(values float32, valid bool)``.
    """
    usable = valid.copy()
    for channel in channels(values):
        usable &= np.isfinite(channel)
    clean = values.astype(np.float32, copy=False)
    if not usable.all():
        clean = np.where(usable[..., None] if values.ndim == 3 else usable, clean, np.float32(0))
    out = scale_channels(resize_linear(clean, new), gain)
    # share of each output's bilinear weight on usable sources: 1 iff all taps are usable
    support = resize_linear(usable.astype(np.float32), new)
    mask = resize_nearest(usable, new) & (support > 1.0 - 1e-4)
    return out, mask


def resize_sparse(
    values: np.ndarray, valid: np.ndarray, new: Size, gain: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Resize a sparse field by scattering each valid pixel to its new place (no interpolation).

    A valid pixel at column ``x`` goes to column ``floor((x + 0.5) * fx)`` (the output pixel
    whose extent holds its scaled centre; likewise rows), carrying ``value * gain``. Pixels
    mapped outside are dropped; where several land on one pixel (downscaling), the last in
    row-major order wins. Nothing is invented: every output valid pixel is some input one.

    Args:
        values: ``(H,W)`` or ``(H,W,C)`` float field.
        valid: ``(H,W)`` bool.
        new: output ``(height, width)``.
        gain: per-channel factor, shape ``(C,)`` (``(1,)`` for ``(H,W)`` values).

    Returns:
        ``(values float32 of shape new (+ (C,)), valid bool of shape new)``.
    """
    old = valid.shape
    fx, fy = factors(old, new)
    ys, xs = np.nonzero(valid)  # row-major order
    new_x = np.floor((xs + 0.5) * fx).astype(np.int64)
    new_y = np.floor((ys + 0.5) * fy).astype(np.int64)
    keep = (new_x >= 0) & (new_x < new[1]) & (new_y >= 0) & (new_y < new[0])
    out = np.zeros(new + values.shape[2:], dtype=np.float32)
    mask = np.zeros(new, dtype=bool)
    scaled = values[ys[keep], xs[keep]].astype(np.float32) * np.asarray(gain, dtype=np.float32)
    out[new_y[keep], new_x[keep]] = scaled
    mask[new_y[keep], new_x[keep]] = True
    return out, mask


def pad_to(array: np.ndarray, size: Size, fill: float | bool = 0) -> np.ndarray:
    """Pad ``array`` at the bottom/right to at least ``size`` (height, width) with ``fill``."""
    extra_h = max(0, size[0] - array.shape[0])
    extra_w = max(0, size[1] - array.shape[1])
    if extra_h == 0 and extra_w == 0:
        return array
    widths = [(0, extra_h), (0, extra_w)] + [(0, 0)] * (array.ndim - 2)
    return np.pad(array, widths, mode="constant", constant_values=fill)


def draw_crop(
    rng: np.random.Generator, size: Size, crop_size: Size, margin: tuple[int, int] = (0, 0)
) -> tuple[int, int]:
    """Top-left ``(y0, x0)`` of a random crop; uniform over all placements.

    With ``margin = (my, mx)`` (RAFT's sparse crop) ``y0`` is drawn from
    ``[-my, H - crop_h + my]`` and clipped into the image, which favours the borders.
    """
    (height, width), (crop_h, crop_w) = size, crop_size
    y0 = int(rng.integers(-margin[0], height - crop_h + margin[0] + 1))
    x0 = int(rng.integers(-margin[1], width - crop_w + margin[1] + 1))
    return min(max(y0, 0), height - crop_h), min(max(x0, 0), width - crop_w)


#: ``cv2.flip`` codes by (rows reversed, columns reversed)
_FLIP_CODES = {(True, False): 0, (False, True): 1, (True, True): -1}
#: the dtypes of the augmented arrays (images, flow/disparity/depth, valid masks)
_CV_DTYPES = {np.dtype(t) for t in (bool, np.uint8, np.float32)}


def crop(array: np.ndarray, origin: tuple[int, int], crop_size: Size) -> np.ndarray:
    """The C-contiguous ``crop_size`` window of ``array`` at ``origin`` (y0, x0).

    ``array`` may be a flipped view (negative strides, as the augmentors' flips leave it):
    its window is then copied by ``cv2.flip`` from the unflipped memory, ~30x faster than
    numpy's copy of a column-reversed view (same values).
    """
    y0, x0 = origin
    window = array[y0 : y0 + crop_size[0], x0 : x0 + crop_size[1]]
    reversed_axes = (window.strides[0] < 0, window.strides[1] < 0)
    if reversed_axes not in _FLIP_CODES or window.dtype not in _CV_DTYPES or window.ndim > 3:
        return np.ascontiguousarray(window)
    memory = window[:: -1 if reversed_axes[0] else 1, :: -1 if reversed_axes[1] else 1]
    if memory.dtype == bool:
        memory = memory.view(np.uint8)
    out = cv2.flip(memory, _FLIP_CODES[reversed_axes]).reshape(window.shape)
    return out.view(bool) if window.dtype == bool else out
