"""The planner-side guidance update on x0_hat (FeaXDrive section 4.3), shared by every operator.

An operator only returns a differentiable cost (`GuidanceOperator.cost`); :func:`guide` takes
its autograd gradient with respect to the *normalised* clean trajectory and applies the
paper's update (`shared/specs/feaxdrive.md` section 5): only on the last K sampler steps, step
size eta_j = step_size * j / K, xy gradient L2-normalised per sample over the whole
trajectory, heading gradient sign-normalised and scaled, a few inner iterations, clamp to
[-1, 1]. The planner calls it inside its one denoising loop and then re-derives eps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from torch import Tensor

from feax.guidance.base import GuidanceContext, GuidanceOperator

__all__ = [
    "GuidanceSchedule",
    "guide",
    "guide_at_step",
    "guidance_cost",
    "guided_steps",
    "is_guided",
    "normalise_gradient",
]


@dataclass
class GuidanceSchedule:
    """When and how far guidance moves x0_hat (normalised space).

    Args:
        num_guided_steps: K: guidance acts on the last K sampler steps only (paper: 3 of 5).
        step_size: eta_max: the j-th guided step (j = 1..K) moves by step_size * j / K.
        heading_scale: the sign-normalised heading gradient is multiplied by this.
        inner_iterations: gradient steps per guided sampler step.
        normalise_xy: L2-normalise the xy gradient per sample over the whole trajectory.
        sign_heading: replace the heading gradient by its sign (else it is used raw, scaled).
        clamp: clamp the guided x0 to [-clamp, clamp] (the normalised range).
        eps: guard of the xy gradient norm.
    """

    num_guided_steps: int = 3
    step_size: float = 0.05
    heading_scale: float = 0.1
    inner_iterations: int = 1
    normalise_xy: bool = True
    sign_heading: bool = True
    clamp: float = 1.0
    eps: float = 1e-12

    def __post_init__(self) -> None:
        if self.num_guided_steps < 0:
            raise ValueError(f"GuidanceSchedule.num_guided_steps must be >= 0, got {self.num_guided_steps}")
        if self.inner_iterations < 1:
            raise ValueError(f"GuidanceSchedule.inner_iterations must be >= 1, got {self.inner_iterations}")

    def guided_index(self, step: int, num_steps: int) -> int | None:
        """j in 1..K for the sampler step `step` (0-based of `num_steps`), or None if unguided.

        Example:
            >>> [GuidanceSchedule().guided_index(i, 5) for i in range(5)]
            [None, None, 1, 2, 3]
        """
        K = min(self.num_guided_steps, num_steps)
        first = num_steps - K
        return step - first + 1 if step >= first and K > 0 else None

    def step_size_at(self, j: int) -> float:
        """eta_j = step_size * j / K."""
        if not 1 <= j <= max(self.num_guided_steps, 1):
            raise ValueError(f"guided step j = {j} outside 1..{self.num_guided_steps}")
        return self.step_size * j / self.num_guided_steps


def guidance_cost(x0_metres: Tensor, operators: Sequence[GuidanceOperator], context: GuidanceContext) -> Tensor:
    """Weighted sum of operator costs.

    Args:
        x0_metres: (N, H, 3) poses, metres / radians.
        operators: guidance operators (each with its `weight`).
        context: scenes and cache.

    Returns:
        (N,) total cost.
    """
    total = x0_metres.new_zeros(x0_metres.shape[0])
    for op in operators:
        c = op.cost(x0_metres, context)
        if c.shape != total.shape:
            raise ValueError(f"{type(op).__name__}.cost returned shape {tuple(c.shape)}, expected {tuple(total.shape)}")
        total = total + op.weight * c.float()
    return total


def normalise_gradient(grad: Tensor, schedule: GuidanceSchedule) -> Tensor:
    """Phi(grad): per-sample unit-L2 xy gradient and scaled (sign of the) heading gradient.

    Args:
        grad: (N, H, 3) gradient with respect to the normalised trajectory.

    Returns:
        (N, H, 3) update direction (a zero gradient stays zero).
    """
    g_xy, g_h = grad[..., :2], grad[..., 2:]
    if schedule.normalise_xy:
        norm = g_xy.flatten(1).norm(dim=1).clamp_min(schedule.eps)
        g_xy = g_xy / norm[:, None, None]
    g_h = torch.sign(g_h) if schedule.sign_heading else g_h
    return torch.cat([g_xy, schedule.heading_scale * g_h], -1)


def guide(
    x0_norm: Tensor,
    operators: Sequence[GuidanceOperator],
    context: GuidanceContext,
    step_j: int,
    schedule: GuidanceSchedule | None = None,
    to_metres: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """One guided sampler step: x0_tilde = clamp(x0_hat - eta_j Phi(grad L(x0_hat))), repeated.

    Runs under `torch.enable_grad()` (so it works inside `torch.no_grad()` sampling), in fp32,
    and never back-propagates into the denoiser (the input is detached).

    Args:
        x0_norm: (N, H, 3) clamped predicted clean trajectory, normalised to [-1, 1].
        operators: operators whose weighted costs are summed (empty: returned unchanged).
        context: scenes, scene_index (N,), and a cache kept for the whole sampling call.
        step_j: the guided step index j in 1..K (see `GuidanceSchedule.guided_index`).
        schedule: the update schedule (default `GuidanceSchedule()`).
        to_metres: de-normaliser (N, H, 3) normalised -> metres / radians, differentiable;
            None means x0_norm already is in metres.

    Returns:
        (N, H, 3) guided trajectory, normalised, detached; the last total cost is left in
        `context.cache["guide/cost"]` ((N,), before the final step) for logging.
    """
    schedule = GuidanceSchedule() if schedule is None else schedule
    if not operators:
        return x0_norm
    eta = schedule.step_size_at(step_j)
    context.step, context.num_steps = step_j, schedule.num_guided_steps
    dtype = x0_norm.dtype
    x = x0_norm.detach().float()
    with torch.enable_grad(), torch.autocast(device_type=x.device.type, enabled=False):
        for _ in range(schedule.inner_iterations):
            xr = x.clone().requires_grad_(True)
            metres = to_metres(xr) if to_metres is not None else xr
            cost = guidance_cost(metres.float(), operators, context)
            (grad,) = torch.autograd.grad(cost.sum(), xr, allow_unused=True)
            context.cache["guide/cost"] = cost.detach()
            if grad is None:
                break
            grad = torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0)
            x = (x - eta * normalise_gradient(grad, schedule)).clamp(-schedule.clamp, schedule.clamp)
    return x.to(dtype)


def _groups(
    operators: Sequence[GuidanceOperator], schedule: GuidanceSchedule
) -> list[tuple[GuidanceSchedule, list[GuidanceOperator]]]:
    """Operators without a schedule of their own together under `schedule`, then each other one alone."""
    # getattr: an operator written before schedules existed may not have set the attribute
    own_of = [(op, getattr(op, "schedule", None)) for op in operators]
    shared = [op for op, own in own_of if own is None]
    own = [(sched, [op]) for op, sched in own_of if sched is not None]
    return ([(schedule, shared)] if shared else []) + own


def guided_steps(operators: Sequence[GuidanceOperator], schedule: GuidanceSchedule, num_steps: int) -> list[int]:
    """The sampler steps (0-based of `num_steps`) some operator acts on, under `schedule` or its own.

    Example:
        >>> guided_steps([], GuidanceSchedule(), 5)
        []
    """
    groups = _groups(operators, schedule)
    return [k for k in range(num_steps) if any(s.guided_index(k, num_steps) is not None for s, _ in groups)]


def is_guided(operators: Sequence[GuidanceOperator], schedule: GuidanceSchedule) -> bool:
    """Whether any operator acts on some sampler step (an operator and a schedule with K > 0)."""
    return any(s.num_guided_steps > 0 for s, _ in _groups(operators, schedule))


def guide_at_step(
    x0_norm: Tensor,
    operators: Sequence[GuidanceOperator],
    context: GuidanceContext,
    step: int,
    num_steps: int,
    schedule: GuidanceSchedule,
    to_metres: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """Every operator's guidance at sampler step `step` (0-based of `num_steps`).

    The operators that share `schedule` (the planner's) are guided jointly by :func:`guide`,
    their gradients summed before the per-sample normalisation, as in the paper; an operator
    with its own schedule is guided alone afterwards, on its own steps and step sizes (so a
    correction that needs many small steps, like curvature, does not take the drivable-area
    step size).

    Args:
        x0_norm: (N, H, 3) clamped predicted clean trajectory, normalised.
        operators: guidance operators.
        context: scenes, scene_index (N,), per-call cache.
        step: the sampler step, 0-based.
        num_steps: sampler steps of the chain.
        schedule: the schedule of operators without their own.
        to_metres: de-normaliser, as in :func:`guide`.

    Returns:
        (N, H, 3) guided trajectory, normalised (x0_norm itself where nothing acts at `step`).
    """
    x = x0_norm
    for group_schedule, ops in _groups(operators, schedule):
        j = group_schedule.guided_index(step, num_steps)
        if j is not None:
            x = guide(x, ops, context, j, group_schedule, to_metres)
    return x
