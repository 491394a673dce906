"""Raster windows, polygon masks and signed distance fields, and differentiable bilinear grid sampling.

The drivable-area SDF of FeaXDrive section 4.3 (`shared/specs/feaxdrive.md` section 5) is
built here from map polygons (`drivable_sdf_batch`: OpenCV fillPoly + distanceTransform, the
paper's window `SDF_WINDOW`); the guidance samples it with :func:`sample_grid_per_item`.

Grid convention (every raster in feax): a window holds cell *centres* on an inclusive grid,
x_min, x_min + r, ..., x_max along columns and y_min, ..., y_max along rows, so an array has
shape (rows, cols) = (H, W) with row i at y = y_min + i r (rows grow to the ego's left) and
column j at x = x_min + j r (columns grow forward). The paper window [-10, 80] x [-30, 30] at
0.2 m is (301, 451).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from feax.types import PolygonType, SceneBatch

_SHIFT = 8  # fixed-point bits for cv2 drawing: vertices keep 1/256-cell precision
_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)


@dataclass
class RasterWindow:
    """A rectangular window in the t0 rear-axle frame, sampled at cell centres.

    Args:
        x_min, x_max: forward extent of the first / last column centre, metres.
        y_min, y_max: lateral extent of the first / last row centre, metres (y is left).
        resolution_m: cell size, metres; the spans must be whole multiples of it.
    """

    x_min: float = -10.0
    x_max: float = 80.0
    y_min: float = -30.0
    y_max: float = 30.0
    resolution_m: float = 0.2

    def __post_init__(self) -> None:
        if not self.resolution_m > 0:
            raise ValueError(f"RasterWindow.resolution_m must be positive, got {self.resolution_m}")
        for lo, hi, name in ((self.x_min, self.x_max, "x"), (self.y_min, self.y_max, "y")):
            if not hi > lo:
                raise ValueError(f"RasterWindow: {name}_max ({hi}) must exceed {name}_min ({lo})")
            cells = (hi - lo) / self.resolution_m
            if abs(cells - round(cells)) > 1e-6 * max(1.0, cells):
                raise ValueError(
                    f"RasterWindow: the {name} span {hi - lo} m is not a whole number of {self.resolution_m} m cells"
                )

    @property
    def width(self) -> int:
        """Number of columns (along x)."""
        return int(round((self.x_max - self.x_min) / self.resolution_m)) + 1

    @property
    def height(self) -> int:
        """Number of rows (along y)."""
        return int(round((self.y_max - self.y_min) / self.resolution_m)) + 1

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) = (rows, cols)."""
        return self.height, self.width

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) metres -> (..., 2) continuous (col, row) pixel coordinates (cell centres are integers)."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack(
            [(xy[..., 0] - self.x_min) / self.resolution_m, (xy[..., 1] - self.y_min) / self.resolution_m], -1
        )

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(W,) x and (H,) y coordinates of the column / row centres, metres."""
        xs = self.x_min + self.resolution_m * np.arange(self.width)
        ys = self.y_min + self.resolution_m * np.arange(self.height)
        return xs, ys


def signed_distance(
    mask: np.ndarray, resolution_m: float, clip_m: float = 50.0, boundary_px: float = 0.5
) -> np.ndarray:
    """Signed distance to the boundary of a binary region, positive inside (OpenCV).

    One exact Euclidean distance transform (cv2.DIST_MASK_PRECISE) to the region's boundary
    cells (inside cells with an outside 4-neighbour); the boundary itself is placed
    `boundary_px` cells outward from those centres: SDF = (u + boundary_px) r inside and
    (boundary_px - u) r outside, u the distance in cells. 0.5 suits a mask of "centre inside
    the region"; 0.0 suits a mask that also marks cells up to half a cell outside the region,
    as `cv2.fillPoly` does. The window border is not a boundary.

    Args:
        mask: (H, W) bool or {0, 1}: True inside the region.
        resolution_m: cell size, metres.
        clip_m: result clipped to [-clip_m, clip_m].
        boundary_px: where the boundary lies beyond the outermost inside centres, in cells.

    Returns:
        (H, W) float32 signed distance, metres.
    """
    import cv2  # startup: OpenCV takes ~0.3 s to import; only the raster / SDF paths use it

    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"signed_distance expects a 2-D mask, got shape {mask.shape}")
    inside = (mask != 0).astype(np.uint8)
    if not inside.any():
        return np.full(inside.shape, -clip_m, np.float32)
    # erosion's default border is "inside", so the window edge makes no boundary cells
    interior = cv2.erode(inside, _CROSS)
    not_boundary = (1 - (inside - interior)).astype(np.uint8)  # 0 on boundary cells
    if not_boundary.all():
        return np.full(inside.shape, clip_m, np.float32)
    u = cv2.distanceTransform(not_boundary, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)  # cells to the nearest boundary centre
    sign = inside.astype(np.float32) * 2.0 - 1.0
    sdf = cv2.multiply(u + np.float32(boundary_px) * sign, sign) if boundary_px else cv2.multiply(u, sign)
    sdf *= np.float32(resolution_m)
    return np.clip(sdf, -clip_m, clip_m, out=sdf)


def sample_grid(values: Tensor, points: Tensor, window: RasterWindow, outside_value: float = -10.0) -> Tensor:
    """Differentiable bilinear lookup of per-scene rasters at continuous points (`grid_sample`).

    Points beyond the window blend, over one cell, to `outside_value` (FeaXDrive reads -10 m
    outside the SDF window); the gradient with respect to `points` is the bilinear one.

    Args:
        values: (B, H, W) rasters on `window`'s grid.
        points: (B, M, 2) query points (x, y), metres.
        window: the rasters' window.
        outside_value: value read outside the window.

    Returns:
        (B, M) sampled values, in the dtype of `values` promoted to fp32.
    """
    if values.ndim != 3 or points.ndim != 3 or points.shape[0] != values.shape[0] or points.shape[-1] != 2:
        raise ValueError(
            f"sample_grid expects values (B, H, W) and points (B, M, 2), got {tuple(values.shape)} and {tuple(points.shape)}"
        )
    if tuple(values.shape[-2:]) != window.shape:
        raise ValueError(f"raster shape {tuple(values.shape[-2:])} does not match the window's {window.shape}")
    with torch.autocast(device_type=points.device.type, enabled=False):
        v = values if values.dtype == torch.float32 else values.float()
        p = points.float()
        # align_corners=True: -1 / +1 are the first / last cell centres, as in RasterWindow
        u = 2.0 * (p[..., 0] - window.x_min) / (window.x_max - window.x_min) - 1.0
        w = 2.0 * (p[..., 1] - window.y_min) / (window.y_max - window.y_min) - 1.0
        grid = torch.stack([u, w], -1).unsqueeze(2)  # (B, M, 1, 2)
        inner = F.grid_sample(v.unsqueeze(1), grid, mode="bilinear", padding_mode="zeros", align_corners=True)[
            :, 0, :, 0
        ]
        # the bilinear weight that fell on real cells (zero padding dropped the rest), so that
        # beyond the window the value blends to outside_value without shifting the whole raster
        fx = (p[..., 0] - window.x_min) / window.resolution_m
        fy = (p[..., 1] - window.y_min) / window.resolution_m
        wx = torch.clamp(torch.minimum(fx + 1.0, window.width - fx), 0.0, 1.0)
        wy = torch.clamp(torch.minimum(fy + 1.0, window.height - fy), 0.0, 1.0)
        return inner + outside_value * (1.0 - wx * wy)


def window_contains(points: Tensor, window: RasterWindow) -> Tensor:
    """(..., 2) points -> (...) bool, inside the window's span of cell centres."""
    x, y = points[..., 0], points[..., 1]
    return (x >= window.x_min) & (x <= window.x_max) & (y >= window.y_min) & (y <= window.y_max)


def sample_grid_per_item(
    values: Tensor, points: Tensor, index: Tensor, window: RasterWindow, outside_value: float = -10.0
) -> Tensor:
    """Bilinear lookup where item i reads raster `index[i]` (e.g. the G samples of a scene):
    I items of M points each.

    Points are grouped by raster (no copy of the rasters per item), so memory stays
    O(B H W + I M) however many items share a raster.

    Args:
        values: (B, Hr, Wr) rasters on `window`'s grid.
        points: (I, M, 2) query points, metres.
        index: (I,) int64 raster of each item, in [0, B).
        window: the rasters' window.
        outside_value: value read outside the window.

    Returns:
        (I, M) sampled values, differentiable with respect to `points`.
    """
    B, n_items, M = values.shape[0], points.shape[0], points.shape[1]
    index = index.to(device=points.device, dtype=torch.long)
    if index.shape != (n_items,):
        raise ValueError(f"index must have shape ({n_items},), got {tuple(index.shape)}")
    if n_items == B and torch.equal(index, torch.arange(B, device=index.device)):
        return sample_grid(values, points, window, outside_value)
    order = torch.argsort(index, stable=True)
    sorted_idx = index[order]
    counts = torch.bincount(index, minlength=B)
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.arange(n_items, device=index.device) - starts[sorted_idx]
    G = int(counts.max())
    padded = points.new_zeros(B, G, M, 2).index_put((sorted_idx, rank), points[order])
    sampled = sample_grid(values, padded.view(B, G * M, 2), window, outside_value).view(B, G, M)
    out = sampled[sorted_idx, rank]  # (n_items, M) in sorted order
    return out[torch.argsort(order)]


# the paper's SDF window: 451 columns (x) x 301 rows (y)
SDF_WINDOW = RasterWindow(x_min=-10.0, x_max=80.0, y_min=-30.0, y_max=30.0, resolution_m=0.2)


# --------------------------------------------------------------------------------------------
# polygon masks (cv2 on uint8 / float32 images, fixed-point vertices)
# --------------------------------------------------------------------------------------------
def _fixed(window: RasterWindow, xy: np.ndarray) -> np.ndarray:
    px = window.to_pixels(xy)
    # keep far-away vertices inside int32 fixed point; cv2 clips the drawing to the image
    lim = float(1 << (30 - _SHIFT))
    return np.round(np.clip(px, -lim, lim) * (1 << _SHIFT)).astype(np.int32)


def fill_polygons(image: np.ndarray, polygons: Sequence[np.ndarray], window: RasterWindow, value: float = 1.0) -> None:
    import cv2  # startup: OpenCV takes ~0.3 s to import; only the raster / SDF paths use it

    # one call per polygon: a multi-contour fillPoly uses the even-odd rule and would cut
    # holes where polygons overlap (adjacent roadblocks, intersections)
    for poly in polygons:
        if len(poly) >= 3:
            cv2.fillPoly(image, [_fixed(window, poly)], value, lineType=cv2.LINE_8, shift=_SHIFT)


def drivable_mask(polygons: Sequence[np.ndarray], window: RasterWindow = SDF_WINDOW) -> np.ndarray:
    """(H, W) uint8 mask of the union of polygons (cv2.fillPoly: cells within half a cell count).

    Args:
        polygons: rings (V_i, 2) in metres.
        window: raster window.
    """
    mask = np.zeros(window.shape, np.uint8)
    fill_polygons(mask, polygons, window, 1)
    return mask


def polygons_sdf(polygons: Sequence[np.ndarray], window: RasterWindow, clip_m: float = 50.0) -> np.ndarray:
    """(H, W) float32 signed distance to the boundary of the union of `polygons` (rings (V_i, 2),
    metres), positive inside, clipped to [-clip_m, clip_m]."""
    # fillPoly marks cells up to half a cell outside the polygon, so the boundary sits at the
    # outermost marked centres (boundary_px = 0): unbiased, within one cell of the truth
    return signed_distance(drivable_mask(polygons, window), window.resolution_m, clip_m, boundary_px=0.0)


def drivable_sdf_batch(
    batch: SceneBatch, window: RasterWindow | None = None, clip_m: float = 50.0, workers: int | None = None
) -> Tensor:
    """The drivable SDF of every scene of a batch (built on the CPU with OpenCV).

    Args:
        batch: B scenes (uses polygons, polygon_num_vertices, polygon_types).
        window: raster window (default: the paper's).
        clip_m: clip to [-clip_m, clip_m].
        workers: threads building scenes in parallel (OpenCV releases the GIL); default
            min(B, cpu count, 8), 1 builds in the calling thread.

    Returns:
        (B, H, W) float32 on `batch.device`.
    """
    window = SDF_WINDOW if window is None else window
    polys = batch.polygons.detach().cpu().numpy()
    counts = batch.polygon_num_vertices.cpu().numpy()
    types = batch.polygon_types.cpu().numpy()
    drivable = np.isin(types, PolygonType.DRIVABLE) & batch.polygon_mask.cpu().numpy()
    out = np.empty((len(batch), *window.shape), np.float32)

    def build(b: int) -> None:
        rings = [polys[b, p, : counts[b, p]] for p in np.flatnonzero(drivable[b])]
        out[b] = polygons_sdf(rings, window, clip_m)

    n = min(len(batch), os.cpu_count() or 1, 8) if workers is None else max(1, int(workers))
    if n > 1 and len(batch) > 1:
        with ThreadPoolExecutor(n) as pool:
            list(pool.map(build, range(len(batch))))
    else:
        for b in range(len(batch)):
            build(b)
    return torch.from_numpy(out).to(batch.device)
