"""CommonRoad XML scenarios -> scene files: `scenario` reads the XML, `convert` builds the scenes."""

from feax.data.converters.commonroad.convert import (  # noqa: F401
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
    read_commonroad_xml,
)
