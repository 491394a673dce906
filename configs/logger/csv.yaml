# Default logger: CSV files under runs/<name>/version_N/metrics.csv.
# feax fit --config configs/il.yaml --config configs/logger/csv.yaml
trainer:
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: il
