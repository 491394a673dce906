# Ablation row "+ guidance" as the paper has it (FeaXDrive-IL): the shipped planner with
# drivable-area guidance only, without feax's curvature guidance (not in the paper).
# feax test --config configs/il.yaml --config configs/ablation/paper_guidance.yaml --ckpt_path ...
# (a test-time row: training is the same as il.yaml's; guidance acts only while sampling)
trainer:
  logger:
    init_args: {name: ablation-paper-guidance}   # runs/ablation-paper-guidance/version_N
model:
  init_args:
    planner:
      init_args:
        guidance:
          - class_path: DrivableAreaGuidance
