"""The table of ``benchmarks/run.py``'s measurements: name -> what it measures, the
function that measures it (``measure_training`` / ``measure_inference``) and its expected
full-size seconds."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from bench_config import Config
from measure_inference import (
    measure_adaptive,
    measure_data,
    measure_geovit,
    measure_raft,
    measure_tiled,
)
from measure_training import (
    measure_ckpt,
    measure_encoder,
    measure_optimizer,
    measure_peak,
    measure_profile,
    measure_refinement,
    measure_train,
    measure_train_loss,
)


@dataclass(frozen=True)
class Measurement:
    """One unit of the suite: what it measures, how, and its expected full-size seconds on
    the reference machine (2 cores of a Xeon with AMX, see BENCHMARKS.md)."""

    what: str
    run: Callable[[Config], dict[str, Any]]
    estimate_s: float


def _data_units() -> dict[str, Measurement]:
    units = {}
    for tree in ("sintel", "kitti"):
        for loader in ("geovit", "torchvision", "ptlflow"):
            units[f"data_{tree}_{loader}"] = Measurement(
                f"{tree}-like decode + augment, one worker, {loader}",
                lambda cfg, loader=loader, tree=tree: measure_data(cfg, loader, tree),
                {"geovit": 15, "torchvision": 6, "ptlflow": 25}[loader],
            )
    return units


MEASUREMENTS: dict[str, Measurement] = {
    "peak_fp32": Measurement(
        "fp32 matmul (machine ceiling)", lambda c: measure_peak(c, torch.float32), 10
    ),
    "peak_bf16": Measurement(
        "bf16 matmul (machine ceiling)", lambda c: measure_peak(c, torch.bfloat16), 5
    ),
    "encoder_fp32": Measurement(
        "encoder forward, forward+backward, fp32", lambda c: measure_encoder(c, False), 75
    ),
    "encoder_bf16": Measurement(
        "encoder forward, forward+backward, bf16", lambda c: measure_encoder(c, True), 30
    ),
    "encoder_compiled_fp32": Measurement(
        "encoder forward, forward+backward, fp32, VideoViT(compile=True)",
        lambda c: measure_encoder(c, False, compiled=True),
        180,
    ),
    "refinement": Measurement(
        "one refinement iteration in parts, bf16 where native", measure_refinement, 20
    ),
    "train_fp32": Measurement("training step, fp32", lambda c: measure_train(c, False), 230),
    "train_bf16": Measurement("training step, bf16", lambda c: measure_train(c, True), 80),
    "train_loss": Measurement("loss after a few steps, fp32 vs bf16", measure_train_loss, 40),
    "ckpt_off": Measurement(
        "step without checkpointing, bf16 where native", lambda c: measure_ckpt(c, False), 110
    ),
    "ckpt_on": Measurement(
        "step with checkpointing, bf16 where native", lambda c: measure_ckpt(c, True), 130
    ),
    "tiled_sintel": Measurement("tiled evaluation, Sintel size", lambda c: measure_tiled(c, 0), 30),
    "tiled_2x": Measurement("tiled evaluation, 2x Sintel area", lambda c: measure_tiled(c, 1), 50),
    **_data_units(),
    "anchor_raft_fp32": Measurement(
        "RAFT-large inference, fp32", lambda c: measure_raft(c, False), 30
    ),
    "anchor_raft_bf16": Measurement(
        "RAFT-large inference, bf16", lambda c: measure_raft(c, True), 30
    ),
    "anchor_geovit_fp32": Measurement(
        "GeoViT inference, fp32", lambda c: measure_geovit(c, False, False), 60
    ),
    "anchor_geovit_bf16": Measurement(
        "GeoViT inference, bf16", lambda c: measure_geovit(c, True, False), 25
    ),
    "anchor_geovit_adaptive": Measurement(
        "GeoViT inference with adaptive_stop, bf16 where native",
        lambda c: measure_geovit(c, None, True),
        25,
    ),
    "profile_encoder": Measurement(
        "per-op profile, encoder forward+backward", lambda c: measure_profile(c, "encoder"), 20
    ),
    "profile_train_step": Measurement(
        "per-op profile, one training step", lambda c: measure_profile(c, "step"), 40
    ),
    "optimizer_step": Measurement(
        "AdamW step, fused vs foreach vs for_loop, fp32", measure_optimizer, 20
    ),
    "adaptive_stop_trained": Measurement(
        "adaptive_stop on the trained demo checkpoint, fp32, 1 thread", measure_adaptive, 70
    ),
}


