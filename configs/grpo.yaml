# FeaXDrive FA-GRPO: feasibility-aware GRPO (PDMS training scorer + curvature feasibility reward).
# Post-trains the FeaXDrive-IL planner (run `feax fit --config configs/il.yaml` first) with GRPO on
# its stochastic DDIM chain (shared/specs/feaxdrive.md section 6; paper section 4.4).
#   feax fit  --config configs/grpo.yaml
#   feax test --config configs/grpo.yaml --ckpt_path runs/grpo/version_0/checkpoints/last.ckpt
# Plain GRPO (the paper's baseline): add --config configs/grpo_plain.yaml.
# GRPOModule's defaults are the paper's settings (G = 8, eta 1, step weights 0.6^(K-1-k) summed,
# lambda_BC 0.1, no KL, no PPO ratio, one update per group, lr 1e-5 cosine without warmup, clip
# 1.0); the sampling floors of the chains are the planner's DDIMSampler's (its defaults are the
# authors' values). Only what differs from the defaults is written here.
seed_everything: 0
trainer:
  devices: 1
  max_epochs: 1                 # paper: 1 epoch
  limit_train_batches: 150      # CPU budget (150 x 8 scenes x G = 8 chains); null for the full epoch
  log_every_n_steps: 5
  num_sanity_val_steps: 0       # no validation pass before training (it would sample with guidance: slow on a CPU)
  # no gradient_clip_val here: GRPO optimises manually (model.init_args.gradient_clip_val)
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: grpo
  callbacks:
    # last.ckpt only (one epoch, no validation metric to rank by): every N steps and at the
    # epoch end, so a killed run resumes (--ckpt_path last) at most N steps back
    - class_path: feax.checkpointing.LastCheckpoint
      init_args:
        every_n_train_steps: 10   # N
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args:
        logging_interval: step
model:
  class_path: feax.modules.GRPOModule
  init_args:
    rewards:
      # R_task: the authors' training scorer (EP 10, TTC 5, comfort 10 + curvature comfort check)
      - class_path: PDMSReward   # its defaults: weight 1, EP 10, TTC 5, comfort 10, curvature comfort on
      # R_fea: curvature feasibility of the planned poses (lambda_fea; the paper gives no value,
      # the authors' code uses the comfort check alone, i.e. weight 0 here)
      - class_path: CurvatureFeasibilityReward
        init_args:
          weight: 0.2
          mode: binary
    planner: planner/feaxdrive_il.yaml     # the IL run's planner: its weights are loaded into it
data:
  class_path: feax.data.datamodule.SceneDataModule
  init_args:
    batch_size: 8               # scenes per step (x G chains)
# The synthetic benchmark's raster and evaluation batch, shared with configs/il.yaml. A file's keys
# apply in order, so this line comes last: its data block merges into the one above.
config: data/synthetic.yaml

