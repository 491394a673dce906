# Ablation row "+ guidance" as the paper has it (FeaXDrive-IL): the shipped planner with
# drivable-area guidance only, under the planner's shared schedule (one gradient step on each of
# the last 3 sampler steps: the paper's update), without feax's curvature guidance and without
# the drivable-area operator's own 5-step schedule that il.yaml ships (neither is in the paper).
# feax test --config configs/il.yaml --config configs/ablation/paper_guidance.yaml --ckpt_path ...
# (a test-time row: training is the same as il.yaml's; guidance acts only while sampling)
trainer:
  logger:
    init_args: {name: ablation-paper-guidance}   # runs/ablation-paper-guidance/version_N
model:
  init_args:
    planner:
      init_args:
        guidance_schedule: null   # the planner's default GuidanceSchedule(): one step of up to 0.05 on each of the last 3
        guidance:
          - class_path: DrivableAreaGuidance
            init_args:
              schedule: null   # the planner's schedule, jointly (the paper's)
