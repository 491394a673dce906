"""PDM-Closed on hand-built scenes, and `feax reference`."""

import numpy as np
import torch

from feax.cli import main
from feax.data.scene import collate_scenes, read_scenes, write_scene, write_shard
from feax.scoring import PDMScorer
from feax.scoring.pdm_closed import pdm_closed_trajectory
from feax.testing import AgentSpec, straight_road_scene


def test_free_road_follows_the_centerline_and_speeds_up_to_the_limit():
    scene = straight_road_scene(speed=10.0, with_reference=False)  # speed limit 15 m/s
    ref = pdm_closed_trajectory(scene)
    assert ref.shape == (51, 3) and ref.dtype == torch.float64
    assert ref[:, 1].abs().max() < 1e-9 and ref[:, 2].abs().max() < 1e-9  # the centerline (y = 0) wins
    v = torch.diff(ref[:, 0]) / 0.1
    # quirk: the first step brakes at -3 m/s^2 (zero lead buffer), then IDM accelerates (a_max 1.5)
    assert abs(float(v[0]) - 10.0) < 1e-9 and abs(float(v[1]) - 9.7) < 1e-9
    assert float(v[-1]) > 12.0 and float(v.max()) <= 15.0 + 1e-9
    assert torch.equal(ref, pdm_closed_trajectory(scene))  # deterministic


def test_stops_behind_a_stopped_car_without_touching_it():
    car = AgentSpec(x=40.0, y=0.0)
    scene = straight_road_scene(speed=10.0, agents=[car], with_reference=False)
    ref = pdm_closed_trajectory(scene)
    front = ref[:, 0] + 4.049
    assert float(front.max()) < 40.0 - 2.25  # the car's rear bumper
    v = torch.diff(ref[:, 0]) / 0.1
    assert float(v[-1]) < 2.5 and bool((torch.diff(v[-20:]) < 0).all())  # braking to a stop behind it
    scene.reference_trajectory = ref.numpy().astype(np.float32)
    r = PDMScorer().score(collate_scenes([scene]), torch.zeros(1, 1, 8, 3, dtype=torch.float64))
    assert float(r.reference.nc[0, 0]) == 1.0


def test_batch_and_list_inputs_agree_and_curves_are_followed():
    a = straight_road_scene(token="a", speed=8.0, with_reference=False)
    # a left curve: bend the centerline (and leave the polygons; only the path matters here)
    b = straight_road_scene(token="b", speed=8.0, with_reference=False)
    s = np.clip(b.centerline[:, 0], 0, None)
    R = 60.0
    th = s / R
    b.centerline = np.stack(
        [
            np.where(b.centerline[:, 0] > 0, R * np.sin(th), b.centerline[:, 0]),
            np.where(b.centerline[:, 0] > 0, R * (1 - np.cos(th)), 0.0),
            np.where(b.centerline[:, 0] > 0, th, 0.0),
        ],
        -1,
    ).astype(np.float32)
    out = pdm_closed_trajectory([a, b])
    assert out.shape == (2, 51, 3)
    assert torch.allclose(out, pdm_closed_trajectory(collate_scenes([a, b])), atol=1e-12)
    # poses of the curved path lie on the circle of radius 60 m (or on its +-1 m offsets)
    ctr = out[1, 10:, :2] - torch.tensor([0.0, R], dtype=torch.float64)
    radius = ctr.norm(dim=-1)
    assert (radius - radius[0]).abs().max() < 0.05 and min(abs(float(radius[0]) - R + d) for d in (-1, 0, 1)) < 0.05


def test_feax_reference_fills_files_and_shards(tmp_path):
    s1 = straight_road_scene(token="one", speed=6.0, with_reference=False)
    s2 = straight_road_scene(token="two", speed=9.0, with_reference=False)
    s3 = straight_road_scene(token="three", speed=9.0)
    write_scene(tmp_path / "one.npz", s1)
    write_shard(tmp_path / "shard.npz", [s2, s3])
    before = read_scenes(tmp_path / "shard.npz")[1].reference_trajectory.copy()
    assert main(["reference", str(tmp_path), "--workers", "2"]) == 0
    one = read_scenes(tmp_path / "one.npz")[0]
    two, three = read_scenes(tmp_path / "shard.npz")
    np.testing.assert_allclose(one.reference_trajectory, pdm_closed_trajectory(s1).numpy(), atol=1e-6)
    assert two.reference_trajectory is not None
    np.testing.assert_array_equal(three.reference_trajectory, before)  # kept: it had one
    mtime = (tmp_path / "one.npz").stat().st_mtime_ns
    assert main(["reference", str(tmp_path / "one.npz")]) == 0
    assert (tmp_path / "one.npz").stat().st_mtime_ns == mtime  # nothing to do: not rewritten


def test_feax_reference_of_a_shard_equals_pdm_closed_one_scene_at_a_time(tmp_path):
    """The batched run (chunks grouped by size, only the shard's reference key rewritten) gives
    each scene the reference it gets alone, and the file `write_shard` writes for them."""
    from pathlib import Path

    from feax.data.scene import npz_bytes, stack_shard

    fixture = Path(__file__).parents[1] / "fixtures" / "pdm-closed-navsim" / "scenes.npz"
    scenes = read_scenes(fixture)[::9][:14]  # synthetic and conformance scenes of many sizes
    for s in scenes:
        s.reference_trajectory = None
    path = write_shard(tmp_path / "shard.npz", scenes)
    assert main(["reference", str(path), "--workers", "1"]) == 0
    for s, got in zip(scenes, read_scenes(path)):
        alone = pdm_closed_trajectory(s).numpy().astype(np.float32)
        np.testing.assert_array_equal(got.reference_trajectory, alone)
        s.reference_trajectory = alone
    assert path.read_bytes() == npz_bytes(stack_shard(scenes))
