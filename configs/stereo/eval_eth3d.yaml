# Stereo evaluation on ETH3D two-view train (bad 1.0 / 2.0 / 4.0, EPE), all pixels and
# non-occluded pixels, tiled with stride 224 (tile = the stage-2 crop 416x640); the 20 test
# scenes are the predict set for `geovit predict` / `geovit submit --benchmark eth3d` (paper,
# section 4.2 and Table 5, test bad 1.16 / 0.19 / 0.03; REFERENCE.md section 1, Stereo).
# Composed on the stage config that defines the model:
#
#   geovit test --config configs/stereo/mix.yaml --config configs/stereo/eval_eth3d.yaml
#
# Evaluates outputs/stereo/mix/checkpoints/last.ckpt (init_from; override it for another run).
# Writes into the stage's run folder, outputs/stereo/mix/eval/<command>_<stamp>/ (metrics.csv,
# config.yaml, pictures; predict: predictions/).
model:
  init_args:
    pretrained: null
    init_from: outputs/stereo/mix/checkpoints/last.ckpt
    tile_size: [416, 640]
    tile_stride: 224
    tile_weighting: gaussian
data:
  class_path: datamodules.StereoDataModule
  init_args:
    train: null
    eval_batch_size: 1
    val: &eth3d_train
      eth3d:
        class_path: datamodules.datasets.eth3d.ETH3DStereo
        init_args: {root: $GEOVIT_DATA/ETH3D, split: train, mask: all}
      eth3d_noc:
        class_path: datamodules.datasets.eth3d.ETH3DStereo
        init_args: {root: $GEOVIT_DATA/ETH3D, split: train, mask: noc}
    test: *eth3d_train
    predict:
      eth3d_test:
        class_path: datamodules.datasets.eth3d.ETH3DStereo
        init_args: {root: $GEOVIT_DATA/ETH3D, split: test}
