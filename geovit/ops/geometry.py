"""Conversions between disparity, depth and optical flow.

Conventions: flow ``(B,2,H,W)`` in pixels (channel 0 = x right, 1 = y down), disparity
``(B,1,H,W)`` >= 0 px with the left image as reference, depth ``(B,1,H,W)`` camera-z depth in
the dataset's metric units. Intrinsics ``K`` are ``(B,3,3)`` pinhole matrices with last row
``(0, 0, 1)`` in the pixel-centre convention of :mod:`geovit.ops.grid` (integer coordinates
are pixel centres). ``T_1to2`` is ``(B,4,4)``: ``X2 = R X1 + t`` maps camera-1 coordinates to
camera-2 coordinates (a world-to-camera pose ``[R|t]`` per view gives
``T_1to2 = T_2 @ inverse(T_1)``).

The geometric ops run in float32 with autocast disabled: depth-to-pixel projections of
1000-px images need more precision than bf16's 8 bits.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from geovit.ops.grid import coords_grid


def disparity_to_flow(disp: Tensor) -> Tensor:
    """Left-image disparity as the flow into the right image.

    Args:
        disp: ``(B,1,H,W)`` disparity in pixels (>= 0, left image reference).

    Returns:
        ``(B,2,H,W)`` flow ``(-d, 0)``: a left pixel at x is seen at ``x - d`` in the right image.
    """
    if disp.ndim != 4 or disp.shape[1] != 1:
        raise ValueError(f"disparity_to_flow expects disp (B,1,H,W), got {tuple(disp.shape)}")
    return torch.cat((-disp, torch.zeros_like(disp)), dim=1)


def flow_to_disparity(flow: Tensor) -> Tensor:
    """Disparity from a left-to-right flow: ``-flow_x``.

    The y component is dropped, and ``-u`` is returned as is (it may be negative for a bad
    estimate): the caller clamps if it needs ``d >= 0``.

    Args:
        flow: ``(B,2,H,W)`` flow in pixels from the left into the right image.

    Returns:
        ``(B,1,H,W)`` disparity in pixels.
    """
    if flow.ndim != 4 or flow.shape[1] != 2:
        raise ValueError(f"flow_to_disparity expects flow (B,2,H,W), got {tuple(flow.shape)}")
    return -flow[:, :1]


class Reprojection(NamedTuple):
    """View-1 pixels moved into view 2 (see :func:`reproject`)."""

    points: Tensor  # (B,2,H,W) pixel coordinates (x, y) in view 2, 0 where invalid
    depth: Tensor  # (B,1,H,W) camera-2 z of each view-1 point, 0 where invalid
    valid: Tensor  # (B,1,H,W) bool


def _check_geometry(
    name: str, field: Tensor, channels: int, k1: Tensor, k2: Tensor, t: Tensor
) -> None:
    if field.ndim != 4 or field.shape[1] != channels:
        raise ValueError(
            f"{name} expects a (B,{channels},H,W) field, got shape {tuple(field.shape)}"
        )
    b = field.shape[0]
    for label, matrix, size in (("K1", k1, 3), ("K2", k2, 3), ("T_1to2", t, 4)):
        if matrix.shape != (b, size, size):
            raise ValueError(
                f"{name} expects {label} of shape ({b},{size},{size}) for a field of shape "
                f"{tuple(field.shape)}, got {tuple(matrix.shape)}"
            )


def inverse_3x3(matrix: Tensor) -> Tensor:
    """Inverse of ``(..., 3, 3)`` matrices in closed form (adjugate over determinant).

    Elementwise ops only, so it traces into an ONNX graph (which has no linear-solve or
    inverse operator) and runs per matrix without a LAPACK call. For camera intrinsics (a
    positive upper-triangular matrix) it matches ``torch.linalg.inv`` to float rounding;
    a singular matrix gives non-finite entries.
    """
    r0, r1, r2 = matrix[..., 0, :], matrix[..., 1, :], matrix[..., 2, :]  # rows, (..., 3)
    # the adjugate's columns are cross products of the rows, A adj(A) = det(A) I (written out:
    # torch.linalg.cross has no ONNX export)
    c0, c1, c2 = _cross(r1, r2), _cross(r2, r0), _cross(r0, r1)
    adjugate = torch.stack((c0, c1, c2), dim=-1)  # (..., 3, 3)
    det = (r0 * c0).sum(-1)  # (...,)
    return adjugate / det[..., None, None]


def _cross(a: Tensor, b: Tensor) -> Tensor:
    """``a x b`` over the last dimension (size 3)."""
    ax, ay, az = a.unbind(-1)
    bx, by, bz = b.unbind(-1)
    return torch.stack((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx), dim=-1)


def _epipolar_terms(
    k1: Tensor, k2: Tensor, t_1to2: Tensor, height: int, width: int
) -> tuple[Tensor, Tensor, Tensor]:
    """``a = K2 R K1^-1 [u,v,1]`` ``(B,3,H*W)``, ``b = K2 t`` ``(B,3,1)`` and the pixels.

    A view-1 pixel with depth ``d`` lands at homogeneous ``d a + b`` in view 2 (the z entry is
    the camera-2 depth because the last row of ``K2`` is ``(0, 0, 1)``). The pixels are
    ``(B,2,H*W)``.
    """
    k1, k2, t_1to2 = k1.float(), k2.float(), t_1to2.float()
    batch = k1.shape[0]
    pixels = coords_grid(batch, height, width, device=k1.device).reshape(batch, 2, -1)
    ones = torch.ones_like(pixels[:, :1])
    homogeneous = torch.cat((pixels, ones), dim=1)  # (B,3,N)
    rays = inverse_3x3(k1) @ homogeneous  # (B,3,N) K1^-1 [u,v,1], z = 1
    rotation, translation = t_1to2[:, :3, :3], t_1to2[:, :3, 3:]  # (B,3,3), (B,3,1)
    a = k2 @ (rotation @ rays)  # (B,3,N)
    b = k2 @ translation  # (B,3,1)
    return a, b, pixels


def reproject(
    depth: Tensor, k1: Tensor, k2: Tensor, t_1to2: Tensor, *, eps: float = 1e-6
) -> Reprojection:
    """Lift view-1 pixels with ``depth`` and ``K1^-1``, move them by ``T_1to2``, project with K2.

    Args:
        depth: ``(B,1,H,W)`` camera-z depth of view 1; ``<= 0`` or non-finite = unknown.
        k1, k2: ``(B,3,3)`` intrinsics of views 1 and 2.
        t_1to2: ``(B,4,4)`` rigid transform from camera-1 to camera-2 coordinates.
        eps: points with camera-2 depth ``z2 <= eps`` (behind or on camera 2) are invalid.

    Returns:
        :class:`Reprojection` with float32 ``points`` (B,2,H,W), ``depth`` (B,1,H,W) z2 and
        ``valid`` (B,1,H,W); ``points`` and ``depth`` are 0 where invalid. Differentiable
        w.r.t. all inputs where valid (and finite-gradient everywhere).
    """
    _check_geometry("reproject", depth, 1, k1, k2, t_1to2)
    b, _, h, w = depth.shape
    with torch.autocast(device_type=depth.device.type, enabled=False):
        a, offset, _ = _epipolar_terms(k1, k2, t_1to2, h, w)
        d = depth.float().reshape(b, 1, h * w)  # (B,1,N)
        known = torch.isfinite(d) & (d > 0)
        d = torch.where(known, d, torch.zeros_like(d))
        moved = d * a + offset  # (B,3,N) homogeneous pixel in view 2, z = camera-2 depth
        z2 = moved[:, 2:]  # (B,1,N)
        valid = known & (z2 > eps)
        valid = valid & torch.isfinite(moved).all(dim=1, keepdim=True)
        # a safe divisor keeps the gradient finite at masked pixels (0 * inf would be NaN)
        z_safe = torch.where(valid, z2, torch.ones_like(z2))
        points = moved[:, :2] / z_safe  # (B,2,N)
        points = torch.where(valid, points, torch.zeros_like(points))
        z2 = torch.where(valid, z2, torch.zeros_like(z2))
    return Reprojection(
        points=points.reshape(b, 2, h, w),
        depth=z2.reshape(b, 1, h, w),
        valid=valid.reshape(b, 1, h, w),
    )


def depth_to_flow(
    depth: Tensor, k1: Tensor, k2: Tensor, t_1to2: Tensor, *, eps: float = 1e-6
) -> tuple[Tensor, Tensor]:
    """Optical flow from view 1 to view 2 induced by view-1 depth and the relative pose.

    Args:
        depth: ``(B,1,H,W)`` camera-z depth of view 1; ``<= 0`` or non-finite = unknown.
        k1, k2: ``(B,3,3)`` intrinsics; t_1to2: ``(B,4,4)`` camera-1 to camera-2 transform.
        eps: points with camera-2 depth ``<= eps`` are invalid.

    Returns:
        ``(flow, valid)``: float32 flow ``(B,2,H,W)`` = projection in view 2 minus the view-1
        pixel, 0 where invalid; ``valid`` ``(B,1,H,W)`` bool, False where the depth is unknown
        or the point lands behind camera 2. A pure sideways move of camera 2 by ``+b`` along
        x (``t = (-b, 0, 0)``) with equal intrinsics gives the stereo flow ``(-f b / depth, 0)``.
    """
    projected = reproject(depth, k1, k2, t_1to2, eps=eps)
    b, _, h, w = depth.shape
    pixels = coords_grid(b, h, w, device=depth.device)
    flow = torch.where(projected.valid, projected.points - pixels, torch.zeros_like(pixels))
    return flow, projected.valid


def inverse_depth_to_flow(
    inverse_depth: Tensor, k1: Tensor, k2: Tensor, t_1to2: Tensor, *, eps: float = 1e-6
) -> tuple[Tensor, Tensor]:
    """Flow from view 1 to view 2 induced by view-1 *inverse* depth ``w = 1 / depth``.

    A pixel with depth ``d`` lands at homogeneous ``d a + b`` (see :func:`reproject`), the same
    point as ``a + w b``, which stays finite at ``w = 0``: a point at infinity, whose flow is
    the one the rotation alone induces. So unlike :func:`depth_to_flow` of ``1 / w``, the flow
    is continuous through ``w = 0``.

    Args:
        inverse_depth: ``(B,1,H,W)`` in 1 / depth units; ``< 0`` or non-finite = unknown.
        k1, k2: ``(B,3,3)`` intrinsics; t_1to2: ``(B,4,4)`` camera-1 to camera-2 transform.
        eps: points with ``a_z + w b_z <= eps`` (camera-2 depth over camera-1 depth: the point
            lies behind or on camera 2) are invalid.

    Returns:
        ``(flow, valid)``: float32 flow ``(B,2,H,W)``, 0 where invalid, and ``(B,1,H,W)`` bool.
        For ``w > 0`` it equals ``depth_to_flow(1 / w)``.
    """
    _check_geometry("inverse_depth_to_flow", inverse_depth, 1, k1, k2, t_1to2)
    b, _, h, w = inverse_depth.shape
    with torch.autocast(device_type=inverse_depth.device.type, enabled=False):
        a, offset, pixels = _epipolar_terms(k1, k2, t_1to2, h, w)
        inverse = inverse_depth.float().reshape(b, 1, h * w)  # (B,1,N)
        known = torch.isfinite(inverse) & (inverse >= 0)
        inverse = torch.where(known, inverse, torch.zeros_like(inverse))
        moved = a + inverse * offset  # (B,3,N) homogeneous pixel in view 2, z = z2 / d
        ratio = moved[:, 2:]  # (B,1,N)
        valid = known & (ratio > eps) & torch.isfinite(moved).all(dim=1, keepdim=True)
        safe = torch.where(valid, ratio, torch.ones_like(ratio))
        flow = moved[:, :2] / safe - pixels  # (B,2,N)
        flow = torch.where(valid, flow, torch.zeros_like(flow))
    return flow.reshape(b, 2, h, w), valid.reshape(b, 1, h, w)


def flow_to_depth(
    flow: Tensor, k1: Tensor, k2: Tensor, t_1to2: Tensor, *, min_parallax: float = 1e-3
) -> tuple[Tensor, Tensor]:
    """Two-view triangulation of view-1 depth from flow along the known epipolar geometry.

    With ``a = K2 R K1^-1 [u,v,1]``, ``b = K2 t`` and the observed ``p2 = p1 + flow``, the
    projection ``p2 = (d a_xy + b_xy) / (d a_z + b_z)`` gives two linear equations
    ``c d = e`` with ``c = a_z p2 - a_xy`` and ``e = b_xy - b_z p2``, solved in least squares:
    ``d = sum(c e) / sum(c c)``. ``|c| = a_z |p2 - p_inf|`` is the parallax (in pixels, as
    ``a_z`` is ~1 for moderate rotations) between the observation and the image of the point
    at infinity.

    Zero baseline (``t = 0``): depth is unobservable. Then ``e = 0`` so ``d = 0`` and, for a
    flow consistent with the rotation, also ``c = 0``; every pixel comes back invalid. In
    general ``valid`` is False where ``sum(c c) < min_parallax**2`` (the point is at infinity
    or the baseline too small to tell), where ``d <= 0`` or the point's camera-2 depth
    ``d a_z + b_z <= 0`` (behind a camera), or where the input is non-finite; depth is 0
    there. Differentiable w.r.t. all inputs where valid.

    Args:
        flow: ``(B,2,H,W)`` flow from view 1 to view 2 in pixels.
        k1, k2: ``(B,3,3)`` intrinsics; t_1to2: ``(B,4,4)`` camera-1 to camera-2 transform.
        min_parallax: parallax threshold in pixels.

    Returns:
        ``(depth, valid)``: float32 ``(B,1,H,W)`` camera-1 z depth and ``(B,1,H,W)`` bool.
    """
    _check_geometry("flow_to_depth", flow, 2, k1, k2, t_1to2)
    b, _, h, w = flow.shape
    with torch.autocast(device_type=flow.device.type, enabled=False):
        a, offset, pixels = _epipolar_terms(k1, k2, t_1to2, h, w)
        p2 = pixels + flow.float().reshape(b, 2, h * w)  # (B,2,N)
        c = a[:, 2:] * p2 - a[:, :2]  # (B,2,N)
        e = offset[:, :2] - offset[:, 2:] * p2  # (B,2,N)
        numerator = (c * e).sum(dim=1, keepdim=True)  # (B,1,N)
        denominator = (c * c).sum(dim=1, keepdim=True)  # (B,1,N)
        enough = torch.isfinite(denominator) & (denominator >= min_parallax**2)
        d = numerator / torch.where(enough, denominator, torch.ones_like(denominator))
        z2 = d * a[:, 2:] + offset[:, 2:]  # (B,1,N) camera-2 depth of the triangulated point
        valid = enough & torch.isfinite(d) & (d > 0) & (z2 > 0)
        d = torch.where(valid, d, torch.zeros_like(d))
    return d.reshape(b, 1, h, w), valid.reshape(b, 1, h, w)
