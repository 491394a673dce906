"""A plain, single-trajectory numpy transcription of pdms.md sections 3-4 (test reference only).

Written literally from the spec: explicit least-squares matrices solved with ``pinv``, the
sequential ten-step lateral composition, python loops. It shares no code with
`feax.scoring.simulator`.
"""

from __future__ import annotations

import math

import numpy as np

DT = 0.1
L = 3.089


def principal(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def interp_poses(knots_s, poses, query_s):
    """Linear x, y; unwrapped heading; query times truncated to microseconds and clipped."""
    k_us = np.array([int(round(t * 1e6)) for t in knots_s], dtype=np.int64)
    q_us = np.clip(np.array([int(t * 1e6) for t in query_s], dtype=np.int64), k_us[0], k_us[-1])
    out = np.zeros((len(q_us), 3))
    unwrapped = np.unwrap(poses[:, 2])
    for n, q in enumerate(q_us):
        hi = int(np.clip(np.searchsorted(k_us, q, side="left"), 1, len(k_us) - 1))
        lo = hi - 1
        for c, series in enumerate((poses[:, 0], poses[:, 1], unwrapped)):
            slope = (series[hi] - series[lo]) / float(k_us[hi] - k_us[lo])
            out[n, c] = slope * float(q - k_us[lo]) + series[lo]
    out[:, 2] = principal(out[:, 2])
    return out


def proposal_to_grid(traj8):
    poses = np.concatenate([np.zeros((1, 3)), np.asarray(traj8, np.float64)])
    poses[:, 2] = np.arctan2(np.sin(poses[:, 2]), np.cos(poses[:, 2]))
    return interp_poses([0.5 * k for k in range(9)], poses, np.arange(0.0, 4.0 + DT, DT)[:41])


def reference_to_grid(ref51):
    return interp_poses([0.1 * k for k in range(51)], np.asarray(ref51, np.float64), np.arange(0.0, 4.0 + DT, DT)[:41])


def profiles(ref):
    M = 40
    dxy = ref[1:, :2] - ref[:-1, :2]
    th = ref[:-1, 2]
    dth = np.arctan2(np.sin(ref[1:, 2] - ref[:-1, 2]), np.cos(ref[1:, 2] - ref[:-1, 2]))
    # velocity fit: rows (x_k, y_k) interleaved
    A = np.zeros((2 * M, M))
    y = np.zeros(2 * M)
    for k in range(M):
        for r, trig in enumerate((np.cos(th[k]), np.sin(th[k]))):
            A[2 * k + r, 0] = DT * trig
            for j in range(1, k + 1):
                A[2 * k + r, j] = DT * DT * trig
            y[2 * k + r] = dxy[k, r]
    R = np.zeros((M - 2, M))
    for i in range(M - 2):
        R[i, i + 1] = -1.0
    R[M - 3, M - 1] = 1.0
    z = np.linalg.pinv(A.T @ A + 1e-4 * R.T @ R) @ A.T @ y
    v = np.zeros(M)
    v[0] = z[0]
    for k in range(1, M):
        v[k] = v[k - 1] + DT * z[k]
    # curvature fit
    C = np.zeros((M, M))
    for k in range(M):
        C[k, 0] = v[k] * DT
        for j in range(1, k + 1):
            C[k, j] = v[k] * DT * DT
    Q = np.diag([1e-10] + [1e-2] * (M - 1))
    w = np.linalg.pinv(C.T @ C + Q) @ C.T @ dth
    kappa = np.zeros(M)
    kappa[0] = w[0]
    for k in range(1, M):
        kappa[k] = kappa[k - 1] + DT * w[k]
    return v, kappa


def simulate_one(s0, ref):
    """s0 (11,), ref (41, 3) -> (41, 11)."""
    v_prof, k_prof = profiles(ref)
    s = np.array(s0, np.float64)
    out = [s.copy()]
    for i in range(40):
        x, y, th, vx = s[0], s[1], s[2], s[3]
        ax, steer, omega = s[5], s[7], s[9]
        xr, yr, thr = ref[i]
        e_lat = -(x - xr) * math.sin(thr) + (y - yr) * math.cos(thr)
        e_th = principal(th - thr)
        xi = np.array([e_lat, e_th, steer])
        r = min(i + 10, 39)
        v_ref = v_prof[r]
        kap = list(k_prof[i:r]) + [k_prof[r]] * (10 - len(k_prof[i:r]))
        if v_ref <= 0.2 and vx <= 0.2:
            a_cmd, sr_cmd = -0.5 * (vx - v_ref), 0.0
        else:
            Bl = 10 * DT
            a_cmd = -(Bl * 10.0 * (vx - v_ref)) / (Bl * 10.0 * Bl + 1.0)
            Am = np.eye(3)
            Bm = np.zeros(3)
            g = np.zeros(3)
            gamma = np.array([0.0, 0.0, DT])
            for k in range(10):
                u = vx + k * DT * a_cmd
                Phi = np.eye(3)
                Phi[0, 1] = u * DT
                Phi[1, 2] = u * DT / L
                c = np.array([0.0, -u * kap[k] * DT, 0.0])
                Am = Phi @ Am
                Bm = Phi @ Bm + gamma
                g = Phi @ g + c
            e = Am @ xi + g
            e[1] = math.atan2(math.sin(e[1]), math.cos(e[1]))
            e[2] = math.atan2(math.sin(e[2]), math.cos(e[2]))
            Q = np.diag([1.0, 10.0, 0.0])
            sr_cmd = -(Bm @ Q @ e) / (Bm @ Q @ Bm + 1.0)
        a_new = ax + DT / (DT + 0.2) * (a_cmd - ax)
        steer_ideal = steer + DT * sr_cmd
        steer_lp = steer + DT / (DT + 0.05) * (steer_ideal - steer)
        sr_new = (steer_lp - steer) / DT
        n = np.zeros(11)
        n[0] = x + DT * vx * math.cos(th)
        n[1] = y + DT * vx * math.sin(th)
        n[2] = principal(th + DT * vx * math.tan(steer) / L)
        n[3] = vx + DT * a_new
        n[5] = a_new
        n[7] = min(max(steer + DT * sr_new, -math.pi / 3), math.pi / 3)
        n[8] = sr_new
        n[9] = n[3] * math.tan(n[7]) / L
        n[10] = (n[9] - omega) / DT
        s = n
        out.append(s.copy())
    return np.stack(out)
