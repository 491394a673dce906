"""Geometry on the degenerate inputs valid scenes can hold: no polygon at all, no centerline."""

from __future__ import annotations

import torch

from feax.geometry.polygons import PolygonIndex, _edge_chunks, points_in_polygons_sparse
from feax.geometry.polyline import project_to_polyline


def test_edge_chunks_of_no_polygon():
    edges, boxes = _edge_chunks(torch.zeros(2, 0, 5, 2), 4)
    assert edges.shape == (2, 0, 2, 4, 4) and boxes.shape == (2, 0, 2, 4)
    edges, boxes = _edge_chunks(torch.zeros(1, 3, 0, 2), 4)
    assert edges.shape == (1, 3, 0, 4, 4) and boxes.shape == (1, 3, 0, 4)


def test_polygon_index_with_no_polygon_near_the_region():
    # a square far away from the region: no polygon is kept, every query is outside
    square = torch.tensor([[[[100.0, 100.0], [101.0, 100.0], [101.0, 101.0], [100.0, 101.0]]]])
    region = (torch.tensor([[-10.0, -10.0]]), torch.tensor([[10.0, 10.0]]))
    index = PolygonIndex(square, torch.tensor([[4]]), region=region)
    inside, cols = index.contains(torch.zeros(1, 5, 2))
    assert inside.shape == (1, 5, 0) and cols.shape == (1, 0)
    out = points_in_polygons_sparse(torch.zeros(1, 5, 2), square[:, :0])
    assert out.shape == (1, 5, 0)


def test_projection_onto_fewer_than_two_vertices_is_zero_progress():
    pts = torch.tensor([[[3.0, 4.0], [-1.0, 0.0]]])
    for polyline in (torch.zeros(1, 0, 2), torch.tensor([[[1.0, 1.0]]])):
        p = project_to_polyline(pts, polyline, torch.ones(1, polyline.shape[1], dtype=torch.bool))
        assert p.arc_length.tolist() == [[0.0, 0.0]]
        assert p.lateral.tolist() == [[0.0, 0.0]] and p.segment.tolist() == [[0, 0]]
        assert torch.isinf(p.distance).all()  # nothing to be near
    # one scene of two with a centerline: the other's projection has no segment
    two = torch.tensor([[[0.0, 0.0], [10.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])
    mask = torch.tensor([[True, True], [False, False]])
    p = project_to_polyline(pts.expand(2, 2, 2), two, mask)
    assert p.arc_length.tolist() == [[3.0, 0.0], [0.0, 0.0]]
