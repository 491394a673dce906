"""PDMSMetrics and PDMSFailureCauses: means against plain numpy, failed scenes, state merging, DDP."""

import doctest

import numpy as np
import pytest
import torch

import feax.metrics.pdms as pdms_mod
from feax.data.scene import collate_scenes, load_scenes
from feax.metrics import PDMSFailureCauses, PDMSMetrics
from feax.scoring import PDMScorer
from tests.helpers import CONFORMANCE as DATA


def _random_scores(rng, n):
    nc = rng.choice([0.0, 0.5, 1.0], n)
    dac = rng.choice([0.0, 1.0], n)
    ep = rng.uniform(0, 1, n)
    ttc = rng.choice([0.0, 1.0], n)
    c = rng.choice([0.0, 1.0], n)
    pdms = nc * dac * (5 * ep + 5 * ttc + 2 * c) / 12
    pdms[rng.uniform(size=n) < 0.1] = 0.0
    return {
        "nc": nc,
        "dac": dac,
        "ddc": rng.choice([0.0, 0.5, 1.0], n),
        "ttc": ttc,
        "ep": ep,
        "comfort": c,
        "pdms": pdms,
        "failed": rng.uniform(size=n) < 0.15,
    }


def test_doctests():
    assert doctest.testmod(pdms_mod, raise_on_error=False).failed == 0


def test_means_match_numpy_and_failed_scenes_are_counted_not_averaged():
    rng = np.random.default_rng(0)
    d = _random_scores(rng, 97)
    m = PDMSMetrics()
    for sl in (slice(0, 40), slice(40, 41), slice(41, 97)):
        m.update({k: torch.from_numpy(v[sl]) for k, v in d.items()})
    out = m.compute()
    ok = ~d["failed"]
    for k in ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms"):
        assert abs(float(out[k]) - d[k][ok].mean()) < 1e-12, k
    assert int(out["num_failed"]) == int(d["failed"].sum()) > 0
    assert int(out["num_scenes"]) == 97


def test_failure_causes_match_numpy():
    rng = np.random.default_rng(1)
    d = _random_scores(rng, 200)
    m = PDMSFailureCauses()
    m.update({k: torch.from_numpy(v) for k, v in d.items()})
    out = m.compute()
    ok = ~d["failed"]
    zero = (d["pdms"] == 0) & ok
    assert abs(float(out["zero_rate"]) - zero.sum() / ok.sum()) < 1e-12
    # drivable_area (DAC 0) and collision (NC 0) both include 'both', as the paper's Table 1
    want = {
        "drivable_area": zero & (d["dac"] == 0),
        "collision": zero & (d["nc"] == 0),
        "both": zero & (d["nc"] == 0) & (d["dac"] == 0),
        "other": zero & (d["nc"] != 0) & (d["dac"] != 0),
    }
    for k, mask in want.items():
        assert abs(float(out[k]) - mask.sum() / zero.sum()) < 1e-12, k
    assert want["both"].sum() > 0  # the overlap is exercised
    total = float(out["drivable_area"]) + float(out["collision"]) - float(out["both"]) + float(out["other"])
    assert abs(total - 1.0) < 1e-12


def test_update_from_a_pdm_result_and_merge_state():
    scenes = {s.token: s for s in load_scenes(f"{DATA}/scenes")}
    props = np.load(f"{DATA}/proposals.npz")
    tokens = [str(t) for t in props["tokens"]]
    res = PDMScorer().score(collate_scenes([scenes[t] for t in tokens]), torch.from_numpy(props["trajectories"]))
    whole = PDMSMetrics(proposal=3)
    whole.update(res)
    assert abs(float(whole.compute()["pdms"]) - float(res.pdms[:, 3].mean())) < 1e-12
    # two "processes" each see half the scenes; merged states give the same answer
    a, b = PDMSMetrics(proposal=3), PDMSMetrics(proposal=3)
    half = {k: getattr(res, k)[:5, 3] for k in ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")}
    rest = {k: getattr(res, k)[5:, 3] for k in half}
    a.update(half)
    b.update(rest)
    a.merge_state(b)
    for k, v in whole.compute().items():
        assert torch.allclose(a.compute()[k], v, atol=1e-12), k
    causes = PDMSFailureCauses(proposal=3)
    causes.update(res)
    out = causes.compute()
    # proposal 3 (swerve off road) scores 0 by DAC in every scene
    assert float(out["zero_rate"]) == 1.0 and float(out["drivable_area"]) == 1.0


def test_bad_update_input():
    with pytest.raises(KeyError, match="missing subscore"):
        PDMSMetrics().update({"nc": torch.ones(2)})


@pytest.mark.slow
def test_states_sync_under_ddp(tmp_path):
    import torch.multiprocessing as mp

    rng = np.random.default_rng(2)
    data = _random_scores(rng, 31)
    path = str(tmp_path / "pg")
    from tests.metrics.ddp_pdms_worker import ddp_worker

    mp.spawn(ddp_worker, args=(2, path, data), nprocs=2, join=True)
    ref = PDMSMetrics()
    ref.update({k: torch.from_numpy(v) for k, v in data.items()})
    want = {k: v.item() for k, v in ref.compute().items()}
    for r in range(2):
        got = torch.load(f"{path}.{r}", weights_only=True)
        for k in want:
            assert abs(got[k] - want[k]) < 1e-12, (r, k)
