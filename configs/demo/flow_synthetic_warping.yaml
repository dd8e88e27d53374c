# A tiny GeoViT with the paper's own image-warping refinement head (random init, patch 16) on
# procedural flow scenes, CPU, minutes:
#   geovit fit --config configs/demo/flow_synthetic_warping.yaml
# It runs every part of the paper's loop (warp, re-encode, ConvGRU, convex upsampling) and is the
# small base the tests shrink further. From random init it does NOT learn flow in a CPU budget
# (its validation EPE stays at the zero-flow baseline); the demo that learns is
# configs/demo/flow_synthetic.yaml (cost-volume head), see the README's Demo section.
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
      init_args: {save_dir: outputs/demo, name: flow_synthetic_warping}
checkpoint:
  every_n_train_steps: 200
  monitor: val/synthetic/epe
  mode: min
model:
  class_path: geovit.tasks.FlowTask
  init_args:
    lr: 1.0e-3
    model:
      class_path: geovit.model.GeoViT
      init_args:
        iters: 2
        encoder:
          class_path: geovit.backbones.VideoViT
          init_args: {embed_dim: 96, depth: 4, num_heads: 4}
        head:
          class_path: geovit.heads.RefinementHead
          init_args: {in_channels: 96, out_channels: 2, factor: 16}
        geometry:
          class_path: geovit.geometry.FlowGeometry
data:
  class_path: datamodules.SyntheticFlowDataModule
  init_args:
    size: [64, 96]
    train_length: 4800
    val_length: 64
    batch_size: 8
    eval_batch_size: 16
    num_workers: 0
