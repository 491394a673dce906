"""PDM-Closed, the reference planner of the PDM score (`shared/specs/pdms.md` section 12).

15 IDM proposals (the centerline and its -1 m / +1 m offsets x 5 target speeds) are unrolled
against a constant-velocity forecast of the t0 agents, simulated with the LQR tracker and
scored with the v1 scorer (EP normalised over the 15); the best proposal's IDM poses (51 states,
0-5 s at 10 Hz) become the scene's ``reference_trajectory``.

The scene format carries the route centerline and the starting lane's speed limit, so steps
12.2.1-12.2.4 (route correction, Dijkstra over lanes) are taken as given. The IDM unroll is a
small sequential loop per scene and runs in numpy; the scoring of all proposals is batched.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from feax.data.batch import collate_scenes, uncollate
from feax.data.limits import clip_text
from feax.data.scene import Scene
from feax.errors import FeaxError
from feax.scoring.simulator import initial_states, simulate
from feax.scoring.subscores import aggregate, normalise_progress, score_states
from feax.types import NUM_AGENT_STEPS, PACIFICA, AgentType, SceneBatch

# section 12.1
LATERAL_OFFSETS = (-1.0, 1.0)  # m, positive = left
SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
FALLBACK_SPEED_LIMIT = 15.0  # m/s
IDM_MIN_GAP = 1.0  # s0, m
IDM_HEADWAY = 1.5  # T, s
IDM_ACCEL_MAX = 1.5  # m/s^2
IDM_DECEL_MAX = 3.0  # b, m/s^2
IDM_EXPONENT = 10.0
DT = 0.1
NUM_TRAJECTORY_STEPS = 50  # 5 s output
FORECAST_RADIUS = 100.0  # m
FORECAST_CAPS = {"vehicle": 50, "pedestrian": 25, "bicycle": 10, "static": 50}
FORECAST_HOLD = 2  # steps: forecast maps at 0.2 s resolution
HL, HW = PACIFICA.half_length, PACIFICA.half_width
RAC = PACIFICA.rear_axle_to_center


# --------------------------------------------------------------------------------------------
# Paths (PDMPath): polyline of (x, y, heading) parameterised by arc length
# --------------------------------------------------------------------------------------------
class _Path:
    def __init__(self, states: np.ndarray) -> None:
        self.xy = np.asarray(states[:, :2], np.float64)
        seg = np.linalg.norm(np.diff(self.xy, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 0])  # repeated vertices carry no arc length
        self.xy = self.xy[keep]
        self.heading = np.unwrap(np.asarray(states[keep, 2], np.float64))
        self.s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.xy, axis=0), axis=1))])
        self.length = float(self.s[-1])

    def interpolate(self, s: np.ndarray) -> np.ndarray:
        """(n,) arc lengths -> (n, 3) poses (linear, heading re-wrapped)."""
        s = np.clip(s, 0.0, self.length)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        h = np.interp(s, self.s, self.heading)
        return np.stack([x, y, (h + math.pi) % (2 * math.pi) - math.pi], -1)

    def project(self, pts: np.ndarray) -> np.ndarray:
        """(n, 2) points -> (n,) arc length of the closest point (first segment on ties)."""
        a = self.xy[:-1]
        d = self.xy[1:] - a
        l2 = (d * d).sum(-1)
        rel = pts[:, None, :] - a[None]
        t = np.clip((rel * d).sum(-1) / np.where(l2 > 0, l2, 1.0), 0.0, 1.0)
        dist = ((rel - t[..., None] * d) ** 2).sum(-1)
        j = dist.argmin(-1)
        return self.s[j] + t[np.arange(len(pts)), j] * np.sqrt(l2[j])


def _offset_path(center: np.ndarray, offset: float) -> np.ndarray:
    h = center[:, 2]
    return np.stack([center[:, 0] - offset * np.sin(h), center[:, 1] + offset * np.cos(h), h], -1)


# --------------------------------------------------------------------------------------------
# Small convex geometry in numpy (quads as (..., 4, 2) corners)
# --------------------------------------------------------------------------------------------
def _corners(x, y, h, hl, hw):
    c, s = np.cos(h), np.sin(h)
    f = np.stack([c * hl, s * hl], -1)
    l = np.stack([-s * hw, c * hw], -1)
    ctr = np.stack([x, y], -1)
    return np.stack([ctr + f + l, ctr - f + l, ctr - f - l, ctr + f - l], -2)


def _sat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closed overlap of convex quads a (..., 4, 2), b (..., 4, 2) (broadcast)."""
    out = np.ones(np.broadcast_shapes(a.shape[:-2], b.shape[:-2]), bool)
    for poly in (a, b):
        for i in range(2):
            e = poly[..., (i + 1) % 4, :] - poly[..., i, :]
            ax = np.stack([-e[..., 1], e[..., 0]], -1)[..., None, :]
            pa = (a * ax).sum(-1)
            pb = (b * ax).sum(-1)
            out &= (pa.max(-1) >= pb.min(-1)) & (pb.max(-1) >= pa.min(-1))
    return out


def _point_segment_dist(p, a, b):
    d = b - a
    l2 = (d * d).sum(-1)
    t = np.clip(((p - a) * d).sum(-1) / np.where(l2 > 0, l2, 1.0), 0.0, 1.0)
    return np.linalg.norm(p - a - t[..., None] * d, axis=-1)


def _quad_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance between convex quads a (4, 2) and b (n, 4, 2): (n,), 0 when overlapping."""
    best = np.full(b.shape[0], np.inf)
    for i in range(4):
        for j in range(4):
            best = np.minimum(best, _point_segment_dist(a[None, i], b[:, j], b[:, (j + 1) % 4]))
            best = np.minimum(best, _point_segment_dist(b[:, i], a[None, j], a[None, (j + 1) % 4]))
    return np.where(_sat(a[None], b), 0.0, best)


def _corridor(path: _Path, s0: float, s1: float) -> np.ndarray:
    """The path piece [s0, s1] buffered by the ego half width (square caps) as (m, 4, 2) rectangles."""
    inner = path.s[(path.s > s0) & (path.s < s1)]
    pts = path.interpolate(np.concatenate([[s0], inner, [s1]]))[:, :2]
    d = np.diff(pts, axis=0)
    n = np.linalg.norm(d, axis=1)
    keep = n > 0
    if not keep.any():
        return np.zeros((0, 4, 2))
    pts_a, pts_b, d, n = pts[:-1][keep], pts[1:][keep], d[keep], n[keep]
    u = d / n[:, None]
    pts_a[0] = pts_a[0] - u[0] * HW  # square caps extend the ends by the half width
    pts_b[-1] = pts_b[-1] + u[-1] * HW
    seg = np.linalg.norm(pts_b - pts_a, axis=1)
    mid = 0.5 * (pts_a + pts_b)
    return _corners(mid[:, 0], mid[:, 1], np.arctan2(u[:, 1], u[:, 0]), seg / 2, np.full(len(seg), HW))


# --------------------------------------------------------------------------------------------
# Forecast and IDM unroll
# --------------------------------------------------------------------------------------------
def _forecast(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Constant-velocity forecast of the t0 detections (section 12.2.5).

    Returns:
        boxes (51, n, 5) held at 0.2 s, types (n,), speeds (n,), headings (n,), collided (n,) bool.
    """
    valid0 = scene.agent_valid[0]
    idx = np.nonzero(valid0)[0]
    b0 = scene.agent_boxes[0, idx].astype(np.float64)
    dist = np.hypot(b0[:, 0] - RAC, b0[:, 1])
    near = dist <= FORECAST_RADIUS
    idx, b0, dist = idx[near], b0[near], dist[near]
    types = scene.agent_types[idx].astype(np.int64)
    keep = np.zeros(len(idx), bool)
    for name, cap in FORECAST_CAPS.items():
        if name == "static":
            sel = np.nonzero(np.isin(types, AgentType.STATIC))[0]
        else:
            sel = np.nonzero(types == getattr(AgentType, name.upper()))[0]
        keep[sel[np.argsort(dist[sel], kind="stable")[:cap]]] = True
    idx, b0, types = idx[keep], b0[keep], types[keep]
    vel = scene.agent_velocity[idx].astype(np.float64)
    vel[np.isin(types, AgentType.STATIC)] = 0.0
    speed = np.hypot(vel[:, 0], vel[:, 1])
    fwd = np.stack([np.cos(b0[:, 2]), np.sin(b0[:, 2])], -1)
    sign = np.where((vel * fwd).sum(-1) < 0, -1.0, 1.0)
    t = (np.arange(NUM_AGENT_STEPS) // FORECAST_HOLD * FORECAST_HOLD) * DT
    boxes = np.repeat(b0[None], NUM_AGENT_STEPS, 0)
    boxes[..., 0] += (sign * speed)[None] * fwd[None, :, 0] * t[:, None]
    boxes[..., 1] += (sign * speed)[None] * fwd[None, :, 1] * t[:, None]
    ego = _corners(np.array(RAC), np.array(0.0), np.array(0.0), HL, HW)
    collided = (
        _sat(ego[None], _corners(b0[:, 0], b0[:, 1], b0[:, 2], b0[:, 3] / 2, b0[:, 4] / 2))
        if len(b0)
        else np.zeros(0, bool)
    )
    return boxes, types, speed, b0[:, 2] + np.where(sign < 0, math.pi, 0.0), collided


def _idm_accel(v: float, v_target: float, s: float, lead: np.ndarray) -> float:
    x_lead, v_lead, l_r = lead
    s_star = IDM_MIN_GAP + v * IDM_HEADWAY + v * (v - v_lead) / (2.0 * math.sqrt(IDM_ACCEL_MAX * IDM_DECEL_MAX))
    gap = max(x_lead - s - l_r, IDM_MIN_GAP)
    acc = IDM_ACCEL_MAX * (1.0 - (v / v_target) ** IDM_EXPONENT - (s_star / gap) ** 2)
    return float(np.clip(acc, -IDM_DECEL_MAX, IDM_ACCEL_MAX))


def _leading(path: _Path, s: float, fc, hits: np.ndarray, quads: np.ndarray, step: int, buf: np.ndarray) -> None:
    """Write the leading-agent fields of step `step` into the shared buffer (section 12.2.6).

    `hits` (n,) marks the forecast objects of this step inside the driving corridor (collided
    set removed); `quads` (n, 4, 2) are their footprints.
    """
    boxes, types, speed, heading, _ = fc
    hit = hits
    if hit.any():
        hit = hit & (path.project(boxes[step, :, :2]) > s)
    if hit.any():
        pose = path.interpolate(np.array([s]))[0]
        ego = _corners(pose[0] + RAC * math.cos(pose[2]), pose[1] + RAC * math.sin(pose[2]), pose[2], HL, HW)
        cand = np.nonzero(hit)[0]
        d = _quad_distance(ego, quads[cand])
        k = cand[int(np.argmin(d))]
        buf[0] = s + float(d.min())
        is_agent = types[k] in AgentType.AGENTS
        buf[1] = speed[k] * math.cos(heading[k] - pose[2]) if is_agent else 0.0
    else:
        buf[0] = path.length
        buf[2] = HL


def _unroll(paths: Sequence[_Path], targets: Sequence[float], v0: float, fc, steps: int) -> np.ndarray:
    """IDM unroll of every (path, target) proposal: (P * S, steps + 1, 3) poses along the paths."""
    v_max = max(targets)
    boxes, collided = fc[0], fc[4]
    out = []
    for path in paths:
        s_start = float(path.project(np.zeros((1, 2)))[0])
        corridor = _corridor(path, s_start, s_start + v_max * NUM_TRAJECTORY_STEPS * DT)
        n = len(targets)
        s = np.full(n, s_start)
        v = np.full(n, float(v0))
        hist = [s.copy()]
        leads = np.zeros((n, 3))
        for i in range(1, steps + 1):
            if i % 2 == 0:
                b = boxes[min(i, boxes.shape[0] - 1)]
                quads = _corners(b[:, 0], b[:, 1], b[:, 2], b[:, 3] / 2, b[:, 4] / 2)
                if len(b) and len(corridor):
                    hits = _sat(quads[:, None], corridor[None]).any(1) & ~collided
                else:
                    hits = np.zeros(len(b), bool)
                buf = np.zeros(3)  # one buffer per refresh, shared by the path's proposals in order
                for j in range(n):
                    _leading(path, float(s[j]), fc, hits, quads, min(i, boxes.shape[0] - 1), buf)
                    leads[j] = buf
            elif i == 1:
                leads[:] = 0.0  # quirk: nothing refreshed yet
            acc = np.array([_idm_accel(float(v[j]), targets[j], float(s[j]), leads[j]) for j in range(n)])
            s = s + DT * v
            v = v + DT * acc
            hist.append(s.copy())
        prog = np.clip(np.stack(hist, 1), 1e-5, path.length)  # (n, steps + 1)
        out.extend(path.interpolate(p) for p in prog)
    return np.stack(out)


# --------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------
class NoCenterlineError(FeaxError, ValueError):
    """PDM-Closed was asked to plan a scene without a route centerline (the format allows none
    in a scene without a route); reported as one line by the CLI."""


def _proposals(scene: Scene) -> tuple[np.ndarray, tuple]:
    if len(scene.centerline) < 2:
        raise NoCenterlineError(
            f"pdm_closed: scene token {clip_text(scene.token)!r} has no route centerline (fewer than 2 vertices), "
            "so PDM-Closed cannot plan it: give the scene a reference_trajectory or leave it out"
        )
    center = np.asarray(scene.centerline, np.float64)
    paths = [_Path(center)] + [_Path(_offset_path(center, o)) for o in LATERAL_OFFSETS]
    limit = float(scene.speed_limit)
    if not math.isfinite(limit) or limit <= 0:
        limit = FALLBACK_SPEED_LIMIT
    targets = [f * limit for f in SPEED_FRACTIONS]
    fc = _forecast(scene)
    poses = _unroll(paths, targets, float(scene.ego_velocity[0]), fc, NUM_TRAJECTORY_STEPS)
    return poses, fc


def _forecast_batch(batch: SceneBatch, fcs: Sequence[tuple]) -> SceneBatch:
    n = max([fc[0].shape[1] for fc in fcs] + [0])
    B = len(fcs)
    boxes = np.zeros((B, NUM_AGENT_STEPS, n, 5), np.float64)
    valid = np.zeros((B, NUM_AGENT_STEPS, n), bool)
    types = np.full((B, n), -1, np.int64)
    vel = np.zeros((B, n, 2))
    for b, (bx, ty, sp, hd, col) in enumerate(fcs):
        k = bx.shape[1]
        boxes[b, :, :k] = bx
        valid[b, :, :k] = ~col[None]  # the collided set is ignored for the whole horizon
        types[b, :k] = ty
        vel[b, :k, 0] = sp
    t = torch.from_numpy
    fb = batch.replace(
        agent_boxes=t(boxes),
        agent_valid=t(valid),
        agent_types=t(types),
        agent_velocity=t(vel),
        agent_ids=torch.zeros(B, n, dtype=torch.long),
        agent_mask=t(types >= 0),
    )
    return fb


def pdm_closed_trajectory(scenes: Scene | Sequence[Scene] | SceneBatch, dtype: torch.dtype = torch.float64) -> Tensor:
    """PDM-Closed reference poses.

    Args:
        scenes: one Scene, a list of scenes, or a SceneBatch (its padded arrays are unpadded
            per scene first).

    Returns:
        (51, 3) for one Scene, else (B, 51, 3): rear-axle poses (x, y, heading) at t = 0 .. 5 s.
    """
    single = isinstance(scenes, Scene)
    if single:
        scene_list = [scenes]
    elif isinstance(scenes, SceneBatch):
        scene_list = batch_to_scenes(scenes)
    else:
        scene_list = list(scenes)
    batch = collate_scenes(scene_list)
    results = [_proposals(s) for s in scene_list]
    poses = torch.from_numpy(np.stack([r[0] for r in results])).to(dtype)  # (B, 15, 51, 3)
    B, K = poses.shape[:2]
    fb = _forecast_batch(batch, [r[1] for r in results])
    s0 = initial_states(batch.ego_velocity.to(dtype), batch.ego_acceleration.to(dtype)).repeat_interleave(K, 0)
    states = simulate(s0, poses[:, :, :41].reshape(B * K, 41, 3)).reshape(B, K, 41, -1)
    m = score_states(fb, states)
    mult = m["nc"] * m["dac"]
    best = (m["progress_m"] * mult).amax(1, keepdim=True)
    ep = normalise_progress(m["progress_m"], mult, best, torch.ones_like(best))
    pdms = aggregate(m["nc"], m["dac"], m["ddc"], m["ttc"], ep, m["comfort"])
    choice = pdms.argmax(1)  # first index on ties
    out = poses[torch.arange(B), choice]
    return out[0] if single else out


def batch_to_scenes(batch: SceneBatch) -> list[Scene]:
    """Unpad a SceneBatch back into Scenes (the arrays the PDM-Closed planner reads)."""
    return uncollate(batch)
