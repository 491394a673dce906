"""PDM-Closed, the reference planner of the PDM score (`shared/specs/pdms.md` section 12), batched.

15 IDM proposals (the centerline and its -1 m / +1 m offsets x 5 target speeds) are unrolled
against a constant-velocity forecast of the t0 agents, simulated with the LQR tracker and
scored with the v1 scorer (EP normalised over the 15); the best proposal is extended alone to
5 s and its IDM poses (51 states, 0-5 s at 10 Hz) become the scene's ``reference_trajectory``.

Everything after the per-scene preparation (paths, forecast, corridor: small numpy arrays) runs
batched in torch over scenes x 3 paths x 5 speeds: one 40-step unroll for all proposals of all
scenes, one simulation and scoring call, one 10-step extension of the chosen proposals.

Behaviour follows navsim v1.1 (``pdm_generator.py``, ``batch_idm_policy.py``,
``pdm_observation.py``, ``pdm_object_manager.py``, ``pdm_path.py``), including:

* paths: ``PDMPath`` semantics: unwrapped headings, scipy ``interp1d`` linear interpolation
  (``searchsorted`` left, ``slope * (s - s_lo) + y_lo``), progress clipped to [1e-5, length],
  NaN results replaced by 0; offset paths are ``parallel_discrete_path`` (heading + pi / 2);
* driving corridor: the path substring from the ego's projection s0 to s0 + |v_max| * 5 s keeps
  only the path vertices inside that interval (shapely's interpolating substring only when
  fewer than two vertices are inside; a single point when the interval is empty), buffered by
  half the ego width with round joins and square caps;
* leading agent: refreshed at even steps from the objects of that step's forecast map that
  intersect the corridor, are not in the collided set and whose centroid projects ahead of the
  current progress; the nearest by footprint distance; its speed is |v| * cos(box heading -
  ego heading) with the *unflipped* box heading (agents) or 0 (static objects);
* the 3-vector lead buffer is zeroed once per refresh and shared by a path's five proposals in
  order (fields a proposal does not write keep the previous proposal's values); at step 1 it is
  all zeros; in the extension (steps 41-50) only the chosen proposal runs, with a fresh buffer
  at every refresh;
* target speeds: fractions of the scene's speed limit, 15 m/s only where the limit is missing
  (NaN): a limit of 0 gives targets of 0 (the ego brakes at -3 m/s^2 and, IDM not being
  clamped, reverses).

Known differences: the corridor's round joins are exact circular arcs (GEOS approximates them
by chords, 16 per quarter circle, so the corridor here is up to 1.4 mm wider at path bends and
GEOS's input simplification of nearly collinear vertices is not reproduced); ties in the lead
distance go to the first object in navsim's map order (static objects, then vehicles,
pedestrians and bicycles, each by distance to the ego centre), where navsim takes the first in
its STR-tree order; NaN poses (navsim's zero-speed-limit stand-still case, 0 / 0 in IDM) become
(0, 0, 0) of the scene frame, where navsim puts them at the map origin.
"""

from feax.scoring.pdm_closed.constants import *  # noqa: F403  (the constants are part of the public surface)
from feax.scoring.pdm_closed.forecast import candidate_pdms, constant_velocity_forecast
from feax.scoring.pdm_closed.planner import PDMClosedOutput, batch_to_scenes, pdm_closed, pdm_closed_trajectory

__all__ = [
    "PDMClosedOutput",
    "batch_to_scenes",
    "candidate_pdms",
    "constant_velocity_forecast",
    "pdm_closed",
    "pdm_closed_trajectory",
]
