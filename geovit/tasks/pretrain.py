"""``PretrainTask``: masked-autoencoder pretraining of the video ViT (``geovit pretrain``).

The LightningModule around :class:`~geovit.pretrain.MaskedVideoAutoencoder`: MAE_st's
optimiser (AdamW, betas (0.9, 0.95), weight decay 0.05 except on biases and 1-D weights, as
mae_st's ``add_weight_decay``), its per-step schedule (linear warm-up from 0, then cosine to
``min_lr``, mae_st's ``lr_sched``), ``train/loss`` and ``val/loss``, reconstruction pictures,
and the encoder file in MAE_st's released layout (MAE's for ``frames=1, tubelet=1``).

Batches: ``batch["frames"]`` float32 ``(B, T, 3, H, W)`` RGB in [0, 1] (other keys are
ignored; ``skipped_total`` is logged as for the other tasks).

Exact resume: the mask of a training step is drawn from a generator seeded by
``(mask_seed, global rank, global_step, batch_idx)``, so a run resumed from ``last.ckpt``
masks every later step exactly as the uninterrupted run (weights, optimiser and schedule
are in the checkpoint). Validation masks depend on ``(mask_seed, batch_idx, rank)`` only,
so every validation scores the same masks.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_info
from torch import Tensor

from geovit.backbones.formats.common import IMAGENET_MEAN, IMAGENET_STD, MAE_ST_MEAN, MAE_ST_STD
from geovit.backbones.vit import VideoViT
from geovit.pretrain.export import ExportFormat, save_encoder
from geovit.pretrain.mae import MAEOutput, MaskedVideoAutoencoder, PosInit
from geovit.pretrain.pictures import reconstruction_grid
from geovit.tasks.pictures import log_picture

__all__ = ["ENCODER_FILES", "PretrainTask"]

#: the file written in ``RUN/pretrained/`` per export format
ENCODER_FILES: dict[str, str] = {"mae_st": "encoder.pyth", "mae": "encoder.pth"}
#: the pixel statistics the loader gives each format's files (the encoder must train with them)
FORMAT_STATS: dict[str, tuple[tuple[float, ...], tuple[float, ...], str]] = {
    "mae_st": (MAE_ST_MEAN, MAE_ST_STD, "MAE_st's 0.45 / 0.225"),
    "mae": (IMAGENET_MEAN, IMAGENET_STD, "ImageNet's"),
}


class PretrainTask(L.LightningModule):
    """MAE_st (video) or image-MAE pretraining of a :class:`VideoViT`.

    Args:
        encoder: the ViT to pretrain (``pos_embed: separable``; its ``pretrain_grid`` must be
            the clips' ``H/p x W/p``; ``pixel_mean``/``pixel_std`` must be the export
            format's: MAE_st's 0.45 / 0.225, image MAE's ImageNet values).
        frames, tubelet, mask_ratio, mask_ratios, decoder_embed_dim, decoder_depth,
            decoder_num_heads, norm_pix_loss, pred_frames, pos_init: see
            :class:`MaskedVideoAutoencoder`.
        lr: peak (absolute) learning rate; mae_st: ``blr * batch / 256``.
        min_lr: the cosine's floor (mae_st: 0).
        weight_decay: AdamW weight decay on the weight matrices and tables.
        betas: AdamW betas.
        warmup: fraction of the steps of linear warm-up from 0 (mae_st: warmup_epochs/epochs).
        mask_seed: seed of the masks (see the module docstring).
        export: ``auto`` = ``mae`` for ``frames=1, tubelet=1``, else ``mae_st``.
        export_every_n_steps: also write the encoder file every this many steps (it is always
            written when training ends); None = only at the end.
        picture_every_n_steps: log a reconstruction picture of the first training sample every
            this many steps (and of the first validation sample at each validation);
            0 = never.
    """

    def __init__(
        self,
        *,
        encoder: VideoViT,
        frames: int = 16,
        tubelet: int = 2,
        mask_ratio: float = 0.9,
        mask_ratios: list[float] | None = None,
        decoder_embed_dim: int = 512,
        decoder_depth: int = 4,
        decoder_num_heads: int = 16,
        norm_pix_loss: bool = True,
        pred_frames: int | None = None,
        pos_init: PosInit = "trunc_normal",
        lr: float = 1.6e-3,
        min_lr: float = 0.0,
        weight_decay: float = 0.05,
        betas: tuple[float, float] = (0.9, 0.95),
        warmup: float = 0.05,
        mask_seed: int = 0,
        export: Literal["auto", "mae_st", "mae"] = "auto",
        export_every_n_steps: int | None = None,
        picture_every_n_steps: int = 500,
    ) -> None:
        super().__init__()
        name = type(self).__name__
        if not lr > 0 or not 0 <= min_lr <= lr:
            raise ValueError(f"{name}: need lr > 0 and 0 <= min_lr <= lr, got {lr}, {min_lr}")
        if not 0 <= warmup < 1:
            raise ValueError(f"{name}: warmup must be in [0, 1), got {warmup}")
        if export_every_n_steps is not None and export_every_n_steps < 1:
            raise ValueError(f"{name}: export_every_n_steps must be >= 1 or null")
        fmt: ExportFormat = (
            ("mae" if frames == 1 and tubelet == 1 else "mae_st") if export == "auto" else export
        )
        if fmt not in FORMAT_STATS:
            raise ValueError(f"{name}: export must be auto, mae_st or mae, got {export!r}")
        slots = frames // tubelet if tubelet > 0 and frames % tubelet == 0 else None
        if fmt == "mae_st" and slots is not None and (slots < 2 or slots % 2):
            # refuse an unexportable clip length now, not after training
            raise ValueError(
                f"{name}: export 'mae_st' needs an even number of temporal slots "
                f"(frames / tubelet), got {frames} / {tubelet} = {slots}"
            )
        if fmt == "mae" and (frames != 1 or tubelet != 1):
            raise ValueError(f"{name}: export 'mae' is image MAE: set frames: 1, tubelet: 1")
        mean, std, what = FORMAT_STATS[fmt]
        have_mean = tuple(round(v, 6) for v in encoder.pixel_mean.flatten().tolist())
        have_std = tuple(round(v, 6) for v in encoder.pixel_std.flatten().tolist())
        if have_mean != mean or have_std != std:
            raise ValueError(
                f"{name}: the encoder normalises with pixel_mean={list(have_mean)}, "
                f"pixel_std={list(have_std)}, but a {fmt!r} file is loaded for fine-tuning with "
                f"{what} statistics ({list(mean)} / {list(std)}): set the encoder's "
                "pixel_mean/pixel_std to those"
            )
        self.save_hyperparameters(ignore=["encoder"])
        self.mae = MaskedVideoAutoencoder(
            encoder=encoder, frames=frames, tubelet=tubelet, mask_ratio=mask_ratio,
            mask_ratios=mask_ratios, decoder_embed_dim=decoder_embed_dim,
            decoder_depth=decoder_depth, decoder_num_heads=decoder_num_heads,
            norm_pix_loss=norm_pix_loss, pred_frames=pred_frames, pos_init=pos_init,
        )  # fmt: skip
        self.export_format: ExportFormat = fmt
        self.lr, self.min_lr, self.weight_decay = lr, min_lr, weight_decay
        self.betas, self.warmup, self.mask_seed = tuple(betas), warmup, mask_seed
        self.export_every_n_steps = export_every_n_steps
        self.picture_every_n_steps = picture_every_n_steps

    @property
    def encoder(self) -> VideoViT:
        return self.mae.encoder

    # ----------------------------------------------------------------- masks

    def _generator(self, *parts: int) -> torch.Generator:
        seed = np.random.SeedSequence([self.mask_seed, self.global_rank, *parts])
        return torch.Generator().manual_seed(int(seed.generate_state(1, np.uint64)[0] >> 1))

    def _frames(self, batch: dict[str, Any]) -> Tensor:
        frames = batch.get("frames") if isinstance(batch, dict) else None
        if not isinstance(frames, Tensor):
            keys = sorted(batch) if isinstance(batch, dict) else type(batch).__name__
            raise ValueError(
                f"PretrainTask expects batches with 'frames' (B, T, 3, H, W) RGB in [0, 1], "
                f"got {keys}"
            )
        return frames

    # --------------------------------------------------------------- training

    def forward(self, frames: Tensor, *, generator: torch.Generator | None = None) -> MAEOutput:
        return self.mae(frames, generator=generator)

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor:
        frames = self._frames(batch)
        if "skipped_total" in batch:
            self.log("train/skipped_samples", float(batch["skipped_total"]),
                     batch_size=len(frames))  # fmt: skip
        out = self(frames, generator=self._generator(0, self.global_step, batch_idx))
        self.log("train/loss", out.loss, prog_bar=True, batch_size=len(frames))
        every = self.picture_every_n_steps
        if (
            every
            and self.global_step % every == 0
            and batch_idx % max(self.trainer.accumulate_grad_batches, 1) == 0
        ):
            self._picture("train", frames, out)
        return out.loss

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        frames = self._frames(batch)
        out = self(frames, generator=self._generator(1, batch_idx))
        self.log("val/loss", out.loss, batch_size=len(frames), sync_dist=True)
        if batch_idx == 0 and self.picture_every_n_steps and not self.trainer.sanity_checking:
            self._picture("val", frames, out)

    def _picture(self, stage: str, frames: Tensor, out: MAEOutput) -> None:
        if self.trainer.global_rank != 0:
            return
        masked, recon = self.mae.reconstruction(frames[:1], out_first(out))
        original = self.mae.predicted_frames(frames[:1])[0]
        picture = reconstruction_grid(original, masked[0], recon[0])
        log_picture(self.trainer, key=f"{stage}/reconstruction", picture=picture,
                    filename=f"{stage}_reconstruction_step{self.global_step:07d}.png",
                    step=self.global_step)  # fmt: skip

    # -------------------------------------------------------------- optimiser

    def configure_optimizers(self) -> dict[str, Any]:
        decay, no_decay = [], []
        for name, param in self.named_parameters():
            if not param.requires_grad:
                continue  # the encoder's fine-tuning-only patch_embed / pos_embed_temporal
            (no_decay if param.ndim == 1 or name.endswith(".bias") else decay).append(param)
        optimizer = torch.optim.AdamW(
            [{"params": no_decay, "weight_decay": 0.0},
             {"params": decay, "weight_decay": self.weight_decay}],
            lr=self.lr, betas=self.betas,
        )  # fmt: skip
        total = self.trainer.estimated_stepping_batches
        if not math.isfinite(total):
            raise ValueError(
                "PretrainTask: the cosine schedule needs trainer.max_steps or max_epochs"
            )
        schedule = warmup_cosine(int(total), self.warmup, self.min_lr / self.lr)
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, schedule)
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": scheduler, "interval": "step"},
        }

    # ----------------------------------------------------------------- export

    def encoder_path(self) -> Path:
        """``RUN/pretrained/encoder.pyth`` (``encoder.pth`` for image MAE): RUN is the folder
        above the checkpoint folder (``RUN/checkpoints``), else ``trainer.default_root_dir``."""
        callback = self.trainer.checkpoint_callback
        dirpath = getattr(callback, "dirpath", None)
        run = Path(dirpath).parent if dirpath else Path(self.trainer.default_root_dir)
        return run / "pretrained" / ENCODER_FILES[self.export_format]

    def export_encoder(self) -> Path | None:
        """Sync the encoder's fine-tuning parts and write the file (rank 0); returns its path."""
        self.mae.sync_encoder()
        if not self.trainer.is_global_zero:
            return None
        path = save_encoder(self.mae, self.encoder_path(), self.export_format)
        rank_zero_info(f"PretrainTask: wrote the {self.export_format} encoder file {path}")
        return path

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        every = self.export_every_n_steps
        if every and self.global_step % every == 0 and self.global_step > 0:
            self.export_encoder()

    def on_train_end(self) -> None:
        self.export_encoder()


def out_first(out: MAEOutput) -> MAEOutput:
    """The first sample of a pass (for its picture)."""
    first = None if out.mean is None else out.mean[:1]
    var = None if out.var is None else out.var[:1]
    mask = type(out.mask)(ids_keep=out.mask.ids_keep[:1], mask=out.mask.mask[:1])
    return MAEOutput(loss=out.loss, pred=out.pred[:1], target=out.target[:1], mean=first,
                     var=var, mask=mask)  # fmt: skip


def warmup_cosine(total: int, warmup: float, floor: float):  # noqa: ANN201 - a LambdaLR lambda
    """mae_st's per-step factor of the peak rate: ``step / W`` for ``step < W``, then
    ``floor + (1 - floor) * (1 + cos(pi * (step - W) / (total - W))) / 2`` (``W = warmup *
    total`` steps; ``floor = min_lr / lr``)."""
    warm = warmup * total

    def factor(step: int) -> float:
        if step < warm:
            return step / warm
        progress = (step - warm) / max(total - warm, 1)
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))

    return factor
