# Ablation row "+ x0 prediction": trajectory-centric, no curvature regulariser, no guidance.
# feax fit --config configs/il.yaml --config configs/ablation/x0.yaml
trainer:
  logger:
    init_args: {name: ablation-x0}   # runs/ablation-x0/version_N
model:
  init_args:
    eval_guidance: false
    planner:
      init_args:
        regularisers: []
        guidance: []
