"""Data-pipeline benchmark: fake Sintel and KITTI trees, three loaders, samples per second.

The trees hold full-size files in the real layouts and formats, written with ``geovit.io``:
Sintel ``Sintel/training/clean/<scene>/frame_NNNN.png`` + ``training/flow/<scene>/*.flo``;
KITTI 2015 ``KittiFlow/training/image_2/NNNNNN_1{0,1}.png`` + ``flow_occ/NNNNNN_10.png``
(16-bit KITTI flow PNG, sparse). Pixels come from :class:`~datamodules.synthetic.SyntheticFlow`
(textured layers), so the PNGs compress like rendered images rather than like noise.

The loaders read the same files:

- ``geovit``: our datasets with the training augmentors (RAFT's recipe);
- ``torchvision``: ``torchvision.datasets.Sintel`` / ``KittiFlow`` with no transform, the
  floor (decode only, PIL images and numpy flow out);
- ``ptlflow``: ptlflow's ``SintelDataset`` / ``KittiDataset`` with the transform list that
  ptlflow 0.4.2's ``flow_datamodule.py`` builds for training on Sintel / KITTI 2015.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from torch.utils.data import DataLoader, Dataset

from datamodules.synthetic import SyntheticFlow
from geovit.io import write_flow, write_image, write_kitti_flow

__all__ = [
    "PTLFLOW_REQUIREMENTS",
    "DataSizes",
    "Loader",
    "Repeat",
    "Tree",
    "build_dataset",
    "samples_per_second",
    "write_kitti_tree",
    "write_sintel_tree",
]

Tree = Literal["sintel", "kitti"]
Loader = Literal["geovit", "torchvision", "ptlflow"]
#: what ``pip install --no-deps --target DIR`` needs for ptlflow's data modules to import
#: (its top-level ``__init__`` imports the model registry, which needs these four).
PTLFLOW_REQUIREMENTS = (
    "ptlflow==0.4.2",
    "einops==0.8.2",
    "loguru==0.8.0",
    "pypng==0.20220715.0",
    "scipy==1.17.1",
)
SINTEL_SCENE = "bench_1"


@dataclass(frozen=True)
class DataSizes:
    """Image sizes, training crops (``(H, W)`` px), pairs on disk and samples timed."""

    sintel: tuple[int, int] = (436, 1024)
    sintel_crop: tuple[int, int] = (368, 768)
    kitti: tuple[int, int] = (375, 1242)
    kitti_crop: tuple[int, int] = (288, 960)
    pairs: int = 6
    samples: int = 30
    #: fraction of KITTI pixels with ground truth (flow_occ of KITTI 2015 is ~20-45% dense)
    kitti_density: float = 0.35


def write_sintel_tree(root: Path, size: tuple[int, int], pairs: int) -> Path:
    """``root/Sintel`` with one clean scene of ``pairs + 1`` frames and ``pairs`` flows."""
    sintel = root / "Sintel"
    frames = sintel / "training" / "clean" / SINTEL_SCENE
    flows = sintel / "training" / "flow" / SINTEL_SCENE
    frames.mkdir(parents=True, exist_ok=True)
    flows.mkdir(parents=True, exist_ok=True)
    source = SyntheticFlow(length=pairs + 1, size=size, seed=1)
    for number in range(1, pairs + 2):
        sample = source.read(number - 1)
        write_image(frames / f"frame_{number:04d}.png", sample["image1"])
        if number <= pairs:
            write_flow(flows / f"frame_{number:04d}.flo", sample["flow"])
    return sintel


def write_kitti_tree(root: Path, size: tuple[int, int], pairs: int, density: float) -> Path:
    """``root/KittiFlow/training`` with ``pairs`` frames: both images and a sparse flow_occ."""
    kitti = root / "KittiFlow"
    images = kitti / "training" / "image_2"
    flows = kitti / "training" / "flow_occ"
    images.mkdir(parents=True, exist_ok=True)
    flows.mkdir(parents=True, exist_ok=True)
    source = SyntheticFlow(length=pairs, size=size, seed=2, max_motion=40.0)
    rng = np.random.default_rng(2)
    for index in range(pairs):
        sample = source.read(index)
        write_image(images / f"{index:06d}_10.png", sample["image1"])
        write_image(images / f"{index:06d}_11.png", sample["image2"])
        valid = rng.random(size) < density
        write_kitti_flow(flows / f"{index:06d}_10.png", sample["flow"], valid)
    return kitti


class Repeat(Dataset):
    """``length`` items cycling over ``dataset`` (so a short tree gives many samples)."""

    def __init__(self, dataset: Any, length: int) -> None:
        self.dataset = dataset
        self.length = length

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> Any:
        return self.dataset[index % len(self.dataset)]


def _geovit(tree: Tree, root: Path, sizes: DataSizes) -> Any:
    from datamodules.datasets.kitti import KITTIFlow
    from datamodules.datasets.sintel import Sintel
    from datamodules.transforms import flow_augmentor

    if tree == "sintel":
        transform = flow_augmentor("sintel_stage_sintel", sizes.sintel_crop)
        return Sintel(root / "Sintel", "train", transform=transform, passes="clean")
    return KITTIFlow(
        root / "KittiFlow", "train", transform=flow_augmentor("kitti", sizes.kitti_crop)
    )


def _torchvision(tree: Tree, root: Path) -> Any:
    import torchvision.datasets as tvd

    if tree == "sintel":
        return tvd.Sintel(str(root), split="train", pass_name="clean")
    return tvd.KittiFlow(str(root), split="train")


def _ptlflow(tree: Tree, root: Path, sizes: DataSizes) -> Any:
    """ptlflow's dataset and training transforms, as its ``FlowDataModule`` builds them for
    ``sintel-clean-trainval`` and ``kitti-2015-trainval`` (ptlflow 0.4.2, CPU, fp32)."""
    from ptlflow.data import flow_transforms as ft
    from ptlflow.data.datasets import KittiDataset, SintelDataset

    crop = sizes.sintel_crop if tree == "sintel" else sizes.kitti_crop
    scale = (-0.2, 0.6) if tree == "sintel" else (-0.2, 0.4)
    steps = [
        ft.ToTensor(device="cpu", fp16=False),
        ft.RandomScaleAndCrop(crop, scale, (-0.2, 0.2), sparse=tree == "kitti"),
        ft.ColorJitter(0.4, 0.4, 0.4, 0.5 / 3.14, 0.2),
        ft.GaussianNoise(0.02),
        ft.RandomPatchEraser(0.5, (1, 3), (50, 100), "mean"),
    ]
    if tree == "sintel":
        steps.append(ft.RandomFlip(0.5, 0.1))
    transform = ft.Compose(steps)
    if tree == "sintel":
        return SintelDataset(
            str(root / "Sintel"),
            split="trainval",
            pass_names="clean",
            transform=transform,
            get_occlusion_mask=False,
        )
    return KittiDataset(
        root_dir_2015=str(root / "KittiFlow"),
        split="trainval",
        versions="2015",
        transform=transform,
    )


def build_dataset(loader: Loader, tree: Tree, root: Path, sizes: DataSizes) -> Any:
    """The ``loader``'s dataset over the ``tree`` written under ``root``."""
    if loader == "geovit":
        return _geovit(tree, root, sizes)
    if loader == "torchvision":
        return _torchvision(tree, root)
    if loader == "ptlflow":
        return _ptlflow(tree, root, sizes)
    raise ValueError(f"unknown loader {loader!r}; choose geovit, torchvision or ptlflow")


def _passthrough(sample: Any) -> Any:
    return sample


def samples_per_second(dataset: Any, samples: int) -> dict[str, float]:
    """Throughput of one DataLoader worker delivering ``samples`` items of ``dataset``.

    No batching (``batch_size=None``, items passed through untouched); the worker is forked.
    The clock starts when the first item arrives, so worker start-up and imports are
    excluded; the other ``samples`` items are timed.
    """
    loader = DataLoader(
        Repeat(dataset, samples + 1),
        batch_size=None,
        shuffle=False,
        num_workers=1,
        collate_fn=_passthrough,
        # Linux's default, said explicitly: inside a forkserver child the inherited default
        # would start a second forkserver (seconds of imports) for the worker
        multiprocessing_context="fork",
    )
    iterator = iter(loader)
    first = next(iterator)
    if first is None:
        raise RuntimeError("the dataset returned None")
    start = time.perf_counter()
    count = sum(1 for _ in iterator)
    seconds = time.perf_counter() - start
    if count != samples or not math.isfinite(seconds) or seconds <= 0:
        raise RuntimeError(f"expected {samples} timed samples, got {count} in {seconds} s")
    return {"samples": count, "seconds": seconds, "samples_per_s": count / seconds}
