"""DepthGeometry's parameterisations: displacement (the paper's), inverse depth, depth.

Round trips of exact ground truth on SyntheticDepth cameras with a real baseline, the loss
targets, the warping flows, the degenerate zero-baseline rule, the task's loss and reported
depth, and the default of ``configs/depth/``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import pytest
import torch
from jsonargparse import ArgumentParser
from test_configs import parse

from datamodules import SyntheticDepthDataModule
from datamodules.synthetic import SyntheticDepth
from geovit.backbones import VideoViT
from geovit.factory import build_head
from geovit.geometry import Cameras, DepthGeometry, FlowGeometry
from geovit.heads import RefinementHead
from geovit.losses import sequence_loss
from geovit.model import GeoViT
from geovit.ops import depth_to_flow, flow_to_depth
from geovit.tasks import DepthTask, FlowTask

PARAMETERISATIONS = ("displacement", "inverse_depth", "depth")
#: (channels, scale_values) of each parameterisation's estimate
SHAPES = {"displacement": (2, True), "inverse_depth": (1, False), "depth": (1, False)}
SIZE = (48, 64)


def synthetic_batch(count: int = 4, size: tuple[int, int] = SIZE) -> dict[str, Any]:
    dataset = SyntheticDepth(length=count, size=size, split="val")
    samples = [dataset[i] for i in range(count)]
    return {
        k: torch.stack([s[k] for s in samples])
        for k in samples[0]
        if torch.is_tensor(samples[0][k])
    }


def cameras_of(batch: dict[str, Any]) -> Cameras:
    return Cameras(batch["intrinsics1"], batch["intrinsics2"], batch["pose"])


def tiny_model(parameterisation: str, iters: int = 1) -> GeoViT:
    geometry = DepthGeometry(parameterisation=parameterisation)
    encoder = VideoViT(embed_dim=32, depth=1, num_heads=2)
    head = build_head("refinement", in_channels=32, geometry=geometry, factor=16)
    return GeoViT(encoder=encoder, head=head, geometry=geometry, iters=iters)


@pytest.fixture(scope="module")
def batch() -> dict[str, Any]:
    batch = synthetic_batch()
    baseline = batch["pose"][:, :3, 3].norm(dim=1)
    assert bool((baseline >= 0.1).all())  # SyntheticDepth's baselines are 0.1-0.3 units
    assert bool(batch["valid"].all())
    return batch


@pytest.mark.parametrize("parameterisation", PARAMETERISATIONS)
def test_ground_truth_round_trips_through_each_parameterisation(
    batch: dict[str, Any], parameterisation: str
) -> None:
    geometry = DepthGeometry(parameterisation=parameterisation)
    cams = cameras_of(batch)
    estimate, valid = geometry.loss_target(batch["depth"], batch["valid"], cams)
    channels, _ = SHAPES[parameterisation]
    assert estimate.shape == (4, channels, *SIZE) and valid.shape == batch["valid"].shape
    assert torch.equal(valid, batch["valid"])  # every SyntheticDepth point is seen by camera 2
    depth = geometry.report(estimate, cams)
    assert depth.shape == batch["depth"].shape
    torch.testing.assert_close(depth, batch["depth"], rtol=1e-4, atol=0)


@pytest.mark.parametrize("parameterisation", PARAMETERISATIONS)
def test_the_ground_truth_estimate_warps_with_the_ground_truth_flow(
    batch: dict[str, Any], parameterisation: str
) -> None:
    geometry = DepthGeometry(parameterisation=parameterisation)
    cams = cameras_of(batch)
    estimate, _ = geometry.loss_target(batch["depth"], batch["valid"], cams)
    expected, _ = depth_to_flow(batch["depth"], cams.intrinsics1, cams.intrinsics2, cams.pose)
    torch.testing.assert_close(geometry.to_flow(estimate, cams), expected, rtol=0, atol=1e-4)


def test_displacement_loss_target_is_depth_to_flow_of_the_ground_truth(batch) -> None:
    cams = cameras_of(batch)
    depth = batch["depth"].clone()
    depth[0, 0, :3, :5] = 0.0  # unknown depth leaves the loss
    valid = batch["valid"].clone()
    valid[1, 10:12] = False
    target, mask = DepthGeometry(parameterisation="displacement").loss_target(depth, valid, cams)
    flow, projects = depth_to_flow(depth, cams.intrinsics1, cams.intrinsics2, cams.pose)
    expected_mask = valid & projects[:, 0]
    assert torch.equal(mask, expected_mask)
    assert torch.equal(target, flow * expected_mask[:, None])
    assert not bool(mask[0, :3, :5].any()) and not bool(mask[1, 10:12].any())


def test_points_behind_camera_two_leave_the_displacement_loss() -> None:
    k = torch.tensor([[[50.0, 0, 8], [0, 50.0, 6], [0, 0, 1]]])
    pose = torch.eye(4)[None].clone()
    pose[0, 2, 3] = -5.0  # camera 2 five units ahead: z2 = depth - 5
    depth = torch.full((1, 1, 12, 16), 10.0)
    depth[..., 0, :4] = 2.0
    _, mask = DepthGeometry(parameterisation="displacement").loss_target(
        depth, torch.ones(1, 12, 16, dtype=torch.bool), Cameras(k, k, pose)
    )
    assert not bool(mask[0, 0, :4].any()) and int(mask.sum()) == 12 * 16 - 4


def test_inverse_depth_loss_target_and_report() -> None:
    geometry = DepthGeometry(parameterisation="inverse_depth")
    depth = torch.tensor([2.0, 4.0, 0.0, float("nan")]).view(1, 1, 1, 4)
    valid = torch.tensor([True, True, True, True]).view(1, 1, 4)
    target, mask = geometry.loss_target(depth, valid, None)
    assert torch.equal(target, torch.tensor([0.5, 0.25, 0.0, 0.0]).view(1, 1, 1, 4))
    assert torch.equal(mask, torch.tensor([True, True, False, False]).view(1, 1, 4))
    reported = geometry.report(torch.tensor([0.5, 0.25, 0.0, -1.0]).view(1, 1, 1, 4), None)
    assert torch.equal(reported, torch.tensor([2.0, 4.0, 0.0, 0.0]).view(1, 1, 1, 4))


@pytest.mark.parametrize("parameterisation", PARAMETERISATIONS)
def test_channels_scaling_and_first_estimate(parameterisation: str) -> None:
    geometry = DepthGeometry(parameterisation=parameterisation)
    assert (geometry.channels, geometry.scale_values) == SHAPES[parameterisation]
    g0 = geometry.init(2, 32, 48, like=torch.zeros(1))
    assert torch.equal(g0, torch.zeros(2, SHAPES[parameterisation][0], 32, 48))


def test_zero_baseline_reports_unknown_depth_everywhere() -> None:
    """The documented rule: no translation (a pure rotation) leaves depth unobservable; the
    reported depth is 0 (unknown) at every pixel, whatever the flow."""
    k = torch.tensor([[[50.0, 0, 8], [0, 50.0, 6], [0, 0, 1]]])
    rotation = torch.linalg.matrix_exp(torch.tensor([[0, -0.03, 0.02], [0.03, 0, -0.01],
                                                     [-0.02, 0.01, 0]]))  # fmt: skip
    pose = torch.eye(4)[None].clone()
    pose[0, :3, :3] = rotation
    cams = Cameras(k, k, pose)
    geometry = DepthGeometry(parameterisation="displacement")
    rotation_flow, _ = depth_to_flow(torch.full((1, 1, 12, 16), 3.0), k, k, pose)
    for flow in (
        rotation_flow,
        torch.randn(1, 2, 12, 16, generator=torch.Generator().manual_seed(0)),
    ):
        assert torch.equal(geometry.report(flow, cams), torch.zeros(1, 1, 12, 16))


def test_cameras_are_required_and_options_checked() -> None:
    flow = torch.zeros(1, 2, 4, 4)
    with pytest.raises(ValueError, match="DepthGeometry.report needs cameras"):
        DepthGeometry(parameterisation="displacement").report(flow, None)
    with pytest.raises(ValueError, match="DepthGeometry.loss_target needs cameras"):
        DepthGeometry(parameterisation="displacement").loss_target(
            torch.ones(1, 1, 4, 4), torch.ones(1, 4, 4, dtype=torch.bool), None
        )
    with pytest.raises(ValueError, match="DepthGeometry.to_flow needs cameras"):
        DepthGeometry(parameterisation="inverse_depth").to_flow(torch.zeros(1, 1, 4, 4), None)
    with pytest.raises(ValueError, match="parameterisation must be"):
        DepthGeometry(parameterisation="disparity")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="min_parallax"):
        DepthGeometry(parameterisation="displacement", min_parallax=0.0)
    with pytest.raises(ValueError, match=r"expects depth \(B,1,H,W\)"):
        DepthGeometry(parameterisation="displacement").loss_target(
            torch.ones(1, 2, 4, 4), torch.ones(1, 4, 4, dtype=torch.bool), None
        )


@pytest.mark.parametrize("task", ["depth_displacement", "depth", "flow"])
def test_a_head_in_the_wrong_units_is_refused(task: str) -> None:
    """A head that scales its updates by the patch size must match an estimate in pixels
    (and one that does not, an estimate in depth units)."""
    if task == "flow":
        geometry = FlowGeometry()
    else:
        parameterisation = "displacement" if task == "depth_displacement" else "depth"
        geometry = DepthGeometry(parameterisation=parameterisation)
    scales = not geometry.scale_values
    head = RefinementHead(in_channels=32, out_channels=geometry.channels, factor=16,
                          scale_values=scales)  # fmt: skip
    model = GeoViT(encoder=VideoViT(embed_dim=32, depth=1, num_heads=2), head=head,
                   geometry=geometry)  # fmt: skip
    task_cls = FlowTask if task == "flow" else DepthTask
    with pytest.raises(
        ValueError, match=f"head scale_values={scales}.*scale_values to {not scales}"
    ):
        task_cls(model=model)


@pytest.mark.parametrize("parameterisation", PARAMETERISATIONS)
def test_task_loss_is_taken_in_the_estimate_and_depth_is_reported(
    batch: dict[str, Any], parameterisation: str
) -> None:
    torch.manual_seed(0)
    task = DepthTask(model=tiny_model(parameterisation, iters=2), gamma=0.8)
    geometry, cams = task.model.geometry, cameras_of(batch)
    logged: dict[str, Any] = {}
    task.log = lambda key, value, **kwargs: logged.__setitem__(key, value)  # no trainer
    torch.manual_seed(1)
    outputs = task(batch)
    channels, _ = SHAPES[parameterisation]
    assert all(o.shape == (4, channels, *SIZE) for o in outputs)
    target, valid = geometry.loss_target(batch["depth"], batch["valid"], cams)
    expected = sequence_loss(outputs, target, valid, gamma=0.8, max_magnitude=None)
    torch.manual_seed(1)
    assert torch.allclose(task.training_step(batch, 0), expected)
    error = {"displacement": "epe", "inverse_depth": "abs_inverse_error", "depth": "abs_error"}
    assert f"train/{error[parameterisation]}" in logged

    task.eval()
    reported = task.infer(batch)
    assert reported.shape == (4, 1, *SIZE)
    final = task.model(batch["image1"], batch["image2"], cameras=cams)[-1]
    torch.testing.assert_close(reported, geometry.report(final, cams))
    if parameterisation == "displacement":
        triangulated, _ = flow_to_depth(final, cams.intrinsics1, cams.intrinsics2, cams.pose)
        assert torch.equal(reported, triangulated)


def _configured_model(*files: str, subcommand: str) -> GeoViT:
    """The config's GeoViT with its encoder shrunk to one block of width 32."""
    net = parse(*files, subcommand=subcommand)["model"]["init_args"]["model"]
    net["init_args"]["encoder"]["init_args"].update(embed_dim=32, depth=1, num_heads=2)
    net["init_args"]["head"]["init_args"]["in_channels"] = 32
    parser = ArgumentParser()
    parser.add_argument("--net", type=GeoViT)
    return parser.instantiate(parser.parse_object({"net": net})).net


@pytest.mark.slow  # parses the config through the CLI
@pytest.mark.parametrize(
    ("files", "subcommand"),
    [(("depth/demon",), "fit"), (("depth/demon", "depth/eval_demon"), "test")],
)
def test_depth_configs_estimate_displacement_and_report_depth(
    batch: dict[str, Any], files: tuple[str, ...], subcommand: str
) -> None:
    """The paper's parameterisation is the default of configs/depth: the estimate has the 2
    channels of a flow, the task's prediction is depth triangulated from it."""
    torch.manual_seed(0)
    model = _configured_model(*files, subcommand=subcommand)
    geometry = model.geometry
    assert isinstance(geometry, DepthGeometry) and geometry.channels == 2
    assert model.head.out_channels == 2 and model.head.scale_values
    assert geometry.parameterisation == "displacement"
    task = DepthTask(model=model).eval()
    outputs = model(batch["image1"], batch["image2"], cameras=cameras_of(batch))
    assert outputs[-1].shape == (4, 2, *SIZE)
    depth = task.infer(batch)
    assert depth.shape == (4, 1, *SIZE)
    cams = cameras_of(batch)
    triangulated, _ = flow_to_depth(outputs[-1], cams.intrinsics1, cams.intrinsics2, cams.pose)
    assert torch.equal(depth, triangulated)


def test_displacement_task_trains_validates_and_predicts_depth(tmp_path: Path) -> None:
    torch.manual_seed(0)
    task = DepthTask(model=tiny_model("displacement"), lr=5e-4)
    data = SyntheticDepthDataModule(size=SIZE, train_length=4, val_length=3, batch_size=2,
                                    eval_batch_size=2)  # fmt: skip
    options = {"accelerator": "cpu", "devices": 1, "logger": False, "enable_checkpointing": False,
               "enable_progress_bar": False, "enable_model_summary": False,
               "use_distributed_sampler": False, "default_root_dir": tmp_path}  # fmt: skip
    fit = L.Trainer(**options, max_steps=2, num_sanity_val_steps=0, val_check_interval=2)
    fit.fit(task, datamodule=data)
    assert torch.isfinite(fit.callback_metrics["train/epe"])
    assert fit.callback_metrics["val/synthetic/samples"] == 3
    assert torch.isfinite(fit.callback_metrics["val/synthetic/abs_rel"])
    outputs = L.Trainer(**options).predict(task, datamodule=data)
    assert outputs[0]["prediction"].shape == (2, 1, *SIZE)
