# FeaXDrive-IL on converted NAVSIM scenes, with the paper's NAVSIM normalisation constants
# (navtrain: x in [-1.57, 65.17] m, y in [-19.68, 22.32] m, heading in [-1.67, 1.86] rad;
# feaxdrive.md section 1). An overlay of configs/il.yaml:
#   feax fit  --config configs/il.yaml --config configs/navsim/il.yaml --data.init_args.root data/navsim-scenes
#   feax test --config configs/il.yaml --config configs/navsim/il.yaml --data.init_args.root data/navsim-scenes --ckpt_path ...
# Expected layout under root (see docs/data.md; each folder filled by `feax convert navsim`):
#   train/*.npz   navtrain  (--logs navsim_logs/trainval --scene-filter navtrain.yaml)
#   val/*.npz     a held-out part of navtrain (e.g. a filter with some log_names)
#   test/*.npz    navtest   (--logs navsim_logs/test --scene-filter navtest.yaml)
# With cached VLM features add --config configs/paper/vlm_features.yaml and
# --data.init_args.features_dir <feax cache-features --out folder>.
trainer:
  logger:
    init_args: {name: navsim_il}
model:
  init_args:
    planner:
      init_args:
        normalization: navsim
data:
  init_args:
    root: data/navsim-scenes
    generate: false          # real data: never generate the synthetic benchmark here
    verify_checksums: false  # converted folders have no manifest
    bev:                     # NAVSIM experts reach 65 m in 4 s: look further ahead than il.yaml (47 m)
      x_max: 79.0
