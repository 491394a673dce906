# Ablation row "noise-centric baseline": eps prediction, no curvature regulariser, no guidance.
# Use on top of the main recipe: feax fit --config configs/il.yaml --config configs/ablation/eps.yaml
trainer:
  logger:
    init_args: {name: ablation-eps}   # runs/ablation-eps/version_N
model:
  init_args:
    eval_guidance: false
    planner:
      init_args:
        parameterisation: eps
        regularisers: []
        guidance: []
