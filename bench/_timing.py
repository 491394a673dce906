"""The timing helper of every bench: median wall and process-CPU seconds, and ratios to a baseline
measured in the same process.

On a machine shared with other jobs, wall time of a call includes time spent waiting for a core;
the process's CPU time does not (it sums all of this process's threads), so CPU seconds are the
steadier figure on a CPU. On CUDA only wall time (after a synchronise) means anything.

Benches are scripts (``python bench/bench_x.py``), so they import this module as ``_timing``.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Timing:
    """Medians over the timed repeats of one measured call.

    Attributes:
        wall_s: median wall-clock seconds.
        cpu_s: median process CPU seconds (all threads).
        repeats: number of timed calls.
    """

    wall_s: float
    cpu_s: float
    repeats: int

    def seconds(self, device: torch.device | str = "cpu") -> float:
        """The figure to compare: CPU seconds on a CPU, wall seconds on CUDA."""
        return self.wall_s if torch.device(device).type == "cuda" else self.cpu_s

    def ratio(self, baseline: Timing, device: torch.device | str = "cpu") -> float:
        """This timing over `baseline`'s (same clock, see `seconds`)."""
        return self.seconds(device) / max(baseline.seconds(device), 1e-12)


def _sync(device: torch.device | str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def measure(fn: Callable[[], object], repeats: int = 5, warmup: int = 1, device: torch.device | str = "cpu") -> Timing:
    """Time `repeats` calls of `fn` after `warmup` untimed ones (lazy allocations, caches)."""
    return measure_interleaved([fn], repeats, warmup, device)[0]


def measure_interleaved(
    fns: Sequence[Callable[[], object]], repeats: int = 5, warmup: int = 1, device: torch.device | str = "cpu"
) -> list[Timing]:
    """Time several calls round-robin, so a change of machine load hits all of them alike."""
    if repeats < 1 or warmup < 0:
        raise ValueError(f"repeats must be >= 1 and warmup >= 0, got {repeats} and {warmup}")
    for _ in range(warmup):
        for fn in fns:
            fn()
    walls: list[list[float]] = [[] for _ in fns]
    cpus: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            _sync(device)
            w, c = time.perf_counter(), time.process_time()
            fn()
            _sync(device)
            walls[i].append(time.perf_counter() - w)
            cpus[i].append(time.process_time() - c)
    return [Timing(statistics.median(w), statistics.median(c), repeats) for w, c in zip(walls, cpus)]


def clock_name(device: torch.device | str = "cpu") -> str:
    """What `Timing.seconds` reports on `device`, for table headers."""
    if torch.device(device).type == "cuda":
        return f"{torch.cuda.get_device_name(device)}, wall time"
    return f"cpu ({torch.get_num_threads()} torch thread(s)), process CPU time"


def ratio_table(rows: Sequence[tuple[str, Timing]], baseline: Timing, device: torch.device | str = "cpu") -> str:
    """Rows of name, ms (the device's clock), wall ms and the ratio to `baseline`."""
    width = max([len(n) for n, _ in rows] + [10]) + 2
    lines = [f"{'item':<{width}}{'ms':>10}{'wall ms':>10}{'x baseline':>12}"]
    for name, t in rows:
        lines.append(
            f"{name:<{width}}{1e3 * t.seconds(device):>10.3f}{1e3 * t.wall_s:>10.3f}{t.ratio(baseline, device):>12.3f}"
        )
    return "\n".join(lines)
