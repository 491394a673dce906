# Ablation row "vector scene tokens": il.yaml with the BEV raster encoder replaced by
# VectorSceneEncoder (one token per map piece, route piece and t0 agent; docs/planner.md,
# "Components"). Everything else, guidance included, as il.yaml ships it.
# feax fit --config configs/il.yaml --config configs/ablation/encoder_vector.yaml
trainer:
  logger:
    init_args: {name: ablation-encoder-vector}   # runs/ablation-encoder-vector/version_N
model:
  init_args:
    planner:
      init_args:
        encoders:
          - class_path: VectorSceneEncoder
