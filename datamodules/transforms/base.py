"""The stages every augmentor shares: option checks, photometry, the RAFT resize draw.

:class:`PairAugmentor` is a field-less mixin for the frozen dataclass augmentors of
:mod:`.flow`, :mod:`.stereo` and :mod:`.depth`. It declares no dataclass fields, so each
augmentor keeps its own field order, defaults and keyword-only signature; it only reads the
fields they all have (``crop_size``, ``min_scale``, ``max_scale``, ``spatial_prob``,
``colour``, ``eraser``, ``pad`` and, where drawn, ``stretch_prob``/``max_stretch``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from datamodules.transforms.colour import ColourJitter, Eraser
from datamodules.transforms.spatial import (
    Size,
    check_crop_size,
    check_probability,
    check_scale_range,
    crop_reachable,
    draw_scale,
    sample_id,
)

RawSample = dict[str, Any]


class PairAugmentor:
    """Shared ``__post_init__`` checks and draws of an image-pair augmentor (see module doc).

    Subclasses set ``_probabilities`` (the probability fields to range-check, in order) and
    ``margin`` (px the scale floor keeps beyond the crop).
    """

    crop_size: tuple[int, int]
    min_scale: float
    max_scale: float
    spatial_prob: float
    colour: ColourJitter | None
    eraser: Eraser | None
    pad: bool
    # read only through _stretch, which an augmentor without these fields overrides
    stretch_prob: float
    max_stretch: float

    #: names of the probability fields, checked in this order
    _probabilities: ClassVar[tuple[str, ...]]
    #: the scale floor keeps this many px beyond the crop (RAFT)
    margin: ClassVar[int]

    def __post_init__(self) -> None:
        object.__setattr__(self, "crop_size", check_crop_size(self.crop_size))  # frozen
        check_scale_range(self.min_scale, self.max_scale)
        for name in self._probabilities:
            check_probability(name, getattr(self, name))
        max_stretch = self._stretch()[1]
        if max_stretch < 0:
            raise ValueError(f"max_stretch must be >= 0, got {max_stretch}")

    def check_sizes(self, dataset: str, sizes: Mapping[str, Size]) -> None:
        """Refuse, before training, a crop that some of ``sizes`` cannot give (unless ``pad``).

        The same rule as the per-sample refusal of :func:`~.spatial.draw_scale`, applied at
        setup to a few probed samples so that a crop larger than a dataset's images stops the
        run before its first step instead of when the first such sample is drawn.

        Args:
            dataset: the dataset's name, for the message.
            sizes: sample id -> ``(height, width)`` of its images.

        Raises:
            ValueError: naming the dataset, the crop, the first sample too small, the largest
                probed height and width and the largest scale.
        """
        if self.pad or not sizes:
            return
        small = [sid for sid, size in sizes.items()
                 if not crop_reachable(size, self.crop_size, self.max_scale)]  # fmt: skip
        if not small:
            return
        crop_h, crop_w = self.crop_size
        height, width = sizes[small[0]]
        top_h = max(size[0] for size in sizes.values())
        top_w = max(size[1] for size in sizes.values())
        largest = 2.0**self.max_scale
        raise ValueError(
            f"{dataset}: crop_size {crop_h}x{crop_w} is larger than its images: sample "
            f"{small[0]!r} is {height}x{width} px, {height * largest:.1f}x{width * largest:.1f} "
            f"at the largest scale 2^{self.max_scale}; the {len(sizes)} probed images are at "
            f"most {top_h}x{top_w} px ({len(small)} too small); use a smaller crop_size, a "
            "larger max_scale or pad: true"
        )

    def _stretch(self) -> tuple[float, float]:
        """``(stretch_prob, max_stretch)``; an augmentor without stretch fields overrides it."""
        return self.stretch_prob, self.max_stretch

    def _photometric(
        self, image1: np.ndarray, image2: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Colour jitter on the pair, then the eraser on image 2; ``(H,W,3)`` uint8 each."""
        if self.colour is not None:
            image1, image2 = self.colour(image1, image2, rng)
        if self.eraser is not None:
            image2, _ = self.eraser(image2, rng)
        return image1, image2

    def _draw_scale(
        self, rng: np.random.Generator, size: Size, sample: RawSample
    ) -> tuple[float, float] | None:
        """:func:`~.spatial.draw_scale` with this augmentor's options for a ``size`` sample."""
        stretch_prob, max_stretch = self._stretch()
        return draw_scale(
            rng,
            size=size,
            crop_size=self.crop_size,
            min_scale=self.min_scale,
            max_scale=self.max_scale,
            spatial_prob=self.spatial_prob,
            stretch_prob=stretch_prob,
            max_stretch=max_stretch,
            margin=self.margin,
            pad=self.pad,
            sid=sample_id(sample),
        )
