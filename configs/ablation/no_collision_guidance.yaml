# The shipped planner without collision guidance (il.yaml's guidance before session 6):
# drivable-area guidance on its own 3 x 5 steps, then curvature guidance (ten steps of 0.01).
# feax test --config configs/il.yaml --config configs/ablation/no_collision_guidance.yaml --ckpt_path ...
# (a test-time row: training is the same as il.yaml's; guidance acts only while sampling)
trainer:
  logger:
    init_args: {name: ablation-no-collision-guidance}   # runs/ablation-no-collision-guidance/version_N
model:
  init_args:
    planner:
      init_args:
        guidance:
          - class_path: DrivableAreaGuidance
            init_args:
              schedule: {num_guided_steps: 3, inner_iterations: 5}
          - class_path: CurvatureGuidance
