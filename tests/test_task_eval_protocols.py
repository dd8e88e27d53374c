"""The task's per-set metrics (KITTI's per-image EPE beside pooled sets) and loss option."""

from __future__ import annotations

import warnings
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from datamodules import FlowDataModule
from datamodules.synthetic import SyntheticFlow
from geovit.factory import build_geovit
from geovit.losses import sequence_loss
from geovit.metrics import FlowMetrics
from geovit.tasks import FlowTask

TINY = {"embed_dim": 32, "depth": 1, "num_heads": 2}


class SparseSyntheticFlow(SyntheticFlow):
    """SyntheticFlow whose valid mask keeps a different number of rows in every sample."""

    def render(self, index: int):
        sample = super().render(index)
        keep = 4 + 20 * index  # 4, 24, 44 of 48 rows: sparse to dense, as KITTI images differ
        sample["valid"][keep:] = False
        return sample


def trainer(root: Path) -> L.Trainer:
    return L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                     enable_progress_bar=False, enable_model_summary=False,
                     default_root_dir=root)  # fmt: skip


def test_set_metrics_give_kitti_per_image_epe_beside_a_pooled_set(tmp_path: Path) -> None:
    torch.manual_seed(0)
    same = SparseSyntheticFlow(length=3, split="val", size=(48, 64), seed=0)
    data = FlowDataModule(val={"kitti": same, "sintel": same}, eval_batch_size=2, num_workers=0)
    task = FlowTask(model=build_geovit("flow", **TINY, iters=1), num_visualisations=0,
                    set_metrics={"kitti": FlowMetrics(reduction={"epe": "image"})})  # fmt: skip
    logged = trainer(tmp_path).validate(task, datamodule=data, verbose=False)[0]
    # the reference: the task's own predictions, reduced by hand
    task.eval()
    epe, valid = [], []
    for index in range(len(same)):
        sample = {k: v[None] for k, v in same[index].items() if torch.is_tensor(v)}
        error = (task.infer(sample) - sample["flow"]).norm(dim=1)[0].double().numpy()
        epe.append(error), valid.append(sample["valid"][0].numpy())
    per_image = np.mean([e[v].mean() for e, v in zip(epe, valid, strict=True)])
    pooled = np.concatenate([e[v] for e, v in zip(epe, valid, strict=True)]).mean()
    assert abs(per_image - pooled) > 1e-3 * pooled  # the data tells the two apart
    assert logged["val/kitti/epe"] == pytest.approx(per_image, rel=1e-5)
    assert logged["val/sintel/epe"] == pytest.approx(pooled, rel=1e-5)
    for name in ("px1", "px3", "px5", "fl_all", "samples"):  # pooled on both sets
        assert logged[f"val/kitti/{name}"] == logged[f"val/sintel/{name}"], name


def test_set_metrics_for_a_set_the_run_lacks_are_warned_about(tmp_path: Path) -> None:
    data = FlowDataModule(val={"synthetic": SyntheticFlow(length=1, split="val", size=(32, 32))},
                          num_workers=0)  # fmt: skip
    task = FlowTask(model=build_geovit("flow", **TINY, iters=1), num_visualisations=0,
                    set_metrics={"kitti": FlowMetrics(reduction={"epe": "image"})})  # fmt: skip
    with pytest.warns(UserWarning, match=r"set_metrics names \['kitti'\].*\['synthetic'\]"):
        trainer(tmp_path).validate(task, datamodule=data, verbose=False)


@pytest.mark.parametrize("normalization", ["valid", "all"])
def test_task_trains_with_the_chosen_loss_normalisation(normalization: str) -> None:
    torch.manual_seed(0)
    task = FlowTask(model=build_geovit("flow", **TINY, iters=2), loss_normalization=normalization)
    sample = SparseSyntheticFlow(length=1, split="train", size=(32, 48), seed=1)[0]
    batch = {k: v[None] for k, v in sample.items() if torch.is_tensor(v)}
    assert 0 < batch["valid"].float().mean() < 1  # sparse: the two normalisations differ
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*self.log.*")  # no Trainer attached
        torch.manual_seed(1)
        loss = task.training_step(batch, 0)
    torch.manual_seed(1)
    predictions = task(batch)
    expected = {
        how: sequence_loss(predictions, batch["flow"], batch["valid"], gamma=0.9,
                           max_magnitude=400.0, normalization=how)
        for how in ("valid", "all")
    }  # fmt: skip
    torch.testing.assert_close(loss, expected[normalization], rtol=0, atol=0)
    assert not torch.isclose(expected["valid"], expected["all"])


def test_task_refuses_an_unknown_loss_normalisation() -> None:
    with pytest.raises(ValueError, match="loss_normalization must be 'valid' or 'all'"):
        FlowTask(model=build_geovit("flow", **TINY, iters=1), loss_normalization="mean")
