"""Reading CommonRoad XML scenarios (2020a and 2018b layouts) into plain dataclasses, standard library only."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from feax.types import NUM_AGENT_STEPS, AgentType

EXTRA_HINT = 'pip install "feax[commonroad]"'
HISTORY_STEPS = 15  # 1.5 s at 10 Hz
FUTURE_STEPS = 40  # 4.0 s expert
AGENT_STEPS = NUM_AGENT_STEPS - 1  # 5.0 s of agents after t0
VEHICLE_TYPES = {"car", "truck", "bus", "priorityVehicle", "taxi", "motorcycle"}
# CommonRoad ObstacleType -> scene agent type; absent types (roadBoundary, building, train) are dropped
AGENT_TYPE_OF = {
    "car": AgentType.VEHICLE,
    "truck": AgentType.VEHICLE,
    "bus": AgentType.VEHICLE,
    "priorityVehicle": AgentType.VEHICLE,
    "taxi": AgentType.VEHICLE,
    "motorcycle": AgentType.VEHICLE,
    "parkedVehicle": AgentType.VEHICLE,
    "bicycle": AgentType.BICYCLE,
    "pedestrian": AgentType.PEDESTRIAN,
    "constructionZone": AgentType.CZONE_SIGN,
    "pillar": AgentType.GENERIC_OBJECT,
    "median_strip": AgentType.GENERIC_OBJECT,
    "unknown": AgentType.GENERIC_OBJECT,
}


class CommonRoadFormatError(ValueError):
    """A CommonRoad file cannot be read. The message names the file and the element."""


def _shapely():
    try:
        import shapely  # noqa: F401  optional: shapely
        from shapely.geometry import Point, Polygon  # optional: shapely
        from shapely.ops import unary_union  # optional: shapely
    except ImportError:
        raise ImportError(f"the CommonRoad converter needs shapely: {EXTRA_HINT}") from None
    return Point, Polygon, unary_union


# --------------------------------------------------------------------------------------------
# Reading the XML
# --------------------------------------------------------------------------------------------
@dataclass
class Lanelet:
    """One lanelet: bounds (n, 2) float64 (equal vertex counts), graph links."""

    id: int
    left: np.ndarray
    right: np.ndarray
    predecessors: list[int] = field(default_factory=list)
    successors: list[int] = field(default_factory=list)
    adjacent_left: tuple[int, bool] | None = None  # (id, same direction)
    adjacent_right: tuple[int, bool] | None = None

    @property
    def center(self) -> np.ndarray:
        """(n, 2) centre vertices (mean of the bounds, as commonroad-io computes them)."""
        return 0.5 * (self.left + self.right)

    @property
    def ring(self) -> np.ndarray:
        """Open polygon ring: left bound forwards, right bound backwards."""
        return np.concatenate([self.left, self.right[::-1]])


@dataclass
class Track:
    """One obstacle's recorded states at integer time steps (sorted, unique)."""

    id: int
    type: str
    length: float
    width: float
    steps: np.ndarray  # (T,) int64
    xy: np.ndarray  # (T, 2) float64, box centre
    heading: np.ndarray  # (T,)
    speed: np.ndarray  # (T,), NaN when not recorded
    accel: np.ndarray  # (T,), NaN when not recorded
    static: bool = False

    def index(self, step: int) -> int | None:
        i = int(np.searchsorted(self.steps, step))
        return i if i < len(self.steps) and self.steps[i] == step else None


@dataclass
class CommonRoadScenario:
    benchmark_id: str
    dt: float
    lanelets: dict[int, Lanelet]
    tracks: list[Track]
    connector_ids: set[int]  # lanelets inside intersections
    num_steps: int  # 1 + the largest recorded time step
    path: str = ""


def _float(text: str | None) -> float:
    """float() of an XML text or attribute; an absent one (None) raises TypeError, as float(None)."""
    if text is None:
        raise TypeError("no value")
    return float(text)


def _int(text: str | None) -> int:
    """int() of an XML text or attribute; an absent one (None) raises TypeError, as int(None)."""
    if text is None:
        raise TypeError("no value")
    return int(text)


def _num(elem: ET.Element | None, path: str, file: str, what: str) -> float:
    """A CommonRoad value: <exact> or the midpoint of <intervalStart>/<intervalEnd>, or a plain number."""
    node = elem.find(path) if elem is not None else None
    if node is None:
        raise CommonRoadFormatError(f"{file}: {what}: missing <{path}>")
    exact = node.find("exact")
    try:
        if exact is not None:
            return _float(exact.text)
        lo, hi = node.find("intervalStart"), node.find("intervalEnd")
        if lo is not None and hi is not None:
            return 0.5 * (_float(lo.text) + _float(hi.text))
        return _float(node.text)
    except (TypeError, ValueError):
        raise CommonRoadFormatError(f"{file}: {what}: <{path}> is not a number") from None


def _opt_num(elem: ET.Element, path: str, file: str, what: str) -> float:
    return _num(elem, path, file, what) if elem.find(path) is not None else float("nan")


def _points(elem: ET.Element, file: str, what: str) -> np.ndarray:
    pts = [(_float(p.findtext("x")), _float(p.findtext("y"))) for p in elem.findall("point")]
    if not pts:
        raise CommonRoadFormatError(f"{file}: {what}: no <point>")
    return np.asarray(pts, np.float64)


def _shape_dims(shape: ET.Element | None, file: str, what: str) -> tuple[float, float]:
    """(length, width) of an obstacle shape: rectangle, circle (2r x 2r) or polygon extent."""
    if shape is None:
        raise CommonRoadFormatError(f"{file}: {what}: missing <shape>")
    rect = shape.find("rectangle")
    if rect is not None:
        return _float(rect.findtext("length")), _float(rect.findtext("width"))
    circ = shape.find("circle")
    if circ is not None:
        r = _float(circ.findtext("radius"))
        return 2 * r, 2 * r
    poly = shape.find("polygon")
    if poly is not None:
        p = _points(poly, file, what)
        ext = p.max(0) - p.min(0)
        return float(ext[0]), float(ext[1])
    raise CommonRoadFormatError(f"{file}: {what}: unsupported <shape> (rectangle, circle or polygon expected)")


def _state(st: ET.Element, file: str, what: str) -> tuple[int, float, float, float, float, float]:
    pos = st.find("position")
    p = pos.find("point") if pos is not None else None
    if p is None:
        raise CommonRoadFormatError(f"{file}: {what}: state without <position><point>")
    return (
        int(round(_num(st, "time", file, what))),
        _float(p.findtext("x")),
        _float(p.findtext("y")),
        _num(st, "orientation", file, what),
        _opt_num(st, "velocity", file, what),
        _opt_num(st, "acceleration", file, what),
    )


def read_commonroad_xml(path: str | os.PathLike) -> CommonRoadScenario:
    """Parse lanelets, intersections and obstacles of a CommonRoad XML file."""
    file = str(path)
    try:
        root = ET.parse(file).getroot()
    except FileNotFoundError:
        raise CommonRoadFormatError(f"{file}: no such file") from None
    except ET.ParseError as exc:
        raise CommonRoadFormatError(f"{file}: not well-formed XML ({exc})") from None
    if root.tag != "commonRoad":
        raise CommonRoadFormatError(f"{file}: root element is <{root.tag}>, expected <commonRoad>")
    try:
        dt = float(root.get("timeStepSize", "nan"))
    except ValueError:
        dt = float("nan")
    if not np.isfinite(dt) or dt <= 0:
        raise CommonRoadFormatError(f"{file}: attribute timeStepSize of <commonRoad> is missing or invalid")
    bench = root.get("benchmarkID") or Path(file).stem
    lanelets: dict[int, Lanelet] = {}
    for el in root.findall("lanelet"):
        lid = _int(el.get("id"))
        what = f"lanelet {lid}"
        lb, rb = el.find("leftBound"), el.find("rightBound")
        if lb is None or rb is None:
            raise CommonRoadFormatError(f"{file}: {what}: missing leftBound / rightBound")
        left, right = _points(lb, file, what), _points(rb, file, what)
        if left.shape != right.shape or len(left) < 2:
            raise CommonRoadFormatError(
                f"{file}: {what}: bounds must have the same number (>= 2) of points, got {len(left)} and {len(right)}"
            )

        def adj(el: ET.Element, tag: str) -> tuple[int, bool] | None:
            a = el.find(tag)
            return None if a is None else (_int(a.get("ref")), a.get("drivingDir", "same") == "same")

        lanelets[lid] = Lanelet(
            id=lid,
            left=left,
            right=right,
            predecessors=[_int(e.get("ref")) for e in el.findall("predecessor")],
            successors=[_int(e.get("ref")) for e in el.findall("successor")],
            adjacent_left=adj(el, "adjacentLeft"),
            adjacent_right=adj(el, "adjacentRight"),
        )
    connectors: set[int] = set()
    for inter in root.findall("intersection"):
        for inc in inter.findall("incoming"):
            for tag in ("successorsRight", "successorsStraight", "successorsLeft"):
                connectors.update(_int(e.get("ref")) for e in inc.findall(tag))
    tracks: list[Track] = []
    max_step = 0
    for kind in ("dynamicObstacle", "staticObstacle"):
        for el in root.findall(kind):
            oid = _int(el.get("id"))
            what = f"{kind} {oid}"
            otype = (el.findtext("type") or "unknown").strip()
            length, width = _shape_dims(el.find("shape"), file, what)
            init = el.find("initialState")
            if init is None:
                raise CommonRoadFormatError(f"{file}: {what}: missing <initialState>")
            states = [_state(init, file, what)]
            traj = el.find("trajectory")
            if traj is not None:
                states += [_state(s, file, what) for s in traj.findall("state")]
            states.sort(key=lambda s: s[0])
            arr = np.asarray(states, np.float64)
            steps = arr[:, 0].astype(np.int64)
            if np.any(np.diff(steps) <= 0):
                raise CommonRoadFormatError(f"{file}: {what}: repeated time step in its states")
            max_step = max(max_step, int(steps[-1]))
            tracks.append(
                Track(
                    oid,
                    otype,
                    length,
                    width,
                    steps,
                    arr[:, 1:3],
                    arr[:, 3],
                    arr[:, 4],
                    arr[:, 5],
                    static=kind == "staticObstacle",
                )
            )
    return CommonRoadScenario(bench, dt, lanelets, tracks, connectors, max_step + 1, file)
