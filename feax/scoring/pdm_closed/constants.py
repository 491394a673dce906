"""PDM-Closed constants (navsim v1.1 values; `shared/specs/pdms.md` section 12.1)."""

from __future__ import annotations

import math

from feax.types import PACIFICA, AgentType

# section 12.1
LATERAL_OFFSETS = (-1.0, 1.0)  # m, positive = left
SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
FALLBACK_SPEED_LIMIT = 15.0  # m/s, where the speed limit is missing
IDM_MIN_GAP = 1.0  # s0, m
IDM_HEADWAY = 1.5  # T, s
IDM_ACCEL_MAX = 1.5  # m/s^2
IDM_DECEL_MAX = 3.0  # b, m/s^2
IDM_EXPONENT = 10
DT = 0.1
NUM_PROPOSAL_STEPS = 40  # 4 s proposals, scored
NUM_TRAJECTORY_STEPS = 50  # 5 s output
FORECAST_RADIUS = 100.0  # m, from the ego centre
FORECAST_HOLD = 2  # steps: forecast maps at 0.2 s resolution
NUM_MAPS = NUM_TRAJECTORY_STEPS // FORECAST_HOLD + 1  # 26 maps at 0, 0.2, .., 5.0 s
LEAD_REFRESH = 2  # steps between leading-agent refreshes
STATIC_CAP = 50
DYNAMIC_CAPS = ((AgentType.VEHICLE, 50), (AgentType.PEDESTRIAN, 25), (AgentType.BICYCLE, 10))
MIN_PROGRESS = 1e-5  # PDMPath.interpolate clips progress to [1e-5, length]
HL, HW = PACIFICA.half_length, PACIFICA.half_width
RAC = PACIFICA.rear_axle_to_center
NUM_PATHS = 1 + len(LATERAL_OFFSETS)
NUM_SPEEDS = len(SPEED_FRACTIONS)
NUM_PROPOSALS = NUM_PATHS * NUM_SPEEDS
HALF_PI = math.pi / 2.0
