"""Traffic and the expert: IDM vehicles on lane paths, pedestrians, and the kinematic-bicycle ego.

Everything runs at 10 Hz over t = -1.5 ... 5.0 s (66 states, index 15 is t0) in the map's
world frame. Vehicles move along their stream's path in arc length with the Intelligent Driver
Model (scripted braking, stops and queue starts on top); the ego is a kinematic bicycle (Pacifica
wheelbase) whose steering tracks its path (curvature feed-forward plus lateral / heading error
feedback, steering-rate limited) and whose speed follows IDM behind its leaders, a
curvature-aware speed envelope and virtual stop lines before crossing pedestrians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from feax.data.synthetic.paths import Path
from feax.geometry.se2 import wrap_angle_np
from feax.types import PACIFICA, AgentType

DT = 0.1
T0_INDEX = 15  # t = 0 s
NUM_STEPS = 66  # t = -1.5 ... 5.0 s
TIMES = (np.arange(NUM_STEPS) - T0_INDEX) * DT


class PathLookup(Protocol):
    """paths[k]: the path of stream k (a list, or a lazy view of a map's streams)."""

    def __getitem__(self, k: int, /) -> Path: ...


@dataclass
class IDMParams:
    """Intelligent Driver Model: a = a_max [1 - (v/v0)^delta - (s*/gap)^2]."""

    a_max: float = 1.5  # m/s^2
    b: float = 2.0  # comfortable deceleration, m/s^2
    s0: float = 2.0  # minimum gap, m
    T: float = 1.4  # time headway, s
    delta: float = 4.0


@dataclass
class Vehicle:
    """A traffic vehicle on a stream path; s is its box centre's arc length at t = -1.5 s.

    behaviour: "cruise" (IDM), "brake" (decelerate at `decel` from `t_event` until `v_after`),
    "stopped" (never moves), "hold" (stands still until `t_go`, then IDM; queues).
    """

    stream: int
    s: float
    v: float
    v_des: float
    length: float = 4.6
    width: float = 1.9
    behaviour: str = "cruise"
    t_event: float = 0.0
    decel: float = 3.0
    v_after: float = 0.0
    t_go: float = 1e9
    idm: IDMParams = field(default_factory=IDMParams)
    agent_type: int = AgentType.VEHICLE


@dataclass
class Pedestrian:
    """A pedestrian walking a straight line from `start` (x, y) at `speed` along `heading`, from t_start."""

    start: tuple[float, float]
    heading: float
    speed: float
    t_start: float
    route_s: float  # where the line crosses the ego route
    length: float = 0.6
    width: float = 0.7


def idm_accel(
    v: np.ndarray, v_des: np.ndarray, gap: np.ndarray, v_lead: np.ndarray, p_a, p_b, p_s0, p_T, delta=4.0
) -> np.ndarray:
    """IDM acceleration (arrays broadcast); `gap` is bumper to bumper, inf when nothing leads."""
    v = np.maximum(v, 0.0)
    s_star = p_s0 + np.maximum(0.0, v * p_T + v * (v - v_lead) / (2.0 * np.sqrt(p_a * p_b)))
    free = 1.0 - (v / np.maximum(v_des, 0.1)) ** delta
    inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
    return p_a * (free - inter)


def simulate_vehicles(vehicles: list[Vehicle], paths: PathLookup) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll the traffic vehicles out.

    Returns:
        poses (NUM_STEPS, N, 3) box centre (x, y, heading) world frame; speeds (NUM_STEPS, N);
        arc lengths along their stream paths (NUM_STEPS, N).
    """
    N = len(vehicles)
    if N == 0:
        return np.zeros((NUM_STEPS, 0, 3)), np.zeros((NUM_STEPS, 0)), np.zeros((NUM_STEPS, 0))
    s = np.array([a.s for a in vehicles], np.float64)
    v = np.array([a.v for a in vehicles], np.float64)
    v_des = np.array([a.v_des for a in vehicles])
    L = np.array([a.length for a in vehicles])
    pa = np.array([a.idm.a_max for a in vehicles])
    pb = np.array([a.idm.b for a in vehicles])
    ps0 = np.array([a.idm.s0 for a in vehicles])
    pT = np.array([a.idm.T for a in vehicles])
    stream = np.array([a.stream for a in vehicles])
    stopped = np.array([a.behaviour == "stopped" for a in vehicles])
    brake = np.array([a.behaviour == "brake" for a in vehicles])
    hold = np.array([a.behaviour == "hold" for a in vehicles])
    t_event = np.array([a.t_event for a in vehicles])
    decel = np.array([a.decel for a in vehicles])
    v_after = np.array([a.v_after for a in vehicles])
    t_go = np.array([a.t_go for a in vehicles])
    # leaders never change (nobody overtakes inside a stream): the next vehicle ahead on the same stream
    leader = np.full(N, -1)
    for k in np.unique(stream):
        idx = np.flatnonzero(stream == k)
        order = idx[np.argsort(s[idx])]
        leader[order[:-1]] = order[1:]
    has_lead = leader >= 0
    li = np.where(has_lead, leader, 0)
    s_hist = np.zeros((NUM_STEPS, N))
    v_hist = np.zeros((NUM_STEPS, N))
    braking = np.zeros(N, bool)
    # loop invariants (the same arithmetic as inside the loop, hoisted)
    half_len = 0.5 * (L[li] + L)
    sq_ab = 2.0 * np.sqrt(pa * pb)
    v_des_safe = np.maximum(v_des, 0.1)
    any_brake, any_hold = bool(brake.any()), bool((stopped | hold).any())
    no_brake_stop = v_after < 0.05
    for i in range(NUM_STEPS):
        t = TIMES[i]
        s_hist[i], v_hist[i] = s, v
        gap = np.where(has_lead, s[li] - s - half_len, np.inf)
        # IDM (as `idm_accel`)
        vp = np.maximum(v, 0.0)
        s_star = ps0 + np.maximum(0.0, vp * pT + vp * (vp - np.where(has_lead, v[li], 0.0)) / sq_ab)
        inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
        a = pa * ((1.0 - (vp / v_des_safe) ** 4.0) - inter)
        if any_brake:
            braking |= brake & (t >= t_event)
            a = np.where(braking & (v > v_after), np.minimum(a, -decel), a)
            a = np.where(braking & (v <= v_after) & no_brake_stop, np.minimum(a, 0.0), a)
        if any_hold:
            held = stopped | (hold & (t < t_go))
            a = np.where(held, 0.0, np.clip(a, -8.0, 3.0))
            v_new = np.where(held, 0.0, np.maximum(v + a * DT, 0.0))
        else:
            a = np.clip(a, -8.0, 3.0)
            v_new = np.maximum(v + a * DT, 0.0)
        s = s + 0.5 * (v + v_new) * DT
        v = v_new
    poses = np.zeros((NUM_STEPS, N, 3))
    for k in np.unique(stream):
        idx = np.flatnonzero(stream == k)
        poses[:, idx] = paths[k].at(s_hist[:, idx])
    return poses, v_hist, s_hist


def pedestrian_states(peds: list[Pedestrian]) -> np.ndarray:
    """(NUM_STEPS, P, 3) centre poses; a pedestrian stands at its start until t_start."""
    if not peds:
        return np.zeros((NUM_STEPS, 0, 3))
    out = np.zeros((NUM_STEPS, len(peds), 3))
    for k, p in enumerate(peds):
        d = np.maximum(0.0, TIMES - p.t_start) * p.speed
        out[:, k, 0] = p.start[0] + d * math.cos(p.heading)
        out[:, k, 1] = p.start[1] + d * math.sin(p.heading)
        out[:, k, 2] = p.heading
    return out


@dataclass
class EgoParams:
    """Expert ego: IDM and tracker settings (randomised per scene)."""

    idm: IDMParams = field(default_factory=IDMParams)
    a_lat: float = 2.2  # comfortable lateral acceleration for the curve speed envelope, m/s^2
    b_env: float = 1.3  # deceleration used to anticipate curves, m/s^2
    v_cruise: float = 13.0  # desired speed on free road, m/s
    track_len: float = 4.0  # tracker length scale, m (critically damped in arc length)
    steer_rate: float = 0.8  # rad/s
    max_steer: float = 0.48  # rad; atan(3.089 / 6.1): no tighter than the 6 m turning radius
    stop_decel: float = 2.2  # m/s^2: braking for standing obstacles starts when stopping needs this


def speed_envelope(path: Path, v_cruise: float, a_lat: float, b: float) -> np.ndarray:
    """(M,) the highest speed at each path sample that respects |kappa| v^2 <= a_lat and can be
    reached from anywhere behind by braking at `b` (backward pass)."""
    k = np.abs(path.kappa)
    v = np.minimum(v_cruise, np.sqrt(a_lat / np.maximum(k, 1e-6)))
    # backward pass: v_i <= sqrt(v_{i+1}^2 + 2 b ds); vectorised as a running minimum in v^2 + 2 b s
    q = v**2 + 2.0 * b * path.s
    q = np.minimum.accumulate(q[::-1])[::-1]
    return np.sqrt(np.maximum(q - 2.0 * b * path.s, 0.0))


@dataclass
class StopLine:
    """A virtual standing obstacle on the ego path at arc length s, active over [t_on, t_off)."""

    s: float
    t_on: float
    t_off: float


def simulate_ego(
    path: Path,
    s_init: float,
    v_init: float,
    params: EgoParams,
    lead_s: np.ndarray,
    lead_v: np.ndarray,
    lead_len: np.ndarray,
    stop_lines: Sequence[StopLine] = (),
) -> dict[str, np.ndarray]:
    """Kinematic-bicycle expert along `path` from rear-axle arc length `s_init` at t = -1.5 s.

    Args:
        lead_s, lead_v: (NUM_STEPS, N) arc length (box centre) and speed of the N vehicles on
            the ego path (its IDM leaders); lead_len (N,) their lengths.
        stop_lines: virtual obstacles (pedestrian crossings).

    Returns:
        dict with "pose" (NUM_STEPS, 3) rear-axle x, y, heading; "v", "a", "steer", "yaw_rate"
        (NUM_STEPS,); "s" (NUM_STEPS,) tracked arc length.
    """
    L = PACIFICA.wheel_base
    front = PACIFICA.front_length
    X = path.xy[:, 0].tolist()
    Y = path.xy[:, 1].tolist()
    H = path.heading.tolist()
    K = path.kappa.tolist()
    env = speed_envelope(path, params.v_cruise, params.a_lat, params.b_env).tolist()
    ds = path.ds
    M = len(X) - 1
    p = params.idm
    sq_ab = 2.0 * math.sqrt(p.a_max * p.b)

    def ref(s: float) -> tuple[float, float, float, float, float]:
        f = min(max(s / ds, 0.0), M - 1e-9)
        i = int(f)
        a = f - i
        return (
            X[i] + a * (X[i + 1] - X[i]),
            Y[i] + a * (Y[i + 1] - Y[i]),
            H[i] + a * (H[i + 1] - H[i]),
            K[i] + a * (K[i + 1] - K[i]),
            env[i] + a * (env[i + 1] - env[i]),
        )

    x, y, h, kap, _ = ref(s_init)
    s = s_init
    v = v_init
    steer = math.atan(L * kap)
    a_prev = 0.0
    stopping = False
    out_pose = np.zeros((NUM_STEPS, 3))
    out_v = np.zeros(NUM_STEPS)
    out_a = np.zeros(NUM_STEPS)
    out_steer = np.zeros(NUM_STEPS)
    out_s = np.zeros(NUM_STEPS)
    n_lead = lead_s.shape[1] if lead_s.ndim == 2 else 0
    ls = lead_s.tolist() if n_lead else []
    lv = lead_v.tolist() if n_lead else []
    llen = list(lead_len) if n_lead else []
    for i in range(NUM_STEPS):
        t = TIMES[i]
        # project onto the path (one Newton step along the tangent is exact to O(e * kappa))
        rx, ry, rh, rk, rv = ref(s)
        c, sn = math.cos(rh), math.sin(rh)
        s += (x - rx) * c + (y - ry) * sn
        rx, ry, rh, rk, rv = ref(s)
        c, sn = math.cos(rh), math.sin(rh)
        e_lat = -(x - rx) * sn + (y - ry) * c
        e_h = float(wrap_angle_np(h - rh))
        # speed: IDM behind the nearest leader / stop line, capped by the curvature envelope ahead
        gap, v_l = math.inf, 0.0
        front_s = s + front
        for k in range(n_lead):
            g = ls[i][k] - 0.5 * llen[k] - front_s
            if -3.0 < g < gap:
                gap, v_l = g, lv[i][k]
        for sl in stop_lines:
            if sl.t_on <= t < sl.t_off:
                g = sl.s - front_s
                if -0.5 < g < gap:
                    gap, v_l = max(g, 0.05), 0.0
        _, _, _, _, v_env = ref(s + 1.0)
        v_des = max(0.1, v_env)
        if v > v_des:
            a_free = max(-3.0, 1.5 * (v_des - v))
        else:
            a_free = p.a_max * (1.0 - (v / v_des) ** p.delta)
        a = a_free
        if not (gap < math.inf and v_l < 0.3):
            stopping = False
        if gap < math.inf and v_l < 0.3:
            # something standing ahead (a vehicle, a queue, a stop line): drive on until stopping
            # needs `stop_decel`, then brake at the constant deceleration that comes to rest at the
            # minimum gap (late, firm stops as drivers make them; IDM would creep for seconds)
            # room to the stopping point, less what the jerk-limited brake ramp (~0.35 s) covers
            room = gap - p.s0 - 0.35 * v
            if room <= 0.3:
                a = min(a, -v / DT)
            else:
                stopping = stopping or v * v / (2.0 * room) >= params.stop_decel  # latched until the obstacle goes
                if stopping:
                    # 15 % firmer than needed and never softer than 0.9 stop_decel while moving:
                    # stop a little short rather than creep or brake hard at the end
                    a_brake = max(
                        1.15 * v * v / (2.0 * max(gap - p.s0, 0.2)), 0.9 * params.stop_decel if v > 0.3 else v / DT
                    )
                    a = min(a, -a_brake)
        elif gap < math.inf:
            s_star = p.s0 + max(0.0, v * p.T + v * (v - v_l) / sq_ab)
            a = min(a, p.a_max * (1.0 - (v / v_des) ** p.delta - (s_star / max(gap, 0.05)) ** 2))
        a = min(max(a, -6.0), p.a_max)
        # jerk limit keeps the expert comfortable (and the PDM comfort checks passing)
        a = min(max(a, a_prev - 0.6), a_prev + 0.6) if v > 0.3 else a
        if v <= 0.0 and a < 0.0:
            a = 0.0
        # steering: curvature feed-forward + critically damped feedback on lateral/heading error
        ell = max(params.track_len, 0.5 * v)
        k_cmd = rk - (2.0 / ell) * math.sin(e_h) - e_lat / (ell * ell)
        target = math.atan(L * k_cmd)
        target = min(max(target, -params.max_steer), params.max_steer)
        dmax = params.steer_rate * DT
        steer += min(max(target - steer, -dmax), dmax)
        out_pose[i] = (x, y, h)
        out_v[i] = v
        out_a[i] = a
        out_steer[i] = steer
        out_s[i] = s
        # kinematic bicycle, rear-axle reference, midpoint integration over the step
        v_new = max(0.0, v + a * DT)
        v_mid = 0.5 * (v + v_new)
        yaw_rate = v_mid * math.tan(steer) / L
        h_mid = h + 0.5 * yaw_rate * DT
        x += v_mid * math.cos(h_mid) * DT
        y += v_mid * math.sin(h_mid) * DT
        h += yaw_rate * DT
        if v_new == 0.0 and v > 0.0:
            a = -v / DT
        v = v_new
        a_prev = a
    yaw = out_v * np.tan(out_steer) / L
    return {"pose": out_pose, "v": out_v, "a": out_a, "steer": out_steer, "yaw_rate": yaw, "s": out_s}
