import pytest
import torch

from feax.denoisers import DENOISERS, DiTDenoiser, MLPDenoiser

SMALL = {
    "DiTDenoiser": dict(width=32, depth=2, heads=4, token_dim=16),
    "DiTDenoiser-rms-swiglu": dict(
        width=32, depth=3, heads=2, token_dim=16, norm="rmsnorm", mlp="swiglu", cross_attention_every=2
    ),
    "MLPDenoiser": dict(width=32, depth=2, token_dim=16),
}


def build(key):
    cls = DiTDenoiser if key.startswith("DiT") else MLPDenoiser
    return cls(**SMALL[key])


def inputs(B=3, S=5, C=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(B, 8, 3, generator=g),
        torch.randint(0, 100, (B,), generator=g),
        torch.randn(B, S, C, generator=g),
        torch.randn(B, 20, generator=g),
    )


def perturb_all(d):
    with torch.no_grad():
        for p in d.parameters():
            p.add_(torch.randn_like(p) * 0.05)


@pytest.mark.parametrize("key", list(SMALL))
def test_shape_finite_and_gradients(key):
    d = build(key)
    perturb_all(d)  # leave the zero init so every path carries gradient
    x, t, tok, ego = inputs()
    out = d(x, t, tok, ego)
    assert out.shape == (3, 8, 3) and torch.isfinite(out).all()
    out.square().sum().backward()
    no_grad = [n for n, p in d.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert not no_grad, f"parameters without gradient: {no_grad}"


def test_dit_adaln_zero_initial_output_is_zero():
    d = DiTDenoiser(width=32, depth=2, heads=4, token_dim=16)
    x, t, tok, ego = inputs()
    assert torch.equal(d(x, t, tok, ego), torch.zeros(3, 8, 3))
    for blk in d.blocks:
        assert torch.equal(blk.ada[-1].weight, torch.zeros_like(blk.ada[-1].weight))


@pytest.mark.parametrize("key", list(SMALL))
def test_masked_tokens_do_not_matter(key):
    d = build(key)
    perturb_all(d)
    x, t, tok, ego = inputs()
    mask = torch.tensor([[1, 1, 0, 0, 0], [1, 0, 0, 0, 0], [0, 0, 0, 0, 0]], dtype=torch.bool)
    tok2 = tok.clone()
    tok2[~mask] = 1e3 * torch.randn_like(tok2[~mask])
    a, b = d(x, t, tok, ego, mask), d(x, t, tok2, ego, mask)
    torch.testing.assert_close(a, b)
    # and real tokens do matter
    tok3 = tok.clone()
    tok3[0, 0] += 5 * torch.randn(tok.shape[-1])  # not a constant shift, which LayerNorm removes
    assert not torch.allclose(d(x, t, tok3, ego, mask)[0], a[0])


@pytest.mark.parametrize("key", list(SMALL))
def test_conditioning_inputs_matter(key):
    d = build(key)
    perturb_all(d)
    x, t, tok, ego = inputs()
    base = d(x, t, tok, ego)
    assert not torch.allclose(d(x, (t + 37) % 100, tok, ego), base)
    assert not torch.allclose(d(x, t, tok, ego + 1), base)
    assert not torch.allclose(d(x + 0.5, t, tok, ego), base)


def test_batch_rows_are_independent():
    d = build("DiTDenoiser")
    perturb_all(d)
    x, t, tok, ego = inputs(B=4)
    full = d(x, t, tok, ego)
    torch.testing.assert_close(d(x[1:3], t[1:3], tok[1:3], ego[1:3]), full[1:3], atol=1e-5, rtol=1e-5)


def test_bad_sizes_are_clear_errors():
    with pytest.raises(ValueError, match="divisible"):
        DiTDenoiser(width=30, heads=4)
    d = DiTDenoiser(width=32, depth=1, heads=4, token_dim=16)
    x, t, tok, ego = inputs(C=12)
    with pytest.raises(ValueError, match="token_dim"):
        d(x, t, tok, ego)


def test_registered():
    assert {"DiTDenoiser", "MLPDenoiser"} <= set(DENOISERS.list())


def test_paper_size_parameter_count():
    d = DiTDenoiser(width=384, depth=16, heads=8, norm="rmsnorm", mlp="swiglu", token_dim=384)
    n = sum(p.numel() for p in d.parameters())
    # 16 blocks of (self + cross attention 8 W^2 + SwiGLU 8 W^2 + adaLN 9 W^2) ~ 25 W^2 each ~ 59M
    assert 50e6 < n < 70e6
