"""FeatureStore / FeatureStoreWriter: round trip, resumption, atomicity, clear errors."""

import json
import pickle

import numpy as np
import pytest

from feax.data.features import (
    INDEX_NAME,
    FeatureStore,
    FeatureStoreError,
    FeatureStoreWriter,
    MissingFeatureError,
)


def _feats(rng, n_tokens, width, max_len=7):
    return {
        f"tok{i:03d}": rng.standard_normal((int(rng.integers(1, max_len)), width)).astype(np.float32)
        for i in range(n_tokens)
    }


def test_round_trip_float32_exact_and_sharded(tmp_path):
    rng = np.random.default_rng(0)
    feats = _feats(rng, 11, 6)
    with FeatureStoreWriter(tmp_path, dtype="float32", shard_size=4, metadata={"model": "m"}) as w:
        for t, x in feats.items():
            w.add(t, x)
    shards = sorted(p.name for p in tmp_path.glob("shard-*.safetensors"))
    assert shards == ["shard-00000.safetensors", "shard-00001.safetensors", "shard-00002.safetensors"]  # 4 + 4 + 3
    store = FeatureStore(tmp_path)
    assert store.width == 6 and len(store) == 11 and store.metadata == {"model": "m"}
    for t, x in feats.items():
        got = store.get(t)
        assert got.dtype == np.float32 and got.shape == x.shape
        np.testing.assert_array_equal(got, x)


def test_float16_storage_is_half_precision(tmp_path):
    x = np.array([[1.0 + 2**-12, 3.0]], np.float32)  # 1 + 2^-12 rounds to 1 in float16
    with FeatureStoreWriter(tmp_path, dtype="float16") as w:
        w.add("a", x)
    got = FeatureStore(tmp_path).get("a")
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, np.array([[1.0, 3.0]], np.float32))


def test_missing_token_error_names_store_and_token(tmp_path):
    with FeatureStoreWriter(tmp_path) as w:
        w.add("present", np.zeros((2, 3)))
    store = FeatureStore(tmp_path)
    with pytest.raises(MissingFeatureError) as exc:
        store.get("absent")
    assert "absent" in str(exc.value) and str(tmp_path) in str(exc.value)
    assert isinstance(exc.value, KeyError)
    assert "absent" not in store and "present" in store


def test_resume_keeps_flushed_tokens_and_continues_numbering(tmp_path):
    rng = np.random.default_rng(1)
    feats = _feats(rng, 10, 4)
    items = list(feats.items())
    w = FeatureStoreWriter(tmp_path, dtype="float32", shard_size=3)
    for t, x in items[:7]:
        w.add(t, x)
    # "crash": the 7th token is still buffered and is lost, the first six are in two shards
    del w
    w = FeatureStoreWriter(tmp_path, dtype="float32", shard_size=3)
    assert len(w) == 6 and items[5][0] in w and items[6][0] not in w
    with w:
        for t, x in items:
            if t not in w:
                w.add(t, x)
    store = FeatureStore(tmp_path)
    assert sorted(store.tokens) == sorted(feats)
    for t, x in feats.items():
        np.testing.assert_array_equal(store.get(t), x)
    assert len(list(tmp_path.glob("shard-*.safetensors"))) == 4  # 3 + 3, then 3 + 1


def test_unindexed_shard_is_adopted(tmp_path):
    """A crash between renaming a shard into place and rewriting the index loses nothing."""
    with FeatureStoreWriter(tmp_path, dtype="float32", shard_size=2) as w:
        w.add("a", np.ones((1, 3)))
        w.add("b", np.full((2, 3), 2.0))
        w.add("c", np.full((3, 3), 3.0))
    index = json.loads((tmp_path / INDEX_NAME).read_text())
    index["shards"].pop("shard-00001.safetensors")  # as if the index write never happened
    (tmp_path / INDEX_NAME).write_text(json.dumps(index))
    store = FeatureStore(tmp_path)
    np.testing.assert_array_equal(store.get("c"), np.full((3, 3), 3.0))
    # and without any index at all
    (tmp_path / INDEX_NAME).unlink()
    store = FeatureStore(tmp_path)
    assert sorted(store.tokens) == ["a", "b", "c"] and store.width == 3


def test_writer_rejects_inconsistent_input(tmp_path):
    with FeatureStoreWriter(tmp_path, metadata={"model": "A"}) as w:
        w.add("a", np.zeros((2, 5)))
        with pytest.raises(FeatureStoreError, match="width 4"):
            w.add("b", np.zeros((2, 4)))
        with pytest.raises(FeatureStoreError, match=r"shape \(5,\)"):
            w.add("c", np.zeros(5))
        with pytest.raises(FeatureStoreError, match="already holds"):
            w.add("a", np.zeros((2, 5)))
        with pytest.raises(FeatureStoreError, match="NaN"):
            w.add("d", np.full((1, 5), np.nan))
    with pytest.raises(FeatureStoreError, match="different settings"):
        FeatureStoreWriter(tmp_path, metadata={"model": "B"})
    with pytest.raises(FeatureStoreError, match="float16"):
        FeatureStoreWriter(tmp_path, dtype="float32")


def test_reader_errors(tmp_path):
    with pytest.raises(FeatureStoreError, match="does not exist"):
        FeatureStore(tmp_path / "nope")
    with pytest.raises(FeatureStoreError, match="holds no feature store"):
        FeatureStore(tmp_path)
    (tmp_path / INDEX_NAME).write_text("{not json")
    with pytest.raises(FeatureStoreError, match="not valid JSON"):
        FeatureStore(tmp_path)
    (tmp_path / INDEX_NAME).unlink()
    (tmp_path / "shard-00000.safetensors").write_bytes(b"garbage")
    with pytest.raises(FeatureStoreError, match="not a readable safetensors"):
        FeatureStore(tmp_path)


def test_store_pickles_for_dataloader_workers(tmp_path):
    with FeatureStoreWriter(tmp_path, dtype="float32") as w:
        w.add("a", np.arange(6, dtype=np.float32).reshape(2, 3))
    store = FeatureStore(tmp_path)
    store.get("a")  # opens a handle
    clone = pickle.loads(pickle.dumps(store))
    np.testing.assert_array_equal(clone.get("a"), np.arange(6, dtype=np.float32).reshape(2, 3))


@pytest.mark.parametrize("token, shown", [(None, "None"), (5, "5"), ("", "''")])
def test_a_token_that_is_not_a_non_empty_str_is_named_not_crashed_on(tmp_path, token, shown):
    w = FeatureStoreWriter(tmp_path, width=4)
    with pytest.raises(FeatureStoreError, match=f"non-empty str, got {shown}$"):
        w.add(token, np.zeros((2, 4), np.float32))
