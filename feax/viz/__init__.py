"""Pictures with OpenCV only (no matplotlib): BEV drawings of scenes and plans (`feax.viz.bev`) and
the evaluation plots (`feax.viz.plots`).

Images are ``(H, W, 3)`` uint8 arrays in **BGR** order (OpenCV's; :func:`save_png` writes them
as they are, :func:`to_rgb` converts for loggers). The BEV is drawn in the t0 rear-axle frame
with x (forward) pointing up and y (left) pointing left, so the picture reads like a driver's
view from above.
"""

from feax.viz.bev import (
    AGENT_COLOURS,
    BACKGROUND,
    CARPARK,
    CENTERLINE,
    CURVATURE_MARK,
    DRIVABLE,
    EGO,
    EXPERT,
    INTERSECTION,
    LANE_EDGE,
    PLAN,
    PLAN_VIOLATION,
    ROUTE_FILL,
    STATIC_COLOUR,
    TEXT,
    UNGUIDED,
    X0_STEPS,
    BEVView,
    PlanViolations,
    SceneArrays,
    plan_violations,
    render_scene,
    save_png,
    tile,
    to_rgb,
)
from feax.viz.plots import (
    PALETTE,
    plot_curvature_vs_speed,
    plot_grouped_bars,
    plot_lines,
    plot_speed_buckets,
    plot_subscores,
)

__all__ = [
    "AGENT_COLOURS",
    "BACKGROUND",
    "BEVView",
    "CARPARK",
    "CENTERLINE",
    "CURVATURE_MARK",
    "DRIVABLE",
    "EGO",
    "EXPERT",
    "INTERSECTION",
    "LANE_EDGE",
    "PALETTE",
    "PLAN",
    "PLAN_VIOLATION",
    "PlanViolations",
    "ROUTE_FILL",
    "STATIC_COLOUR",
    "SceneArrays",
    "TEXT",
    "UNGUIDED",
    "X0_STEPS",
    "plan_violations",
    "plot_curvature_vs_speed",
    "plot_grouped_bars",
    "plot_lines",
    "plot_speed_buckets",
    "plot_subscores",
    "render_scene",
    "save_png",
    "tile",
    "to_rgb",
]
