# Demo: a tiny GeoViT (random init, refinement head, T = 1 as the paper's depth model) on
# procedural two-view planar scenes with exact depth and cameras, CPU, minutes; metrics Abs Rel,
# Sq Rel, RMSE, RMSE log on a held-out split.
#   geovit fit --config configs/demo/depth_synthetic.yaml
#
# Parameterisation: depth (the head regresses metric depth, turned into flow with the cameras
# for the warp), NOT the paper's displacement that configs/depth/ use ("we first convert the
# depth representation to pixel displacement using camera parameters, and convert the
# prediction results back to depth"). Why: a random-init ViT does not learn cross-frame
# matching in a CPU budget (see configs/demo/flow_synthetic.yaml), and depth triangulated from
# an unlearned flow is far worse than a regressed depth (README "Depth parameterisation":
# Abs Rel 2.42 against 0.28, 600 steps, encoder shrunk to width 64). For the paper's, add
#   --model.init_args.model.init_args.geometry.init_args.parameterisation displacement
#   --model.init_args.model.init_args.head.init_args.out_channels 2
#   --model.init_args.model.init_args.head.init_args.scale_values true
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 600
  val_check_interval: 200
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  default_root_dir: outputs/demo
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: outputs/demo, name: depth_synthetic}
checkpoint:
  every_n_train_steps: 200
  monitor: val/synthetic/abs_rel
  mode: min
model:
  class_path: geovit.tasks.DepthTask
  init_args:
    lr: 1.0e-3
    model:
      class_path: geovit.model.GeoViT
      init_args:
        iters: 1
        encoder:
          class_path: geovit.backbones.VideoViT
          init_args: {embed_dim: 96, depth: 4, num_heads: 4}
        head:
          class_path: geovit.heads.RefinementHead
          init_args: {in_channels: 96, out_channels: 1, factor: 16, scale_values: false}
        geometry:
          class_path: geovit.geometry.DepthGeometry
          init_args: {parameterisation: depth}
data:
  class_path: datamodules.SyntheticDepthDataModule
  init_args:
    size: [64, 96]
    train_length: 4800
    val_length: 64
    batch_size: 8
    eval_batch_size: 16
    num_workers: 0
