# Ablation, backbone initialisation: UMT-L/16 (K710, 200 epochs). Paper Table 4a (Sintel train
# clean / final EPE, KITTI-15 train EPE / F1-all): 0.78 / 1.89 / 3.73 / 14.13. Weights:
# OpenGVLab/unmasked_teacher single_modality/MODEL_ZOO.md, UMT-L/16 K710 pretraining checkpoint
# (tubelet 1, 8 frames). The weights matter only in stage C; on the T stage init_from replaces
# them (the README recipe passes --model.init_args.pretrained null there).
#
# One change on top of the C+T setting (paper section 4.1, "Ablation Study": "under the same
# settings used for cross-dataset generalization"). Compose it AFTER the stage config, on both
# stages (given first, the stage's model block would reset it):
#   geovit fit --config configs/flow/chairs.yaml --config configs/ablations/backbone_umt.yaml
#   geovit fit --config configs/flow/things.yaml --config configs/ablations/backbone_umt.yaml
# plus the output-folder and init_from overrides that keep the pair apart from the default
# run (configs/README.md, "Ablations"); evaluate with configs/flow/eval_cross_dataset.yaml.
model:
  init_args:
    pretrained: $GEOVIT_WEIGHTS/umt/l16_ptk710_f8_res224.pth
    pretrained_format: umt
    model:
      init_args:
        encoder:
          # This checkpoint stores one position table over (frame, position): its per-half
          # means are two spatial tables, held exactly only per frame (VideoViT pos_embed).
          init_args: {pos_embed: per_frame}
