"""Evaluation and loss protocols in the configs: KITTI's per-image EPE, the loss normalisation.

KITTI-2015 is evaluated as RAFT's and FlowFormer's ``validate_kitti`` (the protocol of the
paper's Table 1): EPE per image, Fl-all pooled over every valid pixel. Every KITTI set of
every config (validation and test, flow and stereo) must get that reduction through
``set_metrics``; Sintel, Chairs and ETH3D stay pooled over pixels. The flow stages normalise
the loss by all pixels (RAFT's ``mean(valid * |g - y|)``), the stereo stages by valid pixels
(unimatch's stereo loss).
"""

from __future__ import annotations

import importlib
from typing import Any

import pytest
from test_configs import ABLATIONS, EVALS, STAGES, parse

from geovit.metrics import KITTI_FLOW_REDUCTION, FlowMetrics, StereoMetrics

METRIC_OF_TASK = {"geovit.tasks.FlowTask": FlowMetrics, "geovit.tasks.StereoTask": StereoMetrics}
COMPOSITIONS = [
    *((name,) for name in STAGES),
    *((base, name) for name, base in EVALS.items()),
    *(("flow/things", name) for name in ABLATIONS),
]


def evaluation_sets(config: dict[str, Any]) -> dict[str, str]:
    """Set name -> dataset class path, over the val and test sets."""
    data = config["data"]["init_args"]
    sets = {**(data.get("val") or {}), **(data.get("test") or {})}
    return {name: spec["class_path"] for name, spec in sets.items()}


def build(spec: dict[str, Any]) -> Any:
    module, _, name = spec["class_path"].rpartition(".")
    return getattr(importlib.import_module(module), name)(**spec.get("init_args", {}))


@pytest.mark.parametrize("files", COMPOSITIONS, ids="+".join)
def test_kitti_sets_average_epe_per_image_and_others_pool(files: tuple[str, ...]) -> None:
    config = parse(*files, subcommand="test" if len(files) > 1 else "fit")
    model = config["model"]["init_args"]
    if config["model"]["class_path"] not in METRIC_OF_TASK:
        assert not model.get("set_metrics"), "depth has no KITTI set"
        return
    sets = evaluation_sets(config)
    special = model.get("set_metrics") or {}
    assert set(special) <= set(sets), f"set_metrics names no set of {files}"
    for name, dataset in sets.items():
        if "kitti" not in dataset.lower():
            assert name not in special, f"{name} ({dataset}) stays pooled over pixels"
            continue
        metric = build(special[name])
        assert type(metric) is METRIC_OF_TASK[config["model"]["class_path"]], name
        assert metric.reductions["epe"] == "image", name
        assert all(how == "pixel" for key, how in metric.reductions.items() if key != "epe")
        if isinstance(metric, FlowMetrics):
            assert metric.reductions == FlowMetrics(reduction=KITTI_FLOW_REDUCTION).reductions


def test_the_cross_dataset_evaluation_has_kitti() -> None:
    """Table 1's sets: the check above is not vacuous for the evaluation that matters."""
    config = parse("flow/things", "flow/eval_cross_dataset", subcommand="test")
    assert evaluation_sets(config)["kitti"] == "datamodules.datasets.kitti.KITTIFlow"
    assert set(config["model"]["init_args"]["set_metrics"]) == {"kitti"}


@pytest.mark.parametrize("name", STAGES)
def test_loss_normalisation_follows_the_recipe_of_each_task(name: str) -> None:
    expected = {"flow": "all", "stereo": "valid", "depth": "valid"}[name.split("/")[0]]
    assert parse(name)["model"]["init_args"]["loss_normalization"] == expected
