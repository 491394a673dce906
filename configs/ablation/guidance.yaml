# Ablation row "+ drivable-area guidance" (= FeaXDrive-IL, configs/il.yaml itself): the
# x0 + curvature model evaluated with DrivableAreaGuidance on the last 3 of 5 DDIM steps.
# Training is the same as x0_curvature.yaml's (validation sampling draws from per-scene
# generators, not the global RNG, so the same seed gives the same weights).
#   feax fit --config configs/il.yaml --config configs/ablation/guidance.yaml
# Note: `feax test --ckpt_path X` restores the model hyperparameters stored in X over the
# YAML (LightningCLI behaviour), so testing an x0_curvature checkpoint with guidance needs the
# model built from this YAML and only the weights loaded (see docs/planner.md, "Ablation").
trainer:
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args: {save_dir: runs, name: ablation-guidance}
model:
  init_args:
    eval_guidance: true
