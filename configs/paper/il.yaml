# Paper-size FeaXDrive-IL for GPUs: DiT 16 layers x 8 heads x 384 wide with RMSNorm + SwiGLU,
# bf16 mixed precision, DDP over 4 GPUs, per-GPU batch 32 (total 128), 100 epochs, AdamW
# lr 1e-4 / wd 1e-4 / betas (0.9, 0.95), warmup-cosine, grad clip 1.0 (feaxdrive.md section 3).
# An overlay of configs/il.yaml: only what differs from it is written here (weight decay, betas,
# grad clip and batch size are il.yaml's already).
# On the synthetic benchmark with the BEV encoder:
#   feax fit --config configs/il.yaml --config configs/paper/il.yaml
# With cached InternVL3-2B features add configs/paper/vlm_features.yaml.
trainer:
  accelerator: gpu
  devices: 4
  strategy: ddp
  precision: bf16-mixed
  max_epochs: 100
  check_val_every_n_epoch: 5
  logger:
    init_args: {name: paper-il}
model:
  init_args:
    lr: 1.0e-4
    warmup_steps: 1000
    min_lr_ratio: 0.0
    planner:
      init_args:
        denoiser:
          class_path: DiTDenoiser
          init_args:
            width: 384
            depth: 16
            heads: 8
            norm: rmsnorm
            mlp: swiglu
            token_dim: 384
        encoders:
          - class_path: BEVRasterEncoder
            init_args:
              in_channels: 9
              channels: [32, 64, 128, 256]
              out_dim: 384
              token_grid: 8         # the encoder's default, set back from il.yaml's 4 (list items merge)
data:
  init_args:
    num_workers: 8          # per GPU process; the batch (32 per GPU) is il.yaml's
    bev:                    # 128 x 128 at 0.5 m (the raster default)
      x_min: -16.0
      x_max: 47.5
      y_min: -31.75
      y_max: 31.75
      resolution_m: 0.5
