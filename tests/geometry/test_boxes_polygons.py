"""Box overlap, segment-box, strict point-in-polygon and polyline projection against shapely."""

import math

import numpy as np
import pytest
import torch

shapely = pytest.importorskip("shapely")
from shapely.geometry import LineString, Point, Polygon  # noqa: E402

from feax.geometry.boxes import box_corners, boxes_overlap, segment_box_intersects  # noqa: E402
from feax.geometry.polygons import points_in_polygons, points_in_polygons_dense, points_in_polygons_sparse  # noqa: E402
from feax.geometry.polyline import project_to_polyline  # noqa: E402


def _random_boxes(rng, n):
    c = rng.uniform(-3.5, 3.5, (n, 2))
    h = rng.uniform(-math.pi, math.pi, n)
    l = rng.uniform(0.5, 6, n)
    w = rng.uniform(0.5, 3, n)
    return c, h, l, w


def test_boxes_overlap_matches_shapely():
    rng = np.random.default_rng(0)
    n = 600
    ca, ha, la, wa = _random_boxes(rng, n)
    cb, hb, lb, wb = _random_boxes(rng, n)
    t = lambda a: torch.from_numpy(np.asarray(a, np.float64))  # noqa: E731
    got = boxes_overlap(t(ca), t(ha), t(la) / 2, t(wa) / 2, t(cb), t(hb), t(lb) / 2, t(wb) / 2).numpy()
    pa = box_corners(t(ca), t(ha), t(la), t(wa)).numpy()
    pb = box_corners(t(cb), t(hb), t(lb), t(wb)).numpy()
    want = np.array([Polygon(a).intersects(Polygon(b)) for a, b in zip(pa, pb)])
    assert 0.2 < want.mean() < 0.8
    assert (got == want).all()


def test_touching_boxes_overlap_closed_semantics():
    z = torch.zeros(())
    c1 = torch.tensor([0.0, 0.0], dtype=torch.float64)
    c2 = torch.tensor([2.0, 0.0], dtype=torch.float64)  # edges touch at x = 1
    assert bool(boxes_overlap(c1, z, 1.0, 1.0, c2, z, 1.0, 1.0))
    assert not bool(boxes_overlap(c1, z, 1.0, 1.0, c2 + torch.tensor([1e-9, 0.0], dtype=torch.float64), z, 1.0, 1.0))


def test_segment_box_matches_shapely():
    rng = np.random.default_rng(1)
    n = 600
    c, h, l, w = _random_boxes(rng, n)
    p = rng.uniform(-4, 4, (n, 2))
    q = p + rng.uniform(-4, 4, (n, 2))
    t = lambda a: torch.from_numpy(np.asarray(a, np.float64))  # noqa: E731
    got = segment_box_intersects(t(p), t(q), t(c), t(h), t(l) / 2, t(w) / 2).numpy()
    corners = box_corners(t(c), t(h), t(l), t(w)).numpy()
    want = np.array([LineString([a, b]).intersects(Polygon(k)) for a, b, k in zip(p, q, corners)])
    assert 0.1 < want.mean() < 0.9
    assert (got == want).all()


def _star(rng, k, r0, r1, centre):
    ang = np.sort(rng.uniform(0, 2 * math.pi, k))
    r = rng.uniform(r0, r1, k)
    return np.stack([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang)], -1)


def test_point_in_polygon_strict_matches_shapely_and_dense():
    rng = np.random.default_rng(2)
    rings = [_star(rng, int(rng.integers(3, 40)), 1, 6, rng.uniform(-4, 4, 2)) for _ in range(9)]
    rings.append(np.array([[0, 0], [4, 0], [4, 3], [0, 3]], float))  # axis-aligned, for boundary points
    V = max(len(r) for r in rings)
    polys = np.zeros((1, len(rings), V, 2))
    for i, r in enumerate(rings):
        polys[0, i, : len(r)] = r
        polys[0, i, len(r) :] = r[0]
    pts = rng.uniform(-10, 10, (1, 3000, 2))
    boundary = np.array([[0, 0], [2, 0], [4, 1.5], [4, 3], [1, 3], [0, 2], [2, 1.5]], float)  # last one inside
    pts = np.concatenate([pts, boundary[None]], 1)
    mask = torch.ones(1, len(rings), dtype=torch.bool)
    P = torch.from_numpy(polys)
    Q = torch.from_numpy(pts)
    sparse = points_in_polygons_sparse(Q, P, mask, chunk=4).numpy()[0]
    dense = points_in_polygons_dense(Q, P, mask).numpy()[0]
    dispatched = points_in_polygons(Q, P, mask).numpy()[0]
    want = np.array([[Polygon(r).contains(Point(p)) for r in rings] for p in pts[0]])
    assert want.any() and (sparse == want).all() and (dense == want).all() and (dispatched == want).all()
    assert not sparse[-7:-1, -1].any() and sparse[-1, -1]


def test_point_in_polygon_masks_padding_polygons():
    ring = torch.tensor([[[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]] * 2], dtype=torch.float64)
    pts = torch.tensor([[[1.0, 1.0]]], dtype=torch.float64)
    out = points_in_polygons_sparse(pts, ring, torch.tensor([[True, False]]))
    assert out.tolist() == [[[True, False]]]


def test_project_to_polyline_matches_shapely():
    rng = np.random.default_rng(4)
    line = np.cumsum(rng.normal(0, 1, (30, 2)), 0)
    padded = np.concatenate([line, np.repeat(line[-1:], 5, 0)])
    mask = np.arange(35) < 30
    pts = rng.uniform(line.min(0) - 3, line.max(0) + 3, (200, 2))
    got = project_to_polyline(
        torch.from_numpy(pts[None]), torch.from_numpy(padded[None]), torch.from_numpy(mask[None])
    ).arc_length.numpy()[0]
    ls = LineString(line)
    want = np.array([ls.project(Point(p)) for p in pts])
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_polygon_index_with_vertex_counts_and_region_matches_shapely():
    from feax.geometry.polygons import PolygonIndex

    rng = np.random.default_rng(5)
    B, P = 3, 7
    rings = [[_star(rng, int(rng.integers(3, 30)), 1, 5, rng.uniform(-6, 6, 2)) for _ in range(P)] for _ in range(B)]
    V = max(len(r) for rs in rings for r in rs)
    polys = np.zeros((B, P, V, 2))
    nv = np.zeros((B, P), np.int64)
    for b in range(B):
        for i, r in enumerate(rings[b]):
            polys[b, i, : len(r)] = r
            polys[b, i, len(r) :] = r[0]
            nv[b, i] = len(r)
    nv[1, 3] = 0  # a padding polygon
    pts = rng.uniform(-4, 4, (B, 500, 2))
    t = torch.from_numpy
    idx = PolygonIndex(t(polys), t(nv), region=(t(pts.min(1)), t(pts.max(1))))
    res, cols = idx.contains(t(pts))
    dense = np.zeros((B, 500, P), bool)
    for b in range(B):
        for j, c in enumerate(cols[b].tolist()):
            if c >= 0:
                dense[b, :, c] |= res[b, :, j].numpy()
    want = np.array(
        [
            [[nv[b, i] > 0 and Polygon(rings[b][i]).contains(Point(p)) for i in range(P)] for p in pts[b]]
            for b in range(B)
        ]
    )
    assert want.sum() > 100 and (dense == want).all()


def test_convex_fast_path_matches_shapely():
    from shapely.geometry import MultiPoint

    from feax.geometry.polygons import PolygonIndex

    rng = np.random.default_rng(6)
    rings = []
    for i in range(12):
        hull = np.asarray(MultiPoint(rng.uniform(-5, 5, (int(rng.integers(3, 12)), 2))).convex_hull.exterior.coords)[
            :-1
        ]
        if i % 2:
            hull = hull[::-1]  # clockwise
        if i % 3 == 0:
            hull = np.insert(hull, 1, hull[1], axis=0)  # a repeated vertex (zero-length edge)
        rings.append(hull)
    rings.append(np.array([[0, 0], [4, 0], [4, 3], [0, 3]], float))
    V = max(len(r) for r in rings)
    polys = np.zeros((1, len(rings), V, 2))
    nv = np.zeros((1, len(rings)), np.int64)
    for i, r in enumerate(rings):
        polys[0, i, : len(r)] = r
        polys[0, i, len(r) :] = r[0]
        nv[0, i] = len(r)
    pts = np.concatenate([rng.uniform(-6, 6, (1, 2000, 2)), np.array([[[0, 0], [2, 0], [4, 1.5], [2, 1.5]]])], 1)
    idx = PolygonIndex(torch.from_numpy(polys), torch.from_numpy(nv))
    assert bool(idx.convex.all())
    res, cols = idx.contains(torch.from_numpy(pts))
    got = np.zeros((pts.shape[1], len(rings)), bool)
    for j, c in enumerate(cols[0].tolist()):
        if c >= 0:
            got[:, c] = res[0, :, j].numpy()
    want = np.array([[Polygon(r).contains(Point(p)) for r in rings] for p in pts[0]])
    assert want.sum() > 200 and (got == want).all()
    assert got[-4:, -1].tolist() == [False, False, False, True]  # boundary points are outside
