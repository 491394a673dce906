"""Lightning callbacks of an evaluation: `ResultsWriter` (a test run's report) and `BEVImageLogger`.

`ResultsWriter` writes what `feax.evaluation.report.write_run` writes, from the plans and scores
the module's ``test_step`` returns (the ILModule scores each plan once, for its metrics and for
this report), plus BEV renders of the worst scenes with the planner's intermediates.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import lightning.pytorch as pl
import numpy as np
import torch
from torch import Tensor

from feax import viz
from feax.evaluation.report import (
    DEFAULT_SPEED_EDGES,
    scene_rows,
    speed_bucket_labels,
    summary_markdown,
    write_run,
)
from feax.scoring.pdm import PDMScorer
from feax.types import SceneBatch

__all__ = ["BEVImageLogger", "ResultsWriter", "planner_intermediates"]


# --------------------------------------------------------------------------------------------
# Planner intermediates (for pictures): the plan before / after guidance and the x0 estimates
# --------------------------------------------------------------------------------------------
def planner_intermediates(planner: Any, batch: SceneBatch, seed: int = 0, guidance: bool = True) -> dict[str, Tensor]:
    """Re-run a planner deterministically with its per-token evaluation noise and record its steps.

    Uses only the planner's public API (`initial_noise`, `rollout`, `sample`, `normalizer`).

    Returns:
        {"plan": (B, H, 3), "plan_before_guidance": (B, H, 3), "x0_steps": (B, S, H, 3)}, metres.
    """
    noise = planner.initial_noise(batch, 1, seed)
    with torch.no_grad():
        roll = planner.rollout(batch, 1, eta=0.0, noise=noise, guidance=guidance)
        unguided = planner.sample(batch, 1, noise=noise, eta=0.0, guidance=False)
    x0 = planner.normalizer.denormalize(roll.x0_preds[:, 0].clamp(-1, 1))
    return {"plan": roll.trajectories[:, 0], "plan_before_guidance": unguided[:, 0], "x0_steps": x0}


def _extract(outputs: Any) -> tuple[Tensor | None, Any]:
    """(trajectories, scores) from a test/validation step's return value."""
    if outputs is None:
        return None, None
    if isinstance(outputs, Tensor):
        return outputs, None
    if isinstance(outputs, Mapping):
        traj = next((outputs[k] for k in ("trajectories", "plan", "plans") if k in outputs), None)
        return traj, outputs.get("scores")
    return None, None


def _plans_of(pl_module: pl.LightningModule, batch: SceneBatch, outputs: Any) -> tuple[Tensor, Any]:
    traj, scores = _extract(outputs)
    if traj is None:
        plan = getattr(pl_module, "plan", None)
        if plan is None:
            raise RuntimeError(
                f"{type(pl_module).__name__}.test_step returned no trajectories and the module has no plan(batch) method; "
                "return {'trajectories': (B, G, H, 3)} (optionally with 'scores') from test_step"
            )
        with torch.no_grad():
            traj = plan(batch)
    return traj, scores


@dataclass(order=True)
class _Candidate:
    key: tuple[float, int]  # (-pdms, -row): larger is worse; ties keep the earlier row
    batch: SceneBatch = field(compare=False)
    plan: Tensor = field(compare=False)
    info: dict = field(compare=False)


class ResultsWriter(pl.Callback):
    """Writes a test run's per-scene results, summary, plans and pictures (rank 0, after test).

    Add it to ``trainer.callbacks`` (``class_path: feax.evaluation.ResultsWriter``). Each test
    batch's plans come from the module's ``test_step`` return value: a (B, G, H, 3) tensor, or a
    dict with ``trajectories`` and optionally ``scores`` (a ``PDMResult`` or name -> (B, G)
    tensors; sample 0 is evaluated). Without a return value the callback calls
    ``pl_module.plan(batch)``; without scores it scores the plans itself.

    Args:
        output_dir: where to write (default: ``<trainer.log_dir>/evaluation``, or
            ``<default_root_dir>/evaluation`` without a logger).
        name: run name for the summary (default: the output folder's parent name).
        num_worst: BEV renders of this many lowest-PDMS scenes (0: none).
        render_intermediates: draw the plan before guidance and the x0 estimates per step
            (re-runs the module's planner on the worst scenes, when it has `eval_planner` /
            `planner`).
        speed_edges: t0 speed bucket edges, m/s.
        plots: draw the plots.
    """

    def __init__(
        self,
        output_dir: str | None = None,
        name: str | None = None,
        num_worst: int = 8,
        render_intermediates: bool = True,
        speed_edges: Sequence[float] = DEFAULT_SPEED_EDGES,
        plots: bool = True,
    ) -> None:
        super().__init__()
        if num_worst < 0:
            raise ValueError(f"ResultsWriter.num_worst must be >= 0, got {num_worst}")
        self.output_dir = output_dir
        self.name = name
        self.num_worst = num_worst
        self.render_intermediates = render_intermediates
        self.speed_edges = tuple(float(e) for e in speed_edges)
        speed_bucket_labels(self.speed_edges)  # validates
        self.plots = plots
        self.summary: dict[str, Any] | None = None
        self.written_to: Path | None = None
        self._reset()

    def _reset(self) -> None:
        self._rows: list[dict[str, Any]] = []
        self._plans: list[np.ndarray] = []
        self._worst: list[_Candidate] = []  # min-heap on key: its root is the least bad scene kept
        self._scorer: PDMScorer | None = None

    def resolve_dir(self, trainer: pl.Trainer) -> Path:
        if self.output_dir:
            return Path(self.output_dir)
        base = trainer.log_dir if trainer.loggers else None
        return Path(base or trainer.default_root_dir) / "evaluation"

    def on_test_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._reset()

    def on_test_batch_end(
        self,
        trainer: pl.Trainer,
        pl_module: pl.LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        traj, scores = _plans_of(pl_module, batch, outputs)
        plan = traj[:, 0] if traj.ndim == 4 else traj
        if scores is None and self._scorer is None:
            # a module whose test_step returns no scores: score its plans here (ILModule returns them)
            self._scorer = PDMScorer(nan_policy="fail")
        rows = scene_rows(batch, plan, scores, scorer=self._scorer, speed_edges=self.speed_edges)
        first = len(self._rows)
        self._rows.extend(rows)
        self._plans.append(plan.detach().float().cpu().numpy())
        if self.num_worst:
            for b, r in enumerate(rows):
                pd = r["pdms"] if r["valid"] else -1.0
                # keep the num_worst lowest PDMS (failed first); among ties the earliest scenes
                cand = _Candidate((-pd, -(first + b)), None, None, {})  # type: ignore[arg-type]
                if len(self._worst) < self.num_worst or cand.key > self._worst[0].key:
                    cand.batch = batch.select([b]).to(device="cpu")
                    cand.plan = plan[b].detach().float().cpu()
                    cand.info = r
                    if len(self._worst) < self.num_worst:
                        heapq.heappush(self._worst, cand)
                    else:
                        heapq.heapreplace(self._worst, cand)

    def _gather(self, trainer: pl.Trainer) -> tuple[list[dict], list[np.ndarray], list[_Candidate]]:
        rows, plans, worst = self._rows, self._plans, self._worst
        if trainer.world_size > 1 and torch.distributed.is_available() and torch.distributed.is_initialized():
            gathered: list[Any] = [None] * trainer.world_size
            torch.distributed.all_gather_object(gathered, (rows, plans, worst))
            rows = [r for g in gathered for r in g[0]]
            plans = [p for g in gathered for p in g[1]]
            worst = [c for g in gathered for c in g[2]]
        return rows, plans, worst

    def on_test_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        rows, plans, worst = self._gather(trainer)
        if trainer.global_rank != 0 or not rows:
            return
        # DDP samplers may pad with repeated scenes: keep each token once
        seen: set[str] = set()
        keep = []
        for i, r in enumerate(rows):
            if r["token"] not in seen:
                seen.add(r["token"])
                keep.append(i)
        all_plans = np.concatenate(plans)[keep]
        rows = [rows[i] for i in keep]
        out = self.resolve_dir(trainer)
        name = self.name or _run_name(trainer, out)
        describe = getattr(pl_module, "evaluation_protocol", None)
        protocol = describe() if callable(describe) else None
        self.summary = write_run(
            out, rows, plans=all_plans, name=name, speed_edges=self.speed_edges, plots=self.plots, protocol=protocol
        )
        self.written_to = out
        if worst:
            unique = {c.info["token"]: c for c in worst}.values()
            ranked = sorted(unique, key=lambda c: (c.info["pdms"] if c.info["valid"] else -1.0, c.info["token"]))
            self._render_worst(out / "figures" / "worst", pl_module, ranked[: self.num_worst])
        print(f"feax: wrote evaluation of {len(rows)} scenes to {out}")
        print(summary_markdown(self.summary).split("\n## ")[0])

    def _render_worst(self, folder: Path, pl_module: pl.LightningModule, cands: list[_Candidate]) -> None:
        planner = getattr(pl_module, "eval_planner", None) or getattr(pl_module, "planner", None)
        seed = int(getattr(pl_module, "eval_seed", 0))
        guidance = bool(getattr(pl_module, "eval_guidance", True))
        images = []
        for rank, c in enumerate(cands):
            extra: dict[str, Any] = {}
            if self.render_intermediates and planner is not None and hasattr(planner, "rollout"):
                try:
                    inter = planner_intermediates(planner, c.batch.to(device=pl_module.device), seed, guidance)
                    extra = {"plan_before_guidance": inter["plan_before_guidance"][0], "x0_steps": inter["x0_steps"][0]}
                except Exception as exc:  # pictures must never fail a finished evaluation
                    print(f"feax: could not record planner intermediates for {c.info['token']}: {exc}")
            img = viz.render_scene(c.batch, c.plan, info=_caption(c.info), **extra)
            viz.save_png(folder / f"{rank:02d}_{_safe(c.info['token'])}.png", img)
            images.append(img)
        if images:
            viz.save_png(folder.parent / "worst_scenes.png", viz.tile(images, 4))


def _run_name(trainer: pl.Trainer, out: Path) -> str:
    """'<logger name>/version_<v>' under a logger, else the output folder's parent name."""
    logger = trainer.logger
    if logger is not None and getattr(logger, "name", None):
        v = getattr(logger, "version", None)
        return f"{logger.name}/version_{v}" if isinstance(v, int) else f"{logger.name}/{v}" if v else str(logger.name)
    return out.parent.name


def _caption(row: Mapping[str, Any]) -> dict[str, Any]:
    if not row.get("valid", True):
        return {"scoring": "failed"}
    return {
        "PDMS": row["pdms"],
        "NC": row["nc"],
        "DAC": row["dac"],
        "TTC": row["ttc"],
        "EP": row["ep"],
        "C": row["comfort"],
    }


def _safe(token: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in token)[:80]


class BEVImageLogger(pl.Callback):
    """Logs BEV pictures of a few validation scenes with their plans to the active logger(s).

    On the first validation batch of each validation run (rank 0), the first `num_scenes` scenes
    are drawn with the plan the step returned (a (B, G, H, 3) tensor or a dict with
    ``trajectories``), or with ``pl_module.plan(batch)`` when it returned nothing. TensorBoard
    gets ``add_image``, loggers with ``log_image`` (wandb) get that, and any other logger (CSV)
    gets PNG files under ``<log_dir>/images/``.

    Args:
        num_scenes: scenes per picture (tiled).
        every_n_validations: log on every n-th validation run.
        tag: image name.
    """

    def __init__(self, num_scenes: int = 4, every_n_validations: int = 1, tag: str = "val/bev") -> None:
        super().__init__()
        if num_scenes < 1 or every_n_validations < 1:
            raise ValueError("BEVImageLogger: num_scenes and every_n_validations must be >= 1")
        self.num_scenes = num_scenes
        self.every_n = every_n_validations
        self.tag = tag
        self._runs = 0
        self.last_image: np.ndarray | None = None
        self.last_files: list[Path] = []

    def on_validation_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._runs += 1

    def on_validation_batch_end(
        self,
        trainer: pl.Trainer,
        pl_module: pl.LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        if batch_idx != 0 or trainer.sanity_checking or trainer.global_rank != 0 or (self._runs - 1) % self.every_n:
            return
        n = min(self.num_scenes, len(batch))
        sub = batch.select(list(range(n)))
        traj, _ = _extract(outputs)
        if traj is None:
            plan_fn = getattr(pl_module, "plan", None)
            if plan_fn is None:
                return
            with torch.no_grad():
                traj = plan_fn(sub)
        plan = (traj[:, 0] if traj.ndim == 4 else traj)[:n].detach().float().cpu()
        img = viz.tile(
            [viz.render_scene(sub, plan[i], index=i, view=viz.BEVView(pixels_per_metre=4.0)) for i in range(n)],
            columns=n,
        )
        self.last_image = img
        step = trainer.global_step
        for logger in trainer.loggers:
            self._log(logger, img, step)

    def _log(self, logger: Any, img: np.ndarray, step: int) -> None:
        rgb = viz.to_rgb(img)
        exp = getattr(logger, "experiment", None)
        if hasattr(logger, "log_image"):
            logger.log_image(key=self.tag, images=[rgb], step=step)
        elif exp is not None and hasattr(exp, "add_image"):
            exp.add_image(self.tag, rgb, step, dataformats="HWC")
        else:
            root = getattr(logger, "log_dir", None) or getattr(logger, "save_dir", None) or "."
            p = viz.save_png(Path(root) / "images" / f"{_safe(self.tag)}_step{step:07d}.png", img)
            self.last_files.append(p)
