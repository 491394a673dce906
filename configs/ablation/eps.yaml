# Ablation row "noise-centric baseline": eps prediction, no curvature regulariser, no guidance.
# Use on top of the main recipe: feax fit --config configs/il.yaml --config configs/ablation/eps.yaml
trainer:
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args: {save_dir: runs, name: ablation-eps}
model:
  init_args:
    eval_guidance: false
    planner:
      init_args:
        parameterisation: eps
        regularisers: []
        guidance: []
