"""The LightningDataModule shared by the flow, stereo and depth tasks.

A DataModule holds a training mixture (``[{dataset, repeat}, ...]``), named
validation sets (logged as ``val/<name>/<metric>``), named test sets and
predict sets. Every evaluation batch carries its set name in
``batch["meta"]["set"]``.

Distributed use: the training loader uses :class:`~datamodules.sampling.TrainSampler`
and evaluation loaders :class:`~datamodules.sampling.EvalShardSampler`, which
shard by ``torch.distributed`` rank themselves. Run the Trainer with
``use_distributed_sampler=False`` (GeoViT's CLI default): with ``True`` Lightning
wraps these samplers in a padding ``DistributedSampler`` that would count some
evaluation samples twice, so GeometryTask refuses that setting on more than one
process, and an evaluation pass whose synced sample count differs from the set
size stops with an error.

Resume: the training loader is a :class:`~datamodules.sampling.TrainLoader`,
whose checkpointed state is the next unseen batch, so ``--ckpt_path last``
continues a run killed mid-epoch exactly.

Undecodable training samples (``on_decode_error``): by default the first one
stops the run with a :class:`~datamodules.datasets.base.SampleDecodeError`
naming dataset, sample and file. With ``"skip"`` the sample is dropped from its
batch (the batch is one sample smaller; a batch that loses every sample skips
its optimizer step on every rank), a warning names it, and the task logs the
running count as ``train/skipped_samples``. Evaluation sets always raise: a
benchmark number must not silently leave a sample out.
"""

from __future__ import annotations

import logging
import random
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Literal

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, default_collate

from datamodules.datasets.base import GeometryDataset, SampleDecodeError, Task
from datamodules.mixing import Mixture, MixtureEntry
from datamodules.sampling import EvalShardSampler, TrainLoader, TrainSampler

DecodePolicy = Literal["raise", "skip"]

logger = logging.getLogger(__name__)


class NamedSet(Dataset):
    """An evaluation dataset whose samples carry ``meta["set"] = name``."""

    def __init__(self, name: str, dataset: GeometryDataset) -> None:
        self.name = name
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict[str, Any]:
        sample = self.dataset[index]
        sample["meta"] = {**sample["meta"], "set": self.name}
        return sample


def collate_samples(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack the tensors of a batch; ``meta`` stays a list of per-sample dicts.

    Datasets of one mixture carry different meta entries (Sintel has ``pass``,
    KITTI does not), which ``default_collate`` cannot merge into one dict.
    """
    batch = default_collate([{k: v for k, v in s.items() if k != "meta"} for s in samples])
    batch["meta"] = [s["meta"] for s in samples]
    return batch


class SkipUndecodable(Dataset):
    """A training dataset whose undecodable samples become ``{"skipped": record}`` markers.

    The record holds ``dataset``, ``id`` (the sample id, else ``"index N"``), ``file``
    (``None`` when the error names none), ``error`` (the message) and ``key`` (the draw
    key); :func:`collate_skipping` takes the markers out of their batch.
    """

    def __init__(self, dataset: Dataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: int) -> dict[str, Any]:
        try:
            return self.dataset[key]
        except SampleDecodeError as error:
            sample = error.sample_id if error.sample_id is not None else f"index {error.index}"
            record = {"dataset": error.dataset, "id": sample, "file": error.path,
                      "error": str(error), "key": int(key)}  # fmt: skip
            return {"skipped": record}


def collate_skipping(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """:func:`collate_samples` of the decoded samples, plus ``"skipped"``: the records of
    the others (see :class:`SkipUndecodable`). A batch with no decoded sample is
    ``{"meta": [], "skipped": [...]}``."""
    decoded = [s for s in samples if "skipped" not in s]
    batch = collate_samples(decoded) if decoded else {"meta": []}
    batch["skipped"] = [s["skipped"] for s in samples if "skipped" in s]
    return batch


def seed_worker(worker_id: int) -> None:
    """Seed numpy's and Python's global generators from the worker's torch seed.

    GeoViT's own augmentation never uses global generators (it is keyed by
    sample); this only keeps third-party code in workers from sharing a seed.
    """
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


class GeometryDataModule(L.LightningDataModule):
    """Training mixture + named evaluation sets for one task.

    Args:
        train: the training mixture; ``None`` for evaluation-only use.
        val, test, predict: named evaluation sets, e.g. ``{"sintel_final": Sintel(...)}``.
        batch_size: training batch size per process.
        eval_batch_size: batch size of validation/test/predict loaders (benchmark
            images differ in size within a set, so 1 by default).
        num_workers: DataLoader worker processes per loader.
        seed: seed of the training order; augmentation draws are seeded per
            sample by each dataset's own ``seed``.
        pin_memory: pin host memory (useful on GPUs).
        on_decode_error: a training sample whose files cannot be decoded stops the run
            (``"raise"``, the error names the file) or is dropped from its batch,
            warned about and counted in ``train/skipped_samples`` (``"skip"``).
    """

    task: ClassVar[Task]

    def __init__(
        self,
        *,
        train: Sequence[MixtureEntry] | None = None,
        val: Mapping[str, GeometryDataset] | None = None,
        test: Mapping[str, GeometryDataset] | None = None,
        predict: Mapping[str, GeometryDataset] | None = None,
        batch_size: int = 8,
        eval_batch_size: int = 1,
        num_workers: int = 4,
        seed: int = 0,
        pin_memory: bool = False,
        on_decode_error: DecodePolicy = "raise",
    ) -> None:
        super().__init__()
        if on_decode_error not in ("raise", "skip"):
            raise ValueError(
                f"{type(self).__name__}: on_decode_error must be 'raise' or 'skip', "
                f"got {on_decode_error!r}"
            )
        for option, value in (("batch_size", batch_size), ("eval_batch_size", eval_batch_size)):
            if value < 1:
                raise ValueError(f"{type(self).__name__}: {option} must be >= 1, got {value}")
        if num_workers < 0:
            raise ValueError(f"{type(self).__name__}: num_workers must be >= 0, got {num_workers}")
        self.train_entries = list(train or [])
        self.val_sets = dict(val or {})
        self.test_sets = dict(test or {})
        self.predict_sets = dict(predict or {})
        for role, datasets in (
            ("train", [e.dataset for e in self.train_entries]),
            ("val", self.val_sets.values()),
            ("test", self.test_sets.values()),
            ("predict", self.predict_sets.values()),
        ):
            for dataset in datasets:
                if dataset.task != self.task:
                    raise ValueError(
                        f"{type(self).__name__}: {role} dataset {dataset.name} is a "
                        f"{dataset.task} dataset, this DataModule serves the {self.task} task"
                    )
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size
        self.num_workers = num_workers
        self.seed = seed
        self.pin_memory = pin_memory
        self.on_decode_error = on_decode_error
        self.mixture = Mixture(self.train_entries) if self.train_entries else None
        self._train_sampler: TrainSampler | None = None

    # ------------------------------------------------------------------ names

    @property
    def val_names(self) -> list[str]:
        """Validation set names, in dataloader order (``dataloader_idx``)."""
        return list(self.val_sets)

    @property
    def test_names(self) -> list[str]:
        return list(self.test_sets)

    @property
    def predict_names(self) -> list[str]:
        return list(self.predict_sets)

    # ------------------------------------------------------------ dataloaders

    def _loader(
        self,
        dataset: Dataset,
        *,
        loader: type[DataLoader] = DataLoader,
        collate_fn: Callable[[list[dict[str, Any]]], dict[str, Any]] = collate_samples,
        **kwargs: Any,
    ) -> DataLoader:
        return loader(
            dataset,
            num_workers=self.num_workers,
            pin_memory=self.pin_memory,
            worker_init_fn=seed_worker,
            collate_fn=collate_fn,
            persistent_workers=False,
            **kwargs,
        )

    def train_dataloader(self) -> TrainLoader:
        if self.mixture is None:
            raise ValueError(f"{type(self).__name__}: no training datasets configured (train=...)")
        self._train_sampler = TrainSampler(len(self.mixture), seed=self.seed)
        logger.info("training mixture: %s", self.mixture.summary())
        skip = self.on_decode_error == "skip"
        return self._loader(
            SkipUndecodable(self.mixture) if skip else self.mixture,
            loader=TrainLoader,
            collate_fn=collate_skipping if skip else collate_samples,
            batch_size=self.batch_size,
            sampler=self._train_sampler,
            drop_last=True,
        )

    def _eval_loaders(self, sets: Mapping[str, GeometryDataset], role: str) -> list[DataLoader]:
        if not sets:
            raise ValueError(f"{type(self).__name__}: no {role} datasets configured ({role}=...)")
        loaders = []
        for name, dataset in sets.items():
            named = NamedSet(name, dataset)
            loaders.append(
                self._loader(
                    named, batch_size=self.eval_batch_size, sampler=EvalShardSampler(len(named))
                )
            )
        return loaders

    def val_dataloader(self) -> list[DataLoader]:
        return self._eval_loaders(self.val_sets, "val")

    def test_dataloader(self) -> list[DataLoader]:
        return self._eval_loaders(self.test_sets, "test")

    def predict_dataloader(self) -> list[DataLoader]:
        return self._eval_loaders(self.predict_sets, "predict")
