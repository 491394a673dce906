"""Small scene datasets on disk for module / config tests (hand-built scenes from feax.testing)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from feax.data.scene import write_shard
from feax.testing import AgentSpec, straight_road_scene


def varied_scenes(n: int, prefix: str, seed: int = 0):
    """Straight-road scenes with varied speed, lane count and a lead vehicle in some."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        speed = float(rng.uniform(2.0, 14.0))
        agents = [AgentSpec(x=float(rng.uniform(15, 40)), y=0.0, speed=speed * 0.5, track_id=1)] if i % 3 == 0 else []
        t = np.arange(1, 9, dtype=np.float32) * 0.5
        c = float(rng.uniform(-0.06, 0.06))  # gentle lateral drift, at most ~1 m at 4 s
        fut = np.stack([speed * t, c * t**2, np.arctan2(2 * c * t, speed)], -1).astype(np.float32)
        out.append(straight_road_scene(token=f"{prefix}{i:04d}", speed=speed, num_lanes=1 + i % 2, agents=agents, expert_future=fut))
    return out


def write_dataset(root: Path, sizes=None) -> Path:
    """root/{train,val,test}/shard-000.npz; returns root."""
    sizes = sizes or {"train": 16, "val": 8, "test": 8}
    for k, (split, n) in enumerate(sizes.items()):
        write_shard(Path(root) / split / "shard-000.npz", varied_scenes(n, f"{split}-", seed=k))
    return Path(root)
