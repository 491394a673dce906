"""Hand-built scenes with known geometry, for tests, examples and benchmarks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from feax.data.scene import Scene
from feax.types import NUM_AGENT_STEPS, AgentType, PolygonType


@dataclass
class AgentSpec:
    """A box moving at constant velocity in the t0 ego frame (x, y of its centre at t0)."""

    x: float
    y: float
    heading: float = 0.0
    speed: float = 0.0
    length: float = 4.5
    width: float = 1.9
    type: int = AgentType.VEHICLE
    track_id: int = 0


def _rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float32)


def straight_road_scene(
    token: str = "straight",
    speed: float = 10.0,
    lane_width: float = 3.5,
    num_lanes: int = 2,
    x_min: float = -30.0,
    x_max: float = 150.0,
    agents: Sequence[AgentSpec] = (),
    expert_future: np.ndarray | None = None,
    with_reference: bool = True,
) -> Scene:
    """A straight road along +x: lane 0 holds the ego (centre y = 0), lanes 1.. to its left.

    The ROADBLOCK spans y in [-lane_width / 2, (num_lanes - 0.5) * lane_width]; LANE ids are
    100 + i, the route is lane 100, the centerline is y = 0 at 1 m spacing. The expert (and the
    reference, when asked) drive straight at constant `speed`.
    """
    y0, y1 = -lane_width / 2, (num_lanes - 0.5) * lane_width
    polys = [_rect(x_min, x_max, y0, y1)]
    types = [PolygonType.ROADBLOCK]
    ids = [1]
    for i in range(num_lanes):
        polys.append(_rect(x_min, x_max, y0 + i * lane_width, y0 + (i + 1) * lane_width))
        types.append(PolygonType.LANE)
        ids.append(100 + i)
    offsets = np.cumsum([0] + [len(p) for p in polys]).astype(np.int64)
    cx = np.arange(x_min, x_max + 1e-6, 1.0, dtype=np.float32)
    centerline = np.stack([cx, np.zeros_like(cx), np.zeros_like(cx)], -1)
    t = np.arange(1, 9, dtype=np.float32) * 0.5
    if expert_future is None:
        expert_future = np.stack([speed * t, np.zeros_like(t), np.zeros_like(t)], -1)
    th = np.arange(-3, 1, dtype=np.float32) * 0.5
    history = np.stack([speed * th, np.zeros_like(th), np.zeros_like(th)], -1)
    n = len(agents)
    boxes = np.zeros((NUM_AGENT_STEPS, n, 5), np.float32)
    ta = np.arange(NUM_AGENT_STEPS, dtype=np.float32) * 0.1
    for k, a in enumerate(agents):
        boxes[:, k, 0] = a.x + a.speed * np.cos(a.heading) * ta
        boxes[:, k, 1] = a.y + a.speed * np.sin(a.heading) * ta
        boxes[:, k, 2] = a.heading
        boxes[:, k, 3] = a.length
        boxes[:, k, 4] = a.width
    ref = None
    if with_reference:
        tr = np.arange(NUM_AGENT_STEPS, dtype=np.float32) * 0.1
        ref = np.stack([speed * tr, np.zeros_like(tr), np.zeros_like(tr)], -1).astype(np.float32)
    return Scene(
        token=token,
        log_name="feax.testing",
        ego_history=history.astype(np.float32),
        ego_velocity=np.array([speed, 0.0], np.float32),
        ego_acceleration=np.zeros(2, np.float32),
        driving_command=np.array([0, 1, 0, 0], np.float32),
        expert_future=np.asarray(expert_future, np.float32),
        polygon_vertices=np.concatenate(polys).astype(np.float32),
        polygon_offsets=offsets,
        polygon_types=np.array(types, np.int8),
        polygon_ids=np.array(ids, np.int64),
        route_lane_ids=np.array([100], np.int64),
        centerline=centerline.astype(np.float32),
        agent_boxes=boxes,
        agent_valid=np.ones((NUM_AGENT_STEPS, n), bool),
        agent_types=np.array([a.type for a in agents], np.int8),
        agent_velocity=np.array(
            [[a.speed * np.cos(a.heading), a.speed * np.sin(a.heading)] for a in agents], np.float32
        ).reshape(n, 2),
        agent_ids=np.array([a.track_id or k + 1 for k, a in enumerate(agents)], np.int64),
        reference_trajectory=ref,
        speed_limit=15.0,
    )
