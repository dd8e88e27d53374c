# MAE_st ViT-L/16 pretraining on Kinetics-400, 8 GPUs (one node):
#   geovit pretrain --config configs/pretrain/mae_st_k400_vitl.yaml
# (with $GEOVIT_DATA/kinetics400 holding train/ and val/ class folders of videos).
# Sources of the numbers: "PRETRAIN.md" = facebookresearch/mae_st PRETRAIN.md's ViT-L command;
# "main_pretrain.py" = that repository's argument defaults (used where PRETRAIN.md is silent);
# "models_mae.py" = mae_vit_large_patch16. Writes RUN/pretrained/encoder.pyth
# (RUN = outputs/pretrain/mae_st_k400_vitl) in MAE_st's released layout.
#
# Batch: PRETRAIN.md runs --batch_size 2 videos per GPU with --repeat_aug 4 clips per video,
# i.e. 8 clips per GPU per step; on 64 GPUs that is 512 clips. Here 8 GPUs x 8 clips x
# accumulate_grad_batches 8 = the same 512 clips per optimiser step.
# Rate: main_pretrain.py sets lr = blr * eff_batch_size / 256 with eff_batch_size =
# batch_size * accum_iter * world_size, which counts videos, not repeated clips:
# 1.6e-3 (PRETRAIN.md --blr) * (2 * 8 * 8) / 256 = 8.0e-4.
# Not reproduced: mae_st's Kinetics loader first rescales the short side to a random 256-320 px (train_jitter_scales); the data
# module's random resized crop (area 0.5-1, aspect 0.75-1.33, main_pretrain.py's
# jitter_scales_relative / jitter_aspect_relative) works on the decoded frames directly.
seed_everything: 0  # main_pretrain.py --seed 0
trainer:
  accelerator: gpu
  devices: 8
  num_nodes: 1
  strategy: ddp
  # mae_st trains in fp32 (main_pretrain.py --fp32, default True): give --trainer.precision
  # 32-true to match it exactly; auto (GeoViT's convention) picks bf16-mixed on A100/H100
  precision: auto
  max_epochs: 100  # PRETRAIN.md --epochs 100 (each epoch: repeat 4 clips of every video)
  accumulate_grad_batches: 8  # 8 GPUs x 8 clips x 8 = 512 clips per step (see above)
  gradient_clip_val: 0.02  # PRETRAIN.md --clip_grad 0.02
  log_every_n_steps: 20  # engine_pretrain.py print_freq 20
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: outputs/pretrain, name: mae_st_k400_vitl}
checkpoint:
  every_n_train_steps: 500
  monitor: null
model:
  class_path: geovit.tasks.PretrainTask
  init_args:
    frames: 16  # PRETRAIN.md --num_frames 16
    tubelet: 2  # PRETRAIN.md --t_patch_size 2
    mask_ratio: 0.9  # PRETRAIN.md --mask_ratio 0.9
    decoder_embed_dim: 512  # PRETRAIN.md --decoder_embed_dim 512
    decoder_depth: 4  # PRETRAIN.md --decoder_depth 4
    decoder_num_heads: 16  # main_pretrain.py --decoder_num_heads 16
    norm_pix_loss: true  # PRETRAIN.md --norm_pix_loss
    pred_frames: 8  # PRETRAIN.md --pred_t_dim 8: 8 of the 16 frames predicted, one per tubelet
    lr: 8.0e-4  # 1.6e-3 * 128 / 256 (see above)
    min_lr: 0.0  # main_pretrain.py --min_lr 0
    weight_decay: 0.05  # main_pretrain.py --weight_decay 0.05 (none on biases / 1-D weights)
    betas: [0.9, 0.95]  # main_pretrain.py (beta None -> (0.9, 0.95))
    warmup: 0.05  # PRETRAIN.md --warmup_epochs 5 of 100 (launch_fb_flow.sh uses 20)
    picture_every_n_steps: 1000
    export_every_n_steps: 5000
    encoder:
      class_path: geovit.backbones.VideoViT
      init_args:  # models_mae.py mae_vit_large_patch16
        embed_dim: 1024
        depth: 24
        num_heads: 16
        patch_size: 16
        pretrain_grid: [14, 14]  # main_pretrain.py --input_size 224
        cls_token: true  # main_pretrain.py --cls_embed (default True)
        pixel_mean: [0.45, 0.45, 0.45]  # mae_st's Kinetics normalisation
        pixel_std: [0.225, 0.225, 0.225]
data:
  class_path: datamodules.VideoPretrainDataModule
  init_args:
    source: $GEOVIT_DATA/kinetics400
    layout: kinetics
    frames: 16  # PRETRAIN.md --num_frames 16
    stride: 4  # PRETRAIN.md --sampling_rate 4
    size: [224, 224]  # main_pretrain.py --input_size 224
    repeat: 4  # PRETRAIN.md --repeat_aug 4: four clips (own start and crop) per video per epoch
    batch_size: 8  # clips per GPU = PRETRAIN.md's 2 videos x repeat_aug 4
    num_workers: 14  # PRETRAIN.md --num_workers 14
    pin_memory: true  # PRETRAIN.md --pin_mem
