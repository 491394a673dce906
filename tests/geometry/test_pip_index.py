"""The cell grid of `PolygonIndex` decides point-in-polygon exactly as the crossing-number test.

Every answer with the grid must equal the answer without it and the dense reference
(`points_in_polygons_dense`), including points exactly on edges, on vertices, on cell borders
and on the grid's own lines, for random simple (also non-convex) rings.
"""

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from feax.geometry.polygons import PolygonIndex, points_in_polygons_dense


def _pad(rings: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    V = max(len(r) for r in rings)
    out = np.zeros((1, len(rings), V, 2))
    for i, r in enumerate(rings):
        out[0, i, : len(r)] = r
        out[0, i, len(r) :] = r[0]  # padding repeats the first vertex (zero-length edges)
    return torch.from_numpy(out), torch.tensor([[len(r) for r in rings]])


def _query_points(rng: np.random.Generator, rings: list[np.ndarray], n: int, cell: float) -> np.ndarray:
    """Random points plus the hard ones: vertices, edge points, cell-border and grid-line points."""
    allv = np.concatenate(rings)
    lo, hi = allv.min(0) - 2, allv.max(0) + 2
    pts = [rng.uniform(lo, hi, (n, 2))]
    pts.append(allv)  # vertices: on the boundary
    for r in rings:
        a, b = r, np.roll(r, -1, 0)
        for t in (0.5, 0.25, rng.uniform()):
            pts.append(a + t * (b - a))  # on (or within rounding of) edges
        pts.append(a + 1e-7 * (b - a))  # just next to vertices
    g = np.round(rng.uniform(lo, hi, (n, 2)) / cell) * cell  # on cell borders
    pts.append(g)
    pts.append(np.stack([g[:, 0], rng.uniform(lo[1], hi[1], n)], -1))
    return np.concatenate(pts)


def _compare(rings: list[np.ndarray], pts: np.ndarray, cell: float) -> None:
    polys, nv = _pad(rings)
    q = torch.from_numpy(pts)[None]
    region = (q.amin(1), q.amax(1))
    exact, cols0 = PolygonIndex(polys, nv, region=region, grid_cell=0.0).contains(q)
    index = PolygonIndex(polys, nv, region=region, grid_cell=cell)
    assert index.grid is not None
    fast, cols = index.contains(q)
    assert torch.equal(cols, cols0)
    assert torch.equal(fast, exact)
    # and the dense crossing-number reference, away from edges (within rounding of an edge the
    # index's convex shortcut and the crossing test may round differently, with or without grid)
    dense = points_in_polygons_dense(q, polys)
    full = torch.zeros_like(dense)
    full[0][:, cols[0][cols[0] >= 0]] = fast[0][:, cols[0] >= 0]
    far = torch.from_numpy(_edge_distance(pts, rings) > 1e-9)
    assert torch.equal(full[0][far], dense[0][far])


def _edge_distance(pts: np.ndarray, rings: list[np.ndarray]) -> np.ndarray:
    """(n,) distance of each point to the nearest edge of any ring."""
    best = np.full(len(pts), np.inf)
    for r in rings:
        a, b = r, np.roll(r, -1, 0)
        d = b - a
        t = np.clip(((pts[:, None] - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0, 1)
        best = np.minimum(best, np.linalg.norm(pts[:, None] - a - t[..., None] * d, axis=-1).min(1))
    return best


ring_st = st.lists(st.tuples(st.integers(-6, 6), st.integers(-6, 6)), min_size=3, max_size=9, unique=True)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    rings=st.lists(ring_st, min_size=1, max_size=4),
    seed=st.integers(0, 2**31 - 1),
    cell=st.sampled_from([0.5, 1.0, 0.7]),
)
def test_grid_equals_exact_test_on_integer_rings(rings, seed, cell):
    # integer vertices put edges exactly on cell borders and make many points lie exactly on edges
    rings = [np.array(r, np.float64) for r in rings]
    # order the vertices around their mean: star-shaped, so mostly simple (non-convex as well)
    rings = [r[np.argsort(np.arctan2(*(r - r.mean(0)).T[::-1]), kind="stable")] for r in rings]
    assume(all(Polygon(r).is_valid and Polygon(r).area > 0 for r in rings))  # the scene format's simple rings
    pts = _query_points(np.random.default_rng(seed), rings, 60, cell)
    _compare(rings, pts, cell)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(3, 40), cell=st.sampled_from([0.25, 1.0, 3.0]))
def test_grid_equals_exact_test_on_random_star_rings(seed, n, cell):
    rng = np.random.default_rng(seed)
    rings = []
    for _ in range(int(rng.integers(1, 4))):
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = rng.uniform(1, 20, n)
        c = rng.uniform(-30, 30, 2)
        rings.append(c + np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1))
    pts = _query_points(rng, rings, 400, cell)
    _compare(rings, pts, cell)


def test_grid_decides_most_points_away_from_edges():
    # a 40 m x 7 m lane: points well inside / outside are decided by the grid alone
    ring = np.array([[0.0, -3.5], [40.0, -3.5], [40.0, 3.5], [0.0, 3.5]])
    polys, nv = _pad([ring])
    rng = np.random.default_rng(0)
    q = torch.from_numpy(rng.uniform([-5, -8], [45, 8], (2000, 2)))[None]
    index = PolygonIndex(polys, nv, region=(q.amin(1), q.amax(1)), grid_cell=1.0)
    status = index._grid_status(q)[0, :, 0]
    assert float((status == 2).double().mean()) < 0.3  # the exact test runs for under 30 % of them
    inside = (q[0, :, 0] > 0) & (q[0, :, 0] < 40) & (q[0, :, 1].abs() < 3.5)
    assert torch.equal(status[status != 2] == 1, inside[status != 2])


@pytest.mark.parametrize("far", [1e3, 1e5])
def test_grid_is_exact_far_from_the_origin(far):
    # map coordinates far from the origin: the margin still dwarfs float64 rounding
    rng = np.random.default_rng(3)
    ring = far + np.array([[0.0, 0.0], [10.0, 0.5], [11.0, 8.0], [3.0, 9.0], [5.0, 4.0]])
    pts = _query_points(rng, [ring], 500, 0.5)
    _compare([ring], pts, 0.5)


def test_concave_ring_whose_last_vertex_is_reflex_is_not_taken_for_convex():
    # padded next to a longer ring, the turn at the last vertex (back to edge 0) must be checked:
    # it is the only reflex one, and a point in the notch is outside (shapely agrees)
    from shapely.geometry import Point

    notch = np.array([(0.0, 0.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 1.0)])
    other = np.array([(5.0, 5.0), (6.0, 5.0), (6.0, 6.0), (5.5, 6.5), (5.0, 6.0)])
    polys, nv = _pad([notch, other])
    pts = np.array([[0.15, -0.83], [-0.2, 0.5], [0.5, 0.1], [-0.5, -0.2]])
    q = torch.from_numpy(pts)[None]
    for cell in (0.0, 0.5):
        got, cols = PolygonIndex(polys, nv, region=(q.amin(1), q.amax(1)), grid_cell=cell).contains(q)
        want = [Polygon(notch).contains(Point(p)) for p in pts]
        assert got[0, :, list(cols[0]).index(0)].tolist() == want
