# Ablation, backbone initialisation: MVD ViT-L/16 (student of a ViT-L teacher, K400, 400 epochs:
# the largest released MVD ViT-L). Paper Table 4a (Sintel train clean / final EPE, KITTI-15 train
# EPE / F1-all): 0.84 / 1.91 / 3.61 / 14.28. Weights: the MVD MODEL_ZOO.md Google-Drive link
# (github.com/ruiwang2021/mvd); saved under the pretraining script's own output name. The weights
# matter only in stage C; on the T stage init_from replaces them (the README recipe passes
# --model.init_args.pretrained null there).
#
# One change on top of the C+T setting (paper section 4.1, "Ablation Study": "under the same
# settings used for cross-dataset generalization"). Compose it AFTER the stage config, on both
# stages (given first, the stage's model block would reset it):
#   geovit fit --config configs/flow/chairs.yaml --config configs/ablations/backbone_mvd.yaml
#   geovit fit --config configs/flow/things.yaml --config configs/ablations/backbone_mvd.yaml
# plus the output-folder and init_from overrides that keep the pair apart from the default
# run (configs/README.md, "Ablations"); evaluate with configs/flow/eval_cross_dataset.yaml.
model:
  init_args:
    pretrained: $GEOVIT_WEIGHTS/mvd/mvd_vit_large_with_vit_large_teacher_k400_epoch_400/checkpoint-399.pth
    pretrained_format: mvd
    model:
      init_args:
        encoder:
          # This checkpoint stores one position table over (frame, position): its per-half
          # means are two spatial tables, held exactly only per frame (VideoViT pos_embed).
          init_args: {pos_embed: per_frame}
