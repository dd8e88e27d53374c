# Demo: a tiny random-init GeoViT on procedural flow scenes (SyntheticFlow), CPU, about 4 minutes.
#   geovit fit --config configs/demo/flow_synthetic.yaml        (make demo runs this and more)
#
# The refinement head is the paper's "RAFT (ViT context)" decoder (geovit.heads.CostVolumeHead):
# the ViT's features seed the ConvGRU's hidden state and context, RAFT's correlation pyramid
# supplies the matching; RAFT-small's parts (preset: small) keep a step at about 1.3 CPU-seconds
# single-threaded (RAFT-large's: 3.5 s), so 300 fp32 steps fit the demo's budget on a CPU
# without native bf16 (measured: val EPE 1.335 vs 4.077 for zero flow).
# Why not the pure image-warping head: from random init, a ViT has to discover cross-frame
# matching by itself, and in this CPU budget it does not (measured: the
# validation EPE stays at the zero-flow baseline for >= 3000 steps at patch 4/8/16 and widths
# 48-128; the paper's random-init row, Table 4a, fails too: 13.49 EPE). `make demo-ablation`
# trains the linear and the warping head for the same budget and shows exactly that.
# Validation is tiled (128x128 tiles, stride 64: 2 tiles per 128x192 image), like the paper's.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  precision: auto  # bf16-mixed where the CPU computes bf16 natively (AMX, AVX512-BF16), else 32-true
  max_steps: 300
  val_check_interval: 150
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  default_root_dir: outputs/demo
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: outputs/demo, name: flow_synthetic}
checkpoint:
  # null: save after each validation (steps 150, 300), so the best checkpoint is ranked by the
  # validation of its own weights (a step-based save is too: Lightning defers it to that
  # step's validation, tests/test_ckpt_path_best.py); no checkpoint between validations
  every_n_train_steps: null
  monitor: val/synthetic/epe
  mode: min
model:
  class_path: geovit.tasks.FlowTask
  init_args:
    lr: 4.0e-4
    tile_size: [128, 128]
    tile_stride: 64
    model:
      class_path: geovit.model.GeoViT
      init_args:
        iters: 4
        encoder:
          class_path: geovit.backbones.VideoViT
          init_args: {embed_dim: 64, depth: 2, num_heads: 2, patch_size: 8}
        head:
          class_path: geovit.heads.CostVolumeHead
          init_args: {in_channels: 64, out_channels: 2, factor: 8, preset: small}
        geometry:
          class_path: geovit.geometry.FlowGeometry
data:
  class_path: datamodules.SyntheticFlowDataModule
  init_args:
    size: [128, 192]
    train_length: 2000
    val_length: 32
    batch_size: 4
    eval_batch_size: 8
    num_workers: 1
