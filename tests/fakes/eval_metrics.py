"""A callback that records what each rank logged at the end of validation and test.

``geovit validate|test|fit --trainer.callbacks+=fakes.eval_metrics.EvalMetricsDump
--trainer.callbacks.out_dir=DIR`` writes ``DIR/<stage>_rank<R>.json``: the
``trainer.callback_metrics`` whose names start with ``<stage>/`` (the values
Lightning also returns from ``trainer.validate``/``trainer.test``), the world
size, the global step and how many samples this rank evaluated. The sanity
check of ``fit`` is not recorded.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import lightning as L


class EvalMetricsDump(L.Callback):
    """Write each rank's ``val/...`` or ``test/...`` metrics to ``out_dir`` as JSON."""

    def __init__(self, out_dir: str) -> None:
        self.out_dir = Path(out_dir)
        self._local_samples = 0

    def _count(self, batch: dict[str, Any]) -> None:
        self._local_samples += len(batch["image1"])

    def on_validation_epoch_start(self, trainer: L.Trainer, *args: Any) -> None:
        self._local_samples = 0

    def on_test_epoch_start(self, trainer: L.Trainer, *args: Any) -> None:
        self._local_samples = 0

    def on_validation_batch_end(self, trainer: L.Trainer, module: Any, outputs: Any,
                                batch: dict[str, Any], *args: Any) -> None:  # fmt: skip
        self._count(batch)

    def on_test_batch_end(self, trainer: L.Trainer, module: Any, outputs: Any,
                          batch: dict[str, Any], *args: Any) -> None:  # fmt: skip
        self._count(batch)

    def _write(self, trainer: L.Trainer, stage: str) -> None:
        metrics = {
            name: float(value)
            for name, value in trainer.callback_metrics.items()
            if name.startswith(f"{stage}/")
        }
        record = {
            "world_size": trainer.world_size,
            "global_step": trainer.global_step,
            "local_samples": self._local_samples,
            "metrics": metrics,
        }
        self.out_dir.mkdir(parents=True, exist_ok=True)
        path = self.out_dir / f"{stage}_rank{trainer.global_rank}.json"
        path.write_text(json.dumps(record, indent=1, sort_keys=True))

    def on_validation_end(self, trainer: L.Trainer, *args: Any) -> None:
        if not trainer.sanity_checking:
            self._write(trainer, "val")

    def on_test_end(self, trainer: L.Trainer, *args: Any) -> None:
        self._write(trainer, "test")
