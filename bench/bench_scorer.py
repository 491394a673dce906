"""Throughput of the batched PDM scorer (proposals/s), split into simulation and metrics.

Two scene families:

* dense: a 6-lane arterial crossing a 4-lane road, segmented every 25 m like a real map, lane
  boundaries sampled every 2 m (about 100 map polygons, 20-40 vertices each), 50 agents
  (vehicles on the lanes, pedestrians, static objects), like a busy NAVSIM scene;
* synthetic: scenes of the procedural generator (`feax.data.synthetic`).

K = 8 proposals per scene (the expert and perturbations). Every configuration is timed in
this process, so the printed ratios compare runs on the same (shared) machine; the reference
is the same scorer called one scene at a time (B = 1). Each row prints wall-clock and
process-CPU throughput; on a shared machine the CPU figure is the reliable per-core one. NAVSIM's own scorer is not run here:
its figure (about 44 proposals/s per core on dense scenes, from the issue) is quoted only to
put the absolute numbers in context.

The whole-process figure (`--process-scenes N`, default 1000) writes N dense scenes and an
8-proposal file to a temporary folder with feax's writers and runs `feax score` on them in a
child process with its default options, counting the child's CPU seconds from start-up to exit
(imports, reading, scoring, writing): what a user gets, as against the scorer's core above.

    python bench/bench_scorer.py [--quick] [--tiny] [--threads 1] [--batches 1,8,32,128,512] [--process-scenes 1000]
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _timing import measure

from feax.data.scene import Scene, collate_scenes
from feax.scoring import PDMScorer
from feax.scoring.pdm import score_states
from feax.types import NUM_AGENT_STEPS, AgentType, PolygonType

NAVSIM_PER_CORE = 44.0  # proposals/s per core, NAVSIM's scorer on dense scenes (issue 4; not measured here)
K = 8


# --------------------------------------------------------------------------------------------
# Dense scenes
# --------------------------------------------------------------------------------------------
def _strip(x0: float, x1: float, y0: float, y1: float, step: float = 2.0, axis: int = 0) -> np.ndarray:
    """A rectangle whose long sides are sampled every `step` m (like map boundaries)."""
    n = max(2, int(math.ceil((x1 - x0) / step)) + 1)
    xs = np.linspace(x0, x1, n)
    ring = np.concatenate([np.stack([xs, np.full(n, y0)], -1), np.stack([xs[::-1], np.full(n, y1)], -1)])
    return ring if axis == 0 else ring[:, ::-1].copy()


def dense_scene(rng: np.random.Generator, token: str) -> Scene:
    polys, types, ids = [], [], []
    lane_w = 3.5
    nid = [1000]

    def add(ring, t):
        polys.append(ring.astype(np.float32))
        types.append(t)
        ids.append(nid[0])
        nid[0] += 1
        return nid[0] - 1

    route = []
    # arterial along x: 3 lanes each way, y in [-3 lane_w - lane_w/2 ... 3 lane_w - lane_w/2]; ego in lane 0
    ylo, yhi = -3.5 * lane_w, 2.5 * lane_w
    # road pieces up to the intersection's edges at x = -15 and x = 10 (no gap the ego drives into)
    pieces = [(-100, -75), (-75, -50), (-50, -25), (-25, -15), (10, 25), (25, 50), (50, 75), (75, 100)]
    for x0, x1 in pieces:
        add(_strip(x0, x1, ylo, yhi), PolygonType.ROADBLOCK)
        for k in range(6):
            lid = add(_strip(x0, x1, ylo + k * lane_w, ylo + (k + 1) * lane_w), PolygonType.LANE)
            if k == 3:
                route.append(lid)
    # crossing road along y: 2 lanes each way
    for ys in range(-100, 100, 25):
        y0, y1 = max(ys, -100), ys + 25
        if y1 > ylo and y0 < yhi:
            continue
        add(_strip(y0, y1, -15, 10, axis=1), PolygonType.ROADBLOCK)
        for k in range(4):
            add(_strip(y0, y1, -15 + k * 6.25, -15 + (k + 1) * 6.25, axis=1), PolygonType.LANE)
    add(np.array([[-15, ylo], [10, ylo], [10, yhi], [-15, yhi]], np.float32), PolygonType.INTERSECTION)
    # lane connectors through the intersection (straight and turning, curved: 30 vertices)
    for k in range(6):
        lid = add(_strip(-15, 10, ylo + k * lane_w, ylo + (k + 1) * lane_w, step=1.0), PolygonType.LANE_CONNECTOR)
        if k == 3:
            route.append(lid)
    for sgn in (-1, 1):  # right turns: quarter annuli of 15 + 15 vertices
        phi = np.linspace(-math.pi / 2, 0, 15) if sgn > 0 else np.linspace(0, math.pi / 2, 15)
        c = np.array([-15.0, yhi if sgn > 0 else ylo])
        inner = c + 4.0 * np.stack([np.cos(phi), np.sin(phi)], -1)
        outer = c + 7.5 * np.stack([np.cos(phi), np.sin(phi)], -1)
        add(np.concatenate([inner, outer[::-1]]), PolygonType.LANE_CONNECTOR)
    # car parks beside the arterial
    add(_strip(-90, -40, yhi + 2, yhi + 30), PolygonType.CARPARK_AREA)
    add(_strip(30, 90, ylo - 30, ylo - 2), PolygonType.CARPARK_AREA)
    offsets = np.cumsum([0] + [len(p) for p in polys]).astype(np.int64)
    # centerline: lane 3 (y = 0) from -30 to 100 m at 1 m
    cx = np.arange(-30.0, 100.0, 1.0)
    centerline = np.stack([cx, np.zeros_like(cx), np.zeros_like(cx)], -1).astype(np.float32)
    # agents: 30 vehicles on the lanes, 10 pedestrians, 10 static objects
    speed = float(rng.uniform(6, 14))
    n = 50
    boxes = np.zeros((NUM_AGENT_STEPS, n, 5), np.float32)
    atypes = np.zeros(n, np.int8)
    vel = np.zeros((n, 2), np.float32)
    t = np.arange(NUM_AGENT_STEPS) * 0.1
    for i in range(n):
        if i < 30:
            lane = int(rng.integers(0, 6))
            y = ylo + (lane + 0.5) * lane_w
            x = float(rng.uniform(-90, 90))
            if abs(y) < 1e-6 and -8 < x < 25:
                x += 30.0  # keep the ego's own lane clear near t0
            direction = 1.0 if lane >= 3 else -1.0
            v = float(rng.uniform(0, 15)) * direction
            h = 0.0 if direction > 0 else math.pi
            dims = (4.6, 1.9)
            ty = AgentType.VEHICLE
        elif i < 40:
            x, y = float(rng.uniform(-60, 60)), float(rng.choice([ylo - 1.5, yhi + 1.5]))
            v, h, dims, ty = float(rng.uniform(0, 1.5)), 0.0, (0.6, 0.6), AgentType.PEDESTRIAN
        else:
            x, y = float(rng.uniform(-60, 90)), float(rng.choice([ylo + 0.4, yhi - 0.4]))
            v, h, dims, ty = 0.0, 0.0, (0.5, 0.5), AgentType.TRAFFIC_CONE
        boxes[:, i, 0] = x + v * t * (1 if h == 0 else 1)
        boxes[:, i, 1] = y
        boxes[:, i, 2] = h
        boxes[:, i, 3:] = dims
        atypes[i] = ty
        vel[i] = (v, 0.0)
    tt = np.arange(1, 9) * 0.5
    expert = np.stack([speed * tt, np.zeros(8), np.zeros(8)], -1).astype(np.float32)
    tr = np.arange(NUM_AGENT_STEPS) * 0.1
    ref = np.stack([speed * tr, np.zeros_like(tr), np.zeros_like(tr)], -1).astype(np.float32)
    th = np.arange(-3, 1) * 0.5
    return Scene(
        token=token,
        log_name="bench",
        ego_history=np.stack([speed * th, 0 * th, 0 * th], -1).astype(np.float32),
        ego_velocity=np.array([speed, 0.0], np.float32),
        ego_acceleration=np.zeros(2, np.float32),
        driving_command=np.array([0, 1, 0, 0], np.float32),
        expert_future=expert,
        polygon_vertices=np.concatenate(polys).astype(np.float32),
        polygon_offsets=offsets,
        polygon_types=np.array(types, np.int8),
        polygon_ids=np.array(ids, np.int64),
        route_lane_ids=np.array(route, np.int64),
        centerline=centerline,
        agent_boxes=boxes,
        agent_valid=np.ones((NUM_AGENT_STEPS, n), bool),
        agent_types=atypes,
        agent_velocity=vel,
        agent_ids=np.arange(1, n + 1, dtype=np.int64),
        reference_trajectory=ref,
        speed_limit=15.0,
    )


def proposals_for(scenes, rng: np.random.Generator) -> torch.Tensor:
    """(B, 8, 8, 3): the expert plus lateral offsets, speed changes and noise."""
    out = []
    t = np.arange(1, 9) * 0.5
    for s in scenes:
        e = s.expert_future.astype(np.float64)
        props = [e]
        for _ in range(K - 1):
            p = e.copy()
            p[:, :2] *= rng.uniform(0.5, 1.2)
            p[:, 1] += rng.uniform(-3, 3) * (t / 4.0)
            p += rng.normal(0, 0.15, p.shape) * [1, 1, 0.05]
            props.append(p)
        out.append(np.stack(props))
    return torch.from_numpy(np.stack(out))


def synthetic_scenes(n: int, seed: int = 0):
    from feax.data.synthetic.generate import generate_shard_scenes

    scenes, _, _ = generate_shard_scenes(seed, "train", 0, n, n, with_reference=True)
    return scenes


# --------------------------------------------------------------------------------------------
# Timing (bench/_timing.py: median wall and process-CPU seconds after a warm-up call)
# --------------------------------------------------------------------------------------------
WARMUP = 1  # untimed calls before each measurement (lazy matrices, allocator); 0 with --tiny


def _time(fn, repeat: int) -> tuple[float, float]:
    """(median wall s, median process CPU s) of `repeat` calls after WARMUP untimed ones.

    CPU time counts only this process's work, so it is the honest per-core figure on a machine
    shared with other jobs; wall time is what a user waits.
    """
    t = measure(fn, repeat, warmup=WARMUP)
    return t.wall_s, t.cpu_s


def run_family(name: str, scenes, batches, dtype: str, repeat: int, rng) -> None:
    scorer = PDMScorer(dtype=dtype)
    threads = torch.get_num_threads()
    print(
        f"\n== {name} scenes, {dtype}, {threads} thread(s): polygons/scene {np.mean([s.num_polygons for s in scenes]):.0f}, "
        f"vertices/polygon {np.mean([np.diff(s.polygon_offsets).mean() for s in scenes]):.1f}, agents/scene {np.mean([s.num_agents for s in scenes]):.0f}"
    )
    print(
        f"{'B':>5} {'props':>6} {'wall s':>7} {'props/s':>8} {'CPU s':>7} {'props/CPU-s':>11} {'sim %':>6} {'metrics %':>9} {'x B=1':>6} {'x NAVSIM/core':>13}"
    )
    base = None
    for B in batches:
        chosen = [scenes[i % len(scenes)] for i in range(B)]
        batch = collate_scenes(chosen)
        traj = proposals_for(chosen, rng)
        reps = repeat if B >= 64 or WARMUP == 0 else repeat + 2
        wall, cpu = _time(lambda batch=batch, traj=traj: scorer.score(batch, traj), reps)
        _, sim = _time(lambda batch=batch, traj=traj: scorer.simulate(batch, traj), reps)
        states = scorer.simulate(batch, traj)
        n = scorer.chunk_scenes  # the scorer evaluates the metrics in chunks of scenes
        chunks = [(batch.select(slice(i, i + n)), states[i : i + n]) for i in range(0, B, n)]
        _, metrics = _time(lambda chunks=chunks: [score_states(b, st) for b, st in chunks], reps)
        per_cpu = B * K / cpu
        base = base or per_cpu
        print(
            f"{B:>5} {B * K:>6} {wall:7.3f} {B * K / wall:8.0f} {cpu:7.3f} {per_cpu:11.0f} {100 * sim / cpu:6.1f} {100 * metrics / cpu:9.1f} "
            f"{per_cpu / base:6.1f} {per_cpu / NAVSIM_PER_CORE:13.1f}"
        )


def breakdown(scenes, B: int, dtype: str, repeat: int, name: str = "dense") -> None:
    """CPU seconds of the scorer's parts at one batch size."""
    from feax.scoring.pdm import (
        collision_metrics,
        comfort_checks,
        driving_direction_compliance,
        ego_area_flags,
        raw_progress,
    )

    chosen = [scenes[i % len(scenes)] for i in range(B)]
    batch = collate_scenes(chosen)
    traj = proposals_for(chosen, np.random.default_rng(1))
    scorer = PDMScorer(dtype=dtype)
    n = scorer.chunk_scenes  # metric parts are timed on the chunks the scorer itself uses
    chunks = []
    for i in range(0, B, n):
        b, tr = batch.select(slice(i, i + n)), traj[i : i + n]
        st = scorer.simulate(b, tr)
        chunks.append((b, tr, st, ego_area_flags(b, st)))

    def over(fn):
        return lambda: [fn(*c) for c in chunks]

    parts = {
        "simulation (interp + fits + LQR/bicycle)": lambda: scorer.simulate(batch, traj),  # one pass, as in score()
        "ego-area flags (point in polygon)": over(lambda b, tr, st, fl: ego_area_flags(b, st)),
        "NC + TTC (boxes)": over(lambda b, tr, st, fl: collision_metrics(b, st, fl)),
        "comfort (SG matmuls)": over(lambda b, tr, st, fl: comfort_checks(st)),
        "progress (projection)": over(lambda b, tr, st, fl: raw_progress(b, st)),
        "DDC": over(lambda b, tr, st, fl: driving_direction_compliance(st, fl["oncoming"])),
    }
    _, total = _time(lambda: scorer.score(batch, traj), repeat)
    print(f"\n== where the time goes: {name}, B = {B} ({B * K} proposals), {dtype}, CPU seconds (total {total:.3f})")
    for name, fn in parts.items():
        _, c = _time(fn, repeat)
        print(f"  {name:<42} {c:7.3f}  {100 * c / total:5.1f} %")


def whole_process(n: int, extra: list[str]) -> None:
    """`feax score` on n dense scenes x K proposals in a child process: CPU seconds, start to exit."""
    from feax.data.scene import write_shard

    scenes = [dense_scene(np.random.default_rng(i), f"dense{i:05d}") for i in range(n)]
    traj = proposals_for(scenes, np.random.default_rng(0)).numpy().astype(np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "scenes").mkdir()
        for k in range(0, n, 250):
            write_shard(root / "scenes" / f"shard-{k // 250:05d}.npz", scenes[k : k + 250])
        np.savez(root / "props.npz", tokens=np.array([s.token for s in scenes]), trajectories=traj)
        cmd = [sys.executable, "-m", "feax.cli", "score", "--scenes", str(root / "scenes")]
        cmd += ["--proposals", str(root / "props.npz"), "--out", str(root / "s.csv"), *extra]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        wall = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=dict(os.environ))
        wall = time.perf_counter() - wall
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    props = n * K
    print(
        f"\n== whole process: feax score {' '.join(extra) or '(default options)'} on {n} dense scenes x {K} proposals: "
        f"{cpu:.1f} CPU s, {wall:.1f} s wall -> {props / cpu:.0f} proposals per CPU-second "
        f"({props / cpu / NAVSIM_PER_CORE:.1f}x NAVSIM per core), {props / wall:.0f} per wall-second"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1 gives clean per-core figures)")
    ap.add_argument("--batches", default="1,8,32,128,512")
    ap.add_argument("--quick", action="store_true", help="small batches only")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-synthetic", action="store_true")
    ap.add_argument("--breakdown-only", action="store_true", help="only the per-part split at the largest batch")
    ap.add_argument(
        "--tiny", action="store_true", help="one scene per family, B = 1, no warm-up: a smoke run, not a measurement"
    )
    ap.add_argument(
        "--process-scenes", type=int, default=1000, help="dense scenes for the whole-process `feax score` run (0: skip)"
    )
    args = ap.parse_args(argv)
    global WARMUP
    batches = [1, 8, 32] if args.quick else [int(b) for b in args.batches.split(",")]
    n_dense, n_syn, WARMUP = 16, 32, 1
    if args.tiny:
        batches, args.repeat, n_dense, n_syn, WARMUP = [1], 1, 1, 1, 0
        args.process_scenes = min(args.process_scenes, 4)
    rng = np.random.default_rng(0)
    dense = [dense_scene(np.random.default_rng(i), f"dense{i}") for i in range(n_dense)]
    print(
        f"torch {torch.__version__}, K = {K} proposals per scene; NAVSIM reference: {NAVSIM_PER_CORE:.0f} proposals/s per core (quoted)"
    )
    syn = None if args.no_synthetic else synthetic_scenes(n_syn)
    # for the timings (the generator runs single-threaded and restores the caller's count)
    torch.set_num_threads(args.threads)
    if not args.breakdown_only:
        for dtype in ("float64", "float32"):
            run_family("dense", dense, batches, dtype, args.repeat, rng)
        if syn is not None:
            run_family("synthetic", syn, batches, "float64", args.repeat, rng)
    breakdown(dense, max(batches), "float64", args.repeat)
    if syn is not None:
        breakdown(syn, max(batches), "float64", args.repeat, "synthetic")
    if args.process_scenes > 0:
        whole_process(args.process_scenes, [])
    return 0


if __name__ == "__main__":
    sys.exit(main())
