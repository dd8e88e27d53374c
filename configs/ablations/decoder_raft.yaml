# Ablation, decoder: plain RAFT (CNN features AND CNN context, queried cost volume), paper
# Table 4d, row "RAFT": 1.43 / 2.71 (Sintel train clean / final EPE; the paper quotes RAFT's
# published C+T result).
#
# The network is torchvision's raft_large architecture, randomly initialised
# (geovit.baselines.RAFTBaseline: weights=None, no ViT, so pretrained is null), trained and
# evaluated by the same FlowTask, sequence loss, metrics and tiling as the other two rows,
# "under the same settings used for cross-dataset generalization" (paper section 4.1): each
# stage's data, crop, steps, lr, gamma 0.9 and loss normalisation stay the stage's. RAFT's own
# update counts: 12 in training (RAFT's train.py) and 32 in evaluation (RAFT's
# validate_sintel; Table 4d reports Sintel). Needs images (and tiles) of at least 128x128.
# Not copied from RAFT's own recipe (train_standard.sh), since the row trains on GeoViT's:
# C at lr 4e-4, batch 12, 100K steps; T at lr 1.25e-4, batch 6, 400x720, 100K steps; gamma 0.8.
# RAFT keeps its BatchNorm layers (context encoder) frozen after C (freeze_bn): the T run adds
# --model.init_args.model.init_args.freeze_batch_norm true.
#
# Compose it AFTER the stage config, on both stages (given first, the stage's model block
# would reset it); a trainer preset that sets ViT options (trainer/ddp_8gpu.yaml,
# trainer/multinode.yaml: encoder activation checkpointing) goes BEFORE this file, which then
# replaces the whole GeoViT model block:
#   geovit fit --config configs/flow/chairs.yaml --config configs/ablations/decoder_raft.yaml
#   geovit fit --config configs/flow/things.yaml --config configs/ablations/decoder_raft.yaml \
#       --model.init_args.model.init_args.freeze_batch_norm true
# plus the output-folder and init_from overrides that keep the pair apart from the default
# run (configs/README.md, "Ablations"); evaluate with configs/flow/eval_cross_dataset.yaml.
model:
  init_args:
    pretrained: null
    eval_iters: 32
    model:
      class_path: geovit.baselines.RAFTBaseline
      init_args: {iters: 12}
