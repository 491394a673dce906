"""`feax cache-features`: hidden states of a local vision-language model per scene -> FeatureStore."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "cache a local Hugging Face VLM's hidden states per scene (front image + navigation prompt)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from feax.data.vlm import DEFAULT_PROMPT  # startup

    parser.add_argument(
        "scenes",
        nargs="+",
        type=Path,
        help="scene files / folders (converted with `feax convert navsim`, which keeps camera_paths)",
    )
    parser.add_argument(
        "--model",
        required=True,
        type=Path,
        help="local model folder (config, weights, processor); nothing is downloaded",
    )
    parser.add_argument("--out", required=True, type=Path, help="feature store folder (resumed when it exists)")
    parser.add_argument(
        "--sensor-root",
        type=Path,
        default=None,
        help="folder the camera paths are relative to, e.g. $OPENSCENE_DATA_ROOT/sensor_blobs/test",
    )
    parser.add_argument(
        "--layer", type=int, default=-1, help="hidden-state layer to store (default: the last, %(default)s)"
    )
    parser.add_argument(
        "--prompt", default=DEFAULT_PROMPT, help="prompt template with {command} {speed} {accel} {history}"
    )
    parser.add_argument("--batch-size", type=int, default=1)
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:1 ...")
    parser.add_argument(
        "--dtype", default="float32", choices=("float32", "bfloat16", "float16"), help="model compute dtype"
    )
    parser.add_argument("--store-dtype", default="float16", choices=("float16", "float32"), help="dtype on disk")
    parser.add_argument("--shard-size", type=int, default=256, help="scene tokens per safetensors shard")
    parser.add_argument(
        "--trust-remote-code", action="store_true", help="allow model folders that ship their own Python code (runs it)"
    )


def run(args: argparse.Namespace) -> int:
    from feax.data.vlm import cache_features  # startup

    res = cache_features(
        args.scenes,
        args.model,
        args.out,
        sensor_root=args.sensor_root,
        layer=args.layer,
        prompt_template=args.prompt,
        batch_size=args.batch_size,
        device=args.device,
        dtype=args.dtype,
        store_dtype=args.store_dtype,
        shard_size=args.shard_size,
        trust_remote_code=args.trust_remote_code,
    )
    print(
        f"features of width {res['width']}: {res['computed']} scenes computed, {res['already']} already in {args.out}"
    )
    return 0
