"""PDMSReward: training weights, the curvature comfort check on simulated states, diagnostics."""

from __future__ import annotations

import torch

from feax.data.scene import collate_scenes
from feax.geometry.curvature import curvature_profile
from feax.rewards import REWARDS, PDMSReward
from feax.scoring.pdm import PDMScorer
from feax.testing import straight_road_scene


def _arc(radius: float, step_m: float) -> torch.Tensor:
    s = torch.arange(1, 9, dtype=torch.float64) * step_m
    phi = s / radius
    return torch.stack([radius * torch.sin(phi), radius * (1 - torch.cos(phi)), phi], -1)


def _straight(speed: float, y: float = 0.0) -> torch.Tensor:
    t = torch.arange(1, 9, dtype=torch.float64) * 0.5
    return torch.stack([speed * t, torch.full_like(t, y), torch.zeros_like(t)], -1)


def _case():
    batch = collate_scenes([straight_road_scene(token="a", speed=3.0), straight_road_scene(token="b", speed=10.0)])
    traj = torch.stack(
        [
            torch.stack([_arc(5.0, 1.5), _arc(40.0, 1.5), _straight(3.0), _straight(1.0)]),
            torch.stack([_straight(10.0), _straight(4.0), _straight(10.0, -3.0), _arc(30.0, 5.0)]),
        ]
    )  # (2, 4, 8, 3)
    return batch, traj


def test_registered():
    assert "PDMSReward" in REWARDS


def test_training_weights_and_curvature_check_match_the_scorer_path():
    batch, traj = _case()
    rew = PDMSReward(dtype="float64")
    r = rew(traj, batch)
    scorer = PDMScorer(weights={"ep": 10.0, "ttc": 5.0, "comfort": 10.0})
    states = scorer.score(batch, traj).states
    ok = ~curvature_profile(states[..., :2], dt=0.1).violation
    expect = scorer.score(batch, traj, extra_comfort=ok)
    torch.testing.assert_close(r, expect.pdms)
    # by hand from the subscores: NC * DAC * (10 EP + 5 TTC + 10 C) / 25
    d = rew.diagnostics
    torch.testing.assert_close(r, d["nc"] * d["dac"] * (10 * d["ep"] + 5 * d["ttc"] + 10 * d["comfort"]) / 25)
    # the tight low-speed turn (R = 5 m: kappa 0.2 > 0.166) violates on the simulated states; straight lines do not
    assert d["sim_curvature_violation"][0, 0] == 1.0
    assert d["sim_curvature_violation"][:, 2].tolist() == [0.0, 0.0]
    assert d["comfort"][0, 0] == 0.0


def test_plain_weights_without_curvature_check_are_v1_shaped():
    batch, traj = _case()
    rew = PDMSReward(comfort_weight=2.0, curvature_comfort=False, dtype="float64")
    r = rew(traj, batch)
    res = PDMScorer(weights={"ep": 10.0, "ttc": 5.0, "comfort": 2.0}).score(batch, traj)
    torch.testing.assert_close(r, res.pdms)
    v1 = PDMScorer().score(batch, traj)
    torch.testing.assert_close(rew.diagnostics["pdms_v1"], v1.pdms)


def test_float32_reward_close_to_float64():
    batch, traj = _case()
    r32 = PDMSReward()(traj.float(), batch)
    r64 = PDMSReward(dtype="float64")(traj, batch)
    assert r32.dtype == torch.float32
    torch.testing.assert_close(r32.double(), r64, atol=2e-3, rtol=0)


def test_non_finite_proposal_scores_zero():
    batch, traj = _case()
    traj = traj.clone()
    traj[1, 1, 3, 0] = float("nan")
    r = PDMSReward(dtype="float64")(traj, batch)
    assert r[1, 1] == 0.0 and torch.isfinite(r).all()


def test_reference_cache_gives_the_same_reward_and_skips_the_planner(monkeypatch):
    batch, traj = _case()
    batch = batch.replace(has_reference=torch.zeros_like(batch.has_reference))  # as the train split
    rew = PDMSReward(dtype="float64")
    first = rew(traj, batch)
    assert set(rew._references) == {"a", "b"}
    import feax.scoring.pdm_closed as pdm_closed

    calls = []
    real = pdm_closed.pdm_closed_trajectory
    monkeypatch.setattr(pdm_closed, "pdm_closed_trajectory", lambda *a, **k: calls.append(1) or real(*a, **k))
    again = rew(traj, batch)
    torch.testing.assert_close(first, again)
    assert not calls  # every reference came from the cache
    uncached = PDMSReward(dtype="float64", cache_references=False)(traj, batch)
    torch.testing.assert_close(first, uncached)
    assert calls  # without the cache the PDM-Closed planner runs
