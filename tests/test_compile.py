"""``VideoViT(compile=True)``: compiled blocks equal eager ones, train under ``geovit fit``,
and compile once per size and mode, not per step.

Compiling (inductor, C++ on CPU) takes tens of seconds on a loaded 2-core machine, so every
test that runs a compiled model is ``slow`` and uses the tiniest encoder (width 32, 2 blocks);
they share dynamo's cache within a session (same block structure), and the counts below are
differences of dynamo's counters, whatever ran before.
"""

from __future__ import annotations

import copy
import pickle
from collections.abc import Iterator
from pathlib import Path

import lightning as L
import pytest
import torch
from test_configs import parse
from test_configs_run import run, tiny_overrides
from test_model import cameras
from torch._dynamo.utils import counters

from geovit.backbones import VideoViT
from geovit.factory import GEOMETRIES, build_head
from geovit.model import GeoViT

DIM, DEPTH, HEADS = 32, 2, 2


def encoder(*, compile: bool, seed: int = 0) -> VideoViT:
    torch.manual_seed(seed)
    return VideoViT(embed_dim=DIM, depth=DEPTH, num_heads=HEADS, compile=compile)


def model(task: str, *, compile: bool) -> GeoViT:
    """A tiny GeoViT of ``task`` (refinement head, 2 steps), the same weights either way."""
    geometry = GEOMETRIES[task]()
    torch.manual_seed(1)
    head = build_head("refinement", in_channels=DIM, geometry=geometry)
    return GeoViT(encoder=encoder(compile=compile), head=head, geometry=geometry, iters=2)


def pair(height: int = 32, width: int = 48, batch: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(height * width)
    return tuple(torch.rand(batch, 3, height, width, generator=generator) for _ in range(2))


def graphs() -> int:
    """Graphs dynamo has compiled in this process so far."""
    return counters["stats"]["unique_graphs"]


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_compile_keeps_weights_keys_and_copies() -> None:
    """The option changes how blocks run, nothing stored: same state_dict keys and values,
    deepcopy and pickle keep working (nothing compiled is held by the module)."""
    plain, compiled = encoder(compile=False), encoder(compile=True)
    assert compiled.compiled and not plain.compiled
    assert list(compiled.state_dict()) == list(plain.state_dict())
    for name, value in plain.state_dict().items():
        torch.testing.assert_close(compiled.state_dict()[name], value, rtol=0, atol=0)
    assert copy.deepcopy(compiled).compiled
    assert pickle.loads(pickle.dumps(compiled)).compiled
    assert VideoViT.preset("small", compile=True).compiled


@pytest.mark.slow
@pytest.mark.parametrize("task", ["flow", "stereo", "depth"])
def test_compiled_model_equals_eager_in_fp32(task: str) -> None:
    eager, compiled = model(task, compile=False).eval(), model(task, compile=True).eval()
    image1, image2 = pair()
    extra = {"cameras": cameras(*image1.shape[:1], *image1.shape[2:])} if task == "depth" else {}
    with torch.no_grad():
        expected = eager(image1, image2, **extra)
        got = compiled(image1, image2, **extra)
    assert len(got) == len(expected) == 2
    for a, b in zip(got, expected, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_compiled_encoder_gradients_equal_eager_in_fp32() -> None:
    image1, image2 = pair()
    grads = []
    for compile in (False, True):
        net = encoder(compile=compile).train()
        net(image1, image2).square().mean().backward()
        grads.append({n: p.grad for n, p in net.named_parameters()})
    for name, grad in grads[0].items():
        torch.testing.assert_close(grads[1][name], grad, rtol=1e-4, atol=1e-6, msg=name)


@pytest.mark.slow
def test_compiled_encoder_equals_eager_in_bf16_autocast() -> None:
    """Small tensors only (bf16 is emulated on CPUs without AVX512-BF16/AMX)."""
    image1, image2 = pair(32, 32, batch=1)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        expected = encoder(compile=False).eval()(image1, image2).float()
        got = encoder(compile=True).eval()(image1, image2).float()
    # eager rounds every op's output to bf16, inductor keeps fused intermediates in fp32:
    # a few bf16 ulps (2^-8 relative) of a unit-scale (layer-normed) output
    torch.testing.assert_close(got, expected, rtol=3e-2, atol=3e-2)
    assert (got - expected).abs().mean() < 1e-2


@pytest.mark.slow
def test_training_steps_compile_once_per_size() -> None:
    """Forward + backward + optimizer steps: the first step at a size compiles, repeats of
    that size compile nothing, a second size compiles once more (dynamic shapes), and then
    neither size compiles again; both blocks share every graph."""
    net = encoder(compile=True, seed=3).train()
    optimizer = torch.optim.AdamW(net.parameters(), lr=1e-3)
    small, large = pair(32, 48), pair(48, 64)

    def step(images: tuple[torch.Tensor, torch.Tensor]) -> float:
        loss = net(*images).square().mean()
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        return float(loss)

    torch._dynamo.reset()  # compile from scratch (inductor's on-disk cache still helps)
    start = graphs()
    step(small)
    assert graphs() - start == 1  # one graph for both blocks
    for _ in range(4):
        step(small)
    assert graphs() - start == 1, "a repeated image size recompiled"
    step(large)
    assert graphs() - start == 2
    losses = [step(images) for images in (large, small, large, small)]
    assert graphs() - start == 2, "alternating sizes recompiled"
    assert all(torch.isfinite(torch.tensor(losses)))


#: (compiled-graph count, loss, encoder.compiled) after each training batch of the fit test
FIT_STEPS: list[tuple[int, float, bool]] = []


class GraphCount(L.Callback):
    """Records dynamo's compiled-graph count and the loss after every training batch."""

    def on_train_batch_end(
        self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, *args: object
    ) -> None:
        loss = float(outputs["loss"] if isinstance(outputs, dict) else outputs)
        FIT_STEPS.append((graphs(), loss, pl_module.model.encoder.compiled))


@pytest.mark.slow
def test_compiled_encoder_trains_under_geovit_fit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    files = ("demo/flow_synthetic_warping",)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run"
    extra = tiny_overrides(parse(*files), out)
    extra += [
        "--model.init_args.model.init_args.encoder.init_args.compile", "true",
        "--trainer.precision", "32-true",
        "--trainer.max_steps", "6",
        "--trainer.limit_val_batches", "0",
        "--trainer.num_sanity_val_steps", "0",
        "--data.init_args.train_length", "12",
        "--trainer.callbacks+=test_compile.GraphCount",
    ]  # fmt: skip
    FIT_STEPS.clear()
    torch._dynamo.reset()
    start = graphs()
    run("fit", files, extra)
    counts, losses, compiled = zip(*FIT_STEPS, strict=True)
    assert len(counts) == 6 and all(compiled)
    assert [c - start for c in counts] == [1] * 6, f"graphs after each step: {counts}"
    assert all(torch.isfinite(torch.tensor(losses))), losses
