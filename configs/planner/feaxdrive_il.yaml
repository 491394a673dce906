# The FeaXDrive-IL planner on the synthetic benchmark (CPU-sized): x0 prediction, cosine
# schedule (T = 100), DDIM 80/60/40/20/0, DiT 4 x 4 x 128 with cross-attention to BEV tokens,
# adaptive curvature regulariser in training, drivable-area guidance on the last 3 DDIM steps.
# Shared by configs/il.yaml and the GRPO configs (GRPO loads the IL weights into this planner).
class_path: feax.planner.DiffusionPlanner
init_args:
  parameterisation: x0
  schedule: cosine
  num_train_timesteps: 100
  inference_timesteps: [80, 60, 40, 20, 0]
  normalization: datamodule   # the synthetic train split's own ranges (stored in the checkpoint)
  clamp_x0: true
  denoiser:
    class_path: DiTDenoiser
    init_args:
      width: 128
      depth: 4
      heads: 4
      mlp_ratio: 4.0
      norm: layernorm
      mlp: gelu
      cross_attention_every: 1
      token_dim: 128
  encoders:
    - class_path: BEVRasterEncoder
      init_args:
        in_channels: 9          # the nine DEFAULT_BEV_CHANNELS of feax.data.raster
        channels: [16, 32, 64]
        out_dim: 128
        token_grid: 4
  sampler:
    class_path: DDIMSampler
    init_args:
      eta: 0.0
  regularisers:
    # The paper's form (weight 0.01, min_speed_mps 0, max_excess null) makes training collapse on
    # this stop-heavy data: near-standstill predictions have centimetre steps whose curvature is
    # huge, and the term dominates the x0 loss (test PDMS 64.3, every plan violating). Ignoring
    # points below 1 m/s and capping the excess keeps the x0 quality (see docs/planner.md).
    - class_path: AdaptiveCurvatureRegulariser
      init_args:
        weight: 0.003
        min_speed_mps: 1.0
        max_excess: 1.0
  guidance:
    - class_path: DrivableAreaGuidance
      init_args:
        margin_m: 0.3
        temperature_m: 0.2
        trigger: near_boundary
  guidance_schedule:
    num_guided_steps: 3
    step_size: 0.05
    heading_scale: 0.1
    inner_iterations: 1
