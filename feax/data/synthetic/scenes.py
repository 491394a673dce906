"""One synthetic scene: map, traffic, expert, checks, and the conversion to the scene format.

`generate_scene(seed_seq, token, ranges)` draws a scene type, builds its map, places traffic for
the situation (lead vehicles that brake or stand, queues, oncoming and crossing traffic, parked
cars, cones, crossing pedestrians), drives the expert, checks it (footprint inside the drivable
area at every 10 Hz step, no collision and, when `curvature_filter` asks, curvature within the
adaptive bound) and returns the scene in the t0 rear-axle frame, or raises `Rejected` when the
expert breaks a check (the caller redraws).

The curvature filter is off by default (`CURVATURE_FILTERS`): NAVSIM keeps every expert, and
the paper's faithful definition flags about 10 % of unfiltered synthetic experts (almost all
at points slower than 0.5 m/s: starts, stops, slow turns), so a filter would drop exactly the
stop-and-go scenes the feasibility report is about and make the expert's own rate 0 by
construction. ``"faithful"`` rejects what the metric flags: the shared float64 estimator on the
future as it is stored (float32).
"""

from __future__ import annotations

import math

import numpy as np

from feax.data.scene import Scene
from feax.data.synthetic.assemble import _assemble, _check_drivable, _check_expert, _to_t0_frame  # noqa: F401
from feax.data.synthetic.drafts import (  # noqa: F401  (SceneInfo, Rejected and the filters are this module's surface)
    CURVATURE_FILTERS,
    FUTURE_INDICES,
    HISTORY_INDICES,
    LAST_CHECK_INDEX,
    MAP_RADIUS,
    Rejected,
    SceneInfo,
    _Agents,
    _choose,
    _Drive,
    _ego_box,
    _Frame,
    _overlap,
    _StreamPaths,
)
from feax.data.synthetic.maps import BUILDERS, MapRanges, SceneMap
from feax.data.synthetic.traffic import (
    NUM_STEPS,
    T0_INDEX,
    EgoParams,
    IDMParams,
    Pedestrian,
    StopLine,
    Vehicle,
    pedestrian_states,
    simulate_ego,
    simulate_vehicles,
    speed_envelope,
)
from feax.types import PACIFICA, AgentType

# scene type -> probability (the mix is tuned so the benchmark discriminates; see docs/synthetic.md)
SCENE_MIX = {
    "straight": 0.10,
    "curve": 0.16,
    "merge": 0.06,
    "lane_change": 0.05,
    "narrow": 0.10,
    "intersection": 0.16,
    "t_junction": 0.11,
    "carpark": 0.14,
    "highway": 0.12,
}


# lead-vehicle situation on the ego's path, per scene type
LEAD_MIX = {
    "straight": {"none": 0.05, "cruise": 0.15, "brake": 0.1, "stopped": 0.4, "queue": 0.3},
    "curve": {"none": 0.3, "cruise": 0.2, "brake": 0.1, "stopped": 0.25, "queue": 0.15},
    "merge": {"none": 0.35, "cruise": 0.35, "brake": 0.1, "queue": 0.2},
    "lane_change": {"none": 1.0},
    "narrow": {"none": 0.2, "cruise": 0.15, "brake": 0.1, "stopped": 0.35, "queue": 0.2},
    "intersection": {"none": 0.1, "cruise": 0.1, "queue": 0.5, "brake": 0.1, "stopped": 0.2},
    "t_junction": {"none": 0.1, "cruise": 0.1, "queue": 0.5, "brake": 0.1, "stopped": 0.2},
    "carpark": {"none": 0.4, "cruise": 0.1, "queue": 0.2, "stopped": 0.3},
    "highway": {"none": 0.05, "cruise": 0.55, "brake": 0.2, "queue": 0.2},
}
TRUCK_SHARE = {"highway": 0.12}  # share of traffic vehicles (not the ego's leaders) that are trucks / buses
TRUCK_SHARE_DEFAULT = 0.04


def _place_traffic(
    rng: np.random.Generator, m: SceneMap, ego: EgoParams, s_t0: float, v0: float, r: MapRanges, lead: str
) -> tuple[list[Vehicle], float]:
    """Vehicles for the scene's streams; returns them and the ego's speed at t = -1.5 s."""
    vehicles: list[Vehicle] = []
    s_ego = s_t0 - 1.5 * v0  # approximate ego position at t = -1.5 s
    v_ego0 = v0

    p_truck = TRUCK_SHARE.get(m.kind, TRUCK_SHARE_DEFAULT)

    def veh(stream, s, v, v_des, **kw):
        # leaders are placed by their front gap assuming a car; trucks drive in the other streams
        truck = stream != 0 and rng.random() < p_truck
        return Vehicle(
            stream=stream,
            s=s,
            v=v,
            v_des=v_des,
            length=float(rng.uniform(7.0, 13.0) if truck else rng.uniform(4.2, 5.2)),
            width=float(rng.uniform(2.3, 2.6) if truck else rng.uniform(1.75, 2.05)),
            idm=IDMParams(a_max=float(rng.uniform(1.0, 2.0)), b=2.0, s0=2.0, T=float(rng.uniform(1.0, 1.8))),
            **kw,
        )

    front = s_ego + PACIFICA.front_length
    if lead == "cruise":
        # in highway traffic the leader drives with the flow (the ego matches it)
        v_l = v0 * float(rng.uniform(0.85, 1.15) if m.kind == "highway" else rng.uniform(0.6, 1.05))
        gap = 2.0 + v0 * float(rng.uniform(1.2, 2.5)) + float(rng.uniform(0, 10))
        vehicles.append(veh(0, front + gap + 2.4, v_l, max(v_l, 1.0)))
    elif lead == "brake":
        v_l = v0 * float(rng.uniform(0.85, 1.05))
        gap = 2.0 + v0 * float(rng.uniform(1.5, 2.5)) + float(rng.uniform(0, 4))
        # gentle braking that a careful driver (and PDM-Closed, which forecasts constant velocity) can follow
        vehicles.append(
            veh(
                0,
                front + gap + 2.4,
                v_l,
                max(v_l, 1.0),
                behaviour="brake",
                t_event=float(rng.uniform(-1.5, 0.5)),
                decel=float(rng.uniform(1.0, 2.0)),
                v_after=v_l * float(rng.uniform(0.3, 0.6)),
            )
        )
    elif lead == "stopped":
        # a standing vehicle the expert can stop behind comfortably
        # measured from the ego's front at t0: stopping takes 2.2 - 3 m/s^2, so the expert stops in the horizon
        d_stop = v0**2 / (2 * float(rng.uniform(2.0, 2.6))) + 2.5 + float(rng.uniform(0, 3))
        vehicles.append(veh(0, s_t0 + PACIFICA.front_length + d_stop + 2.4, 0.0, 0.0, behaviour="stopped"))
    elif lead == "queue":
        # a queue standing at the intersection mouth / ahead; the ego is stopped or arriving
        v_ego0 = float(rng.choice([0.0, rng.uniform(0.0, 1.5), rng.uniform(2.0, 6.0), rng.uniform(2.0, 6.0)]))
        v0 = v_ego0
        s_ego = s_t0 - 1.5 * v0
        front = s_ego + PACIFICA.front_length
        first = front + 2.0 + 2.4 + (v0**2 / 3.0 + 1.5 * v0 if v0 > 0 else float(rng.uniform(0.3, 2.0)))
        t_go = float(rng.uniform(-1.0, 2.5))
        pos = first
        for k in range(int(rng.integers(1, 4))):
            vehicles.append(
                veh(0, pos, 0.0, m.speed_limit * float(rng.uniform(0.7, 1.0)), behaviour="hold", t_go=t_go + 0.8 * k)
            )
            pos += 4.8 + float(rng.uniform(2.0, 3.5))
        vehicles.sort(key=lambda a: a.s)
    dens = r.traffic_density
    if m.kind == "highway":
        _platoons(rng, m, vehicles, veh, s_ego, v_ego0, dens)
        return vehicles, v_ego0
    # other streams: same-direction neighbours, oncoming, crossing
    for k, st in enumerate(m.streams[1:], start=1):
        n = {
            "same": rng.poisson(1.2 * dens),
            "oncoming": rng.poisson(1.3 * dens),
            "cross": rng.poisson(0.5 * dens),
        }.get(st.kind, 0)
        if m.kind == "carpark":
            n = min(n, 1)
        taken: list[float] = []
        for _ in range(int(n)):
            sp = float(rng.uniform(5.0, max(10.0, st.path.length - 30.0)))
            if any(abs(sp - q) < 9.0 for q in taken):
                continue
            taken.append(sp)
            v = st.speed_limit * float(rng.uniform(0.5, 1.0))
            beh = "stopped" if (st.kind == "same" and rng.random() < 0.15) else "cruise"
            vehicles.append(veh(k, sp, 0.0 if beh == "stopped" else v, v, behaviour=beh))
    return vehicles, v_ego0


def _platoons(
    rng: np.random.Generator, m: SceneMap, vehicles: list[Vehicle], veh, s_ego: float, v_ego: float, dens: float
) -> None:
    """Dense lane traffic of a highway: every neighbouring lane filled along its whole length,
    the ego lane continued ahead of the leaders and filled behind the ego (time headways
    0.9-2.5 s, divided by the traffic density)."""

    def fill(k: int, s: float, s_end: float, v_lane: float, step: int) -> None:
        while (s < s_end) if step > 0 else (s > s_end):
            v = v_lane * float(rng.uniform(0.9, 1.1))
            a = veh(k, s, v, v_lane * float(rng.uniform(1.0, 1.1)))
            if (a.s - a.length / 2 > 0.0) and (a.s + a.length / 2 < m.streams[k].path.length):
                vehicles.append(a)
            headway = float(rng.uniform(0.9, 2.5)) / dens
            s += step * (a.length + 2.0 + v * headway + float(rng.uniform(0.0, 8.0)))

    lead = [a for a in vehicles if a.stream == 0]
    v_lead = lead[-1].v if lead else v_ego
    s_lead = max((a.s for a in lead), default=s_ego + PACIFICA.front_length + 10.0)
    fill(0, s_lead + 25.0 + v_lead * float(rng.uniform(0.9, 2.5)), m.streams[0].path.length - 5.0, max(v_lead, 0.5), 1)
    for k, st in enumerate(m.streams[1:], start=1):
        if st.kind == "follow":
            gap = 2.0 + v_ego * float(rng.uniform(0.8, 2.0)) + float(rng.uniform(0.0, 6.0))
            fill(k, s_ego - PACIFICA.rear_length - gap - 2.6, 5.0, max(v_ego, 0.5), -1)
        else:
            fill(k, float(rng.uniform(3.0, 15.0)), st.path.length - 5.0, st.speed_limit, 1)


def generate_scene(
    rng: np.random.Generator,
    token: str,
    ranges: MapRanges,
    kind: str | None = None,
    log_name: str = "",
    lead: str | None = None,
    curvature_filter: str = "off",
) -> tuple[Scene, SceneInfo]:
    """Draw one scene (of type `kind` and lead situation `lead` when given, else drawn from the
    mix); raises `Rejected` when the expert breaks a check (`curvature_filter`: "off", the
    default, or "faithful", see the module docstring).

    The steps, in the order they draw from `rng` (the order is part of the seed contract):
    :func:`_drive` (map, traffic, pedestrians, the expert), :func:`_agents` (movers, parked,
    static objects, culled around the expert), :func:`_to_t0_frame` (the t0 rear-axle frame),
    :func:`_check_expert` and :func:`_assemble` (the scene-format arrays).
    """
    d = _drive(rng, ranges, kind, lead)
    agents = _agents(rng, d)
    frame = _to_t0_frame(d)
    prof = _check_expert(frame, curvature_filter)
    return _assemble(rng, token, log_name, d, agents, frame, prof)


def _drive(rng: np.random.Generator, ranges: MapRanges, kind: str | None, lead: str | None) -> _Drive:
    """Map, ego parameters, traffic and pedestrians, and the expert driven through them."""
    kind = kind or _choose(rng, SCENE_MIX)
    m = BUILDERS[kind](rng, ranges)
    path = m.ego_path
    assert path is not None and m.route is not None  # every builder sets both
    ego = EgoParams(
        idm=IDMParams(
            a_max=float(rng.uniform(1.0, 2.2)), b=2.0, s0=float(rng.uniform(1.8, 2.8)), T=float(rng.uniform(1.1, 1.6))
        ),
        a_lat=float(rng.uniform(1.6, 2.6)),
        v_cruise=m.speed_limit * float(rng.uniform(0.88, 1.0)),
        stop_decel=float(rng.uniform(1.8, 2.6)),
    )
    if kind == "carpark":
        ego.idm.a_max = float(rng.uniform(0.6, 1.1))
        ego.a_lat = float(rng.uniform(1.0, 1.6))
    env = speed_envelope(path, ego.v_cruise, ego.a_lat, ego.b_env)
    s_t0 = float(rng.uniform(*m.ego_s0))
    # a quarter of the drafts start slower than the road allows: the expert accelerates at t0
    slow = rng.random() < 0.25
    v0 = float(np.interp(s_t0, path.s, env)) * float(rng.uniform(0.45, 0.75) if slow else rng.uniform(0.75, 1.0))
    if kind == "highway":
        v0 = m.tags["flow"] * float(rng.uniform(0.5, 0.8) if slow else rng.uniform(0.8, 1.1))
    if kind == "carpark":
        v0 = float(rng.choice([0.0, rng.uniform(0.3, 1.8), rng.uniform(1.5, 3.0)]))
    drawn = _choose(rng, LEAD_MIX[kind])
    lead = lead or drawn
    vehicles, v_init = _place_traffic(rng, m, ego, s_t0, v0, ranges, lead)
    if kind == "lane_change":
        # the reason for the lane change: a standing vehicle in the ego's lane
        k = next(
            i
            for i, st in enumerate(m.streams)
            if st.kind == "same" and float(np.linalg.norm(st.path.xy[0] - m.route.xy[0])) < 0.5
        )
        vehicles.append(Vehicle(stream=k, s=m.tags["obstacle_s"], v=0.0, v_des=0.0, behaviour="stopped"))
    s_init = max(2.0, s_t0 - 1.5 * v_init)
    poses, speeds, arc = simulate_vehicles(vehicles, _StreamPaths(m))
    lead_idx = [i for i, a in enumerate(vehicles) if a.stream == 0]
    s_lead = np.zeros((NUM_STEPS, len(lead_idx)))
    if lead_idx:
        # leaders move on the ego path: their arc length is their stream coordinate
        s_lead = arc[:, lead_idx]
    # pedestrians crossing the route, timed to cross near the ego's arrival
    peds: list[Pedestrian] = []
    stops: list[StopLine] = []
    p_ped = {"carpark": 0.35, "narrow": 0.45, "intersection": 0.4, "t_junction": 0.4, "straight": 0.45}.get(kind, 0.2)
    if m.crossings and rng.random() < p_ped:
        s_c, half = m.crossings[int(rng.integers(0, len(m.crossings)))]
        if s_c > s_init + 8.0:
            p = m.route.at(s_c)
            side = 1.0 if rng.random() < 0.5 else -1.0
            n = np.array([-math.sin(p[2]), math.cos(p[2])])
            start = p[:2] + side * n * (half + 1.0)
            speed = float(rng.uniform(0.9, 1.6))
            t_arr = (s_c - s_init) / max(v_init, 2.0) - 1.5
            t_in = t_arr - float(rng.uniform(0.0, 2.5))  # pedestrian reaches the ego corridor
            t_start = t_in - (half + 1.0 - 2.3) / speed
            if t_start > -0.5:
                # already walking at t0, so a planner that extrapolates the t0 velocity sees it coming
                start = start + side * n * speed * (t_start + 0.5)
                t_start = -0.5
            peds.append(
                Pedestrian((float(start[0]), float(start[1])), float(p[2] - side * math.pi / 2), speed, t_start, s_c)
            )
            t_out = t_in + (2 * 2.3) / speed
            stops.append(StopLine(s_c - 1.6, t_in - 2.0, t_out))
    ego_run = simulate_ego(
        path,
        s_init,
        v_init,
        ego,
        s_lead,
        speeds[:, lead_idx] if lead_idx else np.zeros((NUM_STEPS, 0)),
        np.array([vehicles[i].length for i in lead_idx]),
        stops,
    )
    return _Drive(kind, lead, m, vehicles, poses, peds, ego_run)


def _agents(rng: np.random.Generator, d: _Drive) -> _Agents:
    """Agents: movers, parked cars, static objects; movers near the expert's path are culled,
    and an essential object the expert hits rejects the draft."""
    m, vehicles, poses, peds, ego_run = d.m, d.vehicles, d.vehicle_poses, d.peds, d.ego_run
    pose = ego_run["pose"]
    boxes = [
        np.concatenate([poses[:, i], np.full((NUM_STEPS, 1), a.length), np.full((NUM_STEPS, 1), a.width)], -1)
        for i, a in enumerate(vehicles)
    ]
    types = [AgentType.VEHICLE] * len(vehicles)
    movable = [a.stream != 0 and a.behaviour != "stopped" for a in vehicles]
    essential = [not mv for mv in movable]
    ped_poses = pedestrian_states(peds)
    for k, pd in enumerate(peds):
        boxes.append(
            np.concatenate([ped_poses[:, k], np.full((NUM_STEPS, 1), pd.length), np.full((NUM_STEPS, 1), pd.width)], -1)
        )
        types.append(AgentType.PEDESTRIAN)
        movable.append(False)
        essential.append(True)
    for x, y, h in m.parking:
        boxes.append(np.tile([x, y, h, float(rng.uniform(4.3, 5.0)), float(rng.uniform(1.8, 2.0))], (NUM_STEPS, 1)))
        types.append(AgentType.VEHICLE)
        movable.append(False)
        essential.append(True)
    for x, y, h in m.static_spots:
        t = int(rng.choice([AgentType.TRAFFIC_CONE, AgentType.BARRIER]))
        dims = (0.4, 0.4) if t == AgentType.TRAFFIC_CONE else (1.5, 0.5)
        boxes.append(np.tile([x, y, h, *dims], (NUM_STEPS, 1)))
        types.append(t)
        movable.append(False)
        essential.append(True)
    ego_boxes = _ego_box(pose)
    keep = np.ones(len(boxes), bool)
    if boxes:
        B = np.stack(boxes, 1)  # (T, N, 5)
        hit = _overlap(ego_boxes[: LAST_CHECK_INDEX + 1], B[: LAST_CHECK_INDEX + 1])
        # culling margin: grown ego and its 0.3 / 0.6 / 0.9 s constant-velocity projections (PDM TTC)
        near = _overlap(ego_boxes[: LAST_CHECK_INDEX + 1], B[: LAST_CHECK_INDEX + 1], 1.0, 0.8)
        v = ego_run["v"]
        for dk in (3, 6, 9):
            proj = ego_boxes[: LAST_CHECK_INDEX + 1].copy()
            shift = v[: LAST_CHECK_INDEX + 1] * 0.1 * dk
            proj[:, 0] += shift * np.cos(proj[:, 2])
            proj[:, 1] += shift * np.sin(proj[:, 2])
            near |= _overlap(proj, B[dk : LAST_CHECK_INDEX + 1 + dk], 0.3, 0.3)
        # movers that ever enter the route corridor ahead would block any planner that follows the
        # route (PDM-Closed included): only the ego's own leaders may stand on it
        assert m.route is not None
        s_now = (
            float(ego_run["s"][T0_INDEX])
            if m.ego_path is m.route
            else float(m.route.project(pose[T0_INDEX : T0_INDEX + 1, :2])[0])
        )
        s_win = np.arange(
            max(0.0, s_now - 6.0), min(m.route.length, s_now + max(40.0, 5.0 * m.speed_limit + 15.0)), 1.0
        )
        corridor = m.route.at(s_win)[:, :2]
        # followers in the ego's own lane enter the corridor from behind; the near-test culls them
        follow = [n < len(vehicles) and m.streams[vehicles[n].stream].kind == "follow" for n in range(len(boxes))]
        mv = [n for n in range(len(boxes)) if movable[n] and not follow[n]]
        if mv and len(corridor):
            # only movers that come near the corridor's bounding box need the point test
            lo, hi = corridor.min(0), corridor.max(0)
            reach = PACIFICA.half_width + 0.35 + np.hypot(B[0, mv, 3], B[0, mv, 4]) / 2
            ctr = B[T0_INDEX:, mv, :2]
            out = np.maximum(np.maximum(lo - ctr, ctr - hi), 0.0)
            mv = [n for n, r_, d_ in zip(mv, reach, np.hypot(out[..., 0], out[..., 1]).min(0)) if d_ <= r_]
        if mv and len(corridor):
            Bm = B[T0_INDEX:, mv]
            cs, sn = np.cos(Bm[..., 2]), np.sin(Bm[..., 2])
            hl, hw = Bm[..., 3] / 2, Bm[..., 4] / 2
            parts = [Bm[..., :2]] + [
                Bm[..., :2] + np.stack([fl * hl * cs - fw * hw * sn, fl * hl * sn + fw * hw * cs], -1)
                for fl, fw in ((1, 1), (1, -1), (-1, 1), (-1, -1))
            ]
            pts = np.stack(parts, -2)  # (T, M, 5, 2)
            d2 = ((pts[..., None, :] - corridor) ** 2).sum(-1).min(-1)  # (T, M, 5)
            on_route = (d2 < (PACIFICA.half_width + 0.35) ** 2).any(-1).any(0)
            for n, hit_route in zip(mv, on_route):
                if hit_route:
                    keep[n] = False
        for n in range(len(boxes)):
            if movable[n] and near[:, n].any():
                keep[n] = False
            elif essential[n] and hit[:, n].any():
                raise Rejected("collision")
        # agents that overlap each other (spawned on crossing streams) are dropped, later ones first
        idx = np.flatnonzero(keep)
        if len(idx) > 1:
            for j in idx:
                if not (movable[j] and keep[j]):
                    continue
                others = np.array([i for i in idx if i != j and keep[i] and (i < j or not movable[i])], np.int64)
                if len(others) and _overlap(B[T0_INDEX:, j], B[T0_INDEX:, others]).any():
                    keep[j] = False
    return _Agents(boxes, types, movable, keep)
