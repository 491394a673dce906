"""GRPO maths (feax/grpo.py) against independent NumPy / analytic references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.stats import norm

from feax.diffusion.schedules import NoiseSchedule
from feax.grpo import advantage_statistics, bc_loss, group_advantages, kl_penalty, policy_loss, step_weights
from feax.samplers.ddim import DDIMSampler


# --------------------------------------------------------------------------------------------
# advantages
# --------------------------------------------------------------------------------------------
def test_advantages_zero_mean_unit_std_per_group():
    g = torch.Generator().manual_seed(0)
    rewards = torch.rand(16, 8, generator=g) * torch.rand(16, 1, generator=g) * 5 + torch.randn(16, 1, generator=g)
    adv = group_advantages(rewards)
    assert adv.shape == (16, 8)
    np.testing.assert_allclose(adv.mean(1).numpy(), 0.0, atol=1e-6)
    np.testing.assert_allclose(adv.std(1).numpy(), 1.0, atol=1e-5)
    # plain NumPy reference (ddof = 1, the 1e-8 guard on the std)
    r = rewards.double().numpy()
    ref = (r - r.mean(1, keepdims=True)) / (r.std(1, ddof=1, keepdims=True) + 1e-8)
    np.testing.assert_allclose(adv.numpy(), ref, rtol=1e-5, atol=1e-6)


def test_advantages_population_std_option():
    rewards = torch.tensor([[0.0, 1.0, 2.0, 7.0]])
    adv = group_advantages(rewards, unbiased=False)
    np.testing.assert_allclose(adv.numpy().std(1, ddof=0), 1.0, atol=1e-6)


def test_equal_rewards_give_zero_advantage_not_nan():
    rewards = torch.tensor([[0.7] * 8, [0.0, 1.0] * 4])
    adv = group_advantages(rewards)
    assert torch.isfinite(adv).all()
    assert torch.equal(adv[0], torch.zeros(8))
    stats = advantage_statistics(adv, rewards)
    assert stats["degenerate_groups"].item() == pytest.approx(0.5)


def test_advantages_need_a_group():
    with pytest.raises(ValueError, match="at least 2"):
        group_advantages(torch.ones(3, 1))
    with pytest.raises(ValueError, match=r"\(B, G\)"):
        group_advantages(torch.ones(3))


def test_advantage_quantile_clip():
    rewards = torch.arange(10.0).view(1, 10)
    full = group_advantages(rewards)
    clipped = group_advantages(rewards, clip_quantiles=(0.1, 0.9))
    assert clipped.min() > full.min() and clipped.max() < full.max()
    assert torch.equal(group_advantages(rewards, clip_quantiles=(0.0, 1.0)), full)


# --------------------------------------------------------------------------------------------
# step weights and the objective
# --------------------------------------------------------------------------------------------
def test_step_weights():
    w = step_weights(5, 0.6)
    np.testing.assert_allclose(w.numpy(), [0.6**4, 0.6**3, 0.6**2, 0.6, 1.0], rtol=1e-6)
    assert w[-1].item() == 1.0


def test_policy_loss_matches_numpy_and_gradient_sign():
    g = torch.Generator().manual_seed(1)
    B, G, K = 3, 4, 5
    lp = torch.randn(B, G, K, generator=g, requires_grad=True)
    adv = group_advantages(torch.randn(B, G, generator=g))
    w = step_weights(K, 0.6)
    loss = policy_loss(lp, adv, w)
    ref = -np.mean(adv.numpy() * (lp.detach().numpy() * w.numpy()).sum(-1))
    assert loss.item() == pytest.approx(ref, rel=1e-5)
    loss.backward()
    # d loss / d log pi_bgk = -A_bg w_k / (B G): positive advantages are pushed up
    expected = -adv.numpy()[..., None] * w.numpy() / (B * G)
    np.testing.assert_allclose(lp.grad.numpy(), expected, rtol=1e-5, atol=1e-8)
    mean_loss = policy_loss(lp, adv, w, step_reduction="mean")
    assert mean_loss.item() == pytest.approx(ref / K, rel=1e-5)


def test_ppo_ratio_at_one_has_the_plain_gradient_and_clip_stops_it():
    g = torch.Generator().manual_seed(2)
    B, G, K = 2, 4, 5
    base = torch.randn(B, G, K, generator=g)
    adv = group_advantages(torch.randn(B, G, generator=g))
    w = step_weights(K)
    a = base.clone().requires_grad_(True)
    policy_loss(a, adv, w).backward()
    b = base.clone().requires_grad_(True)
    policy_loss(b, adv, w, old_log_probs=base, clip_ratio=0.2).backward()
    np.testing.assert_allclose(a.grad.numpy(), b.grad.numpy(), rtol=1e-5, atol=1e-8)
    # ratio far above 1 + eps with A > 0: the clipped surrogate is flat (no gradient)
    c = (base + 1.0).requires_grad_(True)
    policy_loss(c, adv.abs() + 0.1, w, old_log_probs=base, clip_ratio=0.2).backward()
    assert torch.all(c.grad == 0)


def test_bc_loss_reduction():
    lp = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 3.0]])
    assert bc_loss(lp).item() == pytest.approx(-(6 + 3) / 2)
    assert bc_loss(lp, "mean").item() == pytest.approx(-(2 + 1) / 2)
    with pytest.raises(ValueError, match="step reduction"):
        bc_loss(lp, "max")


def test_kl_k3_estimates_the_gaussian_kl():
    # samples from pi = N(0, 1), reference N(0.5, 1): KL(pi || ref) = 0.5^2 / 2 = 0.125
    g = torch.Generator().manual_seed(3)
    x = torch.randn(200_000, generator=g, dtype=torch.float64)
    lp = torch.distributions.Normal(0.0, 1.0).log_prob(x).view(-1, 1, 1)
    lref = torch.distributions.Normal(0.5, 1.0).log_prob(x).view(-1, 1, 1)
    assert kl_penalty(lp, lref).item() == pytest.approx(0.125, abs=0.004)
    assert kl_penalty(lp, lp).item() == 0.0


# --------------------------------------------------------------------------------------------
# the stochastic DDIM step's log-prob is the Gaussian density
# --------------------------------------------------------------------------------------------
def _numpy_ddim(x_t, x0, abar_t, abar_prev, eta):
    eps = (x_t - math.sqrt(abar_t) * x0) / math.sqrt(1 - abar_t)
    sigma = eta * math.sqrt((1 - abar_prev) / (1 - abar_t)) * math.sqrt(1 - abar_t / abar_prev)
    mean = math.sqrt(abar_prev) * x0 + math.sqrt(max(0.0, 1 - abar_prev - sigma**2)) * eps
    return mean, sigma


@pytest.mark.parametrize("t,t_prev", [(80, 60), (40, 20), (20, 0), (0, -1)])
def test_ddim_step_log_prob_equals_independent_gaussian_density(t, t_prev):
    sched = NoiseSchedule("cosine", 100)
    abar = sched.alphas_cumprod.double().numpy()
    g = torch.Generator().manual_seed(t)
    x_t = torch.randn(4, 8, 3, generator=g, dtype=torch.float64)
    x0 = torch.rand(4, 8, 3, generator=g, dtype=torch.float64) * 2 - 1
    ab_t = float(abar[t])
    ab_p = float(abar[t_prev]) if t_prev >= 0 else 1.0
    mean, sigma = _numpy_ddim(x_t.numpy(), x0.numpy(), ab_t, ab_p, 1.0)

    # exact density: no clamp, sum over horizon x dims, no log-prob floor
    exact = DDIMSampler(eta=1.0, sigma_min_log_prob=0.0, log_prob_clamp=None, log_prob_reduction="sum")
    step = exact.step(x_t, x0, t, t_prev, sched.alphas_cumprod.double(), g)
    s = max(sigma, 0.04)  # the sampling floor
    np.testing.assert_allclose(step.mean.numpy(), mean, rtol=1e-6, atol=1e-9)
    expect = norm.logpdf(step.prev.numpy(), loc=mean, scale=s).reshape(4, -1).sum(1)
    np.testing.assert_allclose(step.log_prob.numpy(), expect, rtol=1e-6)

    # the authors' GRPO density: std floor max(sigma, 0.1), per-element clamp [-5, 2], mean
    grpo = DDIMSampler(eta=1.0)
    scored = grpo.step(x_t, x0, t, t_prev, sched.alphas_cumprod.double(), prev=step.prev)
    per_el = np.clip(norm.logpdf(step.prev.numpy(), loc=mean, scale=max(s, 0.1)), -5.0, 2.0)
    np.testing.assert_allclose(scored.log_prob.numpy(), per_el.reshape(4, -1).mean(1), rtol=1e-6)
