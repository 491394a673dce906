# The longer FeaXDrive-IL recipe (issue 16): three times the training scenes (24,000 instead of
# 8,000; the first 8,000 are the default run's, the val / test splits are the same scenes) for the
# same 12 epochs, i.e. 9,000 steps instead of 3,000, with validation after every epoch for the
# learning curve (docs/planner.md, "The long recipe, measured"). With il.yaml's scene augmentation
# at lr 3e-4 (2026-12-23, data already generated, other jobs on the cores for its first 10
# minutes): 34:11 wall, 3,074 CPU-s; test PDMS 88.22 (91.52 with candidate selection of 8, 92.98
# of 64), real CommonRoad windows 83.28 (DAC 100). At il.yaml's lr 6e-4, which it inherits since
# session 6 (guidance of before session 6): 35:32 wall, 3,174 CPU-s; test 89.43 (NC 96.4, TTC
# 88.6), test-hard 86.55, real windows 81.47; with the guidance as shipped since session 6
# (collision guidance) test 90.53, and 93.98 with candidate selection of 8 (PDM-Closed 92.73)
# (docs/planner.md, "The long recipe at lr 6e-4").
#   feax fit --config configs/il.yaml --config configs/il_long.yaml
trainer:
  check_val_every_n_epoch: 1    # the learning curve: val PDMS per epoch
  logger:
    init_args: {name: il_long}  # runs/il_long/version_N
data:
  init_args:
    root: ~/.cache/feax/synthetic-v4-train24k   # not the default folder: it holds 8,000 train scenes
    train_size: 24000
