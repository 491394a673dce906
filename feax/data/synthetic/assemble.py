"""The last stages of one synthetic scene: the t0 rear-axle frame, the expert's checks (drivable
footprint, optional curvature filter) and the assembly of the scene-format arrays."""

from __future__ import annotations

import math

import numpy as np
import torch

from feax.data.scene import Scene
from feax.data.synthetic.drafts import (
    CURVATURE_FILTERS,
    FUTURE_INDICES,
    HISTORY_INDICES,
    LAST_CHECK_INDEX,
    MAP_RADIUS,
    Rejected,
    SceneInfo,
    _Agents,
    _Drive,
    _Frame,
)
from feax.data.synthetic.traffic import (
    NUM_STEPS,
    T0_INDEX,
)
from feax.geometry.boxes import ego_footprint
from feax.geometry.curvature import curvature_profile
from feax.geometry.polygons import points_in_polygons
from feax.geometry.se2 import poses_to_rel_np, rotate_np, to_rel_np
from feax.types import NUM_AGENT_STEPS, PACIFICA, AgentType, PolygonType


def _to_t0_frame(d: _Drive) -> _Frame:
    """Frame: the expert and the map polygons within MAP_RADIUS in the t0 rear-axle frame."""
    pose = d.ego_run["pose"]
    origin = np.asarray(pose[T0_INDEX], np.float64)
    ego_local = poses_to_rel_np(pose, origin)
    # polygons within the map radius of the ego centre (NAVSIM's +-100 m square)
    centre = PACIFICA.rear_axle_to_center * np.array([1.0, 0.0])
    polys, ptypes, pids = [], [], []
    for pt, pid, ring in d.m.polygons:
        loc = to_rel_np(ring, origin)
        lo, hi = loc.min(0) - centre, loc.max(0) - centre
        if (lo > MAP_RADIUS).any() or (hi < -MAP_RADIUS).any():
            continue
        polys.append(loc.astype(np.float32))
        ptypes.append(pt)
        pids.append(pid)
    return _Frame(origin, ego_local, polys, ptypes, pids)


def _check_expert(frame: _Frame, curvature_filter: str = "off"):
    """Checks on the expert: footprint on the drivable area at every 10 Hz step up to 4 s and,
    with curvature_filter "faithful", the 2 Hz future within the adaptive curvature bound;
    returns the curvature profile."""
    if curvature_filter not in CURVATURE_FILTERS:
        raise ValueError(f"curvature_filter must be one of {CURVATURE_FILTERS}, got {curvature_filter!r}")
    drivable = [p for p, t in zip(frame.polys, frame.ptypes) if t in PolygonType.DRIVABLE]
    _check_drivable(frame.ego_local[: LAST_CHECK_INDEX + 1], drivable)
    fut = frame.ego_local[FUTURE_INDICES]
    # the future as it is stored (float32), through the metric's float64 estimator: a kept
    # expert never violates when the report measures it
    prof = curvature_profile(torch.from_numpy(fut.astype(np.float32))[None])
    if curvature_filter == "faithful" and bool(prof.violation.any()):
        raise Rejected("curvature")
    return prof


def _assemble(
    rng: np.random.Generator, token: str, log_name: str, d: _Drive, agents: _Agents, frame: _Frame, prof
) -> tuple[Scene, SceneInfo]:
    """Assemble: the scene-format arrays (route lanes, centerline, agents within MAP_RADIUS) and
    the generator's SceneInfo."""
    m, ego_run, pose, origin = d.m, d.ego_run, d.ego_run["pose"], frame.origin
    boxes, types, movable, vehicles = agents.boxes, agents.types, agents.movable, d.vehicles
    polys, ptypes, pids, ego_local = frame.polys, frame.ptypes, frame.pids, frame.ego_local
    fut = ego_local[FUTURE_INDICES]
    centre = PACIFICA.rear_axle_to_center * np.array([1.0, 0.0])
    kept_ids = set(pid for pid, t in zip(pids, ptypes) if t in PolygonType.LANES)
    route_lane_ids = np.array([i for i in m.route_lane_ids if i in kept_ids], np.int64)
    # centerline: the route from 10-100 m behind the ego's history start, sampled as converters
    # sample it (NAVSIM baselines every 0.2-0.35 m, 0.5 m, CommonRoad densified to 0.85-1 m)
    assert m.route is not None
    u = rng.random()
    spacing = float(rng.uniform(0.2, 0.35)) if u < 0.35 else (0.5 if u < 0.7 else float(rng.uniform(0.85, 1.0)))
    behind = float(rng.uniform(10.0, 100.0))
    s_start = (
        max(0.0, ego_run["s"][0] - behind)
        if m.ego_path is m.route
        else max(0.0, float(m.route.project(pose[:1, :2])[0]) - behind)
    )
    s_end = min(m.route.length, s_start + 220.0)
    n = int(math.ceil((s_end - s_start) / spacing)) + 1
    cl = poses_to_rel_np(m.route.at(np.linspace(s_start, s_end, n)), origin)
    # the route's parameter is not exactly Euclidean arc length on offset lanes in curves, so a
    # 1 m parameter step can be a longer chord; the format allows at most 1 m
    chord = float(np.linalg.norm(np.diff(cl[:, :2], axis=0), axis=1).max(initial=0.0))
    if chord > 0.98:
        n = int(math.ceil((n - 1) * chord / 0.95)) + 1
        cl = poses_to_rel_np(m.route.at(np.linspace(s_start, s_end, n)), origin)
    agent_idx = np.flatnonzero(agents.keep)
    if len(agent_idx):
        Bk = np.stack(boxes, 1)[:, agent_idx]
        Bl = Bk.copy()
        Bl[..., :3] = poses_to_rel_np(Bk[..., :3], origin)
        dist = np.linalg.norm(Bl[T0_INDEX, :, :2] - centre, axis=-1)
        near_idx = np.flatnonzero(dist < MAP_RADIUS)
        Bl = Bl[:, near_idx]
        agent_idx = agent_idx[near_idx]
    else:
        Bl = np.zeros((NUM_STEPS, 0, 5))
    agent_boxes = Bl[T0_INDEX : T0_INDEX + NUM_AGENT_STEPS].astype(np.float32)
    vel_world = (
        np.gradient(np.stack(boxes, 1)[:, agent_idx, :2], 0.1, axis=0)[T0_INDEX] if len(agent_idx) else np.zeros((0, 2))
    )
    # + 0.0: no negative zeros, so the shards keep their bytes across numpy versions
    agent_vel = (rotate_np(vel_world, -float(origin[2])) + 0.0).astype(np.float32)
    a_types = np.array([types[i] for i in agent_idx], np.int8)
    static = np.isin(a_types, AgentType.STATIC) | np.array(
        [
            not movable[i]
            and (i >= len(vehicles) or vehicles[i].behaviour == "stopped")
            and types[i] != AgentType.PEDESTRIAN
            for i in agent_idx
        ],
        bool,
    )
    agent_vel[static] = 0.0
    ids = (
        (rng.choice(999_999, size=len(agent_idx), replace=False) + 1).astype(np.int64)
        if len(agent_idx)
        else np.zeros(0, np.int64)
    )
    v_t0 = float(ego_run["v"][T0_INDEX])
    a_t0 = float(ego_run["a"][T0_INDEX])
    offsets = np.cumsum([0] + [len(p) for p in polys]).astype(np.int64)
    cmd = np.zeros(4, np.float32)
    cmd[m.command] = 1.0
    scene = Scene(
        token=token,
        log_name=log_name,
        ego_history=ego_local[HISTORY_INDICES].astype(np.float32),
        ego_velocity=np.array([v_t0, 0.0], np.float32),
        ego_acceleration=np.array([a_t0, v_t0 * float(ego_run["yaw_rate"][T0_INDEX])], np.float32),
        driving_command=cmd,
        expert_future=fut.astype(np.float32),
        polygon_vertices=np.concatenate(polys).astype(np.float32),
        polygon_offsets=offsets,
        polygon_types=np.array(ptypes, np.int8),
        polygon_ids=np.array(pids, np.int64),
        route_lane_ids=route_lane_ids,
        centerline=cl.astype(np.float32),
        agent_boxes=agent_boxes,
        agent_valid=np.ones(agent_boxes.shape[:2], bool),
        agent_types=a_types,
        agent_velocity=agent_vel.reshape(-1, 2),
        agent_ids=ids,
        # real maps often lack the limit (NaN; PDM-Closed then assumes 15 m/s, as navsim does):
        # some roads here lack it too, never car parks or junctions, where 15 m/s is far too fast
        speed_limit=float("nan")
        if d.kind in ("straight", "curve", "highway") and rng.random() < 0.15
        else float(m.speed_limit),
    )
    scene.ego_history[-1] = 0.0  # exactly (0, 0, 0) at t0
    info = SceneInfo(
        kind=d.kind,
        command=m.command,
        curve_radius=float(m.curve_radius),
        lead=d.lead,
        tags=dict(m.tags),
        expert_10hz=ego_local[: LAST_CHECK_INDEX + 1].copy(),
    )
    info.tags["v_t0"] = v_t0
    info.tags["min_future_speed"] = float(ego_run["v"][T0_INDEX : LAST_CHECK_INDEX + 1].min())
    info.tags["min_future_accel"] = float(ego_run["a"][T0_INDEX:LAST_CHECK_INDEX].min())
    info.tags["max_kappa_2hz"] = float(prof.max_abs_kappa.max())
    info.tags["path_length"] = float(ego_run["s"][LAST_CHECK_INDEX] - ego_run["s"][T0_INDEX])
    info.tags["num_agents"] = float(len(agent_idx))
    return scene, info


def _check_drivable(poses: np.ndarray, drivable: list[np.ndarray]) -> None:
    """Raise Rejected("drivable") unless every footprint corner is inside some drivable polygon."""
    if not drivable:
        raise Rejected("drivable")
    V = max(len(p) for p in drivable)
    P = np.zeros((1, len(drivable), V, 2), np.float32)
    for i, p in enumerate(drivable):
        P[0, i, : len(p)] = p
        P[0, i, len(p) :] = p[0]
    corners = ego_footprint(torch.from_numpy(poses.astype(np.float32))).reshape(1, -1, 2)
    inside = points_in_polygons(corners, torch.from_numpy(P)).any(-1)
    if not bool(inside.all()):
        raise Rejected("drivable")
