"""The NAVSIM v1 motion model, batched: 8 poses -> 41-state 10 Hz grid -> LQR tracker + bicycle.

`shared/specs/pdms.md` sections 3 and 4 (navsim v1.1 ``pdm_simulator.py``, ``batch_lqr.py``,
``batch_lqr_utils.py``, ``batch_kinematic_bicycle.py``). Everything is batched over a flat
leading axis M (scenes x proposals) and runs in float64 by default.

Two exact reformulations keep it fast without changing the maths:

* the velocity fit's normal matrix ``A^T A + lambda R^T R`` does not depend on the reference
  headings (each row pair contributes ``cos^2 + sin^2 = 1``), so the whole fit collapses to one
  constant (40, 40) linear map applied to the along-heading displacements;
* the curvature fit, written in the curvature profile itself (``kappa = L x``), is a symmetric
  tridiagonal system (diagonal speed term plus a path-graph Laplacian), solved per row with a
  vectorised Thomas recursion;
* the ten-step lateral model is a product of ``I + N_k`` with nilpotent ``N_k``, whose
  composition has a closed form in prefix sums.

The plain per-trajectory numpy transcription in `tests/scoring/reference_impl.py` (explicit
matrices, ``pinv``, sequential composition) checks these against the spec to 1e-9.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import torch
from torch import Tensor

from feax.geometry.se2 import (  # wrap_angle: nuplan principal_value, [-pi, pi)
    normalize_angle,
    wrap_angle,
)
from feax.types import PACIFICA

# --------------------------------------------------------------------------------------------
# Constants (pdms.md sections 2-4)
# --------------------------------------------------------------------------------------------
DT = 0.1  # s, simulation step
NUM_STATES = 41  # t = 0.0 .. 4.0 s
NUM_STEPS = NUM_STATES - 1
HORIZON = 10  # LQR tracking horizon (steps)
WHEEL_BASE = PACIFICA.wheel_base  # 3.089 m
MAX_STEER = math.pi / 3
ACCEL_TIME_CONSTANT = 0.2  # s, low-pass of the acceleration command
STEER_TIME_CONSTANT = 0.05  # s, low-pass of the steering command
STOP_V = 0.2  # m/s, stopping-controller threshold (reference and current speed)
STOP_GAIN = 0.5
LON_Q, LON_R = 10.0, 1.0
LAT_Q = (1.0, 10.0, 0.0)
LAT_R = 1.0
JERK_PENALTY = 1e-4  # velocity-fit regulariser weight
CURV_PENALTY = (1e-10, 1e-2)  # curvature-fit penalty on kappa_0, on each kappa rate


class StateIndex:
    """Columns of the 11-entry simulated ego state (navsim ``StateIndex``)."""

    X, Y, HEADING, VELOCITY_X, VELOCITY_Y, ACCELERATION_X, ACCELERATION_Y = range(7)
    STEERING_ANGLE, STEERING_RATE, ANGULAR_VELOCITY, ANGULAR_ACCELERATION = range(7, 11)
    SIZE = 11


def unwrap(angle: Tensor, dim: int = -1) -> Tensor:
    """numpy ``unwrap`` (discontinuity pi, period 2 pi) along `dim`."""
    d = torch.diff(angle, dim=dim)
    dd = wrap_angle(d)
    dd = torch.where((dd == -math.pi) & (d > 0), torch.full_like(dd, math.pi), dd)
    corr = torch.where(d.abs() < math.pi, torch.zeros_like(dd), dd - d)
    first = angle.narrow(dim, 0, 1)
    return torch.cat([first, angle.narrow(dim, 1, angle.shape[dim] - 1) + torch.cumsum(corr, dim)], dim)


# --------------------------------------------------------------------------------------------
# Section 3: relative poses -> 41 global states on the 10 Hz grid
# --------------------------------------------------------------------------------------------
def _query_us() -> np.ndarray:
    times_s = np.arange(0.0, 4.0 + DT, DT)[:NUM_STATES]
    return np.array([int(t * 1e6) for t in times_s], dtype=np.int64)  # truncation, as navsim


def interpolate_states(knots_us: np.ndarray, values: Tensor, angular: Tensor) -> tuple[Tensor, Tensor]:
    """scipy ``interp1d`` (linear) of per-row series at the 41 query times, clipped to the knots.

    Args:
        knots_us: (J,) increasing knot times, integer microseconds (shared by all rows).
        values: (M, J, C) linear (M rows, J knots) channels.
        angular: (M, J) angles; unwrapped, interpolated, then wrapped to [-pi, pi).

    Returns:
        (M, 41, C) linear channels and (M, 41) angles.
    """
    q = np.clip(_query_us(), knots_us[0], knots_us[-1])
    hi = np.clip(np.searchsorted(knots_us, q, side="left"), 1, len(knots_us) - 1)
    lo = hi - 1
    dx = torch.as_tensor((q - knots_us[lo]).astype(np.float64), dtype=values.dtype, device=values.device)
    den = torch.as_tensor((knots_us[hi] - knots_us[lo]).astype(np.float64), dtype=values.dtype, device=values.device)
    lo_t = torch.as_tensor(lo, device=values.device)
    hi_t = torch.as_tensor(hi, device=values.device)

    def lerp(y: Tensor) -> Tensor:  # y (M, J, C)
        y_lo, y_hi = y[:, lo_t], y[:, hi_t]
        return (y_hi - y_lo) / den[:, None] * dx[:, None] + y_lo

    lin = lerp(values)
    ang = wrap_angle(lerp(unwrap(angular, -1).unsqueeze(-1)).squeeze(-1))
    return lin, ang


PROPOSAL_KNOTS_US = np.arange(9, dtype=np.int64) * 500_000  # t0 + 8 poses at 0.5 s
REFERENCE_KNOTS_US = np.arange(51, dtype=np.int64) * 100_000  # PDM-Closed: 51 states at 0.1 s


def proposal_reference_poses(trajectories: Tensor) -> Tensor:
    """8 relative poses (t = 0.5 .. 4.0 s) -> 41 tracking-reference poses at t = 0 .. 4 s.

    The scene frame is the t0 rear-axle frame, so the t0 ego pose is the origin and the SE(2)
    composition of section 3.2 reduces to re-wrapping the heading.

    Args:
        trajectories: (M, 8, 3) poses (x, y, heading), metres / radians.

    Returns:
        (M, 41, 3) poses.
    """
    M = trajectories.shape[0]
    zero = trajectories.new_zeros(M, 1, 3)
    poses = torch.cat([zero, trajectories], 1)
    heading = normalize_angle(poses[..., 2])
    knots = (
        PROPOSAL_KNOTS_US
        if trajectories.shape[1] == 8
        else np.arange(trajectories.shape[1] + 1, dtype=np.int64) * 500_000
    )
    xy, th = interpolate_states(knots, poses[..., :2], heading)
    return torch.cat([xy, th.unsqueeze(-1)], -1)


def pdm_closed_reference_poses(reference: Tensor) -> Tensor:
    """(M, 51, 3) PDM-Closed poses at 0.1 s -> (M, 41, 3) tracking reference (t = 0 .. 4 s)."""
    xy, th = interpolate_states(REFERENCE_KNOTS_US, reference[..., :2], reference[..., 2])
    return torch.cat([xy, th.unsqueeze(-1)], -1)


# --------------------------------------------------------------------------------------------
# Section 4.1: reference velocity and curvature profiles
# --------------------------------------------------------------------------------------------
def velocity_fit_matrices(m: int = NUM_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """navsim v1.1's velocity-fit regulariser R ((m-2, m)) and the banded design pattern.

    Returns:
        R: (m - 2, m), R[i, i+1] = -1 for i < m - 2, plus R[m-3, m-1] = +1 (pdms.md 4.1: navsim
            overwrites its +1 band with the -1 band, leaving one +1 in the last row).
        T: (m, m) with T[k, 0] = dt and T[k, j] = dt^2 for 1 <= j <= k: A's column factors.
    """
    R = np.zeros((m - 2, m))
    for i in range(m - 2):
        R[i, i + 1] = -1.0
    R[m - 3, m - 1] = 1.0
    T = np.zeros((m, m))
    T[:, 0] = DT
    for k in range(m):
        T[k, 1 : k + 1] = DT * DT
    return R, T


@lru_cache(maxsize=None)
def _velocity_map(m: int = NUM_STEPS) -> np.ndarray:
    """(m, m) W with v_profile = W p, p_k = cos(th_k) dx_k + sin(th_k) dy_k (float64)."""
    R, T = velocity_fit_matrices(m)
    normal = T.T @ T + JERK_PENALTY * R.T @ R  # A^T A: cos^2 + sin^2 = 1 per row pair
    z_of_p = np.linalg.pinv(normal) @ T.T  # z = (A^T A + l R^T R)^+ A^T y, A^T y = T^T p
    prof = np.zeros((m, m))  # v_k = v_0 + dt * sum_{j<k} a_j
    prof[:, 0] = 1.0
    for k in range(m):
        prof[k, 1 : k + 1] = DT
    return prof @ z_of_p


def fit_profiles(ref: Tensor) -> tuple[Tensor, Tensor]:
    """Velocity and curvature profiles of the tracking reference (pdms.md 4.1).

    Args:
        ref: (M, 41, 3) reference poses.

    Returns:
        (M, 40) velocity profile, m/s, and (M, 40) curvature profile, 1/m, in `ref`'s dtype
        (always solved in float64: the 1e-10 penalty on kappa_0 vanishes in float32).
    """
    out_dtype = ref.dtype
    ref = ref.to(torch.float64)
    dxy = ref[:, 1:, :2] - ref[:, :-1, :2]
    th = ref[:, :-1, 2]
    dth = normalize_angle(ref[:, 1:, 2] - ref[:, :-1, 2])
    p = torch.cos(th) * dxy[..., 0] + torch.sin(th) * dxy[..., 1]
    W = torch.as_tensor(_velocity_map(NUM_STEPS), dtype=ref.dtype, device=ref.device)
    v = p @ W.T
    # curvature fit in kappa itself: min |D kappa - dth|^2 + 1e-10 kappa_0^2 + 1e-2/dt^2 |diff kappa|^2
    # with D = diag(v dt): (D^2 + Lap) kappa = D dth, Lap tridiagonal
    d = v * DT
    w = CURV_PENALTY[1] / (DT * DT)
    m = d.shape[1]
    diag = d * d
    diag = diag + torch.cat([d.new_full((1,), w), d.new_full((m - 2,), 2 * w), d.new_full((1,), w)])
    diag[:, 0] = diag[:, 0] + CURV_PENALTY[0]
    rhs = d * dth
    kappa = _solve_tridiagonal_constant_off(diag, -w, rhs)
    return v.to(out_dtype), kappa.to(out_dtype)


def _solve_tridiagonal_constant_off(diag: Tensor, off: float, rhs: Tensor) -> Tensor:
    """Thomas algorithm, rows in parallel: (M, m) diagonal, scalar off-diagonal, (M, m) rhs."""
    m = diag.shape[1]
    denom = diag[:, 0]
    c = [off / denom]
    g = [rhs[:, 0] / denom]
    for i in range(1, m):
        denom = diag[:, i] - off * c[i - 1]
        c.append(off / denom)
        g.append((rhs[:, i] - off * g[i - 1]) / denom)
    x = [g[m - 1]]  # back substitution, built from the last row up
    for i in range(m - 2, -1, -1):
        x.append(g[i] - c[i] * x[-1])
    return torch.stack(x[::-1], 1)


# --------------------------------------------------------------------------------------------
# Sections 4.2-4.3: tracker and bicycle model
# --------------------------------------------------------------------------------------------
def _curvature_windows(kappa: Tensor) -> Tensor:
    """(M, 40) profile -> (M, 40, 10) per-step windows kappa[i:r], padded with kappa[r]."""
    i = torch.arange(NUM_STEPS, device=kappa.device)[:, None]
    k = torch.arange(HORIZON, device=kappa.device)[None, :]
    r = torch.clamp(i + HORIZON, max=NUM_STEPS - 1)
    idx = torch.where(i + k < r, i + k, r)  # (40, 10)
    return kappa[:, idx]


def _horizon_tensors(dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    """Constants of the closed-form composition: S (10, 10) with S[j, k] = [j > k] (so that
    ``(a @ S)[k] = sum_{j>k} a_j``) and the step indices 0..9."""
    ar = torch.arange(HORIZON, device=device)
    strict_after = (ar[:, None] > ar[None, :]).to(dtype)
    return strict_after, ar.to(dtype)


def simulate(initial_state: Tensor, reference: Tensor) -> Tensor:
    """Track 41 reference poses with the LQR tracker and the kinematic bicycle model.

    Args:
        initial_state: (M, 11) s_0 in the StateIndex layout (steering, rates 0 as in navsim).
        reference: (M, 41, 3) reference poses (x, y, heading) at t = 0 .. 4 s.

    Returns:
        (M, 41, 11) simulated states; row 0 is `initial_state`.
    """
    S = StateIndex
    dtype, device = reference.dtype, reference.device
    v_prof, k_prof = fit_profiles(reference)
    k_win = _curvature_windows(k_prof)  # (M, 40, 10)
    r_idx = torch.clamp(torch.arange(NUM_STEPS, device=device) + HORIZON, max=NUM_STEPS - 1)
    v_ref_all = v_prof[:, r_idx]  # (M, 40)
    strict_after, kk = _horizon_tensors(dtype, device)
    cos_r, sin_r = torch.cos(reference[..., 2]), torch.sin(reference[..., 2])

    x, y, th = initial_state[:, S.X], initial_state[:, S.Y], initial_state[:, S.HEADING]
    vx, ax = initial_state[:, S.VELOCITY_X], initial_state[:, S.ACCELERATION_X]
    steer, omega = initial_state[:, S.STEERING_ANGLE], initial_state[:, S.ANGULAR_VELOCITY]
    lon_gain = (HORIZON * DT) * LON_Q / ((HORIZON * DT) * LON_Q * (HORIZON * DT) + LON_R)
    a_gain = DT / (DT + ACCEL_TIME_CONSTANT)
    s_gain = DT / (DT + STEER_TIME_CONSTANT)
    q0, q1, _ = LAT_Q
    out = [initial_state]
    for i in range(NUM_STEPS):
        # -- tracker (4.2)
        ex, ey = x - reference[:, i, 0], y - reference[:, i, 1]
        e_lat = -ex * sin_r[:, i] + ey * cos_r[:, i]
        e_head = wrap_angle(th - reference[:, i, 2])
        v_ref = v_ref_all[:, i]
        stop = (v_ref <= STOP_V) & (vx <= STOP_V)
        a_lqr = -lon_gain * (vx - v_ref)
        # lateral: Phi_k = I + N_k, N_k = [[0, a_k, 0], [0, 0, b_k], [0, 0, 0]], a_k = u_k dt,
        # b_k = u_k dt / L; products of three or more N vanish.
        u = vx[:, None] + kk[None, :] * DT * a_lqr[:, None]  # (M, 10)
        ak = u * DT
        bk = ak / WHEEL_BASE
        ck = -u * k_win[:, i] * DT  # affine term on the heading error
        sum_a = ak.sum(1)
        # A = Phi_9 .. Phi_0: A01 = sum a, A12 = sum b, A02 = sum_{j>k} a_j b_k
        a_after = ak @ strict_after  # (M, 10): sum_{j>k} a_j
        ab = a_after * bk
        A02 = ab.sum(1)
        A12 = bk.sum(1)
        # B = sum_k (Phi_9 .. Phi_{k+1}) Gamma, Gamma = [0, 0, dt]: B0 = dt sum_i i a_after(i) b_i,
        # B1 = dt sum_i i b_i (entry i appears for each of the i earlier k)
        B0 = DT * (ab @ kk)
        B1 = DT * (bk @ kk)
        g0 = (ck * a_after).sum(1)
        g1 = ck.sum(1)
        e0 = e_lat + sum_a * e_head + A02 * steer + g0
        e1 = normalize_angle(e_head + A12 * steer + g1)
        # Q = diag(1, 10, 0): the (wrapped) steering entry of the free response carries no weight
        sr_lqr = -(B0 * q0 * e0 + B1 * q1 * e1) / (B0 * q0 * B0 + B1 * q1 * B1 + LAT_R)
        a_cmd = torch.where(stop, -STOP_GAIN * (vx - v_ref), a_lqr)
        sr_cmd = torch.where(stop, torch.zeros_like(sr_lqr), sr_lqr)
        # -- bicycle (4.3)
        a_new = ax + a_gain * (a_cmd - ax)
        steer_ideal = steer + DT * sr_cmd
        steer_lp = steer + s_gain * (steer_ideal - steer)
        sr_new = (steer_lp - steer) / DT
        x_new = x + DT * (vx * torch.cos(th))
        y_new = y + DT * (vx * torch.sin(th))
        th_new = wrap_angle(th + DT * (vx * torch.tan(steer) / WHEEL_BASE))
        vx_new = vx + DT * a_new
        steer_new = torch.clamp(steer + DT * sr_new, -MAX_STEER, MAX_STEER)
        omega_new = vx_new * torch.tan(steer_new) / WHEEL_BASE
        alpha_new = (omega_new - omega) / DT
        zero = torch.zeros_like(x)
        out.append(
            torch.stack([x_new, y_new, th_new, vx_new, zero, a_new, zero, steer_new, sr_new, omega_new, alpha_new], -1)
        )
        x, y, th, vx, ax, steer, omega = x_new, y_new, th_new, vx_new, a_new, steer_new, omega_new
    return torch.stack(out, 1)


def track_plans(plans: Tensor, velocity: Tensor, acceleration: Tensor) -> Tensor:
    """What the scorer's tracker makes of plans: their 41 tracking-reference poses
    (`proposal_reference_poses`) tracked from the t0 state (`initial_states`, `simulate`).

    Args:
        plans: (M, H, 3) poses at t = 0.5 .. 0.5 H s in the t0 rear-axle frame, metres / radians.
        velocity, acceleration: (M, 2) body-frame t0 velocity (m/s) and acceleration (m/s^2).

    Returns:
        (M, 41, 11) states at t = 0 .. 4 s, row 0 the initial state; differentiable in `plans`.
    """
    return simulate(initial_states(velocity, acceleration), proposal_reference_poses(plans))


def initial_states(velocity: Tensor, acceleration: Tensor) -> Tensor:
    """s_0 at the origin of the t0 rear-axle frame.

    Args:
        velocity: (M, 2) body-frame (v_x, v_y), m/s.
        acceleration: (M, 2) body-frame (a_x, a_y), m/s^2.

    Returns:
        (M, 11) states: pose 0, the log's velocity and acceleration, steering and rates 0.
    """
    s = velocity.new_zeros(velocity.shape[0], StateIndex.SIZE)
    s[:, StateIndex.VELOCITY_X : StateIndex.VELOCITY_Y + 1] = velocity
    s[:, StateIndex.ACCELERATION_X : StateIndex.ACCELERATION_Y + 1] = acceleration
    return s
