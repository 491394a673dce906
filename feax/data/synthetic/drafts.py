"""The stages' shared pieces of one synthetic scene: the draft's records (drive, agents, t0 frame),
the generator's SceneInfo and Rejected, the time indices, and the ego-box and overlap helpers
used by `feax.data.synthetic.scenes` (drive, agents) and `feax.data.synthetic.assemble`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from feax.data.synthetic.maps import SceneMap
from feax.data.synthetic.traffic import (
    T0_INDEX,
    Pedestrian,
    Vehicle,
)
from feax.geometry.se2 import boxes_overlap_np
from feax.types import PACIFICA

LAST_CHECK_INDEX = T0_INDEX + 40  # t = 4.0 s, the end of the expert future


FUTURE_INDICES = T0_INDEX + 5 * np.arange(1, 9)  # t = 0.5 ... 4.0 s


HISTORY_INDICES = np.array([0, 5, 10, 15])  # t = -1.5, -1.0, -0.5, 0.0 s


MAP_RADIUS = 100.0


CURVATURE_FILTERS = ("off", "faithful")  # the generator's curvature rejection; "off" is the default


@dataclass
class SceneInfo:
    """What the generator knows about a scene (for the report; not stored in the scene file)."""

    kind: str
    command: int
    curve_radius: float
    lead: str
    tags: dict[str, float] = field(default_factory=dict)
    expert_10hz: np.ndarray | None = None  # (56, 3) rear-axle poses at t = -1.5 ... 4.0 s, t0 frame


class Rejected(Exception):
    """The expert of a draft scene broke a check; `reason` says which."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _ego_box(poses: np.ndarray) -> np.ndarray:
    """(T, 5) ego boxes (centre x, y, heading, length, width) from rear-axle poses (T, 3)."""
    c = poses[:, :2] + PACIFICA.rear_axle_to_center * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], -1)
    return np.concatenate(
        [c, poses[:, 2:3], np.full((len(poses), 1), PACIFICA.length), np.full((len(poses), 1), PACIFICA.width)], -1
    )


def _overlap(a: np.ndarray, b: np.ndarray, grow_l: float = 0.0, grow_w: float = 0.0) -> np.ndarray:
    """(T, N) closed-set overlap of boxes a (T, 5) (grown by grow_l / grow_w on each side) and b (T, N, 5)."""
    out = np.zeros(b.shape[:2], bool)
    if b.shape[1] == 0:
        return out
    # only agents that ever come within reach of the ego need the full test
    reach = np.hypot(a[:, 3] / 2 + grow_l, a[:, 4] / 2 + grow_w)[:, None] + np.hypot(b[..., 3], b[..., 4]) / 2
    d2 = (b[..., 0] - a[:, None, 0]) ** 2 + (b[..., 1] - a[:, None, 1]) ** 2
    cols = np.flatnonzero((d2 <= reach**2).any(0))
    if len(cols):
        out[:, cols] = boxes_overlap_np(a[:, None, :], b[:, cols], grow_l, grow_w)
    return out


def _choose(rng: np.random.Generator, options: dict[str, float]) -> str:
    keys = list(options)
    p = np.array([options[k] for k in keys], np.float64)
    return keys[int(rng.choice(len(keys), p=p / p.sum()))]


@dataclass
class _Drive:
    """The simulated world of a draft scene, in the map frame."""

    kind: str
    lead: str
    m: SceneMap
    vehicles: list[Vehicle]
    vehicle_poses: np.ndarray  # (T, N, 3) vehicle centre poses at 10 Hz
    peds: list[Pedestrian]
    ego_run: dict[str, np.ndarray]  # simulate_ego's output: pose (T, 3) rear axle, s, v, a, yaw_rate


@dataclass
class _Agents:
    """Every object of the scene (T, N, 5) boxes with their type, and which survive the culling."""

    boxes: list[np.ndarray]  # N of (T, 5) centre x, y, heading, length, width
    types: list[int]
    movable: list[bool]
    keep: np.ndarray  # (N,) bool


@dataclass
class _Frame:
    """The t0 rear-axle frame: its origin in the map frame and the expert and map in it."""

    origin: np.ndarray  # (3,) t0 rear-axle pose in the map frame
    ego_local: np.ndarray  # (T, 3) expert rear-axle poses, t0 frame
    polys: list[np.ndarray]  # rings within MAP_RADIUS, t0 frame, float32
    ptypes: list[int]
    pids: list[int]


class _StreamPaths:
    """paths[k] = m.streams[k].path, built only for the streams that carry vehicles."""

    def __init__(self, m: SceneMap) -> None:
        self.m = m

    def __getitem__(self, k: int):
        return self.m.streams[int(k)].path
