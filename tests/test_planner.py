import math

import numpy as np
import pytest
import torch

from feax.data.normalizer import NAVSIM_RANGES, TrajectoryNormalizer
from feax.data.scene import collate_scenes
from feax.denoisers import DiTDenoiser, MLPDenoiser
from feax.encoders import EgoStatusEncoder
from feax.guidance.base import GuidanceContext, GuidanceOperator
from feax.guidance.update import GuidanceSchedule
from feax.planner import DiffusionPlanner
from feax.regularisers.base import Regulariser
from feax.testing import straight_road_scene


def scenes(n, curve=False):
    out = []
    for i in range(n):
        speed = 2.0 + 12.0 * i / max(1, n - 1)
        t = np.arange(1, 9, dtype=np.float32) * 0.5
        lat = (0.15 * (i % 5 - 2)) * t**2 if curve else 0 * t
        fut = np.stack([speed * t, lat, np.arctan2(2 * 0.15 * (i % 5 - 2) * t, speed) if curve else 0 * t], -1)
        out.append(straight_road_scene(token=f"s{i:03d}", speed=speed, expert_future=fut))
    return collate_scenes(out)


def small_planner(param="x0", denoiser="mlp", **kw):
    torch.manual_seed(0)
    d = (
        MLPDenoiser(width=64, depth=2, token_dim=32)
        if denoiser == "mlp"
        else DiTDenoiser(width=32, depth=2, heads=4, token_dim=32)
    )
    return DiffusionPlanner(d, encoders=[EgoStatusEncoder(out_dim=32, hidden=32)], parameterisation=param, **kw)


# ----------------------------------------------------------------------------------- normaliser
def test_normalizer_navsim_constants_and_round_trip():
    n = TrajectoryNormalizer("navsim")
    lo = torch.tensor([r[0] for r in NAVSIM_RANGES])
    hi = torch.tensor([r[1] for r in NAVSIM_RANGES])
    torch.testing.assert_close(n.normalize(lo), -torch.ones(3))
    torch.testing.assert_close(n.normalize(hi), torch.ones(3))
    x = torch.randn(4, 8, 3) * 10
    torch.testing.assert_close(n.denormalize(n.normalize(x)), x, atol=1e-5, rtol=1e-5)


def test_normalizer_from_datamodule_stats_and_state_dict():
    n = TrajectoryNormalizer("datamodule")
    with pytest.raises(RuntimeError, match="no ranges yet"):
        n.normalize(torch.zeros(3))
    n.fit_stats({"x": [0.0, 40.0], "y": [-4.0, 4.0], "heading": [-1.0, 1.0]})
    torch.testing.assert_close(n.normalize(torch.tensor([20.0, 4.0, -1.0])), torch.tensor([0.0, 1.0, -1.0]))
    m = TrajectoryNormalizer("datamodule")
    m.load_state_dict(n.state_dict())
    torch.testing.assert_close(m.normalize(torch.tensor([40.0, 0.0, 0.0])), torch.tensor([1.0, 0.0, 0.0]))
    # a degenerate split (straight drives only: y in [0, 0]) is widened to min_span
    d = TrajectoryNormalizer("datamodule", min_span=2.0)
    d.fit_stats({"x": [0.0, 40.0], "y": [0.0, 0.0], "heading": [0.0, 0.5]})
    assert d.low.tolist() == [0.0, -1.0, -0.75] and d.high.tolist() == [40.0, 1.0, 1.25]
    with pytest.raises(ValueError, match="cannot read"):
        TrajectoryNormalizer("datamodule").fit_stats({"foo": 1})
    with pytest.raises(ValueError, match="high > low"):
        TrajectoryNormalizer("explicit", (1, 0), (0, 1), (0, 1))


# ----------------------------------------------------------------------------------- parameterisation
@pytest.mark.parametrize("param", ["x0", "eps"])
def test_parameterisations_agree_on_derived_quantities(param):
    """An x0-head and an eps-head that predict the same pair give the same loop and the same x0."""
    batch = scenes(3)
    p = small_planner(param)
    x0 = p.normalizer.normalize(batch.expert_future)
    noise = torch.randn_like(x0)
    t = torch.tensor([10, 50, 90])
    xt = p.schedule.add_noise(x0, noise, t)

    class Oracle(MLPDenoiser):  # outputs the true quantity of its own parameterisation
        def forward(self, x_t, t, tokens, ego, token_mask=None):
            return x0 if param == "x0" else noise

    p.denoiser = Oracle(width=8, depth=1, token_dim=32)
    out, got_x0, got_eps = p.predict(xt, t, *p.encode(batch)[:1], p.ego_features(batch), None)
    torch.testing.assert_close(got_x0, x0, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(got_eps, noise, atol=1e-4, rtol=1e-4)


def test_x0_and_eps_planners_sample_identically_for_equivalent_networks():
    batch = scenes(2)
    px, pe = small_planner("x0"), small_planner("eps")
    base = px.denoiser
    abar = px.schedule.alphas_cumprod

    class AsEps(torch.nn.Module):  # wraps the x0 network and reports the eps it implies
        token_dim, ego_dim = base.token_dim, base.ego_dim

        def forward(self, x_t, t, tokens, ego, token_mask=None):
            x0 = base(x_t, t, tokens, ego, token_mask)
            a = abar[t].view(-1, 1, 1)
            return (x_t - a.sqrt() * x0) / (1 - a).sqrt()

    pe.denoiser = AsEps()
    pe.encoders, pe.token_projections = px.encoders, px.token_projections
    pe.clamp_x0 = px.clamp_x0 = False  # clamping happens after the head; compare the raw maths
    noise = px.initial_noise(batch, 3, seed=1)
    torch.testing.assert_close(px.sample(batch, 3, noise=noise), pe.sample(batch, 3, noise=noise), atol=1e-3, rtol=1e-4)


def test_loss_targets_per_parameterisation():
    batch = scenes(4)
    for param in ("x0", "eps"):
        p = small_planner(param)
        terms = p.loss(batch, generator=torch.Generator().manual_seed(0))
        assert set(terms) == {"loss", f"loss/{param}"}
        assert terms["loss"].item() == pytest.approx(terms[f"loss/{param}"].item())
    # untrained zero-init DiT in x0 mode predicts 0: the loss is the mean square of the normalised target
    p = small_planner("x0", denoiser="dit")
    terms = p.loss(batch)
    x0 = p.normalizer.normalize(batch.expert_future)
    assert terms["loss"].item() == pytest.approx(x0.square().mean().item(), rel=1e-5)


# ----------------------------------------------------------------------------------- regularisers and guidance
class RecordingRegulariser(Regulariser):
    def __init__(self, weight=1.0):
        super().__init__(weight)
        self.seen = []

    def forward(self, x0, batch):
        self.seen.append(x0.detach().clone())
        return x0[..., 1].square().mean()


def test_regulariser_sees_clamped_metres_and_is_weighted():
    batch = scenes(4)
    reg = RecordingRegulariser(weight=0.5)
    p = small_planner("x0", regularisers=[reg])
    terms = p.loss(batch, generator=torch.Generator().manual_seed(0))
    seen = reg.seen[0]
    lo, hi = p.normalizer.low, p.normalizer.high
    assert seen.shape == (4, 8, 3)
    assert (seen >= lo - 1e-5).all() and (seen <= hi + 1e-5).all()
    assert terms["loss"].item() == pytest.approx(
        terms["loss/x0"].item() + 0.5 * terms["loss/RecordingRegulariser"].item(), rel=1e-6
    )


def test_regularise_below_t_keeps_only_the_low_noise_samples_and_scales_by_their_share():
    batch = scenes(6)

    def gen():
        return torch.Generator().manual_seed(3)

    reg = RecordingRegulariser(weight=0.5)
    p = small_planner("x0", regularisers=[reg], regularise_below_t=50)
    keep = p.schedule.sample_timesteps(6, generator=gen()) < 50  # the loss's first draw on `gen`
    assert 0 < int(keep.sum()) < 6  # this seed draws both kinds
    terms = p.loss(batch, generator=gen())
    assert reg.seen[0].shape == (int(keep.sum()), 8, 3)
    share = float(keep.float().mean())
    assert terms["loss"].item() == pytest.approx(
        terms["loss/x0"].item() + 0.5 * share * terms["loss/RecordingRegulariser"].item(), rel=1e-6
    )
    # a bound of T keeps every sample: the paper's form, the same loss as without the option
    full = small_planner("x0", regularisers=[RecordingRegulariser(weight=0.5)], regularise_below_t=100)
    plain = small_planner("x0", regularisers=[RecordingRegulariser(weight=0.5)])
    plain.load_state_dict(full.state_dict())
    a, b = full.loss(batch, generator=gen()), plain.loss(batch, generator=gen())
    assert a["loss"].item() == pytest.approx(b["loss"].item(), rel=1e-6)
    with pytest.raises(ValueError, match="regularise_below_t"):
        small_planner("x0", regularise_below_t=0)


class PullLeft(GuidanceOperator):
    """Cost = sum of (y - target)^2 in metres; records what it is given."""

    def __init__(self, target=3.0, weight=1.0):
        super().__init__(weight)
        self.target = target
        self.calls = []

    def cost(self, x0, context):
        self.calls.append((x0.detach().clone(), context.step, context.num_steps, context.scene_index.clone()))
        return (x0[..., 1] - self.target).square().sum(-1)


def test_guidance_hook_receives_metres_on_the_last_k_steps_and_moves_the_plan():
    batch = scenes(2)
    op = PullLeft(target=3.0)
    p = small_planner("x0", guidance=[op], guidance_schedule=GuidanceSchedule(num_guided_steps=3, step_size=0.2))
    noise = p.initial_noise(batch, 2, seed=0)
    plain = p.sample(batch, 2, noise=noise, guidance=False)
    assert op.calls == []
    guided = p.sample(batch, 2, noise=noise, guidance=True)
    assert [c[1] for c in op.calls] == [1, 2, 3] and all(c[2] == 3 for c in op.calls)
    assert op.calls[0][3].tolist() == [0, 0, 1, 1]  # scene-major rows
    # the operator saw metres: exactly the de-normalised clamped x0 estimate of that step
    got = op.calls[0][0]
    assert got.shape == (4, 8, 3)
    lo, hi = p.normalizer.low, p.normalizer.high
    assert (got >= lo - 1e-4).all() and (got <= hi + 1e-4).all()
    assert got[..., 0].abs().max() > 1.5  # a metre-scale x, not a [-1, 1] normalised value
    # the returned plan (metres) moved toward y = 3 m at every pose
    assert ((guided[..., 1] - 3.0).abs() < (plain[..., 1] - 3.0).abs()).float().mean() > 0.9


def test_guidance_delta_matches_hand_computed_update():
    p = small_planner(
        "x0", guidance=[PullLeft(target=0.0)], guidance_schedule=GuidanceSchedule(num_guided_steps=3, step_size=0.05)
    )
    x0 = torch.zeros(1, 8, 3)
    x0[..., 1] = 0.2
    ctx = GuidanceContext(batch=scenes(1), scene_index=torch.zeros(1, dtype=torch.long))
    delta = p.guidance_delta(x0, ctx, 4, 5)  # the last of 5 sampler steps: j = 3 of K = 3
    # d cost / d y_norm = 2 (y_m - 0) * scale_y > 0 equally at every pose: unit-L2 over 8 xy entries
    want = torch.zeros(1, 8, 3)
    want[..., 1] = -0.05 * 1.0 / math.sqrt(8)
    torch.testing.assert_close(delta, want, atol=1e-6, rtol=1e-5)


# ----------------------------------------------------------------------------------- sampling and rollouts
def test_sample_determinism_and_shapes():
    batch = scenes(3)
    p = small_planner("x0", denoiser="dit")
    a = p.sample(batch, 2, generator=torch.Generator().manual_seed(3))
    b = p.sample(batch, 2, generator=torch.Generator().manual_seed(3))
    assert a.shape == (3, 2, 8, 3) and torch.equal(a, b)
    # per-token noise does not depend on the batch composition
    n_full = p.initial_noise(batch, 2, seed=5)
    n_one = p.initial_noise(batch.select([2]), 2, seed=5)
    assert torch.equal(n_full[2:], n_one)
    torch.testing.assert_close(
        p.sample(batch, 2, noise=n_full)[2:], p.sample(batch.select([2]), 2, noise=n_one), atol=1e-5, rtol=1e-5
    )


def test_rollout_log_probs_equal_recomputed_chain_log_probs():
    batch = scenes(2)
    p = small_planner("x0", denoiser="dit")
    with torch.no_grad():
        for q in p.parameters():
            q.add_(0.05 * torch.randn_like(q))
    r = p.rollout(batch, 4, eta=1.0, generator=torch.Generator().manual_seed(0))
    K = len(p.inference_timesteps)
    assert (
        r.chain.shape == (2, 4, K + 1, 8, 3) and r.log_probs.shape == (2, 4, K) and r.trajectories.shape == (2, 4, 8, 3)
    )
    assert r.timesteps == [80, 60, 40, 20, 0]
    lp = p.chain_log_prob(batch, r.chain, eta=1.0)
    torch.testing.assert_close(lp, r.log_probs, atol=1e-5, rtol=1e-5)
    lp.sum().backward()  # differentiable w.r.t. the weights
    assert any(q.grad is not None and q.grad.abs().sum() > 0 for q in p.denoiser.parameters())
    torch.testing.assert_close(r.trajectories, p.normalizer.denormalize(r.chain[:, :, -1].clamp(-1, 1)))
    # a chain from another policy (teacher) scores lower on average than the policy's own
    other = r.chain.clone()
    other[:, :, 1:] += 0.3 * torch.randn_like(other[:, :, 1:])
    assert p.chain_log_prob(batch, other, eta=1.0).mean() < lp.mean()


def test_planner_config_errors():
    d = MLPDenoiser(token_dim=32)
    with pytest.raises(ValueError, match="descending"):
        DiffusionPlanner(d, inference_timesteps=[20, 40])
    with pytest.raises(ValueError, match="parameterisation"):
        DiffusionPlanner(d, parameterisation="v")
    with pytest.raises(ValueError, match="num_guided_steps"):
        DiffusionPlanner(d, inference_timesteps=[50, 0], guidance_schedule=GuidanceSchedule(num_guided_steps=3))


# ----------------------------------------------------------------------------------- overfitting
@pytest.mark.parametrize("param", ["x0", pytest.param("eps", marks=pytest.mark.slow)])
def test_overfits_16_scenes(param):
    """Loss on a fixed set of 16 scenes falls by 10x, and x0 mode then plans close to the expert."""
    torch.manual_seed(0)
    batch = scenes(16, curve=True)
    p = small_planner(
        param, normalization="explicit", x_range=(0.0, 60.0), y_range=(-8.0, 8.0), heading_range=(-1.0, 1.0)
    )
    opt = torch.optim.AdamW(p.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    eval_g = lambda: torch.Generator().manual_seed(123)  # noqa: E731
    with torch.no_grad():
        first = np.mean([p.loss(batch, generator=eval_g())["loss"].item() for _ in range(1)])
    for _step in range(400):
        loss = p.loss(batch, generator=g)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        last = p.loss(batch, generator=eval_g())["loss"].item()
    assert last < first / 10, (first, last)
    if param == "x0":
        plan = p.sample(batch, 1, noise=p.initial_noise(batch, 1))[:, 0]
        ade = (plan[..., :2] - batch.expert_future[..., :2]).norm(dim=-1).mean()
        mean_plan = batch.expert_future[..., :2].mean(0, keepdim=True)  # the best condition-blind plan
        blind = (mean_plan - batch.expert_future[..., :2]).norm(dim=-1).mean()
        assert ade < 0.2 * blind, (ade, blind)


def test_guided_sampling_works_under_inference_mode():
    """Lightning evaluates under torch.inference_mode(); guidance still differentiates its cost there."""
    batch = scenes(2)
    op = PullLeft(target=3.0)
    p = small_planner("x0", guidance=[op])
    noise = p.initial_noise(batch, 1)
    ref = p.sample(batch, 1, noise=noise)
    from feax.planner import _ordinary_copy

    with torch.inference_mode():
        inf_batch = _ordinary_copy(
            batch
        )  # cloned inside inference mode: inference tensors, as a Lightning loop hands them
        assert inf_batch.expert_future.is_inference()
        got = p.sample(inf_batch, 1, noise=noise.clone())
    assert len(op.calls) == 6  # 3 guided steps per call, both calls
    torch.testing.assert_close(got, ref)
