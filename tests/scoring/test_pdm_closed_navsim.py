"""PDM-Closed against navsim v1.1's rules, on hand-built straight-road scenes.

The expectation is an independent, plain transcription of navsim's ``PDMGenerator`` for a
straight centerline (python loops, numpy and shapely: ``LineString.project``, the vertex-only
path substring buffered with square caps, ``intersects``, footprint ``distance``), written from
the navsim source as read for `shared/specs/pdms.md` section 12, not a call of feax's code.
It checks the three behaviours in which feax used to differ from navsim:

(a) a lead moving backwards relative to its box: navsim projects |v| with the *unflipped* box
    heading (only the forecast motion is flipped);
(b) an agent entering the corridor's far end: navsim's corridor ends at the last path vertex
    inside [s0, s0 + |v_max| * 5 s], up to one vertex spacing short of the interval;
(c) a lead that appears only after 4 s: navsim extends the chosen proposal alone, with a fresh
    lead buffer at every refresh, so nothing leaks in from the path's other proposals;

and the speed-limit fallback (15 m/s only for a missing limit). The chosen proposal comes from
the scorer (tested on its own by the conformance suite); everything the IDM unroll produces
is compared with the transcription, for all 15 proposals and the chosen one's extension.
"""

import math

import numpy as np
import pytest
import torch
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import substring

from feax.data.scene import collate_scenes
from feax.scoring.pdm_closed import pdm_closed, pdm_closed_trajectory
from feax.testing import AgentSpec, straight_road_scene

HL, HW, RAC = 5.176 / 2, 2.297 / 2, 5.176 / 2 - 1.127  # Pacifica: half length, half width, rear axle to centre
FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)


def _box(x, y, h, hl, hw):
    c, s = math.cos(h), math.sin(h)
    return Polygon(
        [
            (x + c * hl - s * hw, y + s * hl + c * hw),
            (x - c * hl - s * hw, y - s * hl + c * hw),
            (x - c * hl + s * hw, y - s * hl - c * hw),
            (x + c * hl + s * hw, y + s * hl - c * hw),
        ]
    )


class _Path:
    """One navsim proposal path (a straight road: the ego heading along it is 0)."""

    def __init__(self, xy, s0, v_max, objects):
        self.line = LineString(xy)
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
        end = min(s0 + abs(v_max) * 50 * 0.1, self.line.length)
        # PDMPath.substring: the path vertices inside [s0, end] (shapely's own substring when
        # fewer than two), buffered with square caps
        inside = xy[(s0 <= arc) & (arc <= end)]
        piece = LineString(inside) if len(inside) > 1 else substring(self.line, s0, end)
        self.corridor = piece.buffer(HW, cap_style="square")
        self.objects = objects

    def refresh(self, i, s_prev, share):
        """Leading-agent buffers of the proposals (in order) at refresh step i."""
        buf, out = [0.0, 0.0, 0.0], []
        for s in s_prev:
            if not share:
                buf = [0.0, 0.0, 0.0]
            ahead = [
                o
                for o in self.objects
                if o[1][i // 2].intersects(self.corridor) and self.line.project(o[1][i // 2].centroid) > s
            ]
            if ahead:
                q = self.line.interpolate(min(max(s, 1e-5), self.line.length))
                ego = _box(q.x + RAC, q.y, 0.0, HL, HW)
                d = [ego.distance(o[1][i // 2]) for o in ahead]
                k = int(np.argmin(d))
                buf[0] = s + d[k]
                buf[1] = ahead[k][2] * math.cos(ahead[k][3] - 0.0) if ahead[k][0] else 0.0
            else:
                buf[0], buf[2] = self.line.length, HL
            out.append(list(buf))
        return out


def _idm(s, v, target, lead):
    x_lead, v_lead, l_r = (np.float64(x) for x in lead)
    s, v = np.float64(s), np.float64(v)
    s_star = 1.0 + v * 1.5 + v * (v - v_lead) / (2 * np.sqrt(1.5 * 3.0))
    gap = max(x_lead - s - l_r, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        acc = np.clip(1.5 * (1 - (v / np.float64(target)) ** 10 - (s_star / gap) ** 2), -3.0, 1.5)
    return float(s + 0.1 * v), float(v + 0.1 * acc)


def navsim_idm(scene, choice=None):
    """navsim v1.1's proposal unroll (and the chosen proposal's extension) on a scene.

    Returns:
        progress (15, 51): IDM progress per proposal; rows other than `choice` stop at step 40.
    """
    cl = np.asarray(scene.centerline, np.float64)
    limit = float(scene.speed_limit)
    targets = [f * (15.0 if math.isnan(limit) else limit) for f in FRACTIONS]
    ego0 = _box(RAC, 0.0, 0.0, HL, HW)
    objects = []  # (is_agent, polygon on each of the 26 maps, |v|, box heading)
    for n in np.nonzero(scene.agent_valid[0])[0]:
        x, y, h, ln, wd = (float(v) for v in scene.agent_boxes[0, n])
        vx, vy = (float(v) for v in scene.agent_velocity[n])
        agent = int(scene.agent_types[n]) <= 2
        speed = math.hypot(vx, vy) if agent else 0.0
        rel = math.atan2(math.sin(h - math.atan2(vy, vx)), math.cos(h - math.atan2(vy, vx)))
        th = h if abs(rel) < math.pi / 2 else h + math.pi  # the forecast moves along the (flipped) box heading
        polys = [
            _box(x + 0.2 * m * speed * math.cos(th), y + 0.2 * m * speed * math.sin(th), h, ln / 2, wd / 2)
            for m in range(26)
        ]
        if not polys[0].intersects(ego0):  # objects overlapping the ego at t0 are ignored
            objects.append((agent, polys, speed, h))
    progress = np.zeros((15, 51))
    state = []
    for p, off in enumerate((0.0, -1.0, 1.0)):
        xy = cl[:, :2] + off * np.stack([np.cos(cl[:, 2] + math.pi / 2), np.sin(cl[:, 2] + math.pi / 2)], -1)
        s0 = LineString(xy).project(Point(0.0, 0.0))
        path = _Path(xy, s0, max(targets), objects)
        s, v = [s0] * 5, [float(scene.ego_velocity[0])] * 5
        lead = [[0.0, 0.0, 0.0]] * 5
        progress[p * 5 : p * 5 + 5, 0] = s0
        for i in range(1, 41):
            if i % 2 == 0:
                lead = path.refresh(i, s, share=True)  # one buffer shared by the path's proposals
            for r in range(5):
                s[r], v[r] = _idm(s[r], v[r], targets[r], lead[r])
                progress[p * 5 + r, i] = s[r]
        progress[p * 5 : p * 5 + 5, 41:] = progress[p * 5 : p * 5 + 5, 40:41]
        state.append((path, s, v, lead))
    if choice is not None:  # generate_trajectory: the chosen proposal alone, fresh buffers
        p, r = divmod(int(choice), 5)
        path, s, v, lead = state[p]
        s, v, lead = s[r], v[r], lead[r]
        for i in range(41, 51):
            if i % 2 == 0:
                lead = path.refresh(i, [s], share=False)[0]
            s, v = _idm(s, v, targets[r], lead)
            progress[int(choice), i] = s
    return progress


def _check(scene):
    out = pdm_closed([scene])
    choice = int(out.choice[0])
    want = navsim_idm(scene, choice)
    got = out.progress[0].numpy()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    # the reference is the chosen proposal's path at that progress (x = s - 30 on this road)
    x = np.clip(want[choice], 1e-5, None) - 30.0
    np.testing.assert_allclose(out.trajectory[0, :, 0].numpy(), x, rtol=0, atol=1e-9)
    return out, want


def test_a_backwards_moving_lead_uses_the_unflipped_heading():
    # box heading 0 (like the ego), rolling backwards at 3 m/s towards the ego: navsim's lead
    # speed is +3 (|v| cos(0)), its forecast moves it backwards
    car = AgentSpec(x=35.0, y=0.0, heading=0.0, speed=-3.0)
    scene = straight_road_scene(speed=10.0, agents=[car], with_reference=False)
    out, want = _check(scene)
    # the lead really was followed: every proposal ends well short of the free-road distance
    assert want[:, 40].max() - want[:, 0].max() < 36.0


def test_b_agent_entering_the_corridor_far_end():
    # limit 13.3 m/s: the corridor interval ends at s0 + 66.5 m, between two 1 m path vertices,
    # so navsim's corridor ends at x = 66 (+ half width cap), not 66.5. The oncoming car's near
    # end reaches x = 67.4 at 0.2 s (inside an interpolated corridor, outside navsim's) and
    # x = 66.4 at 0.4 s.
    car = AgentSpec(x=70.65, y=0.0, heading=math.pi, speed=5.0)
    scene = straight_road_scene(speed=10.0, agents=[car], with_reference=False)
    scene.speed_limit = np.float32(13.3)
    out, want = _check(scene)
    # at step 2 (map 1, 0.2 s) nobody leads yet, so the fastest centerline proposal accelerates
    # freely into step 3: 10 - 0.3 (the zero buffer at step 1) then the free-road IDM
    v2 = (want[4, 3] - want[4, 2]) / 0.1
    assert v2 > 9.7


def test_c_lead_appearing_after_4_s_sees_only_the_chosen_proposal():
    # a car drifting diagonally into the ego's lane enters the corridors only after 4 s,
    # between the slow proposals (behind it) and the fast ones (past it): in the extension the
    # chosen proposal must not inherit the lead speed the slower proposals saw
    car = AgentSpec(x=88.0, y=-12.5, heading=math.pi - 0.25, speed=10.0)
    scene = straight_road_scene(speed=12.0, agents=[car], with_reference=False)
    out, want = _check(scene)
    choice = int(out.choice[0])
    assert want[choice, 50] > want[choice, 40]  # extended past 4 s


def test_speed_limit_zero_brakes_and_nan_falls_back_to_15():
    zero = straight_road_scene(token="zero", speed=8.05, with_reference=False)
    zero.speed_limit = np.float32(0.0)
    missing = straight_road_scene(token="nan", speed=8.05, with_reference=False)
    missing.speed_limit = np.float32("nan")
    out = pdm_closed([zero, missing])
    # limit 0: targets 0, so (v / 0)^10 = inf and every proposal brakes at -3 m/s^2 on every
    # step, through zero speed into reversing (the IDM is not clamped)
    expect = [float(zero.ego_velocity[0])]
    for _ in range(40):
        expect.append(expect[-1] + 0.1 * -3.0)
    np.testing.assert_allclose(out.speed[0, :, :41].numpy(), np.broadcast_to(expect, (15, 41)), rtol=0, atol=1e-12)
    assert expect[-1] < -3.0  # reversing by 4 s
    # missing limit: 15 m/s fallback; the fastest proposal accelerates towards 15
    np.testing.assert_allclose(navsim_idm(missing, int(out.choice[1])), out.progress[1].numpy(), atol=1e-9)
    assert float(out.speed[1, 4, 40]) > 12.0
    np.testing.assert_allclose(navsim_idm(zero, int(out.choice[0])), out.progress[0].numpy(), atol=1e-9)


def test_batched_equals_one_at_a_time():
    scenes = [
        straight_road_scene(token="a", speed=10.0, agents=[AgentSpec(x=35.0, y=0.0, speed=-3.0)], with_reference=False),
        straight_road_scene(token="b", speed=6.0, with_reference=False),
        straight_road_scene(
            token="c",
            speed=12.0,
            agents=[
                AgentSpec(x=88.0, y=-12.5, heading=math.pi - 0.25, speed=10.0),
                AgentSpec(x=20.0, y=3.5, speed=4.0),
                AgentSpec(x=60.0, y=0.3, type=3, length=0.5, width=0.5),
            ],
            with_reference=False,
        ),
    ]
    scenes[1].centerline = scenes[1].centerline[::2].copy()  # a different vertex count
    together = pdm_closed(scenes)
    for i, s in enumerate(scenes):
        alone = pdm_closed([s])
        assert int(alone.choice[0]) == int(together.choice[i])
        torch.testing.assert_close(alone.trajectory[0], together.trajectory[i], rtol=0, atol=1e-9)
        torch.testing.assert_close(alone.progress[0], together.progress[i], rtol=0, atol=1e-9)
    # the public entry points agree with the batched implementation
    torch.testing.assert_close(pdm_closed_trajectory(scenes[2]), together.trajectory[2], rtol=0, atol=1e-9)
    torch.testing.assert_close(
        pdm_closed_trajectory(collate_scenes(scenes), chunk=2), together.trajectory, rtol=0, atol=1e-9
    )
    # the corridor search and the scoring in groups (each padded to its own scenes): bit-equal
    for sub_chunk in (1, 2):
        grouped = pdm_closed(scenes, sub_chunk=sub_chunk)
        assert torch.equal(grouped.choice, together.choice)
        for k in ("trajectory", "proposals", "scores", "progress", "speed"):
            assert torch.equal(getattr(grouped, k), getattr(together, k)), (sub_chunk, k)
    with pytest.raises(ValueError, match="sub_chunk"):
        pdm_closed(scenes, sub_chunk=0)


@pytest.mark.parametrize("limit", [float("nan"), 0.0, 9.0])
def test_plain_free_road_matches_the_transcription(limit):
    scene = straight_road_scene(speed=9.5, with_reference=False)
    scene.speed_limit = np.float32(limit)
    out = pdm_closed([scene])
    np.testing.assert_allclose(out.progress[0].numpy(), navsim_idm(scene, int(out.choice[0])), atol=1e-9)
