"""What differs between the flow, stereo and depth tasks inside the refinement loop.

The loop (:class:`geovit.model.GeoViT`) keeps one full-resolution *estimate*
``g`` per task and needs four things from it: the flow that warps image 2,
its version on the feature grid for the head, how a head's residual updates
it, and what each step returns (``output``). The task
(:class:`geovit.tasks.base.GeometryTask`) needs two more: the ground truth in
the units of that output, for the loss (``loss_target``), and the prediction it
reports and evaluates, from the final output (``report``). A
:class:`Geometry` answers those.

============== ================= ====================== ================= ================
task           estimate g        flow used for warping  loss compares g    reported
               (B,D,H,W)                                with               prediction
============== ================= ====================== ================= ================
flow           flow, D=2         g                      the flow           g
stereo         (u, 0), D=2       g (1-D, y kept at 0)   (output ``-u``)    disparity ``-u``
                                                        the disparity
depth,         flow to view 2,   g                      GT depth -> flow   depth
displacement   D=2                                      with the cameras   triangulated
                                                                           from g
depth,         1 / depth, D=1    inverse depth -> flow  1 / GT depth       ``1 / g``
inverse_depth                    with the cameras
depth, depth   depth, D=1        depth -> flow with     GT depth           g
                                 the cameras
============== ================= ====================== ================= ================

Stereo runs as 1-D flow so that a flow model's head (2 channels) initialises
the stereo model unchanged; the disparity of the left image is ``d = -u``.
In evaluation mode it is clamped to ``d >= 0``; in training it is not, so a
negative estimate still gets a gradient.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from geovit.ops import depth_to_flow, flow_to_depth
from geovit.ops.geometry import inverse_depth_to_flow

DepthParameterisation = Literal["displacement", "inverse_depth", "depth"]
#: a depth batch's camera keys and each matrix's shape (per sample; batched: ``(B, *shape)``)
CAMERA_SHAPES: dict[str, tuple[int, int]] = {
    "intrinsics1": (3, 3),
    "intrinsics2": (3, 3),
    "pose": (4, 4),
}


@dataclass
class Cameras:
    """Pinhole cameras of a depth pair.

    Attributes:
        intrinsics1, intrinsics2: ``(B,3,3)`` pixel-unit camera matrices.
        pose: ``(B,4,4)`` rigid transform from camera-1 to camera-2 coordinates.
    """

    intrinsics1: Tensor
    intrinsics2: Tensor
    pose: Tensor

    def shifted(self, dx: float, dy: float) -> Cameras:
        """The same cameras for images padded by ``dx`` columns left and ``dy`` rows on top."""
        shift = torch.eye(3, dtype=self.intrinsics1.dtype, device=self.intrinsics1.device)
        shift[0, 2], shift[1, 2] = dx, dy
        return Cameras(shift @ self.intrinsics1, shift @ self.intrinsics2, self.pose)


class Geometry:
    """Base: a task's estimate, its warping flow, its update, its loss units and its prediction.

    Attributes:
        channels: channel count ``D`` of the estimate (what the head updates).
        scale_values: whether values are in pixels and scale with resolution
            (flow, disparity, displacement) or not (depth, inverse depth).
    """

    channels: int
    scale_values: bool

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def init(self, batch: int, height: int, width: int, like: Tensor) -> Tensor:
        """``g_0 = 0``: ``(B, D, H, W)`` zeros (float32, on ``like``'s device)."""
        return torch.zeros(batch, self.channels, height, width, device=like.device)

    def to_flow(self, estimate: Tensor, cameras: Cameras | None) -> Tensor:
        """``(B,2,H,W)`` flow in pixels that warps image 2 onto image 1."""
        raise NotImplementedError

    def downsample(self, estimate: Tensor, factor: int) -> Tensor:
        """Area average onto the feature grid; pixel values divided by ``factor``."""
        low = F.avg_pool2d(estimate, factor)  # [B, D, H/f, W/f]
        return low / factor if self.scale_values else low

    def update(self, estimate: Tensor, delta: Tensor) -> Tensor:
        """``g_t = g_{t-1} + delta``."""
        return estimate + delta

    def output(self, estimate: Tensor, *, training: bool) -> Tensor:
        """What the model returns at each step; the sequence loss compares it with
        :meth:`loss_target`."""
        return estimate

    def loss_target(
        self, target: Tensor, valid: Tensor, cameras: Cameras | None
    ) -> tuple[Tensor, Tensor]:
        """The batch's ground truth in the units of :meth:`output`, and where it is defined.

        Args:
            target: the task's ground truth (flow, disparity or depth, ``(B,C,H,W)``).
            valid: bool, ``(B,H,W)`` or ``(B,1,H,W)``; returned in the same shape.
            cameras: the depth task's cameras, in pixels of ``target``.
        """
        return target, valid

    def report(self, output: Tensor, cameras: Cameras | None) -> Tensor:
        """The task's prediction from the model's final output (what metrics and writers see)."""
        return output


class FlowGeometry(Geometry):
    """Optical flow: the estimate is the flow itself."""

    channels = 2
    scale_values = True

    def to_flow(self, estimate: Tensor, cameras: Cameras | None) -> Tensor:
        return estimate


class StereoGeometry(Geometry):
    """Stereo as 1-D flow ``(u, 0)``; the prediction is the disparity ``-u``."""

    channels = 2
    scale_values = True

    def to_flow(self, estimate: Tensor, cameras: Cameras | None) -> Tensor:
        return estimate

    def update(self, estimate: Tensor, delta: Tensor) -> Tensor:
        updated = estimate + delta
        return torch.cat([updated[:, :1], torch.zeros_like(updated[:, 1:])], dim=1)

    def output(self, estimate: Tensor, *, training: bool) -> Tensor:
        disparity = -estimate[:, :1]  # [B, 1, H, W]
        return disparity if training else disparity.clamp(min=0)


class DepthGeometry(Geometry):
    """Two-view depth of view 1, estimated in one of three parameterisations.

    * ``"displacement"`` (the paper, section 3.3: "we first convert the depth
      representation to pixel displacement using camera parameters, and convert
      the prediction results back to depth"): the estimate is the 2-channel flow
      from view 1 to view 2 in pixels, which warps image 2 as it is; the loss
      compares it with the flow the ground-truth depth induces
      (:func:`~geovit.ops.depth_to_flow`; pixels whose ground-truth point lands
      behind camera 2 leave the loss); the reported depth is triangulated from
      the estimated flow with the cameras
      (:func:`~geovit.ops.flow_to_depth`: least squares along the epipolar ray).
      Where depth cannot be triangulated the reported depth is 0 (unknown): the
      parallax between the observation and the image of the point at infinity
      is below ``min_parallax`` px (zero baseline or a pure rotation, where
      depth is unobservable at every pixel; the epipole), or the point lands
      behind a camera. :class:`~geovit.metrics.DepthMetrics` counts such pixels
      at its ``min_depth`` (an error, not dropped). The head works in pixels
      (``scale_values = True``) and has the flow head's 2 channels, so a flow
      model initialises it unchanged.
    * ``"inverse_depth"``: the estimate is ``1 / depth`` (``(B,1,H,W)``, per
      depth unit), warped through :func:`~geovit.ops.inverse_depth_to_flow`
      (``0`` is a point at infinity, whose flow is the rotation's; a negative
      estimate warps as ``0``); the loss compares it with ``1 / GT depth``; the
      reported depth is ``1 / g`` where ``g > 0``, else 0 (unknown).
    * ``"depth"``: the estimate is metric depth ``(B,1,H,W)``, turned into flow
      with the cameras for the warp; loss and report in depth units. At
      ``g_0 = 0`` every depth is invalid, so the first warp is the identity.

    Args:
        parameterisation: what the head estimates (see above). The class default
            stays ``"depth"`` (the code before the paper's reading was added);
            ``configs/depth/`` use ``"displacement"``.
        min_parallax: ``"displacement"`` only: the triangulation threshold in
            pixels (:func:`~geovit.ops.flow_to_depth`).
    """

    def __init__(
        self, *, parameterisation: DepthParameterisation = "depth", min_parallax: float = 1e-3
    ) -> None:
        if parameterisation not in ("displacement", "inverse_depth", "depth"):
            raise ValueError(
                f"DepthGeometry: parameterisation must be 'displacement', 'inverse_depth' or "
                f"'depth', got {parameterisation!r}"
            )
        if not min_parallax > 0:
            raise ValueError(f"DepthGeometry: min_parallax must be > 0 px, got {min_parallax}")
        self.parameterisation: DepthParameterisation = parameterisation
        self.min_parallax = float(min_parallax)
        self.channels = 2 if parameterisation == "displacement" else 1
        self.scale_values = parameterisation == "displacement"

    def __repr__(self) -> str:
        return f"DepthGeometry(parameterisation={self.parameterisation!r})"

    def to_flow(self, estimate: Tensor, cameras: Cameras | None) -> Tensor:
        if self.parameterisation == "displacement":
            return estimate
        k1, k2, pose = _unpack(cameras, "to_flow")
        if self.parameterisation == "inverse_depth":
            flow, _ = inverse_depth_to_flow(estimate.clamp(min=0), k1, k2, pose)
        else:
            flow, _ = depth_to_flow(estimate, k1, k2, pose)
        return flow

    def loss_target(
        self, target: Tensor, valid: Tensor, cameras: Cameras | None
    ) -> tuple[Tensor, Tensor]:
        """Ground-truth depth ``(B,1,H,W)`` as flow ``(B,2,H,W)``, inverse depth or depth.

        ``valid`` keeps its shape; pixels without a finite positive depth (and, for
        ``"displacement"``, those whose point lands behind camera 2) become invalid and
        their target 0.
        """
        if self.parameterisation == "depth":
            return target, valid
        if target.ndim != 4 or target.shape[1] != 1:
            raise ValueError(
                f"DepthGeometry.loss_target expects depth (B,1,H,W), got {tuple(target.shape)}"
            )
        mask = valid.reshape(target.shape) & torch.isfinite(target) & (target > 0)
        if self.parameterisation == "displacement":
            k1, k2, pose = _unpack(cameras, "loss_target")
            flow, projects = depth_to_flow(target, k1, k2, pose)
            mask = mask & projects
            return torch.where(mask, flow, torch.zeros_like(flow)), mask.reshape(valid.shape)
        inverse = 1.0 / torch.where(mask, target, torch.ones_like(target))
        return torch.where(mask, inverse, torch.zeros_like(inverse)), mask.reshape(valid.shape)

    def report(self, output: Tensor, cameras: Cameras | None) -> Tensor:
        """Depth ``(B,1,H,W)`` from the final output; 0 where it is unknown (see the class)."""
        if self.parameterisation == "depth":
            return output
        if self.parameterisation == "inverse_depth":
            positive = output > 0
            depth = 1.0 / torch.where(positive, output, torch.ones_like(output))
            return torch.where(positive, depth, torch.zeros_like(depth))
        k1, k2, pose = _unpack(cameras, "report")
        depth, _ = flow_to_depth(output, k1, k2, pose, min_parallax=self.min_parallax)
        return depth


def _unpack(cameras: Cameras | None, what: str) -> tuple[Tensor, Tensor, Tensor]:
    if cameras is None:
        raise ValueError(f"DepthGeometry.{what} needs cameras (intrinsics1, intrinsics2, pose)")
    return cameras.intrinsics1, cameras.intrinsics2, cameras.pose
