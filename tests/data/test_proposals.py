"""Proposals files: the checks `read_proposals` adds over the format (S = 0, G = 0, tokens as text,
declared sizes) and `implausible_proposals`."""

from __future__ import annotations

import numpy as np
import pytest

from feax.data.limits import ReadLimits
from feax.data.proposals import ProposalsFormatError, implausible_proposals, read_proposals


def _save(path, tokens, traj):
    np.savez(path, tokens=np.asarray(tokens), trajectories=traj)
    return path


def _traj(s=2, g=3, dtype=np.float32):
    t = np.arange(1, 9) * 0.5
    return np.broadcast_to(np.stack([10 * t, 0 * t, 0 * t], -1), (s, g, 8, 3)).astype(dtype)


@pytest.mark.parametrize(
    "tokens, traj, match",
    [
        ([], np.zeros((0, 3, 8, 3), np.float32), r"holds no scenes \(S = 0\)"),
        (["a", "b"], np.zeros((2, 0, 8, 3), np.float32), r"no proposals per scene \(G = 0\)"),
        (["a", ""], _traj(), "token 1 \\(''\\) is empty"),
        (["a", "b\ud800"], _traj(), "token 1 .* U\\+D800"),
        (["a", "new\nline"], _traj(), "U\\+000A"),
        (["a", "z" * 300], _traj(), "up to 300 characters \\(limit max_text_chars = 256\\)"),
    ],
)
def test_empty_sets_and_unwritable_tokens_are_refused(tmp_path, tokens, traj, match):
    p = _save(tmp_path / "p.npz", np.array(tokens, dtype=np.str_), traj)
    with pytest.raises(ProposalsFormatError, match=match) as ei:
        read_proposals(p)
    str(ei.value).encode("utf-8")
    assert "z" * 81 not in str(ei.value)


def test_sizes_over_the_limits_are_refused(tmp_path):
    p = _save(tmp_path / "p.npz", ["a", "b"], _traj(g=5))
    with pytest.raises(ProposalsFormatError, match=r"5 proposals per scene \(limit max_proposals = 4\)"):
        read_proposals(p, limits=ReadLimits(max_proposals=4))
    with pytest.raises(ProposalsFormatError, match=r"2 scenes \(limit max_scenes_per_file = 1\)"):
        read_proposals(p, limits=ReadLimits(max_scenes_per_file=1))
    assert read_proposals(p)[1].shape == (2, 5, 8, 3)


def test_plain_npy_pickles_and_fifos_are_named(tmp_path):
    import os
    import pickle

    np.save(tmp_path / "a.npy", _traj())
    os.replace(tmp_path / "a.npy", tmp_path / "a.npz")
    with pytest.raises(ProposalsFormatError, match="a.npz: not a readable .npz archive \\(a plain .npy array\\)"):
        read_proposals(tmp_path / "a.npz")
    (tmp_path / "p.npz").write_bytes(pickle.dumps({"tokens": ["a"]}))
    with pytest.raises(ProposalsFormatError, match="a Python pickle"):
        read_proposals(tmp_path / "p.npz")
    os.mkfifo(tmp_path / "f.npz")
    with pytest.raises(ProposalsFormatError, match="a FIFO"):
        read_proposals(tmp_path / "f.npz")


def test_implausible_poses():
    t = _traj(2, 4, np.float64).copy()
    t[0, 1, 3, 0] = np.nan
    t[0, 2, 7, 1] = 1e30  # finite in float32 and float64, 1e30 m away
    t[1, 0, 2, 2] = 7.0  # a heading beyond 2 pi
    t[1, 3, 5, 0] = 999.0  # far but within 1 km: plausible
    np.testing.assert_array_equal(implausible_proposals(t), [[False, True, True, False], [True, False, False, False]])
    assert implausible_proposals(t, ReadLimits(max_distance_m=500.0))[1, 3]
    huge = _traj(1, 1, np.float64).copy()
    huge[0, 0, 0, 0] = 1e300  # overflows to inf in float32
    assert implausible_proposals(huge).all()


def test_finite_also_refuses_implausible_poses(tmp_path):
    t = _traj().copy()
    t[1, 2, 4, 0] = 3.4e38
    p = _save(tmp_path / "p.npz", ["a", "b"], t)
    assert read_proposals(p)[1].shape == (2, 3, 8, 3)
    with pytest.raises(ProposalsFormatError, match="token 'b' has an implausible pose \\(farther than 1000 m"):
        read_proposals(p, finite=True)
