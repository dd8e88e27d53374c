"""RAFT's optical-flow augmentors (REFERENCE.md section 2): dense and sparse ground truth.

Both are ``Transform``\\ s: ``(raw sample, generator) -> raw sample`` on the numpy sample of
:mod:`datamodules.datasets.base` (``image1``/``image2`` ``(H,W,3)`` uint8, ``flow`` ``(H,W,2)``
float32 px, ``valid`` ``(H,W)`` bool, ``meta``); other keys pass through untouched. Order as
RAFT: colour jitter, eraser on image 2, resize, flips, crop. Every draw comes from the
generator argument.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from datamodules.transforms.base import PairAugmentor
from datamodules.transforms.colour import DENSE_JITTER, ERASER, SPARSE_JITTER, ColourJitter, Eraser
from datamodules.transforms.spatial import (
    Size,
    check_field,
    check_images,
    crop,
    draw_crop,
    factors,
    pad_to,
    resize_dense,
    resize_linear,
    resize_sparse,
    resized_size,
    scale_channels,
)

RawSample = dict[str, Any]


def _flow_fields(sample: RawSample) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    image1, image2 = check_images(sample)
    size = image1.shape[:2]
    flow = check_field(sample, "flow", size, 2).astype(np.float32, copy=False)
    valid = check_field(sample, "valid", size, None).astype(bool, copy=False)
    return image1, image2, flow, valid


def _finish(
    sample: RawSample,
    arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    origin: tuple[int, int],
    crop_size: Size,
    sign: tuple[float, float],
) -> RawSample:
    """Crop everything; ``sign`` (-1 on an axis that was flipped) is applied to the cropped
    flow, not to the whole resized field (a negation is exact either way)."""
    image1, image2, flow, valid = (crop(a, origin, crop_size) for a in arrays)
    if sign != (1.0, 1.0):
        if np.may_share_memory(flow, arrays[2]):  # a crop can be a view (full-width rows)
            flow = flow.copy()
        flow = scale_channels(flow, np.array(sign))
    return {**sample, "image1": image1, "image2": image2, "flow": flow, "valid": valid}


def _pad_all(
    arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], crop_size: Size
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Zero images and flow, False valid, at the bottom/right up to the crop."""
    image1, image2, flow, valid = arrays
    return (
        pad_to(image1, crop_size),
        pad_to(image2, crop_size),
        pad_to(flow, crop_size),
        pad_to(valid, crop_size, False),
    )


@dataclass(frozen=True, kw_only=True)
class DenseFlowAugmentor(PairAugmentor):
    """RAFT's ``FlowAugmentor`` for dense ground truth (Chairs, Things, Sintel).

    Resize by ``2^U(min_scale, max_scale)`` with ``spatial_prob``, stretched with
    ``stretch_prob`` by ``2^U(-max_stretch, max_stretch)`` per axis, clipped from below to keep
    ``crop + 8`` px; images and flow bilinear (``cv2.INTER_LINEAR``), flow x times the x
    factor and y times the y factor; ``valid`` nearest-neighbour (a resized mask is never
    recomputed from magnitudes, which would resurrect pixels the dataset marked invalid).
    Flips (where ``do_flip``): horizontal with ``h_flip_prob`` (flow x negated), vertical with
    ``v_flip_prob`` (flow y negated). Then a uniform random crop.

    Args:
        crop_size: output ``(height, width)`` in px.
        min_scale, max_scale: log2 scale range (presets in :mod:`.presets`).
        do_flip: whether flips are drawn at all.
        spatial_prob, stretch_prob, max_stretch: see above.
        h_flip_prob, v_flip_prob: flip probabilities.
        colour: jitter on the pair, ``None`` for none.
        eraser: eraser on image 2, ``None`` for none.
        pad: zero-pad (``valid`` False) images that the largest scale cannot bring to the
            crop size, instead of raising ValueError.
    """

    crop_size: tuple[int, int]
    min_scale: float = -0.2
    max_scale: float = 0.5
    do_flip: bool = True
    spatial_prob: float = 0.8
    stretch_prob: float = 0.8
    max_stretch: float = 0.2
    h_flip_prob: float = 0.5
    v_flip_prob: float = 0.1
    colour: ColourJitter | None = DENSE_JITTER
    eraser: Eraser | None = ERASER
    pad: bool = False

    margin: ClassVar[int] = 8
    _probabilities: ClassVar[tuple[str, ...]] = (
        "spatial_prob",
        "stretch_prob",
        "h_flip_prob",
        "v_flip_prob",
    )

    def __call__(self, sample: RawSample, rng: np.random.Generator) -> RawSample:
        """Augment one raw flow sample; returns a new dict of ``crop_size`` arrays."""
        image1, image2, flow, valid = _flow_fields(sample)
        image1, image2 = self._photometric(image1, image2, rng)
        size = image1.shape[:2]
        scale = self._draw_scale(rng, size, sample)
        if scale is not None:
            new = resized_size(size, *scale)
            image1, image2 = resize_linear(image1, new), resize_linear(image2, new)
            flow, valid = resize_dense(flow, valid, new, np.array(factors(size, new)))
        sign_x = sign_y = 1.0
        if self.do_flip:
            if rng.random() < self.h_flip_prob:
                image1, image2, valid = image1[:, ::-1], image2[:, ::-1], valid[:, ::-1]
                flow, sign_x = flow[:, ::-1], -1.0
            if rng.random() < self.v_flip_prob:
                image1, image2, valid = image1[::-1], image2[::-1], valid[::-1]
                flow, sign_y = flow[::-1], -1.0
        arrays = _pad_all((image1, image2, flow, valid), self.crop_size)
        origin = draw_crop(rng, arrays[0].shape[:2], self.crop_size)
        return _finish(sample, arrays, origin, self.crop_size, (sign_x, sign_y))


@dataclass(frozen=True, kw_only=True)
class SparseFlowAugmentor(PairAugmentor):
    """RAFT's ``SparseFlowAugmentor`` for sparse ground truth (KITTI, HD1K).

    Resize by ``2^U(min_scale, max_scale)`` with ``spatial_prob``, no stretch, clipped from
    below to keep ``crop + 1`` px; images bilinear, flow scattered point by point (each valid
    pixel to its rounded new place, value times the factors; see
    :func:`~datamodules.transforms.spatial.resize_sparse`). Horizontal flip with
    ``h_flip_prob`` only where ``do_flip`` (never vertical). Crop with jitter margins
    ``crop_margin = (y, x)``: ``y0`` from ``[-y, H - crop_h + y]`` clipped into the image
    (RAFT draws ``y0`` from ``[0, H - crop_h + y]``; the brief asked for the symmetric range),
    likewise ``x0``, so borders are sampled more often.

    Args:
        crop_size: output ``(height, width)`` in px.
        min_scale, max_scale: log2 scale range.
        do_flip: whether the horizontal flip is drawn at all.
        spatial_prob, h_flip_prob: probabilities.
        crop_margin: ``(y, x)`` crop jitter in px.
        colour: jitter (RAFT: symmetric), ``None`` for none.
        eraser: eraser on image 2, ``None`` for none.
        pad: zero-pad instead of raising where the crop is larger than the largest scale.
    """

    crop_size: tuple[int, int]
    min_scale: float = -0.2
    max_scale: float = 0.5
    do_flip: bool = False
    spatial_prob: float = 0.8
    h_flip_prob: float = 0.5
    crop_margin: tuple[int, int] = (20, 50)
    colour: ColourJitter | None = SPARSE_JITTER
    eraser: Eraser | None = ERASER
    pad: bool = False

    margin: ClassVar[int] = 1
    _probabilities: ClassVar[tuple[str, ...]] = ("spatial_prob", "h_flip_prob")

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.crop_margin) != 2 or min(self.crop_margin) < 0:
            raise ValueError(f"crop_margin must be two ints >= 0, got {self.crop_margin}")

    def _stretch(self) -> tuple[float, float]:
        return 0.0, 0.0  # RAFT's sparse augmentor never stretches

    def __call__(self, sample: RawSample, rng: np.random.Generator) -> RawSample:
        """Augment one raw sparse flow sample; returns a new dict of ``crop_size`` arrays."""
        image1, image2, flow, valid = _flow_fields(sample)
        image1, image2 = self._photometric(image1, image2, rng)
        size = image1.shape[:2]
        scale = self._draw_scale(rng, size, sample)
        if scale is not None:
            new = resized_size(size, *scale)
            image1, image2 = resize_linear(image1, new), resize_linear(image2, new)
            flow, valid = resize_sparse(flow, valid, new, np.array(factors(size, new)))
        sign_x = 1.0
        if self.do_flip and rng.random() < self.h_flip_prob:
            image1, image2, valid = image1[:, ::-1], image2[:, ::-1], valid[:, ::-1]
            flow, sign_x = flow[:, ::-1], -1.0
        arrays = _pad_all((image1, image2, flow, valid), self.crop_size)
        origin = draw_crop(rng, arrays[0].shape[:2], self.crop_size, self.crop_margin)
        return _finish(sample, arrays, origin, self.crop_size, (sign_x, 1.0))
