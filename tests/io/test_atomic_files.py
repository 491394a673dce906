"""feax.io: written files get the umask's mode, killed writes leave temporaries that the next
run removes, and only regular files are opened."""

from __future__ import annotations

import os
import stat

import pytest

from feax.io import NotRegularFileError, atomic_open, open_regular_file, remove_stale_temporaries


@pytest.fixture
def umask():
    old = os.umask(0o022)
    yield lambda m: os.umask(m)
    os.umask(old)


def test_files_get_the_mode_a_plain_open_would_give(tmp_path, umask):
    for mask in (0o022, 0o027, 0o002):
        umask(mask)
        with open(tmp_path / "plain", "w") as fh:
            fh.write("x")
        with atomic_open(tmp_path / "atomic", "w") as fh:
            fh.write("x")
        want = stat.S_IMODE((tmp_path / "plain").stat().st_mode)
        assert want == 0o666 & ~mask
        assert stat.S_IMODE((tmp_path / "atomic").stat().st_mode) == want
        (tmp_path / "plain").unlink()


def test_stale_temporaries_of_one_target_are_removed(tmp_path):
    target = tmp_path / "shard-00001.npz"
    stale = [tmp_path / ".shard-00001.npz.abc123.tmp", tmp_path / ".shard-00001.npz.x_y.tmp"]
    keep = [tmp_path / ".shard-00002.npz.abc.tmp", tmp_path / "shard-00001.npz.tmp", tmp_path / "other"]
    for p in stale + keep:
        p.write_text("partial")
    assert sorted(remove_stale_temporaries(target)) == sorted(stale)
    assert all(p.exists() for p in keep) and not any(p.exists() for p in stale)
    odd = tmp_path / "we[ir]d*.npz"  # glob characters in the name match only themselves
    (tmp_path / ".we[ir]d*.npz.q.tmp").write_text("")
    (tmp_path / ".wed.npz.q.tmp").write_text("")
    assert [p.name for p in remove_stale_temporaries(odd)] == [".we[ir]d*.npz.q.tmp"]


def test_open_regular_file_refuses_what_would_block(tmp_path):
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(NotRegularFileError, match="a FIFO"):
        open_regular_file(tmp_path / "fifo")
    with pytest.raises(NotRegularFileError, match="a directory"):
        open_regular_file(tmp_path)
    (tmp_path / "f").write_bytes(b"abc")
    with open_regular_file(tmp_path / "f") as fh:
        assert fh.read() == b"abc"
