"""DiffusionPlanner: encoders + denoiser + schedule + sampler + guidance + regularisers, and the one denoising loop.

FeaXDrive's trajectory-centric planner (`shared/specs/feaxdrive.md` sections 1-3, 5): every step
predicts x0_hat (directly, or derived from eps_hat), clamps it to [-1, 1], optionally guides it
in metres on the last K steps, and hands it to the sampler, which re-derives eps from it. The
same loop serves `sample` (evaluation), `rollout` (GRPO: the stored chain with per-step
log-probs) and `chain_log_prob` (the log-probability of a given chain under the current weights).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, fields
from typing import Any, Iterable, Sequence, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from feax.data.normalizer import NormalizationSource, TrajectoryNormalizer
from feax.denoisers.base import Denoiser
from feax.diffusion.parameterisation import Parameterisation, split_prediction
from feax.diffusion.schedules import NoiseSchedule, ScheduleName
from feax.encoders.base import SceneEncoder
from feax.encoders.ego import EGO_DIM, ego_status_features
from feax.guidance.base import GuidanceContext, GuidanceOperator
from feax.guidance.update import GuidanceSchedule, guide_at_step, is_guided
from feax.regularisers.base import Regulariser
from feax.samplers.base import Sampler
from feax.samplers.ddim import DDIMSampler
from feax.types import NUM_POSES, SceneBatch


@dataclass
class Rollout:
    """A batch of sampled chains, stored for policy-gradient training.

    Shapes use B scenes, G chains per scene, K = len(timesteps) reverse steps.

    Attributes:
        chain: (B, G, K + 1, H, 3) normalised states x_{t_0} = x_T, ..., x_{t_K} = the final sample.
        x0_preds: (B, G, K, H, 3) the (clamped, possibly guided) x0 estimate each step used, normalised.
        log_probs: (B, G, K) log pi(chain[k + 1] | chain[k], c) under the sampler's Gaussian, or
            zeros for deterministic steps.
        trajectories: (B, G, H, 3) the final sample in metres / radians (t0 rear-axle frame).
        timesteps: the K timesteps t_0 > ... > t_{K-1} (the step k moves t_k to t_{k+1}, -1 = clean).
        eta: DDIM stochasticity the chain was drawn with.
    """

    chain: Tensor
    x0_preds: Tensor
    log_probs: Tensor
    trajectories: Tensor
    timesteps: list[int]
    eta: float


class DiffusionPlanner(nn.Module):
    """The trajectory diffusion planner.

    Args:
        denoiser: the network (x_t, t, tokens, ego) -> x0_hat or eps_hat.
        encoders: scene encoders whose tokens are concatenated (each projected to the denoiser's
            `token_dim` when widths differ). Empty: the denoiser sees no scene tokens.
        sampler: reverse-step algorithm; default `DDIMSampler()` (deterministic).
        guidance: operators whose weighted costs guide x0 during sampling (metres).
        regularisers: training losses on the de-normalised, clamped x0_hat (metres, fp32).
        parameterisation: "x0" (trajectory-centric, the paper's) or "eps" (noise-centric baseline).
        schedule: noise schedule, "cosine" (paper) or "linear".
        num_train_timesteps: T_train (paper 100).
        inference_timesteps: the reverse steps, descending; the last step goes to the clean end
            (paper: 80, 60, 40, 20, 0).
        normalization: "navsim" (paper constants), "explicit" (ranges below) or "datamodule"
            (train-split stats at fit start, then stored in the checkpoint).
        x_range, y_range, heading_range: (low, high) for normalization "explicit".
        clamp_x0: clamp x0_hat to [-1, 1] at every step and before regularisers (paper: yes).
        regularise_below_t: regularisers act only on samples with t below this, scaled by their
            share; None (default): every timestep, the paper's form (docs/planner.md).
        guidance_schedule: when and how far guidance moves x0 (`feax.guidance.update.GuidanceSchedule`;
            default: the paper's last K = 3 of 5 steps, step 0.05 j / K, heading scale 0.1).
        ego_velocity_scale, ego_acceleration_scale, ego_position_scale: scales of the ego-status
            features (m/s, m/s^2, m).
        ego_acceleration_range: (low, high) m/s^2 the t0 longitudinal acceleration is clamped to
            in the ego-status features (training and sampling alike), e.g. the generated experts'
            range; None (default) leaves it unclamped.
    """

    def __init__(
        self,
        denoiser: Denoiser,
        encoders: list[SceneEncoder] | None = None,
        sampler: Sampler | None = None,
        guidance: list[GuidanceOperator] | None = None,
        regularisers: list[Regulariser] | None = None,
        parameterisation: Parameterisation = "x0",
        schedule: ScheduleName = "cosine",
        num_train_timesteps: int = 100,
        inference_timesteps: list[int] = [80, 60, 40, 20, 0],  # noqa: B006 (jsonargparse shows literal defaults)
        normalization: NormalizationSource = "navsim",
        x_range: tuple[float, float] | None = None,
        y_range: tuple[float, float] | None = None,
        heading_range: tuple[float, float] | None = None,
        clamp_x0: bool = True,
        regularise_below_t: int | None = None,
        guidance_schedule: GuidanceSchedule | None = None,
        ego_velocity_scale: float = 10.0,
        ego_acceleration_scale: float = 3.0,
        ego_position_scale: float = 20.0,
        ego_acceleration_range: tuple[float, float] | None = None,
    ) -> None:
        super().__init__()
        if parameterisation not in ("x0", "eps"):
            raise ValueError(f"unknown parameterisation {parameterisation!r}; choose 'x0' or 'eps'")
        ts = [int(t) for t in inference_timesteps]
        if not ts or any(a <= b for a, b in zip(ts, ts[1:])) or ts[-1] < 0 or ts[0] >= num_train_timesteps:
            raise ValueError(
                f"inference_timesteps must be strictly descending within [0, {num_train_timesteps - 1}], got {inference_timesteps}"
            )
        guidance_schedule = GuidanceSchedule() if guidance_schedule is None else guidance_schedule
        if guidance_schedule.num_guided_steps > len(ts):
            raise ValueError(
                f"guidance_schedule.num_guided_steps is {guidance_schedule.num_guided_steps} but there are only {len(ts)} inference steps"
            )
        if getattr(denoiser, "ego_dim", EGO_DIM) != EGO_DIM:
            raise ValueError(
                f"the denoiser's ego_dim is {denoiser.ego_dim} but the planner's ego-status vector has {EGO_DIM} features"
            )
        self.denoiser = denoiser
        self.encoders = nn.ModuleList(encoders or [])
        token_dim = int(denoiser.token_dim)
        self.token_projections = nn.ModuleList(
            nn.Identity() if e.out_dim == token_dim else nn.Linear(e.out_dim, token_dim) for e in encoders or []
        )
        self.sampler = sampler if sampler is not None else DDIMSampler()
        self.guidance = nn.ModuleList(guidance or [])
        self.regularisers = nn.ModuleList(regularisers or [])
        self.parameterisation = parameterisation
        self.schedule = NoiseSchedule(schedule, num_train_timesteps)
        self.inference_timesteps = ts
        self.normalizer = TrajectoryNormalizer(normalization, x_range, y_range, heading_range)
        for reg in regularisers or []:
            reg.bind_normalizer(self.normalizer)  # e.g. the curvature regulariser's bf16 path
        self.clamp_x0 = clamp_x0
        self.regularise_below_t = None if regularise_below_t is None else int(regularise_below_t)
        if self.regularise_below_t is not None and not 0 < self.regularise_below_t <= num_train_timesteps:
            raise ValueError(f"regularise_below_t must be in 1..{num_train_timesteps}, got {regularise_below_t}")
        self.guidance_schedule = guidance_schedule
        self.ego_scales = (ego_velocity_scale, ego_acceleration_scale, ego_position_scale)
        if ego_acceleration_range is not None and not float(ego_acceleration_range[0]) < float(
            ego_acceleration_range[1]
        ):
            raise ValueError(f"ego_acceleration_range needs low < high, got {ego_acceleration_range}")
        self.ego_acceleration_range = (
            None
            if ego_acceleration_range is None
            else (float(ego_acceleration_range[0]), float(ego_acceleration_range[1]))
        )
        self.horizon = NUM_POSES

    # ------------------------------------------------------------------------------ conditioning
    def ego_features(self, batch: SceneBatch) -> Tensor:
        """(B, 20) ego-status vector (see `feax.encoders.ego.ego_status_features`)."""
        return ego_status_features(batch, *self.ego_scales, acceleration_range=self.ego_acceleration_range)

    def encode(self, batch: SceneBatch) -> tuple[Tensor, Tensor | None]:
        """Scene tokens of all encoders, concatenated.

        Returns:
            tokens (B, S, C) with C = the denoiser's token_dim, and mask (B, S) bool or None (all real).
        """
        B = batch.batch_size
        dev = batch.device
        token_dim = self.denoiser.token_dim
        if len(self.encoders) == 0:
            return torch.zeros(B, 1, token_dim, device=dev), torch.zeros(B, 1, dtype=torch.bool, device=dev)
        toks, masks, any_mask = [], [], False
        for enc, proj in zip(cast(Iterable[SceneEncoder], self.encoders), self.token_projections):
            tk = proj(enc(batch))  # (B, S_i, C)
            m = enc.token_mask(batch)
            any_mask = any_mask or m is not None
            toks.append(tk)
            masks.append(m if m is not None else torch.ones(tk.shape[:2], dtype=torch.bool, device=tk.device))
        return torch.cat(toks, 1), (torch.cat(masks, 1) if any_mask else None)

    def predict(
        self, x_t: Tensor, t: Tensor, tokens: Tensor, ego: Tensor, mask: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """One network call and both derived estimates.

        Args:
            x_t: (N, H, 3) normalised states; t: (N,) timesteps; tokens (N, S, C); ego (N, E); mask (N, S).

        Returns:
            (output, x0_hat, eps_hat), each (N, H, 3); x0_hat is unclamped.
        """
        out = self.denoiser(x_t, t, tokens, ego, mask)
        x0, eps = split_prediction(out.float(), x_t.float(), self.schedule.abar(t), self.parameterisation)
        return out, x0, eps

    # ------------------------------------------------------------------------------ training
    def loss(self, batch: SceneBatch, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Training loss on a batch of expert futures.

        Draws t ~ U{0..T-1} and eps ~ N(0, I) per scene, and regresses x0 (or eps) in normalised
        space; regularisers see the de-normalised, clamped x0_hat in metres, in fp32.

        Returns:
            {"loss": total, "loss/x0" or "loss/eps": the MSE, "loss/<RegulariserClass>": each
            unweighted regulariser}.
        """
        x0 = self.normalizer.normalize(batch.expert_future.float())  # (B, H, 3)
        B = x0.shape[0]
        t = self.schedule.sample_timesteps(B, device=x0.device, generator=generator)
        noise = torch.randn(x0.shape, device=x0.device, dtype=x0.dtype, generator=generator)
        x_t = self.schedule.add_noise(x0, noise, t)
        tokens, mask = self.encode(batch)
        out, x0_hat, _ = self.predict(x_t, t, tokens, self.ego_features(batch), mask)
        target = x0 if self.parameterisation == "x0" else noise
        main = F.mse_loss(out.float(), target)
        terms = {f"loss/{self.parameterisation}": main}
        total = main
        if len(self.regularisers):
            with torch.autocast(device_type=x0.device.type, enabled=False):
                x0_m = self.normalizer.denormalize(self._clamp(x0_hat.float()))
                reg_batch, share = batch, 1.0
                if self.regularise_below_t is not None:
                    keep = torch.nonzero(t < self.regularise_below_t).flatten()
                    x0_m, reg_batch, share = x0_m[keep], batch.select(keep), len(keep) / B
                for reg in cast(Sequence[Regulariser], self.regularisers):
                    value = reg(x0_m, reg_batch) if len(x0_m) else x0_m.sum()
                    terms[f"loss/{type(reg).__name__}"] = value
                    total = total + reg.weight * (share * value)
        terms["loss"] = total
        return terms

    def _clamp(self, x: Tensor) -> Tensor:
        return x.clamp(-1.0, 1.0) if self.clamp_x0 else x

    # ------------------------------------------------------------------------------ sampling
    def initial_noise(self, batch: SceneBatch, num_samples: int = 1, seed: int = 0) -> Tensor:
        """x_T drawn per scene from a generator seeded by (seed, scene token).

        The noise of a scene depends only on its token and `seed`, not on its batch or process, so
        evaluation gives the same samples however the data is batched or sharded.

        Returns:
            (B, G, H, 3) standard normal noise on the batch's device.
        """
        return self._seeded_noise(batch, num_samples, seed, steps=False)[0]

    def chain_noise(self, batch: SceneBatch, num_samples: int = 1, seed: int = 0) -> tuple[Tensor, Tensor]:
        """x_T and the noise of every stochastic step, drawn per scene like `initial_noise`.

        x_T is drawn first from the scene's generator, so it equals `initial_noise`; a stochastic
        evaluation then does not depend on batching either.

        Returns:
            (B, G, H, 3) x_T and (B, G, K, H, 3) step noise (K inference steps), standard normal.
        """
        x_T, steps = self._seeded_noise(batch, num_samples, seed, steps=True)
        assert steps is not None  # asked for
        return x_T, steps

    def _seeded_noise(
        self, batch: SceneBatch, num_samples: int, seed: int, steps: bool
    ) -> tuple[Tensor, Tensor | None]:
        K = len(self.inference_timesteps)
        xs, ns = [], []
        for tok in batch.tokens:
            g = torch.Generator().manual_seed((zlib.crc32(tok.encode()) * 1_000_003 + int(seed)) % (2**63))
            xs.append(torch.randn(num_samples, self.horizon, 3, generator=g))
            if steps:
                ns.append(torch.randn(num_samples, K, self.horizon, 3, generator=g))
        return torch.stack(xs).to(batch.device), (torch.stack(ns).to(batch.device) if steps else None)

    def _loop(
        self,
        batch: SceneBatch,
        num_samples: int,
        *,
        noise: Tensor | None,
        generator: torch.Generator | None,
        eta: float | None,
        guide: bool,
        chain: Tensor | None = None,
        record: bool = False,
        step_noise: Tensor | None = None,
        sigma_min: float | None = None,
        noise_clip: float | None = None,
    ) -> dict[str, Tensor]:
        """The one denoising loop (rows are scene-major: row b * G + g is sample g of scene b).

        Guidance differentiates the operators' costs, which torch's inference mode forbids
        (Lightning evaluates under it by default): a guided loop then leaves inference mode and
        works on ordinary copies of its inputs, so `sample`, `rollout` and `chain_log_prob` all
        guide under ``Trainer(inference_mode=True)``.
        """
        guided = guide and is_guided(cast(Sequence[GuidanceOperator], list(self.guidance)), self.guidance_schedule)
        if guided and torch.is_inference_mode_enabled():
            with torch.inference_mode(False):
                return self._loop(
                    _ordinary_copy(batch),
                    num_samples,
                    noise=None if noise is None else noise.clone(),
                    generator=generator,
                    eta=eta,
                    guide=guide,
                    chain=None if chain is None else chain.clone(),
                    record=record,
                    step_noise=None if step_noise is None else step_noise.clone(),
                    sigma_min=sigma_min,
                    noise_clip=noise_clip,
                )
        B, G = batch.batch_size, num_samples
        K = len(self.inference_timesteps)
        if step_noise is not None and step_noise.shape != (B, G, K, self.horizon, 3):
            raise ValueError(f"step_noise must have shape {(B, G, K, self.horizon, 3)}, got {tuple(step_noise.shape)}")
        # per-call sampler settings, passed only when set (samplers without them keep working)
        overrides = {k: v for k, v in (("sigma_min", sigma_min), ("noise_clip", noise_clip)) if v is not None}
        dev = batch.device
        tokens, mask = self.encode(batch)
        ego = self.ego_features(batch)
        tokens = tokens.repeat_interleave(G, 0)  # (B*G, S, C)
        mask = None if mask is None else mask.repeat_interleave(G, 0)
        ego = ego.repeat_interleave(G, 0)
        if chain is not None:
            x = chain[:, :, 0].reshape(B * G, self.horizon, 3)
        elif noise is not None:
            if noise.shape != (B, G, self.horizon, 3):
                raise ValueError(f"noise must have shape {(B, G, self.horizon, 3)}, got {tuple(noise.shape)}")
            x = noise.reshape(B * G, self.horizon, 3).to(dev, torch.float32)
        else:
            x = torch.randn(B * G, self.horizon, 3, device=dev, generator=generator)
        context = None
        if guided:
            context = GuidanceContext(batch=batch, scene_index=torch.arange(B, device=dev).repeat_interleave(G))
        abar = self.schedule.alphas_cumprod
        states, x0s, log_probs = [x], [], []
        ts = self.inference_timesteps
        for k, t in enumerate(ts):
            t_prev = ts[k + 1] if k + 1 < len(ts) else -1
            t_vec = torch.full((B * G,), t, device=dev, dtype=torch.long)
            _, x0, _ = self.predict(x, t_vec, tokens, ego, mask)
            x0 = self._clamp(x0)
            if context is not None:
                x0 = x0 + self.guidance_delta(x0, context, k, len(ts))
            prev = None if chain is None else chain[:, :, k + 1].reshape(B * G, self.horizon, 3)
            noise_k = (
                None if step_noise is None else step_noise[:, :, k].reshape(B * G, self.horizon, 3).to(dev, x.dtype)
            )
            step = self.sampler.step(x, x0, t, t_prev, abar, generator, eta=eta, prev=prev, noise=noise_k, **overrides)
            x = step.prev
            if record or chain is not None:
                states.append(x)
                x0s.append(x0)
                log_probs.append(step.log_prob if step.log_prob is not None else torch.zeros(B * G, device=dev))
        out: dict[str, Tensor] = {"final": x.reshape(B, G, self.horizon, 3)}
        if record or chain is not None:
            out["chain"] = torch.stack(states, 1).reshape(B, G, len(ts) + 1, self.horizon, 3)
            out["x0_preds"] = torch.stack(x0s, 1).reshape(B, G, len(ts), self.horizon, 3)
            out["log_probs"] = torch.stack(log_probs, 1).reshape(B, G, len(ts))
        return out

    def guidance_delta(self, x0: Tensor, context: GuidanceContext, step: int, num_steps: int) -> Tensor:
        """The FeaXDrive guidance correction of a normalised x0 estimate (feaxdrive.md section 5).

        The operators see x0 in metres (`feax.guidance.update.guide` de-normalises it through the
        planner's normaliser and differentiates w.r.t. the normalised x0). The correction is
        returned as a detached delta, so gradients through the loop (GRPO log-probs) treat
        guidance as a fixed correction of the network's estimate.

        Args:
            x0: (N, H, 3) clamped normalised estimate.
            context: scenes, row -> scene index and the per-call cache.
            step, num_steps: the sampler step (0-based) of a chain of num_steps; each schedule
                (the planner's, an operator's own) maps it to its guided step j or to none.

        Returns:
            (N, H, 3) delta to add to x0 (zero where no operator acts at this step).
        """
        ops = cast(Sequence[GuidanceOperator], list(self.guidance))
        guided = guide_at_step(x0, ops, context, step, num_steps, self.guidance_schedule, self.normalizer.denormalize)
        return (guided - x0.detach()).to(x0.dtype)

    @torch.no_grad()
    def sample(
        self,
        batch: SceneBatch,
        num_samples: int = 1,
        *,
        generator: torch.Generator | None = None,
        noise: Tensor | None = None,
        eta: float | None = None,
        guidance: bool = True,
        step_noise: Tensor | None = None,
        sigma_min: float | None = None,
        noise_clip: float | None = None,
    ) -> Tensor:
        """Plan trajectories.

        Args:
            batch: B scenes.
            num_samples: G samples per scene.
            generator: source of x_T (when `noise` is None) and of stochastic steps (when
                `step_noise` is None).
            noise: (B, G, H, 3) explicit x_T (e.g. `initial_noise`).
            eta: sampler stochasticity override (DDIM: 0 deterministic).
            guidance: apply the guidance operators on the steps `guidance_schedule` selects.
            step_noise: (B, G, K, H, 3) explicit standard normal noise of the K stochastic steps
                (e.g. `chain_noise`); ignored by deterministic steps.
            sigma_min, noise_clip: per-call sigma floor and noise clip of stochastic steps
                (`DDIMSampler.step`; None: the sampler's own). The authors evaluate with 1e-4 / 1.

        Returns:
            (B, G, H, 3) poses (x, y, heading) in metres / radians, t0 rear-axle frame.
        """
        final = self._loop(
            batch,
            num_samples,
            noise=noise,
            generator=generator,
            eta=eta,
            guide=guidance,
            step_noise=step_noise,
            sigma_min=sigma_min,
            noise_clip=noise_clip,
        )["final"]
        return self.normalizer.denormalize(self._clamp(final))

    @torch.no_grad()
    def rollout(
        self,
        batch: SceneBatch,
        num_samples: int,
        eta: float = 1.0,
        generator: torch.Generator | None = None,
        *,
        noise: Tensor | None = None,
        guidance: bool = False,
    ) -> Rollout:
        """Sample G stochastic chains per scene and store everything GRPO needs (no gradients).

        Args:
            batch: B scenes.
            num_samples: G chains per scene.
            eta: DDIM stochasticity of the policy (paper 1.0).
            generator: noise source (x_T and every step).
            noise: optional (B, G, H, 3) x_T.
            guidance: apply guidance inside the chain (off for the paper's GRPO).

        Returns:
            a `Rollout`; its `log_probs` equal `chain_log_prob(batch, rollout.chain, eta)` under
            unchanged weights.
        """
        out = self._loop(batch, num_samples, noise=noise, generator=generator, eta=eta, guide=guidance, record=True)
        return Rollout(
            chain=out["chain"],
            x0_preds=out["x0_preds"],
            log_probs=out["log_probs"],
            trajectories=self.normalizer.denormalize(self._clamp(out["final"])),
            timesteps=list(self.inference_timesteps),
            eta=float(eta),
        )

    def chain_log_prob(self, batch: SceneBatch, chain: Tensor, eta: float = 1.0, *, guidance: bool = False) -> Tensor:
        """Log-probability of every transition of stored chains under the current weights (with gradients).

        Args:
            batch: the B scenes the chains were drawn for.
            chain: (B, G, K + 1, H, 3) normalised states, as in `Rollout.chain` (from this policy or
                from a frozen teacher: the BC term).
            eta: DDIM stochasticity of the policy the density is evaluated under.
            guidance: re-apply guidance (as a fixed correction) as the sampling did.

        Returns:
            (B, G, K) per-step log pi(chain[:, :, k + 1] | chain[:, :, k], c); weight and sum over
            k for the GRPO objective.
        """
        B, G = chain.shape[:2]
        if chain.shape[2] != len(self.inference_timesteps) + 1:
            raise ValueError(
                f"chain has {chain.shape[2]} states but the planner takes {len(self.inference_timesteps)} steps (needs K + 1)"
            )
        return self._loop(batch, G, noise=None, generator=None, eta=eta, guide=guidance, chain=chain)["log_probs"]

    def fit_normalizer(self, stats: object) -> None:
        """Take the datamodule's train-split ranges (normalization "datamodule"; others ignore it)."""
        self.normalizer.fit_stats(stats)


def _ordinary_copy(batch: SceneBatch) -> SceneBatch:
    """Clone every tensor of a batch (turns inference-mode tensors into ordinary ones)."""
    changes: dict[str, Any] = {}
    for f in fields(batch):
        v = getattr(batch, f.name)
        if isinstance(v, Tensor):
            changes[f.name] = v.clone()
        elif isinstance(v, dict):
            changes[f.name] = {k: x.clone() for k, x in v.items()}
    return batch.replace(**changes)
