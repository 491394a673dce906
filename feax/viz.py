"""BEV drawings of scenes and plans, and the evaluation plots, with OpenCV only (no matplotlib).

Images are ``(H, W, 3)`` uint8 arrays in **BGR** order (OpenCV's; :func:`save_png` writes them
as they are, :func:`to_rgb` converts for loggers). The BEV is drawn in the t0 rear-axle frame
with x (forward) pointing up and y (left) pointing left, so the picture reads like a driver's
view from above.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np
import torch

from feax.data.scene import Scene
from feax.geometry.boxes import box_corners, ego_footprint
from feax.geometry.curvature import A_LAT_MAX, KAPPA_GEO, curvature_profile
from feax.geometry.polygons import points_in_polygons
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
        def np_(t: torch.Tensor) -> np.ndarray:
            return t[index].detach().float().cpu().numpy() if t.is_floating_point() else t[index].detach().cpu().numpy()

        pmask = np_(batch.polygon_mask).astype(bool)
        nverts = np_(batch.polygon_num_vertices)
        rings = np_(batch.polygons).astype(np.float64)
        keep = np.flatnonzero(pmask)
        amask = np_(batch.agent_mask).astype(bool)
        cmask = np_(batch.centerline_mask).astype(bool)
        return cls(
            token=batch.tokens[index],
            polygons=[rings[i, : int(nverts[i])] for i in keep],
            polygon_types=np_(batch.polygon_types)[keep].astype(np.int64),
            polygon_on_route=np_(batch.polygon_on_route)[keep].astype(bool),
            centerline=np_(batch.centerline)[cmask].astype(np.float64),
            agent_boxes=np_(batch.agent_boxes)[:, amask].astype(np.float64),
            agent_valid=np_(batch.agent_valid)[:, amask].astype(bool),
            agent_types=np_(batch.agent_types)[amask].astype(np.int64),
            expert=np_(batch.expert_future).astype(np.float64),
            history=np_(batch.ego_history).astype(np.float64),
            speed=float(np.hypot(*np_(batch.ego_velocity)[:2])),
        )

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
        return self.corner_off_road.any(-1)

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
    corners = ego_footprint(plan_t)  # (H, 4, 2)
    rings = s.drivable_rings()
    H = plan_t.shape[0]
    if rings:
        V = max(len(r) for r in rings)
        padded = np.stack([np.concatenate([r, np.repeat(r[:1], V - len(r), 0)]) for r in rings])
        inside = points_in_polygons(corners.reshape(1, -1, 2), torch.as_tensor(padded)[None]).any(-1)
        off = (~inside).reshape(H, 4).numpy()
    else:
        off = np.ones((H, 4), bool)
    prof = curvature_profile(plan_t[None, :, :2].float())
    excess = (prof.kappa.abs() > prof.bound)[0].numpy()
    return PlanViolations(off, excess)


# --------------------------------------------------------------------------------------------
# BEV scene rendering
# --------------------------------------------------------------------------------------------
def _poly(img: np.ndarray, view: BEVView, xy: np.ndarray, colour, thickness: int = 1, closed: bool = False, aa: bool = True) -> None:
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


def _text(img: np.ndarray, text: str, org: tuple[int, int], colour=TEXT, scale: float = 0.42, thickness: int = 1) -> None:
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
        cv2.polylines(img, [view.to_int_pixels(np.concatenate([np.zeros((1, 2)), pl[:, :2]])).reshape(-1, 1, 2)], False, PLAN, 2, cv2.LINE_8)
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
        lines.append("  ".join(f"{k} {v:.3g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else f"{k} {v}" for k, v in info.items()))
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
    """Write a BGR image as PNG (creating the parent folder); raises OSError on failure."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(p), img):
        raise OSError(f"could not write image {p}")
    return p


# --------------------------------------------------------------------------------------------
# Plots (a small OpenCV axes helper)
# --------------------------------------------------------------------------------------------
PALETTE = ((200, 120, 40), (60, 160, 240), (80, 180, 80), (60, 60, 220), (180, 100, 180), (40, 190, 200), (140, 140, 140))


@dataclass
class _Axes:
    """Linear axes on a white canvas; data -> pixel mapping and the usual furniture."""

    width: int
    height: int
    xlim: tuple[float, float]
    ylim: tuple[float, float]
    margin: tuple[int, int, int, int] = (70, 20, 40, 55)  # left, right, top, bottom
    img: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.img = np.full((self.height, self.width, 3), 255, np.uint8)
        if self.xlim[1] <= self.xlim[0]:
            self.xlim = (self.xlim[0], self.xlim[0] + 1.0)
        if self.ylim[1] <= self.ylim[0]:
            self.ylim = (self.ylim[0], self.ylim[0] + 1.0)

    @property
    def box(self) -> tuple[int, int, int, int]:
        l, r, t, b = self.margin
        return l, t, self.width - r, self.height - b

    def px(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x0, y0, x1, y1 = self.box
        u = x0 + (np.asarray(x, np.float64) - self.xlim[0]) / (self.xlim[1] - self.xlim[0]) * (x1 - x0)
        v = y1 - (np.asarray(y, np.float64) - self.ylim[0]) / (self.ylim[1] - self.ylim[0]) * (y1 - y0)
        return np.stack([u, v], -1)

    def frame(self, title: str, xlabel: str, ylabel: str, xticks: Sequence[float] | None = None, yticks: Sequence[float] | None = None, xticklabels: Sequence[str] | None = None) -> None:
        x0, y0, x1, y1 = self.box
        xticks = _nice_ticks(*self.xlim) if xticks is None else xticks
        yticks = _nice_ticks(*self.ylim) if yticks is None else yticks
        for yt in yticks:
            v = int(round(self.px(self.xlim[0], yt)[1]))
            cv2.line(self.img, (x0, v), (x1, v), (230, 230, 230), 1)
            lab = _fmt(yt)
            (tw, _), _ = cv2.getTextSize(lab, _FONT, 0.4, 1)
            cv2.putText(self.img, lab, (x0 - 6 - tw, v + 4), _FONT, 0.4, (40, 40, 40), 1, cv2.LINE_AA)
        for i, xt in enumerate(xticks):
            u = int(round(self.px(xt, self.ylim[0])[0]))
            cv2.line(self.img, (u, y1), (u, y1 + 4), (40, 40, 40), 1)
            lab = xticklabels[i] if xticklabels is not None else _fmt(xt)
            (tw, _), _ = cv2.getTextSize(lab, _FONT, 0.4, 1)
            cv2.putText(self.img, lab, (u - tw // 2, y1 + 18), _FONT, 0.4, (40, 40, 40), 1, cv2.LINE_AA)
        cv2.rectangle(self.img, (x0, y0), (x1, y1), (40, 40, 40), 1)
        (tw, _), _ = cv2.getTextSize(title, _FONT, 0.5, 1)
        cv2.putText(self.img, title, ((x0 + x1 - tw) // 2, y0 - 14), _FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        (tw, _), _ = cv2.getTextSize(xlabel, _FONT, 0.45, 1)
        cv2.putText(self.img, xlabel, ((x0 + x1 - tw) // 2, self.height - 10), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        # vertical y label: draw on a strip and rotate
        (tw, th), _ = cv2.getTextSize(ylabel, _FONT, 0.45, 1)
        strip = np.full((th + 8, tw + 4, 3), 255, np.uint8)
        cv2.putText(strip, ylabel, (2, th + 2), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        strip = cv2.rotate(strip, cv2.ROTATE_90_COUNTERCLOCKWISE)
        sh, sw = strip.shape[:2]
        top = max(0, (y0 + y1 - sh) // 2)
        sh = min(sh, self.height - top)
        self.img[top : top + sh, 4 : 4 + sw] = strip[:sh]

    def legend(self, items: Sequence[tuple[str, tuple[int, int, int]]]) -> None:
        x0, y0, x1, _ = self.box
        widths = [cv2.getTextSize(n, _FONT, 0.4, 1)[0][0] for n, _ in items]
        left = x1 - 24 - max(widths, default=0) - 8
        for k, (name, colour) in enumerate(items):
            y = y0 + 14 + 16 * k
            cv2.rectangle(self.img, (left, y - 8), (left + 12, y + 2), colour, -1)
            cv2.putText(self.img, name, (left + 18, y + 1), _FONT, 0.4, (20, 20, 20), 1, cv2.LINE_AA)


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    span = hi - lo
    raw = span / max(1, n)
    mag = 10 ** math.floor(math.log10(raw)) if raw > 0 else 1.0
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=mag)
    start = math.ceil(lo / step) * step
    return [start + i * step for i in range(int(math.floor((hi - start) / step + 1e-9)) + 1)]


def _fmt(v: float) -> str:
    return f"{v:.0f}" if abs(v - round(v)) < 1e-9 and abs(v) >= 1 else f"{v:.3g}"


def plot_curvature_vs_speed(
    speed: np.ndarray,
    kappa: np.ndarray,
    *,
    kappa_geo: float = KAPPA_GEO,
    a_lat_max: float = A_LAT_MAX,
    title: str = "curvature vs speed (interior plan points)",
    size: tuple[int, int] = (420, 640),
    max_speed: float | None = None,
    max_kappa: float | None = None,
) -> np.ndarray:
    """Scatter of |kappa| against speed at the plans' points, with the adaptive bound.

    Points above the bound min(kappa_geo, a_lat_max / v^2) are red; the bound is the black
    curve. Points off the plotted range are clipped to its edge (default range: up to
    4 kappa_geo).

    Args:
        speed: (M,) per-point speeds, m/s (e.g. `CurvatureProfile.speed` of interior points).
        kappa: (M,) per-point curvatures, 1/m (signed or absolute).
        kappa_geo, a_lat_max: the bound's constants (1/m, m/s^2).
        size: (height, width) in pixels.
        max_speed, max_kappa: axis limits (default from the data).

    Returns:
        (H, W, 3) uint8 BGR image.
    """
    speed = np.asarray(speed, np.float64).ravel()
    kabs = np.abs(np.asarray(kappa, np.float64).ravel())
    if speed.shape != kabs.shape:
        raise ValueError(f"speed {speed.shape} and kappa {kabs.shape} differ in length")
    vmax = max_speed if max_speed is not None else max(5.0, float(np.percentile(speed, 99.5)) * 1.05 if speed.size else 5.0)
    # curvatures far above the geometric bound (collapsed or zig-zag plans) would squash the
    # plot: the default axis stops at 4 kappa_geo and such points sit on its top edge
    kmax = max_kappa if max_kappa is not None else min(4.0 * kappa_geo, max(2.0 * kappa_geo, float(np.percentile(kabs, 99.5)) * 1.05 if kabs.size else 0.0))
    ax = _Axes(size[1], size[0], (0.0, vmax), (0.0, kmax))
    ax.frame(title, "speed (m/s)", "|curvature| (1/m)")
    bound = np.minimum(kappa_geo, a_lat_max / (speed * speed + 1e-6))
    above = kabs > bound
    pts = ax.px(np.clip(speed, 0, vmax), np.clip(kabs, 0, kmax))
    for (u, v), bad in sorted(zip(pts.tolist(), above.tolist()), key=lambda t: t[1]):
        cv2.circle(ax.img, (int(round(u)), int(round(v))), 2, (40, 40, 220) if bad else (200, 140, 60), -1, cv2.LINE_AA)
    vs = np.linspace(0, vmax, 400)
    curve = ax.px(vs, np.minimum(np.minimum(kappa_geo, a_lat_max / (vs * vs + 1e-6)), kmax))
    cv2.polylines(ax.img, [np.round(curve).astype(np.int32).reshape(-1, 1, 2)], False, (0, 0, 0), 2, cv2.LINE_AA)
    n = int(above.sum())
    ax.legend([("within bound", (200, 140, 60)), (f"above bound ({n})", (40, 40, 220)), ("adaptive bound", (0, 0, 0))])
    return ax.img


def plot_grouped_bars(
    groups: Sequence[str],
    series: Mapping[str, Sequence[float]],
    *,
    title: str,
    ylabel: str,
    size: tuple[int, int] = (420, 640),
    ymax: float | None = None,
    value_format: str = "{:.3g}",
) -> np.ndarray:
    """Grouped bar chart: one group per label in `groups`, one bar per series (e.g. per run).

    Args:
        groups: G group labels along x.
        series: name -> G values (NaN draws no bar).
        size: (height, width) in pixels.
        ymax: y-axis top (default: 1.1 x the largest value).

    Returns:
        (H, W, 3) uint8 BGR image.
    """
    names = list(series)
    vals = np.array([[np.nan if v is None else float(v) for v in series[n]] for n in names], np.float64).reshape(len(names), -1)
    if vals.shape[1] != len(groups):
        raise ValueError(f"every series needs {len(groups)} values, got {vals.shape[1]}")
    finite = vals[np.isfinite(vals)]
    top = ymax if ymax is not None else (float(finite.max()) * 1.15 if finite.size and finite.max() > 0 else 1.0)
    ax = _Axes(size[1], size[0], (-0.5, len(groups) - 0.5), (0.0, top))
    ax.frame(title, "", ylabel, xticks=list(range(len(groups))), xticklabels=list(groups))
    width = 0.8 / max(1, len(names))
    for s, name in enumerate(names):
        colour = PALETTE[s % len(PALETTE)]
        for g in range(len(groups)):
            v = vals[s, g]
            if not np.isfinite(v):
                continue
            xc = g - 0.4 + width * (s + 0.5)
            (u0, v0), (u1, v1) = ax.px(np.array([xc - width / 2, xc + width / 2]), np.array([0.0, min(v, top)]))
            cv2.rectangle(ax.img, (int(round(u0)), int(round(v1))), (int(round(u1)) - 1, int(round(v0))), colour, -1)
            lab = value_format.format(v)
            (tw, _), _ = cv2.getTextSize(lab, _FONT, 0.33, 1)
            cv2.putText(ax.img, lab, (int(round((u0 + u1) / 2 - tw / 2)), int(round(v1)) - 3), _FONT, 0.33, (30, 30, 30), 1, cv2.LINE_AA)
    if len(names) > 1 or names and names[0]:
        ax.legend([(n, PALETTE[i % len(PALETTE)]) for i, n in enumerate(names)])
    return ax.img


def plot_subscores(runs: Mapping[str, Mapping[str, float]], keys: Sequence[str] = ("nc", "dac", "ttc", "comfort", "ep", "pdms")) -> np.ndarray:
    """PDMS subscore bars per run (values in [0, 1], drawn as percentages).

    Args:
        runs: run name -> {subscore key: mean in [0, 1]}.
        keys: subscores to draw, in order.
    """
    labels = {"nc": "NC", "dac": "DAC", "ddc": "DDC", "ttc": "TTC", "comfort": "C", "ep": "EP", "pdms": "PDMS"}
    series = {name: [100.0 * float(r.get(k, float("nan"))) for k in keys] for name, r in runs.items()}
    return plot_grouped_bars([labels.get(k, k) for k in keys], series, title="PDMS subscores", ylabel="score (%)", ymax=110.0, value_format="{:.1f}")


def plot_speed_buckets(runs: Mapping[str, Mapping[str, float]], title: str = "curvature violations by t0 speed") -> np.ndarray:
    """Violation counts per speed bucket, one bar per run.

    Args:
        runs: run name -> {bucket label (e.g. "0-2 m/s"): count}; buckets in the first run's order.
    """
    if not runs:
        raise ValueError("plot_speed_buckets: no runs")
    buckets = list(next(iter(runs.values())))
    series = {name: [float(r.get(b, float("nan"))) for b in buckets] for name, r in runs.items()}
    return plot_grouped_bars(buckets, series, title=title, ylabel="violations (scenes)", value_format="{:.0f}")
