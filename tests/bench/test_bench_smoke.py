"""Every bench script runs at its --tiny size (so none can rot unnoticed). Smoke runs only: the
figures they print are not measurements and are not checked, their shape is."""

from __future__ import annotations

import importlib.util
import re

import pytest
import torch

from tests.helpers import REPO

BENCH = REPO / "bench"


@pytest.fixture
def run_bench(monkeypatch, capsys):
    """run_bench(name, *args) -> stdout of bench/<name>.py's main([*args]) (asserting exit code 0)."""
    monkeypatch.syspath_prepend(str(BENCH))  # the scripts import their shared helper as `_timing`
    threads = torch.get_num_threads()

    def run(name: str, *args: str) -> str:
        spec = importlib.util.spec_from_file_location(f"bench_smoke_{name}", BENCH / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        capsys.readouterr()
        assert module.main(list(args)) == 0
        return capsys.readouterr().out

    yield run
    torch.set_num_threads(threads)  # benches set their own thread count


def test_every_bench_script_has_a_smoke_test():
    scripts = sorted(p.stem for p in BENCH.glob("*.py") if not p.stem.startswith("_"))
    tested = sorted(re.findall(r'run_bench\("(\w+)"', (REPO / "tests" / "bench" / "test_bench_smoke.py").read_text()))
    assert scripts == sorted(set(tested))


def test_bench_feasibility(run_bench):
    out = run_bench("bench_feasibility", "--tiny")
    assert "denoiser forward, B*G rows (baseline)" in out and "x baseline" in out
    assert re.search(r"planner\.sample, guidance on last 3 steps\s+[\d.]+\s+[\d.]+\s+[\d.]+", out)


def test_bench_planner(run_bench):
    out = run_bench("bench_planner", "--tiny")
    assert re.search(r"train_samples_per_s\s+[\d.]+ \(\s*1\.00x\)", out)
    assert "sample_b2_guided_ms" in out


def test_bench_scorer_sets_the_threads_it_is_asked_for(run_bench):
    # the synthetic generator runs single-threaded inside; the timings must run at --threads
    out = run_bench("bench_scorer", "--tiny", "--threads", "2")
    assert torch.get_num_threads() == 2
    families = re.findall(r"== (\w+) scenes, (float\d+), (\d+) thread\(s\)", out)
    assert families == [("dense", "float64", "2"), ("dense", "float32", "2"), ("synthetic", "float64", "2")]
    assert "where the time goes: synthetic" in out
    # and the whole-process figure: feax score in a child process, proposals per CPU-second
    assert re.search(
        r"== whole process: feax score .* on 4 dense scenes x 8 proposals: .* proposals per CPU-second", out
    )


def test_bench_grpo(run_bench):
    out = run_bench("bench_grpo", "--tiny")
    assert "B = 2 scenes x G = 2 chains" in out and re.search(r"reward share [\d.]+%", out)


def test_bench_generate(run_bench):
    out = run_bench("bench_generate", "--tiny")
    assert "1. one core:" in out and "3. PDM-Closed reference:" in out


def test_figure_feasibility(run_bench, tmp_path):
    out = run_bench("figure_feasibility", "--tiny", "--out", str(tmp_path / "fig.png"))
    assert (tmp_path / "fig.png").stat().st_size > 0 and "wrote" in out


def test_bench_read(run_bench):
    out = run_bench("bench_read", "--tiny", "--before", "HEAD")
    assert "2 file(s), 6 scenes" in out and "read_scenes at HEAD" in out
    assert re.search(r"after / before: [\d.]+", out)


def test_bench_encoders(run_bench):
    out = run_bench("bench_encoders", "--tiny")
    assert re.search(r"metric\s+raster\s+vector\s+raster\+vector", out)
    assert re.search(r"train_step_ms\s+[\d.]+ \(\s*1\.00x\)\s+[\d.]+ \(\s*[\d.]+x\)", out)
    # the vector encoder needs no raster: nothing to featurise outside its forward
    assert re.search(r"featurise_ms_per_batch\s+[\d.]+ \(\s*1\.00x\)\s+0\.00 ", out)
    assert re.search(r"select_G2_ms_per_scene\s+[\d.]+", out)
