# The longer FeaXDrive-IL recipe (issue 16): three times the training scenes (24,000 instead of
# 8,000; the first 8,000 are the default run's, the val / test splits are the same scenes) for the
# same 12 epochs, i.e. 9,000 steps instead of 3,000, with validation after every epoch for the
# learning curve (docs/planner.md, "The long recipe, measured"). With il.yaml's scene augmentation
# (2026-12-23, data already generated, other jobs on the cores for its first 10 minutes; about
# 5 minutes more on an empty folder): 34:11 wall, 3,074 CPU-s;
# test PDMS 88.22 (91.52 with candidate selection of 8), real CommonRoad windows 83.28 (DAC 100),
# against the default recipe's 86.05 / 79.94. Before augmentation: test 88.77, real 70.56.
# All measured at lr 3e-4, which this recipe keeps (il.yaml trains at 6e-4 since session 5; the
# long recipe was not re-run at 6e-4).
#   feax fit --config configs/il.yaml --config configs/il_long.yaml
trainer:
  check_val_every_n_epoch: 1    # the learning curve: val PDMS per epoch
  logger:
    init_args: {name: il_long}  # runs/il_long/version_N
data:
  init_args:
    root: ~/.cache/feax/synthetic-v4-train24k   # not the default folder: it holds 8,000 train scenes
    train_size: 24000
model:
  init_args:
    lr: 3.0e-4                  # the rate its figures were measured with (il.yaml: 6e-4)
