"""The results writer with the real planner and ILModule: intermediates, and a `Trainer.test` run."""

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from feax import evaluation as ev
from feax.data.scene import collate_scenes
from feax.testing import straight_road_scene
from tests.helpers import quiet_trainer


def small_planner():
    from feax.denoisers import MLPDenoiser
    from feax.encoders import EgoStatusEncoder
    from feax.guidance.drivable_area import DrivableAreaGuidance
    from feax.planner import DiffusionPlanner

    torch.manual_seed(0)
    return DiffusionPlanner(
        MLPDenoiser(width=32, depth=2, token_dim=32),
        encoders=[EgoStatusEncoder(out_dim=32, hidden=32)],
        guidance=[
            DrivableAreaGuidance(trigger="always", x_min=-10.0, x_max=70.0, y_min=-20.0, y_max=20.0, resolution_m=0.5)
        ],
    ).eval()


def scenes():
    return [straight_road_scene(f"s{i}", speed=3.0 + 3 * i) for i in range(3)]


def test_planner_intermediates_agree_with_the_planner():
    planner = small_planner()
    batch = collate_scenes(scenes())
    out = ev.planner_intermediates(planner, batch, seed=3)
    noise = planner.initial_noise(batch, 1, 3)
    guided = planner.sample(batch, 1, noise=noise, eta=0.0, guidance=True)[:, 0]
    unguided = planner.sample(batch, 1, noise=noise, eta=0.0, guidance=False)[:, 0]
    torch.testing.assert_close(out["plan"], guided)
    torch.testing.assert_close(out["plan_before_guidance"], unguided)
    assert not torch.allclose(guided, unguided)  # guidance "always" moved the plan
    steps = out["x0_steps"]
    assert steps.shape == (3, len(planner.inference_timesteps), 8, 3)
    # DDIM's last step lands on its x0 estimate: the last recorded x0 is the plan
    torch.testing.assert_close(steps[:, -1], guided, atol=1e-4, rtol=1e-4)


def test_results_writer_with_the_ilmodule(tmp_path):
    from feax.modules import ILModule

    module = ILModule(small_planner(), eval_guidance=True)
    writer = ev.ResultsWriter(output_dir=str(tmp_path / "eval"), num_worst=2)
    loader = DataLoader(scenes(), batch_size=2, collate_fn=collate_scenes)
    trainer = quiet_trainer(tmp_path, enable_checkpointing=False, inference_mode=False, callbacks=[writer])
    trainer.test(module, loader, verbose=False)
    rows = ev.read_results_csv(tmp_path / "eval" / "results.csv")
    assert [r["token"] for r in rows] == ["s0", "s1", "s2"]
    # the rows' plans are the module's evaluation plans (per-token noise: batching does not matter)
    plans = np.load(tmp_path / "eval" / "plans.npz")["trajectories"][:, 0]
    want = module.plan(collate_scenes(scenes()))[:, 0].numpy()
    np.testing.assert_allclose(plans, want, rtol=1e-4, atol=1e-3)  # float32, different batching
    # and the summary's PDMS equals the module's own logged metric
    logged = trainer.callback_metrics.get("test/pdms")
    if logged is not None:
        assert writer.summary["scores"]["pdms"] == pytest.approx(float(logged), abs=1e-5)
    assert len(list((tmp_path / "eval" / "figures" / "worst").glob("*.png"))) == 2


def test_results_writer_under_inference_mode_draws_the_intermediates(tmp_path, monkeypatch):
    """Lightning's default `inference_mode=True`: the worst-scene renders still get the plan before
    guidance and the x0 of every step, equal to a re-run of the planner outside inference mode."""
    from feax import viz
    from feax.modules import ILModule

    drawn: list[dict] = []
    real_render = viz.render_scene

    def spy(scene, plan, **kwargs):
        drawn.append(kwargs)
        return real_render(scene, plan, **kwargs)

    monkeypatch.setattr(viz, "render_scene", spy)
    module = ILModule(small_planner(), eval_guidance=True)
    writer = ev.ResultsWriter(output_dir=str(tmp_path / "eval"), num_worst=3)
    trainer = quiet_trainer(tmp_path, enable_checkpointing=False, callbacks=[writer])
    assert trainer.test_loop.inference_mode  # Lightning's default, the one `feax test` runs under
    trainer.test(module, DataLoader(scenes(), batch_size=2, collate_fn=collate_scenes), verbose=False)
    assert len(drawn) == 3
    batch = collate_scenes(scenes())
    want = ev.planner_intermediates(module.eval_planner, batch, seed=module.eval_seed)  # plain no_grad
    by_token = {t: i for i, t in enumerate(batch.tokens)}
    tokens = [p.stem.split("_", 1)[1] for p in sorted((tmp_path / "eval" / "figures" / "worst").glob("*.png"))]
    assert sorted(tokens) == sorted(by_token)
    for kwargs, tok in zip(drawn, tokens):
        i = by_token[tok]
        torch.testing.assert_close(kwargs["plan_before_guidance"], want["plan_before_guidance"][i])
        torch.testing.assert_close(kwargs["x0_steps"], want["x0_steps"][i])
        # guidance ("always") moved the plan: the dashed "before guidance" plan is a different picture
        assert not torch.allclose(kwargs["plan_before_guidance"], want["plan"][i])
