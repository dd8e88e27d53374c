"""Photometric augmentation: RAFT's colour jitter (symmetric or per image) and eraser.

Every random number comes from the ``numpy.random.Generator`` handed in, never from torch's
or numpy's global state, so a sample is reproducible from its seed alone (torchvision's
``ColorJitter`` draws from torch's global RNG, which is why it is not used directly). The
parameter ranges and the random op order are torchvision's; the ops are those of
:mod:`.colour_ops`, torchvision's functional formulas on channels-last float32 arrays (equal
to them up to float rounding, and much faster on full frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from datamodules.transforms import colour_ops
from datamodules.transforms.spatial import check_probability

#: (y0, x0, y1, x1) of an erased box, clipped to the image, half-open
Box = tuple[int, int, int, int]


class JitterDraw(NamedTuple):
    """One draw of the jitter: op order (0 brightness, 1 contrast, 2 saturation, 3 hue) and
    factors; ``None`` marks an op switched off (strength 0), which is skipped."""

    order: tuple[int, ...]
    brightness: float | None
    contrast: float | None
    saturation: float | None
    hue: float | None


@dataclass(frozen=True, kw_only=True)
class ColourJitter:
    """``ColorJitter(brightness, contrast, saturation, hue)`` on an image pair.

    Factors as torchvision: brightness/contrast/saturation from ``U(max(0, 1 - s), 1 + s)``,
    hue shift from ``U(-hue, hue)`` (fraction of the hue circle), the four ops in a random
    order. With probability ``asymmetric_prob`` each image gets its own draw; otherwise one
    draw is applied to both images stacked vertically (as RAFT), so the contrast mean is
    that of the pair and the two images change identically.

    Args:
        brightness, contrast, saturation: strengths >= 0 (0 switches the op off).
        hue: strength in [0, 0.5].
        asymmetric_prob: probability of independent jitter per image.
    """

    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4
    hue: float = 0.5 / math.pi
    asymmetric_prob: float = 0.2

    def __post_init__(self) -> None:
        for name in ("brightness", "contrast", "saturation"):
            if getattr(self, name) < 0:
                raise ValueError(f"ColourJitter {name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.hue <= 0.5:
            raise ValueError(f"ColourJitter hue must be in [0, 0.5], got {self.hue}")
        check_probability("ColourJitter asymmetric_prob", self.asymmetric_prob)

    def draw(self, rng: np.random.Generator) -> JitterDraw:
        """Draw an op order and the four factors (always five draws, whatever is off)."""
        order = tuple(int(i) for i in rng.permutation(4))
        factors = []
        for strength in (self.brightness, self.contrast, self.saturation):
            value = float(rng.uniform(max(0.0, 1.0 - strength), 1.0 + strength))
            factors.append(value if strength > 0 else None)
        hue = float(rng.uniform(-self.hue, self.hue))
        return JitterDraw(order, *factors, hue if self.hue > 0 else None)

    @staticmethod
    def apply(image: np.ndarray, draw: JitterDraw) -> np.ndarray:
        """Apply ``draw`` to a ``(H,W,3)`` uint8 RGB image; returns ``(H,W,3)`` uint8.

        The ops run in float32 on [0, 1] and the result is rounded once at the end; the
        contrast mean is over the whole ``image``.
        """
        work = colour_ops.to_float(image)  # [H, W, 3] in [0, 1]
        ops = (
            colour_ops.adjust_brightness,
            colour_ops.adjust_contrast,
            colour_ops.adjust_saturation,
            colour_ops.adjust_hue,
        )
        values = (draw.brightness, draw.contrast, draw.saturation, draw.hue)
        for index in draw.order:
            if values[index] is not None:
                work = ops[index](work, values[index])
        return colour_ops.to_uint8(work)  # [H, W, 3]

    def __call__(
        self, image1: np.ndarray, image2: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Jitter a pair of ``(H,W,3)`` uint8 images of one size; returns new arrays."""
        if rng.random() < self.asymmetric_prob:
            return self.apply(image1, self.draw(rng)), self.apply(image2, self.draw(rng))
        stacked = self.apply(np.concatenate([image1, image2], axis=0), self.draw(rng))  # [2H,W,3]
        return stacked[: image1.shape[0]].copy(), stacked[image1.shape[0] :].copy()


@dataclass(frozen=True, kw_only=True)
class Eraser:
    """RAFT's occlusion augmentation: with ``prob``, fill 1 to ``max_boxes`` boxes with the
    image's mean colour (computed once, before any box, and rounded to uint8).

    Each box has its top-left corner uniform over the image and sides from
    ``[min_size, max_size)`` px (RAFT's ``randint(50, 100)``), clipped at the image border.
    """

    prob: float = 0.5
    min_size: int = 50
    max_size: int = 100
    max_boxes: int = 2

    def __post_init__(self) -> None:
        check_probability("Eraser prob", self.prob)
        if not 0 < self.min_size < self.max_size:
            raise ValueError(
                f"Eraser needs 0 < min_size < max_size, got {self.min_size}, {self.max_size}"
            )
        if self.max_boxes < 1:
            raise ValueError(f"Eraser max_boxes must be >= 1, got {self.max_boxes}")

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, list[Box]]:
        """Erase boxes of a ``(H,W,3)`` uint8 image; returns ``(new image, boxes)``."""
        if rng.random() >= self.prob:
            return image, []
        height, width = image.shape[:2]
        # exact (an integer sum over float64); numpy's mean over an (N, 3) axis is ~40x slower
        mean = np.round(cv2.mean(np.ascontiguousarray(image))[:3]).astype(np.uint8)  # (3,)
        out = image.copy()
        boxes: list[Box] = []
        for _ in range(int(rng.integers(1, self.max_boxes + 1))):
            x0 = int(rng.integers(0, width))
            y0 = int(rng.integers(0, height))
            dx = int(rng.integers(self.min_size, self.max_size))
            dy = int(rng.integers(self.min_size, self.max_size))
            box = (y0, x0, min(y0 + dy, height), min(x0 + dx, width))
            out[box[0] : box[2], box[1] : box[3]] = mean
            boxes.append(box)
        return out, boxes


#: RAFT's dense-flow jitter: ColorJitter(0.4, 0.4, 0.4, 0.5/pi), asymmetric with p = 0.2
DENSE_JITTER = ColourJitter()
#: RAFT's sparse-flow jitter: ColorJitter(0.3, 0.3, 0.3, 0.3/pi), always symmetric
SPARSE_JITTER = ColourJitter(
    brightness=0.3, contrast=0.3, saturation=0.3, hue=0.3 / math.pi, asymmetric_prob=0.0
)
#: RAFT's eraser: p = 0.5, 1-2 boxes of 50-100 px
ERASER = Eraser()
