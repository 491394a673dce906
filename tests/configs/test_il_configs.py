"""A fast dev run of every IL config (main recipe, ablation rows, paper size, loggers) through `feax fit`.

The data is a handful of hand-built scenes written into tmp_path, so the configs' own synthetic
generation is not exercised here; everything else in each YAML is.
"""

import numpy as np
import pytest
import yaml

from feax.cli import main
from tests.helpers import CONFIGS, write_dataset
from tests.helpers import fit_args as _fit_args

ROWS = sorted(p.name for p in (CONFIGS / "ablation").glob("*.yaml"))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("il-data"), {"train": 8, "val": 4, "test": 4})


def fit_args(dataset, tmp_path, *configs, extra=()):
    return _fit_args(*configs, root=dataset, tmp_path=tmp_path, extra=extra)


def test_il_yaml_fast_dev_run(dataset, tmp_path):
    assert main(fit_args(dataset, tmp_path, "il.yaml")) == 0


@pytest.mark.parametrize("row", ROWS)
def test_ablation_rows_fast_dev_run(dataset, tmp_path, row):
    assert main(fit_args(dataset, tmp_path, "il.yaml", f"ablation/{row}")) == 0


@pytest.mark.parametrize("logger", ["csv.yaml", "wandb.yaml"])
def test_logger_configs(dataset, tmp_path, logger, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.chdir(tmp_path)  # the loggers write under ./runs
    assert main(fit_args(dataset, tmp_path, "il.yaml", f"logger/{logger}")) == 0


def test_ablation_rows_differ_only_where_the_row_differs(capsys):
    """Resolved configs: each row changes only parameterisation / regularisers / guidance (and its shared schedule) /
    eval_guidance / encoders / augmentation / learning rate / logger name."""

    def resolved(*configs):
        args = ["fit"] + [a for c in configs for a in ("--config", str(CONFIGS / c))] + ["--print_config"]
        assert main(args) == 0
        return yaml.safe_load(capsys.readouterr().out)

    def flat(d, prefix=""):
        out = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    base = flat(resolved("il.yaml"))
    pl = "model.init_args.planner.init_args."
    allowed = {
        "eps.yaml": {pl + "parameterisation", pl + "regularisers", pl + "guidance", "model.init_args.eval_guidance"},
        "x0.yaml": {pl + "regularisers", pl + "guidance", "model.init_args.eval_guidance"},
        "x0_curvature.yaml": {pl + "guidance", "model.init_args.eval_guidance"},
        "x0_curvature_paper.yaml": {pl + "regularisers", pl + "guidance", "model.init_args.eval_guidance"},
        "paper_guidance.yaml": {pl + "guidance", pl + "guidance_schedule"},
        "no_collision_guidance.yaml": {pl + "guidance"},
        "planned_collision_guidance.yaml": {pl + "guidance"},
        "encoder_vector.yaml": {pl + "encoders"},
        "encoder_raster_vector.yaml": {pl + "encoders"},
        "no_augment.yaml": {"data.init_args.augment"},
        "lr_3e-4.yaml": {"model.init_args.lr"},
    }
    assert set(allowed) == set(ROWS)
    for row, keys in allowed.items():
        cfg = flat(resolved("il.yaml", f"ablation/{row}"))
        changed = {k for k in set(base) | set(cfg) if base.get(k) != cfg.get(k)}
        changed = {k for k in changed if not k.startswith("trainer.logger")}  # each row logs under its own name
        # the augmentation block counts as one key (its fields, or null)
        changed = {"data.init_args.augment" if k.startswith("data.init_args.augment") else k for k in changed}
        # so does the planner's shared guidance schedule
        changed = {pl + "guidance_schedule" if k.startswith(pl + "guidance_schedule") else k for k in changed}
        assert changed == keys, (row, changed ^ keys)


@pytest.mark.slow
def test_paper_config_fast_dev_run_bf16(dataset, tmp_path):
    """Paper-size DiT (16 x 8 x 384, RMSNorm, SwiGLU) under bf16-mixed; DDP and GPUs swapped for one CPU process."""
    extra = ["--trainer.strategy=auto", "--trainer.precision=bf16-mixed", "--data.init_args.num_workers=0"]
    assert main(fit_args(dataset, tmp_path, "il.yaml", "paper/il.yaml", extra=extra)) == 0


def test_paper_vlm_features_config(dataset, tmp_path):
    """The cached-feature variant reads a FeatureStore (features made up here: only the wiring is tested)."""
    from feax.data.features import FeatureStoreWriter
    from feax.data.scene import load_scenes

    store = tmp_path / "features"
    rng = np.random.default_rng(0)
    with FeatureStoreWriter(store, width=1536, dtype="float16") as w:
        for s in load_scenes(dataset):
            w.add(s.token, rng.normal(size=(6, 1536)).astype(np.float32))
    extra = [
        "--trainer.strategy=auto",
        "--trainer.precision=32-true",
        "--data.init_args.num_workers=0",
        f"--data.init_args.features_dir={store}",
        # a small DiT keeps this a unit test; the paper-size one is exercised by the slow test above
        "--model.init_args.planner.init_args.denoiser.init_args.width=32",
        "--model.init_args.planner.init_args.denoiser.init_args.depth=1",
        "--model.init_args.planner.init_args.denoiser.init_args.heads=2",
        "--model.init_args.planner.init_args.denoiser.init_args.token_dim=32",
        "--model.init_args.planner.init_args.encoders=[{class_path: CachedFeatureEncoder, init_args: {in_dim: 1536, out_dim: 32}}]",
    ]
    assert main(fit_args(dataset, tmp_path, "il.yaml", "paper/il.yaml", "paper/vlm_features.yaml", extra=extra)) == 0


def test_fit_writes_checkpoints_and_test_prints_every_subscore(dataset, tmp_path, capsys, monkeypatch):
    """`feax fit` writes last.ckpt and the best-by-val/pdms checkpoint; `feax test --ckpt_path` prints the subscores
    and no feax warning, and its worst-scene renders hold the guidance pictures (under Lightning's default
    inference mode); `ILModule.load_from_checkpoint` rebuilds the planner from the CLI's saved config and samples
    identically."""
    import torch

    from feax import viz
    from feax.data.scene import collate_scenes, load_scenes
    from feax.modules import ILModule

    drawn: list[dict] = []
    real_render = viz.render_scene

    def spy(scene, plan, **kwargs):
        drawn.append(kwargs)
        return real_render(scene, plan, **kwargs)

    monkeypatch.setattr(viz, "render_scene", spy)

    log = [f"--trainer.logger.init_args.save_dir={tmp_path}", "--trainer.logger.init_args.name=run"]
    args = fit_args(dataset, tmp_path, "il.yaml", extra=log)
    args.remove("--trainer.fast_dev_run=1")
    args += [
        "--trainer.max_epochs=1",
        "--trainer.limit_train_batches=2",
        "--trainer.check_val_every_n_epoch=1",
        "--trainer.limit_val_batches=1",
    ]
    assert main(args) == 0
    ckpts = sorted((tmp_path / "run" / "version_0" / "checkpoints").glob("*.ckpt"))
    names = [c.name for c in ckpts]
    assert "last.ckpt" in names and any(n.startswith("best-") for n in names), names
    last = tmp_path / "run" / "version_0" / "checkpoints" / "last.ckpt"
    capsys.readouterr()
    test_args = [
        "test",
        "--config",
        str(CONFIGS / "il.yaml"),
        f"--data.init_args.root={dataset}",
        "--data.init_args.generate=false",
        "--trainer.accelerator=cpu",
        "--trainer.devices=1",
        *log,
        f"--ckpt_path={last}",
    ]
    drawn.clear()  # the fit's validation pictures (BEVImageLogger)
    assert main(test_args) == 0
    captured = capsys.readouterr()
    printed = captured.out
    feax_lines = [ln for ln in (captured.out + captured.err).splitlines() if ln.startswith("feax:")]
    # the protocol line, the output folder, and no warning
    assert feax_lines[0] == "feax: evaluation protocol deterministic (DDIM eta 0, seed 0, guidance on)", feax_lines
    assert all(ln.startswith("feax: wrote evaluation of") for ln in feax_lines[1:]), feax_lines
    # the il.yaml ResultsWriter drew its worst scenes (4 test scenes) with the intermediates
    assert len(drawn) == 4
    for kwargs in drawn:
        assert kwargs["plan_before_guidance"].shape == (8, 3)
        assert kwargs["x0_steps"].shape == (5, 8, 3)  # one x0 per DDIM step of planner/feaxdrive_il.yaml
    for key in (
        "test/pdms",
        "test/nc",
        "test/dac",
        "test/ttc",
        "test/comfort",
        "test/ep",
        "test/da_violation_rate",
        "test/curvature_violation_rate",
        *(
            f"test/feasibility/{b}/{f}"
            for b in ("standstill", "0-2mps", "ge2mps", "all")
            for f in ("faithful", "physical", "expert", "drivable")
        ),
    ):
        assert key in printed, key
    assert "feax: evaluation protocol deterministic (DDIM eta 0, seed 0" in printed
    assert "| bucket | scenes | curv. faithful | curv. physical | expert curv. | DA viol. |" in printed
    # the authors' protocol as an overlay: stochastic, named in the output and in summary.json
    assert main(test_args[:3] + ["--config", str(CONFIGS / "eval" / "authors_protocol.yaml")] + test_args[3:]) == 0
    printed = capsys.readouterr().out
    assert "evaluation protocol authors' stochastic (DDIM eta 1, sigma floor 0.0001, noise clip +-1, seed 0" in printed
    summaries = sorted((tmp_path / "run").glob("version_*/evaluation/summary.json"), key=lambda p: p.stat().st_mtime)
    import json

    assert json.loads(summaries[-1].read_text())["protocol"]["name"] == "authors_stochastic"
    assert json.loads(summaries[-2].read_text())["protocol"]["name"] == "deterministic"
    a = ILModule.load_from_checkpoint(last, map_location="cpu")
    b = ILModule.load_from_checkpoint(last, map_location="cpu")
    a.eval(), b.eval()
    from feax.data.raster import RasterConfig, bev_raster  # the BEV raster of il.yaml's datamodule

    rc = RasterConfig(x_min=-16.0, x_max=47.0, y_min=-31.5, y_max=31.5, resolution_m=1.0)
    scenes = load_scenes(dataset / "test")[:3]
    batch = collate_scenes(scenes, [{"bev": bev_raster(s, rc)} for s in scenes])
    assert torch.equal(a.plan(batch), b.plan(batch))


def test_il_long_fast_dev_run_and_its_own_data_folder(dataset, tmp_path, capsys):
    assert main(fit_args(dataset, tmp_path, "il.yaml", "il_long.yaml")) == 0
    capsys.readouterr()
    args = ["fit", "--config", str(CONFIGS / "il.yaml"), "--config", str(CONFIGS / "il_long.yaml"), "--print_config"]
    assert main(args) == 0
    data = yaml.safe_load(capsys.readouterr().out)["data"]["init_args"]
    # three times the default train split, generated into a folder of its own
    assert data["train_size"] == 24000 and data["root"].endswith("synthetic-v4-train24k")
