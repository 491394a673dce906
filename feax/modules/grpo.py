"""GRPOModule: feasibility-aware GRPO post-training of the IL planner (FeaXDrive section 4.4).

Per batch of B scenes: G stochastic DDIM chains per scene from the current policy (stored),
rewards from the configured `Reward`s (summed with their weights), group-normalised advantages,
the step-weighted log-likelihood objective over the stored chains, plus a behaviour-cloning
term on chains the frozen IL reference samples (`shared/specs/feaxdrive.md` section 6; the
maths is `feax.grpo`). Evaluation (validate / test / predict) is the ILModule's, so
`feax test` prints the same table for an IL and a GRPO checkpoint.
"""

from __future__ import annotations

import copy
import glob
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Literal, cast

import torch
from torch import Tensor, nn

from feax.geometry.curvature import curvature_profile
from feax.grpo import (
    StepReduction,
    advantage_statistics,
    bc_loss,
    group_advantages,
    kl_penalty,
    motion_flags,
    policy_loss,
    step_weights,
)
from feax.io import load_checkpoint
from feax.modules.il import ILModule, _under_cli
from feax.planner import DiffusionPlanner, Rollout
from feax.rewards.base import Reward
from feax.types import SceneBatch


@dataclass
class Group:
    """One batch's rollouts and their rewards (no gradients).

    Attributes:
        rollout: the policy's stored chains, (B, G, K + 1, H, 3) and (B, G, K) log-probs.
        rewards: reward class name -> (B, G) unweighted reward.
        total: (B, G) weighted sum of the rewards.
        advantages: (B, G) group-normalised advantages.
        timing: seconds spent in "rollout" and "reward".
    """

    rollout: Rollout
    rewards: dict[str, Tensor]
    total: Tensor
    advantages: Tensor
    timing: dict[str, float]


class GRPOModule(ILModule):
    """GRPO post-training stage of FeaXDrive (FA-GRPO with a feasibility reward, GRPO without).

    The policy and the frozen reference both start from the IL checkpoint's planner weights
    (the EMA copy when the IL run kept one). The checkpoint is read when fitting starts, unless
    the fit resumes from a GRPO checkpoint (which holds both).

    Args:
        planner: the planner architecture; it must match the IL run's (same YAML block).
        il_checkpoint: path of the IL checkpoint (``feax fit --config configs/il.yaml`` writes
            ``runs/il/version_N/checkpoints/last.ckpt``); a glob pattern picks the newest match
            (the default: the latest IL run's last.ckpt). None starts from `planner` as built.
        il_weights: which IL weights to take: "auto" (EMA when present), "ema" or "raw".
        rewards: rewards summed with their `weight`s into r (e.g. PDMSReward +
            CurvatureFeasibilityReward for FA-GRPO).
        group_size: G chains per scene (paper 8).
        eta: DDIM stochasticity of the policy (paper 1.0). The chains' other sampling settings
            (std floors, noise clip, log-density clamp) are the planner's sampler's own
            (``planner.init_args.sampler.init_args``; DDIMSampler's defaults are the paper's).
        step_gamma: step weights w_k = step_gamma^(K - 1 - k) (paper 0.6).
        step_reduction: "sum" over steps (the paper's formula) or "mean" (the authors' code); the
            BC term uses the same reduction.
        bc_weight: lambda_BC (paper 0.1; 1.0 stops reversing-at-the-end reward hacking).
        bc_samples: reference chains per scene for the BC term.
        kl_weight: weight of a KL(pi || pi_ref) penalty on the policy's chains (0: off, paper).
        clip_ratio: PPO epsilon; with it (or with `updates_per_group` > 1) each step uses the
            ratio surrogate against the rollout-time log-probs. None: the paper's plain objective.
        updates_per_group: optimiser updates per sampled group (paper 1).
        advantage_eps: guard of the advantage denominator (paper 1e-8).
        advantage_clip_quantiles: optional (low, high) batch quantiles to clamp advantages to.
        rollout_guidance: apply the planner's guidance operators (e.g. DrivableAreaGuidance)
            inside the GRPO chains and their log-probs (as a fixed correction of x0). Off in the
            paper's GRPO: the policy is trained on its own unguided chains, and guidance is an
            inference-time operator (`eval_guidance`).
        gradient_clip_val: max gradient norm per update (None: no clipping). GRPO optimises
            manually, so set this here, not on the Trainer.
        lr, weight_decay, betas, warmup_steps, min_lr_ratio: AdamW + cosine (paper: 1e-5, no warmup).
        eval_num_samples, eval_seed, eval_guidance, eval_eta, eval_sigma_min, eval_noise_clip:
            evaluation, as the ILModule (the policy's sampling floors above do not apply to it
            when eval_sigma_min / eval_noise_clip are set).
    """

    def __init__(
        self,
        planner: DiffusionPlanner,
        il_checkpoint: str | None = "runs/il/version_*/checkpoints/last.ckpt",
        il_weights: Literal["auto", "ema", "raw"] = "auto",
        rewards: list[Reward] | None = None,
        group_size: int = 8,
        eta: float = 1.0,
        step_gamma: float = 0.6,
        step_reduction: StepReduction = "sum",
        bc_weight: float = 0.1,
        bc_samples: int = 1,
        kl_weight: float = 0.0,
        clip_ratio: float | None = None,
        updates_per_group: int = 1,
        advantage_eps: float = 1e-8,
        advantage_clip_quantiles: tuple[float, float] | None = None,
        rollout_guidance: bool = False,
        gradient_clip_val: float | None = 1.0,
        lr: float = 1e-5,
        weight_decay: float = 1e-4,
        betas: tuple[float, float] = (0.9, 0.95),
        warmup_steps: int = 0,
        min_lr_ratio: float = 0.0,
        eval_num_samples: int = 1,
        eval_seed: int = 0,
        eval_guidance: bool = True,
        eval_eta: float | None = None,
        eval_sigma_min: float | None = None,
        eval_noise_clip: float | None = None,
    ) -> None:
        super().__init__(
            planner,
            lr=lr,
            weight_decay=weight_decay,
            betas=betas,
            warmup_steps=warmup_steps,
            min_lr_ratio=min_lr_ratio,
            ema_decay=None,
            eval_num_samples=eval_num_samples,
            eval_seed=eval_seed,
            eval_guidance=eval_guidance,
            eval_eta=eval_eta,
            eval_sigma_min=eval_sigma_min,
            eval_noise_clip=eval_noise_clip,
        )
        self.save_hyperparameters(ignore=[] if _under_cli() else ["planner", "rewards"], logger=False)
        if group_size < 2:
            raise ValueError(
                f"GRPOModule group_size must be >= 2 (advantages are relative within a group), got {group_size}"
            )
        if not eta > 0:
            raise ValueError(f"GRPOModule eta must be > 0: a deterministic chain has no log-probability (got {eta})")
        if updates_per_group < 1:
            raise ValueError(f"GRPOModule updates_per_group must be >= 1, got {updates_per_group}")
        if il_weights not in ("auto", "ema", "raw"):
            raise ValueError(f"GRPOModule il_weights must be 'auto', 'ema' or 'raw', got {il_weights!r}")
        if not rewards:
            raise ValueError(
                "GRPOModule needs at least one reward (model.init_args.rewards), e.g. class_path: PDMSReward"
            )
        self.automatic_optimization = False
        self.rewards = nn.ModuleList(rewards)
        names = [type(r).__name__ for r in self.rewards]
        if len(set(names)) != len(names):
            raise ValueError(
                f"GRPOModule: each reward class may appear once (their logs are keyed by class name), got {names}"
            )
        self.reference = copy.deepcopy(planner).requires_grad_(False).eval()
        self.il_checkpoint = il_checkpoint
        self.il_weights = il_weights
        self.group_size = int(group_size)
        self.eta = float(eta)
        self.step_gamma = float(step_gamma)
        self.step_reduction = step_reduction
        self.bc_weight = float(bc_weight)
        self.bc_samples = int(bc_samples)
        self.kl_weight = float(kl_weight)
        self.clip_ratio = clip_ratio
        self.updates_per_group = int(updates_per_group)
        self.advantage_eps = float(advantage_eps)
        self.advantage_clip_quantiles: tuple[float, float] | None = None
        if advantage_clip_quantiles is not None:
            lo, hi = advantage_clip_quantiles  # a list when parsed from YAML
            self.advantage_clip_quantiles = (lo, hi)
        self.rollout_guidance = rollout_guidance
        self.gradient_clip_val = gradient_clip_val
        self._restored = False
        self.last_timing: dict[str, float] = {}

    # ------------------------------------------------------------------------------ IL weights
    def load_il_checkpoint(self, path: str | Path) -> None:
        """Copy the IL checkpoint's planner weights into the policy (`on_fit_start` then copies the
        policy into the reference). `path` may be a glob pattern: the newest match is used."""
        p = resolve_checkpoint(path)
        if not p.is_file():
            raise FileNotFoundError(
                f"IL checkpoint {str(p)!r} not found: GRPO post-trains an imitation-learned planner, so run the IL stage "
                f"first (`feax fit --config configs/il.yaml`) or point model.init_args.il_checkpoint at its checkpoint"
            )
        # weights only: loading an IL checkpoint never executes pickled code
        ckpt = load_checkpoint(p)
        state = ckpt.get("state_dict")
        if not isinstance(state, dict):
            raise ValueError(f"IL checkpoint {str(p)!r} has no 'state_dict': is it a Lightning checkpoint of ILModule?")
        raw = {k[len("planner.") :]: v for k, v in state.items() if k.startswith("planner.")}
        ema = {k[len("ema_planner.") :]: v for k, v in state.items() if k.startswith("ema_planner.")}
        if self.il_weights == "ema" and not ema:
            raise ValueError(f"IL checkpoint {str(p)!r} holds no EMA weights (ema_planner.*) but il_weights is 'ema'")
        weights = ema if (self.il_weights == "ema" or (self.il_weights == "auto" and ema)) else raw
        if not weights:
            raise ValueError(f"IL checkpoint {str(p)!r} holds no planner weights (keys 'planner.*')")
        missing, unexpected = _diff_keys(self.planner.state_dict(), weights)
        if missing or unexpected:
            raise ValueError(
                f"IL checkpoint {str(p)!r} does not match model.init_args.planner (use the IL run's planner block): "
                f"missing {missing[:5]}{' ...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}"
            )
        try:
            self.planner.load_state_dict(weights)
        except RuntimeError as exc:
            raise ValueError(
                f"IL checkpoint {str(p)!r} does not match model.init_args.planner: {str(exc).splitlines()[0]}"
            ) from None

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # resuming (or evaluating) a GRPO checkpoint: it holds the policy and the reference
        self._restored = True

    def on_fit_start(self) -> None:
        if not self._restored and self.il_checkpoint is not None:
            self.load_il_checkpoint(self.il_checkpoint)
        super().on_fit_start()  # fits a "datamodule" normaliser the IL checkpoint did not carry
        if not self._restored:
            self.reference.load_state_dict(self.planner.state_dict())

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        # dropout off: the rollout and the re-evaluated log-probs must be the same density
        self.planner.eval()
        self.reference.eval()

    # ------------------------------------------------------------------------------ GRPO step
    @torch.no_grad()
    def collect(self, batch: SceneBatch) -> Group:
        """Sample G chains per scene from the policy, score them, normalise advantages."""
        t0 = time.perf_counter()
        roll = self.planner.rollout(batch, self.group_size, eta=self.eta, guidance=self.rollout_guidance)
        t1 = time.perf_counter()
        rewards: dict[str, Tensor] = {}
        total = torch.zeros(roll.trajectories.shape[:2], device=roll.trajectories.device)
        for rew in self.rewards:
            r = rew(roll.trajectories, batch).to(total)
            if r.shape != total.shape:
                raise ValueError(
                    f"{type(rew).__name__} returned shape {tuple(r.shape)}, expected (B, G) = {tuple(total.shape)}"
                )
            rewards[type(rew).__name__] = r
            total = total + rew.weight * r
        t2 = time.perf_counter()
        adv = group_advantages(total, self.advantage_eps, clip_quantiles=self.advantage_clip_quantiles)
        return Group(roll, rewards, total, adv, {"rollout": t1 - t0, "reward": t2 - t1})

    def compute_loss(self, batch: SceneBatch, group: Group, teacher_chain: Tensor | None = None) -> dict[str, Tensor]:
        """The GRPO objective on a collected group (with gradients w.r.t. the policy).

        Args:
            batch: the B scenes.
            group: from `collect`.
            teacher_chain: (B, bc_samples, K + 1, H, 3) reference chains for the BC term; drawn
                here when None and bc_weight > 0.

        Returns:
            {"loss", "loss/policy", "loss/bc", "loss/kl", "log_prob", ("ratio")}; all but "loss" detached.
        """
        roll = group.rollout
        lp = self.planner.chain_log_prob(batch, roll.chain, self.eta, guidance=self.rollout_guidance)  # (B, G, K)
        w = step_weights(lp.shape[-1], self.step_gamma, device=lp.device, dtype=lp.dtype)
        use_ratio = self.clip_ratio is not None or self.updates_per_group > 1
        rl = policy_loss(
            lp,
            group.advantages,
            w,
            old_log_probs=roll.log_probs if use_ratio else None,
            clip_ratio=self.clip_ratio,
            step_reduction=self.step_reduction,
        )
        total = rl
        terms: dict[str, Tensor] = {"loss/policy": rl.detach(), "log_prob": lp.detach().mean()}
        if use_ratio:
            terms["ratio"] = torch.exp(lp.detach() - roll.log_probs).mean()
        if self.bc_weight > 0:
            if teacher_chain is None:
                teacher_chain = self.teacher_chains(batch)
            tlp = self.planner.chain_log_prob(
                batch, teacher_chain, self.eta, guidance=self.rollout_guidance
            )  # (B, bc_samples, K)
            bc = bc_loss(tlp.flatten(0, 1), self.step_reduction)
            total = total + self.bc_weight * bc
            terms["loss/bc"] = bc.detach()
        if self.kl_weight > 0:
            with torch.no_grad():
                ref_lp = self.reference.chain_log_prob(batch, roll.chain, self.eta, guidance=self.rollout_guidance)
            kl = kl_penalty(lp, ref_lp, w, self.step_reduction)
            total = total + self.kl_weight * kl
            terms["loss/kl"] = kl.detach()
        terms["loss"] = total
        return terms

    @torch.no_grad()
    def teacher_chains(self, batch: SceneBatch) -> Tensor:
        """(B, bc_samples, K + 1, H, 3) stochastic chains of the frozen reference."""
        return self.reference.rollout(batch, self.bc_samples, eta=self.eta, guidance=self.rollout_guidance).chain

    def training_step(self, batch: SceneBatch, batch_idx: int) -> Tensor:
        opt = self.optimizers()
        sched = self.lr_schedulers()
        assert not isinstance(opt, list) and not isinstance(sched, list)  # one of each (configure_optimizers)
        group = self.collect(batch)
        t0 = time.perf_counter()
        teacher = self.teacher_chains(batch) if self.bc_weight > 0 else None
        for _ in range(self.updates_per_group):
            terms = self.compute_loss(batch, group, teacher)
            opt.zero_grad()
            self.manual_backward(terms["loss"])
            if self.gradient_clip_val is not None:
                # Lightning's manual-optimisation pattern; its annotation wants the unwrapped optimizer
                self.clip_gradients(opt, gradient_clip_val=self.gradient_clip_val, gradient_clip_algorithm="norm")  # type: ignore[arg-type]
            opt.step()
        if sched is not None:
            sched.step()
        self.last_timing = {**group.timing, "update": time.perf_counter() - t0}
        self._log_group(batch, group, terms)
        return terms["loss"].detach()

    # ------------------------------------------------------------------------------ logging
    def _log_group(self, batch: SceneBatch, group: Group, terms: dict[str, Tensor]) -> None:
        """Everything that shows reward hacking: per-reward statistics, PDMS subscores of the
        rollouts, reversing / stopping, curvature violations, advantages, the loss terms."""
        B = batch.batch_size
        logs: dict[str, Tensor] = {f"train/{k}": v for k, v in terms.items()}
        logs["train/reward/total/mean"] = group.total.mean()
        logs["train/reward/total/std"] = group.total.std()
        for rew in cast(Iterable[Reward], self.rewards):
            name = type(rew).__name__
            r = group.rewards[name]
            logs[f"train/reward/{name}/mean"] = r.mean()
            logs[f"train/reward/{name}/std"] = r.std()
            for key, value in rew.diagnostics.items():
                logs[f"train/reward/{name}/{key}"] = value.float().mean()
        traj = group.rollout.trajectories
        flags = motion_flags(traj)
        logs["train/rollout/reverse_frac"] = flags["reverse"].float().mean()
        logs["train/rollout/stop_frac"] = flags["stop"].float().mean()
        logs["train/rollout/curvature_violation_rate"] = curvature_profile(traj[..., :2]).violation.float().mean()
        for key, value in advantage_statistics(group.advantages, group.total, self.advantage_eps).items():
            logs[f"train/adv/{key}"] = value
        for key, seconds in self.last_timing.items():
            logs[f"train/time/{key}_s"] = torch.tensor(seconds)
        self.log_dict({k: v.detach().float() for k, v in logs.items()}, batch_size=B, sync_dist=False)
        self.log("train/reward", group.total.mean().detach(), batch_size=B, prog_bar=True, sync_dist=False)


def resolve_checkpoint(path: str | Path) -> Path:
    """`path` itself, or for a glob pattern (``*``, ``?``, ``[``) its most recently modified match
    (the pattern itself when nothing matches, so the caller reports it as missing)."""
    text = str(Path(path).expanduser())
    if not any(c in text for c in "*?["):
        return Path(text)
    matches = [Path(m) for m in glob.glob(text)]
    return max(matches, key=lambda m: m.stat().st_mtime) if matches else Path(text)


def _diff_keys(expected: dict[str, Tensor], given: dict[str, Tensor]) -> tuple[list[str], list[str]]:
    return sorted(set(expected) - set(given)), sorted(set(given) - set(expected))
