# Demo ablation: the paper's image-warping refinement head (ConvGRU, no cost volume) on the demo's
# tiny ViT, 4 steps, each re-encoding the warped target. The GRU's inputs are the paper's: this
# step's source features and the motion encoder of the previous estimate (inputs: paper, the
# default). Compose after the demo config:
#   geovit fit --config configs/demo/flow_synthetic.yaml --config configs/demo/heads/warping.yaml
model:
  init_args:
    model:
      init_args:
        iters: 4
        head:
          class_path: geovit.heads.RefinementHead
          init_args: {in_channels: 64, out_channels: 2, factor: 8, inputs: paper}
