# Trainer preset: several GPU nodes, DDP, automatic mixed precision, activation checkpointing (as
# trainer/ddp_8gpu.yaml). Give it AFTER the stage config. The node count and the GPUs per node
# come from the launcher's environment, passed on the command line (a YAML file cannot read
# environment variables, and Lightning refuses values that disagree with SLURM/torchrun):
#
#   SLURM (one task per GPU; scripts/slurm/train.sbatch does this):
#     srun geovit fit --config configs/flow/things.yaml --config configs/trainer/multinode.yaml \
#         --trainer.num_nodes "$SLURM_NNODES" --trainer.devices "$SLURM_NTASKS_PER_NODE"
#   torchrun, on every node (NODE_RANK = 0 .. N-1):
#     torchrun --nnodes "$NNODES" --nproc-per-node "$GPUS" --node-rank "$NODE_RANK" \
#         --master-addr "$MASTER_ADDR" --master-port 29500 -m geovit fit \
#         --config configs/flow/things.yaml --config configs/trainer/multinode.yaml \
#         --trainer.num_nodes "$NNODES" --trainer.devices "$GPUS"
#
# The values below (2 nodes x 4 GPUs) are an example that keeps the paper's total batch:
# batch_size is per process, total = batch_size x devices x num_nodes = 1 x 4 x 2 = 8. With
# other counts the total changes: keep devices x num_nodes = 8, or set
# --data.init_args.batch_size so that the product is 8 (it must divide evenly).
trainer:
  accelerator: gpu
  num_nodes: 2
  devices: 4
  strategy: ddp
  precision: auto  # bf16-mixed on compute capability >= 8.0, else 16-mixed (see ddp_8gpu.yaml)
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
