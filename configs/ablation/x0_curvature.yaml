# Ablation row "+ curvature regularisation": x0 + adaptive curvature regulariser, no guidance.
# feax fit --config configs/il.yaml --config configs/ablation/x0_curvature.yaml
trainer:
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args: {save_dir: runs, name: ablation-x0-curvature}
model:
  init_args:
    eval_guidance: false
    planner:
      init_args:
        guidance: []
