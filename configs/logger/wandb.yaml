# Weights & Biases, offline by default (runs land in ./wandb; `wandb sync` uploads them later).
# After `wandb login`, override with --trainer.logger.init_args.offline=false to log online.
# feax fit --config configs/il.yaml --config configs/logger/wandb.yaml
trainer:
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: feax
      name: il
      save_dir: runs
      offline: true
      log_model: false
