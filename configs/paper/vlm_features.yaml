# The paper's conditioning: frozen InternVL3-2B hidden states (1536 wide), precomputed into a
# FeatureStore (`feax cache-features`), projected to the DiT width by CachedFeatureEncoder;
# NAVSIM normalisation constants. Use with a NAVSIM-converted dataset:
#   feax fit --config configs/il.yaml --config configs/paper/il.yaml --config configs/paper/vlm_features.yaml \
#     --data.init_args.root /data/navsim-scenes --data.init_args.features_dir /data/internvl3-features
model:
  init_args:
    planner:
      init_args:
        normalization: navsim
        encoders:
          - class_path: CachedFeatureEncoder
            init_args:
              in_dim: 1536
              out_dim: 384
data:
  init_args:
    generate: false
    bev: null
