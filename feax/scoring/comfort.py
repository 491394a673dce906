"""NAVSIM v1 comfort (`shared/specs/pdms.md` section 9) with Savitzky-Golay filters as matrices.

Every ``savgol_filter(mode="interp")`` call of the v1 comfort check is a fixed linear map of the
41 samples, built here in closed form (least-squares polynomial fits, scipy >= 1.9 semantics for
even windows) and applied as one matmul per signal. The tests compare each matrix with scipy.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import torch
from torch import Tensor

from feax.scoring.simulator import StateIndex

DECIMALS = 8
# v1 bounds (strict): (min, max)
LON_ACCEL = (-4.05, 2.40)
LAT_ACCEL = (-4.89, 4.89)
JERK_MAG = (-8.37, 8.37)
LON_JERK = (-4.13, 4.13)
YAW_ACCEL = (-1.93, 1.93)
YAW_RATE = (-0.95, 0.95)
ACCEL_SMOOTH_WINDOW = 8  # the internal acceleration pre-smoothing keeps its default
YAW_WINDOW = 5  # the yaw helper ignores the passed window and uses the derivative default


def savgol_matrix(n: int, window: int, polyorder: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """(n, n) matrix S with ``S @ y == scipy.signal.savgol_filter(y, window, polyorder, deriv, delta, mode="interp")``.

    Interior output i fits the window of `window` samples centred on i (for an even window the
    samples i - w/2 + 1 .. i + w/2, evaluated at i + 0.5: scipy's half-sample shift); the first
    and last ``window // 2`` outputs evaluate the fit to the first / last `window` samples.

    Args:
        n: number of samples; window: length (<= n); polyorder < window; deriv: derivative
            order; delta: sample spacing.
    """
    if not (polyorder < window <= n):
        raise ValueError(f"savgol: need polyorder < window <= n, got {polyorder}, {window}, {n}")
    half = window // 2
    local = np.arange(window, dtype=np.float64)
    vander = np.vander(local, polyorder + 1, increasing=True)  # (w, p+1)
    coef_of_y = np.linalg.pinv(vander)  # (p+1, w): polynomial coefficients of a window

    def deriv_row(tau: float) -> np.ndarray:  # d^deriv/dt^deriv of sum c_k t^k at tau, per c
        r = np.zeros(polyorder + 1)
        for k in range(deriv, polyorder + 1):
            r[k] = math.factorial(k) / math.factorial(k - deriv) * tau ** (k - deriv)
        return r / delta**deriv

    S = np.zeros((n, n))
    centre = (window - 1) / 2.0
    lead = (window - 1) // 2
    for i in range(half, n - half):
        S[i, i - lead : i - lead + window] = deriv_row(centre) @ coef_of_y
    for i in range(half):
        S[i, :window] = deriv_row(float(i)) @ coef_of_y
    for i in range(n - half, n):
        S[i, n - window :] = deriv_row(float(i - (n - window))) @ coef_of_y
    return S


@lru_cache(maxsize=None)
def comfort_matrices(n: int = 41) -> dict[str, np.ndarray]:
    """The v1 filters for n samples at 0.1 s: name -> (n, n) float64 matrix."""
    delta = float(np.diff(np.arange(n, dtype=np.int64) * 100_000 / 1e6).mean())
    return {
        "accel": savgol_matrix(n, n, 2, 0, delta),
        "accel_smooth": savgol_matrix(n, min(ACCEL_SMOOTH_WINDOW, n), 2, 0, delta),
        "jerk": savgol_matrix(n, n, 2, 1, delta),
        "yaw_rate": savgol_matrix(n, min(YAW_WINDOW, n), 2, 1, delta),
        "yaw_accel": savgol_matrix(n, min(YAW_WINDOW, n), 3, 2, delta),
    }


def phase_unwrap(headings: Tensor) -> Tensor:
    """nuPlan ``phase_unwrap``: subtract 2 pi * cumsum(round(diff / 2 pi)) along the last axis."""
    two_pi = 2.0 * math.pi
    adj = torch.cumsum(torch.round(torch.diff(headings, dim=-1) / two_pi), -1)
    return headings - two_pi * torch.cat([torch.zeros_like(headings[..., :1]), adj], -1)


def _within(x: Tensor, bounds: tuple[float, float]) -> Tensor:
    return ((x > bounds[0]) & (x < bounds[1])).all(-1)


COMFORT_NAMES = ("lon_accel", "lat_accel", "jerk", "lon_jerk", "yaw_accel", "yaw_rate")
COMFORT_BOUNDS = (LON_ACCEL, LAT_ACCEL, JERK_MAG, LON_JERK, YAW_ACCEL, YAW_RATE)  # in COMFORT_NAMES order


def comfort_signals(states: Tensor, rounded: bool = True) -> Tensor:
    """The six filtered signals the v1 comfort checks bound, on simulated rear-axle states.

    Args:
        states: (..., n, 11) simulated states (StateIndex layout) at t = 0.1 i s (n = 41).
        rounded: round every filter output to 8 decimals as navsim does (the checks); False
            keeps the signals differentiable everywhere (guidance).

    Returns:
        (..., 6, n) in COMFORT_NAMES order: longitudinal / lateral acceleration (m/s^2), jerk
        magnitude / longitudinal jerk (m/s^3), yaw acceleration (rad/s^2), yaw rate (rad/s).
    """
    n = states.shape[-2]
    mats = {k: torch.as_tensor(v, dtype=states.dtype, device=states.device) for k, v in comfort_matrices(n).items()}

    def filt(name: str, y: Tensor) -> Tensor:  # (..., n) -> (..., n)
        out = y @ mats[name].T
        return torch.round(out, decimals=DECIMALS) if rounded else out

    ax = states[..., StateIndex.ACCELERATION_X]
    ay = states[..., StateIndex.ACCELERATION_Y]
    # hypot's gradient is NaN at (0, 0); the guard only exists where gradients are wanted
    magnitude = torch.hypot(ax, ay) if rounded else torch.sqrt(ax * ax + ay * ay + 1e-12)
    heading = phase_unwrap(states[..., StateIndex.HEADING])
    signals = [
        filt("accel", ax),
        filt("accel", ay),
        filt("jerk", filt("accel_smooth", magnitude)),
        filt("jerk", filt("accel_smooth", ax)),
        filt("yaw_accel", heading),
        filt("yaw_rate", heading),
    ]
    return torch.stack(signals, -2)


def comfort_checks(states: Tensor) -> Tensor:
    """The six v1 comfort checks on simulated rear-axle states.

    Args:
        states: (..., 41, 11) simulated states (StateIndex layout) at t = 0.1 i s.

    Returns:
        (..., 6) bool: lon. accel, lat. accel, jerk magnitude, lon. jerk, yaw accel, yaw rate
        within their strict bounds at every sample.
    """
    signals = comfort_signals(states)
    checks = [_within(signals[..., k, :], bounds) for k, bounds in enumerate(COMFORT_BOUNDS)]
    return torch.stack(checks, -1)
