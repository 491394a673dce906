"""The NAVSIM v1 PDM score, batched over (scenes, proposals): `PDMScorer` and `PDMResult`.

`shared/specs/pdms.md` sections 1, 5-9 and 15. Each scene's PDM-Closed reference is simulated
and scored next to its G proposals (1 + G trajectories per scene, the reference first), and
EP is normalised per (reference, proposal) pair, exactly as navsim scores the pair
[reference, agent]. All scenes of a batch may differ in polygon, agent and centerline counts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Mapping

import torch
from torch import Tensor

from feax.scoring import pdm_closed
from feax.scoring.simulator import (
    NUM_STATES,
    StateIndex,
    initial_states,
    pdm_closed_reference_poses,
    proposal_reference_poses,
    simulate,
)
from feax.scoring.subscores import (  # noqa: F401  (re-exported: their home before subscores.py)
    AHEAD_ANGLE,
    BEHIND_ANGLE,
    DDC_COMPLIANT,
    DDC_HORIZON,
    DDC_PARTIAL,
    EGO_HALF_LENGTH,
    EGO_HALF_WIDTH,
    EGO_RADIUS,
    PROGRESS_THRESHOLD,
    REAR_AXLE_TO_CENTER,
    STOPPED_SPEED,
    SUBSCORES,
    TTC_MIN_SPEED,
    TTC_OFFSETS,
    V1_WEIGHTS,
    aggregate,
    collision_metrics,
    comfort_checks,
    driving_direction_compliance,
    ego_area_flags,
    no_at_fault_collision,
    normalise_progress,
    raw_progress,
    score_states,
    time_to_collision,
)
from feax.types import NUM_POSES, SceneBatch


@dataclass
class PDMResult:
    """Scores of G proposals in each of B scenes (float tensors in the scorer's dtype).

    Attributes:
        nc, dac, ddc, ttc, ep, comfort, pdms: (B, G) subscores and the aggregate.
        progress_m: (B, G) raw centerline progress of the box centre, metres (before NC/DAC
            masking and normalisation).
        states: (B, G, 41, 11) simulated states (`StateIndex` layout), t0 rear-axle frame.
        failed: (B, G) bool: non-finite proposals scored 0 under ``nan_policy="fail"``.
        multiple_lanes, non_drivable: (B, G, 41) bool ego-area flags.
        at_fault_collision: (B, G) bool: an at-fault collision was counted (NC < 1).
        reference: the same fields for the PDM-Closed reference, shaped (B, 1) / (B, 1, 41, 11).
        weights: the weights used to aggregate.
    """

    nc: Tensor
    dac: Tensor
    ddc: Tensor
    ttc: Tensor
    ep: Tensor
    comfort: Tensor
    pdms: Tensor
    progress_m: Tensor
    states: Tensor
    failed: Tensor
    multiple_lanes: Tensor
    non_drivable: Tensor
    at_fault_collision: Tensor
    reference: "PDMResult | None" = None
    weights: dict[str, float] = field(default_factory=lambda: dict(V1_WEIGHTS))

    def subscores(self) -> dict[str, Tensor]:
        """name -> (B, G) tensor for nc, dac, ddc, ttc, ep, comfort, pdms, progress_m."""
        return {k: getattr(self, k) for k in (*SUBSCORES, "pdms", "progress_m")}


# --------------------------------------------------------------------------------------------
# The scorer
# --------------------------------------------------------------------------------------------
class PDMScorer:
    """Batched NAVSIM v1 PDM scorer.

    Args:
        dtype: "float64" (default, the reference precision) or "float32".
        weights: weighted terms, keys ep, ttc, comfort, ddc (v1: 5, 5, 2, 0). The GRPO
            training scorer uses e.g. {"ep": 10, "ttc": 5, "comfort": 10}.
        nan_policy: "raise": a non-finite proposal raises ValueError naming the scene token;
            "fail": it is scored 0 on every subscore and flagged in ``PDMResult.failed``.
        device: where to compute (default: the batch's device).
        chunk_scenes: larger batches are scored this many scenes at a time (the sparse
            intermediates of bigger chunks fall out of the CPU caches; results are the same).
    """

    def __init__(
        self,
        dtype: Literal["float64", "float32"] = "float64",
        weights: Mapping[str, float] | None = None,
        nan_policy: Literal["raise", "fail"] = "raise",
        device: str | None = None,
        chunk_scenes: int = 32,
    ) -> None:
        if dtype not in ("float64", "float32"):
            raise ValueError(f"PDMScorer: dtype must be 'float64' or 'float32', got {dtype!r}")
        if nan_policy not in ("raise", "fail"):
            raise ValueError(f"PDMScorer: nan_policy must be 'raise' or 'fail', got {nan_policy!r}")
        self.dtype = getattr(torch, dtype)
        self.weights = dict(V1_WEIGHTS if weights is None else weights)
        unknown = set(self.weights) - set(V1_WEIGHTS)
        if unknown:
            raise ValueError(f"PDMScorer: unknown weight keys {sorted(unknown)}; valid: {list(V1_WEIGHTS)}")
        aggregate(*(torch.zeros(1),) * 6, weights=self.weights)  # validates the sum
        self.nan_policy = nan_policy
        self.device = None if device is None else torch.device(device)
        if chunk_scenes < 1:
            raise ValueError(f"PDMScorer: chunk_scenes must be >= 1, got {chunk_scenes}")
        self.chunk_scenes = int(chunk_scenes)

    # ---------------------------------------------------------------- inputs
    def _check(self, batch: SceneBatch, trajectories: Tensor) -> Tensor:
        if not isinstance(trajectories, Tensor):
            trajectories = torch.as_tensor(trajectories)
        B = len(batch)
        if (
            trajectories.ndim != 4
            or trajectories.shape[0] != B
            or trajectories.shape[3] != 3
            or trajectories.shape[2] < 1
        ):
            raise ValueError(
                f"PDMScorer.score: trajectories must be (B={B}, G, H, 3) poses (x, y, heading) at 0.5 s steps, "
                f"got shape {tuple(trajectories.shape)}"
            )
        if trajectories.shape[2] != NUM_POSES:
            raise ValueError(
                f"PDMScorer.score: expected {NUM_POSES} poses per proposal (t = 0.5 .. 4.0 s), got {trajectories.shape[2]}"
            )
        return trajectories

    def reference_poses(self, batch: SceneBatch) -> Tensor:
        """(B, 51, 3) PDM-Closed poses: the scene's, or computed now where it has none."""
        ref = batch.reference_trajectory
        missing = ~batch.has_reference.bool()
        if bool(missing.any()):
            idx = torch.nonzero(missing).flatten()
            sub = batch.select(idx)
            # looked up at call time, so a patched planner (tests count its calls) is the one used
            computed = pdm_closed.pdm_closed_trajectory(sub).to(ref.device)
            ref = ref.to(computed.dtype).clone()  # float64: computed references keep their precision
            ref[idx] = computed
        return ref

    # ---------------------------------------------------------------- simulation
    def simulate(self, batch: SceneBatch, trajectories: Tensor, reference: Tensor | None = None) -> Tensor:
        """Simulate the reference and the proposals.

        Args:
            batch: B scenes; trajectories: (B, G, 8, 3); reference: optional (B, 51, 3).

        Returns:
            (B, 1 + G, 41, 11) states, the PDM-Closed reference first.
        """
        dev = self.device or batch.device
        B, G = trajectories.shape[:2]
        ref = self.reference_poses(batch) if reference is None else reference
        ref41 = pdm_closed_reference_poses(ref.to(dev, self.dtype))  # (B, 41, 3)
        prop41 = proposal_reference_poses(trajectories.to(dev, self.dtype).reshape(B * G, NUM_POSES, 3)).reshape(
            B, G, NUM_STATES, 3
        )
        poses = torch.cat([ref41[:, None], prop41], 1).reshape(B * (G + 1), NUM_STATES, 3)
        s0 = initial_states(batch.ego_velocity.to(dev, self.dtype), batch.ego_acceleration.to(dev, self.dtype))
        s0 = s0.repeat_interleave(G + 1, 0)
        return simulate(s0, poses).reshape(B, G + 1, NUM_STATES, StateIndex.SIZE)

    # ---------------------------------------------------------------- scoring
    def score(self, batch: SceneBatch, trajectories: Tensor, extra_comfort: Tensor | None = None) -> PDMResult:
        """Score G proposals per scene.

        Args:
            batch: B scenes.
            trajectories: (B, G, 8, 3) poses (x, y, heading) at t = 0.5 .. 4.0 s in each
                scene's t0 rear-axle frame, metres / radians.
            extra_comfort: optional (B, G) bool ANDed into comfort before aggregation (e.g.
                the GRPO training scorer's curvature check).

        Returns:
            PDMResult with (B, G) scores; ``result.reference`` holds the reference's.
        """
        trajectories = self._check(batch, trajectories)
        B, G = trajectories.shape[:2]
        if extra_comfort is not None and tuple(extra_comfort.shape) != (B, G):
            raise ValueError(
                f"PDMScorer.score: extra_comfort must be (B, G) = {(B, G)}, got {tuple(extra_comfort.shape)}"
            )
        dev = self.device or batch.device
        finite = torch.isfinite(trajectories).flatten(2).all(-1)  # (B, G)
        if not bool(finite.all()):
            bad = torch.nonzero(~finite)
            if self.nan_policy == "raise":
                b, g = bad[0].tolist()
                raise ValueError(
                    f"PDMScorer.score: proposal {g} of scene token {batch.tokens[b]!r} has non-finite values "
                    f"({len(bad)} such proposal(s) in the batch); use nan_policy='fail' to score them 0"
                )
            trajectories = torch.where(finite[..., None, None], trajectories, torch.zeros_like(trajectories))
        sbatch = batch if dev == batch.device else batch.to(device=dev)
        # the simulation amortises per-op overhead over the whole batch; the metrics run per
        # chunk of scenes so that their sparse intermediates stay in cache
        states = self.simulate(sbatch, trajectories)
        if B <= self.chunk_scenes:
            m = score_states(sbatch, states)
        else:
            parts = [
                score_states(sbatch.select(slice(i, i + self.chunk_scenes)), states[i : i + self.chunk_scenes])
                for i in range(0, B, self.chunk_scenes)
            ]
            m = {k: torch.cat([p[k] for p in parts], 0) for k in parts[0]}
        ref = {k: v[:, :1] for k, v in m.items()}
        prop = {k: v[:, 1:] for k, v in m.items()}
        mult = prop["nc"] * prop["dac"]
        ep = normalise_progress(prop["progress_m"], mult, ref["progress_m"], ref["nc"] * ref["dac"])
        ep_ref = normalise_progress(
            ref["progress_m"], ref["nc"] * ref["dac"], ref["progress_m"], ref["nc"] * ref["dac"]
        )
        comfort = prop["comfort"]
        if extra_comfort is not None:
            comfort = comfort * extra_comfort.to(dev).to(comfort.dtype)
        failed = ~finite.to(dev)
        out = {k: prop[k] for k in ("nc", "dac", "ddc", "ttc")}
        out["ep"] = ep
        out["comfort"] = comfort
        if bool(failed.any()):
            for k in out:
                out[k] = torch.where(failed, torch.zeros_like(out[k]), out[k])
        pdms = aggregate(out["nc"], out["dac"], out["ddc"], out["ttc"], out["ep"], out["comfort"], self.weights)
        reference = PDMResult(
            nc=ref["nc"],
            dac=ref["dac"],
            ddc=ref["ddc"],
            ttc=ref["ttc"],
            ep=ep_ref,
            comfort=ref["comfort"],
            pdms=aggregate(ref["nc"], ref["dac"], ref["ddc"], ref["ttc"], ep_ref, ref["comfort"], self.weights),
            progress_m=ref["progress_m"],
            states=states[:, :1],
            failed=torch.zeros_like(failed[:, :1]),
            multiple_lanes=ref["multiple_lanes"],
            non_drivable=ref["non_drivable"],
            at_fault_collision=ref["at_fault_collision"],
            weights=dict(self.weights),
        )
        return PDMResult(
            **out,
            pdms=pdms,
            progress_m=prop["progress_m"],
            states=states[:, 1:],
            failed=failed,
            multiple_lanes=prop["multiple_lanes"],
            non_drivable=prop["non_drivable"],
            at_fault_collision=prop["at_fault_collision"] & ~failed,
            reference=reference,
            weights=dict(self.weights),
        )

    __call__ = score
