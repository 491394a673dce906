# The longer FeaXDrive-IL recipe (issue 16): three times the training scenes (24,000 instead of
# 8,000; the first 8,000 are the default run's, the val / test splits are the same scenes) for the
# same 12 epochs, i.e. 9,000 steps instead of 3,000, with validation after every epoch for the
# learning curve (docs/planner.md, "The long recipe, measured"): 30:26 wall, 2,869 CPU-s on the
# 2-core machine (2026-12-23), 5:14 of it generating its data once into its own folder; test
# PDMS 88.77 against the default recipe's 83.17 then. Measured before il.yaml trained with scene
# augmentation, which this recipe now inherits (not re-measured with it).
#   feax fit --config configs/il.yaml --config configs/il_long.yaml
trainer:
  check_val_every_n_epoch: 1    # the learning curve: val PDMS per epoch
  logger:
    init_args: {name: il_long}  # runs/il_long/version_N
data:
  init_args:
    root: ~/.cache/feax/synthetic-v4-train24k   # not the default folder: it holds 8,000 train scenes
    train_size: 24000
