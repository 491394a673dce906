"""Contract suites, parametrised over every registered component (built-in and plugin).

A new component (or plugin) gets these tests without writing any: shapes, dtype, finite
outputs, gradients where the kind needs them, determinism under a seed, and resolution by short
class name through the same jsonargparse machinery the CLI uses.
"""

import pytest
import torch
from jsonargparse import ArgumentParser

from feax.guidance import GuidanceContext
from feax.registry import registries


def _resolve_short_name(kind: str, name: str, settings: dict):
    reg = registries()[kind]
    parser = ArgumentParser(exit_on_error=False)
    parser.add_argument("--component", type=reg.base)
    cfg = parser.parse_args(["--component", name] + [f"--component.{k}={v}" for k, v in settings.get(name, {}).items()])
    obj = parser.instantiate(cfg).component
    assert type(obj).__name__ == name
    assert type(obj) is reg.get(name)


@pytest.mark.parametrize(
    "kind", ["denoisers", "encoders", "samplers", "guidance", "regularisers", "rewards", "selectors"]
)
def test_every_component_resolves_by_short_name(kind, settings):
    for name in registries()[kind].list():
        _resolve_short_name(kind, name, settings)


def _context(batch, groups: int):
    return GuidanceContext(batch=batch, scene_index=torch.arange(batch.batch_size).repeat_interleave(groups))


# ------------------------------------------------------------------------------- guidance
def test_guidance_contract(guidance_name, build, batch, trajectories):
    op = build("guidance", guidance_name)
    x0 = trajectories.reshape(-1, 8, 3).clone().requires_grad_(True)  # (B*G, H, 3)
    cost = op.cost(x0, _context(batch, trajectories.shape[1]))
    assert cost.shape == (x0.shape[0],)
    assert cost.dtype == x0.dtype and torch.isfinite(cost).all()
    (grad,) = torch.autograd.grad(cost.sum(), x0, allow_unused=True)
    assert grad is None or torch.isfinite(grad).all()
    again = op.cost(x0.detach(), _context(batch, trajectories.shape[1]))
    torch.testing.assert_close(cost.detach(), again)


# ------------------------------------------------------------------------------- regularisers
def test_regulariser_contract(regulariser_name, build, batch, trajectories):
    reg = build("regularisers", regulariser_name)
    x0 = trajectories[:, 0].clone().requires_grad_(True)  # (B, H, 3)
    loss = reg(x0, batch)
    assert loss.shape == () and torch.isfinite(loss)
    (grad,) = torch.autograd.grad(loss, x0)
    assert torch.isfinite(grad).all()
    torch.testing.assert_close(loss.detach(), reg(x0.detach(), batch))


# ------------------------------------------------------------------------------- rewards
def test_reward_contract(reward_name, build, batch, trajectories):
    reward = build("rewards", reward_name)
    torch.manual_seed(1)
    r = reward(trajectories, batch)
    assert r.shape == trajectories.shape[:2]
    assert r.is_floating_point() and torch.isfinite(r).all()
    torch.manual_seed(1)
    torch.testing.assert_close(r, reward(trajectories, batch))
    assert isinstance(reward.higher_is_better, bool)


# ------------------------------------------------------------------------------- samplers
def test_sampler_contract(sampler_name, build):
    sampler = build("samplers", sampler_name)
    abar = torch.cumprod(1 - torch.linspace(1e-4, 0.05, 100), 0)
    x_t = torch.randn(4, 8, 3, generator=torch.Generator().manual_seed(0))
    x0 = torch.zeros(4, 8, 3)
    outs = [sampler.step(x_t, x0, 80, 60, abar, generator=torch.Generator().manual_seed(3)) for _ in range(2)]
    for out in outs:
        assert out.prev.shape == x_t.shape and torch.isfinite(out.prev).all()
        assert out.x0.shape == x_t.shape
        assert out.log_prob is None or (out.log_prob.shape == (4,) and torch.isfinite(out.log_prob).all())
    torch.testing.assert_close(outs[0].prev, outs[1].prev)
    last = sampler.step(x_t, x0, 20, -1, abar, generator=torch.Generator().manual_seed(3))
    assert torch.isfinite(last.prev).all()


# ------------------------------------------------------------------------------- encoders
def test_encoder_contract(encoder_name, build, batch):
    enc = build("encoders", encoder_name)
    tokens = enc(batch)
    assert tokens.ndim == 3 and tokens.shape[0] == batch.batch_size and tokens.shape[-1] == enc.out_dim
    assert torch.isfinite(tokens).all()
    (tokens * torch.randn(tokens.shape, generator=torch.Generator().manual_seed(1))).sum().backward()
    grads = [p.grad for p in enc.parameters() if p.requires_grad]
    assert grads and all(g is not None and torch.isfinite(g).all() for g in grads)
    enc.eval()
    with torch.no_grad():
        torch.testing.assert_close(enc(batch), enc(batch))


# ------------------------------------------------------------------------------- denoisers
def test_denoiser_contract(denoiser_name, build):
    den = build("denoisers", denoiser_name)
    g = torch.Generator().manual_seed(0)
    B, S = 3, 5
    x_t = torch.randn(B, 8, 3, generator=g)
    t = torch.tensor([0, 40, 99])
    tokens = torch.randn(B, S, den.token_dim, generator=g)
    ego = torch.randn(B, den.ego_dim, generator=g)
    out = den(x_t, t, tokens, ego)
    assert out.shape == x_t.shape and out.dtype == x_t.dtype and torch.isfinite(out).all()
    # a fixed random projection: zero-initialised output layers give zero grad for |out|^2 at init
    (out * torch.randn(out.shape, generator=g)).sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in den.parameters())
    den.eval()
    with torch.no_grad():
        torch.testing.assert_close(den(x_t, t, tokens, ego), den(x_t, t, tokens, ego))
