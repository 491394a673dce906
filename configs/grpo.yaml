# FeaXDrive FA-GRPO: feasibility-aware GRPO (PDMS training scorer + curvature feasibility reward).
# Post-trains the FeaXDrive-IL planner (run `feax fit --config configs/il.yaml` first) with GRPO on
# its stochastic DDIM chain (shared/specs/feaxdrive.md section 6; paper section 4.4).
#   feax fit  --config configs/grpo.yaml
#   feax test --config configs/grpo.yaml --ckpt_path runs/grpo/version_0/checkpoints/last.ckpt
# The planner comes from configs/planner/feaxdrive_il.yaml, as in configs/il.yaml: the IL
# checkpoint's weights are loaded into it (policy and frozen reference).
seed_everything: 0
trainer:
  accelerator: auto
  devices: 1
  max_epochs: 1                 # paper: 1 epoch
  limit_train_batches: 150      # CPU budget (150 x 8 scenes x G = 8 chains); null for the full epoch
  log_every_n_steps: 5
  num_sanity_val_steps: 0
  inference_mode: false         # drivable-area guidance differentiates inside evaluation (no_grad is fine, inference mode is not)
  # no gradient_clip_val here: GRPO optimises manually (model.init_args.gradient_clip_val)
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: grpo
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
        save_top_k: 0
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args:
        logging_interval: step
model:
  class_path: feax.modules.GRPOModule
  init_args:
    il_checkpoint: runs/il/version_*/checkpoints/last.ckpt   # newest IL run
    il_weights: auto            # the EMA weights when the IL run kept them
    group_size: 8               # G chains per scene
    eta: 1.0                    # stochastic DDIM policy
    sigma_min_sample: 0.04
    sigma_min_log_prob: 0.1
    noise_clip: 5.0
    log_prob_clamp: [-5.0, 2.0]
    step_gamma: 0.6             # w_k = 0.6^(K-1-k)
    step_reduction: sum
    bc_weight: 0.1              # lambda_BC on chains of the frozen IL reference
    bc_samples: 1
    kl_weight: 0.0
    clip_ratio: null            # single update per group, no PPO ratio (paper)
    updates_per_group: 1
    rollout_guidance: false     # GRPO chains are the policy's own; guidance acts at evaluation
    gradient_clip_val: 1.0
    lr: 1.0e-5                  # paper: 1e-5, cosine, no warmup
    weight_decay: 1.0e-4
    betas: [0.9, 0.95]
    warmup_steps: 0
    min_lr_ratio: 0.0
    eval_num_samples: 1
    eval_seed: 0
    eval_guidance: true         # evaluated like FeaXDrive-IL (drivable-area guidance on)
    rewards:
      # R_task: the authors' training scorer (EP 10, TTC 5, comfort 10 + curvature comfort check)
      - class_path: PDMSReward
        init_args:
          weight: 1.0
          ep_weight: 10.0
          ttc_weight: 5.0
          comfort_weight: 10.0
          curvature_comfort: true
      # R_fea: curvature feasibility of the planned poses (lambda_fea; the paper gives no value,
      # the authors' code uses the comfort check alone, i.e. weight 0 here)
      - class_path: CurvatureFeasibilityReward
        init_args:
          weight: 0.2
          mode: binary
    planner: planner/feaxdrive_il.yaml   # shared with the other stage
data:
  class_path: feax.data.datamodule.SceneDataModule
  init_args:
    generate: true          # generates the synthetic benchmark on first use
    batch_size: 8             # scenes per step (x G chains)
    eval_batch_size: 64
    num_workers: 0
    bev:                    # 64 x 64 at 1 m: 47 m ahead, 16 m behind, 31.5 m each side
      x_min: -16.0
      x_max: 47.0
      y_min: -31.5
      y_max: 31.5
      resolution_m: 1.0
