"""Training-scene augmentation: perturbations that real scenes have and generated ones lack.

`SceneAugmentation` returns a perturbed copy of a `Scene` (the input is never modified). The
datamodule applies it to the fit split only (`SceneDataModule(augment=...)`), before the BEV
raster is drawn, so the planner's inputs and its target (the expert future) move together.
Each perturbation has its own probability:

- **rotation** (heading noise): the whole scene (map, objects, centerline, history before t0,
  expert future) is rotated about the rear axle by a small angle while the ego stays at heading
  0, as a recorded t0 heading a few degrees off the direction of travel makes it look
  (CommonRoad / NGSIM headings scatter by about +-3 deg);
- **offset** (localisation noise): map, objects and centerline shift by a few decimetres
  against the ego, its history and its expert future;
- **lateral scale** (lane-width jitter): every lateral coordinate (y of map, objects,
  centerline, history and future) is scaled by a factor near 1, widening or narrowing all
  lanes together; headings follow the scaled geometry;
- **dropped lanes**: LANE / LANE_CONNECTOR polygons off the route are removed at random (real
  maps miss pieces; drivability is unchanged because drivable area is never a lane polygon);
- **acceleration noise**: Gaussian noise on the t0 acceleration (recorded accelerations are
  differentiated positions and noisy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from feax.data.scene import Scene
from feax.types import PolygonType


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass
class SceneAugmentation:
    """Random perturbations of training scenes, each applied with its probability.

    Args:
        rotation_p, rotation_deg: probability and half-range (degrees, uniform) of the rotation.
        offset_p, offset_m: probability and half-ranges (x, y) in metres of the map offset.
        lateral_scale_p, lateral_scale: probability and half-range of the lateral scale
            (a factor uniform in [1 - lateral_scale, 1 + lateral_scale]).
        drop_lanes_p: probability that each off-route lane polygon is dropped.
        accel_noise_p, accel_noise_mps2: probability and standard deviations (longitudinal,
            lateral; m/s^2) of the acceleration noise.
    """

    rotation_p: float = 0.5
    rotation_deg: float = 3.0
    offset_p: float = 0.5
    offset_m: tuple[float, float] = (0.5, 0.3)
    lateral_scale_p: float = 0.5
    lateral_scale: float = 0.08
    drop_lanes_p: float = 0.1
    accel_noise_p: float = 0.5
    accel_noise_mps2: tuple[float, float] = (0.7, 0.4)

    def __post_init__(self) -> None:
        for name in ("rotation_p", "offset_p", "lateral_scale_p", "drop_lanes_p", "accel_noise_p"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"SceneAugmentation.{name} must be a probability in [0, 1], got {v}")
        if not 0.0 <= self.lateral_scale < 0.5:
            raise ValueError(f"SceneAugmentation.lateral_scale must be in [0, 0.5), got {self.lateral_scale}")
        if self.rotation_deg < 0 or min(self.offset_m) < 0 or min(self.accel_noise_mps2) < 0:
            raise ValueError("SceneAugmentation: rotation_deg, offset_m and accel_noise_mps2 must be >= 0")

    def __call__(self, scene: Scene, rng: np.random.Generator) -> Scene:
        """A perturbed copy of `scene` (its arrays are not modified).

        The draws happen in a fixed order (rotation, offset, scale, lanes, acceleration), so the
        result is a pure function of the scene and `rng`'s state. The copy has no
        `reference_trajectory` (a PDM-Closed reference of the unperturbed scene would not fit).
        """
        u = rng.random(4)
        verts = scene.polygon_vertices.astype(np.float64)
        cl = scene.centerline.astype(np.float64)
        boxes = scene.agent_boxes.astype(np.float64)
        vel = scene.agent_velocity.astype(np.float64)
        hist = scene.ego_history.astype(np.float64)
        fut = scene.expert_future.astype(np.float64)
        if u[0] < self.rotation_p:
            a = math.radians(float(rng.uniform(-self.rotation_deg, self.rotation_deg)))
            c, s = math.cos(a), math.sin(a)
            R = np.array([[c, -s], [s, c]])
            verts = verts @ R.T
            cl = np.concatenate([cl[:, :2] @ R.T, _wrap(cl[:, 2:] + a)], 1)
            boxes = np.concatenate([boxes[..., :2] @ R.T, _wrap(boxes[..., 2:3] + a), boxes[..., 3:]], -1)
            vel = vel @ R.T
            # the ego keeps heading 0 at t0: its past and future turn with the world
            hist = np.concatenate([hist[:, :2] @ R.T, _wrap(hist[:, 2:] + a)], 1)
            hist[-1] = 0.0
            fut = np.concatenate([fut[:, :2] @ R.T, _wrap(fut[:, 2:] + a)], 1)
        if u[1] < self.offset_p:
            d = np.array(
                [rng.uniform(-self.offset_m[0], self.offset_m[0]), rng.uniform(-self.offset_m[1], self.offset_m[1])]
            )
            verts = verts + d
            cl = np.concatenate([cl[:, :2] + d, cl[:, 2:]], 1)
            boxes = np.concatenate([boxes[..., :2] + d, boxes[..., 2:]], -1)
        if u[2] < self.lateral_scale_p:
            f = float(rng.uniform(1.0 - self.lateral_scale, 1.0 + self.lateral_scale))

            def scale(xyh: np.ndarray) -> np.ndarray:
                h = np.arctan2(f * np.sin(xyh[..., 2]), np.cos(xyh[..., 2]))
                return np.stack([xyh[..., 0], f * xyh[..., 1], h], -1)

            verts = verts * np.array([1.0, f])
            cl = scale(cl)
            boxes = np.concatenate([scale(boxes[..., :3]), boxes[..., 3:]], -1)
            vel = vel * np.array([1.0, f])
            hist = scale(hist)
            fut = scale(fut)
        keep_poly = np.ones(scene.num_polygons, bool)
        if self.drop_lanes_p > 0:
            route = np.isin(scene.polygon_ids, scene.route_lane_ids)
            lane = np.isin(scene.polygon_types, PolygonType.LANES)
            keep_poly = ~(lane & ~route & (rng.random(scene.num_polygons) < self.drop_lanes_p))
        acc = scene.ego_acceleration.astype(np.float64)
        if u[3] < self.accel_noise_p:
            acc = acc + rng.normal(0.0, 1.0, 2) * np.asarray(self.accel_noise_mps2)
        offsets = scene.polygon_offsets
        if not keep_poly.all():
            sizes = np.diff(offsets)[keep_poly]
            vmask = np.repeat(keep_poly, np.diff(offsets))
            verts = verts[vmask]
            offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        return replace(
            scene,
            polygon_vertices=verts.astype(np.float32),
            polygon_offsets=offsets,
            polygon_types=scene.polygon_types[keep_poly],
            polygon_ids=scene.polygon_ids[keep_poly],
            centerline=cl.astype(np.float32),
            agent_boxes=boxes.astype(np.float32),
            agent_velocity=vel.astype(np.float32),
            ego_history=hist.astype(np.float32),
            expert_future=fut.astype(np.float32),
            ego_acceleration=acc.astype(np.float32),
            reference_trajectory=None,
        )
