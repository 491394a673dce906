"""Shared dataclasses, shape conventions and vehicle constants.

Shape letters used across feax (each means one thing everywhere):
    B  batch (scenes)          G  trajectories per scene: samples, proposals, the GRPO group
                                  (the scorer simulates 1 + G: the PDM-Closed reference first)
    H  planned poses (8)       D  pose dims (3: x, y, heading)
    K  denoising steps         N  agents (objects of a scene), never rows or tokens
    P  map polygons            V  vertices per polygon (padded)
    T  time steps (agents: 51 at 10 Hz, 0..5 s; simulated states: 41, 0..4 s)
    L  centerline vertices     S  scene tokens (encoder output)
    C  channels / widths       M  flattened rows of a local computation (named where used)

The one exception is the public file format's own notation: `shared/specs/scene-format.md`
writes the scenes of a shard or proposals file as S (``trajectories`` (S, G, 8, 3)), and the
readers, writers and their error messages quote the format page as written; no tensor inside a
model uses S for anything but scene tokens.

All geometry is in the t0 ego rear-axle frame: metres, radians, seconds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from typing import Any

import torch
from torch import Tensor

# --------------------------------------------------------------------------------------------
# Time grids (scene-format.md)
# --------------------------------------------------------------------------------------------
NUM_HISTORY = 4  # poses at t = -1.5, -1.0, -0.5, 0.0 s
NUM_POSES = 8  # planned poses at t = 0.5 .. 4.0 s
POSE_DT = 0.5  # s between planned poses
NUM_AGENT_STEPS = 51  # agent boxes at t = 0.0 .. 5.0 s
AGENT_DT = 0.1  # s


# --------------------------------------------------------------------------------------------
# Map and agent type codes (scene-format.md)
# --------------------------------------------------------------------------------------------
class PolygonType:
    ROADBLOCK = 0
    INTERSECTION = 1
    CARPARK_AREA = 2
    LANE = 3
    LANE_CONNECTOR = 4

    DRIVABLE = (ROADBLOCK, INTERSECTION, CARPARK_AREA)
    LANES = (LANE, LANE_CONNECTOR)
    NAMES = ("ROADBLOCK", "INTERSECTION", "CARPARK_AREA", "LANE", "LANE_CONNECTOR")


class AgentType:
    VEHICLE = 0
    PEDESTRIAN = 1
    BICYCLE = 2
    TRAFFIC_CONE = 3
    BARRIER = 4
    CZONE_SIGN = 5
    GENERIC_OBJECT = 6

    AGENTS = (VEHICLE, PEDESTRIAN, BICYCLE)  # moving road users: an at-fault hit gives NC 0
    STATIC = (TRAFFIC_CONE, BARRIER, CZONE_SIGN, GENERIC_OBJECT)  # at-fault hit gives NC 0.5
    NAMES = ("vehicle", "pedestrian", "bicycle", "traffic_cone", "barrier", "czone_sign", "generic_object")


# --------------------------------------------------------------------------------------------
# Ego vehicle: Chrysler Pacifica (nuPlan get_pacifica_parameters), rear-axle reference
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VehicleParameters:
    """Ego box and wheelbase in metres; the reference point is the rear axle."""

    length: float = 5.176
    width: float = 2.297
    front_length: float = 4.049  # rear axle -> front bumper
    rear_length: float = 1.127  # rear axle -> rear bumper
    wheel_base: float = 3.089
    min_turning_radius: float = 6.0

    @property
    def half_length(self) -> float:
        return self.length / 2.0

    @property
    def half_width(self) -> float:
        return self.width / 2.0

    @property
    def rear_axle_to_center(self) -> float:
        return self.half_length - self.rear_length  # 1.461 m


PACIFICA = VehicleParameters()


# --------------------------------------------------------------------------------------------
# Batches
# --------------------------------------------------------------------------------------------
@dataclass
class SceneBatch:
    """A padded batch of scenes (collate of `feax.data.scene.Scene`).

    Ragged keys are padded; masks say what is real. Padded polygon vertices repeat the
    polygon's first vertex, so treating a padded row as a closed ring of V vertices yields
    exactly the original ring (the extra edges have zero length).

    Attributes (shapes; float tensors are float32):
        tokens: list of B scene tokens.
        log_names: list of B source log / generator ids (the scene file's `log_name`; the
            synthetic generator writes ``feax.data.synthetic-v<N>:<scene type>``).
        ego_history: (B, 4, 3) poses at t = -1.5 .. 0 s.
        ego_velocity: (B, 2) body-frame velocity at t0, m/s.
        ego_acceleration: (B, 2) body-frame acceleration at t0, m/s^2.
        driving_command: (B, 4) one-hot [left, straight, right, unknown].
        expert_future: (B, 8, 3) expert poses at t = 0.5 .. 4.0 s.
        polygons: (B, P, V, 2) polygon vertices.
        polygon_num_vertices: (B, P) int64, 0 for padding polygons.
        polygon_types: (B, P) int64 type codes, -1 for padding.
        polygon_ids: (B, P) int64.
        polygon_on_route: (B, P) bool: LANE/LANE_CONNECTOR whose id is in route_lane_ids.
        polygon_mask: (B, P) bool.
        route_lane_ids: (B, R) int64, route_lane_mask: (B, R) bool.
        centerline: (B, L, 3), centerline_mask: (B, L) bool.
        agent_boxes: (B, T, N, 5) (x, y, heading, length, width) at t = 0 .. 5 s.
        agent_valid: (B, T, N) bool.
        agent_types: (B, N) int64, -1 for padding.
        agent_velocity: (B, N, 2), agent_ids: (B, N) int64, agent_mask: (B, N) bool.
        reference_trajectory: (B, 51, 3) PDM-Closed poses (zeros where absent).
        has_reference: (B,) bool.
        speed_limit: (B,) m/s, NaN when unknown.
        extras: per-sample observations added by the dataset (e.g. "bev" (B, C, Hr, Wr),
            "sdf" (B, Hs, Ws), "features" (B, S, C)), stacked.
    """

    tokens: list[str]
    log_names: list[str]
    ego_history: Tensor
    ego_velocity: Tensor
    ego_acceleration: Tensor
    driving_command: Tensor
    expert_future: Tensor
    polygons: Tensor
    polygon_num_vertices: Tensor
    polygon_types: Tensor
    polygon_ids: Tensor
    polygon_on_route: Tensor
    polygon_mask: Tensor
    route_lane_ids: Tensor
    route_lane_mask: Tensor
    centerline: Tensor
    centerline_mask: Tensor
    agent_boxes: Tensor
    agent_valid: Tensor
    agent_types: Tensor
    agent_velocity: Tensor
    agent_ids: Tensor
    agent_mask: Tensor
    reference_trajectory: Tensor
    has_reference: Tensor
    speed_limit: Tensor
    extras: dict[str, Tensor] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.tokens)

    @property
    def batch_size(self) -> int:
        return len(self.tokens)

    @property
    def device(self) -> torch.device:
        return self.ego_velocity.device

    def to(self, *args: Any, **kwargs: Any) -> "SceneBatch":
        """Move (or cast, for floating tensors) every tensor, like `Tensor.to`."""

        def move(t: Tensor) -> Tensor:
            if t.is_floating_point():
                return t.to(*args, **kwargs)
            # never cast integer / bool masks to a float dtype
            dev = kwargs.get("device", next((a for a in args if isinstance(a, (str, torch.device))), None))
            return t.to(dev) if dev is not None else t

        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Tensor):
                out[f.name] = move(v)
            elif isinstance(v, dict):
                out[f.name] = {k: move(x) for k, x in v.items()}
            else:
                out[f.name] = v
        return SceneBatch(**out)

    def select(self, index: Tensor | list[int] | slice) -> "SceneBatch":
        """Sub-batch along B (index tensor, list or slice)."""
        if isinstance(index, Tensor):
            index = index.tolist()
        if isinstance(index, slice):
            index = list(range(len(self.tokens)))[index]
        idx = torch.as_tensor(index, dtype=torch.long, device=self.device)
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Tensor):
                out[f.name] = v.index_select(0, idx)
            elif isinstance(v, dict):
                out[f.name] = {k: x.index_select(0, idx) for k, x in v.items()}
            else:
                out[f.name] = [v[i] for i in index]
        return SceneBatch(**out)

    def repeat_interleave(self, repeats: int) -> "SceneBatch":
        """Each scene repeated `repeats` times consecutively (B -> B * repeats)."""
        index = [i for i in range(len(self.tokens)) for _ in range(repeats)]
        return self.select(index)

    def replace(self, **changes: Any) -> "SceneBatch":
        return dataclasses.replace(self, **changes)
