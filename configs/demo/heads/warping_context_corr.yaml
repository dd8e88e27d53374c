# Demo ablation: the image-warping refinement head with the earlier, RAFT-style GRU inputs
# (inputs: context_corr): a constant context from the step-1 features, and a motion encoder that
# also runs RAFT's correlation branch on each step's source features. Same ViT, 4 steps, same
# budget as heads/warping.yaml. Compose after the demo config:
#   geovit fit --config configs/demo/flow_synthetic.yaml \
#     --config configs/demo/heads/warping_context_corr.yaml
model:
  init_args:
    model:
      init_args:
        iters: 4
        head:
          class_path: geovit.heads.RefinementHead
          init_args: {in_channels: 64, out_channels: 2, factor: 8, inputs: context_corr}
