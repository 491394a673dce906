"""What a reader of scene and proposals files accepts: allocation bounds and physical ranges.

Every limit is generous for real data (NAVSIM logs, CommonRoad scenarios, the synthetic
benchmark) and small enough that no file can make a reader allocate without bound or feed a
consumer absurd numbers. Change them for one process with the ``FEAX_READ_LIMITS`` environment
variable, a comma-separated list of ``name=value`` (field names below), e.g.
``FEAX_READ_LIMITS=max_agents=50000,max_distance_m=2000``; DataLoader workers inherit it.

Example:
    >>> read_limits({"FEAX_READ_LIMITS": "max_agents=20000"}).max_agents
    20000
    >>> read_limits({}).max_polygon_vertices
    100000
"""

from __future__ import annotations

import math
import os
import unicodedata
from dataclasses import dataclass, fields, replace
from typing import Mapping

from feax.errors import FeaxError

__all__ = ["LIMITS_ENV", "ReadLimits", "clip_text", "read_limits", "text_problem"]

LIMITS_ENV = "FEAX_READ_LIMITS"


@dataclass(frozen=True)
class ReadLimits:
    """Bounds a scene / proposals reader checks before it allocates, and the physical ranges of
    the values it accepts.

    Attributes:
        max_file_bytes: decompressed bytes of all arrays read from one file.
        max_scenes_per_file: S of a shard or proposals file.
        max_polygon_vertices: V of one scene.
        max_polygons: P of one scene.
        max_padded_polygon_vertices: P x (vertices of the largest ring) of one scene: what
            batching allocates per scene (polygons are padded to the largest ring).
        max_route_lanes: R of one scene.
        max_centerline: L of one scene.
        max_agents: N of one scene.
        max_proposals: K of a proposals file.
        max_text_chars: characters of one string (token, log name, camera path).
        max_distance_m: largest distance of any position (pose, vertex, box centre) from the
            ego at t0, metres.
        max_heading_rad: largest absolute heading, radians (the format wraps to [-pi, pi)).
        max_speed_mps: ego and agent speeds are below this, m/s.
        max_acceleration_mps2: largest ego acceleration magnitude, m/s^2.
        max_agent_size_m: box lengths and widths are below this (and positive where valid), metres.
        centerline_spacing_m: the format's largest centerline vertex spacing, metres (1 %
            tolerance for float32 rounding).
    """

    max_file_bytes: int = 4 << 30
    max_scenes_per_file: int = 100_000
    max_polygon_vertices: int = 100_000
    max_polygons: int = 10_000
    max_padded_polygon_vertices: int = 2_000_000
    max_route_lanes: int = 10_000
    max_centerline: int = 100_000
    max_agents: int = 10_000
    max_proposals: int = 10_000
    max_text_chars: int = 256
    max_distance_m: float = 1000.0
    max_heading_rad: float = 2 * math.pi
    max_speed_mps: float = 100.0
    max_acceleration_mps2: float = 100.0
    max_agent_size_m: float = 30.0
    centerline_spacing_m: float = 1.0


def read_limits(environ: Mapping[str, str] | None = None) -> ReadLimits:
    """The defaults, updated from ``$FEAX_READ_LIMITS`` (see the module docstring).

    Raises:
        FeaxError: the variable names an unknown limit or a value that is not a positive number.
    """
    env = os.environ if environ is None else environ
    spec = env.get(LIMITS_ENV, "").strip()
    if not spec:
        return _DEFAULT
    types = {f.name: f.type for f in fields(ReadLimits)}
    changes: dict[str, int | float] = {}
    for item in spec.split(","):
        name, sep, value = (s.strip() for s in item.partition("="))
        if not sep or name not in types:
            raise FeaxError(f"{LIMITS_ENV}: {clip_text(item)!r} is not name=value with a name among {', '.join(types)}")
        try:
            number = int(value) if types[name] == "int" else float(value)
        except ValueError:
            raise FeaxError(f"{LIMITS_ENV}: {name}={clip_text(value)!r} is not a number") from None
        if not number > 0 or not math.isfinite(number):
            raise FeaxError(f"{LIMITS_ENV}: {name} must be a positive number, got {clip_text(value)}")
        changes[name] = number
    return replace(_DEFAULT, **changes)  # type: ignore[arg-type]


_DEFAULT = ReadLimits()
# characters that would break a one-line message or a CSV row, or cannot be encoded at all
_BAD_CATEGORIES = {"Cc", "Cs", "Zl", "Zp"}


def clip_text(text: str, limit: int = 80) -> str:
    """`text` as it may appear in a message: unprintable characters escaped, at most `limit`
    characters of it (then ``...``), so a message never echoes more than that of user data.

    >>> clip_text("a\\nb" + "x" * 100, 10)
    'a\\\\nbxxxxxx...'
    """
    out = []
    for ch in text:
        if ch.isprintable():
            out.append(ch)
        else:
            out.append(ch.encode("unicode_escape", "backslashreplace").decode("ascii"))
    shown = "".join(out)
    return shown if len(shown) <= limit else shown[:limit] + "..."


def text_problem(text: str, max_chars: int, allow_empty: bool = False) -> str | None:
    """Why `text` is not acceptable as a string value of a file (None when it is): empty,
    longer than `max_chars`, or holding a control character, a line separator or a lone
    surrogate (which no output encoding can write)."""
    if not text and not allow_empty:
        return "is empty"
    if len(text) > max_chars:
        return f"has {len(text)} characters (limit {max_chars})"
    if text.isascii() and text.isprintable():
        return None
    for i, ch in enumerate(text):
        if unicodedata.category(ch) in _BAD_CATEGORIES:
            return f"holds the character U+{ord(ch):04X} at position {i} (a control character, line break or lone surrogate)"
    return None
