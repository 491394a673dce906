"""`shard_bytes_with_references`: the rewrite of a shard's references that `feax reference` uses.

For a shard feax wrote, the bytes must be those `write_shard` writes for the same scenes with the
new references (the unchanged members are copied compressed, the archive laid out as zipfile
does); for a shard encoded otherwise, the arrays must read back the same.
"""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from feax.data.scene import npz_bytes, read_scene_file, read_scenes, stack_shard, write_shard
from feax.data.shard_rewrite import shard_bytes_with_references
from feax.testing import AgentSpec, straight_road_scene


def _scenes():
    a = straight_road_scene(token="a", speed=6.0, with_reference=False)
    b = straight_road_scene(token="b", speed=9.0, agents=[AgentSpec(x=30.0, y=0.0)])
    c = straight_road_scene(token="c", speed=3.0, with_reference=False)
    c.centerline = c.centerline[: len(c.centerline) // 2].copy()  # other padded sizes
    return [a, b, c]


def _refs(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = rng.uniform(-1, 1, (n, 51, 3))
    out[..., 0] = np.cumsum(np.abs(out[..., 0]), 1)  # x ahead, y and heading within +-1
    return out.astype(np.float32)


@pytest.mark.parametrize("copy", [False, True])
def test_equals_write_shard_of_the_scenes_with_the_references(tmp_path, copy):
    path = write_shard(tmp_path / "s.npz", _scenes())
    scenes, arrays = read_scene_file(path)
    new = _refs(3, 0)
    new[2] = np.nan  # scene c keeps having none
    got = shard_bytes_with_references(arrays, new, source=path if copy else None)
    for s, r in zip(scenes, new):
        s.reference_trajectory = None if np.isnan(r).all() else r
    assert got == npz_bytes(stack_shard(scenes))
    back = tmp_path / "back.npz"
    back.write_bytes(got)
    again = read_scenes(back)
    np.testing.assert_array_equal(again[0].reference_trajectory, new[0])
    assert again[2].reference_trajectory is None


def test_a_shard_compressed_otherwise_reads_back_the_same(tmp_path):
    path = write_shard(tmp_path / "s.npz", _scenes())
    other = tmp_path / "other.npz"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(other, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info.filename))  # other compression, other dates
    scenes, arrays = read_scene_file(other)
    new = _refs(3, 1)
    out = tmp_path / "out.npz"
    out.write_bytes(shard_bytes_with_references(arrays, new, source=other))
    for want, got in zip(scenes, read_scenes(out)):
        for k, v in want.to_arrays().items():
            if k != "reference_trajectory":
                np.testing.assert_array_equal(got.to_arrays()[k], v)
    np.testing.assert_array_equal(np.stack([s.reference_trajectory for s in read_scenes(out)]), new)


def test_bad_references_are_refused(tmp_path):
    path = write_shard(tmp_path / "s.npz", _scenes())
    _, arrays = read_scene_file(path)
    with pytest.raises(ValueError, match="must be"):
        shard_bytes_with_references(arrays, _refs(2, 0))
    half = _refs(3, 0)
    half[1, 5:] = np.nan  # a scene's poses partly NaN
    with pytest.raises(ValueError, match="all finite"):
        shard_bytes_with_references(arrays, half)
    far = _refs(3, 0)
    far[0, :, 0] += 1e6  # beyond the format's distance range
    with pytest.raises(ValueError, match="reference_trajectory"):
        shard_bytes_with_references(arrays, far)
