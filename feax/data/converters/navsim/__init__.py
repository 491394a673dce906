"""NAVSIM / OpenScene logs + nuPlan GeoPackage maps -> scene files (`shared/specs/navsim-data.md`).

`logs` (the log pickles and the format's constants), `map` (GeoPackage maps), `route` (route
correction, starting lane, centerline) and `convert` (one scene, one log, many logs:
`convert_navsim`).
"""

from feax.data.converters.navsim.convert import (  # noqa: F401
    agents_10hz,
    build_scene,
    check_window,
    convert_log,
    convert_navsim,
    windows,
)
from feax.data.converters.navsim.logs import (  # noqa: F401
    BACKWARD_DEPTH,
    BFS_BUDGET,
    BOX_TYPES,
    CANDIDATE_DISPLACEMENT_M,
    CANDIDATE_HEADING_ERR,
    CANDIDATE_RADIUS_M,
    CENTERLINE_SEARCH_DEPTH,
    CURRENT,
    DRIVABLE_RADIUS_M,
    EXTRA_HINT,
    FORWARD_DEPTH,
    FRAME_DT_US,
    FRAME_KEYS,
    LOCATION_ALIASES,
    LOOP_OVERLAP_M2,
    MAP_LOCATIONS,
    NUM_FRAMES,
    REQUIRED_LAYERS,
    NavsimFormatError,
    frame_pose,
    load_log,
    quaternion_yaw,
    read_scene_filter,
    token_to_int64,
)
from feax.data.converters.navsim.map import (  # noqa: F401
    BlockObj,
    LaneObj,
    MapLibrary,
    NuPlanMap,
)
from feax.data.converters.navsim.route import (  # noqa: F401
    correct_route,
    dijkstra_lanes,
    roadblock_candidates,
    route_centerline,
    route_dicts,
    starting_lane,
)
