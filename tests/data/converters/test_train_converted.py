"""Converted real-data scenes train: a fast dev run of configs/il.yaml (+ configs/navsim/il.yaml)
on NAVSIM-format and CommonRoad conversions, and on cached VLM features."""

import json

import numpy as np
import pytest

pytest.importorskip("shapely")

from feax.cli import main
from tests.helpers import COMMONROAD as DATA
from tests.helpers import CONFIGS, fit_args


def fit(root, tmp_path, *configs, extra=()):
    return main(
        fit_args(
            *configs, root=root, tmp_path=tmp_path, extra=[f"--trainer.logger.init_args.save_dir={tmp_path}", *extra]
        )
    )


def _navsim_world(base, n_logs=1):
    pytest.importorskip("pyogrio")
    pytest.importorskip("geopandas")
    import tests.data.converters.navsim_world as W

    W.write_map(base / "maps")
    return [W.write_log(base / "logs", f"2021.01.0{k + 1}.00.00.00_veh-1_000{k}") for k in range(n_logs)]


@pytest.fixture(scope="module")
def mixed_root(tmp_path_factory):
    """train / val / test folders, each holding NAVSIM-format and CommonRoad conversions
    (train: 4 + 4 scenes, so the single fast-dev-run batch of 8 holds both sources)."""
    from feax.data.commonroad import convert_commonroad_file
    from feax.data.navsim import convert_log, load_log

    base = tmp_path_factory.mktemp("mixed")
    (log,) = _navsim_world(base)
    tokens = [f["token"] for f in load_log(log)[3:10]]  # the 7 current frames
    root = base / "scenes"
    for split, toks, cr, n in (
        ("train", tokens[:4], "USA_US101-4_1_T-1.xml", 4),
        ("val", tokens[4:6], "USA_US101-5_1_T-1.xml", 2),
        ("test", tokens[6:], "USA_US101-5_1_T-1.xml", 2),
    ):
        rep = convert_log(log, root / split, base / "maps", tokens=toks)
        assert len(rep["converted"]) == len(toks)
        rep = convert_commonroad_file(DATA / cr, root / split, max_scenes=n)
        assert len(rep["converted"]) == n
    return root


def test_both_sources_train_with_the_navsim_config(mixed_root, tmp_path):
    assert fit(mixed_root, tmp_path, "il.yaml", "navsim/il.yaml", extra=["--data.init_args.batch_size=8"]) == 0


def test_navsim_config_uses_the_paper_constants(capsys):
    import yaml

    assert (
        main(
            [
                "fit",
                "--config",
                str(CONFIGS / "il.yaml"),
                "--config",
                str(CONFIGS / "navsim" / "il.yaml"),
                "--print_config",
            ]
        )
        == 0
    )
    cfg = yaml.safe_load(capsys.readouterr().out)
    planner = cfg["model"]["init_args"]["planner"]["init_args"]
    assert planner["normalization"] == "navsim"
    from feax.data.normalizer import NAVSIM_RANGES

    assert NAVSIM_RANGES == ((-1.57, 65.17), (-19.68, 22.32), (-1.67, 1.86))
    assert cfg["data"]["init_args"]["generate"] is False


@pytest.fixture(scope="module")
def navsim_root(tmp_path_factory):
    from feax.data.navsim import convert_navsim

    base = tmp_path_factory.mktemp("navsim-train")
    _navsim_world(base, 3)
    root = base / "scenes"
    logs = sorted((base / "logs").glob("*.pkl"))
    for split, log in zip(("train", "val", "test"), logs):
        assert convert_navsim(log, base / "maps", root / split)["converted"] == 7
    return root


@pytest.mark.slow
def test_cached_vlm_features_fast_dev_run(navsim_root, tmp_path):
    pytest.importorskip("transformers")
    from PIL import Image

    from feax.data.convert_common import read_camera_paths
    from feax.data.scene import scene_files
    from feax.data.vlm import cache_features
    from tests.data.tiny_vlm import HIDDEN, build_tiny_vlm

    sensors = tmp_path / "sensor_blobs"
    rng = np.random.default_rng(0)
    for f in scene_files(navsim_root):
        for cams in read_camera_paths(f).values():
            p = sensors / str(cams[0])
            p.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray((rng.random((18, 32, 3)) * 255).astype(np.uint8)).save(p, format="PNG")
    feats = tmp_path / "features"
    res = cache_features([navsim_root], build_tiny_vlm(tmp_path / "vlm"), feats, sensor_root=sensors, progress=False)
    assert res["computed"] == 21
    encoders = json.dumps([{"class_path": "CachedFeatureEncoder", "init_args": {"in_dim": HIDDEN, "out_dim": 128}}])
    extra = [
        f"--data.init_args.features_dir={feats}",
        "--data.init_args.bev=null",
        f"--model.init_args.planner.init_args.encoders={encoders}",
    ]
    assert fit(navsim_root, tmp_path, "il.yaml", "navsim/il.yaml", extra=extra) == 0
