import numpy as np
import pytest
import torch

from feax.geometry.polyline import project_to_polyline

shapely = pytest.importorskip("shapely")
from shapely.geometry import LineString, Point  # noqa: E402


def test_matches_shapely_project_on_random_polylines():
    rng = np.random.default_rng(0)
    for _ in range(5):
        L = int(rng.integers(2, 12))
        line = np.cumsum(rng.normal(size=(L, 2)) * 3, 0)
        pts = rng.normal(size=(40, 2)) * 8 + line.mean(0)
        proj = project_to_polyline(torch.tensor(pts)[None], torch.tensor(line)[None])
        ls = LineString(line)
        want = np.array([ls.project(Point(p)) for p in pts])
        dist = np.array([ls.distance(Point(p)) for p in pts])
        np.testing.assert_allclose(proj.arc_length[0].numpy(), want, atol=1e-9)
        np.testing.assert_allclose(proj.distance[0].numpy(), dist, atol=1e-9)


def test_signed_lateral_and_padding():
    line = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [10.0, 0.0]]])
    mask = torch.tensor([[True, True, False, False]])
    pts = torch.tensor([[[3.0, 2.0], [5.0, -1.5], [12.0, 0.0]]])
    p = project_to_polyline(pts, line, mask)
    assert p.arc_length[0].tolist() == pytest.approx([3.0, 5.0, 10.0])
    assert p.lateral[0, :2].tolist() == pytest.approx([2.0, -1.5])
    assert p.tangent[0, 0].item() == pytest.approx(0.0)


def test_arc_length_from_near_segments_equals_the_dense_projection_bit_for_bit():
    """`polyline_arc_length` prunes segment chunks by their boxes; its answer must be the dense
    projection's exactly, also on ties (rounded coordinates), repeated vertices, masks, points
    far away and non-finite points (which take the dense path)."""
    from feax.geometry.polyline import polyline_arc_length

    rng = np.random.default_rng(1)
    for trial in range(200):
        B, L, M = int(rng.integers(1, 4)), int(rng.integers(2, 70)), int(rng.integers(1, 30))
        line = np.cumsum(rng.normal(size=(B, L, 2)) * rng.choice([0.1, 1.0, 5.0]), 1)
        if trial % 3 == 0:
            line = np.round(line)  # equidistant segments: ties go to the first
        if trial % 5 == 0:
            line[:, L // 2] = line[:, L // 2 - 1]  # a zero-length segment
        n = rng.integers(0, L + 1, size=B)
        for b in range(B):
            if n[b] > 0:
                line[b, n[b] :] = line[b, n[b] - 1]  # padding repeats the last vertex
        mask = torch.from_numpy(np.arange(L)[None] < n[:, None])
        pts = line[:, rng.integers(0, L, M)] + rng.normal(size=(B, M, 2)) * rng.choice([0.0, 0.5, 3.0, 50.0])
        if trial % 4 == 0:
            pts = np.round(pts * 2) / 2
        if trial % 17 == 0:
            pts[0, 0, 0] = np.nan
        p, ln = torch.from_numpy(pts), torch.from_numpy(line)
        for m in (None, mask):
            want = project_to_polyline(p, ln, m).arc_length
            got = polyline_arc_length(p, ln, m, chunk=int(rng.choice([1, 4, 16])), dense_pairs=0)
            assert (
                torch.equal(want, got)
                or (torch.isnan(want) == torch.isnan(got)).all()
                and torch.equal(torch.nan_to_num(want), torch.nan_to_num(got))
            ), trial
