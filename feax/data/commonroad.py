"""Old path of `feax.data.converters.commonroad` (kept so that existing imports keep working)."""

from feax.data.converters.commonroad.convert import (  # noqa: F401
    _chain,
    _MapIndex,
    _same_direction_neighbours,
    _speeds,
    _yaw_rate_and_accel,
    build_scene,
    convert_commonroad_file,
    convert_scenario,
    ego_candidates,
)
from feax.data.converters.commonroad.scenario import (  # noqa: F401
    AGENT_STEPS,
    AGENT_TYPE_OF,
    EXTRA_HINT,
    FUTURE_STEPS,
    HISTORY_STEPS,
    VEHICLE_TYPES,
    CommonRoadFormatError,
    CommonRoadScenario,
    Lanelet,
    Track,
    _num,
    _opt_num,
    _points,
    _shape_dims,
    _shapely,
    _state,
    read_commonroad_xml,
)
