# Trainer preset: the paper's hardware, one node with 8 GPUs, DDP, automatic mixed precision and
# activation (gradient) checkpointing in the ViT blocks ("our largest model can be trained on
# just 8 V100 GPUs ... using techniques such as gradient checkpointing", paper section 3).
# Give it AFTER the stage config (later files override earlier ones; given first, the stage's
# model and data blocks would reset what it sets):
#   geovit fit --config configs/flow/chairs.yaml --config configs/trainer/ddp_8gpu.yaml
#
# batch_size is PER PROCESS in GeometryDataModule, and the paper's batch 8 is the total, so
# this preset sets batch_size 1: total = 1 x 8 devices x 1 node = 8.
# Activation checkpointing is a model option (VideoViT.grad_checkpointing), set here too; the
# model block assumes a GeoViT with a VideoViT encoder, as every GeoViT config has.
# GeoViT's CLI already disables Lightning's DistributedSampler (our samplers shard exactly once).
trainer:
  accelerator: gpu
  devices: 8
  num_nodes: 1
  strategy: ddp
  # auto: bf16-mixed on compute capability >= 8.0 (A100, H100), 16-mixed with gradient scaling
  # below (the paper's V100s have no bf16), 32-true without CUDA. An explicit value wins.
  precision: auto
model:
  init_args:
    model:
      init_args:
        encoder:
          init_args:
            grad_checkpointing: true
data:
  init_args:
    batch_size: 1
