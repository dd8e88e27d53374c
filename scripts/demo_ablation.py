"""``make demo-ablation``: the paper's decoder/iterations table in miniature, on SyntheticFlow.

Trains the demo's tiny random-init ViT four times for the same short budget (``--steps``,
default 300), once per head: the linear decoder (one step), the image-warping ConvGRU
refinement head with the paper's GRU inputs (this step's source features + motion features of
the previous estimate; 4 steps, the paper's GeoViT decoder), the same head with the earlier
RAFT-style inputs (``inputs: context_corr``: constant step-1 context, motion encoder also over
the features) and the cost-volume ConvGRU head (4 steps, the paper's "RAFT (ViT context)" row).
Then prints ``geovit compare`` of the runs next to the zero-flow baseline of the same
validation set. ``--only NAME[,NAME]`` trains a subset (a quick check: ``--steps 2``).

    python scripts/demo_ablation.py [--steps 300] [--out outputs/demo_ablation] [--only warping]
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import yaml
from demo import ROOT, geovit, zero_flow_epe

DEMO = Path("configs/demo/flow_synthetic.yaml")
#: run name -> head config composed on the demo config (None: the demo's own head)
HEADS: dict[str, Path | None] = {
    "linear": Path("configs/demo/heads/linear.yaml"),
    "warping": Path("configs/demo/heads/warping.yaml"),
    "warping_context_corr": Path("configs/demo/heads/warping_context_corr.yaml"),
    "cost_volume": None,
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--out", type=Path, default=Path("outputs/demo_ablation"))
    parser.add_argument("--only", default=None, help=f"comma-separated runs of {', '.join(HEADS)}")
    args = parser.parse_args()
    if args.steps < 2:
        parser.error(f"--steps must be >= 2, got {args.steps}")
    names = list(HEADS) if args.only is None else [n.strip() for n in args.only.split(",")]
    unknown = [name for name in names if name not in HEADS]
    if unknown or not names:
        parser.error(f"--only: unknown run(s) {unknown}; choose from {', '.join(HEADS)}")
    runs = ROOT / args.out / "runs"
    shutil.rmtree(runs, ignore_errors=True)  # compare reads every run under it
    half = max(args.steps // 2, 1)
    for name in names:
        head = HEADS[name]
        budget = {
            "trainer": {
                "max_steps": args.steps,
                "val_check_interval": half,
                "default_root_dir": str(args.out),
                "enable_progress_bar": False,
                "logger": [
                    {
                        "class_path": "lightning.pytorch.loggers.CSVLogger",
                        "init_args": {"save_dir": str(args.out / "runs"), "name": name},
                    }
                ],
            },  # fmt: skip
            "checkpoint": {"every_n_train_steps": half},
        }
        override = ROOT / args.out / f"{name}.yaml"
        override.parent.mkdir(parents=True, exist_ok=True)
        override.write_text(yaml.safe_dump(budget, sort_keys=False))
        configs = ["--config", str(DEMO)] + (["--config", str(head)] if head else [])
        geovit("fit", *configs, "--config", str(override.relative_to(ROOT)))
    zero_epe, samples = zero_flow_epe(ROOT / DEMO)
    table = args.out / "table.md"
    geovit("compare", str(runs.relative_to(ROOT)), "--metrics", "val/synthetic/epe",
           "val/synthetic/px1", "val/synthetic/px3", "--out", str(table),
           "--plot", str(args.out / "curves.png"))  # fmt: skip
    print(f"\nzero-flow baseline on the same {samples} held-out pairs: EPE {zero_epe:.3f} px")
    print(f"table: {table}, curves: {args.out / 'curves.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
