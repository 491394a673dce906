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
