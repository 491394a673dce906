"""navsim's graph searches as re-implemented in feax.data.navsim, on hand-made graphs with
answers worked out by hand from navsim-data.md §4.2 and §4.5."""

import numpy as np
import pytest

pytest.importorskip("shapely")
from shapely.geometry import box

from feax.data.navsim import BlockObj, LaneObj, _bfs, _remove_route_loops, dijkstra_lanes
from feax.types import PolygonType


def _blocks(edges, kinds=None):
    kinds = kinds or {}
    nodes = {}
    for a, b in edges:
        for n in (a, b):
            nodes.setdefault(n, BlockObj(kinds.get(n, "roadblock"), n, None))
        nodes[a].outgoing.append(nodes[b])
        nodes[b].incoming.append(nodes[a])
    return nodes


def test_bfs_last_writer_parent_and_directions():
    # 1 -> 2 -> 4, 1 -> 3 -> 4, 4 -> 5: node 4 is enqueued twice at depth 3; its parent is the
    # last writer (3), as in navsim (parents keyed by id and depth, no visited set)
    g = _blocks([(1, 2), (1, 3), (2, 4), (3, 4), (4, 5)])
    path, found = _bfs(g[1], [5], max_depth=4)
    assert found and [b.id for b in path] == [1, 3, 4, 5]
    path, found = _bfs(g[1], [5], max_depth=3)  # 5 is at depth 4
    assert not found and path == []
    # backward from 5 to 1: the path comes out in driving order
    path, found = _bfs(g[5], [1], max_depth=4, forward=False)
    assert found and [b.id for b in path] == [1, 3, 4, 5]
    # the start itself is a target at depth 1
    path, found = _bfs(g[2], [2, 5], max_depth=1)
    assert found and [b.id for b in path] == [2]


def _lane(kind, lid, block, length):
    return LaneObj(kind, lid, block, None, baseline=np.array([[0.0, 0.0, 0.0], [length, 0.0, 0.0]]))


def test_dijkstra_costs_are_entered_lane_lengths():
    L, C = PolygonType.LANE, PolygonType.LANE_CONNECTOR
    l1, c1, c2 = _lane(L, 1, 10, 40.0), _lane(C, 11, 20, 10.0), _lane(C, 12, 20, 3.0)
    l2, l3 = _lane(L, 2, 30, 5.0), _lane(L, 3, 30, 50.0)
    l1.outgoing = [c1, c2]
    c1.outgoing, c2.outgoing = [l2], [l3]
    everything = {x.key for x in (l1, c1, c2, l2, l3)}
    # costs: c1 1 + 10 = 11, c2 1 + 3 = 4, l3 4 + 50 = 54, l2 11 + 5 = 16: l2 is cheaper
    path, found = dijkstra_lanes(l1, 30, everything)
    assert found and [x.id for x in path] == [1, 11, 2]
    # lanes outside the route cannot be entered
    path, found = dijkstra_lanes(l1, 30, everything - {l2.key})
    assert found and [x.id for x in path] == [1, 12, 3]
    # target not reached: the cheapest lane among those expanded deepest (l2 16 < l3 54)
    path, found = dijkstra_lanes(l1, 99, everything)
    assert not found and [x.id for x in path] == [1, 11, 2]
    # a start already in the target block is the whole path
    path, found = dijkstra_lanes(l1, 10, everything)
    assert found and [x.id for x in path] == [1]


class _Map:
    def __init__(self, blocks):
        self.blocks = blocks

    def block(self, bid):
        return self.blocks.get(bid)


def test_route_loop_is_cut_before_the_overlapping_connector():
    blocks = {
        1: BlockObj("roadblock", 1, box(0, 0, 10, 4)),
        2: BlockObj("connector", 2, box(10, 0, 20, 4)),
        3: BlockObj("roadblock", 3, box(20, 0, 30, 4)),
        4: BlockObj("connector", 4, box(18, 1, 28, 5)),  # overlaps 2 by 2 x 3 = 6 m^2
        5: BlockObj("roadblock", 5, box(30, 0, 40, 4)),
        6: BlockObj("connector", 6, box(19.5, 3.5, 25, 9)),  # overlaps 2 by 0.5 x 0.5 = 0.25 m^2 only
    }
    m = _Map(blocks)
    assert _remove_route_loops(m, [1, 2, 3, 4, 5]) == [1, 2, 3]
    assert _remove_route_loops(m, [1, 2, 3, 6, 5]) == [1, 2, 3, 6, 5]
    # roadblocks never cut, however much they overlap
    blocks[7] = BlockObj("roadblock", 7, box(0, 0, 10, 4))
    assert _remove_route_loops(m, [1, 2, 3, 7]) == [1, 2, 3, 7]
