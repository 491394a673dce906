"""BEV renders and plots: sizes, orientation, the plan drawn where its footprint is, violations marked."""

import numpy as np
import pytest
import torch

from feax import viz
from feax.data.scene import collate_scenes
from feax.geometry.boxes import ego_footprint
from feax.testing import AgentSpec, straight_road_scene


def straight_plan(speed=10.0, y=0.0):
    t = np.arange(1, 9) * 0.5
    return np.stack([speed * t, np.full(8, y), np.zeros(8)], -1)


def sharp_turn_plan(radius=12.0, speed=8.0):
    """A left arc of constant curvature 1 / radius driven at `speed` (bound at 10 m/s: 0.06 1/m)."""
    s = speed * np.arange(1, 9) * 0.5
    th = s / radius
    return np.stack([radius * np.sin(th), radius * (1 - np.cos(th)), th], -1)


def colour_mask(img, colour):
    return np.all(img == np.array(colour, np.uint8), axis=-1)


def test_view_orientation_forward_up_left_left():
    view = viz.BEVView(x_range=(-10.0, 30.0), y_range=(-20.0, 20.0), pixels_per_metre=5.0)
    assert view.size == (200, 200)
    col, row = view.to_pixels(np.array([0.0, 0.0]))
    ahead = view.to_pixels(np.array([10.0, 0.0]))
    left = view.to_pixels(np.array([0.0, 4.0]))
    assert ahead[1] == pytest.approx(row - 50.0) and ahead[0] == pytest.approx(col)  # 10 m ahead: 50 px up
    assert left[0] == pytest.approx(col - 20.0) and left[1] == pytest.approx(row)  # 4 m left: 20 px left
    with pytest.raises(ValueError, match="empty window"):
        viz.BEVView(x_range=(1.0, 0.0))


def test_render_size_non_empty_and_plan_at_its_footprint(straight_scene):
    view = viz.BEVView()
    plan = straight_plan()
    img = viz.render_scene(straight_scene, plan, view=view)
    assert img.shape == view.size + (3,) and img.dtype == np.uint8
    # the road (drivable fill) and the background are both present: the map was drawn
    assert colour_mask(img, viz.DRIVABLE).sum() > 1000 and colour_mask(img, viz.BACKGROUND).sum() > 1000
    plan_px = colour_mask(img, viz.PLAN)
    assert plan_px.sum() > 200
    # every planned pose's position and every footprint corner has plan colour within 1 px
    corners = ego_footprint(torch.tensor(plan)).numpy().reshape(-1, 2)
    for pt in np.concatenate([plan[:, :2], corners]):
        c, r = view.to_int_pixels(pt)
        assert plan_px[max(0, r - 1) : r + 2, max(0, c - 1) : c + 2].any(), f"no plan pixel at {pt}"
    # nothing of the plan colour far from the plan (e.g. the right half, y < -5 m)
    c_right = view.to_int_pixels(np.array([0.0, -5.0]))[0]
    assert not plan_px[:, c_right:].any()
    # without a plan, no plan-coloured pixel anywhere
    assert not colour_mask(viz.render_scene(straight_scene, None, view=view, legend=False), viz.PLAN).any()


def test_off_road_footprints_are_red_and_on_road_are_not(straight_scene):
    # road spans y in [-1.75, 5.25]: y = -3 puts every footprint partly off the road
    off = viz.render_scene(straight_scene, straight_plan(y=-3.0), legend=False)
    on = viz.render_scene(straight_scene, straight_plan(), legend=False)
    assert colour_mask(off, viz.PLAN_VIOLATION).sum() > 100
    assert not colour_mask(on, viz.PLAN_VIOLATION).any()
    v = viz.plan_violations(straight_scene, straight_plan(y=-3.0))
    assert v.drivable and v.pose_off_road.all()
    assert not viz.plan_violations(straight_scene, straight_plan()).drivable


def test_plan_violations_match_shapely_on_a_conformance_curve():
    shapely = pytest.importorskip("shapely")
    from shapely.geometry import Point, Polygon
    from shapely.ops import unary_union

    from feax.data.scene import read_scenes
    from feax.types import PolygonType
    from tests.helpers import CONFORMANCE

    path = CONFORMANCE / "scenes" / "curve_narrow.npz"
    scene = read_scenes(path)[0]
    area = unary_union([Polygon(p) for p in scene.polygons(PolygonType.DRIVABLE)])
    rng = np.random.default_rng(0)
    for _ in range(5):
        plan = scene.expert_future.astype(np.float64).copy()
        plan[:, 1] += rng.uniform(-3, 3)
        corners = ego_footprint(torch.tensor(plan)).numpy()
        want = np.array([[not area.contains(Point(*c)) for c in pose] for pose in corners])
        got = viz.plan_violations(scene, plan).corner_off_road
        np.testing.assert_array_equal(got, want)
    assert shapely


def test_curvature_marks_on_a_fast_sharp_turn_only(straight_scene):
    zz = viz.render_scene(straight_scene, sharp_turn_plan(radius=10.0, speed=10.0), legend=False)
    assert colour_mask(zz, viz.CURVATURE_MARK).sum() > 20
    assert viz.plan_violations(straight_scene, sharp_turn_plan(radius=10.0, speed=10.0)).curvature
    assert not colour_mask(viz.render_scene(straight_scene, straight_plan(), legend=False), viz.CURVATURE_MARK).any()


def test_batch_row_renders_like_the_scene():
    a = straight_road_scene("a", agents=[AgentSpec(20.0, 3.5, speed=5.0), AgentSpec(12.0, -1.0, type=3)])
    b = straight_road_scene("b", speed=4.0, num_lanes=3)
    batch = collate_scenes([a, b])
    for i, s in enumerate((a, b)):
        np.testing.assert_array_equal(
            viz.render_scene(batch, straight_plan(), index=i), viz.render_scene(s, straight_plan())
        )
    with pytest.raises(IndexError):
        viz.render_scene(batch, index=2)


def near(img, colour, tol=3):
    return np.all(np.abs(img.astype(int) - np.array(colour)) <= tol, axis=-1)


def test_intermediates_drawn_in_their_colours(straight_scene):
    view = viz.BEVView()
    steps = np.stack([straight_plan(y=-8.0 + 2.0 * k) for k in range(3)])  # clear of the plan
    img = viz.render_scene(
        straight_scene,
        straight_plan(),
        view=view,
        plan_before_guidance=straight_plan(y=3.0),
        x0_steps=steps,
        legend=False,
    )
    base = viz.render_scene(straight_scene, straight_plan(), view=view, legend=False)
    assert near(img, viz.UNGUIDED).sum() > 50 and not near(base, viz.UNGUIDED).any()
    # each x0 estimate's points are dots of that step's colour
    for k, xs in enumerate(steps):
        c, r = view.to_int_pixels(xs[3, :2])
        assert near(img[r - 1 : r + 2, c - 1 : c + 2], viz.X0_STEPS[k]).any(), f"x0 step {k} not drawn"


def test_tile_layout():
    ims = [np.full((10, 20, 3), i * 40, np.uint8) for i in range(5)]
    t = viz.tile(ims, columns=3, pad=2)
    assert t.shape == (2 * 10 + 2, 3 * 20 + 2 * 2, 3)
    assert (t[12:22, 22:42] == 160).all()  # image 4 is row 1, column 1
    with pytest.raises(ValueError):
        viz.tile([np.zeros((2, 2, 3), np.uint8), np.zeros((3, 2, 3), np.uint8)])


def test_bar_heights_are_proportional_to_values():
    img = viz.plot_grouped_bars(["a", "b"], {"": [1.0, 3.0]}, title="t", ylabel="y", ymax=4.0)
    mask = colour_mask(img, viz.PALETTE[0])
    cols = np.flatnonzero(mask.any(0))
    # two bars: split the bar columns at the largest gap
    gap = np.argmax(np.diff(cols))
    h1 = mask[:, cols[: gap + 1]].sum(0).max()
    h2 = mask[:, cols[gap + 1 :]].sum(0).max()
    assert h2 / h1 == pytest.approx(3.0, rel=0.03)


def test_curvature_plot_marks_points_above_the_bound():
    red = (40, 40, 220)
    speeds = np.array([1.0, 3.0, 10.0, 12.0])
    inside = viz.plot_curvature_vs_speed(speeds, np.array([0.05, 0.1, 0.03, 0.02]))
    outside = viz.plot_curvature_vs_speed(speeds, np.array([0.05, 0.1, 0.2, 0.02]), max_kappa=0.3)
    assert inside.shape == (420, 640, 3)
    below_legend = slice(120, None)  # the legend (with a red swatch) is at the top right
    assert not colour_mask(inside, red)[below_legend].any()
    assert colour_mask(outside, red)[below_legend].sum() > 5
    with pytest.raises(ValueError):
        viz.plot_curvature_vs_speed(np.zeros(3), np.zeros(2))


def test_save_png_round_trip(tmp_path, straight_scene):
    import cv2

    img = viz.render_scene(straight_scene, straight_plan())
    p = viz.save_png(tmp_path / "sub" / "a.png", img)
    np.testing.assert_array_equal(cv2.imread(str(p)), img)
