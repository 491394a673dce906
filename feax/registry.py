"""Registries of swappable components, keyed by class name, and entry-point plugin loading.

The registry never competes with LightningCLI's `class_path`: jsonargparse resolves short
names through imported subclasses, so all a registry adds is listing, programmatic building
and the contract tests parametrised over each kind. External packages declare
``[project.entry-points."feax.plugins"]``; :func:`load_plugins` imports them once.
"""

from __future__ import annotations

import builtins
import fnmatch
import importlib
import importlib.util
import inspect
import logging
import os
import sys
import warnings
from functools import partial
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Callable, Iterator, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T", bound=type)

ENTRY_POINT_GROUP = "feax.plugins"
PLUGINS_ENV = "FEAX_PLUGINS"  # os.pathsep-separated list of .py files / modules to import


class RegistryError(ValueError):
    """A component could not be registered or found."""


class Registry:
    """Classes of one kind (e.g. guidance operators), keyed by class name.

    Args:
        kind: human name of the kind, used in messages and in ``feax plugins list KIND``.
        base: every registered class must subclass it.
    """

    def __init__(self, kind: str, base: type) -> None:
        self.kind = kind
        self.base = base
        self._classes: dict[str, type] = {}

    def register(self, cls: T) -> T:
        """Class decorator: add `cls` under its class name. Raises on a duplicate name."""
        if not (inspect.isclass(cls) and issubclass(cls, self.base)):
            raise RegistryError(f"cannot register {cls!r} as a {self.kind}: not a subclass of {self.base.__name__}")
        if inspect.isabstract(cls):
            raise RegistryError(f"cannot register abstract class {cls.__qualname__} as a {self.kind}")
        name = cls.__name__
        old = self._classes.get(name)
        if old is not None and old is not cls:
            if (old.__module__, old.__qualname__) == (cls.__module__, cls.__qualname__):
                # the same module imported twice (e.g. reloaded): keep the newer class silently
                self._classes[name] = cls
                return cls
            raise RegistryError(
                f"duplicate {self.kind} name {name!r}: {cls.__module__}.{cls.__qualname__} "
                f"collides with {old.__module__}.{old.__qualname__}"
            )
        self._classes[name] = cls
        return cls

    def unregister(self, name: str) -> None:
        self._classes.pop(name, None)

    def get(self, name: str) -> type:
        try:
            return self._classes[name]
        except KeyError:
            known = ", ".join(sorted(self._classes)) or "(none)"
            raise RegistryError(f"unknown {self.kind} {name!r}; registered: {known}") from None

    def build(self, name: str, **kwargs: Any) -> Any:
        """Instantiate the class registered as `name` with keyword arguments."""
        return self.get(name)(**kwargs)

    def list(self, pattern: str = "*") -> list[str]:
        return sorted(n for n in self._classes if fnmatch.fnmatch(n, pattern))

    def __contains__(self, name: object) -> bool:
        return name in self._classes

    def __iter__(self) -> Iterator[str]:
        return iter(sorted(self._classes))

    def __len__(self) -> int:
        return len(self._classes)

    def items(self) -> builtins.list[tuple[str, type]]:  # `list` is the method above
        return sorted(self._classes.items())

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {len(self)} classes)"


_REGISTRIES: dict[str, Registry] = {}


def new_registry(kind: str, base: type) -> Registry:
    """Create (once) the registry of a kind; `<kind>/base.py` calls this next to its base class."""
    if kind in _REGISTRIES:
        raise RegistryError(f"registry {kind!r} exists already")
    reg = Registry(kind, base)
    _REGISTRIES[kind] = reg
    return reg


def registries() -> dict[str, Registry]:
    """All registries by kind created so far.

    A kind's registry exists once its ``<kind>/base.py`` is imported; ``import feax.components``
    imports every built-in kind (the CLI does so before it loads plugins). The registry itself
    imports no component, so the component packages can import it without a cycle.
    """
    return dict(sorted(_REGISTRIES.items()))


def get_registry(kind: str) -> Registry:
    regs = registries()
    if kind not in regs:
        raise RegistryError(f"unknown component kind {kind!r}; kinds: {', '.join(regs)}")
    return regs[kind]


# --------------------------------------------------------------------------------------------
# Plugins
# --------------------------------------------------------------------------------------------
_loaded: dict[str, str] = {}  # plugin name -> "ok" or the error message


def _entry_points() -> list[Any]:
    return list(entry_points(group=ENTRY_POINT_GROUP))


def import_path(path: str | os.PathLike) -> Any:
    """Import a plugin from a local ``.py`` file or package directory, or a dotted module name.

    This executes the code it names: only pass paths you trust.
    """
    p = Path(path)
    if p.suffix == ".py" or p.is_dir():
        if not p.exists():
            raise FileNotFoundError(f"plugin path {str(p)!r} does not exist")
        target = p / "__init__.py" if p.is_dir() else p
        name = f"feax_local_plugin_{p.stem}"
        if name in sys.modules:
            return sys.modules[name]
        spec = importlib.util.spec_from_file_location(name, target)
        if spec is None or spec.loader is None:
            raise ImportError(f"cannot import plugin file {str(p)!r}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
        return module
    return importlib.import_module(str(path))


def load_plugins(paths: list[str] | None = None, *, reload: bool = False) -> dict[str, str]:
    """Import every ``feax.plugins`` entry point, then the user-named `paths` and ``$FEAX_PLUGINS``.

    A plugin that fails to import (or registers a duplicate name) produces a warning naming
    it and is skipped; the rest of feax keeps working. Idempotent. Import ``feax.components``
    first (as `feax.cli` does), so a duplicate name is blamed on the plugin, not the built-in.

    Returns:
        plugin name -> "ok" or the error message, for every plugin seen so far.
    """
    if reload:
        _loaded.clear()
    jobs: list[tuple[str, Callable[[], Any]]] = []
    for ep in _entry_points():
        jobs.append((f"{ep.name} ({ep.value})", ep.load))
    env = [p for p in os.environ.get(PLUGINS_ENV, "").split(os.pathsep) if p]
    for p in list(paths or []) + env:
        jobs.append((str(p), partial(import_path, p)))
    for name, load in jobs:
        if name in _loaded:
            continue
        try:
            load()
            _loaded[name] = "ok"
        except Exception as exc:  # a broken plugin must not break the CLI
            msg = f"{type(exc).__name__}: {exc}"
            _loaded[name] = msg
            warnings.warn(f"feax plugin {name} failed to load and was skipped: {msg}", RuntimeWarning, stacklevel=2)
    return dict(_loaded)
