# Ablation, backbone initialisation: InternVideo (v1) VideoMAE-L, UnlabeledHybrid pretraining.
# Paper Table 4a (Sintel train clean / final EPE, KITTI-15 train EPE / F1-all): 0.70 / 1.87 / 3.22
# / 12.27. Weights: huggingface.co/OpenGVLab/InternVideoMAE_models, mae-l/pytorch_model.bin
# (VideoMAE layout, REFERENCE.md section 6). The weights matter only in stage C; on the T stage
# init_from replaces them (the README recipe passes --model.init_args.pretrained null there).
#
# One change on top of the C+T setting (paper section 4.1, "Ablation Study": "under the same
# settings used for cross-dataset generalization"). Compose it AFTER the stage config, on both
# stages (given first, the stage's model block would reset it):
#   geovit fit --config configs/flow/chairs.yaml --config configs/ablations/backbone_internvideo.yaml
#   geovit fit --config configs/flow/things.yaml --config configs/ablations/backbone_internvideo.yaml
# plus the output-folder and init_from overrides that keep the pair apart from the default
# run (configs/README.md, "Ablations"); evaluate with configs/flow/eval_cross_dataset.yaml.
model:
  init_args:
    pretrained: $GEOVIT_WEIGHTS/internvideo/mae-l/pytorch_model.bin
    pretrained_format: videomae
    model:
      init_args:
        encoder:
          # This checkpoint stores one position table over (frame, position): its per-half
          # means are two spatial tables, held exactly only per frame (VideoViT pos_embed).
          init_args: {pos_embed: per_frame}
