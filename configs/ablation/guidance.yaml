# Ablation row "+ drivable-area guidance" (= FeaXDrive-IL, configs/il.yaml itself): the
# x0 + curvature model evaluated with guidance. Training is identical to x0_curvature.yaml, so
# this row can also test that row's checkpoint:
#   feax test --config configs/il.yaml --config configs/ablation/guidance.yaml --ckpt_path <x0_curvature ckpt>
trainer:
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args: {save_dir: runs, name: ablation-guidance}
model:
  init_args:
    eval_guidance: true
