"""NAVSIM v1.1's own scores of the conformance set (tests/fixtures/pdms-conformance) are reproduced."""

import csv

import numpy as np
import torch

from feax.cli import main
from feax.data.scene import collate_scenes, load_scenes
from feax.scoring import PDMScorer
from tests.helpers import CONFORMANCE as DATA

DISCRETE = ("nc", "dac", "ddc", "ttc", "comfort")
CONTINUOUS = ("ep", "pdms")


def _expected():
    return list(csv.DictReader(open(DATA / "navsim_v1.1_scores.csv")))


def _check(rows_got: dict, rows_want: list[dict]):
    assert len(rows_want) == 80
    for want in rows_want:
        got = rows_got[(want["token"], str(want["proposal"]))]
        where = f"{want['token']} proposal {want['proposal']} ({want['name']})"
        for k in DISCRETE:
            assert float(got[k]) == float(want[k]), (where, k, got[k], want[k])
        for k in CONTINUOUS:
            assert abs(float(got[k]) - float(want[k])) <= 1e-6, (where, k, got[k], want[k])
        assert abs(float(got["progress_m"]) - float(want["progress_m"])) <= 1e-5, where


def test_scorer_reproduces_navsim_v11():
    scenes = {s.token: s for s in load_scenes(DATA / "scenes")}
    props = np.load(DATA / "proposals.npz")
    tokens = [str(t) for t in props["tokens"]]
    res = PDMScorer().score(collate_scenes([scenes[t] for t in tokens]), torch.from_numpy(props["trajectories"]))
    got = {}
    for b, t in enumerate(tokens):
        for g in range(props["trajectories"].shape[1]):
            got[(t, str(g))] = {k: float(getattr(res, k)[b, g]) for k in (*DISCRETE, *CONTINUOUS, "progress_m")}
    _check(got, _expected())


def test_feax_score_cli_reproduces_navsim_v11(tmp_path):
    out = tmp_path / "scores.csv"
    rc = main(
        [
            "score",
            "--scenes",
            str(DATA / "scenes"),
            "--proposals",
            str(DATA / "proposals.npz"),
            "--out",
            str(out),
            "--batch-size",
            "3",
        ]
    )
    assert rc == 0
    rows = list(csv.DictReader(open(out)))
    assert list(rows[0]) == [
        "token",
        "proposal",
        "name",
        "reference",
        "nc",
        "dac",
        "ddc",
        "ttc",
        "ep",
        "comfort",
        "pdms",
        "progress_m",
    ]
    with np.load(DATA / "proposals.npz") as z:  # the file's names: the CSV joins on them
        names = {(str(t), str(k)): str(n) for t, row in zip(z["tokens"], z["names"]) for k, n in enumerate(row)}
    assert all(r["name"] == names[(r["token"], r["proposal"])] and r["reference"] == "stored" for r in rows)
    _check({(r["token"], r["proposal"]): r for r in rows}, _expected())


def test_scenes_scored_alone_equal_scenes_scored_in_one_padded_batch():
    scenes = {s.token: s for s in load_scenes(DATA / "scenes")}
    props = np.load(DATA / "proposals.npz")
    tokens = [str(t) for t in props["tokens"]]
    traj = torch.from_numpy(props["trajectories"])
    scorer = PDMScorer()
    together = scorer.score(collate_scenes([scenes[t] for t in tokens]), traj)
    for b in (1, 4, 7):  # curve (long polygons), stopped lead (agents), car park
        alone = scorer.score(collate_scenes([scenes[tokens[b]]]), traj[b : b + 1])
        for k in ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms", "progress_m"):
            assert torch.equal(getattr(alone, k)[0], getattr(together, k)[b]), (tokens[b], k)


def test_float32_option_on_the_conformance_set():
    scenes = {s.token: s for s in load_scenes(DATA / "scenes")}
    props = np.load(DATA / "proposals.npz")
    tokens = [str(t) for t in props["tokens"]]
    batch = collate_scenes([scenes[t] for t in tokens])
    r64 = PDMScorer().score(batch, torch.from_numpy(props["trajectories"]))
    r32 = PDMScorer(dtype="float32").score(batch, torch.from_numpy(props["trajectories"]))
    assert r32.pdms.dtype == torch.float32
    same = torch.stack([getattr(r32, k).double() == getattr(r64, k) for k in DISCRETE]).all(0)
    # measured: no subscore flips on this set (float32 could flip one sitting exactly on a bound)
    assert bool(same.all())
    assert (r32.pdms.double() - r64.pdms).abs().max() < 1e-5


def test_chunked_scoring_equals_one_pass():
    scenes = {s.token: s for s in load_scenes(DATA / "scenes")}
    props = np.load(DATA / "proposals.npz")
    tokens = [str(t) for t in props["tokens"]]
    batch = collate_scenes([scenes[t] for t in tokens])
    traj = torch.from_numpy(props["trajectories"])
    one = PDMScorer(chunk_scenes=64).score(batch, traj)
    chunked = PDMScorer(chunk_scenes=3).score(batch, traj)
    for k in ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms", "failed"):
        assert torch.equal(getattr(one, k), getattr(chunked, k)), k
    # BLAS blocking differs with the batch size: the last bits of the states may too
    assert torch.allclose(one.states, chunked.states, rtol=0, atol=1e-12)
    assert torch.allclose(one.progress_m, chunked.progress_m, rtol=0, atol=1e-12)
    assert torch.equal(one.reference.pdms, chunked.reference.pdms)
