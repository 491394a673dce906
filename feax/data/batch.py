"""Batching scenes: `collate_scenes` pads scenes into one `SceneBatch`, `uncollate` undoes it.

The padding rules are the `SceneBatch` docstring's (`feax.types`): polygons padded to the
largest ring by repeating their first vertex, the centerline by repeating its last vertex,
agents and route ids by zeros with masks. ``uncollate(collate_scenes(s))`` gives back the
scenes' arrays (float32, the format's dtypes).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from feax.data.scene import Scene
from feax.types import NUM_AGENT_STEPS, PolygonType, SceneBatch

__all__ = ["collate_scenes", "uncollate"]


def _pad_stack(arrs: Sequence[np.ndarray], axis: int, size: int | None = None, value: float = 0) -> np.ndarray:
    """Stack arrays padded with `value` along `axis` to the longest (at least `size`, 1)."""
    n = max([a.shape[axis] for a in arrs] + [size or 0, 1])
    shape = list(arrs[0].shape)
    shape[axis] = n
    out = np.full((len(arrs), *shape), value, dtype=np.result_type(*arrs))
    for i, a in enumerate(arrs):
        out[(i,) + (slice(None),) * axis + (slice(0, a.shape[axis]),)] = a
    return out


def collate_scenes(scenes: Sequence[Scene], extras: Sequence[dict[str, np.ndarray]] | None = None) -> SceneBatch:
    """Pad scenes into one SceneBatch (see its docstring for shapes and padding rules).

    Args:
        scenes: B scenes.
        extras: optional per-scene dicts of equally shaped arrays (e.g. rasters) to stack.
    """
    B = len(scenes)
    P = max([s.num_polygons for s in scenes] + [1])
    V = max([int(np.diff(s.polygon_offsets).max(initial=0)) for s in scenes] + [3])
    polys = np.zeros((B, P, V, 2), np.float32)
    nverts = np.zeros((B, P), np.int64)
    ptypes = np.full((B, P), -1, np.int64)
    pids = np.zeros((B, P), np.int64)
    on_route = np.zeros((B, P), bool)
    cols = np.arange(V)
    for b, s in enumerate(scenes):
        n = s.num_polygons
        if n == 0:
            continue
        off = np.asarray(s.polygon_offsets, np.int64)
        counts = np.diff(off)
        # vertex j of ring i, or the ring's first vertex past its end (closing padding: zero-length edges)
        idx = off[:-1, None] + np.where(cols[None] < counts[:, None], cols[None], 0)
        polys[b, :n] = s.polygon_vertices[idx]
        nverts[b, :n] = counts
        types = np.asarray(s.polygon_types, np.int64)
        ptypes[b, :n] = types
        pids[b, :n] = s.polygon_ids
        lanes = np.isin(types, PolygonType.LANES)
        on_route[b, :n] = lanes & np.isin(np.asarray(s.polygon_ids, np.int64), np.asarray(s.route_lane_ids, np.int64))
    route_ids = _pad_stack([s.route_lane_ids for s in scenes], 0)
    route_mask = _pad_stack([np.ones(len(s.route_lane_ids), bool) for s in scenes], 0)
    # pad the centerline by repeating its last vertex so that projection code stays finite
    L = max([len(s.centerline) for s in scenes] + [1])
    center = np.zeros((B, L, 3), np.float32)
    center_mask = np.zeros((B, L), bool)
    for b, s in enumerate(scenes):
        n = len(s.centerline)
        if n:
            center[b, :n] = s.centerline
            center[b, n:] = s.centerline[-1]
            center_mask[b, :n] = True
    boxes = _pad_stack([s.agent_boxes for s in scenes], 1)
    valid = _pad_stack([s.agent_valid for s in scenes], 1)
    atypes = _pad_stack([s.agent_types.astype(np.int64) for s in scenes], 0, value=-1)
    avel = _pad_stack([s.agent_velocity for s in scenes], 0)
    aids = _pad_stack([s.agent_ids for s in scenes], 0)
    amask = _pad_stack([np.ones(s.num_agents, bool) for s in scenes], 0)
    ref = np.zeros((B, NUM_AGENT_STEPS, 3), np.float32)
    has_ref = np.zeros(B, bool)
    for b, s in enumerate(scenes):
        if s.reference_trajectory is not None:
            ref[b] = s.reference_trajectory
            has_ref[b] = True
    t = torch.from_numpy
    extra_t: dict[str, torch.Tensor] = {}
    if extras:
        for key in extras[0]:
            extra_t[key] = t(np.stack([np.asarray(e[key]) for e in extras]))
    return SceneBatch(
        tokens=[s.token for s in scenes],
        log_names=[s.log_name for s in scenes],
        ego_history=t(np.stack([s.ego_history for s in scenes]).astype(np.float32)),
        ego_velocity=t(np.stack([s.ego_velocity for s in scenes]).astype(np.float32)),
        ego_acceleration=t(np.stack([s.ego_acceleration for s in scenes]).astype(np.float32)),
        driving_command=t(np.stack([s.driving_command for s in scenes]).astype(np.float32)),
        expert_future=t(np.stack([s.expert_future for s in scenes]).astype(np.float32)),
        polygons=t(polys),
        polygon_num_vertices=t(nverts),
        polygon_types=t(ptypes),
        polygon_ids=t(pids),
        polygon_on_route=t(on_route),
        polygon_mask=t(ptypes >= 0),
        route_lane_ids=t(route_ids.astype(np.int64)),
        route_lane_mask=t(route_mask),
        centerline=t(center),
        centerline_mask=t(center_mask),
        agent_boxes=t(boxes.astype(np.float32)),
        agent_valid=t(valid),
        agent_types=t(atypes),
        agent_velocity=t(avel.astype(np.float32)),
        agent_ids=t(aids.astype(np.int64)),
        agent_mask=t(amask),
        reference_trajectory=t(ref),
        has_reference=t(has_ref),
        speed_limit=t(np.asarray([s.speed_limit for s in scenes], np.float32)),
        extras=extra_t,
    )


def uncollate(batch: SceneBatch) -> list[Scene]:
    """Unpad a SceneBatch back into its B Scenes (on the CPU; `extras` are dropped).

    Example:
        >>> from feax.testing import straight_road_scene
        >>> s = straight_road_scene()
        >>> back = uncollate(collate_scenes([s, straight_road_scene("b")]))[0]
        >>> bool(np.array_equal(back.polygon_vertices, s.polygon_vertices)), back.num_agents == s.num_agents
        (True, True)
    """

    def np_(t: torch.Tensor) -> np.ndarray:
        return t.detach().cpu().numpy()

    pmask, nverts, rings = np_(batch.polygon_mask), np_(batch.polygon_num_vertices), np_(batch.polygons)
    amask, cmask, rmask = np_(batch.agent_mask), np_(batch.centerline_mask), np_(batch.route_lane_mask)
    has_ref = np_(batch.has_reference)
    scenes = []
    for b in range(len(batch)):
        pm = pmask[b]
        nv = nverts[b][pm]
        polys = rings[b][pm]
        verts = np.concatenate([polys[i, : nv[i]] for i in range(len(nv))]) if len(nv) else np.zeros((0, 2), np.float32)
        am, cm = amask[b], cmask[b]
        scenes.append(
            Scene(
                token=batch.tokens[b],
                log_name=batch.log_names[b],
                ego_history=np_(batch.ego_history[b]),
                ego_velocity=np_(batch.ego_velocity[b]),
                ego_acceleration=np_(batch.ego_acceleration[b]),
                driving_command=np_(batch.driving_command[b]),
                expert_future=np_(batch.expert_future[b]),
                polygon_vertices=verts.astype(np.float32),
                polygon_offsets=np.concatenate([[0], np.cumsum(nv)]).astype(np.int64),
                polygon_types=np_(batch.polygon_types[b])[pm].astype(np.int8),
                polygon_ids=np_(batch.polygon_ids[b])[pm],
                route_lane_ids=np_(batch.route_lane_ids[b])[rmask[b]],
                centerline=np_(batch.centerline[b])[cm],
                agent_boxes=np_(batch.agent_boxes[b])[:, am],
                agent_valid=np_(batch.agent_valid[b])[:, am],
                agent_types=np_(batch.agent_types[b])[am].astype(np.int8),
                agent_velocity=np_(batch.agent_velocity[b])[am],
                agent_ids=np_(batch.agent_ids[b])[am],
                reference_trajectory=np_(batch.reference_trajectory[b]) if bool(has_ref[b]) else None,
                speed_limit=float(batch.speed_limit[b]),
            )
        )
    return scenes
