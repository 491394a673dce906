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
    # feax test: per-scene CSV, summary tables (Markdown + JSON), worst-scene BEV renders, plots
    - class_path: feax.evaluation.ResultsWriter
      init_args:
        num_worst: 8
    # validation: a few BEV pictures of the plans to the logger
    - class_path: feax.evaluation.BEVImageLogger
      init_args:
        num_scenes: 4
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
    planner: planner/feaxdrive_il.yaml   # shared with the other stage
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
