# Ablation row "raster + vector scene tokens": il.yaml's BEV raster encoder (16 tokens) and
# VectorSceneEncoder side by side, their tokens concatenated for the denoiser's cross-attention.
# Everything else, guidance included, as il.yaml ships it.
# feax fit --config configs/il.yaml --config configs/ablation/encoder_raster_vector.yaml
trainer:
  logger:
    init_args: {name: ablation-encoder-raster-vector}   # runs/ablation-encoder-raster-vector/version_N
model:
  init_args:
    planner:
      init_args:
        encoders:
          - class_path: BEVRasterEncoder
            init_args:
              in_channels: 9
              channels: [16, 32, 64]
              token_grid: 4
          - class_path: VectorSceneEncoder
