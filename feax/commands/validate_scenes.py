"""`feax validate PATH...`: check scene files, shards and folders of them against the format."""

from __future__ import annotations

import argparse

HELP = "check scene files / shards / folders against the scene format"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", nargs="+", help="scene .npz files or folders (searched recursively)")


def run(args: argparse.Namespace) -> int:
    from feax.data.scene import SceneFormatError, read_scenes, scene_files  # startup

    failed = 0
    files = []
    for p in args.paths:
        try:
            files.extend(scene_files(p))
        except FileNotFoundError as exc:
            print(f"FAIL {p}: {exc}")
            failed += 1
    for f in files:
        try:
            n = len(read_scenes(f))
            print(f"OK   {f}: {n} scene{'s' if n != 1 else ''}")
        except SceneFormatError as exc:
            failed += 1
            print(f"FAIL {exc}")
    if not files and not failed:
        print("no scene files found")
        return 1
    return 1 if failed else 0
