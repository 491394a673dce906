# A checkpoint on real scenes: the CommonRoad US-101 windows (NGSIM recordings, ODbL; see
# ../shared/data/real/ATTRIBUTION.md), converted once into scene files, then tested:
#   pip install -e ".[commonroad]"   # the converter needs shapely (the test extra has it)
#   feax convert commonroad ../shared/data/real/commonroad/*.xml --out data/real/commonroad
#   feax test --config configs/il.yaml --config configs/eval/real_commonroad.yaml --ckpt_path CKPT
# (55 scenes; the conversion is resumable, so running it again only checks the reports.) The
# folder holds scene files only, no train split and no manifest: the datamodule evaluates them as
# they are and the planner's normaliser comes from the checkpoint. Any other folder of converted
# scenes works the same way with --data.init_args.root=DIR.
data:
  init_args:
    root: data/real/commonroad
    generate: false
