"""``geovit fit | validate | test | predict``: GeoViT's LightningCLI.

Model and data are given by ``class_path``/``init_args`` (any
:class:`~geovit.tasks.GeometryTask` and any
:class:`~datamodules.GeometryDataModule`); several ``--config`` files compose
left to right (a trainer preset, a stage, an ablation). What GeoViT adds to
the stock CLI:

* trainer defaults for this project: our own exactly-once samplers
  (``use_distributed_sampler: false``), gradient clipping at 1.0 (RAFT), a CSV
  logger under ``outputs/``, a learning-rate monitor, and a rich progress bar
  unless ``enable_progress_bar: false`` or another bar is configured;
* a ``checkpoint`` group (:class:`ModelCheckpoint`): ``last.ckpt`` every
  ``checkpoint.every_n_train_steps`` steps plus the best ``checkpoint.top_k``
  by ``checkpoint.monitor``;
* the resolved config is saved as ``config.yaml`` in the run folder and logged
  to every logger (``resolved_config``);
* a check that model and data serve the same task;
* ``trainer.precision: auto`` (:mod:`geovit.precision`): bf16/fp16 mixed precision where the
  device computes it natively, ``32-true`` elsewhere; resolved while parsing, so
  ``--print_config`` and the run's ``config.yaml`` show the resolved value, and logged with
  its reason;
* clear errors for bad input before anything runs (:class:`ConfigError`): a config value a
  class refuses is reported as that class's own message (not jsonargparse's Union dump), and
  ``fit`` refuses a training crop that a dataset's images cannot give (probed at setup);
* ``--ckpt_path`` files are read by :class:`CheckedCheckpointIO`: ``weights_only=True``, a CRC
  check that names a truncated or corrupt file (and the earlier checkpoints beside it), and a
  check that the checkpoint's task and sizes are the config's, instead of a ``state_dict``
  size-mismatch dump;
* the config stays the model's only source with ``--ckpt_path``: stock LightningCLI merges the
  checkpoint's ``hyper_parameters`` over the config, which would silently replace the
  config's and the command line's model options (an evaluation config's ``tile_size``,
  ``eval_iters``, ...) by the training run's, and switch the model class to the
  checkpoint's. GeoViT checks the checkpoint's class against the config's instead.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import (
    LearningRateMonitor,
    ModelCheckpoint,
    ProgressBar,
    RichProgressBar,
)
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI, SaveConfigCallback
from lightning.pytorch.plugins import CheckpointIO, TorchCheckpointIO
from lightning.pytorch.utilities import rank_zero_info

from datamodules.check import check_training_crops
from datamodules.datamodule import GeometryDataModule
from geovit.precision import GeoViTTrainer, PrecisionChoice, resolve_precision
from geovit.tasks import GeometryTask
from geovit.tasks.depth import DepthTask
from geovit.tasks.flow import FlowTask
from geovit.tasks.init_from import (
    CheckpointError,
    describe_weights,
    load_checkpoint,
    state_problems,
)
from geovit.tasks.stereo import StereoTask

SUBCOMMANDS = ("fit", "validate", "test", "predict")

TRAINER_DEFAULTS: dict[str, Any] = {
    "use_distributed_sampler": False,
    "gradient_clip_val": 1.0,
    "logger": [
        {
            "class_path": "lightning.pytorch.loggers.CSVLogger",
            "init_args": {"save_dir": "outputs", "name": "geovit"},
        }
    ],
}


def persistent_callbacks() -> list:
    """Callbacks every GeoViT run has (LightningCLI adds them to any configured ones)."""
    return [LearningRateMonitor(logging_interval="step")]


TASK_OF_MODULE = {FlowTask: "flow", StereoTask: "stereo", DepthTask: "depth"}


class ConfigError(ValueError):
    """The config does not build or its parts do not fit together; the message says why."""


#: jsonargparse's wrappers around the error a class raised while being built
_WRAPPERS = ("Does not validate against any of the Union subtypes", "Problem with given class_path")


def root_cause(err: BaseException) -> BaseException:
    """The error a configured class itself raised, out of jsonargparse's wrappers.

    jsonargparse reports a failed ``class_path`` instantiation as a ``ValueError`` listing every
    Union member it tried plus the whole value; it chains the original error, so the first
    exception of the chain that is not such a wrapper is the one that says what is wrong.
    """
    seen: set[int] = set()
    current: BaseException | None = err
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if not str(current).startswith(_WRAPPERS):
            return current
        current = current.__cause__ or current.__context__
    return err


def check_checkpoint_fits(module: LightningModule, checkpoint: Any, path: str) -> None:
    """Refuse a ``--ckpt_path`` checkpoint of another task or model size, naming both.

    Args:
        module: the configured task module.
        checkpoint: the loaded checkpoint (a Lightning checkpoint dict).
        path: the file, for the message.

    Raises:
        CheckpointError: no ``state_dict``; a ``hyper_parameters._class_path`` (written by
            LightningCLI) naming another task class; or keys/shapes that do not fit (missing
            and unexpected keys only where ``module.strict_loading``).
    """
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("state_dict"), dict):
        raise CheckpointError(
            f"--ckpt_path {path} is not a Lightning checkpoint (no 'state_dict'); to start from "
            "plain weights use model.init_args.init_from (or pretrained)"
        )
    state = checkpoint["state_dict"]
    hparams = checkpoint.get("hyper_parameters")
    saved = hparams.get("_class_path") if isinstance(hparams, dict) else None
    saved_task = str(saved).rsplit(".", 1)[-1] if saved else None
    ours = type(module).__name__
    target = module.state_dict()
    problems = state_problems(target, state, strict=module.strict_loading)
    if saved_task is not None and saved_task != ours:
        problems.insert(0, f"task: checkpoint {saved_task} vs config {ours}")
    if problems:
        raise CheckpointError(
            f"--ckpt_path {path} does not fit the configured model: the checkpoint is a "
            f"{saved_task or 'model of an unrecorded task'} with {describe_weights(state)}, "
            f"the config builds a {ours} with {describe_weights(target)}; "
            + "; ".join(problems)
            + ". Give a checkpoint of a run of this config, or start from these weights with "
            "model.init_args.init_from (init_ignore for the parts that differ)."
        )


class CheckedCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint IO, reading ``--ckpt_path`` files through GeoViT's checks.

    Loading (any subcommand, ``last``/``best`` resolved by Lightning first) goes through
    :func:`~geovit.tasks.init_from.load_checkpoint` (``weights_only=True`` unless
    ``--weights_only false`` was given, CRC check, earlier checkpoints suggested) and
    :func:`check_checkpoint_fits` against ``module``. Saving is Lightning's. Remote
    (``scheme://``) paths are read by Lightning's own reader and only fit-checked.

    Args:
        module: the configured task module the checkpoints must fit.
    """

    def __init__(self, module: LightningModule, *, verified: set[str] | None = None) -> None:
        super().__init__()
        self.module = module
        #: paths whose CRC check already passed (at parse time): read without repeating it
        self.verified = set() if verified is None else verified

    def load_checkpoint(
        self,
        path: Any,
        map_location: Callable | None = None,
        weights_only: bool | None = None,
    ) -> dict[str, Any]:
        if "://" in str(path) or weights_only is False:
            checkpoint = super().load_checkpoint(
                path, map_location=map_location, weights_only=weights_only
            )
        else:
            try:
                verify = str(Path(path).resolve()) not in self.verified
                checkpoint = load_checkpoint(path, option="--ckpt_path", verify=verify)
            except FileNotFoundError as err:
                raise CheckpointError(str(err)) from err
        check_checkpoint_fits(self.module, checkpoint, str(path))
        return checkpoint


class LogConfigCallback(SaveConfigCallback):
    """Writes ``config.yaml`` into the run folder (Lightning's behaviour) and also logs the
    resolved config to every logger, so a wandb run shows exactly what produced it."""

    def save_config(self, trainer: Trainer, pl_module: Any, stage: str) -> None:
        config = self.parser.dump(self.config, skip_none=False)
        logged = {"resolved_config": config}
        choice = getattr(trainer, "precision_choice", None)
        if choice is not None:  # why ``precision: auto`` became what the config now says
            logged["precision_auto"] = choice.describe()
        for experiment_logger in trainer.loggers:
            experiment_logger.log_hyperparams(logged)


class GeoViTArgumentParser(LightningArgumentParser):
    """LightningCLI's parser that resolves ``trainer.precision: auto`` while parsing.

    The resolution runs before jsonargparse's own parse step (which prints ``--print_config``
    and validates), so the printed and the saved config hold the precision that runs.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        #: ``"<subcommand>."`` (or ``""``) -> the resolved ``precision: auto``
        self.precision_choices: dict[str, PrecisionChoice] = {}

    def _parse_common(self, cfg: Any, *args: Any, **kwargs: Any) -> Any:
        # jsonargparse's one step between reading every source and printing/validating
        for prefix in ("", *(f"{name}." for name in SUBCOMMANDS)):
            key = f"{prefix}trainer.precision"
            if cfg.get(key) != "auto":
                continue
            accelerator = cfg.get(f"{prefix}trainer.accelerator") or "auto"
            cfg[key], self.precision_choices[prefix] = resolve_precision("auto", accelerator)
        return super()._parse_common(cfg, *args, **kwargs)


class GeoViTCLI(LightningCLI):
    """LightningCLI with GeoViT's defaults, checkpointing group, task check and input checks.

    Bad input stops a run before anything trains, with a :class:`ConfigError` or
    :class:`~geovit.tasks.init_from.CheckpointError` that ``geovit`` prints as
    ``geovit COMMAND: error: ...`` (exit code 2): a value a class refuses (its own message),
    model and data of different tasks, a training crop the data cannot give (``fit``), and an
    unreadable, refused or ill-fitting ``--ckpt_path``.
    """

    #: ``--ckpt_path`` files verified at parse time (see :meth:`_parse_ckpt_path`)
    _verified: set[str]

    def _parse_ckpt_path(self) -> None:
        """Check a ``--ckpt_path`` file before anything is built, and keep the config as is.

        Replaces LightningCLI's method of this name (it has no public hook between parsing and
        instantiation), which loads the file with a bare ``torch.load`` and merges its
        ``hyper_parameters`` over the config (see the module docstring for why GeoViT must not).
        Here the file is read by :func:`~geovit.tasks.init_from.load_checkpoint` (CRC check,
        ``weights_only=True``, tensors memory-mapped) and a checkpoint of another task class
        is refused. ``last``/``best``, missing files and ``--weights_only false`` are left to
        :class:`CheckedCheckpointIO`.
        """
        self._verified = set()
        subcommand = self.config.get("subcommand")
        if not subcommand:
            return
        ckpt_path = self.config[subcommand].get("ckpt_path")
        if not ckpt_path or not Path(ckpt_path).is_file():
            return
        if self.config[subcommand].get("weights_only") is False:
            return  # the user trusts the file: CheckedCheckpointIO reads it as Lightning does
        checkpoint = load_checkpoint(ckpt_path, option="--ckpt_path", mmap=True)
        self._verified.add(str(Path(ckpt_path).resolve()))
        hparams = checkpoint.get("hyper_parameters") if isinstance(checkpoint, dict) else None
        saved = hparams.get("_class_path") if isinstance(hparams, dict) else None
        configured = getattr(self.config[subcommand].get("model"), "class_path", None)
        if saved and configured and str(saved).rsplit(".", 1)[-1] != configured.rsplit(".", 1)[-1]:
            raise CheckpointError(
                f"--ckpt_path {ckpt_path} holds a {saved} but the config's model is a "
                f"{configured}: give a checkpoint of a run of this config, or start from its "
                "weights with model.init_args.init_from (init_ignore for the parts that differ)"
            )

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults(
            {
                "checkpoint.save_last": True,
                "checkpoint.every_n_train_steps": 1000,
                "checkpoint.filename": "step{step:07d}",
                "checkpoint.auto_insert_metric_name": False,
                "checkpoint.save_top_k": 1,
            }
        )

    def precision_choice(self) -> PrecisionChoice | None:
        """The resolved ``precision: auto`` of this run, ``None`` when it was given explicitly.

        It is resolved by whichever parser read the value: the subcommand's parser for config
        files and options, the main parser for a dict/Namespace given to the CLI.
        """
        prefix = f"{self.subcommand}." if self.subcommand else ""
        for parser, key in ((self._parser(self.subcommand), ""), (self.parser, prefix)):
            choice = getattr(parser, "precision_choices", {}).get(key)
            if choice is not None:
                return choice
        return None

    def instantiate_trainer(self, **kwargs: Any) -> Trainer:
        """The configured trainer, with a rich progress bar unless bars are off or one is set."""
        config = self.config_init[self.subcommand] if self.subcommand else self.config_init
        trainer = config.get("trainer", {})
        callbacks = list(trainer.get("callbacks") or [])
        has_bar = any(isinstance(callback, ProgressBar) for callback in callbacks)
        if trainer.get("enable_progress_bar") is not False and not has_bar:
            kwargs["callbacks"] = [*callbacks, RichProgressBar()]
        configured = trainer.get("plugins")
        plugins = list(configured) if isinstance(configured, list) else [configured]
        plugins = [plugin for plugin in plugins if plugin is not None]
        # a configured CheckpointIO, or a strategy object (which may carry its own), wins
        own_io = any(isinstance(plugin, CheckpointIO) for plugin in plugins)
        if not own_io and isinstance(trainer.get("strategy", "auto"), str):
            io = CheckedCheckpointIO(self.model, verified=getattr(self, "_verified", None))
            kwargs["plugins"] = [*plugins, io]
        choice = self.precision_choice()
        if choice is not None:
            rank_zero_info(f"GeoViT: {choice.describe()}")
        built = super().instantiate_trainer(**kwargs)
        built.precision_choice = choice or built.precision_choice
        return built

    def instantiate_classes(self) -> None:
        """Build model, data and trainer; a value a class refuses becomes a :class:`ConfigError`
        carrying that class's own message."""
        try:
            super().instantiate_classes()
        except (ValueError, TypeError) as err:
            cause = root_cause(err)
            if cause is err:
                raise
            raise ConfigError(f"the config does not build: {cause}") from err
        model_task = next(
            (name for cls, name in TASK_OF_MODULE.items() if isinstance(self.model, cls)), None
        )
        data_task = getattr(self.datamodule, "task", None)
        if model_task is not None and data_task is not None and model_task != data_task:
            raise ConfigError(
                f"the model is a {type(self.model).__name__} ({model_task}) but the data is a "
                f"{type(self.datamodule).__name__} ({data_task}): give model and data of one task"
            )

    def before_fit(self) -> None:
        """Refuse, before the first step, a crop that a training dataset cannot give."""
        entries = getattr(self.datamodule, "train_entries", [])
        try:
            check_training_crops([entry.dataset for entry in entries])
        except ValueError as err:
            raise ConfigError(str(err)) from err


def run(argv: list[str]) -> int:
    """Run a Lightning subcommand with ``argv`` (``["fit", "--config", ...]``)."""
    import sys

    GeoViTCLI(
        model_class=GeometryTask,
        datamodule_class=GeometryDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        trainer_class=GeoViTTrainer,
        parser_class=GeoViTArgumentParser,
        trainer_defaults={**TRAINER_DEFAULTS, "callbacks": persistent_callbacks()},
        save_config_callback=LogConfigCallback,
        save_config_kwargs={"overwrite": True},
        auto_configure_optimizers=False,
        # LightningCLI warns when given args that are sys.argv anyway (the console script)
        args=None if argv == sys.argv[1:] else argv,
    )
    return 0
