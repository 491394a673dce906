"""The comfort matrices against scipy's savgol_filter, and the checks against a direct scipy version."""

import math

import numpy as np
import pytest
import torch

scipy_signal = pytest.importorskip("scipy.signal")

from feax.scoring.comfort import comfort_checks, comfort_matrices, savgol_matrix  # noqa: E402


@pytest.mark.parametrize(
    "window,poly,deriv", [(41, 2, 0), (41, 2, 1), (8, 2, 0), (5, 2, 1), (5, 3, 2), (15, 2, 1), (7, 3, 0)]
)
def test_savgol_matrix_equals_scipy(window, poly, deriv):
    S = savgol_matrix(41, window, poly, deriv, 0.1)
    want = scipy_signal.savgol_filter(np.eye(41), window, poly, deriv=deriv, delta=0.1, axis=0, mode="interp")
    np.testing.assert_allclose(S, want, atol=1e-9, rtol=0)


def test_closed_form_interior_weights():
    m = comfort_matrices(41)
    np.testing.assert_allclose(m["yaw_rate"][10, 8:13], np.array([-2, -1, 0, 1, 2]) / (10 * 0.1), atol=1e-9)
    np.testing.assert_allclose(m["yaw_accel"][10, 8:13], np.array([2, -1, -2, -1, 2]) / (7 * 0.01), atol=1e-7)


def _scipy_comfort(states):
    """Direct transcription of pdms.md section 9 with scipy (one trajectory)."""
    sg = scipy_signal.savgol_filter
    ax, ay, h = states[:, 5], states[:, 6], states[:, 2]
    adj = np.concatenate([[0], np.cumsum(np.round(np.diff(h) / (2 * math.pi)))])
    h = h - 2 * math.pi * adj
    r = lambda x: np.round(x, 8)  # noqa: E731
    ok = lambda x, lo, hi: bool(((x > lo) & (x < hi)).all())  # noqa: E731
    return [
        ok(r(sg(ax, 41, 2)), -4.05, 2.40),
        ok(r(sg(ay, 41, 2)), -4.89, 4.89),
        ok(r(sg(r(sg(np.hypot(ax, ay), 8, 2)), 41, 2, deriv=1, delta=0.1)), -8.37, 8.37),
        ok(r(sg(r(sg(ax, 8, 2)), 41, 2, deriv=1, delta=0.1)), -4.13, 4.13),
        ok(r(sg(h, 5, 3, deriv=2, delta=0.1)), -1.93, 1.93),
        ok(r(sg(h, 5, 2, deriv=1, delta=0.1)), -0.95, 0.95),
    ]


def test_comfort_checks_match_scipy_on_random_states():
    rng = np.random.default_rng(0)
    n = 300
    states = np.zeros((n, 41, 11))
    t = np.arange(41) * 0.1
    scale = rng.uniform(0, 1, (n, 1))
    states[:, :, 5] = rng.normal(0, 1, (n, 1)) * 2 + scale * 3 * np.sin(t * rng.uniform(0.5, 6, (n, 1)))
    states[:, :, 5] += rng.normal(0, 5, (n, 1)) * t  # ramps: jerk
    states[:, 0, 6] = rng.normal(0, 5, n)
    states[:, :, 2] = np.cumsum(rng.normal(0, 1, (n, 1)) * 0.1 * scale * np.sin(t * rng.uniform(1, 10, (n, 1))), 1)
    states[:, :, 2] = (states[:, :, 2] + 3 + math.pi) % (2 * math.pi) - math.pi  # crosses +-pi for some
    got = comfort_checks(torch.from_numpy(states)).numpy()
    want = np.array([_scipy_comfort(s) for s in states])
    rates = want.mean(0)
    assert (rates > 0).all() and (rates[[0, 2, 3, 4, 5]] < 1).all(), rates  # both outcomes exercised
    assert (got == want).all()
