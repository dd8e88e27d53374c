"""``geovit export CKPT --format onnx|torchscript --size HxW``: a trained model for deployment.

The exported graph is the task's own evaluation forward
(:meth:`~geovit.tasks.base.GeometryTask.infer`: padding to the patch size, the run's tiling,
the refinement loop with its warps) traced at one input size. Fixed at export time:

* the input size ``H x W`` and the batch size (``--batch-size``, default 1);
* the refinement steps (``--iters``, default the run's evaluation iterations; a run's
  ``adaptive_stop`` is switched off: the graph runs every step);
* the tiling: the run's tiles (or ``--tile-size``/``--tile-stride``), unrolled into the
  graph, or none with ``--no-tiling``;
* float32 arithmetic (the run's autocast precision is not exported).

Inputs ``image1``, ``image2``: ``(B, 3, H, W)`` float32 RGB in [0, 1]; output
``prediction``: ``(B, 2, H, W)`` flow or ``(B, 1, H, W)`` disparity in px, float32.

One formulation differs from the eager model, with the same numbers: the spatial position
embedding, which the encoder resamples to the patch grid at run time (and caches keyed on the
parameter's storage, which tracing cannot read), is computed once at export and stored as a
constant of the graph. Two-view depth is not exported: its camera geometry solves a 3x3
system per pixel (``torch.linalg.solve``), which has no ONNX operator.

After writing, the file is run on a test pair and compared with the PyTorch model; the
largest difference is printed and a difference above ``--tolerance`` (1e-3 px) exits 1.
ONNX files are run with ``onnxruntime`` (``pip install onnxruntime``; without it the check is
skipped with a warning).
"""

from __future__ import annotations

import argparse
import copy
import logging
import sys
import warnings
from pathlib import Path
from typing import Any, Literal

import numpy as np

logger = logging.getLogger(__name__)

Format = Literal["onnx", "torchscript"]
SUFFIX = {"onnx": ".onnx", "torchscript": ".pt"}


def parse_size(text: str) -> tuple[int, int]:
    """``"436x1024"`` -> ``(436, 1024)``."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise argparse.ArgumentTypeError(f"--size {text!r}: expected HxW, e.g. 436x1024")
    return int(parts[0]), int(parts[1])


def exportable(task: Any, size: tuple[int, int], *, batch: int = 1) -> Any:
    """The task's evaluation forward at ``size`` as a plain ``nn.Module`` for tracing.

    Args:
        task: a loaded flow or stereo task (copied; the original is left as it is).
        size: ``(H, W)`` of the inputs.
        batch: batch size of the inputs.

    Returns:
        A module ``forward(image1, image2) -> (B, D, H, W)`` in eval mode whose encoder uses
        the position table of this size as a constant (see the module notes).

    Raises:
        ValueError: a depth task, or an encoder asked for more than one patch grid.
    """
    import torch
    from torch import nn

    if task.target_key == "depth":
        raise ValueError(
            f"{type(task).__name__}: two-view depth cannot be exported (its camera geometry "
            "uses torch.linalg.solve, which has no ONNX operator); use geovit.load in Python"
        )
    task = copy.deepcopy(task).cpu().eval()
    task.adaptive_stop = None  # the graph runs every step: no data-dependent stop
    encoder = task.model.encoder
    resample = encoder.spatial_pos_embed
    tables: dict[tuple[int, int], torch.Tensor] = {}

    def record(h: int, w: int) -> torch.Tensor:
        table = resample(h, w)
        tables[(int(h), int(w))] = table.detach().clone()
        return table

    class Exported(nn.Module):
        """``task.infer`` on ``(image1, image2)``; the task is held outside the module tree
        (a LightningModule asks for its Trainer when traced), its network inside it."""

        def __init__(self) -> None:
            super().__init__()
            self.model = task.model
            object.__setattr__(self, "task", task)

        def forward(self, image1: torch.Tensor, image2: torch.Tensor) -> torch.Tensor:
            return self.task.infer({"image1": image1, "image2": image2}).float()

    module = Exported().eval()
    example = torch.zeros(batch, 3, *size)
    encoder.spatial_pos_embed = record  # warm-up: which patch grid does this size use?
    with torch.no_grad():
        module(example, example)
    if len(tables) != 1:
        raise ValueError(f"the encoder used patch grids {sorted(tables)} at size {size}")
    (table,) = tables.values()
    encoder.register_buffer("exported_pos_embed", table, persistent=False)
    encoder.spatial_pos_embed = lambda h, w: encoder.exported_pos_embed  # (1, h*w, C)
    return module


def export(
    module: Any, path: Path, fmt: Format, example: tuple[Any, Any], *, optimize: bool = False
) -> None:
    """Write ``module`` traced on ``example`` as ONNX (``torch.onnx.export``, dynamo) or
    TorchScript (``torch.jit.trace``) to ``path``.

    ``optimize`` runs onnxscript's graph optimiser on the ONNX model. It is off by default:
    measured on the tiny test run at 256x736 it doubled the export time (74 s vs 33 s) and
    the file size (28 MB vs 17 MB, folded constants) for the same outputs, and onnxruntime
    optimises the graph when it loads it anyway."""
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer warnings: every shape check becomes a constant
        if fmt == "onnx":
            torch.onnx.export(module, example, str(path), dynamo=True, external_data=False,
                              optimize=optimize, input_names=["image1", "image2"],
                              output_names=["prediction"], verbose=False)  # fmt: skip
        else:
            traced = torch.jit.trace(module, example, check_trace=False)
            torch.jit.save(traced, str(path))


def run_exported(path: Path, fmt: Format, image1: np.ndarray, image2: np.ndarray) -> np.ndarray:
    """The exported file's prediction on ``(B,3,H,W)`` float32 inputs (onnxruntime on the
    CPU for ONNX, ``torch.jit.load`` for TorchScript)."""
    if fmt == "onnx":
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.log_severity_level = 3  # errors only: not its constant-folding notes
        session = onnxruntime.InferenceSession(
            str(path), options, providers=["CPUExecutionProvider"]
        )
        return session.run(None, {"image1": image1, "image2": image2})[0]
    import torch

    loaded = torch.jit.load(str(path), map_location="cpu")
    with torch.no_grad():
        return loaded(torch.from_numpy(image1), torch.from_numpy(image2)).numpy()


def check_pair(size: tuple[int, int], batch: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random pair (second = first shifted by 2 px) of ``(B,3,H,W)`` float32."""
    import torch
    import torch.nn.functional as F

    generator = torch.Generator().manual_seed(seed)
    coarse = torch.rand(batch, 3, size[0] // 8 + 2, size[1] // 8 + 2, generator=generator)
    image = F.interpolate(coarse, size=(size[0] + 2, size[1] + 2), mode="bilinear")
    return image[..., :-2, :-2].numpy(), image[..., 2:, 2:].numpy()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="geovit export",
        description="Export a trained flow or stereo model as ONNX or TorchScript at a fixed "
        "input size (and batch, iterations, tiling); the file is checked against PyTorch.",
    )
    parser.add_argument("ckpt", type=Path, metavar="CKPT", help="checkpoint or run folder")
    parser.add_argument("--format", required=True, choices=["onnx", "torchscript"])
    parser.add_argument("--size", required=True, type=parse_size, help="input HxW, e.g. 436x1024")
    parser.add_argument("--out", type=Path,
                        help="output file (default: <ckpt stem>_<H>x<W>.onnx or .pt)")  # fmt: skip
    parser.add_argument("--iters", type=int, help="refinement steps (default: the run's)")
    parser.add_argument("--batch-size", type=int, default=1, help="batch size of the inputs")
    parser.add_argument("--config", type=Path, action="append",
                        help="config(s) of the run (default: its config.yaml)")  # fmt: skip
    parser.add_argument("--tile-size", type=int, nargs=2, metavar=("H", "W"))
    parser.add_argument("--tile-stride", type=int, metavar="S")
    parser.add_argument("--no-tiling", action="store_true", help="export without the tiles")
    parser.add_argument("--optimize", action="store_true",
                        help="run onnxscript's optimiser on the ONNX graph (slower)")  # fmt: skip
    parser.add_argument("--tolerance", type=float, default=1e-3,
                        help="largest accepted difference to PyTorch (px)")  # fmt: skip
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``geovit export``; 0 on success, 1 if the check fails, 2 for bad input."""
    parser = build_parser()
    args = parser.parse_args(argv)
    for option in ("iters", "batch_size"):
        value = getattr(args, option)
        if value is not None and value < 1:
            parser.error(f"--{option.replace('_', '-')} must be >= 1, got {value}")
    if (args.tile_size is None) != (args.tile_stride is None):
        parser.error("give --tile-size and --tile-stride together")
    if args.format == "onnx":
        import importlib.util

        missing = [name for name in ("onnx", "onnxscript") if not importlib.util.find_spec(name)]
        if missing:
            parser.exit(2, f"geovit export: error: --format onnx needs {' and '.join(missing)} "
                           "(pip install 'geovit[export]')\n")  # fmt: skip
    from geovit.api import load, resolve_checkpoint

    try:
        ckpt = resolve_checkpoint(args.ckpt)
        model = load(ckpt, config=args.config, iters=args.iters, tiling=not args.no_tiling,
                     tile_size=tuple(args.tile_size) if args.tile_size else None,
                     tile_stride=args.tile_stride, precision="32-true")  # fmt: skip
        module = exportable(model.task, args.size, batch=args.batch_size)
    except (ValueError, OSError) as err:
        parser.exit(2, f"geovit export: error: {err}\n")
    path = args.out or Path(f"{ckpt.stem}_{args.size[0]}x{args.size[1]}{SUFFIX[args.format]}")
    import torch

    image1, image2 = check_pair(args.size, args.batch_size)
    example = (torch.from_numpy(image1), torch.from_numpy(image2))
    export(module, path, args.format, example, optimize=args.optimize)
    logger.info("wrote %s", path)
    try:
        got = run_exported(path, args.format, image1, image2)
    except ImportError as err:
        logger.warning("not checked against PyTorch: %s (pip install onnxruntime)", err)
        sys.stdout.write(f"wrote {path} (not checked)\n")
        return 0
    expected = model.predict({"image1": example[0], "image2": example[1]}).numpy()
    error = float(np.abs(got - expected).max())
    sys.stdout.write(
        f"wrote {path}: {args.format}, input {args.batch_size}x3x{args.size[0]}x{args.size[1]}, "
        f"max |exported - PyTorch| = {error:.3g} px on a test pair\n"
    )
    if not error <= args.tolerance:
        sys.stderr.write(
            f"geovit export: the exported model differs from PyTorch by {error:.3g} px "
            f"(> --tolerance {args.tolerance:g})\n"
        )
        return 1
    return 0
