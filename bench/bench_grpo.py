"""Time split of one GRPO step (rollout, reward, update) at G = 8, on the grpo.yaml planner.

    python bench/bench_grpo.py [--config configs/grpo.yaml] [--scenes 8] [--group 8] [--repeats 3]
                               [--data DATASET_ROOT --split train] [--tiny]

A step is: `collect` = rollout (G stochastic DDIM chains per scene, no grad) + reward (the
config's rewards on the final trajectories), then update = the frozen reference's BC chains +
re-evaluated log-probs of all chains with gradients + backward + AdamW step. The baseline, run
in the same process on the same proposals, is the float64 NAVSIM v1 evaluation scorer, so the
reward's cost is also shown relative to plain evaluation scoring (given the same references). Weights are random (the
timings do not depend on them). Scenes: hand-built straight roads with traffic (reference
stored), or the first batch of a dataset split with --data. Scenes without a stored PDM-Closed
reference (the synthetic train split) pay the reference planner on their first visit; the
warm-up step shows that cost, the timed steps hit PDMSReward's reference cache.
Aim (issue 6): reward under 25 % of the step. Times are wall seconds (the module's own split of
`collect`) and, through bench/_timing.py, process CPU seconds of each part.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
from _timing import measure

ROOT = Path(__file__).resolve().parents[1]


def write_scenes(root: Path, n: int) -> Path:
    from feax.data.scene import write_shard
    from feax.testing import AgentSpec, straight_road_scene

    rng = np.random.default_rng(0)
    scenes = []
    for i in range(n):
        speed = float(rng.uniform(3.0, 14.0))
        agents = [
            AgentSpec(x=float(rng.uniform(12, 40)), y=float(rng.choice([0.0, 3.5])), speed=speed * 0.6, track_id=k + 1)
            for k in range(1 + i % 3)
        ]
        scenes.append(straight_road_scene(token=f"bench{i:03d}", speed=speed, num_lanes=2 + i % 2, agents=agents))
    for split in ("train", "val", "test"):
        write_shard(root / split / "shard-000.npz", scenes)
    return root


def scored_batch(model, batch):
    """The batch with the PDM-Closed references PDMSReward cached, so the baseline scores only."""
    from feax.rewards import PDMSReward

    for r in model.rewards:
        if isinstance(r, PDMSReward):
            return r._with_references(batch)
    return batch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "configs" / "grpo.yaml"))
    ap.add_argument("--scenes", type=int, default=8, help="scenes per step B (default 8, the config's)")
    ap.add_argument("--group", type=int, default=8, help="chains per scene G (default 8)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--data", help="dataset root to take the batch from (default: hand-built scenes)")
    ap.add_argument("--split", default="train", help="split of --data (default train)")
    ap.add_argument("--tiny", action="store_true", help="2 scenes x G = 2, 1 repeat: a smoke run, not a measurement")
    args = ap.parse_args(argv)
    if args.tiny:
        args.scenes, args.group, args.repeats = 2, 2, 1
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    from feax.evaluation import load_model
    from feax.rewards import PDMSReward
    from feax.scoring.pdm import PDMScorer

    with tempfile.TemporaryDirectory() as tmp:
        data = Path(args.data) if args.data else write_scenes(Path(tmp), args.scenes)
        model, dm = load_model(
            [args.config],
            overrides=[
                "--model.init_args.il_checkpoint=null",
                f"--model.init_args.group_size={args.group}",
                f"--data.init_args.root={data}",
                "--data.init_args.generate=false",
                f"--data.init_args.batch_size={args.scenes}",
                "--trainer.logger=false",
                f"--data.init_args.train_split={args.split}",
                "--data.init_args.verify_checksums=false",
            ],
        )
        dm.setup("fit")
        batch = next(iter(dm.train_dataloader()))
        model.planner.fit_normalizer(dm.stats) if not bool(model.planner.normalizer.ready) else None
    model.reference.load_state_dict(model.planner.state_dict())
    model.planner.eval()
    opt = torch.optim.AdamW(model.planner.parameters(), lr=model.lr)
    evaluation = PDMScorer()  # the baseline: float64 v1 scoring of the same proposals

    # warm-up step: the first visit of these scenes pays the PDM-Closed references (cached after)
    group = model.collect(batch)
    first_reward = group.timing["reward"]
    split: dict[str, list[float]] = {"rollout": [], "reward": []}

    def collect():
        nonlocal group
        group = model.collect(batch)
        for k in split:
            split[k].append(group.timing[k])

    def update():
        terms = model.compute_loss(batch, group, teacher)
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()

    t_collect = measure(collect, args.repeats, warmup=0)
    t_teacher = measure(lambda: model.teacher_chains(batch), args.repeats, warmup=0) if model.bc_weight > 0 else None
    teacher = model.teacher_chains(batch) if model.bc_weight > 0 else None
    t_update = measure(update, args.repeats, warmup=1)
    scored = scored_batch(model, batch)
    t_base = measure(lambda: evaluation.score(scored, group.rollout.trajectories), args.repeats, warmup=1)
    parts = {
        "rollout": split["rollout"],
        "reward": split["reward"],
        "teacher (BC chains)": [t_teacher.wall_s if t_teacher else 0.0],
        "log-probs + backward + step": [t_update.wall_s],
        "baseline: v1 scorer float64": [t_base.wall_s],
    }
    cpu = {
        "collect": t_collect.cpu_s,
        "teacher": t_teacher.cpu_s if t_teacher else 0.0,
        "update": t_update.cpu_s,
        "baseline": t_base.cpu_s,
    }

    med = {k: statistics.median(v) for k, v in parts.items()}
    step = sum(v for k, v in med.items() if not k.startswith("baseline"))
    rewards = ", ".join(f"{type(r).__name__}(w={r.weight:g})" for r in model.rewards)
    print(
        f"GRPO step on {Path(args.config).name}: B = {args.scenes} scenes x G = {args.group} chains, "
        f"{len(model.planner.inference_timesteps)} DDIM steps, rewards {rewards}, {args.threads} thread(s), "
        f"median of {args.repeats}"
    )
    print(f"{'part':<32}{'seconds':>10}{'share of step':>16}")
    for k, v in med.items():
        share = f"{v / step:>15.1%}" if not k.startswith("baseline") else f"{'(not in step)':>15}"
        print(f"{k:<32}{v:>10.3f} {share}")
    print(f"{'step total':<32}{step:>10.3f}")
    print(
        "process CPU seconds: "
        + ", ".join(f"{k} {v:.3f}" for k, v in cpu.items())
        + f"; reward / v1 scoring (wall) below, collect / baseline (CPU) {cpu['collect'] / max(cpu['baseline'], 1e-12):.2f}x"
    )
    print(
        f"reward on the first visit of these scenes (warm-up step): {first_reward:.3f} s "
        f"({first_reward / (step - med['reward'] + first_reward):.1%} of that step; {int(batch.has_reference.sum())}/{len(batch)} scenes had a stored reference)"
    )
    ratio = med["reward"] / med["baseline: v1 scorer float64"]
    print(f"reward / v1 float64 scoring of the same proposals: {ratio:.2f}x")
    has_pdms = any(isinstance(r, PDMSReward) for r in model.rewards)
    share = med["reward"] / step
    print(
        f"reward share {share:.1%} (aim < 25 %): {'met' if share < 0.25 else 'NOT met'}"
        + ("" if has_pdms else " (no PDMSReward in this config)")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
