import lightning.pytorch as pl
import pytest
import torch

from feax.data.datamodule import SceneDataModule
from feax.data.scene import collate_scenes
from feax.denoisers import DiTDenoiser
from feax.encoders import EgoStatusEncoder
from feax.io import load_checkpoint
from feax.modules import ILModule
from feax.modules.il import DisplacementError, PlanningScore, warmup_cosine
from feax.planner import DiffusionPlanner
from feax.testing import straight_road_scene
from tests.helpers import varied_scenes, write_dataset


def tiny_module(**kw):
    torch.manual_seed(0)
    planner = DiffusionPlanner(
        DiTDenoiser(width=32, depth=1, heads=2, token_dim=16),
        encoders=[EgoStatusEncoder(out_dim=16, hidden=16)],
        normalization="datamodule",
    )
    return ILModule(planner, lr=1e-3, warmup_steps=2, **kw)


def trainer(tmp_path, **kw):
    args = dict(
        default_root_dir=tmp_path,
        accelerator="cpu",
        devices=1,
        max_epochs=1,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
    )
    args.update(kw)
    return pl.Trainer(**args)


def test_warmup_cosine_schedule():
    f = warmup_cosine(10, 110, min_ratio=0.1)
    assert f(0) == pytest.approx(0.1) and f(9) == pytest.approx(1.0)
    assert f(60) == pytest.approx(0.1 + 0.9 * 0.5)
    assert f(110) == pytest.approx(0.1) and f(500) == pytest.approx(0.1)


def test_displacement_metric_known_values():
    batch = collate_scenes([straight_road_scene(token="a", speed=10.0)])
    plan = batch.expert_future.clone()
    plan[..., 1] += 3.0  # 3 m lateral everywhere
    plan[0, -1, 0] += 4.0  # final pose also 4 m long: 5 m
    m = DisplacementError()
    m.update(plan, batch)
    out = m.compute()
    assert out["fde"].item() == pytest.approx(5.0)
    assert out["ade"].item() == pytest.approx((7 * 3.0 + 5.0) / 8)


def test_planning_score_expert_vs_off_road():
    """The expert on a straight road scores DAC 1 with no violation; a plan off the road is DAC 0."""
    batch = collate_scenes([straight_road_scene(token="a", speed=8.0), straight_road_scene(token="b", speed=8.0)])
    plans = batch.expert_future.clone()
    t = torch.arange(1, 9) * 0.5
    plans[1, :, 1] = -2.0 * t**2  # swerves right off the single-lane road
    plans[1, :, 2] = torch.atan2(-4.0 * t, torch.full_like(t, 8.0))
    m = PlanningScore()
    m.update(plans, batch)
    out = m.compute()
    assert out["dac"].item() == pytest.approx(0.5)
    assert out["nc"].item() == pytest.approx(1.0)  # nothing to hit
    assert 0 <= out["pdms"].item() <= 0.5 + 1e-6  # DAC 0 zeroes the swerving plan's PDMS
    # the module's full collection: the exact footprint test agrees, and both plans are gentle curves at 8 m/s
    coll = tiny_module().val_metrics
    coll.update(plans, batch)
    full = coll.compute()
    assert full["val/da_violation_rate"].item() == pytest.approx(0.5)
    assert full["val/curvature_violation_rate"].item() == pytest.approx(0.0)
    assert full["val/feasibility/ge2mps/scenes"].item() == 2
    assert full["val/feasibility/ge2mps/drivable"].item() == pytest.approx(0.5)
    assert full["val/feasibility/ge2mps/faithful"].item() == 0.0 and full["val/feasibility/all/expert"].item() == 0.0
    assert full["val/feasibility/standstill/scenes"].item() == 0


def test_fit_validate_test_and_checkpoint_reload_gives_identical_samples(tmp_path):
    root = write_dataset(tmp_path / "data")
    dm = SceneDataModule(root=str(root), generate=False, batch_size=8, eval_batch_size=8)
    module = tiny_module()
    tr = trainer(tmp_path, max_epochs=2, enable_checkpointing=True)
    tr.fit(module, datamodule=dm)
    # the normaliser took the train split's ranges (and would travel in the checkpoint)
    assert bool(module.planner.normalizer.ready)
    lo = torch.tensor([dm.stats[k][0] for k in ("x", "y", "heading")])
    hi = torch.tensor([dm.stats[k][1] for k in ("x", "y", "heading")])
    pad = (1.0 - (hi - lo)).clamp(min=0) / 2  # ranges narrower than min_span = 1 are widened
    torch.testing.assert_close(module.planner.normalizer.low, lo - pad)
    torch.testing.assert_close(module.planner.normalizer.high, hi + pad)
    logged = tr.callback_metrics
    for key in (
        "val/pdms",
        "val/nc",
        "val/dac",
        "val/ttc",
        "val/comfort",
        "val/ep",
        "val/da_violation_rate",
        "val/curvature_violation_rate",
        "val/ade",
        "val/loss",
        "train/loss",
    ):
        assert key in logged, key
    ckpt = tr.checkpoint_callback.best_model_path or tr.checkpoint_callback.last_model_path
    assert ckpt
    # reload into a freshly built module (different random init) -> identical samples
    fresh = tiny_module()
    torch.manual_seed(123)
    for p in fresh.parameters():
        p.data.normal_()
    state = load_checkpoint(ckpt)["state_dict"]
    fresh.load_state_dict(state)
    batch = collate_scenes(varied_scenes(4, "test-", seed=2))
    module.eval(), fresh.eval()
    a, b = module.plan(batch), fresh.plan(batch)
    assert torch.equal(a, b)
    # and test prints / logs every subscore
    res = trainer(tmp_path).test(fresh, datamodule=dm, verbose=False)[0]
    assert {
        "test/pdms",
        "test/nc",
        "test/dac",
        "test/ttc",
        "test/comfort",
        "test/ep",
        "test/da_violation_rate",
        "test/curvature_violation_rate",
    } <= set(res)


def test_evaluation_does_not_depend_on_batching(tmp_path):
    root = write_dataset(tmp_path / "data")
    module = tiny_module()
    r8 = trainer(tmp_path).validate(
        module,
        datamodule=SceneDataModule(root=str(root), generate=False, batch_size=8, eval_batch_size=8),
        verbose=False,
    )[0]
    r3 = trainer(tmp_path).validate(
        module,
        datamodule=SceneDataModule(root=str(root), generate=False, batch_size=3, eval_batch_size=3),
        verbose=False,
    )[0]
    for k in ("val/pdms", "val/ade", "val/curvature_violation_rate"):
        assert r8[k] == pytest.approx(r3[k], rel=1e-5, abs=1e-6), k


def test_ema_tracks_weights(tmp_path):
    root = write_dataset(tmp_path / "data")
    module = tiny_module(ema_decay=0.5)
    before = [p.clone() for p in module.ema_planner.parameters()]
    trainer(tmp_path, max_steps=3, limit_val_batches=0).fit(
        module, datamodule=SceneDataModule(root=str(root), generate=False, batch_size=8)
    )
    moved = any(not torch.equal(a, b) for a, b in zip(before, module.ema_planner.parameters()))
    assert moved and module.eval_planner is module.ema_planner
    assert all(not p.requires_grad for p in module.ema_planner.parameters())
    with pytest.raises(ValueError, match="ema_decay"):
        tiny_module(ema_decay=1.5)


def test_evaluation_without_train_stats_keeps_the_checkpoint_normaliser(tmp_path):
    """`feax test` on a folder of scene files (stats None): setup leaves the normaliser to the
    checkpoint instead of failing; fitting without stats still fails early."""
    import types

    trained = tiny_module()
    trained.planner.normalizer.set_ranges([0.0, -5.0, -1.0], [60.0, 5.0, 1.0])
    ckpt = tmp_path / "m.ckpt"
    torch.save({"state_dict": trained.state_dict()}, ckpt)
    fresh = tiny_module()
    fresh._trainer = types.SimpleNamespace(datamodule=types.SimpleNamespace(stats=None))  # type: ignore[assignment]
    fresh.setup("test")
    assert not bool(fresh.planner.normalizer.ready)
    fresh.load_state_dict(torch.load(ckpt, weights_only=True)["state_dict"])
    torch.testing.assert_close(fresh.planner.normalizer.high, torch.tensor([60.0, 5.0, 1.0]))
    with pytest.raises(ValueError, match="no `stats`"):
        fresh2 = tiny_module()
        fresh2._trainer = types.SimpleNamespace(datamodule=types.SimpleNamespace(stats=None))  # type: ignore[assignment]
        fresh2.setup("fit")
