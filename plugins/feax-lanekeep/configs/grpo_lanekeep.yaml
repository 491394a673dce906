# FA-GRPO with the feax-lanekeep plugin's components, by short name (pip install -e plugins/feax-lanekeep):
#   feax fit --config configs/grpo.yaml --config plugins/feax-lanekeep/configs/grpo_lanekeep.yaml
# ProgressComfortReward joins the rewards (logged as train/reward/ProgressComfortReward/...);
# LaneCentreGuidance joins the drivable-area guidance and, with rollout_guidance, shapes the GRPO
# chains too (its cost on the final plans is logged as val/guidance_cost/LaneCentreGuidance).
trainer:
  logger:
    init_args: {name: grpo_lanekeep}
model:
  init_args:
    rollout_guidance: true
    rewards:                 # a list replaces grpo.yaml's: its two rewards are restated, then the plugin's
      - class_path: PDMSReward
      - class_path: CurvatureFeasibilityReward
        init_args: {weight: 0.2, mode: binary}
      - class_path: ProgressComfortReward
        init_args: {weight: 0.5, jerk_limit: 4.13, comfort_weight: 0.5}
    planner:
      init_args:
        guidance:            # likewise: the drivable-area guidance of the shared planner, then the plugin's
          - class_path: DrivableAreaGuidance
          - class_path: LaneCentreGuidance
            init_args: {weight: 0.5, tolerance_m: 0.5}
