"""feax cache-features with a tiny randomly initialised LLaVA built from configs (no download)."""

import numpy as np
import pytest

pytest.importorskip("transformers")
pytest.importorskip("PIL")
from PIL import Image

from feax.data.convert_common import CAMERA_CHANNELS, write_converted
from feax.data.features import FeatureStore, FeatureStoreError
from feax.data.vlm import FeatureCacheError, cache_features, load_vlm, scene_prompt
from feax.testing import straight_road_scene
from tests.data.tiny_vlm import HIDDEN, build_tiny_vlm


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return build_tiny_vlm(tmp_path_factory.mktemp("tiny-vlm"))


def _scene(token, command, speed=10.0):
    s = straight_road_scene(token=token, speed=speed)
    s.driving_command = np.eye(4, dtype=np.float32)[command]
    return s


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Two shards (tokens a, b | c, d) with front images under a sensor root."""
    root = tmp_path_factory.mktemp("vlm-data")
    sensors = root / "sensor_blobs"
    rng = np.random.default_rng(0)
    specs = {"a": (0, 0), "b": (1, 0), "c": (0, 1), "d": (2, 2)}  # token -> (command, image id)
    images = [(rng.random((24, 40, 3)) * 255).astype(np.uint8) for _ in range(3)]
    for k, img in enumerate(images):
        p = sensors / "log" / "CAM_F0" / f"{k}.jpg"
        p.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(img).save(p, format="PNG")  # PNG bytes: lossless, the name is irrelevant
    files = []
    for name, toks in (("s0", "ab"), ("s1", "cd")):
        scenes = [_scene(t, specs[t][0]) for t in toks]
        cams = [[f"log/{ch}/{specs[t][1]}.jpg" for ch in CAMERA_CHANNELS] for t in toks]
        files.append(write_converted(root / "scenes" / f"{name}.npz", scenes, cams))
    return root, sensors, files, specs


def _direct(model_dir, scene, image_path, layer=-1):
    """Hidden states computed without the runner: chat template, processor, model forward."""
    import torch

    processor, model = load_vlm(model_dir)
    msgs = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": scene_prompt(scene)}]}]
    text = processor.apply_chat_template(msgs, add_generation_prompt=True)
    inputs = processor(images=[Image.open(image_path).convert("RGB")], text=[text], return_tensors="pt")
    with torch.no_grad():
        return model(**inputs, output_hidden_states=True).hidden_states[layer][0].numpy()


@pytest.fixture(scope="module")
def cached(model_dir, data, tmp_path_factory):
    root, sensors, _, _ = data
    out = tmp_path_factory.mktemp("feat") / "store"
    res = cache_features([root / "scenes"], model_dir, out, sensor_root=sensors, store_dtype="float32", progress=False)
    return out, res


def test_features_match_a_direct_forward_pass(model_dir, data, cached):
    root, sensors, files, specs = data
    out, res = cached
    assert res == {"computed": 4, "already": 0, "width": HIDDEN}
    store = FeatureStore(out)
    assert store.width == HIDDEN and sorted(store.tokens) == ["a", "b", "c", "d"]
    want = _direct(model_dir, _scene("a", 0), sensors / "log" / "CAM_F0" / "0.jpg")
    np.testing.assert_allclose(store.get("a"), want, rtol=1e-5, atol=1e-6)
    # the 16 image patches replace <image>: the sequence is longer than the image alone
    assert store.get("a").shape[0] > 16
    # the navigation text and the image both change the features
    assert not np.allclose(store.get("a"), store.get("b"))  # same image, other command
    assert not np.allclose(store.get("a"), store.get("c"))  # same command, other image
    assert store.metadata["layer"] == "-1" and store.metadata["model"] == str(model_dir.resolve())


def test_batching_and_layers(model_dir, data, cached, tmp_path):
    root, sensors, _, _ = data
    one = FeatureStore(cached[0])
    cache_features(
        [root / "scenes"],
        model_dir,
        tmp_path / "two",
        sensor_root=sensors,
        store_dtype="float32",
        batch_size=3,
        progress=False,
    )
    two = FeatureStore(tmp_path / "two")
    for t in "abcd":
        np.testing.assert_allclose(two.get(t), one.get(t), rtol=1e-4, atol=1e-5)  # padding removed
    emb = _direct(model_dir, _scene("a", 0), sensors / "log" / "CAM_F0" / "0.jpg", layer=0)
    assert emb.shape == one.get("a").shape and not np.allclose(emb, one.get("a"))


def test_resume_computes_only_missing_tokens(model_dir, data, tmp_path):
    root, sensors, files, _ = data
    out = tmp_path / "feat"
    assert cache_features([files[0]], model_dir, out, sensor_root=sensors, progress=False)["computed"] == 2
    res = cache_features([root / "scenes"], model_dir, out, sensor_root=sensors, progress=False)
    assert (res["computed"], res["already"]) == (2, 2)
    with pytest.raises(FeatureStoreError, match="different settings"):
        cache_features([root / "scenes"], model_dir, out, sensor_root=sensors, layer=1, progress=False)


def test_clear_errors(model_dir, data, tmp_path):
    root, sensors, files, _ = data
    with pytest.raises(FeatureCacheError, match="does not exist"):
        cache_features(files, tmp_path / "no-model", tmp_path / "f", sensor_root=sensors, progress=False)
    with pytest.raises(FeatureCacheError, match=r"scene a: front image .*0.jpg does not exist"):
        cache_features(files, model_dir, tmp_path / "f", sensor_root=tmp_path, progress=False)
    from feax.data.scene import write_scene

    write_scene(tmp_path / "plain" / "x.npz", _scene("x", 1))
    with pytest.raises(FeatureCacheError, match="scene x has no camera_paths"):
        cache_features([tmp_path / "plain"], model_dir, tmp_path / "f2", progress=False)
    with pytest.raises(FeatureCacheError, match="--layer 9"):
        cache_features(files[:1], model_dir, tmp_path / "f3", sensor_root=sensors, layer=9, progress=False)


def test_cli_resumes_without_loading_the_model(model_dir, data, cached, tmp_path, capsys):
    import shutil

    from feax.cli import main

    root, sensors, _, _ = data
    out = tmp_path / "f"
    shutil.copytree(cached[0], out)
    args = [
        "cache-features",
        str(root / "scenes"),
        "--model",
        str(model_dir),
        "--out",
        str(out),
        "--sensor-root",
        str(sensors),
        "--store-dtype",
        "float32",
    ]
    assert main(args) == 0
    assert "0 scenes computed, 4 already" in capsys.readouterr().out
    assert main(args[:-1] + ["float16"]) == 1  # another storage dtype: refused, one-line error
    assert "float32" in capsys.readouterr().err
