"""The training-side measurements of ``benchmarks/run.py``: machine peak, encoder
forward/backward, refinement overhead, training steps, loss parity, checkpointing, per-op
profiles and the optimizer step. Each takes the run's :class:`~bench_config.Config` and
returns JSON-able numbers."""

from __future__ import annotations

import statistics
from typing import Any

import torch
from bench_common import (
    GIB,
    Batch,
    EncoderSize,
    Unavailable,
    autocast,
    build_encoder,
    build_model,
    median,
    mem_available_bytes,
    peak_rss_bytes,
    saved_tensor_bytes,
    synthetic_batch,
    time_calls,
    train_step,
)
from bench_config import Config, bf16_only, fast
from flop_count import vit_encoder_flops
from profiling import optimizer_step_times, profile_ops

from datamodules.synthetic import SyntheticFlow
from geovit.ops import convex_upsample, warp
from geovit.optim import build_adamw


def measure_peak(cfg: Config, dtype: torch.dtype) -> dict[str, Any]:
    if dtype == torch.bfloat16:
        bf16_only(cfg)
    n = cfg.matmul_n
    generator = torch.Generator().manual_seed(0)
    a = torch.randn(n, n, generator=generator).to(dtype)
    b = torch.randn(n, n, generator=generator).to(dtype)
    times = time_calls(lambda: torch.mm(a, b), repeats=cfg.matmul_repeats, warmup=1)
    best = min(times)
    return {"n": n, "times_s": times, "seconds": best, "flops_per_s": 2 * n**3 / best}


def measure_encoder(cfg: Config, bf16: bool, compiled: bool = False) -> dict[str, Any]:
    """Encoder forward and forward+backward; ``compiled``: ``VideoViT(compile=True)``, whose
    first calls (the warm-up) compile, timed apart as ``first_*_s``."""
    if bf16:
        bf16_only(cfg)
    torch.manual_seed(0)
    encoder = build_encoder(cfg.encoder, compile=compiled)
    batch = synthetic_batch(*cfg.pair)
    size = cfg.encoder
    flops = vit_encoder_flops(
        *cfg.pair, embed_dim=encoder.embed_dim, depth=encoder.depth, patch_size=encoder.patch_size
    )

    def forward() -> None:
        with torch.no_grad(), autocast("cpu", bf16):
            encoder(batch.image1, batch.image2)

    def forward_backward() -> None:
        with autocast("cpu", bf16):
            features = encoder(batch.image1, batch.image2)  # (1, C, H/16, W/16)
        features.float().square().mean().backward()
        encoder.zero_grad(set_to_none=True)

    precision = "bf16" if bf16 else "fp32"
    what = "warm-up (compiles)" if compiled else "warm-up"
    print(f"  {size.label} {precision} at {cfg.pair[0]}x{cfg.pair[1]}: {what}", flush=True)
    warm_forward = time_calls(forward, repeats=1, warmup=0)[0]
    warm_backward = time_calls(forward_backward, repeats=1, warmup=0)[0]
    forward_times = time_calls(forward, repeats=cfg.forward_repeats, warmup=0)
    backward_times = time_calls(forward_backward, repeats=cfg.backward_repeats[precision], warmup=0)
    forward_s, backward_s = median(forward_times), median(backward_times)
    extra = {"first_forward_s": warm_forward, "first_forward_backward_s": warm_backward}
    return {
        **(extra if compiled else {}),
        "forward_s": forward_s,
        "forward_backward_s": backward_s,
        "forward_times_s": forward_times,
        "forward_backward_times_s": backward_times,
        "forward_flops": flops["forward"],
        "forward_backward_flops": flops["forward_backward"],
        "forward_flops_per_s": flops["forward"] / forward_s,
        "forward_backward_flops_per_s": flops["forward_backward"] / backward_s,
    }


def measure_refinement(cfg: Config) -> dict[str, Any]:
    """One refinement iteration split into its parts, inference in bf16 autocast where the
    CPU computes bf16 natively, else fp32."""
    torch.manual_seed(0)
    model = build_model(cfg.encoder, iters=cfg.iters).eval()
    batch = synthetic_batch(*cfg.pair)
    head, geometry, factor = model.head, model.geometry, model.head.factor
    image1, image2, flow = batch.image1, batch.image2, batch.flow  # ground truth as g_{t-1}
    small = 10 if not cfg.quick else 3
    with torch.inference_mode(), autocast("cpu", fast(cfg)):
        warped, _ = warp(image2, flow)
        features = model.encoder(image1, warped)  # (1, C, h, w)
        state = head.init_state(features, image1, image2)
        low = geometry.downsample(flow, factor)  # (1, 2, h, w)
        delta, _ = head(features, low, state)  # (1, 2, H, W)
        low_delta, mask = head.flow_head(state.hidden), head.mask_head(state.hidden)

        def geometry_ops() -> None:
            geometry.to_flow(flow, None)
            geometry.downsample(flow, factor)
            geometry.update(flow, delta.float())

        parts = {
            "encoder_s": time_calls(
                lambda: model.encoder(image1, warped), repeats=cfg.forward_repeats
            ),
            "warp_s": time_calls(lambda: warp(image2, flow), repeats=small, warmup=2),
            "decoder_s": time_calls(lambda: head(features, low, state), repeats=small, warmup=2),
            "upsample_s": time_calls(
                lambda: convex_upsample(low_delta, mask, factor, scale_values=True),
                repeats=small,
                warmup=2,
            ),
            "geometry_s": time_calls(geometry_ops, repeats=small, warmup=2),
        }
    result: dict[str, Any] = {name: median(times) for name, times in parts.items()}
    refinement = result["warp_s"] + result["decoder_s"] + result["geometry_s"]
    result["iteration_s"] = result["encoder_s"] + refinement
    result["overhead_fraction"] = refinement / result["iteration_s"]
    result["precision"] = "bf16" if fast(cfg) else "fp32"
    return result


def _adamw(model: torch.nn.Module, lr: float = 1e-5) -> torch.optim.AdamW:
    """AdamW as a task builds it in fp32 and bf16-mixed (``optimizer_impl: auto``): fused."""
    return build_adamw(model.parameters(), lr=lr, weight_decay=1e-4)[0]


def _profile_setup(cfg: Config) -> tuple[EncoderSize, tuple[int, int], int, bool]:
    """Model size, pair, steps T and bf16 of the profiles: the benchmark's in bf16 where bf16
    is native, else a smaller model in fp32 (the ViT-L size would take minutes in fp32)."""
    if cfg.native_bf16:
        return cfg.encoder, cfg.pair, cfg.iters, True
    return cfg.profile_encoder, cfg.profile_pair, cfg.profile_iters, False


def measure_profile(cfg: Config, what: str) -> dict[str, Any]:
    """Per-op profile of the encoder forward+backward or of one whole training step (encoder
    blocks checkpointed, sequence loss, clipping, AdamW as the task builds it)."""
    size, pair, iters, bf16 = _profile_setup(cfg)
    torch.manual_seed(0)
    batch = synthetic_batch(*pair)
    if what == "encoder":
        encoder = build_encoder(size)

        def run() -> None:
            with autocast("cpu", bf16):
                features = encoder(batch.image1, batch.image2)  # (1, C, H/16, W/16)
            features.float().square().mean().backward()
            encoder.zero_grad(set_to_none=True)
    else:
        model = build_model(size, iters=iters, grad_checkpointing=True).train()
        optimizer = _adamw(model)

        def run() -> None:
            train_step(model, optimizer, batch, bf16=bf16)

    result = profile_ops(run, steps=cfg.profile_steps)
    result.update(model=size.label, pair=list(pair), iters=iters if what == "step" else None,
                  precision="bf16" if bf16 else "fp32")  # fmt: skip
    return result


def measure_optimizer(cfg: Config) -> dict[str, Any]:
    """AdamW.step() fused vs foreach vs for_loop on the benchmark model's parameters, fp32."""
    with torch.device("meta"):  # shapes only: no time spent initialising ViT-L's weights
        shapes = [tuple(p.shape) for p in build_model(cfg.encoder, iters=1).parameters()]
    result = optimizer_step_times(shapes, repeats=cfg.optimizer_repeats)
    result["model"] = cfg.encoder.label
    return result



def measure_train(cfg: Config, bf16: bool) -> dict[str, Any]:
    """Full training step at the shared pair, encoder blocks checkpointed: without it fp32 at
    T=6 would keep ~19 GiB of activations (see BENCHMARKS.md section 4)."""
    if bf16:
        bf16_only(cfg)
    torch.manual_seed(0)
    model = build_model(cfg.encoder, iters=cfg.iters, grad_checkpointing=True).train()
    optimizer = _adamw(model)
    batch = synthetic_batch(*cfg.pair)
    print("  warm-up step at T=1", flush=True)
    train_step(model, optimizer, batch, bf16=bf16, iters=1)
    times = time_calls(
        lambda: train_step(model, optimizer, batch, bf16=bf16), repeats=cfg.train_repeats, warmup=0
    )
    return {
        "step_s": median(times),
        "times_s": times,
        "iters": cfg.iters,
        "parameters": sum(p.numel() for p in model.parameters()),
    }


def measure_train_loss(cfg: Config) -> dict[str, Any]:
    """Loss after a few AdamW steps, fp32 vs bf16 from one init on the same batches, plus
    fp32 from a second init: the run-to-run spread that counts as noise."""
    bf16_only(cfg)
    h, w = cfg.loss_pair
    data = SyntheticFlow(length=cfg.loss_steps * cfg.loss_batch, size=(h, w), seed=3)
    batches = []
    for step in range(cfg.loss_steps):
        samples = [data[step * cfg.loss_batch + i] for i in range(cfg.loss_batch)]
        keys = ("image1", "image2", "flow", "valid")
        stacked = [torch.stack([s[k] for s in samples]) for k in keys]
        batches.append(Batch(*stacked))

    def run(bf16: bool, seed: int) -> list[float]:
        torch.manual_seed(seed)
        model = build_model(cfg.loss_encoder, iters=cfg.iters).train()
        optimizer = torch.optim.AdamW(model.parameters(), lr=2e-4)
        return [float(train_step(model, optimizer, b, bf16=bf16)) for b in batches]

    runs = {"fp32": run(False, 0), "bf16": run(True, 0), "fp32_seed1": run(False, 1)}
    last = min(3, cfg.loss_steps)
    result: dict[str, Any] = {f"{name}_losses": losses for name, losses in runs.items()}
    for name, losses in runs.items():
        result[f"{name}_final"] = statistics.fmean(losses[-last:])
    result["bf16_diff"] = abs(result["bf16_final"] - result["fp32_final"])
    result["seed_noise"] = abs(result["fp32_seed1_final"] - result["fp32_final"])
    result["steps"], result["final_over_last"] = cfg.loss_steps, last
    return result


def measure_ckpt(cfg: Config, on: bool) -> dict[str, Any]:
    """Training step at ``ckpt_pair`` with or without activation checkpointing, in bf16
    autocast where the CPU computes bf16 natively, else fp32."""
    torch.manual_seed(0)
    model = build_model(cfg.encoder, iters=cfg.iters, grad_checkpointing=on).train()
    optimizer = _adamw(model)
    batch = synthetic_batch(*cfg.ckpt_pair)
    result: dict[str, Any] = {"iters": cfg.iters, "checkpointing": on}
    if not on:
        # Without checkpointing every step keeps its encoder activations: predict the peak
        # from one encoder forward's saved tensors and refuse to start a run that would not fit.
        def one_forward() -> None:
            with autocast("cpu", fast(cfg)):
                model.encoder(batch.image1, batch.image2)

        activations, casts = saved_tensor_bytes(one_forward)
        params = sum(p.numel() for p in model.parameters())
        # T steps of activations, one set of bf16 weight casts, fp32 grads and AdamW's 2 moments
        extra = cfg.iters * activations + casts + 12 * params
        available = mem_available_bytes()
        result["predicted_peak_gib"] = (peak_rss_bytes() + extra) / GIB
        if available is not None and extra > cfg.memory_margin * available:
            raise Unavailable(
                f"skipped: it needs about {extra / GIB:.1f} GiB more, over "
                f"{cfg.memory_margin:.0%} of the {available / GIB:.1f} GiB available"
            )
    print("  warm-up step at T=1", flush=True)
    train_step(model, optimizer, batch, bf16=fast(cfg), iters=1)
    times = time_calls(
        lambda: train_step(model, optimizer, batch, bf16=fast(cfg)),
        repeats=cfg.train_repeats,
        warmup=0,
    )
    result.update({"step_s": median(times), "times_s": times})
    result["precision"] = "bf16" if fast(cfg) else "fp32"
    return result
