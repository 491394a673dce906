# Ablation row "+ curvature regularisation" in the paper's exact form (lambda 0.01 at every point,
# no speed mask, no cap), no guidance. On the synthetic benchmark this collapses training (see
# docs/planner.md); configs/ablation/x0_curvature.yaml uses the masked, capped form of il.yaml.
# feax fit --config configs/il.yaml --config configs/ablation/x0_curvature_paper.yaml
trainer:
  logger:
    init_args: {name: ablation-x0-curvature-paper}   # runs/ablation-x0-curvature-paper/version_N
model:
  init_args:
    eval_guidance: false
    planner:
      init_args:
        guidance: []
        regularisers:
          # the regulariser's defaults are the paper's form, but a list item of the same class merges
          # into il.yaml's (jsonargparse), so the values il.yaml changes are set back explicitly
          - class_path: AdaptiveCurvatureRegulariser
            init_args: {weight: 0.01, min_speed_mps: 0.0, max_excess: null}
