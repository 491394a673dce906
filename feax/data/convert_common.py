"""Old path of `feax.data.converters.common` (kept so that existing imports keep working).

The SE(2) helpers it held are `feax.geometry.se2`'s numpy twins, under their old names here.
"""

from feax.data.converters.common import (  # noqa: F401
    CAMERA_CHANNELS,
    CAMERA_KEY,
    REPORT_SUFFIX,
    ConversionSkip,
    PolygonSet,
    _run_one,
    densify_path,
    driving_command_from_centerline,
    ego_rear_axle_from_center,
    expert_drivable_violations,
    hole_free_parts,
    path_headings,
    polygon_ring,
    read_camera_paths,
    report_path,
    run_conversion,
    scene_from_parts,
    summarise_reports,
    write_converted,
    write_report,
    write_skipped_csv,
)
from feax.geometry.se2 import poses_to_rel_np as poses_to_rel  # noqa: F401
from feax.geometry.se2 import rotate_np as rotate  # noqa: F401
from feax.geometry.se2 import to_rel_np as to_rel  # noqa: F401
from feax.geometry.se2 import wrap_angle_np as wrap_angle  # noqa: F401
