import textwrap

from feax.cli import main
from feax.data.scene import write_npz, write_scene
from feax.testing import straight_road_scene


def test_overview_lists_commands(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in ("fit", "validate", "test", "predict", "plugins"):
        assert name in out


def test_unknown_command_lists_valid_ones(capsys):
    assert main(["fitt"]) == 1
    err = capsys.readouterr().err
    assert "unknown command 'fitt'" in err and "did you mean 'fit'" in err and "plugins" in err
    assert "Traceback" not in err


def test_unknown_option_of_plain_command(capsys):
    assert main(["plugins", "list", "--nope"]) == 2
    assert "unrecognized arguments: --nope" in capsys.readouterr().err


def test_validate_scene_files(tmp_path, capsys):
    good = write_scene(tmp_path / "good.npz", straight_road_scene("good"))
    arrays = straight_road_scene("broken").to_arrays()
    del arrays["centerline"]
    bad = write_npz(tmp_path / "sub" / "bad.npz", arrays)
    assert main(["validate", str(good)]) == 0
    assert "OK" in capsys.readouterr().out
    assert main(["validate", str(tmp_path)]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("OK") and "good.npz: 1 scene" in lines[0]
    assert (
        lines[1].startswith("FAIL")
        and str(bad) in lines[1]
        and "token broken" in lines[1]
        and "'centerline'" in lines[1]
    )


def test_validate_missing_path(capsys, tmp_path):
    assert main(["validate", str(tmp_path / "nothere.npz")]) == 1
    assert "no such scene file" in capsys.readouterr().out


def test_missing_config_file_is_one_line(capsys, tmp_path):
    code = main(["fit", "--config", str(tmp_path / "missing.yaml")])
    assert code != 0
    err = capsys.readouterr().err
    assert "missing.yaml" in err
    assert "Traceback" not in err


def test_unknown_class_name_is_reported(capsys, tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        textwrap.dedent("""
        model:
          class_path: NoSuchModule
        trainer:
          fast_dev_run: true
    """)
    )
    code = main(["fit", "--config", str(cfg)])
    assert code != 0
    err = capsys.readouterr().err
    assert "NoSuchModule" in err
    assert "Traceback" not in err


def test_plugins_list(capsys):
    assert main(["plugins", "list", "guidance"]) == 0
    assert capsys.readouterr().out.startswith("guidance (GuidanceOperator):")
    assert main(["plugins", "list", "bogus"]) == 1
    assert "unknown component kind 'bogus'" in capsys.readouterr().err
