# FeaXDrive-IL on the embedded synthetic benchmark, sized for a CPU (about 20 minutes):
# trajectory-centric x0 prediction + adaptive curvature regularisation (lambda 0.01) in
# training, drivable-area guidance on the last 3 of 5 DDIM steps at evaluation.
#   feax fit  --config configs/il.yaml
#   feax test --config configs/il.yaml --ckpt_path runs/il/version_0/checkpoints/last.ckpt
# Ablation rows: add --config configs/ablation/<row>.yaml (they override only what differs).
# Paper-size GPU variants: configs/paper/.
seed_everything: 0
trainer:
  accelerator: auto
  devices: 1
  max_epochs: 12
  gradient_clip_val: 1.0
  check_val_every_n_epoch: 3
  log_every_n_steps: 25
  num_sanity_val_steps: 0
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: il
  callbacks:
    # best by validation PDMS, plus last.ckpt for resuming
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/pdms
        mode: max
        save_last: true
        save_top_k: 1
        filename: "best-epoch{epoch:03d}-pdms{val/pdms:.4f}"
        auto_insert_metric_name: false
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args:
        logging_interval: step
model:
  class_path: feax.modules.ILModule
  init_args:
    lr: 3.0e-4
    weight_decay: 1.0e-4
    betas: [0.9, 0.95]
    warmup_steps: 200
    min_lr_ratio: 0.05
    ema_decay: null
    eval_num_samples: 1
    eval_seed: 0
    eval_guidance: true
    planner:
      class_path: feax.planner.DiffusionPlanner
      init_args:
        parameterisation: x0
        schedule: cosine
        num_train_timesteps: 100
        inference_timesteps: [80, 60, 40, 20, 0]
        normalization: datamodule   # the synthetic train split's own ranges (stored in the checkpoint)
        clamp_x0: true
        denoiser:
          class_path: DiTDenoiser
          init_args:
            width: 128
            depth: 4
            heads: 4
            mlp_ratio: 4.0
            norm: layernorm
            mlp: gelu
            cross_attention_every: 1
            token_dim: 128
        encoders:
          - class_path: BEVRasterEncoder
            init_args:
              in_channels: 9          # the nine DEFAULT_BEV_CHANNELS of feax.data.raster
              channels: [16, 32, 64]
              out_dim: 128
              token_grid: 4
        sampler:
          class_path: DDIMSampler
          init_args:
            eta: 0.0
        regularisers:
          - class_path: AdaptiveCurvatureRegulariser
            init_args:
              weight: 0.01
        guidance:
          - class_path: DrivableAreaGuidance
            init_args:
              margin_m: 0.3
              temperature_m: 0.2
              trigger: near_boundary
        guidance_schedule:
          num_guided_steps: 3
          step_size: 0.05
          heading_scale: 0.1
          inner_iterations: 1
data:
  class_path: feax.data.datamodule.SceneDataModule
  init_args:
    generate: true          # generates the synthetic benchmark on first use
    batch_size: 32
    eval_batch_size: 64
    num_workers: 0
    bev:                    # 64 x 64 at 1 m: 47 m ahead, 16 m behind, 31.5 m each side
      x_min: -16.0
      x_max: 47.0
      y_min: -31.5
      y_max: 31.5
      resolution_m: 1.0
