import pytest
import torch

from feax.data.scene import collate_scenes
from feax.encoders import ENCODERS, BEVRasterEncoder, CachedFeatureEncoder, EgoStatusEncoder, ego_status_features
from feax.testing import straight_road_scene


@pytest.fixture
def batch():
    return collate_scenes([straight_road_scene(token=f"s{i}", speed=4.0 + 3 * i) for i in range(3)])


def test_ego_status_features_layout(batch):
    f = ego_status_features(batch, velocity_scale=10.0, acceleration_scale=3.0, position_scale=20.0)
    assert f.shape == (3, 20)
    torch.testing.assert_close(f[:, :4], batch.driving_command)
    torch.testing.assert_close(f[:, 4:6], batch.ego_velocity / 10.0)
    # history x at t = -1.5 s of the 4 m/s scene: -6 m / 20
    assert f[0, 8].item() == pytest.approx(-6.0 / 20.0)
    assert f[0, 10].item() == pytest.approx(0.0)  # heading kept in radians


def test_acceleration_range_clamps_only_the_longitudinal_acceleration(batch):
    batch.ego_acceleration = torch.tensor([[3.4, 1.2], [-7.0, -0.5], [0.4, 0.0]])
    f = ego_status_features(batch, acceleration_scale=3.0, acceleration_range=(-6.0, 1.0))
    torch.testing.assert_close(f[:, 6], torch.tensor([1.0, -6.0, 0.4]) / 3.0)
    torch.testing.assert_close(f[:, 7], torch.tensor([1.2, -0.5, 0.0]) / 3.0)  # lateral untouched
    torch.testing.assert_close(ego_status_features(batch)[:, 6], batch.ego_acceleration[:, 0] / 3.0)


def test_ego_encoder_one_token(batch):
    e = EgoStatusEncoder(out_dim=16, hidden=8)
    out = e(batch)
    assert out.shape == (3, 1, 16)
    assert not torch.allclose(out[0], out[2])  # different speeds, different tokens


def test_bev_encoder(batch):
    batch.extras["bev"] = torch.rand(3, 4, 32, 48)
    e = BEVRasterEncoder(in_channels=4, channels=[8, 16], out_dim=24, token_grid=4)
    out = e(batch)
    assert out.shape == (3, 16, 24) and torch.isfinite(out).all()
    out.sum().backward()
    assert e.cnn[0].weight.grad is not None


def test_bev_encoder_errors(batch):
    e = BEVRasterEncoder(in_channels=4)
    with pytest.raises(KeyError, match="bev"):
        e(batch)
    batch.extras["bev"] = torch.rand(3, 5, 16, 16)
    with pytest.raises(ValueError, match="in_channels is 4"):
        e(batch)


def test_cached_feature_encoder_mask(batch):
    feats = torch.randn(3, 6, 40)
    mask = torch.tensor([[1] * 6, [1] * 3 + [0] * 3, [1] + [0] * 5], dtype=torch.bool)
    batch.extras["features"] = feats
    batch.extras["features_mask"] = mask
    e = CachedFeatureEncoder(in_dim=40, out_dim=8)
    out = e(batch)
    assert out.shape == (3, 6, 8)
    assert torch.equal(e.token_mask(batch), mask)
    assert (out[~mask] == 0).all()
    with pytest.raises(ValueError, match="in_dim is 1536"):
        CachedFeatureEncoder()(batch)
    del batch.extras["features"]
    with pytest.raises(KeyError, match="cached VLM features"):
        e(batch)


def test_registered():
    assert {"BEVRasterEncoder", "CachedFeatureEncoder", "EgoStatusEncoder"} <= set(ENCODERS.list())
