"""The plugin's config: both plugin components resolve by short name and show up in the logs."""

import csv
import importlib.util

import pytest

from tests.helpers import REPO as ROOT
from tests.helpers import data_args, write_dataset

PLUGIN_CONFIG = ROOT / "plugins" / "feax-lanekeep" / "configs" / "grpo_lanekeep.yaml"


def _data_args(dataset):
    return data_args(dataset, batch_size=2)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    if importlib.util.find_spec("feax_lanekeep") is None:
        pytest.skip("feax-lanekeep is not installed (pip install -e plugins/feax-lanekeep)")
    from feax.cli import main

    work = tmp_path_factory.mktemp("lanekeep")
    dataset = write_dataset(work / "data", {"train": 4, "val": 4, "test": 4})
    import os

    old = os.getcwd()
    os.chdir(work)
    try:
        assert (
            main(
                [
                    "fit",
                    "--config",
                    str(ROOT / "configs" / "il.yaml"),
                    *_data_args(dataset),
                    "--trainer.max_steps=1",
                    "--trainer.limit_val_batches=0",
                ]
            )
            == 0
        )
    finally:
        os.chdir(old)
    return work, dataset


def test_print_config_names_both_plugin_components(workdir, capsys, monkeypatch):
    from feax.cli import main

    work, dataset = workdir
    monkeypatch.chdir(work)
    assert (
        main(["fit", "--config", str(ROOT / "configs" / "grpo.yaml"), "--config", str(PLUGIN_CONFIG), "--print_config"])
        == 0
    )
    out = capsys.readouterr().out
    assert (
        "class_path: feax_lanekeep.guidance.LaneCentreGuidance" in out
        or "class_path: feax_lanekeep.LaneCentreGuidance" in out
    )
    assert "feax_lanekeep" in out and "ProgressComfortReward" in out


def test_short_run_logs_both_plugin_components(workdir, monkeypatch):
    from feax.cli import main

    work, dataset = workdir
    monkeypatch.chdir(work)
    assert (
        main(
            [
                "fit",
                "--config",
                str(ROOT / "configs" / "grpo.yaml"),
                "--config",
                str(PLUGIN_CONFIG),
                *_data_args(dataset),
                "--model.init_args.group_size=2",
                "--trainer.max_steps=1",
                "--trainer.limit_val_batches=1",
                "--trainer.val_check_interval=1",
                "--trainer.log_every_n_steps=1",
            ]
        )
        == 0
    )
    (metrics,) = list(work.glob("runs/grpo_lanekeep/version_*/metrics.csv"))
    columns = next(csv.reader(metrics.open()))
    assert "train/reward/ProgressComfortReward/mean" in columns
    assert "val/guidance_cost/LaneCentreGuidance" in columns
    assert "val/guidance_cost/DrivableAreaGuidance" in columns
