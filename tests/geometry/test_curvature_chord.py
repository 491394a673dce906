"""The chord estimator against an independent plain-numpy reading of feaxdrive.md section 4, steps 2-6.

The reference below is written from the spec text, point by point, in float64 loops; it shares
no code with `feax.geometry.curvature`.
"""

import math

import numpy as np
import pytest
import torch

from feax.data.normalizer import TrajectoryNormalizer
from feax.geometry.curvature import PHYSICAL_MIN_SPEED_MPS, curvature_loss, curvature_profile
from feax.regularisers import AdaptiveCurvatureRegulariser

TOL = dict(rtol=1e-9, atol=1e-9)


def spec_reference(
    xy, dt=0.5, kernel=(1, 4, 6, 4, 1), include_current_pose=False, eps=1e-6, kgeo=0.166, alat=6.0, eps_v=1e-6
):
    """Steps 1-6 of feaxdrive.md section 4, as plain float64 loops.

    Returns (kappa, speed, bound) with one entry per input point.
    """
    pts = [np.asarray(p, np.float64) for p in np.asarray(xy, np.float64)[:, :2]]
    if include_current_pose:
        pts = [np.zeros(2)] + pts
    n = len(pts)
    # step 2: 5-tap binomial smoothing, replicate padding
    if kernel is None:
        sm = [p.copy() for p in pts]
    else:
        w = [k / sum(kernel) for k in kernel]
        r = len(w) // 2
        sm = []
        for i in range(n):
            acc = np.zeros(2)
            for j, wj in enumerate(w):
                acc = acc + wj * pts[min(max(i + j - r, 0), n - 1)]
            sm.append(acc)
    # step 3: floored arc-length increments
    dl = [max(math.hypot(*(sm[i + 1] - sm[i])), eps) for i in range(n - 1)]
    kappa, speed = np.zeros(n), np.zeros(n)
    for i in range(1, n - 1):
        h1, h2 = dl[i - 1], dl[i]
        # step 4: chord first derivative, divided-difference second derivative
        d1 = (sm[i + 1] - sm[i - 1]) / max(h1 + h2, eps)
        d2 = 2.0 * ((sm[i + 1] - sm[i]) / h2 - (sm[i] - sm[i - 1]) / h1) / max(h1 + h2, eps)
        kappa[i] = (d1[0] * d2[1] - d1[1] * d2[0]) / max(d1[0] ** 2 + d1[1] ** 2, eps) ** 1.5
        # step 5: speed from the two adjacent smoothed segments
        speed[i] = 0.5 * (h1 + h2) / dt
    # step 6: adaptive bound
    bound = np.array([min(kgeo, alat / (v * v + eps_v)) for v in speed])
    if include_current_pose:
        kappa, speed, bound = kappa[1:], speed[1:], bound[1:]
    return kappa, speed, bound


def circle(radius, speed, n=8, dt=0.5, heading=0.3):
    phi = speed * np.arange(1, n + 1) * dt / radius
    local = np.stack([radius * np.sin(phi), radius * (1 - np.cos(phi))], -1)
    c, s = math.cos(heading), math.sin(heading)
    return local @ np.array([[c, s], [-s, c]])


def along(speeds, dt=0.5, radius=None, start=(2.0, -1.0)):
    """Positions at t = dt .. len(speeds) dt driving at `speeds` (m/s), straight or on a circle."""
    s = np.cumsum(np.asarray(speeds, np.float64) * dt)
    if radius is None:
        return np.stack([s, 0.2 * s], -1) / math.hypot(1, 0.2) + np.asarray(start)
    return np.stack([radius * np.sin(s / radius), radius * (1 - np.cos(s / radius))], -1) + np.asarray(start)


def families():
    rng = np.random.default_rng(11)
    out = {}
    for k in range(8):
        out[f"random{k}"] = np.cumsum(rng.normal([3.0, 0.0], [2.0, 1.5], size=(8, 2)), 0)
    for R, v in [(6.0, 1.0), (15.0, 4.0), (40.0, 9.0), (200.0, 14.0)]:
        out[f"circle_R{R:g}_v{v:g}"] = circle(R, v)
    out["straight_slow"] = along([0.3] * 8)
    out["straight_fast"] = along([12.0] * 8)
    out["stopping"] = along([6.0, 4.0, 2.0, 0.5, 0.0, 0.0, 0.0, 0.0], radius=25.0)
    out["stop_and_go"] = along([3.0, 1.0, 0.0, 0.0, 0.0, 1.0, 3.0, 4.0], radius=30.0)
    out["stationary"] = np.tile([[4.2, -1.3]], (8, 1))
    out["stationary_mm_jitter"] = np.tile([[0.01, 0.0]], (8, 1)) + rng.normal(0, 0.002, (8, 2))
    return out


FAMILIES = families()


@pytest.mark.parametrize("name", list(FAMILIES))
@pytest.mark.parametrize("variant", ["default", "unsmoothed", "current_pose", "10hz"])
def test_matches_the_spec_reading_to_1e9(name, variant):
    xy = FAMILIES[name]
    kw, ref_kw = {}, {}
    if variant == "unsmoothed":
        kw, ref_kw = {"smoothing": None}, {"kernel": None}
    elif variant == "current_pose":
        kw = ref_kw = {"include_current_pose": True}
    elif variant == "10hz":
        kw = ref_kw = {"dt": 0.1}
    k_ref, v_ref, b_ref = spec_reference(xy, **ref_kw)
    p = curvature_profile(torch.tensor(xy), **kw)
    assert p.kappa.dtype == torch.float64
    np.testing.assert_allclose(p.kappa.numpy(), k_ref, **TOL)
    np.testing.assert_allclose(p.speed.numpy(), v_ref, **TOL)
    np.testing.assert_allclose(p.bound.numpy(), b_ref, **TOL)
    assert bool(p.violation) == bool((np.abs(k_ref) > b_ref).any())
    physical = ((np.abs(k_ref) > b_ref) & (v_ref >= PHYSICAL_MIN_SPEED_MPS)).any()
    assert bool(p.violates(PHYSICAL_MIN_SPEED_MPS)) == bool(physical)


@pytest.mark.parametrize("in_dtype", [torch.float32, torch.bfloat16])
def test_metric_path_computes_in_float64_whatever_the_input_dtype(in_dtype):
    xy = torch.tensor(np.stack(list(FAMILIES.values())), dtype=in_dtype)  # (F, 8, 2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        p = curvature_profile(xy)
    assert p.kappa.dtype == torch.float64 and p.speed.dtype == torch.float64
    for i, rounded in enumerate(xy.double().numpy()):  # the reference sees the same rounded input
        k_ref, v_ref, _ = spec_reference(rounded)
        np.testing.assert_allclose(p.kappa[i].numpy(), k_ref, **TOL)
        np.testing.assert_allclose(p.speed[i].numpy(), v_ref, **TOL)


def test_float32_is_an_explicit_choice_and_other_dtypes_are_refused():
    xy = torch.tensor(FAMILIES["circle_R15_v4"])
    p32 = curvature_profile(xy, dtype="float32")
    assert p32.kappa.dtype == torch.float32
    np.testing.assert_allclose(p32.kappa.numpy(), curvature_profile(xy).kappa.numpy(), rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="float32 or float64"):
        curvature_profile(xy, dtype=torch.bfloat16)


def test_chord_on_a_circle_equals_its_closed_form():
    # equal chords of angle theta: |p'| = cos(theta / 2), |p''| = 1 / R, so kappa = 1 / (R cos^2(theta / 2))
    R, v = 12.0, 5.0
    theta = v * 0.5 / R
    k = curvature_profile(torch.tensor(circle(R, v)), smoothing=None).kappa.numpy()
    np.testing.assert_allclose(k[1:-1], 1.0 / (R * math.cos(theta / 2) ** 2), rtol=1e-12)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_coincident_neighbours_give_zero_curvature_and_finite_gradients(dtype):
    # a stop in the middle: points 2-4 coincide, so points 2 and 4 each have one coincident neighbour
    xy = torch.tensor(
        [[0.0, 0.0], [1.5, 0.1], [2.5, 0.3], [2.5, 0.3], [2.5, 0.3], [3.5, 0.6], [5.0, 1.2], [7.0, 2.1]],
        dtype=torch.float64,
    )
    xy.requires_grad_(True)
    p = curvature_profile(xy, smoothing=None, dtype=dtype)
    # exactly 0 in exact arithmetic (p' and p'' are parallel); rounding noise relative to 1 / h
    atol = 1e-12 if dtype == "float64" else 1e-5
    assert p.kappa[2].abs().item() < atol and p.kappa[4].abs().item() < atol
    assert p.kappa[3].item() == 0.0  # both neighbours coincide: p' = p'' = 0
    (curvature_loss(p) + p.kappa.abs().sum()).backward()
    assert torch.isfinite(xy.grad).all()


def test_a_stop_no_longer_explodes_in_float32():
    # the case: one step of 0.416 m, then standing still (no smoothing, so the stop is exact)
    xy = torch.tensor([[0.0, 0.0], [0.3, 0.288]] + [[0.3, 0.288]] * 6, dtype=torch.float32)
    assert abs(math.hypot(0.3, 0.288) - 0.416) < 1e-3
    for dtype in ("float32", "float64"):
        p = curvature_profile(xy, smoothing=None, dtype=dtype)
        assert p.kappa.abs().max().item() < (1e-5 if dtype == "float32" else 1e-12)
        assert not p.violation


@pytest.mark.parametrize("smoothing", [None, (1, 4, 6, 4, 1)])
def test_fully_stationary_plan_has_zero_curvature_zero_loss_and_zero_gradient(smoothing):
    xy = torch.full((8, 2), 3.7, dtype=torch.float32, requires_grad=True)
    reg = AdaptiveCurvatureRegulariser(smoothing=smoothing)
    loss = reg(xy[None])
    loss.backward()
    assert loss.item() == 0.0
    assert torch.isfinite(xy.grad).all() and xy.grad.abs().max().item() == 0.0
    assert curvature_profile(xy.detach(), smoothing=smoothing).kappa.abs().max().item() == 0.0


def _stop_and_go_batch(noise_m, n=32, seed=0):
    """n stop-and-go experts on a R = 30 m curve (3 -> 0 m/s, 1 s standing, back to 4 m/s), jittered."""
    rng = np.random.default_rng(seed)
    base = along([3.0, 1.0, 0.0, 0.0, 0.0, 1.0, 3.0, 4.0], radius=30.0)
    xy = base[None] + rng.normal(0, noise_m, (n, 8, 2)) if noise_m else np.repeat(base[None], n, 0)
    return torch.tensor(xy, dtype=torch.float32)


def test_the_paper_regulariser_of_a_stop_and_go_expert_is_small():
    reg = AdaptiveCurvatureRegulariser()  # paper form: lambda 0.01, no mask, no cap
    # exact expert: the smoothed curve is gentle (R = 30 m, |kappa| <= 0.166 everywhere)
    exact = reg(_stop_and_go_batch(0.0)).item()
    assert exact == 0.0
    # experts jittered by 1 cm (a good prediction): lambda * L_cur stays below the x0 MSE of a
    # trained model (~1e-3 normalised), so the regulariser cannot dominate training
    for seed in range(3):
        jittered = reg.weight * reg(_stop_and_go_batch(0.01, seed=seed)).item()
        assert jittered < 1e-3, jittered


def test_straight_through_bf16_rounds_on_the_normalised_grid_and_passes_the_gradient_through():
    norm = TrajectoryNormalizer("navsim")  # x in [-1.57, 65.17] m: near the ego the bf16 grid is ~0.13 m
    poses = torch.cat([_stop_and_go_batch(0.03)[:4] * 7.3, torch.zeros(4, 8, 1)], -1)
    reg = AdaptiveCurvatureRegulariser(straight_through_bf16=True)
    with pytest.raises(RuntimeError, match="normaliser"):
        reg(poses)
    reg.bind_normalizer(norm)
    assert set(reg.state_dict()) == set()  # a reference, not a submodule
    x = poses.clone().requires_grad_(True)
    reg(x).backward()
    # independent: the normalised value rounded to bf16 (8 significant bits), mapped back to metres
    low, high = np.array([-1.57, -19.68, -1.67]), np.array([65.17, 22.32, 1.86])
    n = 2 * (poses.double().numpy() - low) / (high - low) - 1
    mant, expo = np.frexp(n)
    n_bf16 = np.ldexp(np.round(mant * 256) / 256, expo)  # ties are rare and would round to even
    rounded = torch.tensor((n_bf16 + 1) / 2 * (high - low) + low, dtype=torch.float32)
    torch.testing.assert_close(reg.bf16_positions(poses), rounded, rtol=0, atol=2e-5)
    r = rounded.clone().requires_grad_(True)
    ref = AdaptiveCurvatureRegulariser()(r)
    ref.backward()
    assert reg(poses).item() == pytest.approx(ref.item(), rel=1e-4)
    torch.testing.assert_close(x.grad, r.grad, rtol=1e-3, atol=1e-6)


def test_a_standstill_jittered_below_the_grid_costs_nothing_on_the_bf16_path():
    norm = TrajectoryNormalizer("navsim")
    rng = np.random.default_rng(5)
    # standing 3 m ahead of the t0 pose with 2 mm jitter: on the exact path a huge loss
    poses = torch.tensor(
        np.concatenate(
            [3.0 + rng.normal(0, 0.002, (16, 8, 1)), rng.normal(0, 0.002, (16, 8, 1)), np.zeros((16, 8, 1))], -1
        ),
        dtype=torch.float32,
    )
    exact = AdaptiveCurvatureRegulariser()(poses).item()
    reg = AdaptiveCurvatureRegulariser(straight_through_bf16=True)
    reg.bind_normalizer(norm)
    assert exact > 1e3
    x = poses.clone().requires_grad_(True)
    loss = reg(x)
    loss.backward()
    assert loss.item() == 0.0 and x.grad.abs().max().item() == 0.0
