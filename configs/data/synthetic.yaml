# The embedded synthetic benchmark (generated under the data root on first use), shared by
# configs/il.yaml and the GRPO configs through `config: data/synthetic.yaml` (an overlay: keys
# after that line win). Differs from SceneDataModule's defaults only in:
data:
  class_path: feax.data.datamodule.SceneDataModule
  init_args:
    eval_batch_size: 64     # evaluation holds no gradients: twice the IL training batch
    bev:                    # 64 x 64 at 1 m (the raster default is 128 x 128 at 0.5 m): CPU-sized
      x_min: -16.0          # 16 m behind, 47 m ahead, 31.5 m each side
      x_max: 47.0
      y_min: -31.5
      y_max: 31.5
      resolution_m: 1.0
