# The FeaXDrive authors' evaluation protocol (shared/specs/feaxdrive.md section 4): stochastic
# DDIM with eta = 1 at test time, sigma floored at 1e-4 (normalised units) and the noise clipped
# to +-1 standard deviation, from a fixed seed. Every final pose then carries up to ~3 mm of
# jitter, which the faithful curvature definition counts on near-standing plans.
# The default protocol (no overlay) stays deterministic DDIM (eta = 0).
#   feax test --config configs/il.yaml --config configs/eval/authors_protocol.yaml --ckpt_path CKPT
seed_everything: 0
model:
  init_args:
    eval_eta: 1.0
    eval_seed: 0
    planner:
      init_args:
        sampler:
          class_path: DDIMSampler
          init_args:
            eta: 0.0              # training / default sampling stays deterministic; eval_eta = 1 above
            sigma_min_sample: 1.0e-4
            noise_clip: 1.0
