"""Callbacks for step-level tests of ``geovit fit``: park a run to kill it, digest every step."""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import lightning as L


class PauseAt(L.Callback):
    """After optimizer step ``step``: write ``marker`` (the step number) and sleep for ``seconds``.

    It changes no state, only timing: the test waits for the marker and kills the process
    while it sleeps, so the kill lands at a known step instead of wherever the run got to.
    """

    def __init__(self, step: int, marker: str, seconds: float = 120.0) -> None:
        self.step, self.marker, self.seconds = step, Path(marker), seconds

    def on_train_batch_end(self, trainer: L.Trainer, *args: object) -> None:
        if trainer.global_step == self.step:
            self.marker.write_text(f"{trainer.global_step}\n")
            time.sleep(self.seconds)


class StepDigests(L.Callback):
    """After every training batch, append ``"<batch_idx> <global step> <SHA-256 of all weights>"``
    to ``out_dir/rank<R>.txt``."""

    def __init__(self, out_dir: str) -> None:
        self.out_dir = Path(out_dir)

    def on_train_batch_end(
        self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch, batch_idx: int
    ) -> None:
        digest = hashlib.sha256()
        for name, tensor in sorted(pl_module.state_dict().items()):
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
        self.out_dir.mkdir(parents=True, exist_ok=True)
        with (self.out_dir / f"rank{trainer.global_rank}.txt").open("a") as handle:
            handle.write(f"{batch_idx} {trainer.global_step} {digest.hexdigest()}\n")
