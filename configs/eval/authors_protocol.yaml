# The FeaXDrive authors' evaluation protocol (shared/specs/feaxdrive.md section 4): stochastic
# DDIM with eta = 1 at test time, sigma floored at 1e-4 (normalised units) and the noise clipped
# to +-1 standard deviation, from a fixed seed (x_T and every step's noise are drawn per scene
# from (eval_seed, token), so results do not depend on batching). Every final pose then carries
# up to ~3 mm of jitter, which the faithful curvature definition counts on near-standing plans.
# The default protocol (no overlay) stays deterministic DDIM (eta = 0). Training and GRPO
# rollouts are unaffected (their sampler settings are not touched). Works for ILModule and
# GRPOModule checkpoints alike:
#   feax test --config configs/il.yaml --config configs/eval/authors_protocol.yaml --ckpt_path CKPT
model:
  init_args:
    eval_eta: 1.0
    eval_sigma_min: 1.0e-4
    eval_noise_clip: 1.0
    eval_seed: 0
