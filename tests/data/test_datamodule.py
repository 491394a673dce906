"""SceneDataModule / SceneDataset on hand-built scene folders and a tiny generated dataset."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from feax.data.datamodule import SceneDataModule, SceneDataset, collate, default_data_root
from feax.data.scene import write_shard
from feax.data.synthetic.manifest import DatasetIntegrityError
from feax.testing import AgentSpec, straight_road_scene
from feax.types import SceneBatch


def _scenes(split: str, n: int, offset: float = 0.0):
    out = []
    for i in range(n):
        fut = np.stack(
            [np.arange(1, 9) * 0.5 * (4 + i), 0.1 * i * np.arange(1, 9), 0.01 * (i - 2) * np.arange(1, 9)], -1
        )
        out.append(
            straight_road_scene(
                f"{split}-{i}",
                speed=4.0 + i,
                expert_future=fut + offset,
                agents=[AgentSpec(20.0 + i, 0.0, speed=2.0)] * (i % 3),
            )
        )
    return out


@pytest.fixture
def folder(tmp_path):
    for split, n in (("train", 7), ("val", 3), ("test", 4)):
        sc = _scenes(split, n)
        write_shard(tmp_path / split / "shard-00000.npz", sc[:4])
        if n > 4:
            write_shard(tmp_path / split / "shard-00001.npz", sc[4:])
    return tmp_path


def test_loaders_yield_scene_batches_and_stats_match_numpy(folder):
    dm = SceneDataModule(root=str(folder), generate=False, batch_size=3, shuffle=False)
    dm.prepare_data()
    dm.setup("fit")
    fut = np.stack([s.expert_future for s in _scenes("train", 7)])
    for i, k in enumerate(("x", "y", "heading")):
        assert dm.stats[k] == pytest.approx([fut[..., i].min(), fut[..., i].max()], abs=1e-6)
    assert json.loads((folder / "stats.json").read_text()) == dm.stats
    batches = list(dm.train_dataloader())
    assert [len(b) for b in batches] == [3, 3, 1]
    b = batches[0]
    assert isinstance(b, SceneBatch)
    assert b.tokens == ["train-0", "train-1", "train-2"]
    assert b.expert_future.shape == (3, 8, 3) and b.agent_boxes.shape[:3] == (3, 51, 2)
    assert torch.allclose(b.expert_future, torch.from_numpy(fut[:3]).float())
    assert [len(x) for x in dm.val_dataloader()] == [3]


def test_max_scenes_and_lazy_loading_give_the_same_scenes(folder):
    dm = SceneDataModule(root=str(folder), generate=False, max_scenes=5, in_memory=False)
    dm.setup("fit")
    ds = dm.datasets["train"]
    assert len(ds) == 5
    eager = SceneDataset([folder / "train" / "shard-00000.npz", folder / "train" / "shard-00001.npz"])
    assert [ds.scene(i).token for i in range(5)] == [eager.scene(i).token for i in range(5)]
    np.testing.assert_array_equal(ds.scene(4).agent_boxes, eager.scene(4).agent_boxes)
    with pytest.raises(IndexError):
        ds.scene(5)


def test_missing_dataset_without_generation_names_the_folder(tmp_path):
    dm = SceneDataModule(root=str(tmp_path / "nothing"), generate=False)
    with pytest.raises(FileNotFoundError, match="nothing"):
        dm.prepare_data()


def test_default_root_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("FEAX_DATA", str(tmp_path / "x"))
    assert default_data_root() == tmp_path / "x"
    monkeypatch.delenv("FEAX_DATA")
    from feax.data.synthetic.generate import GENERATOR_VERSION

    assert default_data_root().name == f"synthetic-v{GENERATOR_VERSION}"


def test_bev_extras(folder):
    from feax.data.raster import RasterConfig, bev_raster

    cfg = RasterConfig(x_min=-10, x_max=30, y_min=-10, y_max=10, resolution_m=1.0)
    dm = SceneDataModule(root=str(folder), generate=False, batch_size=2, bev=cfg, shuffle=False)
    dm.setup("fit")
    b = next(iter(dm.train_dataloader()))
    want = bev_raster(dm.datasets["train"].scene(0), cfg)
    assert b.extras["bev"].shape == (2,) + want.shape
    np.testing.assert_allclose(b.extras["bev"][0].numpy(), want)


def test_feature_extras_are_padded_with_masks(folder, tmp_path):
    from feax.data.features import FeatureStoreWriter

    store = tmp_path / "feats"
    with FeatureStoreWriter(store, width=4, dtype="float32") as w:
        for i in range(7):
            w.add(f"train-{i}", np.full((2 + i % 2, 4), float(i), np.float32))
    dm = SceneDataModule(root=str(folder), generate=False, batch_size=2, features_dir=str(store), shuffle=False)
    dm.setup("fit")
    b = next(iter(dm.train_dataloader()))
    assert b.extras["features"].shape == (2, 3, 4)
    assert b.extras["features_mask"].tolist() == [[True, True, False], [True, True, True]]
    assert float(b.extras["features"][1, 2, 0]) == 1.0 and float(b.extras["features"][0, 2, 0]) == 0.0


def test_generates_the_default_dataset_on_first_use(tmp_path, capsys, monkeypatch):
    import feax.data.datamodule as datamodule_module
    from feax.data.synthetic import generate as gen

    dm = SceneDataModule(
        root=str(tmp_path / "auto"),
        train_size=12,
        val_size=3,
        test_size=0,
        test_hard_size=0,
        shard_size=6,
        reference_splits=["val"],
        batch_size=4,
        seed=1,
    )
    said_before: list[str] = []

    def generate_dataset(*args, **kwargs):  # records what was printed before generation began
        said_before.append(capsys.readouterr().out)
        assert not (tmp_path / "auto").exists()
        return gen.generate_dataset(*args, **kwargs)

    monkeypatch.setattr(datamodule_module, "generate_dataset", generate_dataset)
    dm.prepare_data()
    # the plan came first: what, where, how long (from the per-scene rates), that it is once, how to skip
    (plan,) = said_before
    lines = plan.strip().splitlines()
    assert lines[0] == (
        f"feax: no dataset in {tmp_path / 'auto'} yet: generating the synthetic benchmark there first "
        "(a one-time cost: later runs and the GRPO stage reuse it)"
    )
    assert lines[1] == "feax:   15 scenes (train 12, val 3), with PDM-Closed references for the 3 val scenes, seed 1"
    cpu = 15 * gen.SCENE_CPU_S + 3 * gen.REFERENCE_CPU_S  # 3 shards: min(3, CPUs) workers
    workers = min(3, os.cpu_count() or 1)
    assert f"about {gen.format_duration(cpu / workers)} with {workers} worker process" in lines[2]
    assert f"~{cpu:,.0f} CPU-s" in lines[2]
    assert "--data.init_args.root=PATH" in lines[3]
    # and progress while generating (tqdm on stderr), with the time left after the first shard
    progress = capsys.readouterr().err
    assert "15/15 scenes" in progress and " left" in progress
    dm.setup("fit")
    assert len(dm.datasets["train"]) == 12 and len(dm.datasets["val"]) == 3
    assert (tmp_path / "auto" / "manifest.json").exists() and set(dm.stats) == {"x", "y", "heading"}
    b = next(iter(dm.train_dataloader()))
    assert len(b) == 4 and b.expert_future.shape == (4, 8, 3)
    # a corrupted shard is refused with the file name
    shard = tmp_path / "auto" / "train" / "shard-00001.npz"
    shard.write_bytes(shard.read_bytes()[:-10] + b"0123456789")
    with pytest.raises(DatasetIntegrityError, match="shard-00001.npz: checksum mismatch"):
        SceneDataModule(root=str(tmp_path / "auto"), generate=False).setup("fit")


def test_configurable_from_yaml_through_jsonargparse(folder):
    from jsonargparse import ArgumentParser

    parser = ArgumentParser()
    parser.add_class_arguments(SceneDataModule, "data")
    cfg = parser.parse_object(
        {
            "data": {
                "root": str(folder),
                "generate": False,
                "batch_size": 2,
                "bev": {"resolution_m": 1.0, "x_min": -8.0, "x_max": 24.0, "y_min": -8.0, "y_max": 8.0},
            }
        }
    )
    dm = parser.instantiate(cfg).data
    assert dm.batch_size == 2 and dm.bev.resolution_m == 1.0


def test_collate_without_extras():
    sc = _scenes("t", 2)
    b = collate([(s, {}) for s in sc])
    assert b.extras == {} and b.tokens == ["t-0", "t-1"]


# ------------------------------------------------------------------------------ evaluation-only folders
def test_a_folder_of_scene_files_is_tested_without_a_train_split(tmp_path):
    """Scene files directly in root (no manifest, no train/): test / predict read them, nothing is
    generated even with generate=True, stats stay None (the checkpoint carries the normaliser),
    and fitting fails naming the missing split."""
    sc = _scenes("real", 5)
    write_shard(tmp_path / "a.npz", sc[:3])
    write_shard(tmp_path / "b.npz", sc[3:])
    (tmp_path / "a.report.json").write_text("{}")  # converter reports next to the shards are ignored
    dm = SceneDataModule(root=str(tmp_path), generate=True, batch_size=2, shuffle=False)
    dm.prepare_data()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "a.report.json", "b.npz"]
    dm.setup("test")
    assert dm.stats is None
    tokens = [t for b in dm.test_dataloader() for t in b.tokens]
    assert tokens == [s.token for s in sc]
    assert [t for b in dm.predict_dataloader() for t in b.tokens] == tokens
    with pytest.raises(FileNotFoundError, match="no train/ split"):
        SceneDataModule(root=str(tmp_path), generate=True).setup("fit")


def test_a_folder_with_only_a_test_split_is_tested_from_it(tmp_path):
    sc = _scenes("t", 3)
    write_shard(tmp_path / "test" / "shard-00000.npz", sc)
    dm = SceneDataModule(root=str(tmp_path), generate=True, batch_size=8)
    dm.prepare_data()
    assert not (tmp_path / "train").exists()
    dm.setup("test")
    assert [t for b in dm.test_dataloader() for t in b.tokens] == [s.token for s in sc]


def test_augmentation_applies_to_the_train_split_only_and_is_reproducible(folder):
    from feax.data.augment import SceneAugmentation

    aug = SceneAugmentation(rotation_p=1.0, offset_p=0.0, lateral_scale_p=0.0, drop_lanes_p=0.0, accel_noise_p=0.0)
    dm = SceneDataModule(root=str(folder), generate=False, augment=aug, shuffle=False)
    dm.setup("fit")
    train, val = dm.dataset("train"), dm.dataset("val")
    s0, _ = train[0]
    s1, _ = train[0]
    raw = train.scene(0)
    # rotated: the expert future keeps its length but turns; a second read draws a new angle
    assert not np.allclose(s0.expert_future, raw.expert_future)
    assert not np.allclose(s0.expert_future, s1.expert_future)
    np.testing.assert_allclose(
        np.linalg.norm(s0.expert_future[:, :2], axis=1), np.linalg.norm(raw.expert_future[:, :2], axis=1), rtol=1e-5
    )
    assert val[0][0] is val.scene(0)  # evaluation splits are never augmented
    again = SceneDataModule(root=str(folder), generate=False, augment=aug, shuffle=False)
    again.setup("fit")
    np.testing.assert_array_equal(again.dataset("train")[0][0].expert_future, s0.expert_future)
