"""BEV drawings of scenes and plans, with OpenCV only (no matplotlib).

Images are ``(H, W, 3)`` uint8 arrays in **BGR** order (OpenCV's; :func:`save_png` writes them
as they are, :func:`to_rgb` converts for loggers). The BEV is drawn in the t0 rear-axle frame
with x (forward) pointing up and y (left) pointing left, so the picture reads like a driver's
view from above.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np
import torch

from feax.data.batch import uncollate
from feax.data.scene import Scene
from feax.geometry.boxes import box_corners, ego_footprint
from feax.geometry.curvature import curvature_profile
from feax.io import atomic_open
from feax.metrics.functional import corners_inside
from feax.types import AgentType, PolygonType, SceneBatch

# --------------------------------------------------------------------------------------------
# Colours (BGR). The plan colours are exact so tests (and users) can find the plan's pixels.
# --------------------------------------------------------------------------------------------
BACKGROUND = (38, 38, 38)
DRIVABLE = (92, 92, 92)
CARPARK = (96, 84, 78)
INTERSECTION = (100, 100, 100)
LANE_EDGE = (140, 140, 140)
ROUTE_FILL = (120, 96, 70)
CENTERLINE = (150, 220, 240)  # pale yellow, dashed
EGO = (255, 255, 255)
EXPERT = (80, 200, 80)
PLAN = (255, 0, 255)  # magenta
PLAN_VIOLATION = (0, 0, 255)  # red: a footprint with a corner off the drivable area
CURVATURE_MARK = (0, 220, 255)  # yellow: a pose whose curvature exceeds the adaptive bound
UNGUIDED = (200, 140, 255)  # pink: the plan before guidance
X0_STEPS = ((230, 230, 120), (200, 200, 60), (170, 170, 0), (140, 140, 0), (110, 110, 0))  # teal, light to dark
AGENT_COLOURS = {
    AgentType.VEHICLE: (215, 120, 30),
    AgentType.PEDESTRIAN: (60, 120, 255),
    AgentType.BICYCLE: (40, 200, 220),
}
STATIC_COLOUR = (40, 140, 240)  # cones, barriers, signs, generic objects
TEXT = (235, 235, 235)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class BEVView:
    """The drawn window of the rear-axle frame and its scale.

    Args:
        x_range: (min, max) forward extent, metres (drawn bottom to top).
        y_range: (min, max) lateral extent, metres (y is left: drawn right to left).
        pixels_per_metre: scale.
    """

    x_range: tuple[float, float] = (-20.0, 80.0)
    y_range: tuple[float, float] = (-35.0, 35.0)
    pixels_per_metre: float = 6.0

    def __post_init__(self) -> None:
        if not (self.x_range[1] > self.x_range[0] and self.y_range[1] > self.y_range[0]):
            raise ValueError(f"BEVView: empty window x_range={self.x_range}, y_range={self.y_range}")
        if not self.pixels_per_metre > 0:
            raise ValueError(f"BEVView.pixels_per_metre must be positive, got {self.pixels_per_metre}")

    @property
    def size(self) -> tuple[int, int]:
        """(height, width) of the image in pixels."""
        h = int(round((self.x_range[1] - self.x_range[0]) * self.pixels_per_metre))
        w = int(round((self.y_range[1] - self.y_range[0]) * self.pixels_per_metre))
        return h, w

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) metres (x, y) -> (..., 2) float pixel coordinates (col, row)."""
        xy = np.asarray(xy, dtype=np.float64)
        col = (self.y_range[1] - xy[..., 1]) * self.pixels_per_metre
        row = (self.x_range[1] - xy[..., 0]) * self.pixels_per_metre
        return np.stack([col, row], -1)

    def to_int_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Like :meth:`to_pixels`, rounded to int32 (what cv2 draws)."""
        return np.round(self.to_pixels(xy)).astype(np.int32)


# --------------------------------------------------------------------------------------------
# Scene access: one numpy view over a Scene or one row of a SceneBatch
# --------------------------------------------------------------------------------------------
@dataclass
class SceneArrays:
    """The parts of one scene the drawings use, as numpy (metres, rear-axle frame).

    Attributes:
        token: scene id.
        polygons: list of (V_i, 2) rings; polygon_types, polygon_on_route: (P,) per ring.
        centerline: (L, 3); agent_boxes (51, N, 5); agent_valid (51, N); agent_types (N,).
        expert: (8, 3); history (4, 3); speed: t0 speed, m/s.
    """

    token: str
    polygons: list[np.ndarray]
    polygon_types: np.ndarray
    polygon_on_route: np.ndarray
    centerline: np.ndarray
    agent_boxes: np.ndarray
    agent_valid: np.ndarray
    agent_types: np.ndarray
    expert: np.ndarray
    history: np.ndarray
    speed: float

    @classmethod
    def from_scene(cls, scene: Scene) -> "SceneArrays":
        route = set(int(i) for i in scene.route_lane_ids.tolist())
        types = scene.polygon_types.astype(np.int64)
        on_route = np.array(
            [int(t) in PolygonType.LANES and int(i) in route for t, i in zip(types, scene.polygon_ids)], bool
        ).reshape(-1)
        return cls(
            token=scene.token,
            polygons=[np.asarray(p, np.float64) for p in scene.polygons()],
            polygon_types=types,
            polygon_on_route=on_route,
            centerline=np.asarray(scene.centerline, np.float64).reshape(-1, 3),
            agent_boxes=np.asarray(scene.agent_boxes, np.float64),
            agent_valid=np.asarray(scene.agent_valid, bool),
            agent_types=scene.agent_types.astype(np.int64),
            expert=np.asarray(scene.expert_future, np.float64),
            history=np.asarray(scene.ego_history, np.float64),
            speed=float(np.hypot(*scene.ego_velocity[:2])),
        )

    @classmethod
    def from_batch(cls, batch: SceneBatch, index: int) -> "SceneArrays":
        return cls.from_scene(uncollate(batch.select([index]))[0])

    @classmethod
    def of(cls, scene: "Scene | SceneBatch | SceneArrays", index: int = 0) -> "SceneArrays":
        if isinstance(scene, SceneArrays):
            return scene
        if isinstance(scene, Scene):
            return cls.from_scene(scene)
        if isinstance(scene, SceneBatch):
            if not 0 <= index < len(scene):
                raise IndexError(f"scene index {index} out of range for a batch of {len(scene)}")
            return cls.from_batch(scene, index)
        raise TypeError(f"cannot draw a {type(scene).__name__}: expected Scene, SceneBatch or SceneArrays")

    def drivable_rings(self) -> list[np.ndarray]:
        return [p for p, t in zip(self.polygons, self.polygon_types) if int(t) in PolygonType.DRIVABLE]


# --------------------------------------------------------------------------------------------
# Feasibility of one plan, for marking (exact polygon test and the shared curvature estimator)
# --------------------------------------------------------------------------------------------
@dataclass
class PlanViolations:
    """Which parts of a plan break feasibility (what the drawing marks).

    Attributes:
        corner_off_road: (H, 4) bool, footprint corner not strictly inside any drivable polygon.
        curvature_excess: (H,) bool, |kappa_i| above the adaptive bound at pose i.
    """

    corner_off_road: np.ndarray
    curvature_excess: np.ndarray

    @property
    def pose_off_road(self) -> np.ndarray:
        """(H,) bool: a footprint with at least one corner off the drivable area."""
        return self.corner_off_road.any(-1)  # type: ignore[return-value]  # numpy stubs: any(axis) may be a scalar

    @property
    def drivable(self) -> bool:
        return bool(self.corner_off_road.any())

    @property
    def curvature(self) -> bool:
        return bool(self.curvature_excess.any())


def plan_violations(scene: "Scene | SceneBatch | SceneArrays", plan: np.ndarray, index: int = 0) -> PlanViolations:
    """Drivable-area and curvature violations of a plan in one scene.

    Args:
        scene: the scene (a SceneBatch row `index`).
        plan: (H, 3) poses (x, y, heading), metres / radians, rear axle.

    Returns:
        PlanViolations with per-corner and per-pose flags.
    """
    s = SceneArrays.of(scene, index)
    plan_t = torch.as_tensor(np.asarray(plan, np.float64)[..., :3], dtype=torch.float64)
    rings = s.drivable_rings()
    H = plan_t.shape[0]
    if rings:
        V = max(len(r) for r in rings)
        padded = np.stack([np.concatenate([r, np.repeat(r[:1], V - len(r), 0)]) for r in rings])
        # the violation metric's corner test (feax.metrics.functional), on this scene's rings
        off = (~corners_inside(plan_t[None], torch.as_tensor(padded)[None])[0]).numpy()
    else:
        off = np.ones((H, 4), bool)
    prof = curvature_profile(plan_t[None, :, :2].float())
    excess = (prof.kappa.abs() > prof.bound)[0].numpy()
    return PlanViolations(off, excess)


# --------------------------------------------------------------------------------------------
# BEV scene rendering
# --------------------------------------------------------------------------------------------
def _poly(
    img: np.ndarray, view: BEVView, xy: np.ndarray, colour, thickness: int = 1, closed: bool = False, aa: bool = True
) -> None:
    if len(xy) < 2:
        return
    pts = view.to_int_pixels(xy[:, :2]).reshape(-1, 1, 2)
    cv2.polylines(img, [pts], closed, colour, thickness, cv2.LINE_AA if aa else cv2.LINE_8)


def _dashed(img: np.ndarray, view: BEVView, xy: np.ndarray, colour, dash_m: float = 2.0, thickness: int = 1) -> None:
    """A polyline drawn in dashes of `dash_m` metres (by arc length)."""
    if len(xy) < 2:
        return
    seg = np.diff(xy[:, :2], axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    total = s[-1]
    t = 0.0
    while t < total:
        grid = np.linspace(t, min(t + dash_m, total), 6)
        pts = np.stack([np.interp(grid, s, xy[:, 0]), np.interp(grid, s, xy[:, 1])], -1)
        _poly(img, view, pts, colour, thickness)
        t += 2 * dash_m


def _text(
    img: np.ndarray, text: str, org: tuple[int, int], colour=TEXT, scale: float = 0.42, thickness: int = 1
) -> None:
    # a dark, half-transparent box keeps text readable over any layer
    (tw, th), base = cv2.getTextSize(text, _FONT, scale, thickness)
    x, y = org
    x0, y0, x1, y1 = max(0, x - 2), max(0, y - th - 2), min(img.shape[1], x + tw + 2), min(img.shape[0], y + base)
    if x1 > x0 and y1 > y0:
        img[y0:y1, x0:x1] = (img[y0:y1, x0:x1] * 0.35).astype(np.uint8)
    cv2.putText(img, text, org, _FONT, scale, colour, thickness, cv2.LINE_AA)


def _draw_map(img: np.ndarray, view: BEVView, s: SceneArrays) -> None:
    fills = {PolygonType.ROADBLOCK: DRIVABLE, PolygonType.INTERSECTION: INTERSECTION, PolygonType.CARPARK_AREA: CARPARK}
    for ring, t in zip(s.polygons, s.polygon_types):
        if int(t) in fills:
            cv2.fillPoly(img, [view.to_int_pixels(ring).reshape(-1, 1, 2)], fills[int(t)], cv2.LINE_AA)
    route = [ring for ring, t, r in zip(s.polygons, s.polygon_types, s.polygon_on_route) if r]
    if route:
        overlay = img.copy()
        cv2.fillPoly(overlay, [view.to_int_pixels(r).reshape(-1, 1, 2) for r in route], ROUTE_FILL, cv2.LINE_AA)
        cv2.addWeighted(overlay, 0.45, img, 0.55, 0, dst=img)
    for ring, t in zip(s.polygons, s.polygon_types):
        if int(t) in PolygonType.LANES:
            _poly(img, view, ring, LANE_EDGE, 1, closed=True)
    _dashed(img, view, s.centerline, CENTERLINE, dash_m=1.5, thickness=1)


def _draw_agents(img: np.ndarray, view: BEVView, s: SceneArrays, future_steps: int) -> None:
    T = s.agent_boxes.shape[0]
    for n in range(s.agent_boxes.shape[1]):
        typ = int(s.agent_types[n])
        colour = AGENT_COLOURS.get(typ, STATIC_COLOUR)
        valid = s.agent_valid[: min(T, future_steps + 1), n]
        if not valid.any():
            continue
        traj = s.agent_boxes[: len(valid), n][valid]
        if typ in AgentType.AGENTS and len(traj) > 1:
            # fading future: the faint end is far in the future
            for k in range(len(traj) - 1):
                a = 1.0 - 0.7 * k / max(1, len(traj) - 1)
                c = tuple(int(ch * a + BACKGROUND[i] * (1 - a)) for i, ch in enumerate(colour))
                _poly(img, view, traj[k : k + 2, :2], c, 1)
        t0 = int(np.flatnonzero(valid)[0])
        box = s.agent_boxes[t0, n]
        corners = box_corners(torch.tensor(box[:2]), torch.tensor(box[2]), float(box[3]), float(box[4])).numpy()
        pts = view.to_int_pixels(corners).reshape(-1, 1, 2)
        cv2.fillPoly(img, [pts], colour, cv2.LINE_AA)
        # heading tick: front edge midpoint
        front = 0.5 * (corners[0] + corners[3])
        _poly(img, view, np.stack([box[:2], front]), (20, 20, 20), 1)


def _footprints(view: BEVView, poses: np.ndarray) -> np.ndarray:
    """(H, 4, 1, 2) int pixel corners of the ego footprint at each pose."""
    corners = ego_footprint(torch.as_tensor(np.asarray(poses, np.float64)[:, :3])).numpy()
    return view.to_int_pixels(corners).reshape(len(poses), 4, 1, 2)


def render_scene(
    scene: "Scene | SceneBatch | SceneArrays",
    plan: np.ndarray | torch.Tensor | None = None,
    *,
    index: int = 0,
    view: BEVView | None = None,
    plan_before_guidance: np.ndarray | torch.Tensor | None = None,
    x0_steps: Sequence[np.ndarray | torch.Tensor] | np.ndarray | torch.Tensor | None = None,
    show_expert: bool = True,
    mark_violations: bool = True,
    future_steps: int = 40,
    title: str | None = None,
    info: Mapping[str, float | str] | None = None,
    legend: bool = True,
) -> np.ndarray:
    """Draw one scene in BEV: map, route, agents and their futures, expert, plan, violations.

    Args:
        scene: a Scene, a SceneBatch (row `index`) or SceneArrays.
        plan: (8, 3) planned poses (x, y, heading), metres / radians, rear-axle frame. Drawn in
            magenta with the Pacifica footprint at every pose; footprints with a corner off the
            drivable area are red, poses above the adaptive curvature bound get a yellow ring.
        index: batch row when `scene` is a SceneBatch.
        view: window and scale (default :class:`BEVView`).
        plan_before_guidance: (8, 3) the plan before drivable-area guidance (dashed pink).
        x0_steps: (S, 8, 3) the sampler's x0 estimates per denoising step, drawn as faint
            polylines from blue (first step) to purple (last).
        show_expert: draw the expert future (green).
        mark_violations: compute and mark drivable / curvature violations of the plan.
        future_steps: agent future drawn, in 10 Hz steps (40 = 4 s).
        title: first line of the caption (default: the token).
        info: extra `key: value` pairs for the caption (e.g. PDMS, subscores).
        legend: draw the colour legend (bottom left).

    Returns:
        (H, W, 3) uint8 BGR image, H x W = `view.size`.
    """
    view = view or BEVView()
    s = SceneArrays.of(scene, index)
    img = np.empty(view.size + (3,), np.uint8)
    img[:] = BACKGROUND
    _draw_map(img, view, s)
    _draw_agents(img, view, s, future_steps)

    def as_np(a) -> np.ndarray:
        return a.detach().float().cpu().numpy() if isinstance(a, torch.Tensor) else np.asarray(a, np.float64)

    if x0_steps is not None:
        steps = as_np(x0_steps) if not isinstance(x0_steps, (list, tuple)) else np.stack([as_np(x) for x in x0_steps])
        steps = steps.reshape(-1, steps.shape[-2], steps.shape[-1])
        for k, xs in enumerate(steps):
            colour = X0_STEPS[min(k, len(X0_STEPS) - 1)]
            _poly(img, view, np.concatenate([np.zeros((1, 2)), xs[:, :2]]), colour, 1)
            for p in view.to_int_pixels(xs[:, :2]):
                cv2.circle(img, tuple(int(v) for v in p), 2, colour, -1, cv2.LINE_AA)
    # ego history and t0 footprint
    for p in view.to_int_pixels(s.history[:-1, :2]):
        cv2.circle(img, tuple(int(v) for v in p), 2, EGO, -1, cv2.LINE_AA)
    cv2.polylines(img, list(_footprints(view, np.zeros((1, 3)))), True, EGO, 2, cv2.LINE_AA)
    if show_expert:
        xy = np.concatenate([np.zeros((1, 2)), s.expert[:, :2]])
        _poly(img, view, xy, EXPERT, 2)
        for p in view.to_int_pixels(s.expert[:, :2]):
            cv2.circle(img, tuple(int(v) for v in p), 3, EXPERT, -1, cv2.LINE_AA)
    if plan_before_guidance is not None:
        pb = as_np(plan_before_guidance).reshape(-1, 3)
        _dashed(img, view, np.concatenate([np.zeros((1, 3)), pb]), UNGUIDED, dash_m=1.0, thickness=2)
        cv2.polylines(img, list(_footprints(view, pb)), True, UNGUIDED, 1, cv2.LINE_AA)
    flags: list[str] = []
    if plan is not None:
        pl = as_np(plan).reshape(-1, 3)
        viol = plan_violations(s, pl) if mark_violations else None
        feet = _footprints(view, pl)
        for h in range(len(pl)):
            bad = viol is not None and bool(viol.pose_off_road[h])
            # exact colours without anti-aliasing: the plan's pixels are findable
            cv2.polylines(img, [feet[h]], True, PLAN_VIOLATION if bad else PLAN, 2 if bad else 1, cv2.LINE_8)
        cv2.polylines(
            img,
            [view.to_int_pixels(np.concatenate([np.zeros((1, 2)), pl[:, :2]])).reshape(-1, 1, 2)],
            False,
            PLAN,
            2,
            cv2.LINE_8,
        )
        for h, p in enumerate(view.to_int_pixels(pl[:, :2])):
            cv2.circle(img, tuple(int(v) for v in p), 3, PLAN, -1, cv2.LINE_8)
            if viol is not None and viol.curvature_excess[h]:
                cv2.circle(img, tuple(int(v) for v in p), 7, CURVATURE_MARK, 2, cv2.LINE_AA)
        if viol is not None:
            flags += ["OFF-ROAD"] if viol.drivable else []
            flags += ["CURVATURE"] if viol.curvature else []
    # caption
    lines = [title or s.token, f"v0 {s.speed:.1f} m/s"]
    if info:
        lines.append(
            "  ".join(
                f"{k} {v:.3g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else f"{k} {v}"
                for k, v in info.items()
            )
        )
    for i, line in enumerate(lines):
        _text(img, line, (6, 16 + 16 * i))
    if flags:
        _text(img, " ".join(flags), (6, 16 + 16 * len(lines)), PLAN_VIOLATION)
    if legend:
        _legend(img, plan is not None, show_expert, plan_before_guidance is not None, x0_steps is not None)
    return img


def _legend(img: np.ndarray, plan: bool, expert: bool, unguided: bool, steps: bool) -> None:
    items = [("ego t0", EGO)]
    items += [("expert", EXPERT)] if expert else []
    items += [("plan", PLAN), ("off-road", PLAN_VIOLATION), ("curv > bound", CURVATURE_MARK)] if plan else []
    items += [("before guidance", UNGUIDED)] if unguided else []
    items += [("x0 per step", X0_STEPS[0])] if steps else []
    h, w = img.shape[:2]
    y = h - 8 - 15 * (len(items) - 1)
    for name, colour in items:
        cv2.rectangle(img, (6, y - 8), (18, y + 2), colour, -1)
        _text(img, name, (24, y + 1), scale=0.38)
        y += 15


def tile(images: Sequence[np.ndarray], columns: int = 4, pad: int = 4) -> np.ndarray:
    """Lay equally sized images out on a grid (rows filled left to right)."""
    if not images:
        raise ValueError("tile: no images")
    h, w = images[0].shape[:2]
    if any(im.shape[:2] != (h, w) for im in images):
        raise ValueError("tile: images differ in size")
    cols = min(columns, len(images))
    rows = math.ceil(len(images) / cols)
    out = np.zeros((rows * h + (rows - 1) * pad, cols * w + (cols - 1) * pad, 3), np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, cols)
        out[r * (h + pad) : r * (h + pad) + h, c * (w + pad) : c * (w + pad) + w] = im
    return out


def to_rgb(img: np.ndarray) -> np.ndarray:
    """BGR -> RGB (for loggers such as TensorBoard / wandb)."""
    return np.ascontiguousarray(img[..., ::-1])


def save_png(path: str | os.PathLike, img: np.ndarray) -> Path:
    """Write a BGR image as PNG atomically (creating the parent folder); raises OSError on failure.

    An interrupted write leaves the previous picture (or none), never a truncated one.
    """
    p = Path(path)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"could not encode image {p} (shape {getattr(img, 'shape', None)})")
    with atomic_open(p, "wb") as fh:
        fh.write(buf.tobytes())
    return p
