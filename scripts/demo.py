"""``make demo``: train a tiny GeoViT on SyntheticFlow, validate it tiled, predict, summarise.

Steps (each a real ``geovit`` command, so what the demo shows is what a user runs):

1. ``geovit fit --config configs/demo/flow_synthetic.yaml``: a random-init ViT (64 wide, 2
   blocks, patch 8) with the cost-volume refinement head (RAFT-small parts), 300 steps on
   128x192 scenes, in the precision `precision: auto` picks for this CPU.
2. The zero-flow baseline: the same validation set and the same ``FlowMetrics`` with an
   all-zero prediction.
3. ``geovit validate --config <that config> --ckpt_path <best checkpoint>``: tiled validation
   (128x128 tiles, stride 64) on the held-out split; its EPE is the trained EPE.
4. ``geovit predict`` on the held-out synthetic pairs, and on the real Sintel frames of
   ``alley_1`` when ``../shared/realdata`` (or ``$GEOVIT_REALDATA``) exists: raw ``.flo`` and
   a colour PNG per pair.
5. ``<out>/summary.json`` with ``zero_flow_epe``, ``trained_epe``, ``checkpoint`` and
   ``config`` (plus the command that reproduces ``trained_epe``); exit code 1 when the
   trained EPE is not under half of the baseline.

    python scripts/demo.py [--out outputs/demo] [--config configs/demo/flow_synthetic.yaml]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch
import yaml

from datamodules import SyntheticFlowDataModule
from geovit.io import read_flow
from geovit.metrics import FlowMetrics
from geovit.precision import NATIVE_BF16_CPU_FLAGS, detect_hardware

ROOT = Path(__file__).resolve().parents[1]
#: the logged validation EPE of the demo's single validation set
EPE_KEY = "val/synthetic/epe"


def geovit(*args: str) -> None:
    """Run ``python -m geovit ARGS`` from the repository root; raise if it fails."""
    command = [sys.executable, "-m", "geovit", *args]
    print("$ geovit " + " ".join(args), flush=True)
    result = subprocess.run(command, cwd=ROOT)
    if result.returncode != 0:
        raise SystemExit(f"demo: 'geovit {args[0]}' failed with exit code {result.returncode}")


def versions(log_root: Path, pattern: str = "version_*") -> set[Path]:
    """The ``version_*`` log folders of a run (``eval/validate_*``: its evaluations)."""
    return set(log_root.glob(pattern)) if log_root.is_dir() else set()


def new_version(log_root: Path, before: set[Path], what: str, pattern: str = "version_*") -> Path:
    """The single log folder that appeared since ``before``."""
    created = sorted(versions(log_root, pattern) - before)
    if len(created) != 1:
        raise SystemExit(f"demo: expected one new run folder of {what} in {log_root}, "
                         f"found {[str(p) for p in created]}")  # fmt: skip
    return created[0]


def last_logged(metrics_csv: Path, key: str) -> float:
    """The last value of ``key`` in a CSVLogger ``metrics.csv``."""
    with metrics_csv.open(newline="") as handle:
        values = [row[key] for row in csv.DictReader(handle) if row.get(key)]
    if not values:
        raise SystemExit(f"demo: {metrics_csv} has no value for {key}")
    return float(values[-1])


def best_checkpoint(run: Path) -> Path:
    """The monitored best checkpoint of a run (``save_top_k: 1``), else ``last.ckpt``."""
    ranked = sorted(p for p in (run / "checkpoints").glob("*.ckpt") if p.name != "last.ckpt")
    if len(ranked) == 1:
        return ranked[0]
    last = run / "checkpoints" / "last.ckpt"
    if not last.is_file():
        raise SystemExit(f"demo: no checkpoint in {run / 'checkpoints'}")
    return last


def run_precision(config: Path, hparams: Path) -> tuple[str, str | None]:
    """The precision a run trained in (its saved, resolved ``config.yaml``) and, when the
    config said ``auto``, why (``precision_auto`` in its logger's ``hparams.yaml``)."""
    precision = yaml.safe_load(config.read_text())["trainer"]["precision"]
    if not hparams.is_file():
        return str(precision), None
    return str(precision), yaml.safe_load(hparams.read_text()).get("precision_auto")


def cpu_description() -> str:
    """``"AMD EPYC, no native bf16"`` / ``"<name>, native bf16 (amx_bf16, ...)"``."""
    hardware = detect_hardware()
    name = hardware.cpu_capabilities.get("cpu_name") or "unknown CPU"
    native = [flag for flag in NATIVE_BF16_CPU_FLAGS if hardware.cpu_capabilities.get(flag)]
    return f"{name}, " + (f"native bf16 ({', '.join(native)})" if native else "no native bf16")


def zero_flow_epe(config: Path) -> tuple[float, int]:
    """EPE of predicting zero flow on the config's validation set, and the sample count."""
    options = yaml.safe_load(config.read_text())["data"]["init_args"]
    options = {**options, "size": tuple(options["size"]), "num_workers": 0}
    data = SyntheticFlowDataModule(**options)
    data.setup("validate")
    metric = FlowMetrics()
    for loader in data.val_dataloader():
        for batch in loader:
            metric.update(torch.zeros_like(batch["flow"]), batch["flow"], batch["valid"])
    result = metric.compute()
    return float(result["epe"]), int(result["samples"])


def predict(config: Path, checkpoint: Path, out: Path, *data_args: str) -> None:
    """``geovit predict`` with a PredictionWriter into ``out`` (.flo + colour PNG per pair)."""
    geovit("predict", "--config", str(config), "--ckpt_path", str(checkpoint),
           *data_args, "--trainer.logger", "false", "--trainer.enable_progress_bar", "false",
           "--trainer.callbacks+=geovit.writers.PredictionWriter",
           f"--trainer.callbacks.output_dir={out}", "--return_predictions", "false")  # fmt: skip


def sintel_frames(out: Path) -> tuple[Path, Path] | None:
    """Copy two real Sintel frames into a folder for ``FlowFramesDataModule``; its GT flow."""
    realdata = Path(os.environ.get("GEOVIT_REALDATA", ROOT.parent / "shared" / "realdata"))
    scene = realdata / "Sintel" / "training" / "final" / "alley_1"
    flow = realdata / "Sintel" / "training" / "flow" / "alley_1" / "frame_0001.flo"
    frames = [scene / "frame_0001.png", scene / "frame_0002.png"]
    if not all(p.is_file() for p in [*frames, flow]):
        return None
    folder = out / "sintel_frames"
    folder.mkdir(parents=True, exist_ok=True)
    for frame in frames:
        shutil.copyfile(frame, folder / frame.name)
    return folder, flow


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/demo"))
    parser.add_argument("--config", type=Path, default=Path("configs/demo/flow_synthetic.yaml"))
    args = parser.parse_args()
    out, config = args.out, args.config
    settings = yaml.safe_load((ROOT / config).read_text())
    logger = settings["trainer"]["logger"][0]["init_args"]
    log_root = ROOT / logger["save_dir"] / logger["name"]
    start = time.perf_counter()

    if any((log_root / "checkpoints").glob("*.ckpt")):  # one run per folder: start afresh
        print(f"demo: removing the previous demo run {log_root}", flush=True)
        shutil.rmtree(log_root)
    before = versions(log_root)
    geovit("fit", "--config", str(config), "--trainer.enable_progress_bar", "false")
    run = new_version(log_root, before, "geovit fit")
    checkpoint = best_checkpoint(log_root)
    fit_epe = last_logged(run / "metrics.csv", EPE_KEY)
    precision, precision_reason = run_precision(log_root / "config.yaml", run / "hparams.yaml")
    fit_seconds = time.perf_counter() - start

    zero_epe, samples = zero_flow_epe(ROOT / config)

    before = versions(log_root, "eval/validate_*")
    geovit("validate", "--config", str(config), "--ckpt_path", str(checkpoint),
           "--trainer.enable_progress_bar", "false")  # fmt: skip
    validation = new_version(log_root, before, "geovit validate", "eval/validate_*")
    trained_epe = last_logged(validation / "metrics.csv", EPE_KEY)

    predictions = ROOT / out / "predictions"
    predict(config, checkpoint, predictions / "synthetic")
    sintel = sintel_frames(ROOT / out)
    sintel_epe = None
    if sintel is not None:
        folder, gt_path = sintel
        predict(config, checkpoint, predictions / "sintel",
                "--data", "datamodules.frames.FlowFramesDataModule",
                f"--data.init_args.source={folder}")  # fmt: skip
        estimate = sorted((predictions / "sintel").rglob("*.flo"))
        if estimate:
            gt, got = torch.from_numpy(read_flow(gt_path)), torch.from_numpy(read_flow(estimate[0]))
            sintel_epe = {"trained": float((got - gt).norm(dim=-1).mean()),
                          "zero_flow": float(gt.norm(dim=-1).mean())}  # fmt: skip

    summary = {
        "zero_flow_epe": zero_epe,
        "trained_epe": trained_epe,
        "checkpoint": str(checkpoint.relative_to(ROOT)),
        "config": str(config),
        "validate_command": f"geovit validate --config {config} "
        f"--ckpt_path {checkpoint.relative_to(ROOT)}",
        "validation_samples": samples,
        "fit_final_val_epe": fit_epe,
        "run": str(log_root.relative_to(ROOT)),
        "predictions": str(predictions.relative_to(ROOT)),
        "sintel_alley_1_frame_0001_epe": sintel_epe,
        "precision": precision,
        "precision_auto": precision_reason,
        "cpu": cpu_description(),
        "fit_seconds": round(fit_seconds, 1),
        "seconds": round(time.perf_counter() - start, 1),
    }
    (ROOT / out).mkdir(parents=True, exist_ok=True)
    (ROOT / out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")

    ratio = trained_epe / zero_epe
    print(f"\nGeoViT demo ({summary['seconds']:.0f} s), held-out SyntheticFlow, "
          f"{samples} pairs, tiled validation:")  # fmt: skip
    print(f"  precision      {precision}" + (f"  [{precision_reason}]" if precision_reason else ""))
    print(f"  wall time      {summary['seconds']:.0f} s (fit {summary['fit_seconds']:.0f} s) "
          f"on {summary['cpu']}")  # fmt: skip
    print(f"  zero-flow EPE  {zero_epe:.3f} px")
    print(f"  trained EPE    {trained_epe:.3f} px  ({ratio:.2f} x the baseline)")
    if sintel_epe is not None:
        trained, zero = sintel_epe["trained"], sintel_epe["zero_flow"]
        print(f"  real Sintel alley_1 pair 1 (trained on synthetic only): EPE {trained:.2f} px, "
              f"zero flow {zero:.2f} px")  # fmt: skip
    print(f"  checkpoint     {summary['checkpoint']}")
    print(f"  logs           {run.relative_to(ROOT)}/metrics.csv "
          f"(curves: geovit compare {summary['run']})")  # fmt: skip
    print(f"  visualisations {run.relative_to(ROOT)}/visualisations, {summary['predictions']}")
    print(f"  summary        {out / 'summary.json'}")
    print(f"  reproduce      {summary['validate_command']}")
    if not ratio < 0.5:
        print("demo: the trained EPE is not under half of the zero-flow baseline", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
