"""The checked npz reader: what it refuses before allocating, and that it reads what numpy writes."""

from __future__ import annotations

import contextlib
import io
import os
import pickle
import signal
import tracemalloc
import zipfile

import numpy as np
import pytest

from feax.data.limits import ReadLimits, clip_text, read_limits, text_problem
from feax.data.npz import NpzFormatError, load_npz
from feax.errors import FeaxError


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr, allow_pickle=True)
    return buf.getvalue()


def _zip(path, members: dict[str, bytes], compress: bool = True) -> None:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)


def _declared(descr: str, shape: tuple, data: bytes) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue() + data


@contextlib.contextmanager
def _no_longer_than(seconds: int):
    def fail(*_):
        raise TimeoutError("blocked")

    old = signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_reads_what_numpy_writes_in_every_layout(tmp_path):
    arrays = {
        "f": np.arange(12, dtype=np.float32).reshape(3, 4),
        "fortran": np.asfortranarray(np.arange(6, dtype=np.int64).reshape(2, 3)),
        "big_endian": np.arange(4, dtype=">f8"),
        "s": np.array(["a", "bcd"]),
        "empty": np.zeros((0, 3), np.float32),
        "scalar": np.asarray(7, np.int64),
        "b": np.array([True, False]),
    }
    np.savez(tmp_path / "plain.npz", **arrays)
    np.savez_compressed(tmp_path / "packed.npz", **arrays)
    for name in ("plain.npz", "packed.npz"):
        got = load_npz(tmp_path / name)
        assert list(got) == list(arrays)
        for k, v in arrays.items():
            assert got[k].dtype == v.dtype and got[k].shape == v.shape, k
            np.testing.assert_array_equal(got[k], v)
    assert list(load_npz(tmp_path / "plain.npz", keys=["s"])) == ["s"]  # others are not read


@pytest.mark.parametrize(
    "content, match",
    [
        (b"", "an empty file"),
        (_npy(np.zeros(3)), "a plain .npy array"),
        (pickle.dumps({"token": "x"}, protocol=4), "a Python pickle; feax never unpickles"),
        (b"\x1f\x8b\x08\x00rest", "a gzip file"),
        (b"hello, not a zip", "not a zip file"),
        (b"PK\x03\x04 truncated", "not a readable .npz archive"),
    ],
)
def test_files_that_are_no_archive_are_named(tmp_path, content, match):
    p = tmp_path / "x.npz"
    p.write_bytes(content)
    with pytest.raises(NpzFormatError, match=match):
        load_npz(p)


def test_a_fifo_or_folder_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.npz"
    os.mkfifo(fifo)
    (tmp_path / "dir.npz").mkdir()
    (tmp_path / "zero.npz").symlink_to("/dev/zero")
    with _no_longer_than(10):
        with pytest.raises(NpzFormatError, match=r"a FIFO \(named pipe\), not a regular file"):
            load_npz(fifo)
        with pytest.raises(NpzFormatError, match="a directory, not a regular file"):
            load_npz(tmp_path / "dir.npz")
        with pytest.raises(NpzFormatError, match="a device, not a regular file"):
            load_npz(tmp_path / "zero.npz")
    with pytest.raises(FileNotFoundError):
        load_npz(tmp_path / "missing.npz")


def test_object_arrays_are_refused_and_never_unpickled(tmp_path):
    marker = tmp_path / "ran"

    class Boom:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    obj = np.empty(1, object)
    obj[0] = Boom()
    _zip(tmp_path / "x.npz", {"a.npy": _npy(np.zeros(2)), "o.npy": _npy(obj)})
    with pytest.raises(NpzFormatError, match=r"member 'o'.*Python objects \(a pickle\)"):
        load_npz(tmp_path / "x.npz")
    assert load_npz(tmp_path / "x.npz", keys=["a"])["a"].shape == (2,)  # an unread member is harmless
    assert not marker.exists()


def test_a_header_declaring_more_than_the_file_holds_is_refused_before_allocating(tmp_path):
    # 1e10 x 2 float32 = 80 GB declared in a ~1 kB file (numpy.load allocates it first)
    _zip(tmp_path / "x.npz", {"v.npy": _declared("<f4", (10**10, 2), bytes(16))})
    tracemalloc.start()
    try:
        with pytest.raises(NpzFormatError, match=r"declares shape \(10000000000, 2\).*holds 16 bytes"):
            load_npz(tmp_path / "x.npz")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 10 << 20


def test_trailing_data_and_truncated_members_are_refused(tmp_path):
    good = _npy(np.arange(10, dtype=np.int64))
    _zip(tmp_path / "long.npz", {"a.npy": good + b"extra"})
    with pytest.raises(NpzFormatError, match="holds 85 bytes of data"):
        load_npz(tmp_path / "long.npz")
    _zip(tmp_path / "short.npz", {"a.npy": good[:-8]})
    with pytest.raises(NpzFormatError, match="holds 72 bytes"):
        load_npz(tmp_path / "short.npz")


def test_a_corrupt_member_is_one_error(tmp_path):
    np.savez_compressed(tmp_path / "x.npz", a=np.arange(10_000, dtype=np.float64))
    data = bytearray((tmp_path / "x.npz").read_bytes())
    data[200] ^= 0xFF  # inside the deflate stream
    (tmp_path / "x.npz").write_bytes(bytes(data))
    with pytest.raises(NpzFormatError, match="member 'a'"):
        load_npz(tmp_path / "x.npz")


def test_the_decompressed_total_and_the_caller_check_run_before_any_data(tmp_path):
    # a decompression bomb: 100 MB of zeros in a ~100 kB file
    with zipfile.ZipFile(tmp_path / "bomb.npz", "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("a.npy", "w", force_zip64=True) as fh:
            fh.write(_declared("<f4", (25, 10**6), b""))
            block = bytes(1 << 24)
            for _ in range(100 * 10**6 // len(block)):
                fh.write(block)
            fh.write(bytes(100 * 10**6 % len(block)))
    assert (tmp_path / "bomb.npz").stat().st_size < 1 << 20
    tracemalloc.start()
    try:
        with pytest.raises(NpzFormatError, match=r"decompress to 95 MiB \(limit max_file_bytes = 48 MiB\)"):
            load_npz(tmp_path / "bomb.npz", limits=ReadLimits(max_file_bytes=50 * 10**6))
        seen = []

        def check(headers, read):
            seen.append({k: (h.shape, h.dtype.str, h.nbytes) for k, h in headers.items()})
            raise NpzFormatError("over a limit", "a")

        with pytest.raises(NpzFormatError, match="over a limit"):
            load_npz(tmp_path / "bomb.npz", check=check)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert seen == [{"a": ((25, 10**6), "<f4", 100 * 10**6)}]
    assert peak < 20 << 20  # neither read allocated the array


def test_limits_come_from_the_environment():
    assert read_limits({}) == ReadLimits()
    got = read_limits({"FEAX_READ_LIMITS": "max_agents=20000, max_distance_m=2500.5"})
    assert got.max_agents == 20000 and got.max_distance_m == 2500.5 and got.max_polygons == ReadLimits().max_polygons
    for bad, match in [
        ("max_agent=1", "not name=value with a name among"),
        ("max_agents", "not name=value"),
        ("max_agents=many", "is not a number"),
        ("max_agents=-5", "must be a positive number"),
        ("max_distance_m=nan", "must be a positive number"),
    ]:
        with pytest.raises(FeaxError, match=match):
            read_limits({"FEAX_READ_LIMITS": bad})


def test_text_rules_and_clipping():
    assert text_problem("a-token", 256) is None and text_problem('日本語, "quoted"', 256) is None
    assert text_problem("", 256) == "is empty" and text_problem("", 256, allow_empty=True) is None
    assert text_problem("x" * 300, 256) == "has 300 characters (limit 256)"
    for bad in ("a\nb", "tab\t", "nul\x00", "\ud800", "sep\u2028"):
        assert "U+" in text_problem(bad, 256), repr(bad)
    shown = clip_text("\ud800" + "y" * 200)
    assert shown.startswith("\\ud800") and shown.endswith("...") and len(shown) == 83
    shown.encode("utf-8")  # printable whatever the file held
