"""`feax plugins list [KIND]`: every registered component with its module and docstring."""

from __future__ import annotations

import argparse

HELP = "list registered components (built-in and plugins) and plugin load status"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    lst = sub.add_parser("list", help="list components, optionally of one KIND")
    lst.add_argument("kind", nargs="?", help="component kind (e.g. guidance, rewards)")
    sub.add_parser("status", help="show which plugins loaded and which failed")


def _first_line(obj: object) -> str:
    doc = (getattr(obj, "__doc__", None) or "").strip()
    return doc.splitlines()[0] if doc else ""


def run(args: argparse.Namespace) -> int:
    from feax.registry import _loaded, get_registry, registries  # startup

    if args.action in (None, "list"):
        kinds = [get_registry(args.kind)] if getattr(args, "kind", None) else list(registries().values())
        for reg in kinds:
            print(f"{reg.kind} ({reg.base.__name__}):")
            for name, cls in reg.items():
                print(f"  {name:<32} {cls.__module__:<40} {_first_line(cls)}")
            if not len(reg):
                print("  (none)")
        return 0
    if not _loaded:
        print("no plugins found (entry-point group 'feax.plugins', --plugins, $FEAX_PLUGINS)")
    for name, status in _loaded.items():
        print(f"{name}: {status}")
    return 0 if all(s == "ok" for s in _loaded.values()) else 1
