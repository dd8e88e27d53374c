"""Disparity/depth <-> flow: closed forms (stereo relation), round trips, invalid cases."""

from __future__ import annotations

import pytest
import torch

from geovit.ops import (
    depth_to_flow,
    disparity_to_flow,
    flow_to_depth,
    flow_to_disparity,
    inverse_3x3,
    reproject,
)
from geovit.ops.geometry import inverse_depth_to_flow

FOCAL, HEIGHT, WIDTH = 50.0, 12, 16


def intrinsics(batch: int = 1, focal: float = FOCAL) -> torch.Tensor:
    k = torch.tensor([[focal, 0.0, WIDTH / 2], [0.0, focal, HEIGHT / 2], [0.0, 0.0, 1.0]])
    return k.expand(batch, 3, 3).clone()  # (B,3,3)


def pose(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """(B,4,4) camera-1 to camera-2 transform X2 = R X1 + t."""
    batch = rotation.shape[0]
    t = torch.eye(4).repeat(batch, 1, 1)
    t[:, :3, :3] = rotation
    t[:, :3, 3] = translation
    return t


def random_rotation(batch: int, angle: float, generator: torch.Generator) -> torch.Tensor:
    axis_angle = torch.randn(batch, 3, generator=generator) * angle
    skew = torch.zeros(batch, 3, 3)
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = (
        -axis_angle[:, 2],
        axis_angle[:, 1],
        -axis_angle[:, 0],
    )
    return torch.linalg.matrix_exp(skew - skew.transpose(1, 2))  # (B,3,3)


def test_disparity_flow_round_trip() -> None:
    disp = torch.rand(2, 1, 5, 7) * 40
    flow = disparity_to_flow(disp)
    assert flow.shape == (2, 2, 5, 7)
    assert torch.equal(flow[:, :1], -disp) and torch.equal(flow[:, 1:], torch.zeros_like(disp))
    assert torch.equal(flow_to_disparity(flow), disp)


def test_flow_to_disparity_drops_y_and_does_not_clamp() -> None:
    flow = torch.tensor([3.0, -2.0, 9.0, 9.0]).view(1, 2, 1, 2)  # u = (3, -2), v = (9, 9)
    assert torch.equal(flow_to_disparity(flow), torch.tensor([[[[-3.0, 2.0]]]]))


@pytest.mark.parametrize(
    ("function", "shape"), [(disparity_to_flow, (1, 2, 3, 3)), (flow_to_disparity, (1, 1, 3, 3))]
)
def test_disparity_conversions_reject_bad_channels(function, shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="expects"):
        function(torch.zeros(shape))


def test_identity_pose_gives_zero_flow() -> None:
    depth = torch.rand(2, 1, HEIGHT, WIDTH) * 10 + 0.5
    flow, valid = depth_to_flow(depth, intrinsics(2), intrinsics(2), torch.eye(4).repeat(2, 1, 1))
    assert bool(valid.all())
    torch.testing.assert_close(flow, torch.zeros(2, 2, HEIGHT, WIDTH), rtol=0, atol=1e-5)


def test_sideways_translation_is_the_stereo_relation() -> None:
    # Camera 2 sits b to the right of camera 1 (centre C2 = (+b, 0, 0) in camera-1
    # coordinates), so X2 = X1 - C2, i.e. t = (-b, 0, 0): the image moves left by f b / z.
    baseline = 0.3
    depth = torch.rand(2, 1, HEIGHT, WIDTH) * 10 + 0.5
    t = pose(torch.eye(3).repeat(2, 1, 1), torch.tensor([-baseline, 0.0, 0.0]))
    flow, valid = depth_to_flow(depth, intrinsics(2), intrinsics(2), t)
    assert bool(valid.all())
    torch.testing.assert_close(flow[:, :1], -FOCAL * baseline / depth, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(flow[:, 1:], torch.zeros_like(depth), rtol=0, atol=1e-5)
    torch.testing.assert_close(
        flow_to_disparity(flow), FOCAL * baseline / depth, rtol=1e-5, atol=1e-5
    )
    recovered, valid_back = flow_to_depth(flow, intrinsics(2), intrinsics(2), t)
    assert bool(valid_back.all())
    torch.testing.assert_close(recovered, depth, rtol=1e-4, atol=0)


def test_points_behind_camera_two_and_unknown_depth_are_invalid() -> None:
    # camera 2 is 5 units ahead along the optical axis: t = (0, 0, -5), so z2 = depth - 5
    t = pose(torch.eye(3)[None], torch.tensor([0.0, 0.0, -5.0]))
    depth = torch.full((1, 1, HEIGHT, WIDTH), 10.0)
    depth[..., 0, :4] = 2.0  # z2 = -3: behind camera 2
    depth[..., 1, 0] = 5.0  # z2 = 0: on the camera plane
    depth[..., 2, 0] = 0.0  # unknown
    depth[..., 2, 1] = -1.0  # unknown
    depth[..., 2, 2] = float("nan")  # unknown
    depth[..., 2, 3] = float("inf")  # unknown
    flow, valid = depth_to_flow(depth, intrinsics(), intrinsics(), t)
    expected = torch.ones_like(valid)
    expected[..., 0, :4] = False
    expected[..., 1, 0] = False
    expected[..., 2, :4] = False
    assert torch.equal(valid, expected)
    assert torch.equal(flow * ~valid, torch.zeros_like(flow))
    assert bool(torch.isfinite(flow).all())


def test_reproject_exposes_camera_two_depth() -> None:
    t = pose(torch.eye(3)[None], torch.tensor([0.0, 0.0, -2.0]))
    depth = torch.full((1, 1, HEIGHT, WIDTH), 6.0)
    projected = reproject(depth, intrinsics(), intrinsics(), t)
    torch.testing.assert_close(projected.depth, torch.full_like(depth, 4.0))
    # the principal point stays put, other pixels move away from it by 6/4
    cy, cx = HEIGHT // 2, WIDTH // 2
    torch.testing.assert_close(projected.points[0, :, cy, cx], torch.tensor([8.0, 6.0]))
    torch.testing.assert_close(projected.points[0, :, 0, 0], torch.tensor([-4.0, -3.0]))


def test_depth_flow_depth_round_trip_random_pose() -> None:
    generator = torch.Generator().manual_seed(0)
    batch = 3
    rotation = random_rotation(batch, 0.05, generator)
    # a real, mostly sideways baseline keeps the epipole well outside the image
    translation = torch.tensor([0.5, 0.1, 0.05]) + 0.05 * torch.randn(batch, 3, generator=generator)
    t = pose(rotation, translation)
    k1, k2 = intrinsics(batch), intrinsics(batch, focal=60.0)
    depth = torch.rand(batch, 1, HEIGHT, WIDTH, generator=generator) * 9 + 1
    flow, valid = depth_to_flow(depth, k1, k2, t)
    recovered, valid_back = flow_to_depth(flow, k1, k2, t)
    assert bool(valid.all()) and bool(valid_back.all())
    torch.testing.assert_close(recovered, depth, rtol=1e-4, atol=0)


@pytest.mark.parametrize("case", ["identity_zero_flow", "rotation_consistent", "rotation_random"])
def test_zero_baseline_makes_depth_unobservable(case: str) -> None:
    generator = torch.Generator().manual_seed(1)
    rotation = (
        torch.eye(3)[None] if case == "identity_zero_flow" else random_rotation(1, 0.05, generator)
    )
    t = pose(rotation, torch.zeros(3))
    if case == "rotation_random":
        flow = torch.randn(1, 2, HEIGHT, WIDTH, generator=generator) * 5
    else:  # the flow a pure rotation induces, whatever the depth
        flow, _ = depth_to_flow(
            torch.full((1, 1, HEIGHT, WIDTH), 3.0), intrinsics(), intrinsics(), t
        )
    depth, valid = flow_to_depth(flow, intrinsics(), intrinsics(), t)
    assert not bool(valid.any())
    assert torch.equal(depth, torch.zeros_like(depth))


def test_gradients_follow_the_stereo_closed_form() -> None:
    baseline = 0.3
    t = pose(torch.eye(3)[None], torch.tensor([-baseline, 0.0, 0.0]))
    depth = (torch.rand(1, 1, HEIGHT, WIDTH) * 5 + 1).requires_grad_(True)
    flow, _ = depth_to_flow(depth, intrinsics(), intrinsics(), t)
    flow[:, 0].sum().backward()
    # u = -f b / z  =>  du/dz = f b / z^2
    torch.testing.assert_close(depth.grad, FOCAL * baseline / depth.detach() ** 2)

    observed = flow.detach().clone().requires_grad_(True)
    recovered, _ = flow_to_depth(observed, intrinsics(), intrinsics(), t)
    recovered.sum().backward()
    # z = -f b / u  =>  dz/du = f b / u^2, and dz/dv = 0 for a horizontal baseline
    expected = FOCAL * baseline / observed.detach()[:, :1] ** 2
    torch.testing.assert_close(observed.grad[:, :1], expected, rtol=1e-3, atol=1e-5)
    torch.testing.assert_close(observed.grad[:, 1:], torch.zeros_like(expected), rtol=0, atol=1e-5)


def test_invalid_pixels_have_finite_gradients() -> None:
    t = pose(torch.eye(3)[None], torch.tensor([0.0, 0.0, -5.0]))
    depth = torch.full((1, 1, HEIGHT, WIDTH), 10.0)
    depth[..., 0, 0] = 5.0  # z2 = 0 exactly: the division is masked, not taken
    depth.requires_grad_(True)
    flow, valid = depth_to_flow(depth, intrinsics(), intrinsics(), t)
    flow.sum().backward()
    assert not bool(valid[..., 0, 0]) and bool(torch.isfinite(depth.grad).all())
    assert float(depth.grad[..., 0, 0]) == 0.0


def test_bf16_autocast_computes_in_float32() -> None:
    baseline = 0.25
    # depths exactly representable in bf16, so any error would come from the computation
    depth = torch.tensor([1.5, 2.0, 4.0, 8.0]).repeat(HEIGHT, WIDTH // 4).view(1, 1, HEIGHT, WIDTH)
    t = pose(torch.eye(3)[None], torch.tensor([-baseline, 0.0, 0.0]))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        flow, valid = depth_to_flow(depth.bfloat16(), intrinsics(), intrinsics(), t)
        recovered, _ = flow_to_depth(flow, intrinsics(), intrinsics(), t)
    assert flow.dtype == torch.float32 and recovered.dtype == torch.float32 and bool(valid.all())
    torch.testing.assert_close(flow[:, :1], -FOCAL * baseline / depth, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(recovered, depth, rtol=1e-4, atol=0)


@pytest.mark.parametrize(
    ("field_shape", "k_shape", "t_shape"),
    [
        ((1, 2, 4, 4), (1, 3, 3), (1, 4, 4)),  # depth with 2 channels
        ((1, 1, 4, 4), (3, 3), (1, 4, 4)),  # K without batch
        ((2, 1, 4, 4), (1, 3, 3), (2, 4, 4)),  # K batch mismatch
        ((1, 1, 4, 4), (1, 3, 3), (1, 3, 4)),  # T not 4x4
    ],
)
def test_depth_to_flow_rejects_bad_shapes(field_shape, k_shape, t_shape) -> None:
    with pytest.raises(ValueError, match="reproject expects"):
        depth_to_flow(
            torch.ones(field_shape), torch.ones(k_shape), torch.ones(k_shape), torch.ones(t_shape)
        )


def test_flow_to_depth_rejects_one_channel() -> None:
    with pytest.raises(ValueError, match=r"flow_to_depth expects a \(B,2,H,W\)"):
        flow_to_depth(torch.zeros(1, 1, 4, 4), intrinsics(), intrinsics(), torch.eye(4)[None])


def test_inverse_depth_flow_is_the_depth_flow_of_its_reciprocal() -> None:
    generator = torch.Generator().manual_seed(2)
    t = pose(random_rotation(2, 0.05, generator), torch.tensor([0.3, -0.1, 0.2]).repeat(2, 1))
    k1, k2 = intrinsics(2), intrinsics(2, focal=60.0)
    depth = torch.rand(2, 1, HEIGHT, WIDTH, generator=generator) * 9 + 1
    expected, expected_valid = depth_to_flow(depth, k1, k2, t)
    flow, valid = inverse_depth_to_flow(1 / depth, k1, k2, t)
    assert torch.equal(valid, expected_valid) and bool(valid.all())
    torch.testing.assert_close(flow, expected, rtol=0, atol=1e-4)


def test_zero_inverse_depth_is_a_point_at_infinity() -> None:
    """w = 0 moves a pixel by the rotation alone (what any depth gives without translation),
    and the flow is continuous there; negative or non-finite w is unknown."""
    generator = torch.Generator().manual_seed(3)
    rotation = random_rotation(1, 0.05, generator)
    t = pose(rotation, torch.tensor([0.4, 0.1, -0.2]))
    rotation_only, _ = depth_to_flow(
        torch.full((1, 1, HEIGHT, WIDTH), 3.0),
        intrinsics(),
        intrinsics(),
        pose(rotation, torch.zeros(3)),
    )
    inverse = torch.zeros(1, 1, HEIGHT, WIDTH)
    flow, valid = inverse_depth_to_flow(inverse, intrinsics(), intrinsics(), t)
    assert bool(valid.all())
    torch.testing.assert_close(flow, rotation_only, rtol=0, atol=1e-4)
    near, _ = inverse_depth_to_flow(inverse + 1e-6, intrinsics(), intrinsics(), t)
    torch.testing.assert_close(near, flow, rtol=0, atol=1e-3)
    inverse[..., 0, :3] = torch.tensor([-0.1, float("nan"), float("inf")])
    flow, valid = inverse_depth_to_flow(inverse, intrinsics(), intrinsics(), t)
    assert not bool(valid[..., 0, :3].any()) and bool(valid[..., 0, 3:].all())
    assert torch.equal(flow[..., 0, :3], torch.zeros(1, 2, 3))


def test_inverse_depth_to_flow_rejects_two_channels() -> None:
    with pytest.raises(ValueError, match=r"inverse_depth_to_flow expects a \(B,1,H,W\)"):
        inverse_depth_to_flow(
            torch.zeros(1, 2, 4, 4), intrinsics(), intrinsics(), torch.eye(4)[None]
        )


def test_inverse_3x3_equals_linalg_inv() -> None:
    generator = torch.Generator().manual_seed(0)
    matrices = torch.randn(4, 5, 3, 3, dtype=torch.float64, generator=generator)
    matrices += 3 * torch.eye(3, dtype=torch.float64)  # well conditioned
    torch.testing.assert_close(inverse_3x3(matrices), torch.linalg.inv(matrices))
    intrinsics = torch.tensor([[[720.0, 0.5, 611.5], [0.0, 718.0, 183.25], [0.0, 0.0, 1.0]]])
    product = inverse_3x3(intrinsics) @ intrinsics
    torch.testing.assert_close(product, torch.eye(3)[None], atol=1e-6, rtol=0)
    singular = torch.tensor([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]])
    assert not torch.isfinite(inverse_3x3(singular)).all()
