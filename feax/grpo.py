"""The maths of feasibility-aware GRPO on a diffusion chain (FeaXDrive section 4.4).

Pure tensor functions, no model: group-normalised advantages, denoising-step weights, the
step-weighted log-likelihood objective (with optional PPO ratio clipping and a KL term) and the
behaviour-cloning regulariser. `shared/specs/feaxdrive.md` section 6 gives the defaults;
`feax.modules.grpo.GRPOModule` wires them to the planner.

Shapes: B scenes, G chains per scene (the group), K denoising steps of a chain.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

StepReduction = Literal["sum", "mean"]
STEP_REDUCTIONS = ("sum", "mean")


def group_advantages(
    rewards: Tensor,
    eps: float = 1e-8,
    unbiased: bool = True,
    clip_quantiles: tuple[float, float] | None = None,
) -> Tensor:
    """A_g = (r_g - mean(r)) / (std(r) + eps) within each scene's group.

    Args:
        rewards: (B, G) rewards of G chains per scene (G >= 2).
        eps: guard of the denominator. A group whose rewards are all equal gets exactly A = 0
            (without that, the rounding error of its mean, ~1e-8, divided by eps would give
            advantages of order 1).
        unbiased: std with Bessel's correction (torch's default, as the authors' code).
        clip_quantiles: optional (low, high) quantiles over the whole batch of advantages to clamp
            to (the authors' code exposes this and leaves it at (0, 1), i.e. off).

    Returns:
        (B, G) advantages, detached.

    Example:
        >>> group_advantages(torch.tensor([[1.0, 3.0]])).tolist()  # doctest: +ELLIPSIS
        [[-0.707..., 0.707...]]
    """
    if rewards.dim() != 2:
        raise ValueError(f"group_advantages expects (B, G) rewards, got shape {tuple(rewards.shape)}")
    if rewards.shape[1] < 2:
        raise ValueError(f"a GRPO group needs at least 2 chains per scene, got G = {rewards.shape[1]}")
    r = rewards.detach().double()
    mean = r.mean(1, keepdim=True)
    std = r.std(1, keepdim=True, unbiased=unbiased)
    adv = (r - mean) / (std + eps)
    flat_group = (r.amax(1, keepdim=True) - r.amin(1, keepdim=True)) == 0
    adv = adv.masked_fill(flat_group, 0.0)
    if clip_quantiles is not None:
        lo, hi = clip_quantiles
        if not 0.0 <= lo <= hi <= 1.0:
            raise ValueError(f"advantage clip quantiles must satisfy 0 <= low <= high <= 1, got {clip_quantiles}")
        if (lo, hi) != (0.0, 1.0):
            flat = adv.flatten()
            adv = adv.clamp(torch.quantile(flat, lo), torch.quantile(flat, hi))
    return adv.to(rewards.dtype)


def step_weights(
    num_steps: int, gamma: float = 0.6, device: torch.device | None = None, dtype: torch.dtype = torch.float32
) -> Tensor:
    """Denoising-step weights w_k = gamma^(K - 1 - k), k = 0 .. K - 1 (the last, cleanest step has 1).

    Args:
        num_steps: K, the number of reverse steps of a chain.
        gamma: decay towards the early, noisy steps (authors: 0.6).

    Returns:
        (K,) weights.

    Example:
        >>> step_weights(3, 0.5).tolist()
        [0.25, 0.5, 1.0]
    """
    if num_steps < 1:
        raise ValueError(f"a chain needs at least one step, got {num_steps}")
    if gamma < 0:
        raise ValueError(f"step-weight gamma must be >= 0, got {gamma}")
    k = torch.arange(num_steps, device=device, dtype=torch.float64)
    return (gamma ** (num_steps - 1 - k)).to(dtype)


def _reduce_steps(values: Tensor, reduction: StepReduction) -> Tensor:
    if reduction == "sum":
        return values.sum(-1)
    if reduction == "mean":
        return values.mean(-1)
    raise ValueError(f"unknown step reduction {reduction!r}; choose one of {STEP_REDUCTIONS}")


def policy_loss(
    log_probs: Tensor,
    advantages: Tensor,
    weights: Tensor,
    old_log_probs: Tensor | None = None,
    clip_ratio: float | None = None,
    step_reduction: StepReduction = "sum",
) -> Tensor:
    """Step-weighted, advantage-weighted log-likelihood objective over stored chains.

    Without `old_log_probs` this is the paper's single-update objective
    L_RL = -mean_{b,g}(A_bg * sum_k w_k log pi(x_{k+1} | x_k, c)).
    With `old_log_probs` each step uses the PPO surrogate min(rho_k A, clip(rho_k, 1 +- e) A)
    with rho_k = exp(log pi - log pi_old) in place of A log pi (e = `clip_ratio`; no clip when
    None). At rho = 1 (the first update on a fresh group) its gradient equals the plain one.

    Args:
        log_probs: (B, G, K) per-step log-probabilities under the current policy (with grad).
        advantages: (B, G) group-normalised advantages (no grad).
        weights: (K,) step weights.
        old_log_probs: (B, G, K) per-step log-probabilities at rollout time, or None.
        clip_ratio: PPO epsilon, or None for the unclipped ratio.
        step_reduction: "sum" over steps (the paper's formula) or "mean" (the authors' code,
            1 / K of it).

    Returns:
        () loss.
    """
    if log_probs.dim() != 3 or log_probs.shape[:2] != advantages.shape or log_probs.shape[2] != weights.shape[0]:
        raise ValueError(
            f"policy_loss shapes disagree: log_probs {tuple(log_probs.shape)} (B, G, K), "
            f"advantages {tuple(advantages.shape)} (B, G), weights {tuple(weights.shape)} (K,)"
        )
    adv = advantages.detach().unsqueeze(-1).to(log_probs.dtype)  # (B, G, 1)
    w = weights.to(log_probs)
    if old_log_probs is None:
        per_step = adv * log_probs
    else:
        ratio = torch.exp(log_probs - old_log_probs.detach())
        per_step = ratio * adv
        if clip_ratio is not None:
            per_step = torch.minimum(per_step, ratio.clamp(1.0 - clip_ratio, 1.0 + clip_ratio) * adv)
    return -_reduce_steps(per_step * w, step_reduction).mean()


def bc_loss(teacher_log_probs: Tensor, step_reduction: StepReduction = "sum") -> Tensor:
    """Behaviour cloning on chains the frozen reference sampled: -mean log pi_theta(chain).

    The chain's log-probability is reduced over steps like the policy term (unweighted), so
    lambda_BC keeps the authors' ratio between the two terms under either reduction.

    Args:
        teacher_log_probs: (B, K) per-step log-probabilities of the reference chains under the
            current policy (with grad).
        step_reduction: "sum" or "mean" over the K steps.

    Returns:
        () loss.
    """
    if teacher_log_probs.dim() != 2:
        raise ValueError(f"bc_loss expects (B, K) per-step log-probs, got shape {tuple(teacher_log_probs.shape)}")
    return -_reduce_steps(teacher_log_probs, step_reduction).mean()


def kl_penalty(
    log_probs: Tensor, ref_log_probs: Tensor, weights: Tensor | None = None, step_reduction: StepReduction = "sum"
) -> Tensor:
    """KL(pi_theta || pi_ref) on the policy's own samples, per step, with the k3 estimator.

    k3 = exp(l_ref - l) - (l_ref - l) - 1 >= 0, unbiased for the KL of samples drawn from pi_theta
    and low-variance (Schulman, "Approximating KL divergence", 2020).

    Args:
        log_probs: (B, G, K) current-policy per-step log-probs of the stored chains (with grad).
        ref_log_probs: (B, G, K) the frozen reference's per-step log-probs of the same chains.
        weights: optional (K,) step weights (the policy term's).
        step_reduction: "sum" or "mean" over steps.

    Returns:
        () mean KL estimate.
    """
    d = ref_log_probs.detach() - log_probs
    k3 = torch.exp(d) - d - 1.0
    if weights is not None:
        k3 = k3 * weights.to(k3)
    return _reduce_steps(k3, step_reduction).mean()


def advantage_statistics(advantages: Tensor, rewards: Tensor, eps: float = 1e-8) -> dict[str, Tensor]:
    """Diagnostics of a batch of groups (all detached scalars).

    Returns:
        mean / std / min / max of the advantages, and `degenerate_groups`: the fraction of
        groups whose rewards are all equal (they carry no learning signal).
    """
    a = advantages.detach().float()
    spread = rewards.detach().float().amax(1) - rewards.detach().float().amin(1)
    return {
        "mean": a.mean(),
        "std": a.std() if a.numel() > 1 else a.new_zeros(()),
        "min": a.min(),
        "max": a.max(),
        "degenerate_groups": (spread <= eps).float().mean(),
    }


def motion_flags(trajectories: Tensor, reverse_tol_m: float = 0.25, stop_distance_m: float = 1.0) -> dict[str, Tensor]:
    """Reward-hacking symptoms of planned trajectories: reversing and stopping.

    A pose step reverses when its displacement along the previous pose's heading is below
    -`reverse_tol_m` (the t0 pose is the origin, heading 0); a trajectory stops when its last
    pose is within `stop_distance_m` of the origin (4 s at under 0.25 m/s with the defaults).

    Args:
        trajectories: (..., H, 3) poses in the t0 rear-axle frame, metres / radians.

    Returns:
        {"reverse": (...) bool, "stop": (...) bool}.
    """
    poses = trajectories.float()
    prev = torch.cat([torch.zeros_like(poses[..., :1, :]), poses[..., :-1, :]], -2)
    d = poses[..., :2] - prev[..., :2]
    forward = d[..., 0] * torch.cos(prev[..., 2]) + d[..., 1] * torch.sin(prev[..., 2])
    return {
        "reverse": (forward < -reverse_tol_m).any(-1),
        "stop": poses[..., -1, :2].norm(dim=-1) < stop_distance_m,
    }
