# FA-GRPO with the feax-lanekeep plugin's components, by short name (pip install -e plugins/feax-lanekeep):
#   feax fit --config configs/grpo.yaml --config plugins/feax-lanekeep/configs/grpo_lanekeep.yaml
# ProgressComfortReward joins the rewards (logged as train/reward/ProgressComfortReward/...);
# LaneCentreGuidance joins the drivable-area guidance and, with rollout_guidance, shapes the GRPO
# chains too (its cost on the final plans is logged as val/guidance_cost/LaneCentreGuidance).
trainer:
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args: {save_dir: runs, name: grpo_lanekeep}
model:
  init_args:
    rollout_guidance: true
    rewards:
      - class_path: PDMSReward
        init_args: {weight: 1.0, ep_weight: 10.0, ttc_weight: 5.0, comfort_weight: 10.0, curvature_comfort: true}
      - class_path: CurvatureFeasibilityReward
        init_args: {weight: 0.2, mode: binary}
      - class_path: ProgressComfortReward
        init_args: {weight: 0.5, jerk_limit: 4.13, comfort_weight: 0.5}
    planner:
      init_args:
        guidance:
          - class_path: DrivableAreaGuidance
            init_args: {margin_m: 0.3, temperature_m: 0.2, trigger: near_boundary}
          - class_path: LaneCentreGuidance
            init_args: {weight: 0.5, tolerance_m: 0.5}
