"""Route correction (§4.2), starting lane (§4.4) and the Dijkstra centerline (§4.5) of `shared/specs/navsim-data.md`."""

from __future__ import annotations

import math
from collections import deque
from typing import Sequence

import numpy as np

from feax.data.converters.common import (
    ConversionSkip,
)
from feax.data.converters.navsim.logs import (
    BACKWARD_DEPTH,
    BFS_BUDGET,
    CANDIDATE_DISPLACEMENT_M,
    CANDIDATE_HEADING_ERR,
    CANDIDATE_RADIUS_M,
    CENTERLINE_SEARCH_DEPTH,
    FORWARD_DEPTH,
    LOOP_OVERLAP_M2,
)
from feax.data.converters.navsim.map import BlockObj, LaneObj, NuPlanMap
from feax.geometry.se2 import normalize_angle_np
from feax.types import PACIFICA


# --------------------------------------------------------------------------------------------
# Route (§4.2) and centerline (§4.5)
# --------------------------------------------------------------------------------------------
def _bfs(
    start: BlockObj, target_ids: Sequence[int], max_depth: int, forward: bool = True
) -> tuple[list[BlockObj], bool]:
    """navsim's level-order block search: no visited set, parents keyed by (id, depth)."""
    targets = set(int(t) for t in target_ids)
    queue: deque = deque([start, None])
    parent: dict[tuple[str, int, int], BlockObj | None] = {(start.kind, start.id, 1): None}
    depth, end, end_depth, found, pops = 1, start, 1, False, 0
    while queue:
        cur = queue.popleft()
        if cur is None:
            depth += 1
            queue.append(None)
            if queue[0] is None:
                break
            continue
        if depth > max_depth:
            break
        if cur.id in targets:
            end, end_depth, found = cur, depth, True
            break
        for nxt in cur.outgoing if forward else cur.incoming:
            queue.append(nxt)
            parent[(nxt.kind, nxt.id, depth + 1)] = cur
            end, end_depth = nxt, depth + 1
        pops += 1
        if pops > BFS_BUDGET:
            raise ConversionSkip(f"route search from block {start.id} exceeded {BFS_BUDGET} expansions")
    if not found:
        return [], False
    path = [end]
    node, d = end, end_depth
    while (prev := parent.get((node.kind, node.id, d))) is not None:
        node = prev
        d -= 1
        path.append(node)
    if forward:
        path.reverse()
    return path, True


def roadblock_candidates(m: NuPlanMap, pose: np.ndarray, route_ids: set[int]) -> tuple[BlockObj, list[BlockObj]]:
    """§4.2 step 1: the starting block and the candidate list it was chosen from."""
    xy, heading = pose[:2], float(pose[2])
    blocks = m.proximal_blocks(xy, CANDIDATE_RADIUS_M)
    if not blocks:
        blocks = [b for b in (m.nearest_block(xy, "roadblock"), m.nearest_block(xy, "connector")) if b is not None]
    if not blocks:
        raise ConversionSkip("the map has no roadblocks")
    on: list[BlockObj] = []
    off: list[BlockObj] = []
    on_d: list[float] = []
    off_d: list[float] = []
    per_block: list[float] = []
    for b in blocks:
        best_d = math.inf
        for lane in b.interior:
            if lane.baseline is None or len(lane.baseline) == 0:
                continue
            dist = np.hypot(*(lane.baseline[:, :2] - xy).T)
            i = int(np.argmin(dist))
            d = float(dist[i])
            e = abs(float(normalize_angle_np(lane.baseline[i, 2] - heading)))
            best_d = min(best_d, d)
            if e < CANDIDATE_HEADING_ERR and d < CANDIDATE_DISPLACEMENT_M:
                (on if b.id in route_ids else off).append(b)
                (on_d if b.id in route_ids else off_d).append(d)
        per_block.append(best_d)
    if on:
        return on[int(np.argmin(on_d))], on
    if off:
        return off[int(np.argmin(off_d))], off
    return blocks[int(np.argmin(per_block))], blocks


def _remove_route_loops(m: NuPlanMap, ids: list[int]) -> list[int]:
    """§4.2 Fix 3: cut the route before the first roadblock connector overlapping an earlier one by > 1 m^2."""
    seen: list = []
    for i, bid in enumerate(ids):
        b = m.block(bid)
        if b is None or b.kind != "connector":
            continue
        if any(b.polygon.intersection(p).area > LOOP_OVERLAP_M2 for p in seen):
            return ids[:i]
        seen.append(b.polygon)
    return ids


def _block(m: NuPlanMap, bid: int) -> BlockObj:
    """`m.block` of an id known to be in the map (checked by `correct_route`, or from its graph)."""
    b = m.block(bid)
    assert b is not None, bid
    return b


def correct_route(m: NuPlanMap, pose: np.ndarray, raw_ids: Sequence[int]) -> list[int]:
    """§4.2: de-duplicate, then Fix 1 (ego off route), Fix 2 (gaps), Fix 3 (loops)."""
    ids = list(dict.fromkeys(int(i) for i in raw_ids))
    for bid in ids:
        if m.block(bid) is None:
            raise ConversionSkip(f"route roadblock {bid} is neither a ROADBLOCK nor a ROADBLOCK_CONNECTOR of the map")
    start, candidates = roadblock_candidates(m, pose, set(ids))
    if start.id not in ids:
        path, found = _bfs(_block(m, ids[0]), [c.id for c in candidates], BACKWARD_DEPTH, forward=False)
        if found:
            ids = [b.id for b in path[:-1]] + ids
        else:
            path, found = _bfs(start, ids[:3], FORWARD_DEPTH, forward=True)
            if found:
                j = ids.index(path[-1].id)
                ids = [b.id for b in path] + ids[j + 1 :]
    inserts = []
    for i in range(len(ids) - 1):
        a, b = _block(m, ids[i]), _block(m, ids[i + 1])
        if a.id not in [e.id for e in b.incoming]:
            path, found = _bfs(a, [b.id], FORWARD_DEPTH, forward=True)
            if found and len(path) >= 3:
                inserts.append((i + 1, [p.id for p in path[1:-1]]))
    offset = 0
    for at, new in inserts:
        ids[at + offset : at + offset] = new
        offset += len(new)
    return _remove_route_loops(m, ids)


def route_dicts(m: NuPlanMap, ids: Sequence[int]) -> tuple[list[BlockObj], dict[tuple[int, int], LaneObj]]:
    """(blocks in route order, de-duplicated; ordered lane key -> lane of their interiors)."""
    blocks = [_block(m, i) for i in dict.fromkeys(ids)]
    lanes: dict[tuple[int, int], LaneObj] = {}
    for b in blocks:
        for lane in b.interior:
            lanes.setdefault(lane.key, lane)
    return blocks, lanes


def starting_lane(pose: np.ndarray, drivable: list, route_lanes: dict[tuple[int, int], LaneObj]) -> LaneObj | None:
    """§4.4: an on-route polygon touching the rear axle with the smallest heading error, else
    the first route lane containing the ego centre, else the route lane nearest the footprint."""
    from shapely.geometry import Point, Polygon  # optional: shapely

    xy, heading = pose[:2], float(pose[2])
    pt = Point(float(xy[0]), float(xy[1]))
    by_id: dict[int, LaneObj] = {}
    for lane in route_lanes.values():
        by_id.setdefault(lane.id, lane)
    cands, errs = [], []
    for _, pid, geom in drivable:  # navsim matches every intersecting token against the route lane ids
        if pid in by_id and geom.intersects(pt):
            lane = by_id[pid]
            if lane.baseline is None:
                continue
            i = int(np.argmin(np.hypot(*(lane.baseline[:, :2] - xy).T)))
            cands.append(lane)
            errs.append(abs(float(normalize_angle_np(lane.baseline[i, 2] - heading))))
    if cands:
        return cands[int(np.argmin(errs))]
    c, s = math.cos(heading), math.sin(heading)
    center = xy + PACIFICA.rear_axle_to_center * np.array([c, s])
    hl, hw = PACIFICA.half_length, PACIFICA.half_width
    corners = [
        center + sx * hl * np.array([c, s]) + sy * hw * np.array([-s, c])
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))
    ]
    footprint = Polygon(corners)
    cpt = Point(float(center[0]), float(center[1]))
    best, best_d = None, math.inf
    for lane in route_lanes.values():
        if lane.polygon is None:
            continue
        if lane.polygon.contains(cpt):
            return lane
        d = lane.polygon.distance(footprint)
        if d < best_d:
            best, best_d = lane, d
    return best


def dijkstra_lanes(start: LaneObj, target_block: int, candidates: set[tuple[int, int]]) -> tuple[list[LaneObj], bool]:
    """§4.5 step 2: cheapest lane path (cost = entered lanes' baseline lengths) into `target_block`."""
    queue, dist, depth = [start], [1.0], [1]
    frontier = [start.key]
    parent: dict[tuple[int, int], LaneObj | None] = {start.key: None}
    expanded, expanded_keys, expanded_dist, expanded_depth = [], set(), [], []
    end, found = start, False
    while queue:
        idx = min(range(len(dist)), key=lambda i: (dist[i], i))
        cur, cur_d, cur_depth = queue[idx], dist[idx], depth[idx]
        del queue[idx], dist[idx], depth[idx], frontier[idx]
        if cur.roadblock_id == target_block:
            end, found = cur, True
            break
        expanded.append(cur)
        expanded_keys.add(cur.key)
        expanded_dist.append(cur_d)
        expanded_depth.append(cur_depth)
        for nxt in cur.outgoing:
            if nxt.key not in candidates:
                continue
            alt = cur_d + nxt.length
            if nxt.key not in expanded_keys and nxt.key not in frontier:
                parent[nxt.key] = cur
                queue.append(nxt)
                frontier.append(nxt.key)
                dist.append(alt)
                depth.append(cur_depth + 1)
            elif nxt.key in frontier:
                j = frontier.index(nxt.key)
                if alt < dist[j]:
                    parent[nxt.key] = cur
                    dist[j] = alt
                    depth[j] = cur_depth + 1
    if not found:
        top = max(expanded_depth)
        at_top = [i for i, d in enumerate(expanded_depth) if d == top]
        end = expanded[min(at_top, key=lambda i: (expanded_dist[i], i))]
    path = [end]
    while (prev := parent.get(path[-1].key)) is not None:
        path.append(prev)
    return path[::-1], found


def route_centerline(start: LaneObj, blocks: list[BlockObj], route_lanes: dict) -> np.ndarray:
    """§4.5: (L, 3) global centerline from the starting lane to the route's 30th block ahead."""
    ids = [b.id for b in blocks]
    i = ids.index(start.roadblock_id) if start.roadblock_id in ids else 0
    target = ids[i : i + CENTERLINE_SEARCH_DEPTH][-1]
    path, _ = dijkstra_lanes(start, target, set(route_lanes))
    parts = [lane.baseline for lane in path if lane.baseline is not None]
    return np.concatenate(parts) if parts else np.zeros((0, 3))
