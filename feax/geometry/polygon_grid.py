"""The cell grid of `feax.geometry.polygons.PolygonIndex`: per scene and cell, which polygons
contain the cell, meet it with an edge, or neither (see `PolygonIndex` for why its answers are
the exact test's)."""

from __future__ import annotations

import torch
from torch import Tensor

GRID_MARGIN = 1e-6  # m: cells are grown by this before the edge test (far above float64 rounding at map scale)


def _rows(x: Tensor, idx: Tensor) -> Tensor:
    """``x.index_select(0, idx)`` through a 2-D view (torch's row copy is several times faster
    than its gather of 3-D rows)."""
    return x.reshape(x.shape[0], -1).index_select(0, idx).view(-1, *x.shape[1:])


def build_grid(
    edges_all: Tensor,
    pmin: Tensor,
    pmax: Tensor,
    shape: tuple[int, int],
    region: tuple[Tensor, Tensor],
    nv: Tensor,
    cell: float,
    max_cells: int,
) -> tuple:
    """The grid over `region` of B scenes' Pk kept polygons.

    Args:
        edges_all: (B * Pk * C, chunk, 4) the index's edge chunks; pmin, pmax: (B, Pk, 2) boxes;
        shape: (B, Pk); region: ((B, 2), (B, 2)) corners; nv: (B, Pk) vertex counts;
        cell: cell side, m; max_cells: most cells per axis.

    Returns:
        (counts, start, polygon, status, x0, y0, h, n_xy, Gx, Gy): per flat cell (scene, row,
        column) its number of entries and the first one's position; per entry its polygon and
        status (1 inside, 2 meets an edge), in cell then polygon order; the grids' origins,
        cell sides, (B, 2) cells per axis and the largest counts.
    """
    B, Pk = shape
    dev = pmin.device
    dtype = pmin.dtype
    d = GRID_MARGIN
    lo = region[0].to(dtype) - 2 * d
    hi = region[1].to(dtype) + 2 * d
    ext = (hi - lo).clamp(min=0)
    h = torch.maximum(torch.full((B,), cell, dtype=dtype, device=dev), ext.amax(-1) / (max_cells - 1))  # (B,)
    n_xy = (torch.floor(ext / h[:, None]).long() + 1).clamp(max=max_cells)  # (B, 2) cells per axis
    Gx, Gy = int(n_xy[:, 0].max()), int(n_xy[:, 1].max())
    x0, y0 = lo[:, 0], lo[:, 1]
    # rows: (scene, polygon, cell row) for the cell rows that meet the polygon's box
    real = nv > 0
    j0 = torch.floor((pmin[..., 1] - d - y0[:, None]) / h[:, None]).long().clamp(min=0)
    j1 = torch.minimum(torch.floor((pmax[..., 1] + d - y0[:, None]) / h[:, None]).long(), n_xy[:, 1:2] - 1)
    count = torch.where(real, (j1 - j0 + 1).clamp(min=0), torch.zeros_like(j0)).flatten()  # (B * Pk,)
    poly = torch.repeat_interleave(torch.arange(B * Pk, device=dev), count)
    first = torch.cumsum(count, 0) - count
    j = j0.flatten().index_select(0, poly) + torch.arange(poly.numel(), device=dev) - first.index_select(0, poly)
    b = torch.div(poly, Pk, rounding_mode="floor")
    k = poly - b * Pk
    Nr = poly.numel()
    if Nr:
        # (edge, row) pairs: each edge against the rows its y range (grown by the margin,
        # and one row more each side against rounding) meets, within its polygon's rows;
        # a pair where the edge does not meet the row adds nothing, so these pairs give the
        # grid that every edge against every row of its polygon gives. The padding edges
        # of a ring are zero-length copies at its first vertex: one of them stands for all
        # (the boundary test counts "any", and a zero-length edge never crosses a row).
        edges = edges_all.reshape(B * Pk, -1, 4)
        Ve = edges.shape[1]
        vid = torch.arange(Ve, device=dev)
        use = (vid <= nv.flatten()[:, None]) & real.flatten()[:, None]  # (B * Pk, Ve)
        ep, ev = torch.nonzero(use, as_tuple=True)
        e = edges[ep, ev]  # (Ne, 4)
        eb = torch.div(ep, Pk, rounding_mode="floor")
        he, ye = h.index_select(0, eb), y0.index_select(0, eb)
        e_lo = torch.minimum(e[:, 1], e[:, 3])
        e_hi = torch.maximum(e[:, 1], e[:, 3])
        jlo = torch.maximum(j0.flatten().index_select(0, ep), torch.floor((e_lo - d - ye) / he).long() - 1)
        jhi = torch.minimum(j1.flatten().index_select(0, ep), torch.floor((e_hi + d - ye) / he).long() + 1)
        n_rows = (jhi - jlo + 1).clamp(min=0)
        pe = torch.repeat_interleave(torch.arange(ep.numel(), device=dev), n_rows)  # pair -> edge
        start_e = torch.cumsum(n_rows, 0) - n_rows
        jp = jlo.index_select(0, pe) + torch.arange(pe.numel(), device=dev) - start_e.index_select(0, pe)
        pp = ep.index_select(0, pe)  # pair -> flat polygon
        pr = first.index_select(0, pp) + jp - j0.flatten().index_select(0, pp)  # pair -> row of `poly`
        bp = eb.index_select(0, pe)
        hb, xb, yb = h.index_select(0, bp), x0.index_select(0, bp), y0.index_select(0, bp)
        gx = n_xy[:, 0].index_select(0, bp)
        ax, ay, bx, by = e.index_select(0, pe).unbind(-1)
        ys0 = yb + jp * hb - d
        ys1 = yb + (jp + 1) * hb + d
        dy = by - ay
        flat = dy == 0
        safe = torch.where(flat, torch.ones_like(dy), dy)
        # the part of each edge inside the row's strip, as an x range grown by the margin
        meets = (torch.minimum(ay, by) <= ys1) & (torch.maximum(ay, by) >= ys0)
        t0 = ((ys0 - ay) / safe).clamp(0, 1)
        t1 = ((ys1 - ay) / safe).clamp(0, 1)
        xa = torch.where(flat, ax, ax + t0 * (bx - ax))
        xb_ = torch.where(flat, bx, ax + t1 * (bx - ax))
        c0 = torch.floor((torch.minimum(xa, xb_) - d - xb) / hb).long()
        c1 = torch.floor((torch.maximum(xa, xb_) + d - xb) / hb).long()
        meets = meets & (c1 >= 0) & (c0 <= gx - 1)
        c0 = c0.clamp(0, Gx - 1)
        c1 = c1.clamp(-1, Gx - 1)
        # each row keeps only the columns of its polygon's box (grown by twice the margin):
        # outside them no edge meets a cell and the crossings to the right are all or none
        # of the row's (an even count), so the status there is "outside"
        bpoly = torch.div(poly, Pk, rounding_mode="floor")
        hr, xr = h.index_select(0, bpoly), x0.index_select(0, bpoly)
        i0 = torch.floor((pmin[..., 0].flatten().index_select(0, poly) - 2 * d - xr) / hr).long().clamp(0, Gx - 1)
        i1 = torch.floor((pmax[..., 0].flatten().index_select(0, poly) + 2 * d - xr) / hr).long()
        W = (i1.clamp(max=Gx - 1) - i0 + 1).clamp(min=0)  # (Nr,) columns per row
        # boundary: +1 / -1 at the ends of each edge's column range, W + 1 slots per row
        base_b = torch.cumsum(W + 1, 0) - (W + 1)
        i0p, Wp = i0.index_select(0, pr), W.index_select(0, pr)
        lc0 = (c0 - i0p).clamp(min=0).minimum(Wp)
        lc1 = (c1 + 1 - i0p).clamp(min=0).minimum(Wp)
        one = (meets & (lc1 > lc0)).to(torch.int32)
        diff = torch.zeros(int((W + 1).sum()), dtype=torch.int32, device=dev)
        bb = base_b.index_select(0, pr)
        diff.index_add_(0, bb + lc0, one)
        diff.index_add_(0, bb + lc1, -one)
        q = torch.cumsum(diff, 0)  # each row's +1 / -1 cancel within its slots
        # crossings of the row's centre line (the exact test's half-open rule), by column
        # (slot 0: left of the row's columns, slot W + 1: right of them)
        yc = yb + (jp + 0.5) * hb
        straddle = (ay > yc) != (by > yc)
        xc = ax + (yc - ay) * (bx - ax) / safe
        cc = torch.floor((xc - xb) / hb).clamp(-1, Gx).long()
        base_c = torch.cumsum(W + 2, 0) - (W + 2)
        slot = (cc - i0p).clamp(min=-1).minimum(Wp) + 1
        cross = torch.zeros(int((W + 2).sum()), dtype=torch.int32, device=dev)
        cross.index_add_(0, base_c.index_select(0, pr) + slot, straddle.to(torch.int32))
        pc = torch.cumsum(cross, 0)
        # the (row, column) cells: boundary, else the parity of the crossings to the right
        rr = torch.repeat_interleave(torch.arange(Nr, device=dev), W)
        col = torch.arange(rr.numel(), device=dev) - (torch.cumsum(W, 0) - W).index_select(0, rr)
        bnd = q.index_select(0, base_b.index_select(0, rr) + col) > 0
        end = base_c + W + 1
        right = pc.index_select(0, end.index_select(0, rr)) - pc.index_select(0, base_c.index_select(0, rr) + col + 1)
        st = torch.where(bnd, 2, (right % 2).to(torch.int32)).to(torch.int8)
        nz = torch.nonzero(st).squeeze(1)
        rr, st = rr.index_select(0, nz), st.index_select(0, nz)
        cell_of = (
            (b.index_select(0, rr) * Gy + j.index_select(0, rr)) * Gx + i0.index_select(0, rr) + col.index_select(0, nz)
        )
        e_poly = k.index_select(0, rr)
        order = torch.argsort(cell_of * Pk + e_poly)  # cell order, then polygon order
        cell_of, e_poly, st = cell_of[order], e_poly[order], st[order]
    else:
        cell_of = torch.zeros(0, dtype=torch.long, device=dev)
        e_poly, st = cell_of.clone(), torch.zeros(0, dtype=torch.int8, device=dev)
    # per cell, its (polygon, status) entries that are not "outside", in cell order
    counts = torch.bincount(cell_of, minlength=B * Gy * Gx)
    start = torch.cumsum(counts, 0) - counts
    return (counts, start, e_poly, st, x0, y0, h, n_xy, Gx, Gy)
