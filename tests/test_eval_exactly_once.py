"""Exactly-once evaluation: 2 CPU processes give the metrics of 1, and count every sample once.

The validation set has 7 samples, so the two shards hold 4 and 3 (indices ``r::2``) and no
batch size of 2, 3 or 4 divides them evenly. The 2-process runs are real ``geovit fit``,
``geovit validate`` and ``geovit test`` subprocesses with ``--trainer.strategy ddp`` (gloo);
the 1-process references run in-process on the checkpoint the 2-process fit wrote.
"""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch
from torch.utils.data import DataLoader

from datamodules import SyntheticFlowDataModule
from datamodules.datamodule import NamedSet, collate_samples
from datamodules.sampling import EvalShardSampler
from geovit.cli import main
from geovit.factory import build_geovit
from geovit.tasks import FlowTask

REPO = Path(__file__).resolve().parents[1]
DEMO = str(REPO / "configs" / "demo" / "flow_synthetic_warping.yaml")
SIZE = 7
DUMP = "--trainer.callbacks+=fakes.eval_metrics.EvalMetricsDump"
METRICS = ("epe", "px1", "px3", "px5", "fl_all", "skipped_images")


def cli_args(command: str, root: Path, *, devices: int, eval_batch_size: int) -> list[str]:
    """The demo config shrunk to a 1-block ViT on 32x48 scenes and a 7-sample held-out set;
    each rank's logged metrics go to ``root/dump`` (:class:`fakes.eval_metrics.EvalMetricsDump`)."""
    return [
        command, "--config", DEMO,
        "--trainer.devices", str(devices),
        "--trainer.strategy", "ddp" if devices > 1 else "auto",
        "--trainer.enable_progress_bar", "false",
        "--trainer.enable_model_summary", "false",
        "--trainer.default_root_dir", str(root),
        "--trainer.logger.init_args.save_dir", str(root),
        "--model.init_args.model.init_args.encoder.init_args.embed_dim", "32",
        "--model.init_args.model.init_args.encoder.init_args.depth", "1",
        "--model.init_args.model.init_args.encoder.init_args.num_heads", "2",
        "--model.init_args.model.init_args.head.init_args.in_channels", "32",
        "--data.init_args.size", "[32, 48]",
        "--data.init_args.train_length", "8",
        "--data.init_args.batch_size", "2",
        "--data.init_args.val_length", str(SIZE),
        "--data.init_args.eval_batch_size", str(eval_batch_size),
        DUMP, f"--trainer.callbacks.out_dir={root / 'dump'}",
    ]  # fmt: skip


def run_two_processes(args: list[str], root: Path) -> subprocess.CompletedProcess:
    """``python -m geovit ARGS`` with 2 DDP processes on CPU (Lightning starts the second)."""
    env = {**os.environ, "PYTHONPATH": f"{REPO / 'tests'}{os.pathsep}{REPO}"}
    env.pop("LOCAL_RANK", None)
    root.mkdir(parents=True, exist_ok=True)
    return subprocess.run([sys.executable, "-m", "geovit", *args], env=env, cwd=root,
                          capture_output=True, text=True, timeout=240)  # fmt: skip


def dumps(root: Path, stage: str, world: int) -> list[dict]:
    """What each rank logged at the end of ``stage`` (one record per rank)."""
    return [json.loads((root / "dump" / f"{stage}_rank{r}.json").read_text()) for r in range(world)]


def csv_rows(root: Path) -> list[dict[str, str]]:
    """The rows of the run's CSVLogger ``metrics.csv`` (written by rank 0 only): the fit's
    ``version_0``, or the evaluation's ``eval/<command>_<stamp>`` folder."""
    (path,) = root.glob("flow_synthetic_warping/**/metrics.csv")
    with path.open() as handle:
        return list(csv.DictReader(handle))


def assert_same_metrics(got: dict[str, float], expected: dict[str, float], stage: str) -> None:
    assert got[f"{stage}/synthetic/samples"] == SIZE
    assert expected[f"{stage}/synthetic/samples"] == SIZE
    for name in METRICS:
        key = f"{stage}/synthetic/{name}"
        assert got[key] == pytest.approx(expected[key], rel=1e-5, abs=1e-5), key


# ------------------------------------------------------------------- shards


@pytest.mark.parametrize("world", [1, 2, 3, 4])
def test_eval_shards_hold_every_index_exactly_once(world: int) -> None:
    for length in range(world, 14):
        shards = [list(EvalShardSampler(length, rank=r, world_size=world)) for r in range(world)]
        assert sorted(i for shard in shards for i in shard) == list(range(length))
        assert [len(EvalShardSampler(length, rank=r, world_size=world)) for r in range(world)] == [
            len(shard) for shard in shards
        ]
        assert max(map(len, shards)) - min(map(len, shards)) <= 1
    assert [list(EvalShardSampler(7, rank=r, world_size=2)) for r in range(2)] == [
        [0, 2, 4, 6],
        [1, 3, 5],
    ]


def test_a_set_smaller_than_the_world_is_refused_instead_of_hanging() -> None:
    sampler = EvalShardSampler(1, rank=1, world_size=2)
    message = (
        "EvalShardSampler: an evaluation set of 1 sample(s) cannot be split over 2 processes "
        "without leaving a process with nothing to evaluate; run it on at most 1 process(es) "
        "(trainer.devices x trainer.num_nodes)"
    )
    with pytest.raises(ValueError, match=re.escape(message)):
        len(sampler)
    with pytest.raises(ValueError, match=re.escape(message)):
        iter(EvalShardSampler(1, rank=0, world_size=2))
    assert list(EvalShardSampler(2, rank=1, world_size=2)) == [1]


# ------------------------------------------------------- the runtime check


class SampledFlowData(SyntheticFlowDataModule):
    """The synthetic flow data with the validation loader drawing ``indices`` (a broken
    sampler that repeats or drops samples, as a padding DistributedSampler would)."""

    def __init__(self, indices: list[int]) -> None:
        super().__init__(size=(32, 48), train_length=4, val_length=SIZE, eval_batch_size=2)
        self.indices = indices

    def val_dataloader(self) -> DataLoader:
        named = NamedSet("synthetic", self.val_sets["synthetic"])
        return DataLoader(named, batch_size=2, sampler=self.indices, collate_fn=collate_samples)


def _validate(tmp_path: Path, indices: list[int], **trainer_options) -> list[dict]:
    torch.manual_seed(0)
    task = FlowTask(
        model=build_geovit("flow", embed_dim=32, depth=1, num_heads=2, iters=1),
        num_visualisations=0,
    )
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False,
                        use_distributed_sampler=False, default_root_dir=tmp_path,
                        **trainer_options)  # fmt: skip
    return trainer.validate(task, datamodule=SampledFlowData(indices), verbose=False)


@pytest.mark.parametrize(
    ("indices", "counted"), [([*range(SIZE), 0], 8), (list(range(SIZE - 1)), 6)]
)
def test_a_repeated_or_dropped_sample_fails_the_evaluation(
    tmp_path: Path, indices: list[int], counted: int
) -> None:
    message = (
        f"val set 'synthetic' has 7 samples but its metric counted {counted} over 1 process(es): "
        "every sample must be evaluated exactly once. Give each evaluation loader an "
        "EvalShardSampler and keep trainer.use_distributed_sampler false"
    )
    with pytest.raises(RuntimeError, match=re.escape(message)):
        _validate(tmp_path, indices)


def test_a_pass_cut_short_by_limit_val_batches_is_not_held_to_the_set_size(
    tmp_path: Path,
) -> None:
    (result,) = _validate(tmp_path, list(range(SIZE)), limit_val_batches=2)
    assert result["val/synthetic/samples"] == 4  # two batches of 2, as asked
    (whole,) = _validate(tmp_path, list(range(SIZE)))
    assert whole["val/synthetic/samples"] == SIZE


# ------------------------------------------------------ 2 processes vs 1


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2-process ``geovit fit``: 2 steps, then validation with batch 3 (rank 0 runs batches
    of 3 and 1, rank 1 one batch of 3), ``last.ckpt`` written at step 2."""
    root = tmp_path_factory.mktemp("fit2")
    args = [*cli_args("fit", root, devices=2, eval_batch_size=3),
            "--trainer.max_steps", "2", "--trainer.val_check_interval", "2",
            "--checkpoint.dirpath", str(root / "checkpoints"),
            "--checkpoint.every_n_train_steps", "2", "--checkpoint.monitor", "null"]  # fmt: skip
    result = run_two_processes(args, root)
    assert result.returncode == 0, result.stderr[-3000:]
    return root


@pytest.fixture(scope="module")
def one_process(fitted: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """``geovit validate`` (batch 2) and ``geovit test`` (batch 4) in one process on the
    weights the 2-process fit validated: ``{"val": metrics, "test": metrics}``."""
    checkpoint = str(fitted / "checkpoints" / "last.ckpt")
    logged = {}
    for command, stage, batch in (("validate", "val", 2), ("test", "test", 4)):
        root = tmp_path_factory.mktemp(f"{command}1")
        args = [
            *cli_args(command, root, devices=1, eval_batch_size=batch),
            "--ckpt_path",
            checkpoint,
        ]
        assert main(args) == 0
        (record,) = dumps(root, stage, 1)
        assert record["local_samples"] == SIZE
        assert float(csv_rows(root)[-1][f"{stage}/synthetic/samples"]) == SIZE
        logged[stage] = record["metrics"]
    return logged


@pytest.mark.slow
def test_validation_inside_two_process_fit_counts_each_sample_once(
    fitted: Path, one_process: dict[str, dict]
) -> None:
    ranks = dumps(fitted, "val", 2)
    assert [r["world_size"] for r in ranks] == [2, 2]
    assert [r["global_step"] for r in ranks] == [2, 2]
    assert [r["local_samples"] for r in ranks] == [4, 3]  # the shards: nothing padded
    assert ranks[0]["metrics"] == ranks[1]["metrics"]  # synced: every rank logs the whole set
    assert_same_metrics(ranks[0]["metrics"], one_process["val"], "val")
    (row,) = [r for r in csv_rows(fitted) if r.get("val/synthetic/samples")]
    assert float(row["val/synthetic/samples"]) == SIZE
    assert float(row["val/synthetic/epe"]) == pytest.approx(one_process["val"]["val/synthetic/epe"])


@pytest.mark.slow
@pytest.mark.parametrize(
    ("command", "stage", "batch"), [("validate", "val", 2), ("test", "test", 4)]
)
def test_two_process_evaluation_equals_one_process(
    fitted: Path, one_process: dict[str, dict], tmp_path: Path, command: str, stage: str,
    batch: int,
) -> None:  # fmt: skip
    checkpoint = str(fitted / "checkpoints" / "last.ckpt")
    args = [
        *cli_args(command, tmp_path, devices=2, eval_batch_size=batch),
        "--ckpt_path",
        checkpoint,
    ]
    result = run_two_processes(args, tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    ranks = dumps(tmp_path, stage, 2)
    assert [r["world_size"] for r in ranks] == [2, 2]
    assert [r["local_samples"] for r in ranks] == [4, 3]
    assert ranks[0]["metrics"] == ranks[1]["metrics"]
    assert_same_metrics(ranks[0]["metrics"], one_process[stage], stage)
    (row,) = csv_rows(tmp_path)
    assert float(row[f"{stage}/synthetic/samples"]) == SIZE
    # both processes wrote into one evaluation folder (the second inherits the first's choice)
    assert len(list(tmp_path.glob("flow_synthetic_warping/eval/*"))) == 1
    # the results table (a row per set) printed from the metrics of the whole set
    assert re.search(r"│ synthetic +│.*│ +7 │", result.stdout), result.stdout
    assert "sync_dist=True" not in result.stderr  # values are synced once, by the metric


@pytest.mark.slow
def test_lightning_distributed_sampler_is_refused_over_two_processes(tmp_path: Path) -> None:
    args = [*cli_args("validate", tmp_path, devices=2, eval_batch_size=2),
            "--trainer.use_distributed_sampler", "true",
            "--allow_random_weights", "true"]  # fmt: skip
    result = run_two_processes(args, tmp_path)
    assert result.returncode != 0
    message = (
        "ValueError: val set 'synthetic': its loader was given a DistributedSamplerWrapper, which "
        "pads or re-splits the shards so that samples are counted twice or left out; set "
        "trainer.use_distributed_sampler: false (GeoViT's default)"
    )
    assert message in result.stderr, result.stderr[-3000:]
    assert not (tmp_path / "dump").exists()  # refused before any sample was evaluated
