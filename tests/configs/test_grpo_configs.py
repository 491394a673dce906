"""The resolved GRPO configs: grpo_plain.yaml is an overlay that changes only the rewards and the
run name, both stages read one data file, and the sampler alone owns the chains' settings."""

import contextlib
import copy
import io

import pytest
import yaml

from feax.cli import main
from tests.helpers import config_args


@pytest.fixture(scope="module")
def resolved():
    """resolved(*configs) -> the `feax fit --print_config` dict (cached per module)."""
    cache: dict = {}

    def run(*configs):
        if configs not in cache:
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                assert main(["fit", *config_args(*configs), "--print_config"]) == 0
            cache[configs] = yaml.safe_load(buf.getvalue())
        return copy.deepcopy(cache[configs])

    return run


def flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_grpo_plain_changes_only_the_rewards_and_the_run_name(resolved):
    grpo, plain = flat(resolved("grpo.yaml")), flat(resolved("grpo.yaml", "grpo_plain.yaml"))
    changed = {k for k in set(grpo) | set(plain) if grpo.get(k) != plain.get(k)}
    assert changed == {"model.init_args.rewards", "trainer.logger.init_args.name"}
    assert plain["trainer.logger.init_args.name"] == "grpo_plain"
    (reward,) = plain["model.init_args.rewards"]
    assert reward["class_path"] == "feax.rewards.PDMSReward"
    assert reward["init_args"]["comfort_weight"] == 2.0 and reward["init_args"]["curvature_comfort"] is False


def test_il_and_grpo_read_the_same_data_block_but_the_batch_size_and_augmentation(resolved):
    il, grpo = resolved("il.yaml")["data"], resolved("grpo.yaml")["data"]
    assert il["init_args"]["batch_size"] == 32 and grpo["init_args"]["batch_size"] == 8
    # IL trains on augmented scenes; GRPO does not (an augmented copy has no PDM-Closed reference)
    assert il["init_args"]["augment"]["rotation_deg"] == 3.0 and grpo["init_args"]["augment"] is None
    for block in (il, grpo):
        block["init_args"].pop("batch_size"), block["init_args"].pop("augment")
    assert il == grpo
    # the benchmark's raster (configs/data/synthetic.yaml): 64 x 64 cells of 1 m
    bev = il["init_args"]["bev"]
    assert (bev["x_min"], bev["x_max"], bev["resolution_m"], il["init_args"]["eval_batch_size"]) == (
        -16.0,
        47.0,
        1.0,
        64,
    )


def test_the_sampling_settings_live_on_the_sampler_only(resolved, capsys):
    model = resolved("grpo.yaml")["model"]["init_args"]
    sampler = model["planner"]["init_args"]["sampler"]
    assert sampler["class_path"] == "feax.samplers.DDIMSampler"
    for key in ("sigma_min_sample", "sigma_min_log_prob", "noise_clip", "log_prob_clamp"):
        assert key in sampler["init_args"] and key not in model
    # a config written for the old GRPOModule fails and names the key that moved
    assert main(["fit", *config_args("grpo.yaml"), "--model.init_args.sigma_min_sample=0.04", "--print_config"]) != 0
    assert "sigma_min_sample" in capsys.readouterr().err
