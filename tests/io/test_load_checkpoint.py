"""feax.io.load_checkpoint: weights only, with the allow-list a Lightning checkpoint needs."""

import pathlib

import pytest
import torch

from feax.io import load_checkpoint


class Payload:
    """A class a weights-only load must refuse to construct (it would run arbitrary code)."""

    def __reduce__(self):
        return (print, ("pickled code ran",))


def test_a_checkpoint_with_paths_in_its_hyperparameters_loads(tmp_path):
    state = {"layer.weight": torch.arange(4.0).reshape(2, 2)}
    ckpt = {
        "state_dict": state,
        "epoch": 3,
        "hyper_parameters": {"root": pathlib.Path("/data/x"), "betas": (0.9, 0.95)},
    }
    torch.save(ckpt, tmp_path / "a.ckpt")
    back = load_checkpoint(tmp_path / "a.ckpt")
    torch.testing.assert_close(back["state_dict"]["layer.weight"], state["layer.weight"])
    assert back["hyper_parameters"]["root"] == pathlib.Path("/data/x") and back["epoch"] == 3


def test_pickled_code_is_refused_and_named(tmp_path, capsys):
    torch.save({"state_dict": {}, "hyper_parameters": {"x": Payload()}}, tmp_path / "bad.ckpt")
    with pytest.raises(ValueError, match=r"bad\.ckpt.*weights only.*print"):
        load_checkpoint(tmp_path / "bad.ckpt")
    assert "pickled code ran" not in capsys.readouterr().out


def test_missing_file_and_non_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        load_checkpoint(tmp_path / "nope.ckpt")
    torch.save(torch.zeros(2), tmp_path / "t.pt")
    with pytest.raises(ValueError, match="not a checkpoint"):
        load_checkpoint(tmp_path / "t.pt")
