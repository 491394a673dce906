"""`feax bench latency`: per-component inference latency of a planner (the paper's latency figure)."""

from __future__ import annotations

import argparse
import json
import platform
import time
from functools import partial
from typing import TYPE_CHECKING, Any, Sequence, cast

if TYPE_CHECKING:
    from feax.planner import DiffusionPlanner

HELP = "latency breakdown of a planner: encoder, denoiser steps, SDF, guidance, scorer (JSON + Markdown)"
DESCRIPTION = """\
feax bench latency: time each part of planning one batch, at several batch sizes, and report
milliseconds per call and per scene (median of --repeats after --warmup runs):

  encoder          scene encoder(s) + ego-status features, once per batch
  denoiser step    one network call (x 5 DDIM steps by default), and all steps together
  SDF build        the drivable-area SDF of every scene (OpenCV, once per sampling call)
  guidance step    the last sampler step's guidance update (every operator), SDF cached;
                   and all guided steps together
  planner total    planner.sample end to end (encoder, all steps, SDF, guidance)
  scorer           the NAVSIM v1 PDM score of the plan (float64), per batch

Shares are of the planner total measured in the same run. The paper's GPU numbers
(FeaXDrive, batch 1): planner 82.96 ms, SDF 16.03 ms, guidance 4.41 ms, VLM 245.33 ms.

example:
  feax bench latency --config configs/il.yaml --ckpt last.ckpt --scenes DIR --batch-sizes 1 64 --out latency.json
"""

PAPER_MS = {"planner total": 82.96, "SDF build": 16.03, "guidance (all guided steps)": 4.41}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    sub = parser.add_subparsers(dest="what", required=True, metavar="WHAT")
    p = sub.add_parser(
        "latency",
        help="per-component latency of the planner and scorer",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--config", action="append", required=True, help="LightningCLI config(s) of the model (e.g. configs/il.yaml)"
    )
    p.add_argument("--ckpt", help="checkpoint to load (timings barely depend on the weights)")
    p.add_argument("--scenes", nargs="+", help="scene files or folders (default: the config's test split)")
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64], help="batch sizes (default 1 64)")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per measurement (median; default 5)")
    p.add_argument("--warmup", type=int, default=1, help="untimed runs first (default 1)")
    p.add_argument("--device", default="cpu", help="torch device (default cpu; e.g. cuda)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    p.add_argument(
        "--out", default="latency.json", help="JSON output (default latency.json); the Markdown table goes next to it"
    )


def run(args: argparse.Namespace) -> int:
    import torch  # startup

    from feax.errors import FeaxError  # startup

    if args.repeats < 1 or args.warmup < 0 or any(b < 1 for b in args.batch_sizes):
        raise FeaxError("--repeats must be >= 1, --warmup >= 0 and every batch size >= 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    report = latency_report(
        args.config, args.ckpt, args.scenes, args.batch_sizes, args.repeats, args.warmup, args.device
    )
    from feax.io import write_text_atomic  # startup

    out = write_text_atomic(args.out, json.dumps(report, indent=2) + "\n")
    md = latency_markdown(report)
    md_path = write_text_atomic(out.with_suffix(".md"), md)
    print(md, end="")
    print(f"wrote {out} and {md_path}")
    return 0


def _timer(device):
    import torch  # startup

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    def measure(fn, repeats: int, warmup: int) -> float:
        for _ in range(warmup):
            fn()
        sync()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            sync()
            times.append(time.perf_counter() - t0)
        times.sort()
        return 1000.0 * times[len(times) // 2]

    return measure


def latency_report(configs, ckpt, scene_paths, batch_sizes, repeats, warmup, device_name) -> dict:
    """Time the planner's parts at each batch size; see the command's description."""
    import torch  # startup

    from feax import evaluation as ev  # startup
    from feax.data.batch import collate_scenes  # startup
    from feax.data.scene import load_scenes  # startup
    from feax.errors import FeaxError  # startup
    from feax.geometry.sdf import drivable_sdf_batch  # startup
    from feax.guidance.base import GuidanceContext, GuidanceOperator  # startup
    from feax.guidance.update import guided_steps  # startup
    from feax.scoring.pdm import PDMScorer  # startup

    device = torch.device(device_name)
    model, dm = ev.load_model(configs, ckpt)
    planner = cast("DiffusionPlanner", getattr(model, "eval_planner", None) or model.planner)
    planner = planner.to(device).eval()
    if not bool(planner.normalizer.ready):
        # fresh weights without data statistics: NAVSIM's ranges (timings do not depend on them)
        planner.normalizer.set_ranges([-1.57, -19.68, -1.67], [65.17, 22.32, 1.86])
    if scene_paths:
        scenes = load_scenes(scene_paths)
    else:
        if dm is None:
            raise FeaxError("no --scenes and the config has no datamodule")
        dm.setup("test")
        ds = dm.dataset(dm.splits["test"])
        scenes = [ds.scene(i) for i in range(min(len(ds), max(batch_sizes)))]
    if not scenes:
        raise FeaxError("no scenes to benchmark")
    extras = ev.extras_transform(dm)
    measure = _timer(device)
    scorer = PDMScorer()
    # any operator with an SDF window (duck-typed: a plugin's too)
    drivable: list[Any] = [g for g in planner.guidance if hasattr(g, "window")]
    num_steps = len(planner.inference_timesteps)
    # the sampler steps some operator acts on (the planner's schedule and the operators' own)
    steps = guided_steps(cast(Sequence[GuidanceOperator], list(planner.guidance)), planner.guidance_schedule, num_steps)
    results: dict[str, dict] = {}
    for B in batch_sizes:
        chosen = [scenes[i % len(scenes)] for i in range(B)]
        # repeated scenes need distinct tokens only for per-token noise; timings are unaffected
        batch = collate_scenes(chosen, [extras(s) for s in chosen] if extras else None).to(device)
        rows: dict[str, float] = {}
        with torch.no_grad():
            tokens, mask = planner.encode(batch)
            rows["encoder"] = measure(lambda b=batch: (planner.encode(b), planner.ego_features(b)), repeats, warmup)
            ego = planner.ego_features(batch)
            x = torch.randn(B, planner.horizon, 3, device=device)
            t = torch.full((B,), int(planner.inference_timesteps[0]), device=device, dtype=torch.long)
            rows["denoiser step"] = measure(partial(planner.predict, x, t, tokens, ego, mask), repeats, warmup)
            rows[f"denoiser (all {num_steps} steps)"] = rows["denoiser step"] * num_steps
        if drivable:
            g = drivable[0]
            rows["SDF build"] = measure(partial(drivable_sdf_batch, batch, g.window, g.clip_m), repeats, warmup)
        if steps:
            context = GuidanceContext(batch=batch, scene_index=torch.arange(B, device=device))
            with torch.no_grad():
                x0 = planner.normalizer.normalize(batch.expert_future.to(device).float()).clamp(-1, 1)
            last = steps[-1]
            planner.guidance_delta(x0, context, last, num_steps)  # fills the SDF cache of this context
            per_step = [
                measure(partial(planner.guidance_delta, x0, context, k, num_steps), repeats, warmup) for k in steps
            ]
            rows["guidance step"] = per_step[-1]  # the last step: every operator acts on it
            rows["guidance (all guided steps)"] = sum(per_step)
        noise = planner.initial_noise(batch, 1, 0)
        rows["planner total"] = measure(partial(planner.sample, batch, 1, noise=noise), repeats, warmup)
        with torch.no_grad():
            plan = planner.sample(batch, 1, noise=noise)
        rows["scorer"] = measure(partial(scorer.score, batch, plan), repeats, warmup)
        total = rows["planner total"]
        results[str(B)] = {
            name: {
                "ms_per_call": ms,
                "ms_per_scene": ms / B,
                "share_of_planner": ms / total if name != "scorer" else None,
            }
            for name, ms in rows.items()
        }
    return {
        "device": str(device) if device.type != "cuda" else torch.cuda.get_device_name(device),
        "host": platform.processor() or platform.machine(),
        "torch_threads": torch.get_num_threads(),
        "configs": list(configs),
        "checkpoint": ckpt,
        "num_scenes": len(scenes),
        "inference_steps": num_steps,
        "guided_steps": len(steps),
        "repeats": repeats,
        "batch_sizes": results,
        "paper_gpu_ms_batch1": PAPER_MS,
    }


def latency_markdown(report: dict) -> str:
    """The report as a Markdown table: ms per scene per batch size, and the share of the planner."""
    sizes = list(report["batch_sizes"])
    names = list(next(iter(report["batch_sizes"].values())))
    head = (
        ["component"]
        + [f"batch {b}: ms/scene" for b in sizes]
        + [f"batch {b}: % of planner" for b in sizes]
        + ["paper (GPU, ms)"]
    )
    lines = [
        f"# Latency on {report['device']} ({report['torch_threads']} threads), {report['inference_steps']} DDIM steps, "
        f"{report['guided_steps']} guided; median of {report['repeats']}",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for n in names:
        cells = [n]
        cells += [f"{report['batch_sizes'][b][n]['ms_per_scene']:.3f}" for b in sizes]
        cells += [
            ""
            if report["batch_sizes"][b][n]["share_of_planner"] is None
            else f"{100 * report['batch_sizes'][b][n]['share_of_planner']:.1f}"
            for b in sizes
        ]
        cells.append(f"{PAPER_MS[n]:.2f}" if n in PAPER_MS else "")
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Per-call times are in the JSON (`ms_per_call`). The denoiser and guidance totals are the single-step time times the number of steps.",
        "",
    ]
    return "\n".join(lines)
