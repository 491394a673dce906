"""The ``feax`` command: LightningCLI for fit/validate/test/predict, plain subcommands for the rest.

Plain subcommands live one per module in `feax.commands` (``HELP``, ``add_arguments(parser)``,
``run(args) -> int``) and are imported only when called, so ``feax --help`` stays fast.
Entry-point plugins (and ``--plugins PATH`` / ``$FEAX_PLUGINS``) load before anything parses,
so their classes resolve by short name in YAML.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import importlib.util
import os
import re
import sys
from typing import Sequence

from feax import __version__
from feax.errors import FeaxError

__all__ = ["FeaxError", "main", "run_lightning"]

LIGHTNING_COMMANDS = ("fit", "validate", "test", "predict")
# name -> module in feax.commands
COMMANDS = {
    "plugins": "plugins",
    "generate": "generate",
    "convert": "convert",
    "reference": "reference",
    "score": "score",
    "feasibility": "feasibility",
    "render": "render",
    "compare": "compare",
    "curves": "curves",
    "bench": "bench",
    "cache-features": "cache_features",
}
# commands that resolve registered components (and so import them and the plugins first)
REGISTRY_COMMANDS = (*LIGHTNING_COMMANDS, "plugins")
# `feax validate PATH...` checks scene files; `feax validate --config ...` is Lightning's
SCENE_VALIDATE_MODULE = "validate_scenes"


def _available_commands() -> dict[str, str]:
    return {n: m for n, m in COMMANDS.items() if importlib.util.find_spec(f"feax.commands.{m}") is not None}


def _command_help(module: str) -> str:
    try:
        return getattr(importlib.import_module(f"feax.commands.{module}"), "HELP", "")
    except Exception as exc:  # pragma: no cover - a broken command must not break --help
        return f"(unavailable: {exc})"


def _overview() -> str:
    lines = [
        "usage: feax [--plugins PATH] [--debug] COMMAND ...",
        "",
        "Feasibility-aware diffusion planning (FeaXDrive) on PyTorch Lightning.",
        "",
        "training (LightningCLI; see `feax fit --help`):",
        "  fit          train a model (e.g. feax fit --config configs/il.yaml)",
        "  validate     run validation; `feax validate PATH...` checks scene files instead",
        "  test         evaluate a checkpoint (--ckpt_path)",
        "  predict      run prediction",
        "",
        "tools:",
    ]
    for name, mod in _available_commands().items():
        lines.append(f"  {name:<12} {_command_help(mod)}")
    lines += [
        "",
        "global options:",
        "  --plugins PATH  import a local plugin file or module first (repeatable; executes that code)",
        "  --debug         show full tracebacks (also FEAX_DEBUG=1)",
    ]
    return "\n".join(lines)


def _pop_global_options(argv: list[str]) -> tuple[list[str], list[str], bool]:
    """Remove `--plugins X` / `--plugins=X` / `--debug` wherever they appear."""
    plugins, rest, debug = [], [], False
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == "--debug":
            debug = True
        elif a == "--plugins":
            if i + 1 >= len(argv):
                raise FeaxError("--plugins needs a path or module name")
            plugins.append(argv[i + 1])
            i += 1
        elif a.startswith("--plugins="):
            plugins.append(a.split("=", 1)[1])
        else:
            rest.append(a)
        i += 1
    return rest, plugins, debug


def _run_plain(module: str, name: str, argv: list[str]) -> int:
    mod = importlib.import_module(f"feax.commands.{module}")
    parser = argparse.ArgumentParser(
        prog=f"feax {name}", description=getattr(mod, "DESCRIPTION", None) or getattr(mod, "HELP", None)
    )
    mod.add_arguments(parser)
    args = parser.parse_args(argv)
    return int(mod.run(args) or 0)


def _is_scene_validate(argv: list[str]) -> bool:
    return len(argv) >= 2 and argv[0] == "validate" and not argv[1].startswith("-")


def _validate_help() -> int:
    mod = importlib.import_module(f"feax.commands.{SCENE_VALIDATE_MODULE}")
    parser = argparse.ArgumentParser(prog="feax validate", description=f"feax validate PATH...: {mod.HELP}")
    mod.add_arguments(parser)
    parser.print_help()
    print(
        "\nfeax validate --config CONFIG [...]: Lightning's validation loop of a model "
        "(its options: feax validate --config CONFIG --help)"
    )
    return 0


def run_lightning(argv: Sequence[str]) -> object:
    from feax.lightning_cli import FeaxCLI  # startup

    # LightningCLI warns when both sys.argv and args are given; args is the truth here
    saved = sys.argv
    sys.argv = [saved[0] if saved else "feax"]
    try:
        return FeaxCLI(args=list(argv))
    finally:
        sys.argv = saved


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``feax`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get("FEAX_DEBUG", "") not in ("", "0")
    try:
        argv, plugin_paths, dbg = _pop_global_options(argv)
        debug = debug or dbg
        if debug:
            os.environ["JSONARGPARSE_DEBUG"] = "true"
        if not argv or argv[0] in ("-h", "--help"):
            print(_overview())
            return 0
        if argv[0] in ("--version", "-V"):
            print(f"feax {__version__}")
            return 0
        cmd = argv[0]
        if cmd == "validate" and argv[1:] in (["--help"], ["-h"]):
            return _validate_help()  # both meanings, without starting Lightning
        scene_validate = _is_scene_validate(argv)
        if (cmd in REGISTRY_COMMANDS and not scene_validate) or plugin_paths:
            # only these resolve components by name: the other commands skip the ~2-7 CPU-s of
            # importing every component (torch, torchmetrics, ...) before their own work
            import feax.components  # noqa: F401  startup: built-ins register first, so a duplicate name is blamed on the plugin
            from feax.registry import load_plugins  # startup

            load_plugins(plugin_paths)
        if scene_validate:
            return _run_plain(SCENE_VALIDATE_MODULE, "validate", argv[1:])
        if cmd in LIGHTNING_COMMANDS:
            run_lightning(argv)
            return 0
        available = _available_commands()
        if cmd in available:
            return _run_plain(available[cmd], cmd, argv[1:])
        valid = list(LIGHTNING_COMMANDS) + list(available)
        close = difflib.get_close_matches(cmd, valid, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise FeaxError(f"unknown command {cmd!r}{hint}; valid commands: {', '.join(valid)}")
    except SystemExit as exc:  # argparse / jsonargparse already printed their message
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except KeyboardInterrupt:
        print("feax: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if debug:
            raise
        # a lone surrogate (e.g. from a non-UTF-8 file name) must not turn the message into a traceback
        msg = _one_line(exc).encode("utf-8", "backslashreplace").decode("utf-8")
        usage = isinstance(exc, argparse.ArgumentError)
        if usage and "unrecognized arguments" in msg and argv:
            msg += f" (valid options: feax {argv[0]} --help)"
        print(f"feax: error: {msg}", file=sys.stderr)
        if not usage:
            print("feax: (run with --debug for the full traceback)", file=sys.stderr)
        return 2 if usage else 1


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, argparse.ArgumentError):
        text = str(exc).strip()
        head = text.splitlines()[0].rstrip(":")
        names = re.findall(r"Expected a dot import path string: (\S+)", text)
        if names:
            return (
                f"{head}: unknown class {names[0]!r}: no imported feax component or plugin has that "
                "name (check the spelling, load its plugin, or give the full import path)"
            )
        lines = [
            ln.strip(" -")
            for ln in text.splitlines()[1:]
            if ln.strip() and not ln.strip().startswith(("Subtypes", "Given value", "Errors"))
        ]
        return "; ".join([head] + lines)
    msg = str(exc).strip().replace("\n", " ")
    if isinstance(exc, FeaxError) or type(exc).__name__ in (
        "SceneFormatError",
        "ProposalsFormatError",
        "RegistryError",
    ):
        return msg
    if isinstance(exc, FileNotFoundError) and not msg:
        msg = f"file not found: {exc.filename}"
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
