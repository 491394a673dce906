"""The batched simulation against the plain single-trajectory numpy transcription of pdms.md 3-4."""

import math

import numpy as np
import torch

import tests.scoring.reference_impl as R
from feax.scoring.simulator import (
    StateIndex,
    fit_profiles,
    initial_states,
    pdm_closed_reference_poses,
    proposal_reference_poses,
    simulate,
    unwrap,
    velocity_fit_matrices,
)
from tests.helpers import CONFORMANCE as DATA


def _trajectories(seed=0):
    rng = np.random.default_rng(seed)
    base = np.load(f"{DATA}/proposals.npz")["trajectories"].reshape(-1, 8, 3).astype(np.float64)
    t = np.arange(1, 9) * 0.5
    extra = [
        np.stack([-2.0 * t, 0 * t, 0 * t], -1),  # reversing
        np.zeros((8, 3)),  # standstill
        np.stack([8 * np.sin(t / 2), 8 * (1 - np.cos(t / 2)), t / 2 * 1.0], -1),  # arc
        np.stack([5 * t, 0 * t, np.where(t > 2, math.pi - 0.01, -math.pi + 0.01)], -1),  # heading across +-pi
    ]
    noisy = base[:8] + rng.normal(0, 0.4, (8, 8, 3))
    return np.concatenate([base, np.stack(extra), noisy])


def test_batched_simulation_matches_numpy_reference_1e9():
    trajs = _trajectories()
    M = len(trajs)
    rng = np.random.default_rng(1)
    vel = np.stack([rng.uniform(0, 15, M), rng.normal(0, 0.3, M)], -1)
    vel[M - 11] = 0.0  # the standstill proposal from rest: stopping controller
    acc = rng.normal(0, 1.0, (M, 2))
    s0 = initial_states(torch.from_numpy(vel), torch.from_numpy(acc))
    grid = proposal_reference_poses(torch.from_numpy(trajs))
    states = simulate(s0, grid).numpy()
    assert states.shape == (M, 41, StateIndex.SIZE)
    for i in range(M):
        g = R.proposal_to_grid(trajs[i])
        np.testing.assert_allclose(grid[i].numpy(), g, rtol=0, atol=1e-12)
        ref = R.simulate_one(s0[i].numpy(), g)
        d = ref - states[i]
        d[:, 2] = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi  # heading compared on the circle
        assert np.abs(d).max() < 1e-9, (i, np.abs(d).max())


def test_profiles_match_explicit_pinv_fit():
    trajs = torch.from_numpy(_trajectories(2))
    grid = proposal_reference_poses(trajs)
    v, k = fit_profiles(grid)
    for i in range(0, len(trajs), 7):
        vr, kr = R.profiles(grid[i].numpy())
        np.testing.assert_allclose(v[i].numpy(), vr, atol=1e-9, rtol=0)
        np.testing.assert_allclose(k[i].numpy(), kr, atol=1e-9, rtol=0)


def test_velocity_regulariser_is_navsims_matrix_not_first_differences():
    R_, _ = velocity_fit_matrices(40)
    assert R_.shape == (38, 40)
    assert (R_[np.arange(38), np.arange(1, 39)] == -1).all()
    assert R_[37, 39] == 1 and np.count_nonzero(R_) == 39
    # the penalty is on the accelerations themselves: z = e_a0 costs 1, not 2 as a difference would
    z = np.zeros(40)
    z[1] = 1.0
    assert np.isclose(((R_ @ z) ** 2).sum(), 1.0)


def test_reference_grid_selects_the_10hz_states():
    ref = torch.randn(3, 51, 3, dtype=torch.float64)
    ref[..., 2] = torch.remainder(ref[..., 2] + math.pi, 2 * math.pi) - math.pi
    out = pdm_closed_reference_poses(ref)
    np.testing.assert_allclose(out[..., :2].numpy(), ref[:, :41, :2].numpy(), atol=1e-12)
    dh = torch.remainder(out[..., 2] - ref[:, :41, 2] + math.pi, 2 * math.pi) - math.pi
    assert dh.abs().max() < 1e-12


def test_straight_constant_speed_is_tracked_exactly_and_lateral_states_vanish():
    t = np.arange(1, 9) * 0.5
    traj = torch.from_numpy(np.stack([10 * t, 0 * t, 0 * t], -1))[None]
    s0 = initial_states(
        torch.tensor([[10.0, 0.3]], dtype=torch.float64), torch.tensor([[0.0, 0.5]], dtype=torch.float64)
    )
    st = simulate(s0, proposal_reference_poses(traj))[0]
    np.testing.assert_allclose(st[:, 0].numpy(), np.arange(41) * 1.0, atol=1e-9)
    assert st[:, 1].abs().max() < 1e-12 and st[:, 2].abs().max() < 1e-12
    # v_y and a_y keep the log value only in s_0 (pdms.md 4.3)
    assert st[0, StateIndex.VELOCITY_Y] == 0.3 and st[0, StateIndex.ACCELERATION_Y] == 0.5
    assert (st[1:, StateIndex.VELOCITY_Y] == 0).all() and (st[1:, StateIndex.ACCELERATION_Y] == 0).all()


def test_unwrap_matches_numpy():
    rng = np.random.default_rng(3)
    a = rng.uniform(-math.pi, math.pi, (5, 41))
    np.testing.assert_allclose(unwrap(torch.from_numpy(a)).numpy(), np.unwrap(a, axis=-1), atol=1e-12)


def test_float32_simulation_close_to_float64():
    trajs = torch.from_numpy(_trajectories())
    s0 = initial_states(
        torch.full((len(trajs), 2), 8.0, dtype=torch.float64), torch.zeros(len(trajs), 2, dtype=torch.float64)
    )
    s0[:, 4] = 0
    g = proposal_reference_poses(trajs)
    a = simulate(s0, g)
    b = simulate(s0.float(), g.float())
    assert b.dtype == torch.float32
    assert (a[..., :2] - b[..., :2].double()).abs().max() < 1e-2
