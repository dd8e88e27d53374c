"""Two-view depth: ``depth`` targets with cameras, Abs Rel / Sq Rel / RMSE metrics."""

from __future__ import annotations

from typing import Any

from torch import Tensor

from geovit.geometry import Cameras, DepthGeometry
from geovit.metrics import DepthMetrics
from geovit.tasks.base import GeometryTask, render_scalar

#: the training error logged next to the loss, in the units the loss compares
TRAIN_ERRORS = {"displacement": "epe", "inverse_depth": "abs_inverse_error", "depth": "abs_error"}


class DepthTask(GeometryTask):
    """Unrectified two-view depth (see ``GeometryTask`` for arguments).

    What the network estimates is the geometry's ``parameterisation``
    (:class:`~geovit.geometry.DepthGeometry`: the paper's pixel displacement to
    view 2, inverse depth, or depth). The loss is taken in those units, with the
    ground-truth depth converted by the cameras; validation, test and predict
    report depth (``(B,1,H,W)``, the dataset's units) converted back.

    The default metric is ``DepthMetrics()`` (unimatch's DeMoN range 0.5-10 m);
    configure another range through ``metric``. Tiled inference is refused:
    tiles would need their own principal points.
    """

    geometry_type = DepthGeometry
    target_key = "depth"
    default_max_magnitude = None
    supports_tiling = False

    @property
    def train_error(self) -> str:  # type: ignore[override]
        """``train/epe`` (px) for displacement, ``train/abs_error`` for depth, etc."""
        return TRAIN_ERRORS[self.model.geometry.parameterisation]

    def default_metric(self) -> DepthMetrics:
        return DepthMetrics()

    def cameras(self, batch: dict[str, Any]) -> Cameras:
        return Cameras(batch["intrinsics1"], batch["intrinsics2"], batch["pose"])

    def render(self, prediction: Tensor, target: Tensor | None, valid: Tensor | None) -> list:
        return render_scalar(prediction, target, valid)
