"""GeoViT on one CUDA GPU in bf16: matmul peak, encoder MFU, compiled encoder, step, memory.

    .venv/bin/python benchmarks/gpu.py --json gpu_results.json    # CUDA, full sizes
    .venv/bin/python benchmarks/gpu.py --device cpu --quick         # smoke check, any machine

The compiled encoder (``VideoViT(compile=True)``, issue 18) is timed at the first encoder batch
size against the eager one; its first calls, which compile, are timed apart. Then a per-op
profile (``benchmarks/profiling.py``: CPU + CUDA activities, top ops by self device time, FLOP/s)
of the bf16 encoder forward+backward and of one bf16 training step, and one AdamW step fused vs
foreach vs for_loop on the model's parameters.

Full sizes: ViT-L/16 (+ refinement head for the steps), a 368x496 pair, T=6, batch 1, and the
checkpointing comparison at 384x768; sized to finish well under 5 minutes on an H100 (model
builds included). Times are CUDA-event times after a synchronize; MFU is achieved matmul
FLOP/s (``benchmarks/flop_count.py``) over this card's own measured bf16 matmul peak. Peak
memory is ``torch.cuda.max_memory_allocated`` per measurement (reset before each); on CPU it
is the process's ``ru_maxrss`` so far, which only grows.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
from bench_common import (
    GIB,
    EncoderSize,
    autocast,
    build_encoder,
    build_model,
    describe_machine,
    median,
    peak_rss_bytes,
    synthetic_batch,
    time_calls,
    train_step,
)
from flop_count import vit_encoder_flops
from profiling import markdown_profile, optimizer_step_times, profile_ops

from geovit.optim import build_adamw


@dataclass(frozen=True)
class GpuConfig:
    encoder: EncoderSize
    pair: tuple[int, int]
    ckpt_pair: tuple[int, int]
    iters: int
    encoder_batches: tuple[int, ...]
    matmul_n: int
    repeats: int
    warmup: int
    profile_steps: int = 2


FULL = GpuConfig(
    encoder=EncoderSize(),
    pair=(368, 496),
    ckpt_pair=(384, 768),
    iters=6,
    encoder_batches=(1, 8),
    matmul_n=8192,
    repeats=10,
    warmup=3,
)
QUICK = replace(
    FULL,
    encoder=EncoderSize.tiny(),
    pair=(64, 96),
    ckpt_pair=(64, 128),
    iters=2,
    encoder_batches=(1, 2),
    matmul_n=256,
    repeats=2,
    warmup=1,
    profile_steps=1,
)


class PeakMemory:
    """Peak memory of the code inside the ``with``: CUDA allocator peak, or RSS on CPU."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.bytes = 0

    def __enter__(self) -> PeakMemory:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats(self.device)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            self.bytes = torch.cuda.max_memory_allocated(self.device)
        else:
            self.bytes = peak_rss_bytes()


def matmul_peak(cfg: GpuConfig, device: torch.device, dtype: torch.dtype) -> dict[str, float]:
    n = cfg.matmul_n
    a = torch.randn(n, n, device=device, dtype=dtype)
    b = torch.randn(n, n, device=device, dtype=dtype)
    times = time_calls(
        lambda: torch.mm(a, b), repeats=cfg.repeats, warmup=cfg.warmup, device=device
    )
    best = min(times)
    return {"n": n, "seconds": best, "flops_per_s": 2 * n**3 / best}


def encoder_run(
    cfg: GpuConfig, device: torch.device, batch_size: int, peak: float, *, compiled: bool = False
) -> dict[str, float]:
    """Encoder forward and forward+backward in bf16; ``compiled``: ``VideoViT(compile=True)``,
    whose first calls compile (timed apart as ``first_*_s``, before the warm-up)."""
    torch.manual_seed(0)
    encoder = build_encoder(cfg.encoder, compile=compiled).to(device)
    batch = synthetic_batch(*cfg.pair, batch=batch_size).to(device)
    flops = vit_encoder_flops(
        *cfg.pair,
        embed_dim=encoder.embed_dim,
        depth=encoder.depth,
        patch_size=encoder.patch_size,
        batch=batch_size,
    )

    def forward() -> None:
        with torch.no_grad(), autocast(device, True):
            encoder(batch.image1, batch.image2)

    def forward_backward() -> None:
        with autocast(device, True):
            features = encoder(batch.image1, batch.image2)  # (B, C, H/16, W/16)
        features.float().square().mean().backward()
        encoder.zero_grad(set_to_none=True)

    first: dict[str, float] = {}
    if compiled:
        first["first_forward_s"] = time_calls(forward, repeats=1, warmup=0, device=device)[0]
        first["first_forward_backward_s"] = time_calls(
            forward_backward, repeats=1, warmup=0, device=device
        )[0]
    with PeakMemory(device) as memory:
        fwd = median(time_calls(forward, repeats=cfg.repeats, warmup=cfg.warmup, device=device))
        both = median(
            time_calls(forward_backward, repeats=cfg.repeats, warmup=cfg.warmup, device=device)
        )
    return {
        **first,
        "batch": batch_size,
        "forward_s": fwd,
        "forward_backward_s": both,
        "forward_flops_per_s": flops["forward"] / fwd,
        "forward_backward_flops_per_s": flops["forward_backward"] / both,
        "forward_mfu": flops["forward"] / fwd / peak,
        "forward_backward_mfu": flops["forward_backward"] / both / peak,
        "peak_memory_gib": memory.bytes / GIB,
    }


def step_run(
    cfg: GpuConfig,
    device: torch.device,
    pair: tuple[int, int],
    *,
    checkpointing: bool,
    peak: float,
) -> dict[str, float]:
    """bf16 training step of GeoViT (refinement head, T=iters, batch 1, AdamW)."""
    torch.manual_seed(0)
    model = build_model(cfg.encoder, iters=cfg.iters, grad_checkpointing=checkpointing)
    model = model.to(device).train()
    # as a bf16-mixed task builds it (optimizer_impl: auto): fused
    optimizer = build_adamw(model.parameters(), lr=1e-5, weight_decay=1e-4)[0]
    batch = synthetic_batch(*pair).to(device)
    encoder = model.encoder
    # encoder matmuls only (the head is a few % of the FLOPs); recomputation not counted
    flops = (
        cfg.iters
        * vit_encoder_flops(
            *pair, embed_dim=encoder.embed_dim, depth=encoder.depth, patch_size=encoder.patch_size
        )["forward_backward"]
    )
    with PeakMemory(device) as memory:
        times = time_calls(
            lambda: train_step(model, optimizer, batch, bf16=True),
            repeats=max(cfg.repeats // 2, 1),
            warmup=cfg.warmup,
            device=device,
        )
    step = median(times)
    return {
        "step_s": step,
        "encoder_flops_per_s": flops / step,
        "mfu": flops / step / peak,
        "peak_memory_gib": memory.bytes / GIB,
    }


def profile_run(cfg: GpuConfig, device: torch.device, what: str) -> dict[str, Any]:
    """Per-op profile (CPU + CUDA activities, ranked by self device time on a GPU) of the bf16
    encoder forward+backward or of one bf16 training step (T=iters, blocks checkpointed)."""
    torch.manual_seed(0)
    batch = synthetic_batch(*cfg.pair).to(device)
    if what == "encoder":
        encoder = build_encoder(cfg.encoder).to(device)

        def run() -> None:
            with autocast(device, True):
                features = encoder(batch.image1, batch.image2)
            features.float().square().mean().backward()
            encoder.zero_grad(set_to_none=True)
    else:
        model = build_model(cfg.encoder, iters=cfg.iters, grad_checkpointing=True)
        model = model.to(device).train()
        optimizer = build_adamw(model.parameters(), lr=1e-5, weight_decay=1e-4)[0]

        def run() -> None:
            train_step(model, optimizer, batch, bf16=True)

    result = profile_ops(run, steps=cfg.profile_steps, device=device)
    result.update(model=cfg.encoder.label, pair=list(cfg.pair), precision="bf16")
    return result


def _oom(error: BaseException) -> bool:
    return isinstance(error, torch.cuda.OutOfMemoryError) or "out of memory" in str(error)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--device", default="cuda", help="cuda (default), cuda:N or cpu")
    parser.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    try:
        device = torch.device(args.device)
    except RuntimeError as error:
        print(f"--device {args.device!r}: {error}", file=sys.stderr)
        return 2
    if device.type == "cuda" and not torch.cuda.is_available():
        print(
            "--device cuda: no CUDA device is visible here (torch.cuda.is_available() is "
            "False); use --device cpu --quick for a smoke run",
            file=sys.stderr,
        )
        return 2
    cfg = QUICK if args.quick else FULL
    if device.type == "cpu" and args.quick:
        torch.set_num_threads(1)  # tiny ops: see bench_config.py's QUICK
    started = time.perf_counter()
    machine = describe_machine(device)
    print(
        f"device {device}: {machine.get('gpu', machine['cpu'])}; torch {machine['torch']}; "
        f"{cfg.encoder.label}, {cfg.pair[0]}x{cfg.pair[1]}, T={cfg.iters}",
        flush=True,
    )
    if device.type == "cuda" and not args.quick:
        print("expected: under 2 minutes on an H100 (model builds included)", flush=True)
    results: dict[str, Any] = {}

    for name, dtype in (("peak_bf16", torch.bfloat16), ("peak_fp32", torch.float32)):
        results[name] = matmul_peak(cfg, device, dtype)
        print(
            f"{name}: {cfg.matmul_n}^2 matmul {results[name]['flops_per_s'] / 1e12:.2f} TFLOP/s",
            flush=True,
        )
    peak = results["peak_bf16"]["flops_per_s"]

    for batch_size in cfg.encoder_batches:
        name = f"encoder_b{batch_size}"
        r = results[name] = encoder_run(cfg, device, batch_size, peak)
        print(
            f"{name}: forward {1000 * r['forward_s']:.2f} ms (MFU {r['forward_mfu']:.2f}), "
            f"forward+backward {1000 * r['forward_backward_s']:.2f} ms "
            f"(MFU {r['forward_backward_mfu']:.2f}), peak {r['peak_memory_gib']:.2f} GiB",
            flush=True,
        )

    # torch.compile'd blocks (VideoViT(compile=True)) at the first batch size, vs eager
    eager = results[f"encoder_b{cfg.encoder_batches[0]}"]
    name = f"encoder_compiled_b{cfg.encoder_batches[0]}"
    r = results[name] = encoder_run(cfg, device, cfg.encoder_batches[0], peak, compiled=True)
    r["forward_speedup"] = eager["forward_s"] / r["forward_s"]
    r["forward_backward_speedup"] = eager["forward_backward_s"] / r["forward_backward_s"]
    print(
        f"{name}: forward {1000 * r['forward_s']:.2f} ms ({r['forward_speedup']:.2f}x eager), "
        f"forward+backward {1000 * r['forward_backward_s']:.2f} ms "
        f"({r['forward_backward_speedup']:.2f}x eager); first calls (compiling) "
        f"{r['first_forward_s']:.1f} s + {r['first_forward_backward_s']:.1f} s",
        flush=True,
    )

    runs = (
        ("train_step", cfg.pair, False),
        ("ckpt_off", cfg.ckpt_pair, False),
        ("ckpt_on", cfg.ckpt_pair, True),
    )
    for name, pair, checkpointing in runs:
        try:
            r = step_run(cfg, device, pair, checkpointing=checkpointing, peak=peak)
        except RuntimeError as error:
            if not _oom(error):
                raise
            results[name] = {"unavailable": f"out of memory at {pair[0]}x{pair[1]}"}
            print(f"{name}: out of memory", flush=True)
            torch.cuda.empty_cache()
            continue
        results[name] = r
        print(
            f"{name} ({pair[0]}x{pair[1]}, checkpointing {'on' if checkpointing else 'off'}): "
            f"{1000 * r['step_s']:.1f} ms per step, encoder MFU {r['mfu']:.2f}, peak "
            f"{r['peak_memory_gib']:.2f} GiB",
            flush=True,
        )
    on, off = results["ckpt_on"], results["ckpt_off"]
    if "step_s" in on and "step_s" in off:
        results["ckpt_ratios"] = {
            "memory": on["peak_memory_gib"] / off["peak_memory_gib"],
            "time": on["step_s"] / off["step_s"],
        }
        print(
            f"checkpointing: memory {100 * results['ckpt_ratios']['memory']:.0f}% of without "
            f"(target <= 40%), time {results['ckpt_ratios']['time']:.2f}x (target <= 1.35x)",
            flush=True,
        )
    for what in ("encoder", "train_step"):
        name = f"profile_{what}"
        r = results[name] = profile_run(cfg, device, "encoder" if what == "encoder" else "step")
        print(f"{name} ({r['clock']} self time, top ops):", flush=True)
        print("\n".join(markdown_profile(r)), flush=True)
    shapes = [tuple(p.shape) for p in build_model(cfg.encoder, iters=1).parameters()]
    r = results["optimizer_step"] = optimizer_step_times(shapes, repeats=cfg.repeats, device=device)
    print(
        f"optimizer_step ({r['parameters'] / 1e6:.1f} M fp32 parameters): fused "
        f"{1000 * r['fused_s']:.2f} ms, foreach {1000 * r['foreach_s']:.2f} ms, for_loop "
        f"{1000 * r['for_loop_s']:.2f} ms",
        flush=True,
    )
    total = time.perf_counter() - started
    print(f"done in {total:.0f} s", flush=True)
    if args.json:
        payload = {
            "machine": machine,
            "device": str(device),
            "quick": args.quick,
            "total_s": total,
            "measurements": results,
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
    finite = all(
        math.isfinite(v) for r in results.values() for v in r.values() if isinstance(v, float)
    )
    return 0 if finite else 1


if __name__ == "__main__":
    raise SystemExit(main())
