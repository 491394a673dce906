# The FeaXDrive-IL planner on the synthetic benchmark (CPU-sized), shared by configs/il.yaml and
# the GRPO configs (GRPO loads the IL weights into this planner). Only what differs from the
# DiffusionPlanner defaults is written here; the defaults are the paper's recipe: x0 prediction,
# cosine schedule (T = 100), DDIM 80/60/40/20/0, x0 clamped to the normalised range, guidance on
# the last 3 DDIM steps (GuidanceSchedule()), and a DiT 4 x 4 x 128 (DiTDenoiser's defaults).
class_path: feax.planner.DiffusionPlanner
init_args:
  normalization: datamodule   # the synthetic train split's own ranges (stored in the checkpoint), not NAVSIM's
  denoiser:
    class_path: DiTDenoiser   # 4 layers x 4 heads x 128, cross-attention to the BEV tokens every layer
  encoders:
    - class_path: BEVRasterEncoder
      init_args:
        in_channels: 9          # the nine DEFAULT_BEV_CHANNELS of feax.data.raster
        channels: [16, 32, 64]  # CPU-sized (default [32, 64, 128])
        token_grid: 4           # 16 tokens per scene (default 8 x 8 = 64): CPU-sized
  sampler:
    # deterministic DDIM at evaluation (eta 0). It also owns GRPO's sampling floors
    # (sigma_min_sample 0.04, sigma_min_log_prob 0.1, noise_clip 5, log_prob_clamp (-5, 2): the
    # authors' values are its defaults); GRPOModule only sets the chains' eta.
    class_path: DDIMSampler
  regularisers:
    # The paper's form (weight 0.01, min_speed_mps 0, max_excess null) makes training collapse on
    # this stop-heavy data: near-standstill predictions have centimetre steps whose curvature is
    # huge, and the term dominates the x0 loss (test PDMS 59.6 against 82.6 for x0 at 12 epochs,
    # 99.6 % of the plans violating). Ignoring
    # points below 1 m/s and capping the excess keeps the x0 quality (see docs/planner.md).
    - class_path: AdaptiveCurvatureRegulariser
      init_args:
        weight: 0.003
        min_speed_mps: 1.0
        max_excess: 1.0
  # The schedule of the operators without one of their own (the paper's joint update: their
  # gradients summed before the per-sample normalisation): here collision and comfort guidance,
  # 5 gradient steps (instead of the paper's 1) on each of the last 3 sampler steps. On each
  # guided step this shared group runs first, then every operator with its own schedule in list
  # order (feax.guidance.update.guide_at_step).
  guidance_schedule: {num_guided_steps: 3, inner_iterations: 5}
  guidance:
    # Not in the paper: collision guidance against constant-velocity forecasts of the t0 objects
    # (what PDM-Closed and the forecast selector know; never the logged futures), with the PDM
    # score's TTC look-aheads (the ego box also moved forward by speed x 0.3 / 0.6 / 0.9 s).
    # `tracked`: on the states the scorer's LQR tracker reaches from the plan (10 Hz,
    # differentiated through the tracker), not on the planned poses: a plan clear of a car is
    # often tracked into it (the tracker lags a hard brake or swerve); `overlap`: only samples
    # whose tracked box meets an object move. On the default run's test split, seeds 0 / 1:
    # PDMS 87.47 / 84.21 without collision guidance, 89.78 / 87.66 on the planned poses (session
    # 6), 91.65 / 90.19 tracked (on its own schedule, after the drivable-area steps); NC 99.1 /
    # 98.7, TTC 97.4 / 95.8, comfort 92.5 / 89.5 (docs/planner.md, "Tracked collision guidance").
    # configs/ablation/no_collision_guidance.yaml is the planner without it,
    # configs/ablation/planned_collision_guidance.yaml session 6's.
    - class_path: CollisionGuidance
      init_args:
        forecast: constant_velocity
        lookahead_s: [0.3, 0.6, 0.9]
        tracked: true
        trigger: overlap
        schedule: null   # the shared schedule above, jointly with ComfortGuidance
    # Not in the paper: the scorer's comfort bounds on the same tracked states. The collision
    # guidance makes plans brake hard (test comfort 92.8 %, seed 0: 58 of the 72 failures a
    # tracked deceleration past -4.05 m/s^2); alone after it, comfort guidance undoes the
    # avoidance (val TTC 97.8 -> 94.8 %), jointly it keeps it: test comfort 96.6 / 96.7 %, PDMS
    # 92.37 / 91.51 (seeds 0 / 1; docs/planner.md, "Comfort guidance").
    - class_path: ComfortGuidance
    # margin 0.3 m, temperature 0.2 m, near-boundary trigger (its defaults). Not the paper's update:
    # its own schedule of 5 gradient steps (instead of 1) on each of the last 3 sampler steps, so
    # plans 1-2 m off the road come back (DA violations 0.9 -> 0.3 % on the default run's test
    # split, 9.1 -> 0 % on the real CommonRoad windows; docs/planner.md). The paper's shared
    # single step: configs/ablation/paper_guidance.yaml.
    - class_path: DrivableAreaGuidance
      init_args:
        schedule: {num_guided_steps: 3, inner_iterations: 5}
    # a last drivable-area pass on the last sampler step: collision guidance can push a plan off
    # the road (without it DA violations rose from 0.3 to 2.1 %)
    - class_path: DrivableAreaGuidance
      init_args:
        schedule: {num_guided_steps: 1, inner_iterations: 5}
    # Not in the paper: curvature guidance on every point (min_speed_mps 0) in small steps of
    # 0.0002 (at most 1 cm each here), before the pass below. The planner's poses near a stop
    # jitter by centimetres (x0 regressed on a 98 m x-range: 5 cm per 0.001); the paper's
    # (faithful) curvature flag counts the kinks. Bending them straight moves a plan 9 cm
    # (median of the moved plans) and lowers the faithful rate 29.5 -> 12.8 % / 32.6 -> 15.0 % on
    # the test split (training seeds 0 / 1), physical 0.3 -> 0.2 / 0.6 -> 0.3 %, PDMS +0.56 /
    # +0.42 (chosen on the val split; docs/planner.md, "Curvature guidance at a stop"). In steps
    # of 0.01 it bends slow plans into real turns instead (physical 5 %).
    - class_path: CurvatureGuidance
      init_args:
        min_speed_mps: 0.0
        schedule: {num_guided_steps: 1, step_size: 0.0002, inner_iterations: 200}
    # Not in the paper: the trained plans that break the curvature bound turn tighter than the
    # 6 m radius at 1-3 m/s; this bends them back under it on the last sampler step, with its own
    # small steps of 0.01 (physical rate 8.4 % -> 0.2 %, PDMS -0.4 on the default run without
    # collision guidance, ten steps; docs/planner.md). Sixty steps, since the collision guidance's
    # swerves break the bound more often (physical rate 1.2 % with ten, 0.3 % with sixty).
    # configs/ablation/paper_guidance.yaml is the paper's drivable-area-only row.
    - class_path: CurvatureGuidance
      init_args:
        schedule: {num_guided_steps: 1, step_size: 0.01, inner_iterations: 60}
