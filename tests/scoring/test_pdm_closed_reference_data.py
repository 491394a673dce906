"""PDM-Closed and scores without stored references, against navsim v1.1's own PDM-Closed.

Data: `tests/fixtures/pdm-closed-navsim` (see its README): references and scores computed by
navsim's unmodified planner and scorer on these scene files.
"""

import csv

import numpy as np
import torch

from feax.data.scene import collate_scenes, read_scenes
from feax.scoring import PDMScorer
from feax.scoring.pdm_closed import pdm_closed
from tests.helpers import CONFORMANCE as CONF
from tests.helpers import FIXTURES

NAV = FIXTURES / "pdm-closed-navsim"


def _conformance_scenes():
    return [s for f in sorted((CONF / "scenes").glob("*.npz")) for s in read_scenes(f)]


def _compare(scenes, expected):
    by = {s.token: s for s in scenes}
    order = [by[str(t)] for t in expected["tokens"]]
    out = pdm_closed(order)
    assert out.choice.tolist() == expected["choice"].tolist()
    diff = (out.trajectory - torch.from_numpy(expected["trajectories"])).abs()
    assert float(diff.max()) < 1e-9


def test_synthetic_scenes_equal_navsims_pdm_closed():
    with np.load(NAV / "navsim_v1.1_pdm_closed.npz") as z:
        _compare(read_scenes(NAV / "scenes.npz"), dict(z))


def test_conformance_scenes_equal_navsims_pdm_closed():
    with np.load(NAV / "navsim_v1.1_pdm_closed_conformance.npz") as z:
        _compare(_conformance_scenes(), dict(z))


def test_scoring_without_stored_references_reproduces_navsim():
    scenes = _conformance_scenes()
    for s in scenes:
        s.reference_trajectory = None  # computed by PDM-Closed inside the scorer
    with np.load(CONF / "proposals.npz") as z:
        tokens, traj = list(z["tokens"]), torch.from_numpy(z["trajectories"]).double()
    by = {s.token: s for s in scenes}
    res = PDMScorer().score(collate_scenes([by[t] for t in tokens]), traj)
    rows = list(csv.DictReader(open(NAV / "navsim_v1.1_scores_conformance_pdm_closed.csv")))
    assert len(rows) == traj.shape[0] * traj.shape[1]
    for r in rows:
        b, k = tokens.index(r["token"]), int(r["proposal"])
        for key in ("nc", "dac", "ddc", "ttc", "comfort"):
            assert float(getattr(res, key)[b, k]) == float(r[key]), (r["token"], k, key)
        assert abs(float(res.ep[b, k]) - float(r["ep"])) < 1e-6
        assert abs(float(res.pdms[b, k]) - float(r["pdms"])) < 1e-6
