"""GRPOModule: objective sign, BC gradient, frozen reference, IL checkpoint loading, resume."""

from __future__ import annotations

import math
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
from torch.utils.data import DataLoader

from feax.data.scene import collate_scenes
from feax.denoisers import MLPDenoiser
from feax.encoders import EgoStatusEncoder
from feax.grpo import bc_loss
from feax.io import load_checkpoint
from feax.modules import GRPOModule, ILModule
from feax.planner import DiffusionPlanner
from feax.rewards.base import Reward
from feax.testing import straight_road_scene
from tests.helpers import CONFIGS, data_args, write_dataset


class LateralReward(Reward):
    """Final lateral position (m): with weight > 0 it prefers leftward trajectories."""

    def forward(self, trajectories, batch):
        return trajectories[..., -1, 1]


def tiny_planner(seed: int = 0) -> DiffusionPlanner:
    torch.manual_seed(seed)
    return DiffusionPlanner(
        MLPDenoiser(width=32, depth=1, token_dim=16), encoders=[EgoStatusEncoder(out_dim=16, hidden=16)]
    )


def scene_list(n: int = 4):
    return [straight_road_scene(token=f"s{i}", speed=4.0 + 2.0 * i) for i in range(n)]


def module(**kw) -> GRPOModule:
    args = dict(planner=tiny_planner(), il_checkpoint=None, rewards=[LateralReward()], group_size=8, bc_weight=0.0)
    args.update(kw)
    return GRPOModule(**args)


def mean_final_y(m: GRPOModule, batch, seed: int = 123) -> float:
    g = torch.Generator().manual_seed(seed)
    return m.planner.rollout(batch, 32, eta=m.eta, generator=g).trajectories[..., -1, 1].mean().item()


def grpo_steps(m: GRPOModule, batch, steps: int, lr: float = 3e-3) -> None:
    opt = torch.optim.Adam(m.planner.parameters(), lr=lr)
    torch.manual_seed(7)
    for _ in range(steps):
        group = m.collect(batch)
        terms = m.compute_loss(batch, group)
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()


@pytest.mark.parametrize("weight", [1.0, -1.0])
def test_a_few_grpo_steps_move_samples_the_rewarded_way(weight):
    batch = collate_scenes(scene_list())
    m = module(rewards=[LateralReward(weight=weight)])
    before = mean_final_y(m, batch)
    grpo_steps(m, batch, 6)
    after = mean_final_y(m, batch)
    # weight 1 rewards left (+y), weight -1 rewards right: the objective's sign follows the reward
    assert weight * (after - before) > 0.5, (before, after)


def test_bc_weight_changes_the_gradient_by_exactly_the_bc_term():
    batch = collate_scenes(scene_list())
    m = module(bc_weight=0.0)
    torch.manual_seed(0)
    group = m.collect(batch)
    teacher = m.teacher_chains(batch)

    def grads(bc_weight):
        m.bc_weight = bc_weight
        m.planner.zero_grad()
        m.compute_loss(batch, group, teacher)["loss"].backward()
        return torch.cat([p.grad.flatten() for p in m.planner.parameters()])

    g0, g1 = grads(0.0), grads(0.5)
    assert not torch.allclose(g0, g1)
    m.planner.zero_grad()
    tlp = m.planner.chain_log_prob(batch, teacher, m.eta)
    bc_loss(tlp.flatten(0, 1)).backward()
    g_bc = torch.cat([p.grad.flatten() for p in m.planner.parameters()])
    torch.testing.assert_close(g1 - g0, 0.5 * g_bc, atol=1e-5, rtol=1e-4)


def test_log_probs_of_the_rollout_are_reproduced_under_unchanged_weights():
    batch = collate_scenes(scene_list(2))
    m = module()
    group = m.collect(batch)
    lp = m.planner.chain_log_prob(batch, group.rollout.chain, m.eta)
    torch.testing.assert_close(lp, group.rollout.log_probs, atol=1e-5, rtol=1e-5)
    assert m.planner.sampler.sigma_min_log_prob == 0.1 and m.planner.sampler.sigma_min_sample == 0.04


def test_the_planners_sampler_owns_the_chains_sampling_settings():
    """GRPOModule sets only eta: the std floors, noise clip and clamp are the sampler's own (YAML:
    planner.init_args.sampler.init_args), and the stored log-probs are computed with them."""
    from feax.samplers import DDIMSampler

    planner = tiny_planner()
    planner.sampler = DDIMSampler(sigma_min_sample=0.2, sigma_min_log_prob=10.0, noise_clip=1.0, log_prob_clamp=None)
    m = module(planner=planner)
    s = m.planner.sampler
    assert (s.sigma_min_sample, s.sigma_min_log_prob, s.noise_clip, s.log_prob_clamp) == (0.2, 10.0, 1.0, None)
    assert m.reference.sampler.sigma_min_log_prob == 10.0  # the frozen reference samples alike
    group = m.collect(collate_scenes(scene_list(2)))
    # with the density's std floored at 10 and each step's deviation at most one sampling sigma
    # (noise clipped at 1, sigma < 1.5 here), each element's log N(d; 0, 10^2) lies within 0.012
    # of -log(10) - log(2 pi) / 2; unclamped, so the (B, G, K) per-step means do too
    top = -math.log(10.0) - 0.5 * math.log(2 * math.pi)
    lp = group.rollout.log_probs
    assert lp.shape == (2, 8, len(m.planner.inference_timesteps))
    assert (lp <= top + 1e-6).all() and (lp >= top - 0.012).all(), (lp.min(), lp.max(), top)
    # the four settings that GRPOModule used to copy onto the sampler are gone from it
    with pytest.raises(TypeError, match="sigma_min_sample"):
        GRPOModule(planner=tiny_planner(), il_checkpoint=None, rewards=[LateralReward()], sigma_min_sample=0.04)


def test_ppo_ratio_option_at_first_update_matches_plain_gradient():
    batch = collate_scenes(scene_list(2))
    plain, ppo = module(), module(clip_ratio=0.2)
    ppo.planner.load_state_dict(plain.planner.state_dict())
    group = plain.collect(batch)
    for mm in (plain, ppo):
        mm.planner.zero_grad()
        mm.compute_loss(batch, group)["loss"].backward()
    for a, b in zip(plain.planner.parameters(), ppo.planner.parameters()):
        torch.testing.assert_close(a.grad, b.grad, atol=1e-6, rtol=1e-4)


def test_constructor_errors():
    with pytest.raises(ValueError, match="group_size"):
        module(group_size=1)
    with pytest.raises(ValueError, match="at least one reward"):
        module(rewards=[])
    with pytest.raises(ValueError, match="eta"):
        module(eta=0.0)


# ---------------------------------------------------------------------------- with a Trainer
def loader(n: int = 4, batch_size: int = 2) -> DataLoader:
    return DataLoader(scene_list(n), batch_size=batch_size, collate_fn=collate_scenes)


def trainer(tmp: Path, **kw) -> pl.Trainer:
    args = dict(
        default_root_dir=str(tmp),
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        enable_checkpointing=False,
        limit_val_batches=0,
        num_sanity_val_steps=0,
    )
    args.update(kw)
    return pl.Trainer(**args)


@pytest.fixture
def il_checkpoint(tmp_path) -> Path:
    il = ILModule(tiny_planner(seed=1), warmup_steps=0, lr=1e-3)
    t = trainer(tmp_path / "il", max_steps=2)
    t.fit(il, train_dataloaders=loader())
    path = tmp_path / "il.ckpt"
    t.save_checkpoint(path)
    return path


def _state(p):
    return {k: v.detach().clone() for k, v in p.state_dict().items()}


def test_il_checkpoint_loads_into_policy_and_frozen_reference(tmp_path, il_checkpoint):
    il_state = {
        k[len("planner.") :]: v
        for k, v in load_checkpoint(il_checkpoint)["state_dict"].items()
        if k.startswith("planner.")
    }
    m = module(il_checkpoint=str(il_checkpoint), lr=1e-3, group_size=4, bc_weight=0.1)
    t = trainer(tmp_path / "grpo", max_steps=3)
    t.fit(m, train_dataloaders=loader())
    assert t.global_step == 3
    # the reference is the IL planner, untouched and without gradients
    for k, v in m.reference.state_dict().items():
        torch.testing.assert_close(v, il_state[k], rtol=0, atol=0)
    assert not any(p.requires_grad for p in m.reference.parameters())
    opt_params = {id(p) for g in t.optimizers[0].param_groups for p in g["params"]}
    assert not opt_params & {id(p) for p in m.reference.parameters()}
    # the policy started there and moved
    moved = [k for k, v in m.planner.state_dict().items() if v.is_floating_point() and not torch.equal(v, il_state[k])]
    assert moved
    # the hacking diagnostics are logged
    for key in (
        "train/reward/LateralReward/mean",
        "train/adv/std",
        "train/rollout/reverse_frac",
        "train/loss/bc",
        "train/rollout/curvature_violation_rate",
        "train/time/reward_s",
    ):
        assert key in t.callback_metrics, key


def test_missing_il_checkpoint_says_to_run_il_first(tmp_path):
    m = module(il_checkpoint=str(tmp_path / "nope.ckpt"))
    with pytest.raises(FileNotFoundError, match=r"nope\.ckpt.*feax fit --config configs/il\.yaml"):
        trainer(tmp_path, max_steps=1).fit(m, train_dataloaders=loader())


def test_mismatched_il_checkpoint_is_a_clear_error(tmp_path, il_checkpoint):
    torch.manual_seed(0)
    other = DiffusionPlanner(
        MLPDenoiser(width=48, depth=1, token_dim=16), encoders=[EgoStatusEncoder(out_dim=16, hidden=16)]
    )
    m = module(planner=other, il_checkpoint=str(il_checkpoint))
    with pytest.raises(ValueError, match="does not match model.init_args.planner"):
        trainer(tmp_path, max_steps=1).fit(m, train_dataloaders=loader())


def test_resume_from_a_grpo_checkpoint_without_the_il_checkpoint(tmp_path, il_checkpoint):
    m = module(il_checkpoint=str(il_checkpoint), lr=1e-3, group_size=4)
    t = trainer(tmp_path / "a", max_steps=2)
    t.fit(m, train_dataloaders=loader())
    ck = tmp_path / "grpo.ckpt"
    t.save_checkpoint(ck)
    saved_policy, saved_ref = _state(m.planner), _state(m.reference)
    exp_avg = t.optimizers[0].state_dict()["state"][0]["exp_avg"].clone()

    # a fresh module whose IL path is gone: resuming must not need it
    m2 = module(planner=tiny_planner(seed=5), il_checkpoint=str(tmp_path / "gone.ckpt"), lr=1e-3, group_size=4)
    seen = {}

    class Peek(pl.Callback):
        def on_train_start(self, trainer, pl_module):
            seen["policy"] = _state(pl_module.planner)
            seen["step"] = trainer.global_step
            seen["exp_avg"] = trainer.optimizers[0].state_dict()["state"][0]["exp_avg"].clone()

    t2 = trainer(tmp_path / "b", max_steps=4, callbacks=[Peek()])
    t2.fit(m2, train_dataloaders=loader(), ckpt_path=str(ck))
    assert seen["step"] == 2 and t2.global_step == 4
    for k, v in saved_policy.items():
        torch.testing.assert_close(seen["policy"][k], v, rtol=0, atol=0)
    torch.testing.assert_close(seen["exp_avg"], exp_avg, rtol=0, atol=0)
    for k, v in m2.reference.state_dict().items():
        torch.testing.assert_close(v, saved_ref[k], rtol=0, atol=0)


# ---------------------------------------------------------------------------- the YAML configs
def _cli_data_args(dataset):
    return data_args(dataset, batch_size=2)


@pytest.fixture(scope="module")
def il_run(tmp_path_factory):
    """A one-step `feax fit --config configs/il.yaml` in a temporary working directory."""
    import os

    from feax.cli import main

    work = tmp_path_factory.mktemp("grpo-cli")
    dataset = write_dataset(work / "data", {"train": 4, "val": 4, "test": 4})
    old = os.getcwd()
    os.chdir(work)
    try:
        rc = main(
            [
                "fit",
                "--config",
                str(CONFIGS / "il.yaml"),
                *_cli_data_args(dataset),
                "--trainer.max_steps=1",
                "--trainer.check_val_every_n_epoch=1",
                "--trainer.limit_val_batches=1",
            ]
        )
    finally:
        os.chdir(old)
    assert rc == 0
    (ckpt,) = list(work.glob("runs/il/version_*/checkpoints/last.ckpt"))
    return work, dataset, ckpt


@pytest.mark.parametrize("configs", [["grpo.yaml"], ["grpo.yaml", "grpo_plain.yaml"]], ids=["grpo", "grpo_plain"])
def test_grpo_configs_fast_dev_run_after_il(il_run, configs, monkeypatch):
    from feax.cli import main

    work, dataset, _ = il_run
    monkeypatch.chdir(work)  # the default il_checkpoint pattern runs/il/version_*/... resolves here
    args = [a for c in configs for a in ("--config", str(CONFIGS / c))]
    assert (
        main(["fit", *args, *_cli_data_args(dataset), "--model.init_args.group_size=2", "--trainer.fast_dev_run=1"])
        == 0
    )


@pytest.mark.slow
def test_feax_test_on_a_grpo_checkpoint_prints_the_il_table(il_run, monkeypatch, capsys):
    from feax.cli import main

    work, dataset, il_ckpt = il_run
    monkeypatch.chdir(work)
    assert (
        main(
            [
                "fit",
                "--config",
                str(CONFIGS / "grpo.yaml"),
                *_cli_data_args(dataset),
                "--model.init_args.group_size=2",
                "--trainer.max_steps=1",
                "--trainer.limit_val_batches=0",
            ]
        )
        == 0
    )
    (grpo_ckpt,) = list(work.glob("runs/grpo/version_*/checkpoints/last.ckpt"))

    def table(config, ckpt):
        capsys.readouterr()
        # Lightning's default inference mode: the planner's guided loop leaves it by itself
        assert (
            main(
                [
                    "test",
                    "--config",
                    str(CONFIGS / config),
                    *_cli_data_args(dataset),
                    f"--ckpt_path={ckpt}",
                ]
            )
            == 0
        )
        out = capsys.readouterr().out
        return sorted({w for w in out.split() if w.startswith("test/")})

    il_keys, grpo_keys = table("il.yaml", il_ckpt), table("grpo.yaml", grpo_ckpt)
    assert "test/pdms" in il_keys and il_keys == grpo_keys


def test_rollout_guidance_option_shapes_the_chains_and_their_log_probs():
    from feax.guidance import DrivableAreaGuidance

    torch.manual_seed(0)
    planner = DiffusionPlanner(
        MLPDenoiser(width=32, depth=1, token_dim=16),
        encoders=[EgoStatusEncoder(out_dim=16, hidden=16)],
        guidance=[DrivableAreaGuidance(trigger="always", resolution_m=0.5)],
    )
    batch = collate_scenes(scene_list(2))
    guided = module(planner=planner, rollout_guidance=True)
    plain = module(planner=copy_of(planner), rollout_guidance=False)
    torch.manual_seed(1)
    g_group = guided.collect(batch)
    torch.manual_seed(1)
    p_group = plain.collect(batch)
    # same noise, same weights: only the guidance correction separates the final samples
    assert not torch.allclose(g_group.rollout.trajectories, p_group.rollout.trajectories)
    # the stored log-probs are those of the guided transitions, and are re-evaluated as such
    lp = guided.planner.chain_log_prob(batch, g_group.rollout.chain, guided.eta, guidance=True)
    torch.testing.assert_close(lp, g_group.rollout.log_probs, atol=1e-5, rtol=1e-5)
    terms = guided.compute_loss(batch, g_group)
    assert torch.isfinite(terms["loss"])


def copy_of(planner):
    import copy

    return copy.deepcopy(planner)
