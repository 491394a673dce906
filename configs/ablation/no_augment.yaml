# Ablation row "without augmentation": il.yaml as it trained before 2026-12-23, on the generated
# scenes as they are. The tables of docs/planner.md measured before that date are this row (with
# the guidance of their time). il.yaml's augmentation is what took the default planner from 68.2
# to 79.9 PDMS on the real CommonRoad windows (docs/synthetic.md, "Transfer").
# feax fit --config configs/il.yaml --config configs/ablation/no_augment.yaml
trainer:
  logger:
    init_args: {name: ablation-no-augment}   # runs/ablation-no-augment/version_N
data:
  init_args:
    augment: null
