"""Helpers shared by the dataset families: option checks, listings, dense targets, passes.

Non-finite ground truth (NaN/inf as stored in a ``.flo``/``.pfm``/``.npy``) is never refused:
benchmarks use it to mark unknown values (ETH3D inf, Middlebury > 1e9), so every dataset marks
those pixels invalid (``valid`` False, value 0), the loss and the metrics drop non-finite
targets even where a mask claims them valid, and ``geovit data check`` counts invalid pixels.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from datamodules.datasets.base import DatasetError, require_files

#: RAFT's convention for dense ground truth: |u| or |v| at or above this (px) is invalid.
MAX_DENSE_FLOW = 1000.0

#: render passes of Sintel and the SceneFlow family ("both" = clean then final)
Pass = Literal["clean", "final", "both"]
PASSES: tuple[str, ...] = ("clean", "final", "both")


def check_option(dataset: str, option: str, value: object, allowed: Sequence[object]) -> None:
    """Raise ``ValueError`` naming the option and the allowed values if ``value`` is not one."""
    if value not in allowed:
        raise ValueError(f"{dataset}: {option}={value!r} is not one of {list(allowed)}")


def check_options(
    dataset: str, option: str, values: Sequence[str], allowed: Sequence[str]
) -> tuple[str, ...]:
    """Validate a non-empty, duplicate-free sequence of choices; return it as a tuple."""
    if isinstance(values, str):
        raise ValueError(f"{dataset}: {option} must be a sequence of {list(allowed)}, got a str")
    chosen = tuple(values)
    if not chosen:
        raise ValueError(f"{dataset}: {option} is empty; choose from {list(allowed)}")
    for value in chosen:
        check_option(dataset, option, value, allowed)
    if len(set(chosen)) != len(chosen):
        raise ValueError(f"{dataset}: {option}={list(chosen)} repeats a value")
    return chosen


def dense_flow_target(flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Valid mask of dense ground truth, RAFT-style, and the flow zeroed where it is invalid.

    Args:
        flow: ``(H,W,2)`` float flow in pixels as stored (may hold NaN/inf or huge values).

    Returns:
        ``flow`` ``(H,W,2)`` float32 with 0 at invalid pixels (so that resizing in the
        augmentation cannot spread NaN), and ``valid`` ``(H,W)`` bool: both components finite
        and ``|u|, |v| < MAX_DENSE_FLOW``.
    """
    flow = np.asarray(flow, dtype=np.float32)
    with np.errstate(invalid="ignore"):  # NaN compares False: invalid, as intended
        valid = np.all(np.isfinite(flow) & (np.abs(flow) < MAX_DENSE_FLOW), axis=2)
    return np.where(valid[:, :, None], flow, np.float32(0.0)), valid


def check_same_size(dataset: str, arrays: Iterable[tuple[Path, np.ndarray]]) -> None:
    """Raise :class:`DatasetError` if the decoded files of one sample differ in ``(H, W)``."""
    items = list(arrays)
    sizes = {tuple(array.shape[:2]) for _, array in items}
    if len(sizes) > 1:
        listing = ", ".join(f"{path} {tuple(array.shape[:2])}" for path, array in items)
        raise DatasetError(f"{dataset}: files of one sample differ in size: {listing}")


def listing(folder: Path) -> set[str]:
    """Names of the entries of ``folder`` (one directory read instead of a ``stat`` per file)."""
    return {entry.name for entry in os.scandir(folder)}


def require_listed(
    dataset: str, root: Path, folder: Path, names: Iterable[str], present: set[str] | None = None
) -> None:
    """Raise the missing-file :class:`DatasetError` for the first of ``names`` not in ``folder``.

    ``present`` is ``listing(folder)`` when the caller already has it.
    """
    present = listing(folder) if present is None else present
    for name in names:
        if name not in present:
            require_files(dataset, root, [folder / name])


def pass_names(dataset: str, passes: str) -> tuple[str, ...]:
    """The render passes an option value stands for (``"both"`` = clean then final)."""
    check_option(dataset, "passes", passes, PASSES)
    return ("clean", "final") if passes == "both" else (passes,)
