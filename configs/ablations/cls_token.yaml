# Ablation, class token: keep MAE_st's pretrained class token. MAE_st pretrains with cls_embed
# on (main_pretrain.py): cls_token + pos_embed_class is prepended to the patch tokens and attends
# with them in every block. With cls_token: true the encoder keeps it the same way, as an extra
# token next to both frames' 2*h*w patch tokens, dropped from the features the head sees. Not an
# ablation of the paper (which does not mention the token); the default (false) drops it,
# because the paper builds tokens from patch, spatial and temporal embeddings only and four of
# the six checkpoint formats have no class token. Weights: as flow/chairs.yaml (MAE_st ViT-L/16).
#
# One change on top of the C+T setting (paper section 4.1, "Ablation Study": "under the same
# settings used for cross-dataset generalization"). Compose it AFTER the stage config, on both
# stages (given first, the stage's model block would reset it):
#   geovit fit --config configs/flow/chairs.yaml --config configs/ablations/cls_token.yaml
#   geovit fit --config configs/flow/things.yaml --config configs/ablations/cls_token.yaml
# plus the output-folder and init_from overrides that keep the pair apart from the default
# run (configs/README.md, "Ablations"); evaluate with configs/flow/eval_cross_dataset.yaml.
model:
  init_args:
    model:
      init_args:
        encoder:
          init_args: {cls_token: true}
