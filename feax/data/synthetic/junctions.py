"""Procedural 4-way and T intersections and car parks (builders of `feax.data.synthetic.maps`)."""

from __future__ import annotations

import math

import numpy as np

from feax.data.synthetic.layout import (
    LEFT,
    RIGHT,
    STRAIGHT,
    MapRanges,
    SceneMap,
    Stream,
    _u,
    add_road,
    draw_blocks,
    lane_center,
    reverse,
)
from feax.data.synthetic.paths import (
    Path,
    boundary_indices,
    strip_polygon,
    turn_segments,
)
from feax.geometry.se2 import wrap_angle_np
from feax.types import PolygonType


# --------------------------------------------------------------------------------------------
# Intersections: 4-way and T
# --------------------------------------------------------------------------------------------
def _fillet(
    center: np.ndarray, radius: float, d_from: np.ndarray, d_to: np.ndarray, max_seg_deg: float = 6.0
) -> np.ndarray:
    """Arc points around `center` from direction d_from to d_to (the short way)."""
    a0 = math.atan2(d_from[1], d_from[0])
    a1 = math.atan2(d_to[1], d_to[0])
    da = float(wrap_angle_np(a1 - a0))
    n = max(2, int(abs(math.degrees(da)) / max_seg_deg) + 1)
    a = a0 + da * np.linspace(0.0, 1.0, n)
    return center + radius * np.stack([np.cos(a), np.sin(a)], -1)


def build_intersection(rng: np.random.Generator, r: MapRanges, kind: str) -> SceneMap:
    """4-way (kind "intersection") or T junction (kind "t_junction"), ego turning or crossing."""
    m = SceneMap(kind=kind)
    w = float(rng.uniform(*r.lane_width))
    n = int(rng.choice([1, 2], p=[0.4, 0.6]))
    # curbside shoulders: the NAVSIM tracker follows 2 Hz poses through a 90 deg turn with up to
    # ~1 m of error, so junctions need the room that real ones have
    shoulder = float(rng.uniform(*r.junction_shoulder))
    W = n * w + shoulder
    c_out = (n - 0.5) * w
    R_right = float(rng.uniform(*r.right_turn_radius))
    S = R_right + c_out  # right turns from the outermost lane are concentric with the curb fillet
    La = 75.0
    if kind == "intersection":
        arms = [0.0, 0.5 * math.pi, math.pi, -0.5 * math.pi]
    else:
        missing = float(rng.choice([0.0, 0.5 * math.pi, -0.5 * math.pi]))
        arms = [a for a in (0.0, 0.5 * math.pi, math.pi, -0.5 * math.pi) if a != missing]
    arms = sorted(arms, key=lambda a: (a + 2 * math.pi) % (2 * math.pi))
    # intersection polygon: arm mouths joined by concave curb fillets (straight edge where an arm is missing)
    ring = []
    K = len(arms)
    for k, a in enumerate(arms):
        u, nk = _u(a), _u(a + 0.5 * math.pi)
        ring.append(S * u - W * nk)
        ring.append(S * u + W * nk)
        a_next = arms[(k + 1) % K]
        gap = (a_next - a) % (2 * math.pi)
        if abs(gap - 0.5 * math.pi) < 1e-6:
            un = _u(a_next)
            C = S * u + S * un
            arc = _fillet(C, S - W, -un, -u)
            ring.extend(arc[1:-1])
        # a gap of pi (missing arm) is a straight edge to the next mouth
    ring_a = np.asarray(ring)
    if rng.random() < 0.6:
        # irregular outlines as surveyed maps draw them: every vertex pushed outwards along its
        # ray from the centre by up to 1 m (the ring stays star-shaped, hence simple)
        rad = np.hypot(ring_a[:, 0], ring_a[:, 1])[:, None]
        ring_a = ring_a * (1.0 + rng.uniform(0.0, 1.0, (len(ring_a), 1)) / np.maximum(rad, 1e-6))
    m.add(PolygonType.INTERSECTION, ring_a)
    speed = float(rng.uniform(8.0, 14.0))
    m.speed_limit = speed
    axes, lanes = {}, {}
    for a in arms:
        axis = Path.from_curvature((S * math.cos(a), S * math.sin(a), a), [(La, 0.0)])
        axes[a] = axis
        block_m, overlap = draw_blocks(rng, r)
        lanes[a] = add_road(m, axis, n, n, w, shoulder, shoulder, block_m=block_m, block_overlap_m=overlap)

    memo: dict[tuple[float, int, bool], Path] = {}

    def lane(a: float, j: int, forward: bool) -> Path:
        key = (a, j, forward)
        if key not in memo:
            memo[key] = lane_center(axes[a], j, w, forward=forward)
        return memo[key]

    def incoming(a: float, j: int) -> Path:
        return lane(a, j, False)

    def outgoing(a: float, j: int) -> Path:
        return lane(a, j, True)

    def connector(a_in: float, j_in: int, a_out: float, j_out: int) -> tuple[Path, int]:
        p0 = incoming(a_in, j_in)
        start = (p0.xy[-1, 0], p0.xy[-1, 1], a_in + math.pi)
        turn = float(wrap_angle_np(a_out - (a_in + math.pi)))
        c_in, c_o = (j_in + 0.5) * w, (j_out + 0.5) * w
        if abs(turn) < 1e-6:
            segs = [(2 * S, 0.0)]
            cmd = STRAIGHT
        else:
            # lines of the two lanes meet at distance (S -/+ offset) from both mouths
            if turn < 0:  # right
                a_len, b_len = S - c_o, S - c_in
                cmd = RIGHT
            else:
                a_len, b_len = S + c_o, S + c_in
                cmd = LEFT
            R = min(a_len, b_len)
            segs = turn_segments(a_len - R, turn, R, b_len - R)
        return Path.from_curvature(start, segs), cmd

    moves = {}
    for a_in in arms:
        for a_out in arms:
            if a_out == a_in:
                continue
            turn = float(wrap_angle_np(a_out - (a_in + math.pi)))
            if turn < -1e-6:
                pairs = [(n - 1, n - 1)]
            elif turn > 1e-6:
                pairs = [(0, 0)]
            else:
                pairs = [(j, j) for j in range(n)]
            ids, paths = [], []
            for ji, jo in pairs:
                path, cmd = connector(a_in, ji, a_out, jo)
                idx = boundary_indices(path, 0.0, path.length, sagitta_m=0.01)
                ids.append(m.add(PolygonType.LANE_CONNECTOR, strip_polygon(path, idx, -0.5 * w, 0.5 * w)))
                paths.append((ji, jo, path))
            moves[(a_in, a_out)] = (ids, paths, cmd)
    # the ego approaches from one arm and leaves by another
    a_in = float(rng.choice(arms))
    outs = [a for a in arms if a != a_in]
    # turns are where planners leave the road: 80 % of the drawn movements turn
    straight_out = [a for a in outs if abs(((a - a_in) % (2 * math.pi)) - math.pi) < 1e-6]
    w_out = np.array([0.2 if a in straight_out else 0.8 for a in outs])
    a_out = float(outs[int(rng.choice(len(outs), p=w_out / w_out.sum()))])
    ids, paths, cmd = moves[(a_in, a_out)]
    ji, jo, conn = paths[int(rng.integers(0, len(paths)))]
    m.command = cmd
    m.route = incoming(a_in, ji).concat(conn).concat(outgoing(a_out, jo))
    m.ego_path = m.route
    m.route_lane_ids = [i for j in lanes[a_in]["bwd"] for i in j] + ids + [i for j in lanes[a_out]["fwd"] for i in j]
    m.curve_radius = R_right if cmd == RIGHT else (S + 0.5 * w if cmd == LEFT else math.inf)
    L_in = incoming(a_in, ji).length
    m.ego_s0 = (L_in - 30.0, L_in + 0.6 * conn.length) if cmd == STRAIGHT else (L_in - 14.0, L_in + 0.5 * conn.length)
    m.tags.update(lane_width=w, n_fwd=n, turn_radius=m.curve_radius, mouth_s=L_in, conn_len=conn.length)
    m.streams.append(Stream(m.route, speed, "ego"))
    # other traffic: through and turning movements from the other arms, oncoming first
    for (ai, ao), (_, pths, _) in moves.items():
        if ai == a_in:
            continue
        for ji2, jo2, pth in pths:
            opp = abs(((ai - a_in) % (2 * math.pi)) - math.pi) < 1e-6

            def make(ai=ai, ji2=ji2, pth=pth, ao=ao, jo2=jo2):
                return incoming(ai, ji2).concat(pth).concat(outgoing(ao, jo2))

            m.streams.append(Stream(None, speed, "oncoming" if opp else "cross", make=make))
    # leaving lanes of the exit arm carry same-direction traffic ahead of the ego
    for j in range(n):
        if j != jo:
            m.streams.append(Stream(outgoing(a_out, j), speed, "same"))
    # a crosswalk just past the junction, on the exit arm
    m.crossings.append((L_in + conn.length + 4.0, W + 1.0))
    return m


# --------------------------------------------------------------------------------------------
# Car parks
# --------------------------------------------------------------------------------------------
def build_carpark(rng: np.random.Generator, r: MapRanges) -> SceneMap:
    """A car park: a main aisle along +x, a cross aisle, bays with parked cars; slow 90 deg turns."""
    m = SceneMap(kind="carpark")
    aisle = float(rng.uniform(*r.carpark_aisle))
    bay = float(rng.uniform(5.0, 5.5))
    R = float(rng.uniform(*r.carpark_turn_radius))
    Xc = float(rng.uniform(25.0, 35.0))  # cross aisle centre
    x0, x1 = -45.0, Xc + aisle / 2 + bay + 30.0
    half = aisle / 2 + bay
    y_ext = 45.0
    ring = np.array(
        [
            [x0, -half],
            [Xc - aisle / 2 - bay, -half],
            [Xc - aisle / 2 - bay, -y_ext],
            [Xc + aisle / 2 + bay, -y_ext],
            [Xc + aisle / 2 + bay, -half],
            [x1, -half],
            [x1, half],
            [Xc + aisle / 2 + bay, half],
            [Xc + aisle / 2 + bay, y_ext],
            [Xc - aisle / 2 - bay, y_ext],
            [Xc - aisle / 2 - bay, half],
            [x0, half],
        ]
    )
    m.add(PolygonType.CARPARK_AREA, ring)
    m.speed_limit = float(rng.uniform(3.0, 5.5))
    turn = int(rng.choice([LEFT, RIGHT, STRAIGHT], p=[0.45, 0.45, 0.1]))
    main = Path.from_curvature((x0, 0.0, 0.0), [(x1 - x0, 0.0)])
    idx = boundary_indices(main, 0.0, main.length)
    main_id = m.add(PolygonType.LANE, strip_polygon(main, idx, -aisle / 2, aisle / 2))
    cross = Path.from_curvature((Xc, -y_ext, 0.5 * math.pi), [(2 * y_ext, 0.0)])
    idx = boundary_indices(cross, 0.0, cross.length)
    cross_id = m.add(PolygonType.LANE, strip_polygon(cross, idx, -aisle / 2, aisle / 2))
    if turn == STRAIGHT:
        m.route = main
        m.route_lane_ids = [main_id]
        m.curve_radius = math.inf
    else:
        sign = 1.0 if turn == LEFT else -1.0
        pre = Xc - R - x0
        conn = Path.from_curvature((Xc - R, 0.0, 0.0), [(R * math.pi / 2, sign / R)], smooth_m=1.5)
        idx = boundary_indices(conn, 0.0, conn.length, sagitta_m=0.01)
        conn_id = m.add(PolygonType.LANE_CONNECTOR, strip_polygon(conn, idx, -aisle / 2, aisle / 2))
        exit_path = Path.from_curvature((Xc, sign * R, sign * 0.5 * math.pi), [(y_ext - R, 0.0)])
        m.route = main.sub(0.0, pre).concat(conn).concat(exit_path)
        m.route_lane_ids = [main_id, conn_id, cross_id]
        m.curve_radius = R
        m.tags["turn_s"] = pre
    m.command = turn
    m.ego_path = m.route
    m.streams.append(Stream(m.route, m.speed_limit, "ego"))
    m.streams.append(Stream(reverse(main), m.speed_limit, "oncoming"))
    # bays: parked cars (nose in), a few empty; keep the aisle crossing free
    for side in (-1.0, 1.0):
        xs = np.arange(x0 + 3.0, x1 - 2.0, float(rng.uniform(2.5, 2.8)))
        for x in xs:
            if abs(x - Xc) < aisle / 2 + bay + 1.5:
                continue
            if rng.random() < 0.78:
                m.parking.append(
                    (
                        float(x + rng.normal(0, 0.1)),
                        float(side * (aisle / 2 + bay / 2 + rng.normal(0, 0.1))),
                        float(side * math.pi / 2 + rng.normal(0, 0.04)),
                    )
                )
        ys = np.arange(half + 2.0, y_ext - 2.0, float(rng.uniform(2.5, 2.8)))
        for y in ys:
            for sy in (-1.0, 1.0):
                if rng.random() < 0.7:
                    m.parking.append(
                        (
                            float(Xc + side * (aisle / 2 + bay / 2 + rng.normal(0, 0.1))),
                            float(sy * y),
                            float(rng.normal(0, 0.04)),
                        )
                    )
    m.ego_s0 = (max(5.0, m.tags.get("turn_s", 40.0) - 9.0), m.tags.get("turn_s", 40.0) + 2.0)
    m.crossings.append((m.tags.get("turn_s", 40.0) - 6.0, aisle / 2 + 0.5))
    m.tags.update(aisle=aisle, turn_radius=m.curve_radius)
    return m
