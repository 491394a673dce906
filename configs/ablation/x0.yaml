# Ablation row "+ x0 prediction": trajectory-centric, no curvature regulariser, no guidance.
# feax fit --config configs/il.yaml --config configs/ablation/x0.yaml
trainer:
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args: {save_dir: runs, name: ablation-x0}
model:
  init_args:
    eval_guidance: false
    planner:
      init_args:
        regularisers: []
        guidance: []
