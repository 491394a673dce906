"""The drivable SDF against analytic distances; bilinear sampling against a numpy reference."""

import math

import numpy as np
import pytest
import torch

from feax.data.raster import SDF_WINDOW, drivable_sdf, drivable_sdf_batch
from feax.data.scene import collate_scenes
from feax.geometry.sdf import RasterWindow, sample_grid, sample_grid_per_item, signed_distance
from feax.testing import straight_road_scene
from feax.types import PolygonType


def _with_polygons(scene, rings, types):
    scene.polygon_vertices = np.concatenate(rings).astype(np.float32)
    scene.polygon_offsets = np.cumsum([0] + [len(r) for r in rings]).astype(np.int64)
    scene.polygon_types = np.asarray(types, np.int8)
    scene.polygon_ids = np.arange(len(rings), dtype=np.int64) + 100
    scene.route_lane_ids = np.zeros(0, np.int64)
    return scene


def _rect_sdf(X, Y, cx, cy, heading, half_l, half_w):
    """Exact signed distance to an oriented rectangle, positive inside."""
    c, s = math.cos(heading), math.sin(heading)
    lx = c * (X - cx) + s * (Y - cy)
    ly = -s * (X - cx) + c * (Y - cy)
    qx, qy = np.abs(lx) - half_l, np.abs(ly) - half_w
    outside = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
    return -outside


def test_paper_window_shape():
    assert SDF_WINDOW.shape == (301, 451)
    sdf = drivable_sdf(straight_road_scene())
    assert sdf.shape == (301, 451) and sdf.dtype == np.float32


@pytest.mark.parametrize("lane_width", [3.5, 3.3, 4.1])
def test_straight_road_sdf_matches_the_analytic_distance_within_one_cell(lane_width):
    scene = straight_road_scene(lane_width=lane_width, num_lanes=2, x_min=-30.0, x_max=150.0)
    y0, y1 = -lane_width / 2, 1.5 * lane_width
    sdf = drivable_sdf(scene)
    xs, ys = SDF_WINDOW.cell_centres()
    # the road spans the whole window in x, so the distance is lateral only (window edge is no boundary)
    truth = np.minimum(ys - y0, y1 - ys)[:, None] * np.ones_like(xs)[None, :]
    truth = np.clip(truth, -50, 50)
    err = np.abs(sdf - truth)
    assert err.max() <= SDF_WINDOW.resolution_m + 1e-5
    assert abs(np.mean(sdf - truth)) < 0.05  # and unbiased
    assert (sdf.max() - (y1 - y0) / 2) <= SDF_WINDOW.resolution_m
    assert sdf.min() == pytest.approx(-(30 + y0), abs=SDF_WINDOW.resolution_m)  # at y = -30


@pytest.mark.parametrize("heading", [0.0, 0.3, 1.0, 2.2])
def test_rotated_rectangle_within_one_cell_near_the_boundary(heading):
    cx, cy, hl, hw = 30.0, 2.0, 12.0, 5.0
    c, s = math.cos(heading), math.sin(heading)
    ring = np.array(
        [[cx + c * a * hl - s * b * hw, cy + s * a * hl + c * b * hw] for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    )
    scene = _with_polygons(straight_road_scene(), [ring], [PolygonType.CARPARK_AREA])
    sdf = drivable_sdf(scene)
    xs, ys = SDF_WINDOW.cell_centres()
    X, Y = np.meshgrid(xs, ys)
    truth = _rect_sdf(X, Y, cx, cy, heading, hl, hw)
    near = np.abs(truth) < 8.0
    err = (sdf - truth)[near]
    # slanted edges are staircased by the fill: a little over one cell at worst, unbiased
    assert np.abs(err).max() <= SDF_WINDOW.resolution_m * 1.2
    assert np.sqrt(np.mean(err**2)) < 0.5 * SDF_WINDOW.resolution_m and abs(err.mean()) < 0.5 * SDF_WINDOW.resolution_m
    assert np.sign(sdf[np.abs(truth) > 0.3]).tolist() == np.sign(truth[np.abs(truth) > 0.3]).tolist()


def test_overlapping_drivable_polygons_form_a_union_and_lanes_are_ignored():
    a = np.array([[0, -5], [40, -5], [40, 5], [0, 5]], np.float64)
    b = a + [20, 3]
    lane = np.array([[50, 20], [70, 20], [70, 25], [50, 25]], np.float64)
    scene = _with_polygons(
        straight_road_scene(), [a, b, lane], [PolygonType.ROADBLOCK, PolygonType.INTERSECTION, PolygonType.LANE]
    )
    sdf = drivable_sdf(scene)

    def col(x):
        return int(round((x - SDF_WINDOW.x_min) / SDF_WINDOW.resolution_m))

    def row(y):
        return int(round((y - SDF_WINDOW.y_min) / SDF_WINDOW.resolution_m))

    # the overlap (x in [20, 40], y in [-2, 5]) is inside, not a hole
    assert sdf[row(1.5), col(30)] == pytest.approx(6.5, abs=0.2)  # 6.5 m to y = -5 (a) and y = 8 (b)
    assert sdf[row(22.5), col(60)] < 0  # lane polygons are not drivable


def test_no_drivable_area_reads_minus_clip():
    scene = _with_polygons(straight_road_scene(), [np.array([[0, 0], [5, 0], [5, 5]], np.float64)], [PolygonType.LANE])
    assert (drivable_sdf(scene) == -50).all()


def test_clip():
    scene = _with_polygons(
        straight_road_scene(), [np.array([[0, 20], [4, 20], [4, 24], [0, 24]], np.float64)], [PolygonType.ROADBLOCK]
    )
    sdf = drivable_sdf(scene, clip_m=20.0)
    assert sdf.min() == -20.0 and sdf.max() <= 2.0 + 0.2


def test_signed_distance_of_a_centre_mask():
    mask = np.zeros((1, 11), bool)
    mask[0, 3:8] = True  # centres 3..7 inside: with boundary_px 0.5 the region is [2.5, 7.5]
    sd = signed_distance(mask, resolution_m=1.0, boundary_px=0.5)
    np.testing.assert_allclose(sd[0], [-2.5, -1.5, -0.5, 0.5, 1.5, 2.5, 1.5, 0.5, -0.5, -1.5, -2.5])


def test_batch_builder_matches_per_scene_builder():
    scenes = [straight_road_scene("a", lane_width=3.5), straight_road_scene("b", lane_width=4.0, num_lanes=3)]
    batch = collate_scenes(scenes)
    out = drivable_sdf_batch(batch)
    assert out.shape == (2, 301, 451) and out.dtype == torch.float32
    for i, s in enumerate(scenes):
        np.testing.assert_array_equal(out[i].numpy(), drivable_sdf(s))


def test_window_validation():
    assert RasterWindow(0, 10, 0, 4, 0.5).shape == (9, 21)
    with pytest.raises(ValueError, match="x span"):
        RasterWindow(0, 10.1, 0, 4, 0.2)
    with pytest.raises(ValueError, match="y_max"):
        RasterWindow(0, 10, 4, 0, 0.2)
    with pytest.raises(ValueError, match="resolution_m"):
        RasterWindow(resolution_m=0.0)


# ------------------------------------------------------------------------------ sampling
def _bilinear_numpy(values, window, x, y, outside):
    fx, fy = (x - window.x_min) / window.resolution_m, (y - window.y_min) / window.resolution_m
    j0, i0 = int(np.floor(fx)), int(np.floor(fy))
    wx, wy = fx - j0, fy - i0
    H, W = values.shape

    def at(i, j):
        return values[i, j] if 0 <= i < H and 0 <= j < W else outside

    return (1 - wy) * ((1 - wx) * at(i0, j0) + wx * at(i0, j0 + 1)) + wy * (
        (1 - wx) * at(i0 + 1, j0) + wx * at(i0 + 1, j0 + 1)
    )


def test_sample_grid_matches_a_numpy_bilinear_reference():
    window = RasterWindow(-2.0, 3.0, -1.0, 1.5, 0.5)
    g = torch.Generator().manual_seed(0)
    values = torch.randn(2, *window.shape, generator=g)
    pts = torch.stack([torch.rand(2, 50, generator=g) * 7 - 3, torch.rand(2, 50, generator=g) * 4 - 2], -1)
    out = sample_grid(values, pts, window, outside_value=-10.0)
    ref = np.array(
        [[_bilinear_numpy(values[b].numpy(), window, *pts[b, m].tolist(), -10.0) for m in range(50)] for b in range(2)]
    )
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-5, atol=1e-5)
    far = sample_grid(values, torch.tensor([[[50.0, 0.0]], [[0.0, -40.0]]]), window)
    assert (far == -10.0).all()


def test_sample_grid_gradient_is_the_bilinear_slope():
    window = RasterWindow(0.0, 10.0, 0.0, 10.0, 1.0)
    xs, ys = window.cell_centres()
    plane = torch.tensor(2.0 * xs[None, :] - 3.0 * ys[:, None], dtype=torch.float32)[None]
    pts = torch.tensor([[[3.3, 4.6], [7.9, 1.2]]], requires_grad=True)
    val = sample_grid(plane, pts, window)
    np.testing.assert_allclose(val.detach().numpy(), [[2 * 3.3 - 3 * 4.6, 2 * 7.9 - 3 * 1.2]], rtol=1e-5)
    val.sum().backward()
    np.testing.assert_allclose(pts.grad.numpy(), [[[2.0, -3.0], [2.0, -3.0]]], rtol=1e-5)


def test_sample_grid_per_item_matches_item_by_item():
    window = RasterWindow(0.0, 4.0, 0.0, 4.0, 1.0)
    g = torch.Generator().manual_seed(1)
    values = torch.randn(3, *window.shape, generator=g)
    index = torch.tensor([2, 0, 2, 1, 0, 2])
    pts = (torch.rand(6, 7, 2, generator=g) * 5 - 0.5).requires_grad_(True)
    out = sample_grid_per_item(values, pts, index, window)
    ref = torch.stack([sample_grid(values[i : i + 1], pts[n : n + 1], window)[0] for n, i in enumerate(index.tolist())])
    torch.testing.assert_close(out, ref)
    out.sum().backward()
    assert torch.isfinite(pts.grad).all() and pts.grad.abs().sum() > 0
