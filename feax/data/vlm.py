"""`feax cache-features`: hidden states of a local Hugging Face vision-language model per scene.

For each scene the runner shows the model the front camera image (`camera_paths[0]`, CAM_F0,
kept by `feax convert navsim`) and a text prompt built from the scene (navigation command, ego
speed and acceleration, history), runs one forward pass with ``output_hidden_states=True`` and
stores the chosen layer's hidden states of the whole sequence, (S, C), under the scene token
in a `feax.data.features.FeatureStore` for `CachedFeatureEncoder`.

Models load from a local folder only (``local_files_only=True``; nothing is downloaded), through
`AutoProcessor` and `AutoModelForImageTextToText` (LLaVA-style and HF-native InternVL models
among others; `trust_remote_code` for models that ship their own code, which runs that code).
Needs the `vlm` extra: ``pip install "feax[vlm]"``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import torch
from tqdm import tqdm

from feax.data.converters.common import read_camera_paths
from feax.data.features import FeatureStoreWriter
from feax.data.scene import Scene, read_scenes, scene_files

EXTRA_HINT = 'pip install "feax[vlm]"'
COMMAND_TEXT = ("turn left", "go straight", "turn right", "unknown")
DEFAULT_PROMPT = (
    "You are driving a car. The navigation command is {command}. The current speed is {speed:.1f} m/s "
    "and the acceleration is {accel:.1f} m/s^2. The past positions (x, y) in metres are {history}. "
    "Plan the trajectory for the next 4 seconds."
)


class FeatureCacheError(RuntimeError):
    """Features cannot be computed; the message names the scene token, file or option."""


def _transformers():
    try:
        import transformers  # optional: transformers
        from PIL import Image  # noqa: F401  optional: pillow
    except ImportError as exc:
        raise ImportError(
            f"feax cache-features needs transformers and pillow ({exc.name} is missing): {EXTRA_HINT}"
        ) from None
    return transformers


def navigation_text(driving_command: np.ndarray) -> str:
    """The command one-hot [left, straight, right, unknown] as words."""
    cmd = np.asarray(driving_command).reshape(-1)
    return COMMAND_TEXT[int(np.argmax(cmd))] if cmd.size == 4 and cmd.max() > 0 else COMMAND_TEXT[3]


def scene_prompt(scene, template: str = DEFAULT_PROMPT) -> str:
    """Fill `template`'s fields {command}, {speed}, {accel}, {history} from a scene."""
    hist = ", ".join(f"({x:.1f}, {y:.1f})" for x, y, _ in np.asarray(scene.ego_history, np.float64))
    try:
        return template.format(
            command=navigation_text(scene.driving_command),
            speed=float(np.hypot(*scene.ego_velocity)),
            accel=float(scene.ego_acceleration[0]),
            history=hist,
        )
    except (KeyError, IndexError, ValueError) as exc:
        raise FeatureCacheError(
            f"prompt template {template!r} is invalid ({exc}); fields: {{command}}, {{speed}}, {{accel}}, {{history}}"
        ) from None


def load_vlm(
    model_path: str | os.PathLike, device: str = "cpu", dtype: str = "float32", trust_remote_code: bool = False
):
    """(processor, model) from a local folder, in eval mode. Never downloads."""
    transformers = _transformers()

    path = Path(model_path)
    if not path.is_dir():
        raise FeatureCacheError(
            f"model folder {path} does not exist (cache-features loads local models only; nothing is downloaded)"
        )
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    torch_dtype = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}.get(dtype)
    if torch_dtype is None:
        raise FeatureCacheError(f"--dtype {dtype!r} is not one of float32, bfloat16, float16")
    try:
        processor = transformers.AutoProcessor.from_pretrained(
            str(path), local_files_only=True, trust_remote_code=trust_remote_code
        )
        model = transformers.AutoModelForImageTextToText.from_pretrained(
            str(path), local_files_only=True, trust_remote_code=trust_remote_code, dtype=torch_dtype
        )
    except (OSError, ValueError) as exc:
        raise FeatureCacheError(f"cannot load a vision-language model and processor from {path}: {exc}") from None
    return processor, model.to(device).eval()


def _chat_text(processor, prompt: str) -> str:
    """The model's chat format with one image and the prompt (or a plain image token + prompt)."""
    messages = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": prompt}]}]
    if getattr(processor, "chat_template", None):
        return processor.apply_chat_template(messages, add_generation_prompt=True)
    token = getattr(processor, "image_token", None) or "<image>"
    return f"{token}\n{prompt}"


def hidden_states(processor, model, images: Sequence, prompts: Sequence[str], layer: int = -1) -> list[np.ndarray]:
    """One forward pass over a batch; returns per sample the (S_b, C) hidden states of `layer`
    at the sample's non-padding positions."""

    texts = [_chat_text(processor, p) for p in prompts]
    kwargs = {"padding": True} if len(texts) > 1 else {}
    inputs = processor(images=list(images), text=texts, return_tensors="pt", **kwargs)
    device = next(model.parameters()).device
    inputs = {k: (v.to(device) if hasattr(v, "to") else v) for k, v in inputs.items()}
    with torch.no_grad():
        out = model(**inputs, output_hidden_states=True, return_dict=True)
    hs = getattr(out, "hidden_states", None)
    if hs is None:
        raise FeatureCacheError(f"{type(model).__name__} returned no hidden_states")
    if not -len(hs) <= layer < len(hs):
        raise FeatureCacheError(f"--layer {layer} is out of range: the model returns {len(hs)} hidden-state layers")
    h = hs[layer].float().cpu().numpy()  # (B, S, C)
    mask = inputs.get("attention_mask")
    mask = np.ones(h.shape[:2], bool) if mask is None else mask.cpu().numpy().astype(bool)
    return [h[b][mask[b]] for b in range(h.shape[0])]


def iter_scene_images(
    paths: Sequence[str | os.PathLike], sensor_root: str | os.PathLike | None
) -> Iterator[tuple[Scene, Path]]:
    """(scene, front image path) of every scene under files/folders."""

    root = Path(sensor_root) if sensor_root is not None else None
    for f in scene_files(paths):
        cams = read_camera_paths(f)
        for sc in read_scenes(f):
            rel = cams.get(sc.token)
            if rel is None or not str(rel[0]):
                raise FeatureCacheError(
                    f"{f}: scene {sc.token} has no camera_paths (convert NAVSIM logs with `feax convert navsim` to keep them)"
                )
            p = Path(str(rel[0]))
            yield sc, (p if p.is_absolute() or root is None else root / p)


def cache_features(
    scenes: Sequence[str | os.PathLike],
    model_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    sensor_root: str | os.PathLike | None = None,
    layer: int = -1,
    prompt_template: str = DEFAULT_PROMPT,
    batch_size: int = 1,
    device: str = "auto",
    dtype: str = "float32",
    store_dtype: str = "float16",
    shard_size: int = 256,
    trust_remote_code: bool = False,
    progress: bool = True,
) -> dict:
    """Compute and store features of every scene not yet in the store at `out_dir` (resumable).

    Returns {"computed": n, "already": m, "width": C}.
    """
    from PIL import Image  # optional: pillow

    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if batch_size < 1:
        raise FeatureCacheError(f"--batch-size must be at least 1, got {batch_size}")
    if not Path(model_path).is_dir():
        raise FeatureCacheError(
            f"model folder {model_path} does not exist (cache-features loads local models only; nothing is downloaded)"
        )
    meta = {"model": str(Path(model_path).resolve()), "layer": str(layer), "prompt": prompt_template, "dtype": dtype}
    items = list(iter_scene_images(scenes, sensor_root))
    computed = already = 0
    width = None
    # settings, scene files and images are checked before the (slow) model load
    with FeatureStoreWriter(out_dir, dtype=store_dtype, shard_size=shard_size, metadata=meta) as store:
        todo_all, seen = [], set()
        for sc, p in items:
            if sc.token in store or sc.token in seen:
                already += 1
                continue
            seen.add(sc.token)
            if not p.is_file():
                raise FeatureCacheError(f"scene {sc.token}: front image {p} does not exist (check --sensor-root)")
            todo_all.append((sc, p))
        width = store.width
        if todo_all:
            processor, model = load_vlm(model_path, device, dtype, trust_remote_code)
            bar = tqdm(total=len(todo_all), desc="cache-features", unit="scene", disable=not progress)
            for i in range(0, len(todo_all), batch_size):
                chunk = todo_all[i : i + batch_size]
                imgs = []
                for sc, p in chunk:
                    try:
                        imgs.append(Image.open(p).convert("RGB"))
                    except OSError as exc:
                        raise FeatureCacheError(f"scene {sc.token}: cannot read image {p} ({exc})") from None
                feats = hidden_states(
                    processor, model, imgs, [scene_prompt(sc, prompt_template) for sc, _ in chunk], layer
                )
                for (sc, _), x in zip(chunk, feats):
                    store.add(sc.token, x)
                computed += len(chunk)
                bar.update(len(chunk))
            bar.close()
            width = store.width
    return {"computed": computed, "already": already, "width": width}
