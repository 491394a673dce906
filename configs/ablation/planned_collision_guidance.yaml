# The shipped planner with session 6's collision guidance: the cost on the planned poses (2 Hz)
# with the "near" trigger, instead of on the states the scorer's tracker reaches from them.
# feax test --config configs/il.yaml --config configs/ablation/planned_collision_guidance.yaml --ckpt_path ...
# (a test-time row: training is the same as il.yaml's; guidance acts only while sampling)
trainer:
  logger:
    init_args: {name: ablation-planned-collision-guidance}   # runs/ablation-planned-collision-guidance/version_N
model:
  init_args:
    planner:
      init_args:
        guidance:
          - class_path: DrivableAreaGuidance
            init_args:
              schedule: {num_guided_steps: 3, inner_iterations: 5}
          - class_path: CollisionGuidance
            init_args:
              forecast: constant_velocity
              lookahead_s: [0.3, 0.6, 0.9]
              tracked: false   # set back explicitly: a list item of the same class merges into il.yaml's
              trigger: near
              schedule: {num_guided_steps: 3, inner_iterations: 5}
          - class_path: DrivableAreaGuidance
            init_args:
              schedule: {num_guided_steps: 1, inner_iterations: 5}
          - class_path: CurvatureGuidance
            init_args:
              schedule: {num_guided_steps: 1, step_size: 0.01, inner_iterations: 60}
