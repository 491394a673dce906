"""Drivable-area guidance: a soft barrier on the ego footprint's signed distance to the road edge.

FeaXDrive section 4.3 (`shared/specs/feaxdrive.md` section 5): the 4 Pacifica corners at each
planned pose read a drivable SDF (built once per scene per sampling call) by bilinear sampling;
the cost is mean softplus((m_safe - d) / beta) over the 4H corners, for the samples the trigger
selects. The update itself (schedule, normalisation, clamp) is `feax.guidance.update.guide`.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from feax.geometry.boxes import ego_footprint
from feax.geometry.sdf import RasterWindow, drivable_sdf_batch, sample_grid_per_item
from feax.guidance.base import GUIDANCE, GuidanceContext, GuidanceOperator
from feax.guidance.update import GuidanceSchedule
from feax.types import PACIFICA

Trigger = Literal["always", "near_boundary", "off_road"]


@GUIDANCE.register
class DrivableAreaGuidance(GuidanceOperator):
    """Keeps the ego footprint inside the drivable area (ROADBLOCK / INTERSECTION / CARPARK_AREA).

    The SDF comes from `batch.extras["sdf"]` when the datamodule supplies one on this window,
    otherwise it is built with OpenCV from the batch's polygons on the first call and cached
    in `context.cache[self.cache_key]` for the rest of the sampling call (the key names the
    window, so operators on different windows never share an SDF).

    Args:
        weight: multiplier of the cost when operators are summed.
        margin_m: m_safe, the distance to the boundary below which corners are penalised, metres.
        temperature_m: beta, softplus temperature, metres.
        trigger: which samples are guided: "always"; "near_boundary" (some corner closer than
            margin_m to the edge, or outside); "off_road" (some corner outside, d < 0).
        outside_value_m: SDF read for points beyond the window, metres.
        x_min, x_max, y_min, y_max, resolution_m: the SDF window (paper: [-10, 80] x [-30, 30]
            at 0.2 m).
        clip_m: SDF clip, metres.
        schedule: this operator's own update schedule (`GuidanceSchedule`); None (default, the
            paper's): the planner's, jointly with the other operators.
    """

    def __init__(
        self,
        weight: float = 1.0,
        margin_m: float = 0.3,
        temperature_m: float = 0.2,
        trigger: Trigger = "near_boundary",
        outside_value_m: float = -10.0,
        x_min: float = -10.0,
        x_max: float = 80.0,
        y_min: float = -30.0,
        y_max: float = 30.0,
        resolution_m: float = 0.2,
        clip_m: float = 50.0,
        schedule: GuidanceSchedule | None = None,
    ) -> None:
        super().__init__(weight, schedule)
        if trigger not in ("always", "near_boundary", "off_road"):
            raise ValueError(
                f"DrivableAreaGuidance.trigger must be 'always', 'near_boundary' or 'off_road', got {trigger!r}"
            )
        if not temperature_m > 0:
            raise ValueError(f"DrivableAreaGuidance.temperature_m must be positive, got {temperature_m}")
        self.margin_m = float(margin_m)
        self.temperature_m = float(temperature_m)
        self.trigger = trigger
        self.outside_value_m = float(outside_value_m)
        self.window = RasterWindow(x_min, x_max, y_min, y_max, resolution_m)
        self.clip_m = float(clip_m)

    # ---------------------------------------------------------------------------------- SDF
    @property
    def cache_key(self) -> str:
        w = self.window
        return f"{type(self).__name__}/sdf/{w.x_min:g},{w.x_max:g},{w.y_min:g},{w.y_max:g},{w.resolution_m:g},clip{self.clip_m:g}"

    def prefetch(self, context: GuidanceContext) -> None:
        """Start building the SDF in a background thread (OpenCV releases the GIL).

        A sampling loop may call this before its unguided steps, so that the build overlaps
        with the denoiser; `sdf()` then waits for it. Does nothing when the SDF is cached or
        supplied in `batch.extras["sdf"]`.
        """
        key = self.cache_key
        extra = context.batch.extras.get("sdf")
        if key in context.cache or (extra is not None and tuple(extra.shape[-2:]) == self.window.shape):
            return
        pool = ThreadPoolExecutor(1)
        context.cache[key] = pool.submit(drivable_sdf_batch, context.batch, self.window, self.clip_m)
        pool.shutdown(wait=False)

    def sdf(self, context: GuidanceContext) -> Tensor:
        """(B, H, W) drivable SDF of the context's scenes, metres (cached per sampling call)."""
        key = self.cache_key
        cached = context.cache.get(key)
        if isinstance(cached, Future):
            cached = context.cache[key] = cached.result()
        if cached is None:
            extra = context.batch.extras.get("sdf")
            if extra is not None and tuple(extra.shape[-2:]) == self.window.shape:
                cached = extra.float()
            else:
                cached = drivable_sdf_batch(context.batch, self.window, self.clip_m)
            context.cache[key] = cached
        return cached

    def corner_distances(self, x0: Tensor, context: GuidanceContext) -> Tensor:
        """Signed distance of each footprint corner to the drivable boundary.

        Args:
            x0: (N, H, 3) poses, metres / radians.

        Returns:
            (N, H, 4) metres (corners FL, RL, RR, FR), differentiable in x0.
        """
        N, H = x0.shape[:2]
        corners = ego_footprint(x0.float(), PACIFICA)  # (N, H, 4, 2)
        d = sample_grid_per_item(
            self.sdf(context), corners.reshape(N, H * 4, 2), context.scene_index, self.window, self.outside_value_m
        )
        return d.view(N, H, 4)

    def triggered(self, distances: Tensor) -> Tensor:
        """(N, H, 4) corner distances -> (N,) bool: the samples the trigger guides."""
        low = distances.detach().flatten(1).amin(1)
        if self.trigger == "always":
            return torch.ones_like(low, dtype=torch.bool)
        if self.trigger == "near_boundary":
            return low < self.margin_m
        return low < 0.0

    def cost(self, x0: Tensor, context: GuidanceContext) -> Tensor:
        """L_drv = mean over the 4H corners of softplus((m_safe - d) / beta); 0 where not triggered.

        Args:
            x0: (N, H, 3) poses, metres / radians.
            context: scenes, scene_index (N,), cache.

        Returns:
            (N,) cost.
        """
        d = self.corner_distances(x0, context)
        energy = F.softplus((self.margin_m - d) / self.temperature_m).flatten(1).mean(1)
        return torch.where(self.triggered(d), energy, torch.zeros_like(energy)).to(x0.dtype)
