"""Evaluation protocols: the authors' stochastic DDIM with per-scene noise, named by the module."""

import pytest
import torch

from feax.data.batch import collate_scenes
from feax.denoisers import MLPDenoiser
from feax.encoders import EgoStatusEncoder
from feax.modules import ILModule
from feax.modules.il import describe_protocol
from feax.planner import DiffusionPlanner
from feax.testing import straight_road_scene

AUTHORS = {"eval_eta": 1.0, "eval_sigma_min": 1e-4, "eval_noise_clip": 1.0}


def module(**kw):
    torch.manual_seed(0)
    planner = DiffusionPlanner(
        MLPDenoiser(width=16, depth=1, token_dim=16), encoders=[EgoStatusEncoder(out_dim=16, hidden=16)]
    )
    # non-zero weights on the output so the plans depend on the chain
    with torch.no_grad():
        for p in planner.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return ILModule(planner, eval_guidance=False, **kw).eval()


def scenes():
    return [straight_road_scene(f"s{i}", speed=v) for i, v in enumerate((0.0, 3.0, 9.0))]


def test_stochastic_evaluation_is_per_scene_and_reproducible():
    m = module(**AUTHORS)
    batch = collate_scenes(scenes())
    together = m.plan(batch)
    alone = torch.cat([m.plan(collate_scenes([s])) for s in scenes()])
    torch.testing.assert_close(
        together, alone, rtol=1e-6, atol=1e-5
    )  # batching does not change a scene's noise (fp32 matmul rounding only)
    torch.testing.assert_close(m.plan(batch), together, rtol=0, atol=0)  # reproducible
    det = module().plan(batch)
    other_seed = module(eval_seed=1, **AUTHORS).plan(batch)
    assert (together - det).abs().max() > 1e-4 and (together - other_seed).abs().max() > 1e-4


def test_the_protocol_is_named():
    assert module().evaluation_protocol() == {
        "name": "deterministic",
        "eta": 0.0,
        "sigma_min": None,
        "noise_clip": None,
        "seed": 0,
        "guidance": False,
        "samples": 1,
        "selector": None,
    }
    p = module(**AUTHORS).evaluation_protocol()
    assert (p["name"], p["eta"], p["sigma_min"], p["noise_clip"]) == ("authors_stochastic", 1.0, 1e-4, 1.0)
    assert describe_protocol(p).startswith("authors' stochastic (DDIM eta 1, sigma floor 0.0001, noise clip +-1")
    # eta 1 with the sampler's own GRPO floors (0.04, +-5) is another stochastic protocol
    q = module(eval_eta=1.0).evaluation_protocol()
    assert (q["name"], q["sigma_min"], q["noise_clip"]) == ("stochastic", 0.04, 5.0)


def test_candidate_selection_is_named_in_the_protocol_line():
    from feax.selectors import ForecastPDMSelector

    p = module(selector=ForecastPDMSelector(), eval_num_samples=4).evaluation_protocol()
    assert (p["samples"], p["selector"]) == (4, "ForecastPDMSelector")
    assert describe_protocol(p) == "deterministic (DDIM eta 0, seed 0, guidance off; best of 4 by ForecastPDMSelector)"
    # one sample: nothing to select, so the protocol is the plain one
    assert module(selector=ForecastPDMSelector()).evaluation_protocol()["selector"] is None


def test_step_noise_shape_is_checked():
    m = module(**AUTHORS)
    batch = collate_scenes(scenes())
    x_T, steps = m.planner.chain_noise(batch, 1, 0)
    torch.testing.assert_close(x_T, m.planner.initial_noise(batch, 1, 0), rtol=0, atol=0)  # x_T drawn first
    assert steps.shape == (3, 1, len(m.planner.inference_timesteps), 8, 3)
    with pytest.raises(ValueError, match="step_noise must have shape"):
        m.planner.sample(batch, 1, noise=x_T, eta=1.0, step_noise=steps[:, :, :2], guidance=False)
