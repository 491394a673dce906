# FeaXDrive-IL on the embedded synthetic benchmark, sized for a CPU (about 14 minutes from an
# empty data cache on 2 quiet cores, generation included; README "Set up"): trajectory-centric x0
# prediction + adaptive curvature regularisation (weight 0.003, masked below 1 m/s and capped;
# see planner/feaxdrive_il.yaml) and scene augmentation (below) in training; at evaluation
# drivable-area guidance on the last 3 of 5 DDIM steps, and feax's collision and comfort guidance
# (jointly, against constant-velocity forecasts, with TTC look-aheads, on the states the scorer's
# tracker reaches from the plan) and curvature guidance (also at a stop), none in the paper.
#   feax fit  --config configs/il.yaml
#   feax test --config configs/il.yaml --ckpt_path runs/il/version_0/checkpoints/last.ckpt
# Ablation rows: add --config configs/ablation/<row>.yaml (they override only what differs);
# this file itself is the last row (+ drivable-area, collision and curvature guidance; ablation/paper_guidance.yaml:
# the paper's drivable-area-only row; ablation/no_collision_guidance.yaml: without collision guidance;
# ablation/planned_collision_guidance.yaml: collision guidance on the planned poses, as in session 6).
# Paper-size GPU variants: configs/paper/.
# Only what differs from the defaults of Lightning's Trainer and of each class is written here.
seed_everything: 0
trainer:
  devices: 1                    # one process even where more devices are visible (configs/paper/ uses DDP)
  max_epochs: 12                # CPU budget
  gradient_clip_val: 1.0        # the paper's clip
  check_val_every_n_epoch: 3    # validation samples every plan (with guidance): costly on a CPU
  log_every_n_steps: 25         # 250 steps per epoch (8,000 train scenes / batch 32): 10 points per epoch
  num_sanity_val_steps: 0       # no validation pass before training (it would sample with guidance: slow on a CPU)
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger   # no TensorBoard dependency
    init_args:
      save_dir: runs
      name: il
  callbacks:
    # best by validation PDMS (last.ckpt is LastCheckpoint's: this one writes it only beside a new best)
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/pdms
        mode: max
        filename: "best-epoch{epoch:03d}-pdms{val/pdms:.4f}"
        auto_insert_metric_name: false   # "val/pdms=" would put a "/" in the file name
    # last.ckpt, the true last state (for resuming and for the GRPO stage): every N steps and at
    # every epoch end, so a killed run resumes (--ckpt_path last) at most N steps back
    - class_path: feax.checkpointing.LastCheckpoint
      init_args:
        every_n_train_steps: 50   # N: a fifth of an epoch here
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args:
        logging_interval: step
    # feax test: per-scene CSV, summary tables (Markdown + JSON), worst-scene BEV renders, plots
    - class_path: feax.evaluation.ResultsWriter
    # validation: a few BEV pictures of the plans to the logger
    - class_path: feax.evaluation.BEVImageLogger
model:
  class_path: feax.modules.ILModule
  init_args:
    # paper 1e-4 at batch 128 for 100 epochs (configs/paper/il.yaml); higher for 12 CPU epochs.
    # 6e-4 against 3e-4 (ablation/lr_3e-4.yaml), training seeds 0 / 1: test 87.47 / 84.21 against
    # 86.05 / 80.68, real CommonRoad windows 84.36 / 82.20 against 79.94 / 77.81 (docs/planner.md)
    lr: 6.0e-4
    warmup_steps: 200
    min_lr_ratio: 0.05          # cosine decays to 5 % of lr (configs/paper/il.yaml: to 0)
    planner: planner/feaxdrive_il.yaml   # shared with the GRPO stage
data:
  class_path: feax.data.datamodule.SceneDataModule
  init_args:
    # Training-scene augmentation (feax.data.augment.SceneAugmentation, the fit split only): the
    # perturbations real scenes have and generated ones lack. Rotation (a t0 heading a few degrees
    # off the direction of travel, +-3 deg), map offset (localisation noise, +-0.5 / 0.3 m),
    # lateral scale (lane-width jitter, +-8 %), dropped off-route lanes (10 %), t0 acceleration
    # noise (0.7 / 0.4 m/s^2). Measured: test 83.68 -> 86.05 PDMS, real CommonRoad windows
    # 68.15 -> 79.94 (DAC 96.4 -> 100); ablation/no_augment.yaml trains without it
    # (docs/synthetic.md, "Transfer"). The values are SceneAugmentation's defaults.
    augment: {}
# the synthetic benchmark's datamodule, shared with the GRPO configs. A file's keys apply in
# order, so this line comes last: its data block merges into the one above.
config: data/synthetic.yaml
