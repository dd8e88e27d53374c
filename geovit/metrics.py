"""Benchmark metrics for flow, stereo and depth as ``torchmetrics.Metric`` subclasses.

Every state is a sum (``dist_reduce_fx="sum"``): float64 sums and int64 counts, so
merging shards (DDP, or :meth:`Metric.merge_state`) gives exactly the value of one
pass over the whole set, whatever the split.

Each output metric has its own reduction:

- ``"pixel"`` (default): averaged over all valid pixels of the whole set (pooled).
  This is the Sintel convention and KITTI's Fl-all.
- ``"image"``: computed per image (mean over the image's valid pixels), then
  averaged over images; images without a valid pixel are skipped (counted in
  ``skipped_images``). RAFT's and FlowFormer's KITTI "EPE" (``validate_kitti``)
  and unimatch's DeMoN depth numbers are per-image.

``reduction`` is one of the two for every output, or a mapping from output name
to reduction (names left out are ``"pixel"``). The KITTI-2015 flow protocol of
RAFT/FlowFormer (the paper's Table 1) is ``FlowMetrics(reduction={"epe": "image"})``
(:data:`KITTI_FLOW_REDUCTION`): EPE per image, Fl-all pooled over every valid pixel.

Both kinds of sums are kept whatever the reduction: per-pixel term sums with the
valid-pixel count (``pixels``), and sums of per-image values with the count of
images that had a valid pixel (``images``).

``compute()`` returns a dict of 0-dim float64 tensors plus int64 ``samples``
(images passed to ``update``) and ``skipped_images`` (images with no valid
pixel). A metric is NaN when nothing was valid.

Valid pixels: the given mask AND a finite target (non-finite ground truth is
treated as missing). Non-finite *predictions* are kept on purpose, so a broken
model shows up as NaN instead of being hidden.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar, Literal

import torch
from torch import Tensor
from torchmetrics import Metric

__all__ = [
    "KITTI_FLOW_REDUCTION",
    "DenseMetric",
    "DepthMetrics",
    "FlowMetrics",
    "StereoMetrics",
]

Reduction = Literal["pixel", "image"]
REDUCTIONS: tuple[str, ...] = ("pixel", "image")

#: RAFT's and FlowFormer's ``validate_kitti``: EPE averaged per image, Fl-all (and the
#: px thresholds, which they do not report) pooled over all valid pixels of the set.
KITTI_FLOW_REDUCTION: dict[str, Reduction] = {"epe": "image"}


class DenseMetric(Metric):
    """Base class: sums per-pixel ``terms`` over valid pixels, then ``finalize``.

    Subclasses set ``channels`` (required D), ``term_names`` (per-pixel
    quantities whose mean is needed) and ``metric_names`` (outputs of
    ``finalize``), and implement ``terms`` and ``finalize``.

    Args:
        reduction: ``"pixel"`` or ``"image"`` for every output, or a mapping
            ``{metric name: reduction}`` (outputs not named are ``"pixel"``).
    """

    is_differentiable: ClassVar[bool] = False
    full_state_update: ClassVar[bool] = False
    channels: ClassVar[int]
    term_names: ClassVar[tuple[str, ...]]
    metric_names: ClassVar[tuple[str, ...]]

    def __init__(self, *, reduction: Reduction | dict[str, Reduction] = "pixel") -> None:
        super().__init__()
        self.reductions: dict[str, Reduction] = self._parse_reduction(reduction)
        zero = torch.tensor(0.0, dtype=torch.float64)
        for name in self.term_names:  # pooled: sum over valid pixels of each term
            self.add_state(f"sum_{name}", default=zero.clone(), dist_reduce_fx="sum")
        for name in self.metric_names:  # per image: sum over images of each image's value
            self.add_state(f"image_sum_{name}", default=zero.clone(), dist_reduce_fx="sum")
        count = torch.tensor(0, dtype=torch.int64)
        self.add_state("pixels", default=count.clone(), dist_reduce_fx="sum")  # valid pixels
        self.add_state("images", default=count.clone(), dist_reduce_fx="sum")  # with a valid pixel
        self.add_state("samples", default=count.clone(), dist_reduce_fx="sum")
        self.add_state("skipped_images", default=count.clone(), dist_reduce_fx="sum")

    @classmethod
    def _parse_reduction(cls, reduction: object) -> dict[str, Reduction]:
        """``reduction`` -> ``{metric name: reduction}`` for every output, or ValueError."""
        where = f"{cls.__name__}(reduction=...)"
        if isinstance(reduction, str):
            if reduction not in REDUCTIONS:
                raise ValueError(
                    f"{where}: reduction must be 'pixel' or 'image', got {reduction!r}"
                )
            return dict.fromkeys(cls.metric_names, reduction)  # type: ignore[arg-type]
        if not isinstance(reduction, Mapping):
            raise ValueError(
                f"{where}: reduction must be 'pixel', 'image' or a mapping from metric name to "
                f"one of them, got {reduction!r}"
            )
        unknown = sorted(set(reduction) - set(cls.metric_names))
        if unknown:
            raise ValueError(
                f"{where}: unknown metric(s) {unknown}; {cls.__name__} reports "
                f"{list(cls.metric_names)}"
            )
        bad = {k: v for k, v in reduction.items() if v not in REDUCTIONS}
        if bad:
            raise ValueError(f"{where}: reductions must be 'pixel' or 'image', got {bad}")
        return {name: reduction.get(name, "pixel") for name in cls.metric_names}

    def terms(self, pred: Tensor, target: Tensor) -> dict[str, Tensor]:
        """Per-pixel terms: float64 (B,D,H,W) inputs -> ``term_names`` -> (B,H,W) float64."""
        raise NotImplementedError

    def finalize(self, means: dict[str, Tensor]) -> dict[str, Tensor]:
        """Means of the terms (any shape) -> ``metric_names`` (same shape)."""
        raise NotImplementedError

    def extra_mask(self, target: Tensor) -> Tensor:
        """(B,D,H,W) float target -> (B,H,W) bool of pixels a subclass also accepts."""
        return torch.ones_like(target[:, 0], dtype=torch.bool)

    def prepare(self, pred: Tensor) -> Tensor:
        """Hook to condition float64 predictions before ``terms`` (identity here)."""
        return pred

    def valid_mask(self, pred: Tensor, target: Tensor, valid: Tensor) -> Tensor:
        """Check shapes and return the (B,H,W) bool mask of pixels that count."""
        expected = f"(B,{self.channels},H,W)"
        if pred.ndim != 4 or pred.shape[1] != self.channels:
            raise ValueError(f"pred must have shape {expected}, got {tuple(pred.shape)}")
        if target.shape != pred.shape:
            raise ValueError(f"target {tuple(target.shape)} must match pred {tuple(pred.shape)}")
        if not (pred.is_floating_point() and target.is_floating_point()):
            raise ValueError(f"pred and target must be float, got {pred.dtype}, {target.dtype}")
        batch, _, height, width = pred.shape
        if valid.dtype != torch.bool:
            raise ValueError(f"valid must be a bool mask, got dtype {valid.dtype}")
        if valid.shape == (batch, 1, height, width):
            valid = valid[:, 0]  # (B,H,W)
        elif valid.shape != (batch, height, width):
            raise ValueError(
                f"valid must have shape (B,H,W) or (B,1,H,W) for pred {tuple(pred.shape)}, "
                f"got {tuple(valid.shape)}"
            )
        return valid & torch.isfinite(target).all(dim=1) & self.extra_mask(target)

    def update(self, pred: Tensor, target: Tensor, valid: Tensor) -> None:
        """Accumulate a batch.

        Args:
            pred: (B,D,H,W) float prediction.
            target: (B,D,H,W) float ground truth, same units.
            valid: (B,H,W) or (B,1,H,W) bool.
        """
        mask = self.valid_mask(pred, target, valid)  # (B,H,W)
        pred64, target64 = pred.detach().double(), target.detach().double()
        terms = self.terms(self.prepare(pred64), target64)
        # where(), not mask * term: a NaN term at an invalid pixel must not leak in.
        sums = {
            k: torch.where(mask, v, 0.0).flatten(1).sum(dim=1) for k, v in terms.items()
        }  # (B,)
        pixels = mask.flatten(1).sum(dim=1)  # (B,) int64
        has_pixels = pixels > 0
        self.samples += pred.shape[0]
        self.skipped_images += (~has_pixels).sum()
        for name in self.term_names:
            self._accumulate(f"sum_{name}", sums[name].sum())
        self.pixels += pixels.sum()
        means = {k: v / pixels.clamp(min=1) for k, v in sums.items()}  # (B,) per image
        for name, value in self.finalize(means).items():
            self._accumulate(f"image_sum_{name}", torch.where(has_pixels, value, 0.0).sum())
        self.images += has_pixels.sum()

    def _accumulate(self, state: str, value: Tensor) -> None:
        # Module.to(dtype) (Lightning's "true" half precision) also casts float states;
        # casting back keeps the sums float64 from the first update on.
        setattr(self, state, getattr(self, state).double() + value)

    def compute(self) -> dict[str, Tensor]:
        """``metric_names`` (0-dim float64) plus ``samples``, ``skipped_images`` (int64)."""
        pooled = self.finalize(
            {name: getattr(self, f"sum_{name}") / self.pixels.double() for name in self.term_names}
        )
        images = self.images.double()
        result = {
            name: pooled[name] if how == "pixel" else getattr(self, f"image_sum_{name}") / images
            for name, how in self.reductions.items()
        }
        counts = {"samples": self.samples.clone(), "skipped_images": self.skipped_images.clone()}
        return {**result, **counts}


def _kitti_outlier(error: Tensor, magnitude: Tensor) -> Tensor:
    # KITTI devkit rule for Fl and D1: error > 3 px AND error > 5% of the true magnitude.
    return ((error > 3.0) & (error > 0.05 * magnitude)).double()


class FlowMetrics(DenseMetric):
    """Optical flow metrics on (B,2,H,W) flow in pixels.

    ``epe``: mean end-point error (L2 over the two channels), px.
    ``px1``/``px3``/``px5``: % of valid pixels with EPE < 1/3/5 px.
    ``fl_all``: KITTI Fl-all, % of valid pixels with EPE > 3 px and EPE > 5% of |gt|.

    Sintel: the default (everything pooled over pixels). KITTI-2015 as RAFT/FlowFormer
    evaluate it: ``FlowMetrics(reduction={"epe": "image"})`` (:data:`KITTI_FLOW_REDUCTION`).
    """

    channels: ClassVar[int] = 2
    term_names: ClassVar[tuple[str, ...]] = ("epe", "px1", "px3", "px5", "fl")
    metric_names: ClassVar[tuple[str, ...]] = ("epe", "px1", "px3", "px5", "fl_all")

    def terms(self, pred: Tensor, target: Tensor) -> dict[str, Tensor]:
        epe = torch.linalg.vector_norm(pred - target, dim=1)  # (B,H,W)
        magnitude = torch.linalg.vector_norm(target, dim=1)  # (B,H,W)
        return {
            "epe": epe,
            "px1": (epe < 1.0).double(),
            "px3": (epe < 3.0).double(),
            "px5": (epe < 5.0).double(),
            "fl": _kitti_outlier(epe, magnitude),
        }

    def finalize(self, means: dict[str, Tensor]) -> dict[str, Tensor]:
        return {
            "epe": means["epe"],
            "px1": 100.0 * means["px1"],
            "px3": 100.0 * means["px3"],
            "px5": 100.0 * means["px5"],
            "fl_all": 100.0 * means["fl"],
        }


class StereoMetrics(DenseMetric):
    """Disparity metrics on (B,1,H,W) disparity in pixels.

    ``epe``: mean |error|, px. ``bad_1``/``bad_2``/``bad_4``: % of valid pixels
    with |error| > 1/2/4 px (ETH3D bad-N). ``d1``: KITTI D1, % with
    |error| > 3 px and > 5% of the true disparity. Pooled over pixels by default; a
    per-image protocol is a ``reduction`` mapping, e.g. ``{"epe": "image"}`` (as for KITTI
    flow) or ``{"epe": "image", "bad_1": "image"}``.
    """

    channels: ClassVar[int] = 1
    term_names: ClassVar[tuple[str, ...]] = ("epe", "bad_1", "bad_2", "bad_4", "d1")
    metric_names: ClassVar[tuple[str, ...]] = term_names

    def terms(self, pred: Tensor, target: Tensor) -> dict[str, Tensor]:
        error = (pred - target).abs()[:, 0]  # (B,H,W)
        return {
            "epe": error,
            "bad_1": (error > 1.0).double(),
            "bad_2": (error > 2.0).double(),
            "bad_4": (error > 4.0).double(),
            "d1": _kitti_outlier(error, target[:, 0].abs()),
        }

    def finalize(self, means: dict[str, Tensor]) -> dict[str, Tensor]:
        return {"epe": means["epe"], **{k: 100.0 * means[k] for k in self.term_names[1:]}}


class DepthMetrics(DenseMetric):
    """Depth metrics on (B,1,H,W) depth in the dataset's metric units (m).

    Only pixels with ``min_depth < gt < max_depth`` count (unimatch's DeMoN
    evaluation uses 0.5-10 m with strict inequalities). Predictions are clamped
    from below to ``min_depth`` for every term, so that logs and ratios are
    defined and all metrics see the same prediction.

    ``abs_rel`` = mean |d - d*| / d*; ``sq_rel`` = mean (d - d*)^2 / d*;
    ``rmse`` = sqrt(mean (d - d*)^2) and ``rmse_log`` = sqrt(mean (ln d - ln d*)^2),
    the root taken after the set-level mean (``"pixel"``) or per image
    (``"image"``, as unimatch and DeMoN do); ``a1``/``a2``/``a3``: *fraction* in
    [0, 1] (as in the DeMoN/unimatch tables, not percent) of pixels with
    max(d/d*, d*/d) < 1.25^k.
    """

    channels: ClassVar[int] = 1
    term_names: ClassVar[tuple[str, ...]] = (
        "abs_rel", "sq_rel", "sq_err", "sq_log_err", "a1", "a2", "a3"
    )  # fmt: skip
    metric_names: ClassVar[tuple[str, ...]] = (
        "abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"
    )  # fmt: skip

    def __init__(
        self,
        *,
        min_depth: float = 0.5,
        max_depth: float = 10.0,
        reduction: Reduction | dict[str, Reduction] = "pixel",
    ) -> None:
        if not 0 < min_depth < max_depth:
            raise ValueError(
                f"need 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}"
            )
        super().__init__(reduction=reduction)
        self.min_depth = min_depth
        self.max_depth = max_depth

    def extra_mask(self, target: Tensor) -> Tensor:
        depth = target[:, 0]  # (B,H,W)
        return (depth > self.min_depth) & (depth < self.max_depth)

    def prepare(self, pred: Tensor) -> Tensor:
        return pred.clamp(min=self.min_depth)

    def terms(self, pred: Tensor, target: Tensor) -> dict[str, Tensor]:
        d, gt = pred[:, 0], target[:, 0]  # (B,H,W)
        ratio = torch.maximum(d / gt, gt / d)
        return {
            "abs_rel": (d - gt).abs() / gt,
            "sq_rel": (d - gt).square() / gt,
            "sq_err": (d - gt).square(),
            "sq_log_err": (d.log() - gt.log()).square(),
            "a1": (ratio < 1.25).double(),
            "a2": (ratio < 1.25**2).double(),
            "a3": (ratio < 1.25**3).double(),
        }

    def finalize(self, means: dict[str, Tensor]) -> dict[str, Tensor]:
        return {
            "abs_rel": means["abs_rel"],
            "sq_rel": means["sq_rel"],
            "rmse": means["sq_err"].sqrt(),
            "rmse_log": means["sq_log_err"].sqrt(),
            "a1": means["a1"],
            "a2": means["a2"],
            "a3": means["a3"],
        }
