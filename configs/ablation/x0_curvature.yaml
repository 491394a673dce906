# Ablation row "+ curvature regularisation": x0 + adaptive curvature regulariser, no guidance.
# feax fit --config configs/il.yaml --config configs/ablation/x0_curvature.yaml
trainer:
  logger:
    init_args: {name: ablation-x0-curvature}   # runs/ablation-x0-curvature/version_N
model:
  init_args:
    eval_guidance: false
    planner:
      init_args:
        guidance: []
