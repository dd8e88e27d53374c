"""``geovit fit`` across processes: 2-process DDP on CPU, 2 "nodes" on localhost, exact resume."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from geovit.cli import main

REPO = Path(__file__).resolve().parents[1]
DEMO = str(REPO / "configs" / "demo" / "flow_synthetic_warping.yaml")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def tiny_fit_args(
    root: Path, steps: int, *, digest: Path | None = None, every: int | None = None
) -> list[str]:
    """The demo config, shrunk: a 1-block ViT on 32x48 scenes, no validation."""
    args = [
        "fit", "--config", DEMO,
        "--trainer.max_steps", str(steps),
        "--trainer.limit_val_batches", "0",
        "--trainer.enable_progress_bar", "false",
        "--trainer.enable_model_summary", "false",
        "--trainer.default_root_dir", str(root),
        "--trainer.logger.init_args.save_dir", str(root),
        "--trainer.deterministic", "true",
        "--checkpoint.dirpath", str(root / "checkpoints"),
        "--checkpoint.every_n_train_steps", str(every or steps),
        "--checkpoint.monitor", "null",
        "--model.init_args.model.init_args.encoder.init_args.embed_dim", "32",
        "--model.init_args.model.init_args.encoder.init_args.depth", "1",
        "--model.init_args.model.init_args.encoder.init_args.num_heads", "2",
        "--model.init_args.model.init_args.head.init_args.in_channels", "32",
        "--data.init_args.size", "[32, 48]",
        "--data.init_args.train_length", "16",
        "--data.init_args.batch_size", "2",
    ]  # fmt: skip
    if digest is not None:
        args += ["--trainer.callbacks+=fakes.callbacks.WeightsDigest",
                 f"--trainer.callbacks.out_dir={digest}"]  # fmt: skip
    return args


def _env(**extra: str) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": f"{REPO / 'tests'}{os.pathsep}{REPO}", **extra}
    env.pop("LOCAL_RANK", None)
    return env


def _weights(checkpoint: Path) -> dict[str, torch.Tensor]:
    return torch.load(checkpoint, map_location="cpu", weights_only=False)["state_dict"]


@pytest.mark.slow
def test_resume_from_last_checkpoint_gives_the_uninterrupted_weights(tmp_path: Path) -> None:
    # 16 samples / batch 2 = 8 steps an epoch. One run goes 16 steps; the other is stopped
    # after its first epoch's last.ckpt (same max_steps, so the same one-cycle schedule) and
    # resumed from it with --ckpt_path last.
    assert main(tiny_fit_args(tmp_path / "straight", 16, every=8)) == 0
    stop = ["--trainer.callbacks+=fakes.callbacks.StopAt", "--trainer.callbacks.step=8"]
    stopped = [*tiny_fit_args(tmp_path / "split", 16, every=8), *stop]
    assert main(stopped) == 0
    assert torch.load(tmp_path / "split" / "checkpoints" / "last.ckpt",
                      weights_only=False)["global_step"] == 8  # fmt: skip
    resumed = [*tiny_fit_args(tmp_path / "split", 16, every=8), "--ckpt_path", "last"]
    assert main(resumed) == 0
    straight = _weights(tmp_path / "straight" / "checkpoints" / "last.ckpt")
    split = _weights(tmp_path / "split" / "checkpoints" / "last.ckpt")
    assert straight.keys() == split.keys()
    different = [k for k in straight if not torch.equal(straight[k], split[k])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"


@pytest.mark.slow
def test_two_process_ddp_on_cpu_agrees_on_the_weights(tmp_path: Path) -> None:
    digest = tmp_path / "digest"
    args = [*tiny_fit_args(tmp_path, 4, digest=digest),
            "--trainer.devices", "2", "--trainer.strategy", "ddp"]  # fmt: skip
    result = subprocess.run([sys.executable, "-m", "geovit", *args], env=_env(), cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    lines = [(digest / f"rank{r}.txt").read_text().split() for r in range(2)]
    assert lines[0] == lines[1]  # same step, same world size, same weights
    assert lines[0][:2] == ["4", "2"]


@pytest.mark.slow
def test_two_nodes_on_localhost_finish_and_agree(tmp_path: Path) -> None:
    digest = tmp_path / "digest"
    port = str(_free_port())
    nodes_args = ["--trainer.num_nodes", "2", "--trainer.devices", "1", "--trainer.strategy", "ddp"]
    args = [*tiny_fit_args(tmp_path, 3, digest=digest), *nodes_args]
    nodes = [
        subprocess.Popen(
            [sys.executable, "-m", "geovit", *args],
            env=_env(
                MASTER_ADDR="127.0.0.1", MASTER_PORT=port, NODE_RANK=str(rank), WORLD_SIZE="2"
            ),  # fmt: skip
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for rank in range(2)
    ]
    outputs = [node.communicate(timeout=300)[0] for node in nodes]
    assert [node.returncode for node in nodes] == [0, 0], outputs[0][-2000:] + outputs[1][-2000:]
    lines = [(digest / f"rank{r}.txt").read_text().split() for r in range(2)]
    assert lines[0] == lines[1] and lines[0][:2] == ["3", "2"]


@pytest.mark.slow
def test_a_failing_rank_ends_the_whole_job_with_its_error(tmp_path: Path) -> None:
    """Rank 1 raises at step 2: the job must exit non-zero soon, not hang in a collective."""
    failure = ["--trainer.callbacks+=fakes.callbacks.FailOnRank", "--trainer.callbacks.rank=1",
               "--trainer.callbacks.step=2"]  # fmt: skip
    args = [*tiny_fit_args(tmp_path, 50), "--trainer.devices", "2", "--trainer.strategy", "ddp",
            *failure]  # fmt: skip
    result = subprocess.run([sys.executable, "-m", "geovit", *args], env=_env(), cwd=tmp_path,
                            capture_output=True, text=True, timeout=180)  # fmt: skip
    assert result.returncode != 0
    assert "injected failure on rank 1 at step 2" in result.stdout + result.stderr
    assert not (tmp_path / "checkpoints" / "last.ckpt").exists()  # it never reached step 50
