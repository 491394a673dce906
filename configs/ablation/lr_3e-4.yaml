# The learning rate il.yaml had until 2026-12-23 (session 5), and every trained row of
# docs/planner.md and docs/synthetic.md measured before then: 3e-4 instead of 6e-4.
# feax fit --config configs/il.yaml --config configs/ablation/lr_3e-4.yaml
trainer:
  logger:
    init_args: {name: ablation-lr-3e-4}   # runs/ablation-lr-3e-4/version_N
model:
  init_args:
    lr: 3.0e-4
