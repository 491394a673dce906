"""Rasters of a scene: the BEV observation channels and the drivable-area signed distance field.

The BEV raster feeds the BEV encoder (`batch.extras["bev"]`); the drivable SDF is the local
road prior of FeaXDrive's drivable-area guidance (`shared/specs/feaxdrive.md` section 5: OpenCV
fillPoly + distanceTransform, metres, positive inside, clipped to +-50 m, window x in [-10, 80],
y in [-30, 30] at 0.2 m), built by `feax.geometry.sdf` (batched: `drivable_sdf_batch`, also
importable from here; one `Scene`: `drivable_sdf` below). Both use the grid convention of
`feax.geometry.sdf.RasterWindow`:
arrays are (rows, cols) with row i at y = y_min + i r (left) and column j at x = x_min + j r
(forward), in the t0 rear-axle frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from feax.data.scene import Scene
from feax.geometry.sdf import (  # SDF_WINDOW, drivable_mask and drivable_sdf_batch lived here: re-exported
    _SHIFT,
    SDF_WINDOW,
    RasterWindow,
    _fixed,
    drivable_mask,
    drivable_sdf_batch,
    fill_polygons,
    polygons_sdf,
    signed_distance,
)
from feax.geometry.se2 import box_corners_np
from feax.types import PACIFICA, AgentType, PolygonType

__all__ = [
    "BEV_CHANNELS",
    "DEFAULT_BEV_CHANNELS",
    "RasterConfig",
    "RasterWindow",
    "SDF_WINDOW",
    "bev_raster",
    "drivable_mask",
    "drivable_sdf",
    "drivable_sdf_batch",
]

_CLIP_M = 50.0

# name -> meaning (units); the BEV raster stacks the configured names in the configured order
BEV_CHANNELS: dict[str, str] = {
    "drivable": "1 inside the union of ROADBLOCK / INTERSECTION / CARPARK_AREA polygons",
    "lanes": "1 inside LANE / LANE_CONNECTOR polygons",
    "lane_boundaries": "1 on the outlines of LANE / LANE_CONNECTOR polygons (1-cell lines)",
    "route": "1 inside the LANE / LANE_CONNECTOR polygons on the route",
    "centerline": "1 on the route centerline polyline (1-cell line)",
    "agents": "1 inside the t0 boxes of vehicles, pedestrians and bicycles",
    "static_objects": "1 inside the t0 boxes of cones, barriers, signs and generic objects",
    "agent_vx": "x velocity (t0 ego frame, m/s) of each object, inside its t0 box",
    "agent_vy": "y velocity (t0 ego frame, m/s) of each object, inside its t0 box",
    "ego": "1 inside the ego's Pacifica footprint at t0",
    "drivable_sdf": "signed distance to the drivable boundary, metres (positive inside, clipped)",
}
DEFAULT_BEV_CHANNELS = (
    "drivable",
    "lane_boundaries",
    "route",
    "centerline",
    "agents",
    "static_objects",
    "agent_vx",
    "agent_vy",
    "ego",
)


@dataclass
class RasterConfig:
    """BEV observation raster: window, resolution and channel list.

    The default is a 128 x 128 raster at 0.5 m covering 63.5 m ahead / 16 m behind and
    31.75 m to each side.

    Args:
        x_min, x_max: forward extent (first / last column centre), metres.
        y_min, y_max: lateral extent (first / last row centre), metres.
        resolution_m: cell size, metres.
        channels: channel names in output order, from `BEV_CHANNELS`.
    """

    x_min: float = -16.0
    x_max: float = 47.5
    y_min: float = -31.75
    y_max: float = 31.75
    resolution_m: float = 0.5
    channels: list[str] = field(default_factory=lambda: list(DEFAULT_BEV_CHANNELS))

    def __post_init__(self) -> None:
        unknown = [c for c in self.channels if c not in BEV_CHANNELS]
        if unknown:
            raise ValueError(f"RasterConfig.channels: unknown channel(s) {unknown}; valid: {', '.join(BEV_CHANNELS)}")
        if len(set(self.channels)) != len(self.channels):
            raise ValueError(f"RasterConfig.channels lists a channel twice: {self.channels}")
        _ = self.window  # validates the extents

    @property
    def window(self) -> RasterWindow:
        return RasterWindow(self.x_min, self.x_max, self.y_min, self.y_max, self.resolution_m)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(C, H, W) of the raster."""
        return (len(self.channels), *self.window.shape)


# --------------------------------------------------------------------------------------------
# drawing helpers (cv2 on uint8 / float32 images, fixed-point vertices)
# --------------------------------------------------------------------------------------------
def _lines(image: np.ndarray, polylines: Sequence[np.ndarray], window: RasterWindow, closed: bool) -> None:
    import cv2  # startup: OpenCV takes ~0.3 s to import; only the raster / SDF paths use it

    pts = [_fixed(window, p) for p in polylines if len(p) >= 2]
    if pts:
        cv2.polylines(image, pts, closed, 1, thickness=1, lineType=cv2.LINE_8, shift=_SHIFT)


# --------------------------------------------------------------------------------------------
# drivable area SDF of one scene
# --------------------------------------------------------------------------------------------
def drivable_sdf(scene: Scene, window: RasterWindow | None = None, clip_m: float = _CLIP_M) -> np.ndarray:
    """Signed distance to the drivable-area boundary (feaxdrive.md section 5).

    Args:
        scene: the scene (its ROADBLOCK / INTERSECTION / CARPARK_AREA polygons).
        window: raster window (default: the paper's, 301 x 451 at 0.2 m).
        clip_m: clip to [-clip_m, clip_m].

    Returns:
        (H, W) float32 metres, positive inside the drivable area.
    """
    window = SDF_WINDOW if window is None else window
    return polygons_sdf(scene.polygons(PolygonType.DRIVABLE), window, clip_m)


# --------------------------------------------------------------------------------------------
# BEV observation raster
# --------------------------------------------------------------------------------------------
def bev_raster(scene: Scene, config: RasterConfig | None = None) -> np.ndarray:
    """The BEV observation raster of one scene.

    Channels are those of `config.channels` in that order (see `BEV_CHANNELS`); the default
    order is drivable, lane_boundaries, route, centerline, agents, static_objects, agent_vx,
    agent_vy, ego. Objects are drawn at t0 (those valid at t = 0).

    Args:
        scene: the scene.
        config: window, resolution and channels (default `RasterConfig()`, 9 x 128 x 128).

    Returns:
        (C, H, W) float32.
    """
    import cv2  # startup: OpenCV takes ~0.3 s to import; only the raster / SDF paths use it

    config = RasterConfig() if config is None else config
    window = config.window
    C, H, W = config.shape
    out = np.zeros((C, H, W), np.float32)
    want = {name: i for i, name in enumerate(config.channels)}
    types = scene.polygon_types.astype(np.int64)
    polys = [scene.polygon(i) for i in range(scene.num_polygons)]
    lanes = [p for p, t in zip(polys, types) if t in PolygonType.LANES]

    def layer() -> np.ndarray:
        return np.zeros((H, W), np.uint8)

    if "drivable" in want or "drivable_sdf" in want:
        mask = drivable_mask([p for p, t in zip(polys, types) if t in PolygonType.DRIVABLE], window)
        if "drivable" in want:
            out[want["drivable"]] = mask
        if "drivable_sdf" in want:
            out[want["drivable_sdf"]] = signed_distance(mask, window.resolution_m, _CLIP_M, boundary_px=0.0)
    if "lanes" in want:
        img = layer()
        fill_polygons(img, lanes, window)
        out[want["lanes"]] = img
    if "lane_boundaries" in want:
        img = layer()
        _lines(img, lanes, window, closed=True)
        out[want["lane_boundaries"]] = img
    if "route" in want:
        route_ids = set(scene.route_lane_ids.tolist())
        img = layer()
        fill_polygons(
            img,
            [
                p
                for p, t, i in zip(polys, types, scene.polygon_ids.tolist())
                if t in PolygonType.LANES and i in route_ids
            ],
            window,
        )
        out[want["route"]] = img
    if "centerline" in want and len(scene.centerline) >= 2:
        img = layer()
        _lines(img, [scene.centerline[:, :2]], window, closed=False)
        out[want["centerline"]] = img
    object_channels = {"agents", "static_objects", "agent_vx", "agent_vy"} & want.keys()
    if object_channels and scene.num_agents:
        present = np.flatnonzero(scene.agent_valid[0])
        corners = box_corners_np(scene.agent_boxes[0, present])
        atypes = scene.agent_types[present].astype(np.int64)
        vel = scene.agent_velocity[present]
        moving, static = layer(), layer()
        for k in range(len(present)):
            pts = [_fixed(window, corners[k])]
            target = moving if atypes[k] in AgentType.AGENTS else static
            cv2.fillPoly(target, pts, 1, lineType=cv2.LINE_8, shift=_SHIFT)
            for name, comp in (("agent_vx", 0), ("agent_vy", 1)):
                if name in want:
                    cv2.fillPoly(out[want[name]], pts, float(vel[k, comp]), lineType=cv2.LINE_8, shift=_SHIFT)
        if "agents" in want:
            out[want["agents"]] = moving
        if "static_objects" in want:
            out[want["static_objects"]] = static
    if "ego" in want:
        ego = np.array([[PACIFICA.rear_axle_to_center, 0.0, 0.0, PACIFICA.length, PACIFICA.width]])
        img = layer()
        fill_polygons(img, [box_corners_np(ego)[0]], window)
        out[want["ego"]] = img
    return out
