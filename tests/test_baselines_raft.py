"""The plain-RAFT baseline (torchvision's raft_large) behind GeoViT's model interface."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import pytest
import torch
from torch import nn
from torchvision.models.optical_flow import RAFT

from datamodules import SyntheticFlowDataModule
from geovit.baselines import RAFTBaseline
from geovit.metrics import FlowMetrics
from geovit.ops import PadToMultiple
from geovit.tasks import FlowTask, StereoTask


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def model() -> RAFTBaseline:
    torch.manual_seed(0)
    return RAFTBaseline(iters=3).eval()


def pair(height: int, width: int, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(height * 1000 + width)
    image1 = torch.rand(batch, 3, height, width, generator=generator)
    return image1, torch.roll(image1, shifts=(2, -3), dims=(2, 3))


def test_is_torchvision_raft_large_with_random_weights() -> None:
    torch.manual_seed(0)
    baseline = RAFTBaseline()
    assert isinstance(baseline.raft, RAFT)
    assert sum(p.numel() for p in baseline.parameters()) == 5_257_536  # raft_large
    torch.manual_seed(1)
    other = RAFTBaseline()
    first = next(iter(baseline.raft.feature_encoder.parameters()))
    assert not torch.equal(first, next(iter(other.raft.feature_encoder.parameters())))


@torch.no_grad()
def test_one_full_size_prediction_per_step(model: RAFTBaseline) -> None:
    image1, image2 = pair(130, 150, batch=2)  # padded to 136 x 152 (multiples of 8), cropped
    predictions = model(image1, image2)
    assert len(predictions) == model.iters == model.last_steps == 3
    assert all(p.shape == (2, 2, 130, 150) and p.dtype == torch.float32 for p in predictions)
    assert len(model(image1, image2, iters=5)) == model.last_steps == 5


@torch.no_grad()
@pytest.mark.parametrize("mode", ["centre", "kitti"])
def test_is_torchvision_forward_on_padded_images_in_minus_one_to_one(mode: str) -> None:
    torch.manual_seed(0)
    baseline = RAFTBaseline(iters=2, pad_mode=mode).eval()
    image1, image2 = pair(130, 150)
    padder = PadToMultiple((130, 150), multiple=8, mode=mode)
    a, b = padder.pad(image1, image2)
    expected = baseline.raft(2 * a - 1, 2 * b - 1, num_flow_updates=2)
    for got, flow in zip(baseline(image1, image2), expected, strict=True):
        torch.testing.assert_close(got, padder.unpad(flow), rtol=0, atol=0)


@torch.no_grad()
def test_adaptive_stop_keeps_the_prefix_an_early_stop_would_give(model: RAFTBaseline) -> None:
    image1, image2 = pair(128, 128)
    full = model(image1, image2)
    assert len(model(image1, image2, adaptive_stop=0.0)) == 3  # never below 0
    stopped = model(image1, image2, adaptive_stop=1e9)
    assert model.last_steps == 1 and len(stopped) == 1
    torch.testing.assert_close(stopped[0], full[0], rtol=0, atol=0)
    # between: stop where the mean update norm of step 2 (pred 2 - pred 1) falls below
    step2 = float((full[1] - full[0]).norm(dim=1).mean())
    assert len(model(image1, image2, adaptive_stop=step2 * 1.0001)) == 2


def test_bad_inputs_raise(model: RAFTBaseline) -> None:
    with pytest.raises(ValueError, match="at least 128x128"):
        model(*pair(120, 160))
    with pytest.raises(ValueError, match=r"two \(B,3,H,W\) images"):
        model(torch.zeros(1, 3, 128, 128), torch.zeros(1, 3, 128, 136))
    with pytest.raises(ValueError, match="cameras must be None"):
        model(*pair(128, 128), cameras=object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="iters must be >= 1"):
        RAFTBaseline(iters=0)
    with pytest.raises(ValueError, match="pad_mode"):
        RAFTBaseline(pad_mode="top")  # type: ignore[arg-type]


def test_freeze_batch_norm_keeps_batch_norm_in_eval_mode() -> None:
    frozen, plain = RAFTBaseline(freeze_batch_norm=True), RAFTBaseline()
    for baseline in (frozen, plain):
        baseline.train()
    norms = [m for m in frozen.modules() if isinstance(m, nn.BatchNorm2d)]
    assert norms and not any(m.training for m in norms)  # RAFT-large's context encoder
    assert frozen.training and frozen.raft.update_block.training
    assert all(m.training for m in plain.modules() if isinstance(m, nn.BatchNorm2d))


def test_task_refuses_what_raft_does_not_have() -> None:
    with pytest.raises(ValueError, match="no ViT encoder; set pretrained: null"):
        FlowTask(model=RAFTBaseline(), pretrained="weights.pth")
    with pytest.raises(ValueError, match="model.geometry is FlowGeometry, expected Stereo"):
        StereoTask(model=RAFTBaseline())


@pytest.mark.slow
def test_flow_task_trains_and_evaluates_tiled(tmp_path: Path) -> None:
    """One training step with the sequence loss, then a tiled validation with FlowMetrics."""
    torch.manual_seed(0)
    task = FlowTask(model=RAFTBaseline(iters=2), lr=1e-4, tile_size=(128, 128), tile_stride=64,
                    eval_iters=3, metric=FlowMetrics(), num_visualisations=0)  # fmt: skip
    data = SyntheticFlowDataModule(size=(128, 192), train_length=2, val_length=2, batch_size=2,
                                   eval_batch_size=2)  # fmt: skip
    before = {k: v.clone() for k, v in task.state_dict().items()}
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=1, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0,
                        default_root_dir=tmp_path)  # fmt: skip
    trainer.fit(task, datamodule=data)
    assert trainer.global_step == 1
    assert torch.isfinite(trainer.callback_metrics["train/loss"])
    changed = [k for k, v in task.state_dict().items() if not torch.equal(v, before[k])]
    assert any(k.startswith("model.raft.update_block.") for k in changed)
    assert any(k.startswith("model.raft.feature_encoder.") for k in changed)
    results = trainer.validate(task, datamodule=data, verbose=False)[0]
    assert results["val/synthetic/samples"] == 2
    assert task.model.last_steps == 3  # eval_iters, through the tiler
    assert torch.isfinite(torch.tensor(results["val/synthetic/epe"]))
