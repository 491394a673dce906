"""ForecastPDMSelector: ranks candidates by PDMS against a constant-velocity forecast (hand-built scenes)."""

import numpy as np
import pytest
import torch

from feax.data.scene import collate_scenes
from feax.scoring.pdm import PDMScorer
from feax.selectors import SELECTORS, ForecastPDMSelector, select_best
from feax.testing import AgentSpec, straight_road_scene

T = torch.arange(1, 9, dtype=torch.float32) * 0.5


def _plan(x):
    x = torch.as_tensor(x, dtype=torch.float32)
    return torch.stack([x, torch.zeros_like(x), torch.zeros_like(x)], -1)


def _cruise(v):
    return _plan(v * T)


def _brake(v0, decel):
    t_stop = v0 / decel
    t = torch.minimum(T, torch.tensor(t_stop))
    return _plan(v0 * t - 0.5 * decel * t**2)


def test_stopped_car_ahead_braking_beats_driving_through():
    # ego at 10 m/s, a stopped car 30 m ahead in the ego lane: cruising hits it within 4 s;
    # braking at 3 m/s^2 stops the simulated rear axle at 18.9 m, the front bumper 4.8 m short of it
    b = collate_scenes([straight_road_scene("stop", speed=10.0, agents=[AgentSpec(30.0, 0.0)])])
    cands = torch.stack([_cruise(10.0), _brake(10.0, 3.0)])[None]  # (1, 2, 8, 3)
    scores = ForecastPDMSelector()(cands, b)
    assert scores.shape == (1, 2)
    assert scores[0, 0] == 0.0  # at-fault collision: NC 0
    assert scores[0, 1] == pytest.approx(1.0)  # the only candidate with progress: EP 1
    best = select_best(cands, scores)
    torch.testing.assert_close(best[0, 0], cands[0, 1])


def test_free_road_prefers_progress_and_matches_the_scorer_subscores():
    # no agents: NC = DAC = TTC = 1; EP is normalised over the candidates, so the fastest comfortable one wins
    b = collate_scenes([straight_road_scene("free", speed=8.0)])
    cands = torch.stack([_cruise(4.0), _cruise(8.0), _cruise(6.0)])[None]
    scores = ForecastPDMSelector()(cands, b)
    assert scores.argmax().item() == 1
    # the fastest has EP 1: PDMS = (5 EP + 5 TTC + 2 C) / 12 = 1 with comfort met
    assert scores[0, 1].item() == pytest.approx(1.0, abs=1e-6)
    # PDMScorer normalises EP by the reference instead; with the expert-speed reference the
    # fastest candidate's EP is also 1, so both scorers agree on it
    ref = PDMScorer().score(b, cands[:, 1:2])
    assert ref.pdms.item() == pytest.approx(scores[0, 1].item(), abs=1e-6)


def test_never_uses_the_logged_future():
    # in the log the car ahead drives away; the constant-velocity forecast keeps it where it is
    scene = straight_road_scene("log", speed=10.0, agents=[AgentSpec(30.0, 0.0)])
    cands = torch.stack([_cruise(10.0), _brake(10.0, 3.0)])[None]
    before = ForecastPDMSelector()(cands, collate_scenes([scene]))
    scene.agent_boxes[1:, 0, 0] += np.arange(1, 51, dtype=np.float32) * 2.0  # logged: moving away at 20 m/s
    scene.expert_future[:, 0] += 5.0
    after = ForecastPDMSelector()(cands, collate_scenes([scene]))
    torch.testing.assert_close(before, after)
    # the true (logged) score would not penalise cruising: the selector sees only t0
    assert PDMScorer().score(collate_scenes([scene]), cands[:, :1]).nc.item() == 1.0


def test_non_finite_candidates_rank_last_and_dtypes_agree():
    b = collate_scenes([straight_road_scene("nan", speed=8.0), straight_road_scene("ok", speed=3.0)])
    cands = torch.stack([_cruise(8.0), _cruise(5.0)])[None].repeat(2, 1, 1, 1)
    cands[0, 0, 3, 1] = float("nan")
    s64 = ForecastPDMSelector()(cands, b)
    s32 = ForecastPDMSelector(dtype="float32")(cands, b)
    assert s64[0, 0] == -1.0 and s64[0, 1] > 0
    torch.testing.assert_close(s32, s64, atol=1e-4, rtol=0)


def test_errors_and_registration():
    assert "ForecastPDMSelector" in SELECTORS.list()
    with pytest.raises(ValueError, match="dtype"):
        ForecastPDMSelector(dtype="float16")
    b = collate_scenes([straight_road_scene()])
    with pytest.raises(ValueError, match=r"\(B=1, G, 8, 3\)"):
        ForecastPDMSelector()(torch.zeros(1, 2, 6, 3), b)


def test_select_best_is_stable_on_ties():
    traj = torch.arange(3 * 8 * 3, dtype=torch.float32).reshape(1, 3, 8, 3)
    out = select_best(traj, torch.tensor([[0.5, 0.9, 0.9]]))
    assert (
        torch.equal(out[0, 0], traj[0, 1]) and torch.equal(out[0, 1], traj[0, 2]) and torch.equal(out[0, 2], traj[0, 0])
    )
