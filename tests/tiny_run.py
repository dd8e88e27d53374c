"""A tiny trained run for the API, ``geovit infer`` and ``geovit export`` tests.

``geovit fit`` of ``configs/demo/flow_synthetic_warping.yaml`` shrunk to a one-block ViT of
width 32, 2 steps in fp32, with 256x512 tiles (stride 224) at evaluation, so the Sintel pair
(436x1024) is predicted over 8 tiles. Trained once per pytest session (in its base temp
folder) and shared by the test modules that need it.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "configs" / "demo" / "flow_synthetic_warping.yaml"
REALDATA = Path(os.environ.get("GEOVIT_REALDATA", REPO.parent / "shared" / "realdata"))
SINTEL = REALDATA / "Sintel" / "training" / "final" / "alley_1"
SINTEL_PAIR = (SINTEL / "frame_0001.png", SINTEL / "frame_0002.png")

OVERRIDE = """\
trainer:
  precision: 32-true
  max_steps: 2
  limit_val_batches: 0
  enable_progress_bar: false
  enable_model_summary: false
  default_root_dir: {root}
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {{save_dir: {root}, name: tiny}}
checkpoint: {{monitor: null, every_n_train_steps: 1}}
model:
  init_args:
    tile_size: [256, 512]
    tile_stride: 224
    model:
      init_args:
        encoder:
          init_args: {{embed_dim: 32, depth: 1, num_heads: 2}}
        head:
          init_args: {{in_channels: 32}}
data:
  init_args: {{train_length: 4, batch_size: 2, num_workers: 0}}
"""


@contextmanager
def one_thread():
    """One intra-op thread: tiny tensors gain nothing from more on a shared 2-core machine,
    and the same thread count everywhere keeps the bit-for-bit comparisons fair."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def tiny_run(base: Path) -> Path:
    """The run folder (``config.yaml`` + ``checkpoints/last.ckpt``) under ``base``, trained
    on the first call and reused afterwards."""
    from geovit.cli import main

    root = base / "tiny_run"
    found = sorted(root.rglob("last.ckpt"))
    if not found:
        root.mkdir(parents=True, exist_ok=True)
        override = root / "override.yaml"
        override.write_text(OVERRIDE.format(root=root))
        with one_thread():
            assert main(["fit", "--config", str(DEMO), "--config", str(override)]) == 0
        found = sorted(root.rglob("last.ckpt"))
    assert len(found) == 1, found
    run = found[0].parent.parent
    assert (run / "config.yaml").is_file(), f"no config.yaml in the run folder {run}"
    return run


#: task name -> (task class, geometry class, estimate channels, scale_values)
PLAIN_TASKS = {
    "flow": ("FlowTask", "FlowGeometry", 2, True),
    "stereo": ("StereoTask", "StereoGeometry", 2, True),
    "depth": ("DepthTask", "DepthGeometry", 1, False),
}


def plain_run(folder: Path, task: str = "flow", *, seed: int = 0) -> Path:
    """A random-init run in ``folder`` without training, in a second: ``config.yaml`` (width 32,
    one block, 1 step) and ``checkpoints/model.ckpt``, a plain model state dict. Returns the
    checkpoint."""
    import yaml

    from geovit.factory import build_geovit

    task_class, geometry, channels, scale = PLAIN_TASKS[task]
    head = {"in_channels": 32, "out_channels": channels, "factor": 16, "scale_values": scale}
    config = {
        "model": {
            "class_path": f"geovit.tasks.{task_class}",
            "init_args": {
                "model": {
                    "class_path": "geovit.model.GeoViT",
                    "init_args": {
                        "iters": 1,
                        "encoder": {"class_path": "geovit.backbones.VideoViT",
                                    "init_args": {"embed_dim": 32, "depth": 1, "num_heads": 2}},
                        "head": {"class_path": "geovit.heads.RefinementHead", "init_args": head},
                        "geometry": {"class_path": f"geovit.geometry.{geometry}"},
                    },
                }
            },
        }
    }  # fmt: skip
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    torch.manual_seed(seed)
    model = build_geovit(task, embed_dim=32, depth=1, num_heads=2, iters=1)  # type: ignore[arg-type]
    ckpt = folder / "checkpoints" / "model.ckpt"
    ckpt.parent.mkdir(exist_ok=True)
    torch.save(model.state_dict(), ckpt)
    return ckpt
