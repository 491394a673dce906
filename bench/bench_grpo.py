"""Time split of one GRPO step (rollout, reward, update) at G = 8, on the grpo.yaml planner.

    python bench/bench_grpo.py [--config configs/grpo.yaml] [--scenes 8] [--group 8] [--repeats 3]
                               [--data DATASET_ROOT --split train]

A step is: `collect` = rollout (G stochastic DDIM chains per scene, no grad) + reward (the
config's rewards on the final trajectories), then update = the frozen reference's BC chains +
re-evaluated log-probs of all chains with gradients + backward + AdamW step. The baseline, run
in the same process on the same proposals, is the float64 NAVSIM v1 evaluation scorer, so the
reward's cost is also shown relative to plain evaluation scoring (given the same references). Weights are random (the
timings do not depend on them). Scenes: hand-built straight roads with traffic (reference
stored), or the first batch of a dataset split with --data. Scenes without a stored PDM-Closed
reference (the synthetic train split) pay the reference planner on their first visit; the
warm-up step shows that cost, the timed steps hit PDMSReward's reference cache.
Aim (issue 6): reward under 25 % of the step.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def write_scenes(root: Path, n: int) -> Path:
    from feax.data.scene import write_shard
    from feax.testing import AgentSpec, straight_road_scene

    rng = np.random.default_rng(0)
    scenes = []
    for i in range(n):
        speed = float(rng.uniform(3.0, 14.0))
        agents = [AgentSpec(x=float(rng.uniform(12, 40)), y=float(rng.choice([0.0, 3.5])), speed=speed * 0.6, track_id=k + 1) for k in range(1 + i % 3)]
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
    args = ap.parse_args(argv)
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
                "--model.init_args.il_checkpoint=null", f"--model.init_args.group_size={args.group}",
                f"--data.init_args.root={data}", "--data.init_args.generate=false",
                f"--data.init_args.batch_size={args.scenes}", "--trainer.logger=false",
                f"--data.init_args.train_split={args.split}", "--data.init_args.verify_checksums=false",
            ],
        )
        dm.setup("fit")
        batch = next(iter(dm.train_dataloader()))
        model.planner.fit_normalizer(dm.stats) if not bool(model.planner.normalizer.ready) else None
    model.reference.load_state_dict(model.planner.state_dict())
    model.planner.eval()
    opt = torch.optim.AdamW(model.planner.parameters(), lr=model.lr)
    evaluation = PDMScorer()  # the baseline: float64 v1 scoring of the same proposals

    parts: dict[str, list[float]] = {"rollout": [], "reward": [], "teacher (BC chains)": [], "log-probs + backward + step": [], "baseline: v1 scorer float64": []}
    for rep in range(args.repeats + 1):  # the first is warm-up
        t0 = time.perf_counter()
        group = model.collect(batch)
        t1 = time.perf_counter()
        teacher = model.teacher_chains(batch) if model.bc_weight > 0 else None
        t2 = time.perf_counter()
        terms = model.compute_loss(batch, group, teacher)
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        t3 = time.perf_counter()
        evaluation.score(scored_batch(model, batch), group.rollout.trajectories)
        t4 = time.perf_counter()
        if rep == 0:
            first_reward = group.timing["reward"]
            continue
        parts["rollout"].append(group.timing["rollout"])
        parts["reward"].append(group.timing["reward"])
        parts["teacher (BC chains)"].append(t2 - t1)
        parts["log-probs + backward + step"].append(t3 - t2)
        parts["baseline: v1 scorer float64"].append(t4 - t3)
        del t0

    med = {k: statistics.median(v) for k, v in parts.items()}
    step = sum(v for k, v in med.items() if not k.startswith("baseline"))
    rewards = ", ".join(f"{type(r).__name__}(w={r.weight:g})" for r in model.rewards)
    print(f"GRPO step on {Path(args.config).name}: B = {args.scenes} scenes x G = {args.group} chains, "
          f"{len(model.planner.inference_timesteps)} DDIM steps, rewards {rewards}, {args.threads} thread(s), "
          f"median of {args.repeats}")
    print(f"{'part':<32}{'seconds':>10}{'share of step':>16}")
    for k, v in med.items():
        share = f"{v / step:>15.1%}" if not k.startswith("baseline") else f"{'(not in step)':>15}"
        print(f"{k:<32}{v:>10.3f} {share}")
    print(f"{'step total':<32}{step:>10.3f}")
    print(f"reward on the first visit of these scenes (warm-up step): {first_reward:.3f} s "
          f"({first_reward / (step - med['reward'] + first_reward):.1%} of that step; {int(batch.has_reference.sum())}/{len(batch)} scenes had a stored reference)")
    ratio = med["reward"] / med["baseline: v1 scorer float64"]
    print(f"reward / v1 float64 scoring of the same proposals: {ratio:.2f}x")
    has_pdms = any(isinstance(r, PDMSReward) for r in model.rewards)
    share = med["reward"] / step
    print(f"reward share {share:.1%} (aim < 25 %): {'met' if share < 0.25 else 'NOT met'}" + ("" if has_pdms else " (no PDMSReward in this config)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
