"""Generate a synthetic dataset folder: splits of shards, manifest with checksums, train stats.

Shard k of split X is a pure function of (seed, X, k, shard size): every scene slot gets its
scene type from a low-discrepancy sequence through the mix, a rejected draft is redrawn from the
next attempt's seed (same type), and
shards are written byte-deterministically, so the same seed gives the same bytes on any machine
and with any number of worker processes. The manifest is rewritten after every shard; a rerun
skips shards whose file matches the manifest checksum (resume after interruption).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
import zlib
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np
import torch
from tqdm import tqdm

from feax.data.scene import FORMAT_VERSION, Scene, read_scenes, write_shard
from feax.data.synthetic.manifest import (
    MANIFEST_NAME,
    SPLITS,
    STATS_NAME,
    DatasetIntegrityError,
    Manifest,
    ShardEntry,
    compute_expert_stats,
    read_manifest,
    sha256_file,
    write_stats,
)
from feax.data.synthetic.maps import HARD_RANGES, SCENE_TYPES, TRAIN_RANGES
from feax.data.synthetic.scenes import CURVATURE_FILTERS, SCENE_MIX, Rejected, generate_scene
from feax.io import remove_stale_temporaries
from feax.scoring.pdm_closed import pdm_closed_trajectory

GENERATOR = "feax.data.synthetic"
# bump whenever the same seed would give different scenes. 3: no curvature rejection by default
# (the chord estimator in float64 when asked for), so the stop-and-go experts stay. 4: the v3
# variety (highways, one-way roads, trucks, NaN speed limits, converter-like centerline spacing)
GENERATOR_VERSION = "4"
MAX_ATTEMPTS = 40
DEFAULT_SIZES = {"train": 8000, "val": 250, "test": 1000, "test-hard": 500}
# PDM-Closed references are computed for the evaluation splits by default (REFERENCE_CPU_S below
# each); train references are opt-in (`feax reference` can add them later)
DEFAULT_REFERENCE_SPLITS = ("val", "test", "test-hard")
# measured CPU-seconds per accepted scene (drafts, simulation, checks, shard writing) and per
# PDM-Closed reference (batched over a shard's scenes), on the project's 2-core machine with
# generator v4 (`python bench/bench_generate.py --scenes 200 --workers 1 --reference 64`: 0.028 s
# per scene at load 1-2 on 2026-12-17; on 2026-12-24, quiet, 0.026 s per scene and 0.007-0.012 s
# per reference after PDM-Closed's batching of session 7); they set the time a generation
# announces before it starts (`estimate_generation`)
SCENE_CPU_S = 0.03
REFERENCE_CPU_S = 0.01


@dataclass(frozen=True)
class GenerationEstimate:
    """What a generation will make and about how long it takes.

    Attributes:
        scenes: scenes to generate (shards already on disk not counted).
        references: of those, scenes that get a PDM-Closed reference.
        workers: worker processes the generation will use.
        cpu_s: estimated CPU-seconds (measured per-scene rates `SCENE_CPU_S`, `REFERENCE_CPU_S`).
        wall_s: estimated wall seconds on `workers` free cores.
    """

    scenes: int
    references: int
    workers: int
    cpu_s: float
    wall_s: float


def shard_cost(count: int, with_reference: bool) -> float:
    """Estimated CPU-seconds of a shard of `count` scenes."""
    return count * (SCENE_CPU_S + (REFERENCE_CPU_S if with_reference else 0.0))


def estimate_generation(
    sizes: dict[str, int],
    shard_size: int = 250,
    reference_splits: Sequence[str] = DEFAULT_REFERENCE_SPLITS,
    workers: int | None = None,
) -> GenerationEstimate:
    """The scenes, references and time of `generate_dataset` with these arguments, from scratch.

    >>> e = estimate_generation({"train": 1000, "test": 100}, reference_splits=["test"], workers=2)
    >>> (e.scenes, e.references, e.workers, round(e.cpu_s), round(e.wall_s))
    (1100, 100, 2, 34, 17)
    """
    plan = shard_plan(sizes, shard_size)
    refs = set(reference_splits)
    n_workers = max(1, min(workers or (os.cpu_count() or 1), len(plan)))
    cpu = sum(shard_cost(c, s in refs) for s, _, c in plan)
    return GenerationEstimate(
        scenes=sum(c for _, _, c in plan),
        references=sum(c for s, _, c in plan if s in refs),
        workers=n_workers,
        cpu_s=cpu,
        wall_s=cpu / n_workers,
    )


def format_duration(seconds: float) -> str:
    """A rough human duration: '40 s', '12 min', '1 h 35 min'.

    >>> [format_duration(s) for s in (42, 61, 725, 5700)]
    ['40 s', '1 min', '12 min', '1 h 35 min']
    """
    if seconds < 60:
        return f"{max(10, int(round(seconds / 10.0)) * 10)} s"
    minutes = int(round(seconds / 60.0))
    if minutes < 60:
        return f"{minutes} min"
    return f"{minutes // 60} h {minutes % 60:02d} min"


def generation_plan(
    root: str | os.PathLike,
    sizes: dict[str, int],
    seed: int,
    shard_size: int = 250,
    reference_splits: Sequence[str] = DEFAULT_REFERENCE_SPLITS,
    workers: int | None = None,
    skip_hint: bool = True,
) -> str:
    """The lines printed before a generation starts: what it makes (or finishes) in `root`, about
    how long it takes on this machine, and (`skip_hint`) how a training run skips it; "" when
    the folder already holds every scene asked for."""
    root = Path(root)
    sizes = {k: v for k, v in sizes.items() if v > 0}
    man = read_manifest(root)
    done = {s: sum(e.count for e in es) for s, es in man.shards.items()} if man is not None else {}
    todo = {k: max(0, v - done.get(k, 0)) for k, v in sizes.items()}
    if not any(todo.values()):
        return ""
    refs = [r for r in reference_splits if r in sizes]
    est = estimate_generation(todo, shard_size, refs, workers)
    split_text = ", ".join(f"{k} {v:,}" for k, v in sizes.items())
    ref_text = (
        f", with PDM-Closed references for the {sum(sizes[r] for r in refs):,} {'/'.join(refs)} scenes" if refs else ""
    )
    if done:
        head = (
            f"feax: finishing the interrupted generation of the synthetic benchmark in {root} "
            f"({sum(done.values()):,} scenes are there)"
        )
    elif skip_hint:  # a training run that found no data
        head = f"feax: no dataset in {root} yet: generating the synthetic benchmark there first"
    else:
        head = f"feax: generating the synthetic benchmark in {root}"
    lines = [
        head + " (a one-time cost: later runs and the GRPO stage reuse it)",
        f"feax:   {sum(sizes.values()):,} scenes ({split_text}){ref_text}, seed {seed}",
        f"feax:   about {format_duration(est.wall_s)} with {est.workers} worker process"
        f"{'es' if est.workers > 1 else ''} on idle cores, longer on a busy machine "
        f"(~{est.cpu_s:,.0f} CPU-s at the measured {SCENE_CPU_S} s per scene and {REFERENCE_CPU_S} s per reference)",
    ]
    if skip_hint:
        lines.append(
            "feax:   to use a dataset you already have instead: --data.init_args.root=PATH (or FEAX_DATA=PATH); "
            "an interrupted generation resumes where it stopped"
        )
    else:
        lines.append("feax:   an interrupted generation resumes where it stopped (the same command again)")
    return "\n".join(lines)


def _split_code(split: str) -> int:
    return zlib.crc32(split.encode()) & 0x7FFFFFFF


def _ranges(split: str):
    return HARD_RANGES if split == "test-hard" else TRAIN_RANGES


def shard_plan(sizes: dict[str, int], shard_size: int) -> list[tuple[str, int, int]]:
    """[(split, shard index, scene count)] in generation order."""
    plan = []
    for split in SPLITS:
        n = int(sizes.get(split, 0))
        for k in range(int(math.ceil(n / shard_size))):
            plan.append((split, k, min(shard_size, n - k * shard_size)))
    for split in sizes:
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; splits are {', '.join(SPLITS)}")
    return plan


@contextmanager
def _one_torch_thread() -> Iterator[None]:
    """Run torch single-threaded inside the block, then restore the caller's thread count."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def generate_shard_scenes(
    seed: int,
    split: str,
    shard: int,
    count: int,
    shard_size: int,
    with_reference: bool = True,
    curvature_filter: str = "off",
) -> tuple[list[Scene], int, Counter]:
    """The scenes of one shard (deterministic), the number of drafts drawn and rejection reasons.

    Torch runs on one thread meanwhile, as in `generate_dataset`'s worker processes, so a shard is
    computed the same way in and out of a pool; the caller's thread count is restored after.
    """
    with _one_torch_thread():
        return _shard_scenes(seed, split, shard, count, shard_size, with_reference, curvature_filter)


def _shard_scenes(
    seed: int, split: str, shard: int, count: int, shard_size: int, with_reference: bool, curvature_filter: str
) -> tuple[list[Scene], int, Counter]:
    ranges = _ranges(split)
    kinds = list(SCENE_MIX)
    cdf = np.cumsum([SCENE_MIX[k] for k in kinds])
    cdf = cdf / cdf[-1]
    scenes: list[Scene] = []
    reasons: Counter = Counter()
    drafts = 0
    code = _split_code(split)
    # scene types by a golden-ratio (low-discrepancy) sequence through the mix: every split holds
    # the mix's proportions closely and every type within a few dozen consecutive slots
    phase = float(np.random.default_rng([seed, code]).random())
    for j in range(count):
        slot = shard * shard_size + j
        u = (phase + slot * 0.6180339887498949) % 1.0
        kind = kinds[min(int(np.searchsorted(cdf, u, side="right")), len(kinds) - 1)]
        assert kind in SCENE_TYPES
        token = f"syn{GENERATOR_VERSION}-{split}-{slot:06d}"
        for attempt in range(MAX_ATTEMPTS):
            drafts += 1
            rng = np.random.default_rng([seed, code, slot, attempt + 1])
            try:
                scene, _ = generate_scene(
                    rng,
                    token,
                    ranges,
                    kind=kind,
                    log_name=f"{GENERATOR}-v{GENERATOR_VERSION}:{kind}",
                    curvature_filter=curvature_filter,
                )
            except Rejected as exc:
                reasons[exc.reason] += 1
                continue
            scenes.append(scene)
            break
        else:  # pragma: no cover - the mix is tuned far from this
            raise RuntimeError(f"{token}: no valid {kind} scene in {MAX_ATTEMPTS} attempts ({dict(reasons)})")
    if with_reference:
        add_reference(scenes)
    return scenes, drafts, reasons


def add_reference(scenes: list[Scene]) -> None:
    """Fill `reference_trajectory` (PDM-Closed, 51 x 3) in place, batched over the scenes (the
    result does not depend on the batching)."""
    if not scenes:
        return
    ref = pdm_closed_trajectory(scenes).detach().cpu().numpy().astype(np.float32)
    for s, r in zip(scenes, ref):
        s.reference_trajectory = r


def _work(task: tuple) -> dict:
    out, seed, split, shard, count, shard_size, with_reference, curvature_filter = task
    scenes, drafts, reasons = generate_shard_scenes(
        seed, split, shard, count, shard_size, with_reference, curvature_filter
    )
    rel = f"{split}/shard-{shard:05d}.npz"
    path = write_shard(Path(out) / rel, scenes)
    return {
        "split": split,
        "shard": shard,
        "entry": ShardEntry(rel, len(scenes), sha256_file(path), drafts, dict(sorted(reasons.items()))),
    }


def _init_worker() -> None:
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def generate_dataset(
    out: str | os.PathLike,
    sizes: dict[str, int] | None = None,
    seed: int = 0,
    shard_size: int = 250,
    workers: int | None = None,
    progress: bool = True,
    reference_splits: Sequence[str] = DEFAULT_REFERENCE_SPLITS,
    on_shard: Callable[[dict], None] | None = None,
    curvature_filter: str = "off",
) -> Manifest:
    """Generate (or finish generating) a dataset folder.

    Args:
        out: dataset folder (created).
        sizes: split -> number of scenes (default `DEFAULT_SIZES`).
        seed: master seed.
        shard_size: scenes per shard.
        workers: processes (default: all CPUs, at most the number of shards to make).
        progress: show a tqdm progress bar.
        reference_splits: splits whose scenes get the PDM-Closed reference (scene key
            ``reference_trajectory``) at generation.
        on_shard: called with each finished shard's record (tests use it to interrupt).
        curvature_filter: "off" (default: every expert is kept, as NAVSIM does) or "faithful"
            (reject experts the faithful curvature definition flags; `feax.data.synthetic.scenes`).

    Returns:
        The final manifest (also in ``out/manifest.json``); ``out/stats.json`` holds the train
        split's expert min/max when it has a train split.

    Raises:
        DatasetIntegrityError: `out` holds a dataset from another seed / generator version /
            shard size.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sizes = dict(DEFAULT_SIZES if sizes is None else sizes)
    plan = shard_plan(sizes, shard_size)
    ref_splits = sorted(set(reference_splits))
    bad = [s for s in ref_splits if s not in SPLITS]
    if bad:
        raise ValueError(f"reference_splits: unknown split(s) {bad}; splits are {', '.join(SPLITS)}")
    if curvature_filter not in CURVATURE_FILTERS:
        raise ValueError(f"curvature_filter must be one of {CURVATURE_FILTERS}, got {curvature_filter!r}")
    config = {
        "reference_splits": ref_splits,
        "scene_mix": _mix(),
        "max_attempts": MAX_ATTEMPTS,
        "curvature_filter": curvature_filter,
    }
    old = read_manifest(out)
    if old is not None and (
        old.seed != seed
        or old.generator_version != GENERATOR_VERSION
        or old.shard_size != shard_size
        or old.config.get("reference_splits") != ref_splits
        or old.config.get("curvature_filter", "off") != curvature_filter
    ):
        raise DatasetIntegrityError(
            f"{out}: holds a dataset with seed {old.seed}, generator version {old.generator_version}, shard size "
            f"{old.shard_size}, reference splits {old.config.get('reference_splits')}, curvature filter "
            f"{old.config.get('curvature_filter', 'off')}; asked for seed {seed}, version {GENERATOR_VERSION}, shard size "
            f"{shard_size}, reference splits {ref_splits}, curvature filter {curvature_filter}: use another --out folder "
            "or delete this one"
        )
    man = Manifest(
        GENERATOR,
        GENERATOR_VERSION,
        FORMAT_VERSION,
        seed,
        shard_size,
        {s: int(sizes.get(s, 0)) for s in SPLITS if s in sizes},
        {},
        config,
    )
    # resume: keep finished shards whose bytes still match
    done: dict[tuple[str, int], ShardEntry] = {}
    if old is not None:
        for split, entries in old.shards.items():
            for e in entries:
                k = int(Path(e.file).stem.split("-")[-1])
                want = next((c for s, kk, c in plan if s == split and kk == k), None)
                p = out / e.file
                if want == e.count and p.exists() and e.matches(sha256_file(p)):
                    done[(split, k)] = e
    todo = [
        (str(out), seed, s, k, c, shard_size, s in ref_splits, curvature_filter)
        for s, k, c in plan
        if (s, k) not in done
    ]
    # a killed run leaves the temporaries of its atomic writes behind; this run owns the folder
    for name in (MANIFEST_NAME, STATS_NAME, *(f"{s}/shard-{k:05d}.npz" for s, k, _ in plan)):
        remove_stale_temporaries(out / name)

    def record(split: str, k: int, e: ShardEntry) -> None:
        done[(split, k)] = e
        man.shards = {s: [done[(s, kk)] for ss, kk, _ in plan if ss == s and (s, kk) in done] for s in man.planned}
        man.complete = len(done) == len(plan)
        man.write(out)

    man.shards = {s: [done[(s, kk)] for ss, kk, _ in plan if ss == s and (s, kk) in done] for s in man.planned}
    man.complete = len(done) == len(plan)
    man.write(out)
    total = sum(c for _, _, c in plan)
    bar = None
    # time left from the work done so far on this machine: shards weighted by their estimated
    # cost (a reference costs ~13 scenes), so the slow evaluation splits do not surprise at the end
    cost_left = sum(shard_cost(t[4], t[6]) for t in todo)
    cost_done = 0.0
    started = time.monotonic()
    if progress:
        bar = tqdm(
            total=total,
            initial=sum(e.count for e in done.values()),
            unit="scene",
            desc=f"feax generate {out.name}",
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} scenes [{elapsed}{postfix}]",
            dynamic_ncols=True,
        )
    n_workers = max(1, min(workers or (os.cpu_count() or 1), len(todo))) if todo else 1
    costs = {(t[2], t[3]): shard_cost(t[4], t[6]) for t in todo}

    def finish(r: dict) -> None:
        nonlocal cost_done
        record(r["split"], r["shard"], r["entry"])
        cost_done += costs.get((r["split"], r["shard"]), 0.0)
        if bar is not None:
            bar.update(r["entry"].count)
            if cost_done >= cost_left:
                bar.set_postfix_str("", refresh=False)
            elif cost_done > 0:
                rate = cost_done / max(time.monotonic() - started, 1e-6)
                bar.set_postfix_str(f"about {format_duration((cost_left - cost_done) / rate)} left", refresh=True)
        if on_shard is not None:
            on_shard(r)

    try:
        if n_workers == 1:
            for r in map(_work, todo):
                finish(r)
        else:
            ctx = mp.get_context("spawn" if os.name == "nt" else "fork")
            with ctx.Pool(n_workers, initializer=_init_worker) as pool:
                for r in pool.imap_unordered(_work, todo):
                    finish(r)
    finally:
        if bar is not None:
            bar.close()
    man.config = dict(config)
    if "train" in man.planned and man.planned["train"] > 0 and man.complete:
        files = [out / e.file for e in man.shards["train"]]
        write_stats(out, compute_expert_stats(np.stack([s.expert_future for s in read_scenes(f)]) for f in files))
    man.write(out)
    return man


def _mix() -> dict[str, float]:
    return dict(SCENE_MIX)


def rejection_summary(man: Manifest, split: str | None = None) -> dict:
    """Drafts, rejections and reasons over the manifest's shards (one split or all)."""
    drafts = 0
    reasons: Counter[str] = Counter()
    n = 0
    for s, entries in man.shards.items():
        if split is not None and s != split:
            continue
        for e in entries:
            drafts += e.drafts
            n += e.count
            reasons.update(e.rejected)
    rej = sum(reasons.values())
    return {
        "drafts": drafts,
        "accepted": n,
        "rejected": rej,
        "rate_percent": 100.0 * rej / max(1, drafts),
        "reasons": dict(reasons),
    }
