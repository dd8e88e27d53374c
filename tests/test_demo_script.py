"""The demo driver's own logic (scripts/demo.py): the baseline it prints and the files it picks.

The full ``make demo`` trains for minutes and is not part of the test suite; these check the
parts that decide what the demo reports."""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import pytest
import torch
import yaml
from pretrain_fakes import write_tiny_encoder

from datamodules import SyntheticFlowDataModule
from geovit.backbones.files import sha256_of

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture(scope="module")
def demo():
    spec = importlib.util.spec_from_file_location("geovit_demo_script", SCRIPTS / "demo.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_zero_flow_baseline_is_the_mean_flow_norm_of_the_held_out_set(demo, tmp_path) -> None:
    data = {"size": [32, 48], "train_length": 4, "val_length": 5, "batch_size": 2,
            "eval_batch_size": 2, "num_workers": 0}  # fmt: skip
    config = tmp_path / "demo.yaml"
    config.write_text(yaml.safe_dump({"data": {"init_args": data}}))
    epe, samples = demo.zero_flow_epe(config)
    module = SyntheticFlowDataModule(**{**data, "size": (32, 48)})
    (held_out,) = module.val_sets.values()
    flows = torch.stack([held_out[i]["flow"] for i in range(5)])  # (5,2,H,W), all valid
    assert samples == 5
    assert epe == pytest.approx(float(flows.norm(dim=1).double().mean()), rel=1e-6)
    assert epe > 0.5  # the scenes move: a baseline of ~0 would make the demo's ratio meaningless


def _last_ckpt(folder: Path, best: Path | None) -> None:
    """A ``last.ckpt`` whose ModelCheckpoint state records ``best`` (None: nothing monitored)."""
    state = {"monitor": None if best is None else "val/synthetic/epe",
             "best_model_path": "" if best is None else str(best)}  # fmt: skip
    torch.save({"callbacks": {"ModelCheckpoint{'monitor': 'x'}": state}}, folder / "last.ckpt")


def test_best_checkpoint_prefers_the_monitored_one_over_last(demo, tmp_path) -> None:
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    _last_ckpt(folder, None)
    assert demo.best_checkpoint(tmp_path) == folder / "last.ckpt"
    (folder / "step0000250.ckpt").write_bytes(b"")
    (folder / "step0000400.ckpt").write_bytes(b"")
    _last_ckpt(folder, Path("/elsewhere/checkpoints/step0000250.ckpt"))  # a run since moved
    assert demo.best_checkpoint(tmp_path) == folder / "step0000250.ckpt"


def test_last_logged_reads_the_final_value_and_names_a_missing_key(demo, tmp_path) -> None:
    csv = tmp_path / "metrics.csv"
    csv.write_text("step,val/synthetic/epe,train/loss\n10,,3.0\n249,2.5,\n499,1.25,\n")
    assert demo.last_logged(csv, "val/synthetic/epe") == 1.25
    with pytest.raises(SystemExit, match="has no value for val/other/epe"):
        demo.last_logged(csv, "val/other/epe")


def test_run_precision_reads_the_resolved_precision_and_why(demo, tmp_path) -> None:
    config, hparams = tmp_path / "config.yaml", tmp_path / "version_0" / "hparams.yaml"
    config.write_text(yaml.safe_dump({"trainer": {"precision": "32-true"}}))
    assert demo.run_precision(config, hparams) == ("32-true", None)
    why = "precision: auto -> 32-true (AMD EPYC has no native bf16 ...)"
    hparams.parent.mkdir()
    hparams.write_text(yaml.safe_dump({"precision_auto": why}))
    assert demo.run_precision(config, hparams) == ("32-true", why)


def test_cpu_description_says_whether_bf16_is_native(demo) -> None:
    text = demo.cpu_description()
    native = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    assert text.endswith("no native bf16") is (not native)


def test_encoder_of_names_the_file_its_hash_and_detected_format(demo, tmp_path) -> None:
    path = write_tiny_encoder(tmp_path / "tiny.pyth", "mae")
    resolved = tmp_path / "config.yaml"
    resolved.write_text(yaml.safe_dump({"model": {"init_args": {
        "pretrained": str(path), "pretrained_format": "auto"}}}))  # fmt: skip
    assert demo.encoder_of(resolved) == {
        "pretrained": str(path), "path": str(path), "sha256": sha256_of(path),
        "format": "mae", "pretrained_format": "auto",
    }  # fmt: skip
    resolved.write_text(yaml.safe_dump({"model": {"init_args": {"pretrained": None}}}))
    assert demo.encoder_of(resolved) == "random init"


def test_model_label_says_encoder_and_head(demo) -> None:
    def settings(head: str) -> dict:
        return {"model": {"init_args": {"model": {"init_args": {"head": {"class_path": head}}}}}}

    warping = settings("geovit.heads.RefinementHead")
    assert demo.model_label(warping, {"format": "mae_st"}) == "MAE_st-pretrained warping"
    assert demo.model_label(warping, {"format": "mae"}) == "image-MAE-pretrained warping"
    cost = settings("geovit.heads.CostVolumeHead")
    assert demo.model_label(cost, "random init") == "random-init cost-volume"


def test_best_logged_is_the_lowest_value(demo, tmp_path) -> None:
    csv = tmp_path / "metrics.csv"
    csv.write_text("step,val/synthetic/epe\n199,2.5\n399,3.0\n")
    assert demo.best_logged(csv, "val/synthetic/epe") == 2.5


def test_the_paper_model_demo_config_loads_the_shipped_mae_st_encoder(demo) -> None:
    """The default demo is the cost-volume one (it passes its check); the paper's warping model
    from the shipped encoder is the --config alternative (README, "Demo")."""
    assert demo.DEMO_CONFIG == Path("configs/demo/flow_synthetic.yaml")
    config = yaml.safe_load((demo.ROOT / "configs/demo/flow_synthetic_pretrained.yaml").read_text())
    task = config["model"]["init_args"]
    assert task["pretrained"] == "geovit/weights/tiny_mae_st.pyth"
    assert task["model"]["init_args"]["head"]["class_path"] == "geovit.heads.RefinementHead"
    assert task["model"]["init_args"]["head"]["init_args"]["inputs"] == "paper"


def test_only_trainer_and_model_options_are_passed_on(demo) -> None:
    parser = argparse.ArgumentParser()
    demo.check_passed_on(parser, ["--trainer.max_steps", "4", "--model.init_args.lr=1e-3"])
    with pytest.raises(SystemExit):
        demo.check_passed_on(parser, ["--data.init_args.size", "[32, 32]"])
