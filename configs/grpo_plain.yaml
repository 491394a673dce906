# Plain GRPO (PDMS reward only), the baseline of the paper's post-training table (GRPO vs
# FA-GRPO). An overlay of configs/grpo.yaml that changes only the rewards and the run name:
#   feax fit  --config configs/grpo.yaml --config configs/grpo_plain.yaml
#   feax test --config configs/grpo.yaml --config configs/grpo_plain.yaml --ckpt_path runs/grpo_plain/version_0/checkpoints/last.ckpt
trainer:
  logger:
    init_args: {name: grpo_plain}   # runs/grpo_plain/version_N
model:
  init_args:
    rewards:
      # ReCogDrive's training scorer (EP 10, TTC 5, comfort 2), no curvature comfort check and no
      # feasibility term
      - class_path: PDMSReward
        init_args:
          comfort_weight: 2.0
          curvature_comfort: false
