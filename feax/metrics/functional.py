"""One definition of every evaluation figure: violations, speed buckets, failure causes, means.

The torchmetrics classes of `feax.metrics` and the run reports of `feax.evaluation` (per-scene
rows, ``summary.json``) both compute their figures with these functions, so a logged
``test/...`` metric and the summary of the same run agree by construction.

Definitions (FeaXDrive section 5, `shared/specs/feaxdrive.md` section 4; NAVSIM v1):

- **valid plan**: every planned pose is finite. Rates and counts are over valid plans; the
  scorer (``nan_policy="fail"``) scores the others 0 and flags them ``failed``, and they are
  left out of every mean, as NAVSIM's ``skipna`` aggregation does.
- **curvature violation** (the *faithful* flag, the paper's definition): some |kappa_i| of the 8
  planned poses exceeds the speed-adaptive bound of the shared estimator
  (`feax.geometry.curvature.curvature_profile`, its defaults: chord first derivative, float64),
  one 0/1 flag per plan, no speed threshold.
- **physical curvature violation**: the same, ignoring the points whose estimated speed is below
  0.5 m/s (`PHYSICAL_MIN_SPEED_MPS`): millimetre jitter of a near-standing plan is no
  infeasibility a vehicle could show.
- **expert curvature violation**: the faithful (and physical) flag of the scene's expert future
  through the same estimator, the floor a planner imitating it can reach.
- **drivable-area violation**: some Pacifica footprint corner at some planned pose lies outside
  every ROADBLOCK / INTERSECTION / CARPARK_AREA polygon (exact strict polygon test, not the
  raster; NAVSIM's definition of the drivable area).
- **speed bucket**: the t0 ego speed |ego_velocity| falls in [e_{k-1}, e_k); a speed on an edge
  belongs to the upper bucket; default edges (2,) give the paper's 0-2 and >= 2 m/s buckets.
- **feasibility bucket** (the reports' split): *standstill* when the expert's path over the 4 s
  horizon (the polyline from the t0 rear-axle origin through its 8 future positions) is shorter
  than 0.5 m (`STANDSTILL_PATH_M`); every other scene goes to the speed bucket of its t0 speed
  (default "0-2 m/s" and ">=2 m/s"). The paper's 0-2 m/s bucket is about standstill + 0-2 m/s.
- **failure causes** of the scored scenes with PDMS 0: *drivable_area* = DAC 0 and
  *collision* = NC 0, each **including** the scenes that fail both (so the two shares may sum
  past 100 %, as the paper's Table 1: 69.25 / 32.42 / 1.67 %); *both* = NC 0 and DAC 0;
  *other* = neither (every weighted term 0). A scene's own label (`failure_cause`, the CSV
  column) is the exclusive one of drivable_area / collision / both / other.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import torch
from torch import Tensor

from feax.geometry.boxes import ego_footprint
from feax.geometry.curvature import PHYSICAL_MIN_SPEED_MPS, STANDSTILL_PATH_M, curvature_profile
from feax.geometry.polygons import points_in_polygons
from feax.types import POSE_DT, PolygonType, SceneBatch

SUBSCORES = ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")
FAILURE_CAUSES = ("drivable_area", "collision", "both", "other")
SPEED_EDGES_MPS = (2.0,)  # bucket edges: [0, 2) and [2, inf) m/s, as the paper reports
STANDSTILL = "standstill"  # the label of the scenes whose expert moves < STANDSTILL_PATH_M in 4 s


# --------------------------------------------------------------------------------------------
# plans
# --------------------------------------------------------------------------------------------
def valid_plans(trajectories: Tensor) -> Tensor:
    """(..., H, 3) plans -> (...) bool: every pose finite (the plans a rate counts)."""
    return torch.isfinite(trajectories).flatten(-2).all(-1)


def curvature_violation(trajectories: Tensor, dt: float = POSE_DT, **estimator: Any) -> Tensor:
    """Whether each plan breaks the speed-adaptive curvature bound.

    Args:
        trajectories: (..., H, 3) poses, metres / radians.
        dt: seconds between poses.
        **estimator: further `curvature_profile` options (smoothing, include_current_pose, ...).

    Returns:
        (...) bool.

    Example:
        >>> t = torch.arange(1, 9.0) * 0.5
        >>> straight = torch.stack([10 * t, 0 * t, 0 * t], -1)
        >>> curvature_violation(straight).item()
        False
    """
    return curvature_profile(trajectories.detach(), dt=dt, **estimator).violation


def curvature_flags(trajectories: Tensor, dt: float = POSE_DT, **estimator: Any) -> tuple[Tensor, Tensor]:
    """The faithful and the physical curvature flags of plans (one estimator run, float64).

    Args:
        trajectories: (..., H, >=2) poses, metres.
        dt: seconds between poses.
        **estimator: further `curvature_profile` options.

    Returns:
        (...) bool faithful (any point), (...) bool physical (points >= 0.5 m/s only).

    Example:
        >>> t = torch.arange(1, 9.0) * 0.5
        >>> creeping = torch.stack([0.05 * t, 0.01 * torch.sin(7 * t), 0 * t], -1)  # 0.1 m/s, wiggling
        >>> [f.item() for f in curvature_flags(creeping)]
        [True, False]
    """
    prof = curvature_profile(trajectories.detach(), dt=dt, **estimator)
    return prof.violation, prof.violates(PHYSICAL_MIN_SPEED_MPS)


def corners_inside(trajectories: Tensor, polygons: Tensor, mask: Tensor | None = None) -> Tensor:
    """The off-road corner test: which Pacifica footprint corners lie strictly inside some polygon.

    Args:
        trajectories: (B, ..., H, 3) rear-axle poses, metres / radians.
        polygons: (B, P, V, 2) rings, padded by repeating their first vertex.
        mask: (B, P) bool, the polygons to test against (default all).

    Returns:
        (B, ..., H, 4) bool (corners FL, RL, RR, FR), in the poses' dtype of arithmetic.
    """
    B, lead = trajectories.shape[0], trajectories.shape[:-1]
    corners = ego_footprint(trajectories)  # (B, ..., H, 4, 2)
    inside = points_in_polygons(corners.reshape(B, -1, 2), polygons.to(corners.dtype), mask).any(-1)
    return inside.reshape(*lead, 4)


def drivable_corners_inside(trajectories: Tensor, batch: SceneBatch) -> Tensor:
    """:func:`corners_inside` against each scene's drivable polygons (float32).

    Args:
        trajectories: (B, H, 3) or (B, G, H, 3) rear-axle poses, metres / radians.
        batch: the B scenes.

    Returns:
        (B, H, 4) or (B, G, H, 4) bool (corners FL, RL, RR, FR).
    """
    B = trajectories.shape[0]
    if B != len(batch):
        raise ValueError(f"trajectories hold {B} scenes but the batch has {len(batch)}")
    drivable = batch.polygon_mask & torch.isin(
        batch.polygon_types, torch.tensor(PolygonType.DRIVABLE, device=batch.polygon_types.device)
    )
    # test against the drivable polygons only (lanes usually outnumber them), trimmed to their
    # longest ring: padded rows repeat their first vertex, so a shorter V keeps every ring exact
    P = max(int(drivable.sum(1).max()), 1)
    order = torch.argsort((~drivable).to(torch.int8), dim=1, stable=True)[:, :P]  # drivable first
    keep = torch.gather(drivable, 1, order)
    V = max(int((batch.polygon_num_vertices * drivable).max()), 3)
    polys = torch.gather(batch.polygons, 1, order[:, :, None, None].expand(-1, -1, batch.polygons.shape[2], 2))[
        :, :, :V
    ]
    return corners_inside(trajectories.detach().float().to(polys.device), polys.float(), keep)


def drivable_violation(trajectories: Tensor, batch: SceneBatch) -> Tensor:
    """(B, H, 3) / (B, G, H, 3) plans -> (B,) / (B, G) bool: some corner leaves the drivable area."""
    return ~drivable_corners_inside(trajectories, batch).flatten(-2).all(-1)


# --------------------------------------------------------------------------------------------
# speed buckets
# --------------------------------------------------------------------------------------------
def check_speed_edges(edges: Sequence[float]) -> tuple[float, ...]:
    """The edges as floats; raises ValueError unless positive and strictly increasing."""
    out = tuple(float(e) for e in edges)
    if any(b <= a for a, b in zip(out, out[1:])) or any(e <= 0 for e in out):
        raise ValueError(f"speed bucket edges must be positive and increasing, got {list(out)}")
    return out


def speed_bucket_labels(edges: Sequence[float] = SPEED_EDGES_MPS) -> list[str]:
    """Labels of the buckets [0, e0), [e0, e1), ..., [e_last, inf).

    Example:
        >>> speed_bucket_labels((2.0,))
        ['0-2 m/s', '>=2 m/s']
    """
    edges = check_speed_edges(edges)
    lows = (0.0,) + edges
    labels = [f"{lo:g}-{hi:g} m/s" for lo, hi in zip(lows, edges)]
    return labels + [f">={edges[-1]:g} m/s" if edges else "all"]


def speed_bucket_index(speed: Tensor, edges: Sequence[float] = SPEED_EDGES_MPS) -> Tensor:
    """(...) speeds in m/s -> (...) int64 bucket index (bucket k: edges[k-1] <= v < edges[k]).

    Example:
        >>> speed_bucket_index(torch.tensor([0.0, 1.99, 2.0, 9.0])).tolist()
        [0, 0, 1, 1]
    """
    speed = torch.as_tensor(speed, dtype=torch.float32)
    return torch.bucketize(speed, torch.tensor(list(check_speed_edges(edges)), device=speed.device), right=True)


def t0_speed(batch: SceneBatch) -> Tensor:
    """(B,) t0 ego speed |ego_velocity|, m/s (float32)."""
    return batch.ego_velocity.float().norm(dim=-1)


def path_length(positions: Tensor) -> Tensor:
    """(..., H, >=2) future positions -> (...) float64 length of the polyline from the t0 origin
    through them, metres.

    Example:
        >>> path_length(torch.tensor([[3.0, 4.0], [3.0, 4.0], [3.0, 5.0]])).item()
        6.0
    """
    p = positions[..., :2].detach().double()
    p = torch.cat([torch.zeros_like(p[..., :1, :]), p], -2)
    return (p[..., 1:, :] - p[..., :-1, :]).norm(dim=-1).sum(-1)


def feasibility_bucket_labels(edges: Sequence[float] = SPEED_EDGES_MPS) -> list[str]:
    """ "standstill", then the speed buckets of the moving scenes.

    Example:
        >>> feasibility_bucket_labels()
        ['standstill', '0-2 m/s', '>=2 m/s']
    """
    return [STANDSTILL, *speed_bucket_labels(edges)]


def feasibility_bucket_index(
    expert_path_m: Tensor,
    speed: Tensor,
    edges: Sequence[float] = SPEED_EDGES_MPS,
    standstill_m: float = STANDSTILL_PATH_M,
) -> Tensor:
    """(...) int64 feasibility bucket: 0 standstill (expert path < standstill_m), else 1 + the t0
    speed bucket.

    Args:
        expert_path_m: (...) expert path length over the horizon (:func:`path_length`), metres.
        speed: (...) t0 ego speed, m/s.

    Example:
        >>> feasibility_bucket_index(torch.tensor([0.2, 0.2, 3.0, 30.0]), torch.tensor([0.0, 5.0, 1.0, 9.0])).tolist()
        [0, 0, 1, 2]
    """
    moving = 1 + speed_bucket_index(speed, edges)
    return torch.where(
        torch.as_tensor(expert_path_m).to(moving.device) < standstill_m, torch.zeros_like(moving), moving
    )


def feasibility_bucket(batch: SceneBatch, edges: Sequence[float] = SPEED_EDGES_MPS) -> Tensor:
    """(B,) int64 feasibility bucket of each scene (:func:`feasibility_bucket_index`)."""
    return feasibility_bucket_index(path_length(batch.expert_future), t0_speed(batch), edges)


def bucket_counts(bucket: Tensor, flags: Tensor, num_buckets: int) -> Tensor:
    """(N,) bucket indices and (N,) bool flags -> (num_buckets,) int64 flags per bucket."""
    zeros = torch.zeros(num_buckets, dtype=torch.long, device=bucket.device)
    return zeros.index_add(0, bucket.reshape(-1), flags.reshape(-1).long().to(bucket.device))


# --------------------------------------------------------------------------------------------
# failure causes of score-zero scenes
# --------------------------------------------------------------------------------------------
def failure_causes(nc: Tensor, dac: Tensor, pdms: Tensor) -> dict[str, Tensor]:
    """Why scenes scored 0: (B,) bool masks over the score-zero scenes (see the module docstring:
    drivable_area and collision include 'both').

    Example:
        >>> c = failure_causes(torch.tensor([1.0, 0.0, 0.0, 1.0]), torch.tensor([0.0, 1.0, 0.0, 1.0]), torch.tensor([0.0, 0.0, 0.0, 0.7]))
        >>> [c[k].tolist() for k in ("drivable_area", "collision", "both", "other")]
        [[True, False, True, False], [False, True, True, False], [False, False, True, False], [False, False, False, False]]
    """
    zero = pdms == 0
    da, col = dac == 0, nc == 0
    return {"drivable_area": zero & da, "collision": zero & col, "both": zero & da & col, "other": zero & ~da & ~col}


def failure_cause(nc: float, dac: float, pdms: float) -> str:
    """The exclusive failure label of one scene: 'drivable_area' (DAC 0 only), 'collision'
    (NC 0 only), 'both', 'other', or '' when PDMS > 0 (or NaN). NC 0.5 (a static object) never
    zeroes the score by itself."""
    if not (pdms == 0.0):
        return ""
    da, col = dac == 0.0, nc == 0.0
    return "both" if da and col else "drivable_area" if da else "collision" if col else "other"


def failure_cause_counts(nc: Tensor, dac: Tensor, pdms: Tensor, valid: Tensor | None = None) -> dict[str, Tensor]:
    """Counts over the valid scenes: each cause of `failure_causes`, ``num_zero`` (PDMS 0) and
    ``num_scored``, as float64 scalars (summable across batches and processes)."""
    ok = torch.ones_like(pdms, dtype=torch.bool) if valid is None else valid.bool().to(pdms.device)
    out = {name: (mask & ok).double().sum() for name, mask in failure_causes(nc, dac, pdms).items()}
    out["num_zero"] = ((pdms == 0) & ok).double().sum()
    out["num_scored"] = ok.double().sum()
    return out


def failure_cause_shares(counts: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Shares of the score-zero scenes per cause (NaN when none scored 0) and ``zero_rate``, the
    share of scored scenes with PDMS 0, from :func:`failure_cause_counts` (summed)."""
    z, n = counts["num_zero"], counts["num_scored"]
    out = {name: rate(counts[name], z) for name in FAILURE_CAUSES}
    out["zero_rate"] = rate(z, n)
    return out


# --------------------------------------------------------------------------------------------
# means and rates
# --------------------------------------------------------------------------------------------
def rate(count: Tensor, total: Tensor) -> Tensor:
    """count / total as float, NaN when total is 0."""
    count, total = torch.as_tensor(count), torch.as_tensor(total)
    return torch.where(
        total > 0, count.double() / total.clamp(min=1).double(), torch.full_like(total, math.nan, dtype=torch.float64)
    )


def subscore_columns(result: Any, proposal: int = 0) -> tuple[dict[str, Tensor], Tensor]:
    """(name -> (B,) float64 subscores, (B,) bool failed) from a `PDMResult` (its proposal
    `proposal`) or a mapping of (B,) tensors with nc, dac, ddc, ttc, ep, comfort, pdms and
    optionally failed."""
    if isinstance(result, Mapping):
        missing = [k for k in SUBSCORES if k not in result]
        if missing:
            raise KeyError(
                f"PDMS metric update: missing subscore(s) {missing}; give a PDMResult or a dict with {list(SUBSCORES)}"
            )
        cols = {k: torch.as_tensor(result[k]).detach() for k in SUBSCORES}
        failed = result.get("failed")
        failed = torch.zeros_like(cols["pdms"], dtype=torch.bool) if failed is None else torch.as_tensor(failed).bool()
    else:
        cols = {k: getattr(result, k)[:, proposal].detach() for k in SUBSCORES}
        failed = result.failed[:, proposal]
    shapes = {tuple(v.shape) for v in cols.values()} | {tuple(failed.shape)}
    if len(shapes) != 1 or len(next(iter(shapes))) != 1:
        raise ValueError(f"PDMS metric update: every subscore must be a (B,) tensor, got shapes {sorted(shapes)}")
    return {k: v.double() for k, v in cols.items()}, failed


def subscore_sums(cols: Mapping[str, Tensor], failed: Tensor) -> dict[str, Tensor]:
    """Sums of each subscore over the scored (non-failed) scenes, plus ``scored`` and ``failed``
    counts (float64 scalars); :func:`subscore_means` turns them into the dataset scores."""
    ok = ~failed.bool()
    out = {k: torch.where(ok.to(v.device), v, torch.zeros_like(v)).sum() for k, v in cols.items()}
    out["scored"] = ok.double().sum()
    out["failed"] = (~ok).double().sum()
    return out


def subscore_means(sums: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Means over scored scenes (NaN when none) of :func:`subscore_sums`, with ``num_scenes`` and
    ``num_failed``."""
    n = sums["scored"]
    out = {k: rate(sums[k], n) for k in SUBSCORES}
    out["num_scenes"] = sums["scored"] + sums["failed"]
    out["num_failed"] = sums["failed"]
    return out
