#!/usr/bin/env bash
# Multi-node GeoViT training under SLURM: one task per GPU, Lightning reads the
# SLURM environment (ranks, master address) itself.
#
#   sbatch --nodes 2 scripts/slurm/train.sbatch configs/flow/things.yaml
#   sbatch --nodes 4 scripts/slurm/train.sbatch configs/flow/chairs.yaml --trainer.max_steps 1000
#
# Extra arguments after the config go to `geovit fit` unchanged.
#SBATCH --job-name=geovit
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=8
#SBATCH --gpus-per-node=8
#SBATCH --cpus-per-task=8
#SBATCH --time=48:00:00
#SBATCH --output=outputs/slurm/%x-%j.out
#SBATCH --signal=SIGUSR1@120   # Lightning saves a checkpoint and requeues on this signal
#SBATCH --requeue
set -euo pipefail

config=${1:?usage: sbatch scripts/slurm/train.sbatch CONFIG [geovit fit options]}
shift
cd "${SLURM_SUBMIT_DIR:-.}"
mkdir -p outputs/slurm
: "${GEOVIT_DATA:?export GEOVIT_DATA=/path/to/datasets before sbatch}"

# the stage config first: the preset only changes its model/data blocks (geovit refuses the
# other order, in which the stage would silently reset the preset's batch size)
srun .venv/bin/geovit fit \
  --config "$config" \
  --config configs/trainer/multinode.yaml \
  --trainer.num_nodes "$SLURM_NNODES" \
  --trainer.devices "$SLURM_NTASKS_PER_NODE" \
  "$@"
