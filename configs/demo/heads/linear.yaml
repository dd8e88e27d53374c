# Demo ablation: the paper's "1 (linear)" decoder on the demo's tiny ViT (one linear layer per
# patch, one step). Compose after the demo config:
#   geovit fit --config configs/demo/flow_synthetic.yaml --config configs/demo/heads/linear.yaml
model:
  init_args:
    model:
      init_args:
        iters: 1
        head:
          class_path: geovit.heads.LinearHead
          init_args: {in_channels: 64, out_channels: 2, factor: 8}
