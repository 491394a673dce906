"""ILModule: imitation learning of the diffusion planner (FeaXDrive-IL), as a thin LightningModule.

Training minimises `DiffusionPlanner.loss` (x0 / eps MSE + weighted regularisers, each term
logged). Validation and test sample one trajectory per scene from per-token seeded noise (so
results do not depend on batching or the number of processes) and update the PDMS and
feasibility metrics, logged per subscore. AdamW + linear warmup + cosine decay, optional EMA.
"""

from __future__ import annotations

import copy
import math
import zlib
from typing import Any, Iterable, Mapping, cast

import lightning.pytorch as pl
import torch
from torch import Tensor, nn
from torchmetrics import MeanMetric, Metric, MetricCollection

from feax.guidance.base import GuidanceContext, GuidanceOperator
from feax.metrics.displacement import DisplacementError
from feax.metrics.pdms import PlanningScore
from feax.metrics.violations import (
    CurvatureViolationRate,
    DrivableAreaViolationRate,
    FeasibilityByBucket,
    ViolationCountsBySpeed,
)
from feax.planner import DiffusionPlanner
from feax.scoring.pdm import PDMResult
from feax.selectors.base import Selector, select_best
from feax.types import SceneBatch

try:  # the context variable LightningCLI sets while it instantiates the model (private to Lightning)
    from lightning.pytorch.core.mixins.hparams_mixin import _given_hyperparameters
except ImportError:  # pragma: no cover - a future Lightning without it
    _given_hyperparameters = None  # type: ignore[assignment]

# the metric classes moved to feax.metrics; importable from here as before
__all__ = [
    "DisplacementError",
    "ILModule",
    "PlanningScore",
    "ViolationCountsBySpeed",
    "describe_protocol",
    "warmup_cosine",
]


class ILModule(pl.LightningModule):
    """Imitation-learning stage of FeaXDrive.

    Args:
        planner: the diffusion planner (encoders, denoiser, sampler, guidance, regularisers).
        lr: AdamW peak learning rate (paper 1e-4).
        weight_decay: AdamW weight decay (paper 1e-4).
        betas: AdamW betas (paper (0.9, 0.95)).
        warmup_steps: linear warmup steps from 0 to `lr`.
        min_lr_ratio: the cosine decays to `lr * min_lr_ratio` at the last training step.
        ema_decay: when set, an exponential moving average of the planner's weights is kept and
            used for validation, test and prediction (e.g. 0.999).
        eval_num_samples: trajectories sampled per scene at evaluation; metrics score the first.
        eval_seed: seed of the per-token evaluation noise.
        eval_guidance: apply the planner's guidance operators at evaluation.
        eval_eta: sampler stochasticity at evaluation (None: the sampler's own, DDIM 0). With
            eta > 0 the step noise is drawn per scene from (eval_seed, token), like x_T.
        eval_sigma_min: sigma floor of stochastic evaluation steps (None: the sampler's own;
            the authors' evaluation: 1e-4, normalised units).
        eval_noise_clip: clip of the stochastic evaluation noise, in standard deviations (None:
            the sampler's own; the authors' evaluation: 1).
        selector: candidate selection at evaluation (e.g. `ForecastPDMSelector`): the
            `eval_num_samples` samples of a scene are ranked by it and the best is scored
            (and comes first in the plans handed to callbacks); None scores the first sample.
        log_metrics_every: log training losses every this many steps (Lightning's `log_every_n_steps` still applies).
    """

    def __init__(
        self,
        planner: DiffusionPlanner,
        lr: float = 1e-4,
        weight_decay: float = 1e-4,
        betas: tuple[float, float] = (0.9, 0.95),
        warmup_steps: int = 100,
        min_lr_ratio: float = 0.0,
        ema_decay: float | None = None,
        eval_num_samples: int = 1,
        eval_seed: int = 0,
        eval_guidance: bool = True,
        eval_eta: float | None = None,
        eval_sigma_min: float | None = None,
        eval_noise_clip: float | None = None,
        selector: Selector | None = None,
    ) -> None:
        super().__init__()
        # Under LightningCLI the hyperparameters are the parsed config (planner included, as
        # class_path / init_args), so `ILModule.load_from_checkpoint` can rebuild the planner.
        # Built in Python, the planner object itself is not pickled into hparams (its weights are
        # in the state dict anyway).
        self.save_hyperparameters(ignore=[] if _under_cli() else ["planner"], logger=False)
        self.planner = planner
        self.lr = lr
        self.weight_decay = weight_decay
        beta1, beta2 = betas  # a list when parsed from YAML
        self.betas = (beta1, beta2)
        self.warmup_steps = warmup_steps
        self.min_lr_ratio = min_lr_ratio
        self.ema_decay = ema_decay
        self.ema_planner: DiffusionPlanner | None = None
        if ema_decay is not None:
            if not 0.0 < ema_decay < 1.0:
                raise ValueError(f"ema_decay must be in (0, 1), got {ema_decay}")
            self.ema_planner = copy.deepcopy(planner).requires_grad_(False)
        self.eval_num_samples = eval_num_samples
        self.eval_seed = eval_seed
        self.eval_guidance = eval_guidance
        self.eval_eta = eval_eta
        self.eval_sigma_min = eval_sigma_min
        self.eval_noise_clip = eval_noise_clip
        self.selector = selector
        self.val_metrics = self._make_metrics("val/")
        self.test_metrics = self._make_metrics("test/")
        # mean cost of each guidance operator on the final plans: shows what every operator
        # (built-in or plugin) sees, whether or not it guided the sampling
        self._guidance_names = _unique_names(type(op).__name__ for op in planner.guidance)
        self.val_guidance_cost = nn.ModuleDict({n: MeanMetric() for n in self._guidance_names})
        self.test_guidance_cost = nn.ModuleDict({n: MeanMetric() for n in self._guidance_names})
        self.val_loss = MeanMetric()

    # ------------------------------------------------------------------------------ metrics
    @staticmethod
    def _make_metrics(prefix: str) -> MetricCollection:
        """Evaluation metrics, each updated with (trajectories (B, H, 3) metres, batch[, scores])."""
        metrics: dict[str, Any] = {
            "planning": PlanningScore(),
            "da_violation_rate": DrivableAreaViolationRate(),
            "curvature_violation_rate": CurvatureViolationRate(),
            # faithful / physical / expert / drivable-area rates per standstill, 0-2, >= 2 m/s bucket
            "feasibility": FeasibilityByBucket(),
            "displacement": DisplacementError(),
        }
        return MetricCollection(metrics, prefix=prefix, compute_groups=False)

    @property
    def eval_planner(self) -> DiffusionPlanner:
        """The planner evaluation uses: the EMA copy when enabled, else the trained one."""
        return self.ema_planner if self.ema_planner is not None else self.planner

    # ------------------------------------------------------------------------------ fit
    def setup(self, stage: str) -> None:
        # runs after the datamodule's setup and before a checkpoint (ckpt_path) is restored, so a
        # checkpoint's stored ranges always win over the datamodule's
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        stats = getattr(dm, "stats", None)
        if stats is None and stage != "fit":
            return  # evaluation on scene files without a train split: the ranges come from the checkpoint
        for p in (self.planner, self.ema_planner):
            if p is not None and p.normalizer.source == "datamodule" and not bool(p.normalizer.ready):
                p.fit_normalizer(stats)

    def training_step(self, batch: SceneBatch, batch_idx: int) -> Tensor:
        terms = self.planner.loss(batch)
        B = batch.batch_size
        for name, value in terms.items():
            self.log(f"train/{name}", value.detach(), batch_size=B, prog_bar=(name == "loss"), sync_dist=False)
        return terms["loss"]

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        if self.ema_planner is None:
            return
        with torch.no_grad():
            d = self.ema_decay
            assert d is not None  # set whenever ema_planner is
            for pe, p in zip(self.ema_planner.parameters(), self.planner.parameters()):
                pe.lerp_(p.detach(), 1.0 - d)
            for be, b in zip(self.ema_planner.buffers(), self.planner.buffers()):
                be.copy_(b)

    def configure_optimizers(self) -> Any:
        decay: list[nn.Parameter] = []
        no_decay: list[nn.Parameter] = []
        for name, p in self.planner.named_parameters():
            if not p.requires_grad:
                continue
            # norms, biases and embeddings are not decayed (standard AdamW practice)
            (no_decay if p.ndim < 2 or "embed" in name or "null_memory" in name else decay).append(p)
        opt = torch.optim.AdamW(
            [{"params": decay, "weight_decay": self.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
            lr=self.lr,
            betas=self.betas,
        )
        total = max(1, int(self.trainer.estimated_stepping_batches)) if self.trainer is not None else 1
        sched = torch.optim.lr_scheduler.LambdaLR(opt, warmup_cosine(self.warmup_steps, total, self.min_lr_ratio))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    # ------------------------------------------------------------------------------ evaluation
    def plan(self, batch: SceneBatch, num_samples: int | None = None) -> Tensor:
        """(B, G, H, 3) evaluation samples in metres, from per-token seeded noise (best first under a selector)."""
        planner = self.eval_planner
        G = num_samples or self.eval_num_samples
        steps: Tensor | None = None
        if self.evaluation_protocol()["eta"] > 0:
            noise, steps = planner.chain_noise(batch, G, self.eval_seed)
        else:
            noise = planner.initial_noise(batch, G, self.eval_seed)
        traj = planner.sample(
            batch,
            G,
            noise=noise,
            eta=self.eval_eta,
            guidance=self.eval_guidance,
            step_noise=steps,
            sigma_min=self.eval_sigma_min,
            noise_clip=self.eval_noise_clip,
        )
        if self.selector is not None and G > 1:
            traj = select_best(traj, self.selector(traj, batch))
        return traj

    def evaluation_protocol(self) -> dict[str, Any]:
        """How evaluation samples: {"name", "eta", "sigma_min", "noise_clip", "seed", "guidance",
        "samples", "selector"} (selector: the class name ranking the samples, or None).

        name is "deterministic" (eta 0, the default), "authors_stochastic" (eta 1, sigma floor
        1e-4, noise clip 1: the FeaXDrive authors' evaluation, `configs/eval/authors_protocol.yaml`)
        or "stochastic" (any other eta > 0).
        """
        sampler = self.eval_planner.sampler
        eta = float(self.eval_eta if self.eval_eta is not None else getattr(sampler, "eta", 0.0))
        floor = self.eval_sigma_min if self.eval_sigma_min is not None else getattr(sampler, "sigma_min_sample", None)
        clip = self.eval_noise_clip if self.eval_noise_clip is not None else getattr(sampler, "noise_clip", None)
        if eta <= 0:
            name, floor, clip = "deterministic", None, None
        elif eta == 1.0 and floor is not None and math.isclose(floor, 1e-4) and clip is not None and float(clip) == 1.0:
            name = "authors_stochastic"
        else:
            name = "stochastic"
        return {
            "name": name,
            "eta": eta,
            "sigma_min": None if floor is None else float(floor),
            "noise_clip": None if clip is None else float(clip),
            "seed": int(self.eval_seed),
            "guidance": bool(self.eval_guidance),
            "samples": int(self.eval_num_samples),
            "selector": type(self.selector).__name__
            if self.selector is not None and self.eval_num_samples > 1
            else None,
        }

    def _eval_step(
        self, batch: SceneBatch, metrics: MetricCollection, guidance_cost: nn.ModuleDict | None = None
    ) -> tuple[Tensor, PDMResult]:
        """Plan, score sample 0 once, update the metrics; returns the (B, G, H, 3) plans and the
        (B, 1) PDMResult of sample 0 (the callbacks reuse both)."""
        traj = self.plan(batch)
        planning = metrics["planning"]
        assert isinstance(planning, PlanningScore)
        scores = planning.score(traj[:, 0], batch)
        # MetricCollection passes `scores` only to the metrics whose update takes it
        metrics.update(traj[:, 0], batch, scores=scores)
        if guidance_cost is not None and len(guidance_cost):
            context = GuidanceContext(batch=batch, scene_index=torch.arange(batch.batch_size, device=traj.device))
            with torch.no_grad():
                ops = cast(Iterable[GuidanceOperator], self.eval_planner.guidance)
                for name, op in zip(self._guidance_names, ops):
                    cast(MeanMetric, guidance_cost[name]).update(op.cost(traj[:, 0].float(), context).float())
        return traj, scores

    def _log_guidance_cost(self, stage: str, costs: nn.ModuleDict) -> None:
        for name, metric in costs.items():
            assert isinstance(metric, Metric)
            if metric.update_count:
                self.log(f"{stage}/guidance_cost/{name}", metric.compute(), sync_dist=False)
            metric.reset()

    def validation_step(self, batch: SceneBatch, batch_idx: int) -> dict[str, Any]:
        traj, scores = self._eval_step(batch, self.val_metrics, self.val_guidance_cost)
        self.val_loss.update(
            self.planner.loss(batch, generator=_loss_generator(batch, self.eval_seed))["loss"], batch.batch_size
        )
        # callbacks (feax.evaluation.ResultsWriter, BEVImageLogger) reuse these plans and scores
        return {"trajectories": traj, "scores": scores}

    def on_validation_epoch_end(self) -> None:
        self.log_dict(self.val_metrics.compute(), sync_dist=False)
        self._log_guidance_cost("val", self.val_guidance_cost)
        self.log("val/loss", self.val_loss.compute())
        self.val_metrics.reset()
        self.val_loss.reset()

    def test_step(self, batch: SceneBatch, batch_idx: int) -> dict[str, Any]:
        """{"trajectories": (B, G, H, 3), "scores": PDMResult of sample 0}: `ResultsWriter`
        writes these scores instead of scoring the plans a second time."""
        traj, scores = self._eval_step(batch, self.test_metrics, self.test_guidance_cost)
        return {"trajectories": traj, "scores": scores}

    def on_test_start(self) -> None:
        if self.trainer.is_global_zero:
            print(f"feax: evaluation protocol {describe_protocol(self.evaluation_protocol())}")

    def on_test_epoch_end(self) -> None:
        self.log_dict(self.test_metrics.compute(), sync_dist=False)
        self._log_guidance_cost("test", self.test_guidance_cost)
        self.test_metrics.reset()

    def predict_step(self, batch: SceneBatch, batch_idx: int, dataloader_idx: int = 0) -> dict[str, Any]:
        return {"tokens": batch.tokens, "trajectories": self.plan(batch).cpu()}


def describe_protocol(protocol: Mapping[str, Any]) -> str:
    """One line for an evaluation protocol (`ILModule.evaluation_protocol`).

    Example:
        >>> describe_protocol({"name": "deterministic", "eta": 0.0, "seed": 0, "guidance": True})
        'deterministic (DDIM eta 0, seed 0, guidance on)'
    """
    p = protocol
    g = "on" if p.get("guidance") else "off"
    # candidate selection is not part of the paper's protocols: say so wherever the line appears
    pick = f"; best of {p['samples']} by {p['selector']}" if p.get("selector") else ""
    if p.get("name") == "deterministic":
        return f"deterministic (DDIM eta 0, seed {p.get('seed')}, guidance {g}{pick})"
    clip = "none" if p.get("noise_clip") is None else f"+-{p['noise_clip']:g}"
    floor = "none" if p.get("sigma_min") is None else f"{p['sigma_min']:g}"
    label = "authors' stochastic" if p.get("name") == "authors_stochastic" else "stochastic"
    return (
        f"{label} (DDIM eta {p.get('eta', 0.0):g}, sigma floor {floor}, noise clip {clip}, seed {p.get('seed')}, "
        f"guidance {g}{pick})"
    )


def _under_cli() -> bool:
    if _given_hyperparameters is None:  # pragma: no cover - a future Lightning without the context variable
        return False
    return _given_hyperparameters.get() is not None


def _unique_names(names: Any) -> list[str]:
    """Class names, with `_2`, `_3`, ... appended to repeats (one metric per operator)."""
    out: list[str] = []
    for n in names:
        k, i = n, 1
        while k in out:
            i += 1
            k = f"{n}_{i}"
        out.append(k)
    return out


def _loss_generator(batch: SceneBatch, seed: int) -> torch.Generator:
    """Generator for a reproducible validation loss (same t and noise every epoch for a batch)."""
    g = torch.Generator(device=batch.device)
    g.manual_seed((zlib.crc32("|".join(batch.tokens).encode()) + seed) % (2**63))
    return g


def warmup_cosine(warmup_steps: int, total_steps: int, min_ratio: float = 0.0):
    """LR multiplier: linear 0 -> 1 over `warmup_steps`, then cosine 1 -> `min_ratio` at `total_steps`."""

    def f(step: int) -> float:
        if warmup_steps > 0 and step < warmup_steps:
            return (step + 1) / warmup_steps
        progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
        return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

    return f
