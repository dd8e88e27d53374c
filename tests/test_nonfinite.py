"""NaN/Inf training steps are skipped, counted and logged; K in a row stop the run."""

from __future__ import annotations

import logging
from pathlib import Path

import lightning as L
import pytest
import torch

from datamodules import FlowDataModule, MixtureEntry
from datamodules.synthetic import SyntheticFlow
from geovit.factory import build_geovit
from geovit.tasks import FlowTask
from geovit.tasks.nonfinite import NonFiniteError, NonFiniteGuard

TINY = {"embed_dim": 32, "depth": 1, "num_heads": 2}


class Poisoned(SyntheticFlow):
    """SyntheticFlow whose samples listed in ``bad`` have a NaN pixel in image 1."""

    def __init__(self, bad: set[int], **kwargs) -> None:
        super().__init__(**kwargs)
        self.bad = bad

    def get(self, key: int, *, stream: tuple[int, ...] = ()) -> dict:
        sample = super().get(key, stream=stream)
        if key % len(self) in self.bad:
            sample["image1"][0, 0, 0] = float("nan")
        return sample


def fit(tmp_path: Path, bad: set[int], steps: int, **task_options) -> tuple[FlowTask, dict]:
    torch.manual_seed(0)
    task = FlowTask(model=build_geovit("flow", **TINY, iters=1), **task_options)
    data = FlowDataModule(
        train=[MixtureEntry(Poisoned(bad, length=4, size=(32, 32)))], batch_size=1, num_workers=0
    )
    before = {k: v.clone() for k, v in task.state_dict().items()}
    trainer = L.Trainer(
        accelerator="cpu",
        max_steps=steps,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        use_distributed_sampler=False,
        default_root_dir=tmp_path,
        limit_val_batches=0,
    )
    trainer.fit(task, datamodule=data)
    return task, before


def test_a_nan_step_is_skipped_counted_and_named(tmp_path: Path, caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="geovit.tasks.nonfinite"):
        task, before = fit(tmp_path, bad={0, 1, 2, 3}, steps=2, max_nonfinite_steps=5)
    # every sample is poisoned: every step skipped, weights untouched, all counted
    after = task.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert task.nonfinite.total >= 2
    assert "synthetic_flow/00000" in caplog.text and "non-finite loss" in caplog.text


def test_good_steps_still_train_around_a_bad_one(tmp_path: Path) -> None:
    task, before = fit(tmp_path, bad={2}, steps=4, max_nonfinite_steps=3)
    after = task.state_dict()
    assert task.nonfinite.total == 1  # one poisoned sample in one epoch of 4
    assert any(not torch.equal(before[k], after[k]) for k in before)
    assert all(torch.isfinite(v).all() for v in after.values() if v.is_floating_point())


def test_too_many_bad_steps_in_a_row_stop_the_run(tmp_path: Path) -> None:
    with pytest.raises(NonFiniteError, match="3 consecutive training steps.*max_nonfinite_steps=2"):
        fit(tmp_path, bad={0, 1, 2, 3}, steps=8, max_nonfinite_steps=2)


def test_guard_counts_and_resets() -> None:
    guard = NonFiniteGuard(1)
    guard.record(True, what="loss", step=0, ids=["a"])
    guard.record(False, what="loss", step=1, ids=[])
    guard.record(True, what="loss", step=2, ids=["b"])
    assert guard.total == 2 and guard.consecutive == 1
    with pytest.raises(NonFiniteError, match=r"\['c'\]"):
        guard.record(True, what="gradient", step=3, ids=["c"])
    with pytest.raises(ValueError, match="max_nonfinite_steps"):
        NonFiniteGuard(-1)


def test_a_nonfinite_gradient_drops_the_update() -> None:
    task = FlowTask(model=build_geovit("flow", **TINY, iters=1), max_nonfinite_steps=3)
    for parameter in task.parameters():
        parameter.grad = torch.ones_like(parameter)
    next(task.parameters()).grad[...] = float("inf")
    task.on_before_optimizer_step(torch.optim.SGD(task.parameters(), lr=1.0))
    assert all(p.grad is None for p in task.parameters()) and task.nonfinite.total == 1
    for parameter in task.parameters():
        parameter.grad = torch.ones_like(parameter)
    task.on_before_optimizer_step(torch.optim.SGD(task.parameters(), lr=1.0))
    assert all(p.grad is not None for p in task.parameters()) and task.nonfinite.consecutive == 0


def test_a_skipped_ddp_step_under_a_grad_scaler_leaves_the_weights(monkeypatch) -> None:
    """16-mixed (precision: auto on V100/T4) under DDP: a GradScaler refuses a step without
    gradients, so the skip value is a NaN through every weight; the scaler must skip the
    AdamW step (weights and moments unchanged), lower its scale, and not count a second,
    gradient fault for the same step."""
    task = FlowTask(model=build_geovit("flow", **TINY, iters=1))
    scaler = torch.amp.GradScaler("cpu", init_scale=1024.0)
    monkeypatch.setattr(task, "_strategy", lambda: type("DDP", (), {"world_size": 2})())
    monkeypatch.setattr(task, "_grad_scaler", lambda: scaler)
    optimizer = torch.optim.AdamW(task.parameters(), lr=1e-3)
    before = {k: v.clone() for k, v in task.state_dict().items()}

    loss = task._no_update()
    scaler.scale(loss).backward()
    trainable = [p for p in task.parameters() if p.requires_grad]
    assert all(p.grad is not None for p in trainable)  # every weight has a gradient to check
    scaler.unscale_(optimizer)
    task.on_before_optimizer_step(optimizer)
    assert task.nonfinite.total == 0  # the skip is counted once, where it was decided
    scaler.step(optimizer)  # no "No inf checks were recorded for this optimizer"
    scaler.update()
    assert scaler.get_scale() == 512.0
    assert not optimizer.state  # AdamW never stepped: no moments
    after = task.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    # with no scaler (32-true, bf16-mixed) it is the unconnected zero: no gradients at all
    monkeypatch.setattr(task, "_grad_scaler", lambda: None)
    task.zero_grad(set_to_none=True)
    task._no_update().backward()
    assert all(p.grad is None for p in task.parameters())
