"""Property tests (hypothesis) of the geometry: analytic curvature of circles, SE(2) round trips,
rigid-motion invariance of curvature and of the box overlap test.

Every expectation is independent of the code under test: the curvature of a uniformly sampled
circle under the estimator's central differences is known in closed form, and a rigid motion of
the plane changes neither curvature nor whether two boxes overlap. Example budgets: the profiles
in tests/conftest.py (HYPOTHESIS_PROFILE=thorough for a long random run).
"""

import math

import numpy as np
import torch
from hypothesis import given
from hypothesis import strategies as st

from feax.data.convert_common import poses_to_rel, rotate, to_rel, wrap_angle
from feax.geometry.boxes import box_corners, boxes_overlap
from feax.geometry.curvature import curvature_profile

coordinate = st.floats(-1e3, 1e3, allow_nan=False)
angle = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)


def rigid(xy: np.ndarray, phi: float, tx: float, ty: float) -> np.ndarray:
    """Rotate (..., 2) points by phi about the origin, then translate by (tx, ty)."""
    c, s = math.cos(phi), math.sin(phi)
    return np.stack([c * xy[..., 0] - s * xy[..., 1] + tx, s * xy[..., 0] + c * xy[..., 1] + ty], -1)


# ---------------------------------------------------------------------------- curvature
@given(
    radius=st.floats(2.0, 500.0),
    step_angle=st.floats(0.01, 0.3),
    left=st.booleans(),
    phi=angle,
    tx=coordinate,
    ty=coordinate,
    n=st.integers(3, 41),
)
def test_circle_curvature_at_interior_points_is_the_central_difference_closed_form(
    radius, step_angle, left, phi, tx, ty, n
):
    """Uniform samples theta apart on a circle of radius R: the chord-parameterised central
    differences give |x'| = cos(theta / 2) and |x''| = 1 / R (perpendicular), so
    kappa = 1 / (R cos^2(theta / 2)) at every interior point, whatever the pose of the circle."""
    a = np.arange(n) * step_angle
    sign = 1.0 if left else -1.0
    local = np.stack([radius * np.sin(a), sign * radius * (1 - np.cos(a))], -1)
    xy = torch.from_numpy(rigid(local, phi, tx, ty))
    kappa = curvature_profile(xy, smoothing=None).kappa.numpy()
    expected = sign / (radius * math.cos(step_angle / 2) ** 2)
    np.testing.assert_allclose(kappa[1:-1], expected, rtol=1e-6)
    assert kappa[0] == 0 and kappa[-1] == 0
    # and within 2.5 % of the true curvature 1 / R for steps up to 0.3 rad
    np.testing.assert_allclose(kappa[1:-1], sign / radius, rtol=0.025)


@given(
    speeds=st.lists(st.floats(0.5, 20.0), min_size=8, max_size=8),
    turns=st.lists(st.floats(-0.3, 0.3), min_size=8, max_size=8),
    phi=angle,
    tx=coordinate,
    ty=coordinate,
    smoothing=st.booleans(),
)
def test_curvature_is_invariant_under_rigid_motion_and_flips_sign_under_reflection(
    speeds, turns, phi, tx, ty, smoothing
):
    """Smoothing is linear with replicate padding and the differences use arc lengths only, so a
    rotation + translation leaves kappa and speed unchanged and a mirror image negates kappa."""
    heading = np.cumsum(turns)
    step = np.asarray(speeds) * 0.5
    xy = np.cumsum(np.stack([step * np.cos(heading), step * np.sin(heading)], -1), 0)
    kw = {} if smoothing else {"smoothing": None}  # the default kernel, or none
    base = curvature_profile(torch.from_numpy(xy), **kw)
    moved = curvature_profile(torch.from_numpy(rigid(xy, phi, tx, ty)), **kw)
    mirrored = curvature_profile(torch.from_numpy(xy * np.array([1.0, -1.0])), **kw)
    # translations up to 1e3 m cost ~1e-13 relative in fp64; the tolerance is far above that
    np.testing.assert_allclose(moved.kappa.numpy(), base.kappa.numpy(), atol=1e-7)
    np.testing.assert_allclose(moved.speed.numpy(), base.speed.numpy(), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(mirrored.kappa.numpy(), -base.kappa.numpy(), atol=1e-9)


# ---------------------------------------------------------------------------- SE(2)
@given(
    points=st.lists(st.tuples(coordinate, coordinate, angle), min_size=1, max_size=10),
    origin=st.tuples(coordinate, coordinate, angle),
)
def test_se2_relative_frame_round_trips(points, origin):
    """Global -> origin frame -> global is the identity; headings come back modulo 2 pi."""
    poses = np.array(points, np.float64)
    rel = poses_to_rel(poses, origin)
    back_xy = rotate(rel[:, :2], origin[2]) + np.array(origin[:2])
    np.testing.assert_allclose(back_xy, poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(to_rel(back_xy, origin), rel[:, :2], atol=1e-9)
    # the relative heading is in [-pi, pi) and differs from the true one by whole turns
    assert np.all((rel[:, 2] >= -math.pi) & (rel[:, 2] < math.pi))
    turns = (poses[:, 2] - origin[2] - rel[:, 2]) / (2 * math.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    # distances are preserved
    d_global = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1)
    d_rel = np.linalg.norm(rel[:, None, :2] - rel[None, :, :2], axis=-1)
    np.testing.assert_allclose(d_rel, d_global, atol=1e-9)


@given(a=st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_is_idempotent_and_keeps_the_direction(a):
    w = float(wrap_angle(a))
    assert -math.pi <= w < math.pi
    assert math.isclose(float(wrap_angle(w)), w, abs_tol=1e-12)
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9) and math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


@given(
    center=st.tuples(coordinate, coordinate),
    heading=angle,
    length=st.floats(0.1, 20.0),
    width=st.floats(0.1, 5.0),
    phi=angle,
    tx=coordinate,
    ty=coordinate,
)
def test_box_corners_move_with_the_box(center, heading, length, width, phi, tx, ty):
    """Corners of the moved box = the moved corners (FL, RL, RR, FR order kept)."""
    c = torch.tensor(center, dtype=torch.float64)
    corners = box_corners(c, torch.tensor(heading, dtype=torch.float64), length, width).numpy()
    moved_c = torch.from_numpy(rigid(np.asarray(center, np.float64), phi, tx, ty))
    moved = box_corners(moved_c, torch.tensor(heading + phi, dtype=torch.float64), length, width).numpy()
    np.testing.assert_allclose(moved, rigid(corners, phi, tx, ty), atol=1e-9)
    # a rectangle: sides of the given lengths, FL - RL along the heading
    np.testing.assert_allclose(np.linalg.norm(corners[0] - corners[1]), length, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(corners[1] - corners[2]), width, rtol=1e-9)


# ---------------------------------------------------------------------------- box overlap
box = st.tuples(st.floats(-15.0, 15.0), st.floats(-15.0, 15.0), angle, st.floats(0.1, 6.0), st.floats(0.1, 3.0))


def _overlap(a, b, grow: float = 0.0) -> bool:
    def t(v):
        return torch.tensor(v, dtype=torch.float64)

    return bool(
        boxes_overlap(
            t(a[:2]), t(a[2]), a[3] / 2 + grow, a[4] / 2 + grow, t(b[:2]), t(b[2]), b[3] / 2 + grow, b[4] / 2 + grow
        )
    )


@given(a=box, b=box, phi=angle, tx=coordinate, ty=coordinate)
def test_box_overlap_is_symmetric_and_invariant_under_rigid_motion(a, b, phi, tx, ty):
    """Whether two rectangles share a point depends only on their relative pose. Pairs within
    1e-6 m of touching are skipped (rounding may decide them either way)."""
    eps = 1e-6
    clear = _overlap(a, b, -eps) == _overlap(a, b, +eps)
    if not clear:
        return
    expected = _overlap(a, b)
    assert _overlap(b, a) == expected

    def move(bx):
        x, y = rigid(np.array(bx[:2], np.float64), phi, tx, ty)
        return (float(x), float(y), bx[2] + phi, bx[3], bx[4])

    assert _overlap(move(a), move(b)) == expected


@given(a=box, b=box)
def test_box_overlap_agrees_with_a_corner_and_edge_test(a, b):
    """Independent check: two convex rectangles intersect iff a corner of one lies in the other
    or two edges cross (plain numpy, no separating axes)."""
    eps = 1e-6
    if _overlap(a, b, -eps) != _overlap(a, b, +eps):
        return

    def corners(bx):
        return box_corners(
            torch.tensor(bx[:2], dtype=torch.float64), torch.tensor(bx[2], dtype=torch.float64), bx[3], bx[4]
        ).numpy()

    ca, cb = corners(a), corners(b)

    def cross(u, v):
        return u[0] * v[1] - u[1] * v[0]

    def inside(p, poly):
        # convex, corners in a consistent (clockwise) order: same side of every edge
        sides = [cross(poly[(i + 1) % 4] - poly[i], p - poly[i]) for i in range(4)]
        return all(c <= 0 for c in sides) or all(c >= 0 for c in sides)

    def cross_segments(p1, p2, q1, q2):
        def d(a_, b_, c_):
            return cross(b_ - a_, c_ - a_)

        return d(p1, p2, q1) * d(p1, p2, q2) < 0 and d(q1, q2, p1) * d(q1, q2, p2) < 0

    meets = (
        any(inside(p, cb) for p in ca)
        or any(inside(p, ca) for p in cb)
        or any(cross_segments(ca[i], ca[(i + 1) % 4], cb[j], cb[(j + 1) % 4]) for i in range(4) for j in range(4))
    )
    assert _overlap(a, b) == meets
