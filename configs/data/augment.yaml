# Training-scene augmentation (feax.data.augment.SceneAugmentation), an overlay of configs/il.yaml:
#   feax fit --config configs/il.yaml --config configs/data/augment.yaml
# rotation (heading noise, +-3 deg), map offset (localisation noise, +-0.5 / 0.3 m), lateral scale
# (lane-width jitter, +-8 %), dropped off-route lanes (10 %), t0 acceleration noise (0.7 / 0.4 m/s^2);
# the fit split only. Measured effect: docs/synthetic.md, "Transfer to real scenes".
data:
  init_args:
    augment:
      rotation_p: 0.5
      rotation_deg: 3.0
      offset_p: 0.5
      offset_m: [0.5, 0.3]
      lateral_scale_p: 0.5
      lateral_scale: 0.08
      drop_lanes_p: 0.1
      accel_noise_p: 0.5
      accel_noise_mps2: [0.7, 0.4]
