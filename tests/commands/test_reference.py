"""`feax reference` on a generated dataset keeps the manifest's checksums true (so `feax fit`
still accepts the dataset), at every instant of a rewrite, and removes what killed runs left."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from feax.cli import main
from feax.data.datamodule import SceneDataModule
from feax.data.scene import npz_bytes, read_scenes, stack_shard
from feax.data.synthetic.manifest import read_manifest, replace_shard, sha256_file, verify_shard
from tests.helpers import fit_args


def _generate(root, train=4, val=2, test=2):
    argv = ["generate", "--out", str(root), "--train", str(train), "--val", str(val), "--test", str(test)]
    argv += ["--test-hard", "0", "--shard-size", "2", "--reference-splits", "none", "--workers", "1", "--no-progress"]
    assert main(argv) == 0
    return root


def _verify_all(root):
    man = read_manifest(root)
    for entries in man.shards.values():
        for e in entries:
            verify_shard(root, e)
    return man


def test_reference_then_fit_on_a_generated_dataset(tmp_path):
    root = _generate(tmp_path / "data", train=2, val=2, test=0)
    before = {e.file: e.sha256 for es in read_manifest(root).shards.values() for e in es}
    assert main(["reference", str(root / "train"), "--workers", "1"]) == 0  # a split folder: the root's manifest
    man = _verify_all(root)
    after = {e.file: e.sha256 for es in man.shards.values() for e in es}
    for f, digest in after.items():
        assert digest == sha256_file(root / f)
        assert (digest != before[f]) == f.startswith("train/")
    assert all(s.reference_trajectory is not None for s in read_scenes(root / "train" / "shard-00000.npz"))
    assert "pending_sha256" not in (root / "manifest.json").read_text()
    # the datamodule verifies the checksums, and a fit runs on the dataset
    dm = SceneDataModule(root=str(root), generate=False, batch_size=2)
    dm.setup("fit")
    assert len(dm.datasets["train"]) == 2
    assert main(fit_args("il.yaml", root=root, tmp_path=tmp_path, batch_size=2)) == 0


def test_a_rewrite_interrupted_at_either_step_leaves_a_verifiable_dataset(tmp_path, monkeypatch):
    import feax.data.synthetic.manifest as manifest_mod

    root = _generate(tmp_path / "data", train=2, val=2, test=0)
    shard = root / "train" / "shard-00000.npz"
    old = shard.read_bytes()
    new = npz_bytes(stack_shard(read_scenes(shard)), compress=False)  # the same scenes, other bytes
    assert new != old

    # killed after the manifest recorded the new checksum as pending, before the shard moved
    real_atomic_open = manifest_mod.atomic_open

    def boom(path, *a, **k):
        if str(path) == str(shard):
            raise KeyboardInterrupt("killed")
        return real_atomic_open(path, *a, **k)

    monkeypatch.setattr(manifest_mod, "atomic_open", boom)
    with pytest.raises(KeyboardInterrupt):
        replace_shard(shard, new)
    monkeypatch.setattr(manifest_mod, "atomic_open", real_atomic_open)
    assert shard.read_bytes() == old
    entry = read_manifest(root).shards["train"][0]
    assert entry.pending_sha256 is not None and entry.pending_sha256 != entry.sha256
    _verify_all(root)

    # killed after the shard moved, before the manifest dropped the old checksum
    calls = []
    real_write = manifest_mod.Manifest.write

    def write_once(self, r):
        calls.append(r)
        if len(calls) == 2:
            raise KeyboardInterrupt("killed")
        return real_write(self, r)

    monkeypatch.setattr(manifest_mod.Manifest, "write", write_once)
    with pytest.raises(KeyboardInterrupt):
        replace_shard(shard, new)
    monkeypatch.setattr(manifest_mod.Manifest, "write", real_write)
    assert shard.read_bytes() == new
    _verify_all(root)
    dm = SceneDataModule(root=str(root), generate=False, batch_size=2)
    dm.setup("fit")

    # the next completed rewrite leaves one checksum
    replace_shard(shard, old)
    entry = read_manifest(root).shards["train"][0]
    assert entry.pending_sha256 is None and entry.sha256 == sha256_file(shard)


def test_temporaries_of_killed_runs_are_removed_on_start(tmp_path, capsys):
    root = _generate(tmp_path / "data", train=2, val=0, test=0)
    leftovers = [root / "train" / ".shard-00000.npz.k1ll3d.tmp", root / "train" / ".shard-00000.npz.other.tmp"]
    for p in leftovers:
        p.write_bytes(b"half a shard")
    unrelated = root / "train" / ".notes.txt.abc.tmp"
    unrelated.write_text("someone else's")
    assert main(["reference", str(root), "--workers", "1"]) == 0
    assert "removed 2 temporary file(s) left by an interrupted run" in capsys.readouterr().out
    assert not any(p.exists() for p in leftovers) and unrelated.exists()
    # and `feax generate` rerun over the same folder removes its own
    (root / ".manifest.json.abc.tmp").write_text("{")
    (root / "train" / ".shard-00000.npz.zz.tmp").write_bytes(b"x")
    _generate(root, train=2, val=0, test=0)
    assert not (root / ".manifest.json.abc.tmp").exists() and not (root / "train" / ".shard-00000.npz.zz.tmp").exists()


@pytest.mark.slow
def test_sigkill_during_reference_never_breaks_the_dataset(tmp_path):
    root = _generate(tmp_path / "data", train=8, val=0, test=0)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "feax.cli", "reference", str(root), "--workers", "1", "--overwrite"]
    for delay in (1.5, 2.5, 3.5, 5.0, 7.0):
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        _verify_all(root)  # whatever instant the kill hit
    assert main(["reference", str(root), "--workers", "1"]) == 0
    _verify_all(root)
    assert not list(root.rglob("*.tmp"))
    assert "pending_sha256" not in json.dumps(json.loads((root / "manifest.json").read_text()))


def test_parallel_workers_write_the_same_references_as_one_process(tmp_path):
    # the pool forks after the parent imported the planner: the workers must compute exactly
    # what one process computes, shard for shard
    import numpy as np

    roots = [_generate(tmp_path / name, train=4, val=0, test=0) for name in ("one", "two")]
    assert main(["reference", str(roots[0] / "train"), "--workers", "1"]) == 0
    assert main(["reference", str(roots[1] / "train"), "--workers", "2"]) == 0
    _verify_all(roots[1])
    for shard in sorted((roots[0] / "train").glob("shard-*.npz")):
        one = read_scenes(shard)
        two = read_scenes(roots[1] / "train" / shard.name)
        assert len(one) == len(two) == 2
        for a, b in zip(one, two):
            assert a.reference_trajectory is not None
            np.testing.assert_array_equal(a.reference_trajectory, b.reference_trajectory)
