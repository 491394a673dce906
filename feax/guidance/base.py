"""Guidance operators: differentiable costs on a predicted clean trajectory (x0_hat, metres).

An operator only says how bad a trajectory is. The planner takes the autograd gradient and
applies the FeaXDrive update (schedule over the last K steps, per-sample normalisation,
heading scaling, clamping): see `feax.guidance.update`. Operators sum, weighted.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

from torch import Tensor, nn

from feax.registry import new_registry
from feax.types import SceneBatch


@dataclass
class GuidanceContext:
    """What an operator may look at while guiding one sampling call.

    Attributes:
        batch: the B scenes being planned.
        scene_index: (B * G,) int64: row of `batch` that trajectory i belongs to.
        cache: memo shared by all steps of one sampling call (e.g. an SDF built once per scene);
            keys should be namespaced by operator class name.
        step: index of the current guided step, 1..num_steps.
        num_steps: number of guided steps (K).
    """

    batch: SceneBatch
    scene_index: Tensor
    cache: dict[str, Any] = field(default_factory=dict)
    step: int = 1
    num_steps: int = 1


class GuidanceOperator(nn.Module, ABC):
    """Differentiable cost on planned trajectories in metres; lower is better.

    Args:
        weight: multiplier of this operator's cost when several operators are summed.
        schedule: this operator's own update schedule (`feax.guidance.update.GuidanceSchedule`),
            applied alone after the operators that share the planner's; None (default): the
            planner's `guidance_schedule`, jointly with the others (the paper's update).
    """

    def __init__(self, weight: float = 1.0, schedule: Any = None) -> None:
        super().__init__()
        self.weight = float(weight)
        self.schedule = schedule

    @abstractmethod
    def cost(self, x0: Tensor, context: GuidanceContext) -> Tensor:
        """Per-trajectory cost.

        Args:
            x0: (B*G, H, 3) poses (x, y, heading) in the t0 rear-axle frame, metres / radians.
            context: scenes and per-call cache.

        Returns:
            (B*G,) cost; trajectories that need no guidance should get zero gradient.
        """


GUIDANCE = new_registry("guidance", GuidanceOperator)
