"""The batched PDM-Closed planner: IDM unroll of 15 proposals per scene, scoring, extension of the chosen one."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from feax.data.batch import collate_scenes, uncollate
from feax.data.scene import Scene
from feax.geometry.polygons import compact_mask
from feax.scoring.pdm_closed.constants import (
    DT,
    FORECAST_HOLD,
    HL,
    HW,
    IDM_ACCEL_MAX,
    IDM_DECEL_MAX,
    IDM_EXPONENT,
    IDM_HEADWAY,
    IDM_MIN_GAP,
    LEAD_REFRESH,
    NUM_MAPS,
    NUM_PATHS,
    NUM_PROPOSAL_STEPS,
    NUM_PROPOSALS,
    NUM_SPEEDS,
    NUM_TRAJECTORY_STEPS,
    RAC,
)
from feax.scoring.pdm_closed.forecast import _forecast_batch, _Forecasts, candidate_pdms
from feax.scoring.pdm_closed.geometry import (
    _box_box_distance,
    _corridor_hits,
    _interp,
    _pad,
    _project_near,
)
from feax.scoring.pdm_closed.prepare import (
    _prepare,
    _ScenePrep,
)
from feax.scoring.simulator import initial_states, simulate
from feax.types import AgentType, SceneBatch


# --------------------------------------------------------------------------------------------
# The batched planner
# --------------------------------------------------------------------------------------------
@dataclass
class PDMClosedOutput:
    """PDM-Closed of B scenes.

    Attributes:
        trajectory: (B, 51, 3) the chosen proposal's poses at t = 0 .. 5 s.
        proposals: (B, 15, 41, 3) every proposal's poses at t = 0 .. 4 s (index = path * 5 +
            speed; paths centerline, -1 m, +1 m; speeds 0.2 .. 1.0 x the limit).
        choice: (B,) int64 chosen proposal.
        scores: (B, 15) PDMS of the proposals (EP normalised over the 15).
        progress: (B, 15, 51) IDM progress along the proposal's path (m; the chosen row runs to
            51 steps, the others hold their step-40 value after 4 s).
        speed: (B, 15, 51) IDM speed, m/s (same convention).
    """

    trajectory: Tensor
    proposals: Tensor
    choice: Tensor
    scores: Tensor
    progress: Tensor
    speed: Tensor


class _Batch(_Forecasts):
    """Padded tensors of B prepared scenes (the forecast objects (B, N) as `_Forecasts`)."""

    def __init__(self, preps: Sequence[_ScenePrep]) -> None:
        super().__init__([(p.boxes0, p.dxy, p.types, p.speed, p.collided) for p in preps])
        t = torch.from_numpy
        self.paths = (
            t(_pad([p.paths.transpose(1, 0, 2) for p in preps], (NUM_PATHS, 3), edge=True))
            .permute(0, 2, 1, 3)
            .contiguous()
        )  # (B, 3, C, 3)
        self.progress = (
            t(_pad([p.progress.T for p in preps], (NUM_PATHS,), edge=True)).permute(0, 2, 1).contiguous()
        )  # (B, 3, C)
        self.n = torch.tensor([p.paths.shape[1] for p in preps], dtype=torch.long)
        self.length = t(np.stack([p.length for p in preps]))  # (B, 3)
        self.s_start = t(np.stack([p.s_start for p in preps]))  # (B, 3)
        self.targets = t(np.stack([p.targets for p in preps]))  # (B, 5)
        self.v0 = torch.tensor([p.v0 for p in preps], dtype=torch.float64)
        corr = [c for p in preps for c in p.corridors]  # B * 3
        self.corr = t(_pad(corr, (2,), edge=True))  # (B * 3, K, 2)
        self.corr_n = torch.tensor([len(c) for c in corr], dtype=torch.long)

    def maps(self) -> tuple[Tensor, ...]:
        """Forecast boxes on the 26 maps: centre x, y, cos, sin, half length, half width, heading,
        each (B, 26, N)."""
        dt = torch.arange(NUM_MAPS, dtype=torch.float64) * FORECAST_HOLD
        dt = dt.double() * DT  # float(sample) * 0.1
        cx = self.boxes0[None, :, :, 0] + dt[:, None, None] * self.dxy[None, :, :, 0]
        cy = self.boxes0[None, :, :, 1] + dt[:, None, None] * self.dxy[None, :, :, 1]
        h = self.boxes0[..., 2]
        c, s = torch.cos(h), torch.sin(h)
        shape = (self.B, NUM_MAPS, self.N)
        return (
            cx.permute(1, 0, 2),
            cy.permute(1, 0, 2),
            c[:, None].expand(shape),
            s[:, None].expand(shape),
            (self.boxes0[..., 3] / 2)[:, None].expand(shape),
            (self.boxes0[..., 4] / 2)[:, None].expand(shape),
            h[:, None].expand(shape),
        )


class _LeadObjects:
    """The objects that can lead (they meet some corridor on some map), compacted per scene."""

    def __init__(self, bt: "_Batch", sel: Tensor, valid: Tensor) -> None:
        self.sel = sel  # (B, Nh) index into the scene's forecast objects
        self.N = sel.shape[1]
        g = lambda x: x.gather(1, sel)  # noqa: E731
        self.boxes0 = bt.boxes0.gather(1, sel[..., None].expand(-1, -1, 5))
        self.speed = g(bt.speed)
        self.types = torch.where(valid, g(bt.types), torch.full_like(sel, -1))
        self.progress, self.paths, self.n, self.length = bt.progress, bt.paths, bt.n, bt.length


def _lead_candidates(bt: "_Batch", maps: tuple) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Corridor hits of every forecast map and the hit objects' progress along each path.

    Returns:
        hits (B, 3, 26, Nh) bool (collided objects removed), progress (B, 3, 26, Nh) of the
        hit centroids (0 elsewhere), and the Nh compacted objects: (B, Nh) index into the
        scene's forecast objects and (B, Nh) bool "a real object" (`_LeadObjects`).
    """
    B, N = bt.B, bt.N
    if N == 0:
        sel = torch.zeros(B, 0, dtype=torch.long)
        empty = torch.zeros(B, NUM_PATHS, NUM_MAPS, 0)
        return empty.bool(), empty.double(), sel, sel.bool()
    usable = bt.mask & ~bt.collided  # (B, N)
    moving = (bt.dxy != 0).any(-1)
    # queries (scene, path, map, object): every map for moving objects, map 0 for the others
    q = usable[:, None, None, :] & (moving[:, None, None, :] | (torch.arange(NUM_MAPS) == 0)[None, None, :, None])
    q = q.expand(B, NUM_PATHS, NUM_MAPS, N)
    bi, pi, mi, ni = torch.nonzero(q, as_tuple=True)
    found = _corridor_hits(bt.corr, bt.corr_n, bi * NUM_PATHS + pi, tuple(v[bi, mi, ni] for v in maps))
    h = torch.zeros(B, NUM_PATHS, NUM_MAPS, N, dtype=torch.bool)
    h[bi, pi, mi, ni] = found
    h = torch.where(moving[:, None, None, :], h, h[:, :, :1])  # stationary: the same on every map
    sel, valid = compact_mask(h.any(2).any(1))  # (B, Nh)
    Nh = sel.shape[1]
    hits = h.gather(3, sel[:, None, None, :].expand(B, NUM_PATHS, NUM_MAPS, Nh)) & valid[:, None, None, :]
    prog = torch.zeros(B, NUM_PATHS, NUM_MAPS, Nh, dtype=torch.float64)
    bi, pi, mi, ni = torch.nonzero(hits, as_tuple=True)
    if bi.numel():
        on = sel[bi, ni]
        pts = torch.stack([maps[0][bi, mi, on], maps[1][bi, mi, on]], -1)
        r = bi * NUM_PATHS + pi
        rows = bt.progress.reshape(B * NUM_PATHS, -1)
        xy = bt.paths[..., :2].reshape(B * NUM_PATHS, -1, 2)
        n = bt.n[:, None].expand(B, NUM_PATHS).reshape(-1)
        # a hit centroid lies within the corridor's reach of the path: sqrt(2) half widths
        # (square caps) plus the object's circumradius
        bound = math.sqrt(2) * HW + torch.hypot(maps[4][bi, mi, on], maps[5][bi, mi, on]) + 1e-6
        out = _project_near(xy, rows, n, r, pts, bound)
        prog[bi, pi, mi, ni] = out
    return hits, prog, sel, valid


def _pad_last(x: Tensor, n: int) -> Tensor:
    """(..., m) -> (..., n) padded with zeros (False) at the end."""
    return torch.nn.functional.pad(x, (0, n - x.shape[-1])) if x.shape[-1] < n else x


def _leads(
    bt: _LeadObjects,
    hits: Tensor,
    obj_prog: Tensor,
    maps: tuple,
    m: int,
    path_idx: Tensor,
    rows_paths: tuple[Tensor, Tensor, Tensor],
    s_prev: Tensor,
    share: bool,
) -> tuple[Tensor, Tensor, Tensor]:
    """One leading-agent refresh.

    Args:
        hits: (B, 3, 26, N) corridor hits (collided objects removed), obj_prog: (B, 3, 26, N)
            centroid progress along each path; maps: forecast boxes (B, 26, N) each; m: map index;
        path_idx: (B, P) path of each row; rows_paths: the rows' paths as `_interp` reads them
            ((B * P, C) progress, (B * P, C, 3) states, (B * P,) counts);
        s_prev: (B, P, L) progress at the previous step;
        share: navsim's proposal phase (one buffer per path shared in order) or the extension
            (a fresh buffer per proposal).

    Returns:
        x_lead, v_lead, l_r: (B, P, L).
    """
    B, P, L = s_prev.shape
    N = bt.N
    gi = path_idx[..., None].expand(B, P, N)
    hit = hits[:, :, m].gather(1, gi)  # (B, P, N)
    prog = obj_prog[:, :, m].gather(1, gi)
    length = bt.length.gather(1, path_idx)[..., None].expand(B, P, L)
    ahead = hit[:, :, None, :] & (prog[:, :, None, :] > s_prev[..., None])  # (B, P, L, N)
    any_ahead = ahead.any(-1)
    v_own = torch.zeros_like(s_prev)
    x_lead = length.clone()
    flat = torch.nonzero(ahead.reshape(-1)).squeeze(1)
    if flat.numel():
        # the footprint distances of the (row, object) pairs ahead only, the nearest per row
        # (first object on ties)
        rows, states, n = rows_paths
        pose = _interp(rows, states, n, s_prev.reshape(B * P, L)).reshape(B * P * L, 3)
        r = torch.div(flat, N, rounding_mode="floor")  # (E,) flat (b, p, l)
        o = flat - r * N
        bo = torch.div(r, P * L, rounding_mode="floor") * N + o  # flat (b, object)
        eh = pose[r, 2]
        ec, es = torch.cos(eh), torch.sin(eh)
        ecx, ecy = pose[r, 0] + RAC * ec, pose[r, 1] + RAC * es
        cx, cy, oc, os_, ohl, ohw, oh = (v[:, m].reshape(-1)[bo] for v in maps)  # (E,)
        d = _box_box_distance(
            (ecx, ecy, ec, es, torch.full_like(ecx, HL), torch.full_like(ecx, HW), eh),
            (cx, cy, oc, os_, ohl, ohw, oh),
        )
        R = B * P * L
        best = torch.full((R,), float("inf"), dtype=d.dtype).scatter_reduce(0, r, d, reduce="amin")
        on = d == best[r]
        k = torch.full((R,), N, dtype=torch.long).scatter_reduce(0, r[on], o[on], reduce="amin")
        k = k.clamp(max=N - 1).reshape(B, P, L)  # rows without a lead: any object (unused)
        x_lead = torch.where(any_ahead, s_prev + best.reshape(B, P, L), length)
        heading = bt.boxes0[..., 2][:, None, None, :].expand(B, P, L, N).gather(-1, k[..., None]).squeeze(-1)
        speed = bt.speed[:, None, None, :].expand(B, P, L, N).gather(-1, k[..., None]).squeeze(-1)
        kind = bt.types[:, None, None, :].expand(B, P, L, N).gather(-1, k[..., None]).squeeze(-1)
        is_agent = (kind >= 0) & (kind <= AgentType.BICYCLE)
        eh = pose[:, 2].reshape(B, P, L)
        rel = torch.atan2(torch.sin(heading - eh), torch.cos(heading - eh))
        v_own = torch.where(is_agent, speed * torch.cos(rel), torch.zeros_like(speed))
    free = ~any_ahead
    if share:
        # buffer shared by the path's proposals in order: a field keeps the value of the last
        # earlier proposal that wrote it (v_lead by a proposal with a lead, l_r by a free one)
        order = torch.arange(L).expand(B, P, L)
        last = torch.cummax(torch.where(any_ahead, order, torch.full_like(order, -1)), -1).values
        v_lead = torch.where(last >= 0, v_own.gather(-1, last.clamp(min=0)), torch.zeros_like(v_own))
        l_r = torch.where(
            torch.cummax(free.long(), -1).values > 0, torch.full_like(s_prev, HL), torch.zeros_like(s_prev)
        )
    else:
        v_lead = torch.where(any_ahead, v_own, torch.zeros_like(v_own))
        l_r = torch.where(free, torch.full_like(s_prev, HL), torch.zeros_like(s_prev))
    return x_lead, v_lead, l_r


def _idm_step(
    s: Tensor, v: Tensor, target: Tensor, x_lead: Tensor, v_lead: Tensor, l_r: Tensor
) -> tuple[Tensor, Tensor]:
    """``BatchIDMPolicy.propagate``: one Euler step of the IDM (navsim's operation order)."""
    s_star = IDM_MIN_GAP + v * IDM_HEADWAY + (v * (v - v_lead)) / (2 * math.sqrt(IDM_ACCEL_MAX * IDM_DECEL_MAX))
    s_alpha = torch.clamp(x_lead - s - l_r, min=IDM_MIN_GAP)
    s_alpha = torch.where(torch.isnan(x_lead - s - l_r), x_lead - s - l_r, s_alpha)  # np.maximum propagates NaN
    acc = IDM_ACCEL_MAX * (1 - (v / target) ** IDM_EXPONENT - (s_star / s_alpha) ** 2)
    acc = torch.clamp(acc, -IDM_DECEL_MAX, IDM_ACCEL_MAX)
    return s + DT * v, v + DT * acc


def _unroll(bt: _LeadObjects, hits, obj_prog, maps, path_idx, target, s, v, lead, steps: range, share: bool):
    """IDM unroll over `steps` (time indices); returns the progress and speed histories."""
    hist_s, hist_v = [], []
    x_lead, v_lead, l_r = lead
    B, P = path_idx.shape
    ar = torch.arange(B)[:, None]
    rows_paths = (
        bt.progress[ar, path_idx].reshape(B * P, -1),
        bt.paths[ar, path_idx].reshape(B * P, -1, 3),
        bt.n[:, None].expand(B, P).reshape(-1),
    )
    for i in steps:
        if i % LEAD_REFRESH == 0:
            x_lead, v_lead, l_r = _leads(bt, hits, obj_prog, maps, i // FORECAST_HOLD, path_idx, rows_paths, s, share)
        s, v = _idm_step(s, v, target, x_lead, v_lead, l_r)
        hist_s.append(s)
        hist_v.append(v)
    return torch.stack(hist_s, -1), torch.stack(hist_v, -1), (x_lead, v_lead, l_r)


def _path_poses(bt: _Batch, path_idx: Tensor, progress: Tensor) -> Tensor:
    """(B, P, L, T) progress on the rows' paths -> (B, P, L, T, 3) poses."""
    B, P, L, T = progress.shape
    ar = torch.arange(B)[:, None]
    rows = bt.progress[ar, path_idx].reshape(B * P, -1)
    states = bt.paths[ar, path_idx].reshape(B * P, -1, 3)
    n = bt.n[:, None].expand(B, P).reshape(-1)
    return _interp(rows, states, n, progress.reshape(B * P, L * T)).reshape(B, P, L, T, 3)


def pdm_closed(scenes: Sequence[Scene], dtype: torch.dtype = torch.float64, sub_chunk: int = 32) -> PDMClosedOutput:
    """PDM-Closed of many scenes at once (the implementation behind `pdm_closed_trajectory`).

    The IDM unroll and the simulation run on all B scenes in one go (their cost is mostly the
    per-operation overhead, which a larger batch shares); the corridor search and the
    proposals' scoring run on consecutive groups of `sub_chunk` scenes, each padded only to its
    own largest scene (their padded work grows with the batch's largest map and corridor).
    Neither choice changes a result.

    Args:
        scenes: B scenes (each needs a centerline of at least 2 vertices).
        sub_chunk: scenes per group of the corridor search and of the scoring.

    Returns:
        PDMClosedOutput (float64 tensors; `trajectory` in `dtype`).
    """
    scenes = list(scenes)
    if not scenes:
        raise ValueError("pdm_closed: no scenes")
    if sub_chunk < 1:
        raise ValueError(f"pdm_closed: sub_chunk must be >= 1, got {sub_chunk}")
    preps = [_prepare(s) for s in scenes]
    bt = _Batch(preps)
    B = bt.B
    maps = bt.maps()
    groups = [range(i, min(i + sub_chunk, B)) for i in range(0, B, sub_chunk)]
    sub_bts = [bt if len(groups) == 1 else _Batch(preps[g.start : g.stop]) for g in groups]
    parts = [_lead_candidates(sb, sb.maps() if sb is not bt else maps) for sb in sub_bts]
    Nh = max(p[2].shape[1] for p in parts)
    hits, obj_prog, sel, valid = (torch.cat([_pad_last(p[k], Nh) for p in parts]) for k in range(4))
    lead_bt = _LeadObjects(bt, sel, valid)
    lead_maps = tuple(v.gather(2, sel[:, None, :].expand(B, NUM_MAPS, -1)) for v in maps)
    # 40-step unroll of all 15 proposals
    path_idx = torch.arange(NUM_PATHS).expand(B, NUM_PATHS)
    target = bt.targets[:, None, :].expand(B, NUM_PATHS, NUM_SPEEDS)
    s = bt.s_start[..., None].expand(B, NUM_PATHS, NUM_SPEEDS).clone()
    v = bt.v0[:, None, None].expand(B, NUM_PATHS, NUM_SPEEDS).clone()
    zeros = torch.zeros_like(s)
    hs, hv, lead = _unroll(
        lead_bt,
        hits,
        obj_prog,
        lead_maps,
        path_idx,
        target,
        s,
        v,
        (zeros, zeros, zeros),
        range(1, NUM_PROPOSAL_STEPS + 1),
        share=True,
    )
    prog = torch.cat([s[..., None], hs], -1)  # (B, 3, 5, 41)
    speed = torch.cat([v[..., None], hv], -1)
    poses = _path_poses(bt, path_idx, prog).reshape(B, NUM_PROPOSALS, NUM_PROPOSAL_STEPS + 1, 3)
    # simulate and score the 15 proposals on the forecast (EP normalised over the 15)
    batches = [collate_scenes(scenes[g.start : g.stop]) for g in groups]
    v0 = torch.cat([b.ego_velocity for b in batches]).double()
    a0 = torch.cat([b.ego_acceleration for b in batches]).double()
    s0 = initial_states(v0, a0).repeat_interleave(NUM_PROPOSALS, 0)
    states = simulate(s0, poses.reshape(B * NUM_PROPOSALS, NUM_PROPOSAL_STEPS + 1, 3)).reshape(
        B, NUM_PROPOSALS, NUM_PROPOSAL_STEPS + 1, -1
    )
    pdms = torch.cat(
        [candidate_pdms(_forecast_batch(b, sb), states[g.start : g.stop]) for g, b, sb in zip(groups, batches, sub_bts)]
    )
    choice = pdms.argmax(1)  # first index on ties
    # the chosen proposal alone to 5 s, with a fresh lead buffer at every refresh
    cp, cl = choice // NUM_SPEEDS, choice % NUM_SPEEDS
    ar = torch.arange(B)
    pick = lambda x: x[ar, cp, cl][:, None, None]  # noqa: E731
    lead_c = tuple(pick(x) for x in lead)
    es, ev, _ = _unroll(
        lead_bt,
        hits,
        obj_prog,
        lead_maps,
        cp[:, None],
        pick(target),
        pick(hs[..., -1]),
        pick(hv[..., -1]),
        lead_c,
        range(NUM_PROPOSAL_STEPS + 1, NUM_TRAJECTORY_STEPS + 1),
        share=False,
    )
    prog_c = torch.cat([prog[ar, cp, cl][:, None, None], es], -1)  # (B, 1, 1, 51)
    traj = _path_poses(bt, cp[:, None], prog_c).reshape(B, NUM_TRAJECTORY_STEPS + 1, 3)
    prog_all = torch.cat(
        [prog, prog[..., -1:].expand(-1, -1, -1, NUM_TRAJECTORY_STEPS - NUM_PROPOSAL_STEPS)], -1
    ).reshape(B, NUM_PROPOSALS, -1)
    speed_all = (
        torch.cat([speed, speed[..., -1:].expand(-1, -1, -1, NUM_TRAJECTORY_STEPS - NUM_PROPOSAL_STEPS)], -1)
        .reshape(B, NUM_PROPOSALS, -1)
        .clone()
    )
    prog_all = prog_all.clone()
    prog_all[ar, choice] = prog_c.reshape(B, -1)
    speed_all[ar, choice] = torch.cat([speed[ar, cp, cl][:, None, None], ev], -1).reshape(B, -1)
    return PDMClosedOutput(
        trajectory=traj.to(dtype), proposals=poses, choice=choice, scores=pdms, progress=prog_all, speed=speed_all
    )


def pdm_closed_trajectory(
    scenes: Scene | Sequence[Scene] | SceneBatch, dtype: torch.dtype = torch.float64, chunk: int = 128
) -> Tensor:
    """PDM-Closed reference poses.

    Args:
        scenes: one Scene, a list of scenes, or a SceneBatch (its padded arrays are unpadded
            per scene first).
        chunk: scenes planned per batched call (`pdm_closed`, whose corridor search and scoring
            go on in groups of 32 of them), grouped by their polygon sizes (results do not
            depend on either).

    Returns:
        (51, 3) for one Scene, else (B, 51, 3): rear-axle poses (x, y, heading) at t = 0 .. 5 s.
    """
    single = isinstance(scenes, Scene)
    scene_list: list[Scene]
    if isinstance(scenes, Scene):
        scene_list = [scenes]
    elif isinstance(scenes, SceneBatch):
        scene_list = batch_to_scenes(scenes)
    else:
        scene_list = list(scenes)
    out = torch.zeros(len(scene_list), NUM_TRAJECTORY_STEPS + 1, 3, dtype=dtype)
    # chunks of scenes of similar size: each chunk's tensors are padded to its largest polygon
    # set (rings x the longest ring), which the area flags and the grid pay for
    size = [s.num_polygons * int(np.diff(s.polygon_offsets).max(initial=0)) for s in scene_list]
    order = np.argsort(size, kind="stable")
    for i in range(0, len(scene_list), chunk):
        idx = order[i : i + chunk]
        out[torch.from_numpy(idx)] = pdm_closed([scene_list[j] for j in idx], dtype).trajectory
    return out[0] if single else out


def batch_to_scenes(batch: SceneBatch) -> list[Scene]:
    """Unpad a SceneBatch back into Scenes (the arrays the PDM-Closed planner reads)."""
    return uncollate(batch)
