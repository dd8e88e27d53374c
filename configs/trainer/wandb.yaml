# Logger preset: wandb (offline unless you go online) next to the stage's CSV log, so runs can
# be compared in wandb and with `geovit compare` (which reads the CSV) alike. Give it LAST:
#   geovit fit --config configs/flow/chairs.yaml --config configs/trainer/wandb.yaml
# `logger+` appends to the stage's logger list: the CSV log, config.yaml and checkpoints stay in
# the stage's run folder (outputs/flow/chairs/), wandb keeps its own files under outputs/wandb.
# Go online with --trainer.logger.init_args.offline false (after `wandb login`), or
# `wandb sync outputs/wandb/wandb/offline-run-*` later.
trainer:
  logger+:
    - class_path: lightning.pytorch.loggers.WandbLogger
      init_args: {save_dir: outputs/wandb, project: geovit, offline: true, log_model: false}
